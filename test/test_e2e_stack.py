"""End to end: sim_node, predictor_node (Student-SGAN), planner_node and bag_recorder as separate
processes, lockstep, predictions over PredictBatch.

- One short episode (``test/params/e2e.yaml``: 9.6 s = 32 steps) is recorded and read back:
  every topic is there, one TrafficState per step and one ControlCommand per state, every
  command planned with the student (status ok from step 0 on: no exemption for a cold start),
  and the applied commands equal the headless student episode's exactly (same seed).
- The same episode with the predictor's first answers held back 150-500 ms (a proxy between
  the planner and the predictor, both reached through command-line remaps): the same commands.
- ``bag replan`` of the recorded bag with a service-mode predictor reproduces its commands.
- A predictor killed mid-episode: the planner falls back to constant velocity after its
  liveness limit, and every report of the episode says so, with the same count.

The outcome is compared with the headless run computed here, not with stored numbers, so the
tests hold for whatever predictor weights are installed.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("iann_mppi_msgs.msg")

from iann_mppi_ros.tools.stack.processes import Stack, executable, fastdds_profile  # noqa: E402

PARAMS = Path(__file__).resolve().parent / "params" / "e2e.yaml"
TOPICS = {
    "/traffic_state", "/road_geometry", "/clock", "/episode_status", "/ego_odom", "/sim_markers",
    "/applied_command", "/control_command", "/planned_path", "/planner_diagnostics",
    "/planner_markers", "/predicted_trajectories", "/predictor_markers", "/tf",
}
# Away from the session's own domain and from other ROS tests of this checkout.
DOMAIN_OFFSET = 17

pytestmark = pytest.mark.skipif(
    executable("bag_recorder") is None or executable("planner_node") is None,
    reason="the bag_recorder / planner_node console scripts are not installed (run `make setup`)")


@dataclass
class StackRun:
    stack: Stack
    codes: dict[str, int]
    statuses: list[Any]  # EpisodeStatus, as the monitor received them
    applied: list[Any] = field(default_factory=list)  # applied_command
    bag: Path | None = None

    def log(self, name: str) -> str:
        return (self.stack.log_dir / f"{name}.log").read_text(errors="replace")


def run_stack(tmp_path: Path, domain_id: int, *, record: bool = True,
              remaps: Mapping[str, Mapping[str, str]] | None = None,
              overrides: Mapping[str, Mapping[str, Any]] | None = None,
              between: Callable[[Any], Any] | None = None,
              on_status: Callable[[Stack, Any], None] | None = None) -> StackRun:
    """One episode of the stack with PARAMS (+ per-node ``overrides`` and ``remaps``).
    ``between(context)`` runs once the planner and the predictor answer (it may return something
    to ``close()`` afterwards); ``on_status(stack, msg)`` is called for each EpisodeStatus as
    it arrives, while the episode runs."""
    from iann_mppi_msgs.msg import ControlCommand, EpisodeStatus
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from iann_mppi_ros.nodes.predictor_probe import (
        load_planner_node_config,
        wait_for_warm_predictor,
    )
    from iann_mppi_ros.tools.stack.monitor import Monitor

    remaps, overrides = remaps or {}, overrides or {}
    bag = tmp_path / "bag" if record else None
    stack = Stack(log_dir=tmp_path / "logs", domain_id=domain_id,
                  fastdds_profile=fastdds_profile())
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    # The service the planner calls (the proxy's, when it is remapped to one).
    monitor = Monitor(context, remaps.get("planner_node", {}).get("predict_batch", "predict_batch"))
    applied: list[Any] = []
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    monitor.node.create_subscription(ControlCommand, "applied_command", applied.append, qos)
    if on_status is not None:
        monitor.node.create_subscription(EpisodeStatus, "episode_status",
                                         lambda msg: on_status(stack, msg), qos)
    extra = None
    try:
        if record:
            stack.start("bag_recorder", "bag_recorder", {"output": str(bag)})
        for name in ("predictor_node", "planner_node"):
            stack.start(name, name, overrides.get(name), params_file=PARAMS,
                        remaps=remaps.get(name))
        if between is not None:
            extra = between(context)
        deadline = time.monotonic() + 90.0
        while not monitor.ready(2, recorded=record):
            monitor.spin(0.1)
            assert not stack.failed(), stack.failed()[0].log_tail()
            assert time.monotonic() < deadline, "planner/predictor did not come up"
        # As the demo does: step 0 only once a full-size request came back through the service.
        config = load_planner_node_config(PARAMS, overrides.get("planner_node"))
        wait_for_warm_predictor(monitor.predictor, config, 60.0)
        sim_overrides = dict(overrides.get("sim_node", {}))
        if not record:
            sim_overrides["min_subscribers"] = 3  # planner, predictor, the monitor
        sim = stack.start("sim_node", "sim_node", sim_overrides, params_file=PARAMS)
        while sim.returncode is None:
            monitor.spin(0.1)
            assert not [p for p in stack.failed() if p.name != "predictor_node"], (
                stack.failed()[0].log_tail())
            assert time.monotonic() < deadline + 120.0, "the episode did not finish"
        monitor.spin(0.3)
    finally:
        codes = stack.stop_all()
        if extra is not None:
            extra.close()
        monitor.close()
        context.try_shutdown()
    return StackRun(stack, codes, list(monitor.statuses), applied, bag)


def commands(messages: list[Any]) -> list[tuple[float, float]]:
    return [(m.steering_angle, m.acceleration) for m in messages]


@pytest.fixture(scope="module")
def headless() -> list[tuple[float, float]]:
    """The headless student episode with the same parameters and seed (torch with one thread,
    as in the nodes)."""
    import torch

    from iann_mppi_ros.closed_loop import run_episode
    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.predictors import make_predictor
    from sim_node.config import load_sim_node_config
    from sim_node.world import TrafficWorld

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        episode = run_episode(TrafficWorld(load_sim_node_config(PARAMS).scenario),
                              IannMppiPlanner(load_planner_config(PARAMS),
                                              make_predictor("student")), 0, "probabilistic")
    finally:
        torch.set_num_threads(threads)
    return [(float(c[0]), float(c[1])) for c in episode.log.commands]


@pytest.fixture(scope="module")
def student_run(tmp_path_factory, ros_domain) -> StackRun:
    run = run_stack(tmp_path_factory.mktemp("student"), ros_domain + DOMAIN_OFFSET)
    assert set(run.codes.values()) == {0}, {n.name: n.log_tail() for n in run.stack.processes}
    return run


def test_stack_episode_is_recorded_completely(student_run: StackRun, headless) -> None:
    from iann_mppi_ros.bag import open_bag, read_bag
    from iann_mppi_ros.tools.stack.demo import fallback_verdict

    bag = student_run.bag
    assert bag is not None and TOPICS <= {t.name for t in open_bag(bag).info.topics}
    by_topic: dict[str, list] = {}
    for m in read_bag(bag, topics=sorted(TOPICS)):
        by_topic.setdefault(m.topic, []).append(m.msg)
    assert all(by_topic.get(t) for t in TOPICS), TOPICS - set(by_topic)

    final = by_topic["/episode_status"][-1]
    steps = int(final.step)
    assert final.done and steps >= 30
    assert (final.sim_fallback_steps, final.planner_fallback_steps,
            final.predictor_fallback_steps) == (0, 0, 0)
    states = [int(m.step) for m in by_topic["/traffic_state"]]
    assert states == list(range(steps + 1))  # one per simulated step, 0..final, no gaps
    assert sorted(int(m.step) for m in by_topic["/control_command"]) == states
    applied = by_topic["/applied_command"]
    assert [int(m.step) for m in applied] == list(range(steps))
    # Every command planned with the student, from step 0 on, and applied as planned.
    assert [int(m.status) for m in by_topic["/control_command"]] == [0] * (steps + 1)
    assert [int(m.status) for m in applied] == [0] * steps
    diagnostics = by_topic["/planner_diagnostics"]
    assert {int(m.step) for m in diagnostics} == set(states)
    assert {m.predictor_name for m in diagnostics} == {"service"}
    assert len(by_topic["/road_geometry"]) == 1
    # Exactly the headless student episode: the same floats, not merely close.
    assert commands(applied) == headless
    line, fell_back = fallback_verdict(final, "student")
    assert not fell_back and line == (f"  fallbacks: none; all {steps} commands were planned "
                                      "with 'student' through PredictBatch")
    assert "ended WITH FALLBACKS" not in student_run.log("sim_node")
    assert "fallback episode" not in student_run.log("planner_node")


def test_first_answers_late_give_the_same_episode(tmp_path: Path, ros_domain, headless) -> None:
    """The predictor's first four answers 150-500 ms late (beyond the realtime deadline of
    100 ms): lockstep waits, so the episode is the same. The planner and the predictor reach
    the proxy in between through their command-line remaps."""
    from ros_helpers import DelayedProxy

    delays = [0.5, 0.3, 0.15, 0.25]
    proxies: list[DelayedProxy] = []

    def proxy(context: Any) -> DelayedProxy:
        proxies.append(DelayedProxy(context, "predict_delayed", "predict_real", delays))
        return proxies[-1]

    run = run_stack(tmp_path, ros_domain + DOMAIN_OFFSET + 1, record=False, between=proxy,
                    remaps={"planner_node": {"predict_batch": "predict_delayed"},
                            "predictor_node": {"predict_batch": "predict_real"}},
                    overrides={"sim_node": {"min_subscribers": 3}})
    assert set(run.codes.values()) == {0}, {n.name: n.log_tail() for n in run.stack.processes}
    # The warm-up probe took the first delay; the episode's steps the rest, and more.
    assert proxies[0].answered >= len(headless) + 1
    assert "service=/predict_real" in run.log("predictor_node")
    assert "predictor=service:/predict_delayed" in run.log("planner_node")
    # Every step's command reached the monitor (none lost before it was matched), all planned.
    assert [int(m.step) for m in run.applied] == list(range(len(headless)))
    assert [int(m.status) for m in run.applied] == [0] * len(headless)
    assert commands(run.applied) == headless
    final = run.statuses[-1]
    assert final.done and final.planner_fallback_steps == 0


def test_foxglove_layout_topics_and_ego_transform_are_in_the_demo_bag(
        student_run: StackRun) -> None:
    """docs/foxglove/merge_layout.json shows what a demo bag holds: every topic its panels
    use is in the bag, and /tf carries map -> ego at every step for its 3D panel to follow."""
    import foxglove_layout

    from iann_mppi_ros.bag import open_bag, read_bag

    bag = student_run.bag
    assert bag is not None
    layout_topics = foxglove_layout.topics(foxglove_layout.load())
    assert layout_topics <= {t.name for t in open_bag(bag).info.topics}
    transforms = [t for m in read_bag(bag, topics=["/tf"]) for t in m.msg.transforms]
    states = read_bag(bag, topics=["/traffic_state"])
    assert {(t.header.frame_id, t.child_frame_id) for t in transforms} == {("map", "ego")}
    assert len(transforms) == len(states)
    assert transforms[-1].transform.translation.x == pytest.approx(states[-1].msg.ego.x)


def test_bag_replan_with_a_service_predictor_reproduces_the_run(student_run: StackRun,
                                                                tmp_path: Path) -> None:
    from iann_mppi_ros.bag import read_bag
    from iann_mppi_ros.tools.stack.replan import replan

    assert student_run.bag is not None
    out = tmp_path / "replanned"
    result = replan(student_run.bag, out, planner_params=PARAMS, predictor_params=PARAMS)
    assert result.missing_steps == [] and result.planner_exit_code == 0
    recorded = sorted(read_bag(student_run.bag, ["/control_command"]), key=lambda m: m.msg.step)
    replanned = sorted(read_bag(out, ["/control_command"]), key=lambda m: m.msg.step)
    assert [m.msg.step for m in replanned] == [m.msg.step for m in recorded]
    assert [m.msg.status for m in replanned] == [0] * len(recorded)
    assert commands([m.msg for m in replanned]) == commands([m.msg for m in recorded])


def test_predictor_killed_mid_episode_is_counted_and_reported(tmp_path: Path,
                                                              ros_domain) -> None:
    from iann_mppi_ros.tools.stack.demo import fallback_verdict

    killed_at: list[int] = []

    def kill_at_step_10(stack: Stack, status: Any) -> None:
        # In the subscription callback: the kill lands while the episode runs.
        if not killed_at and status.step >= 10:
            predictor = next(p for p in stack.processes if p.name == "predictor_node")
            predictor.process.send_signal(signal.SIGKILL)
            killed_at.append(int(status.step))

    run = run_stack(tmp_path, ros_domain + DOMAIN_OFFSET + 2, record=False,
                    on_status=kill_at_step_10,
                    # 3 s: a dead predictor, not a slow first answer on a cold, loaded machine.
                    overrides={"planner_node": {"predictor.lockstep_timeout_s": 3.0,
                                                "predictor.lockstep_retry_steps": 5},
                               "sim_node": {"min_subscribers": 3}})
    assert killed_at and run.codes["sim_node"] == 0 and run.codes["planner_node"] == 0
    statuses = [int(m.status) for m in run.applied]
    steps = len(statuses)
    assert [int(m.step) for m in run.applied] == list(range(steps))  # none lost, none late
    fallback = 3  # ControlCommand.STATUS_FALLBACK_PREDICTOR
    count = statuses.count(fallback)
    # The episode goes on well past the kill (its length depends on the traffic's outcome).
    assert steps > killed_at[0] + 5 and count > 0
    # Planned with the student until the kill (a step or two in flight may still have been
    # answered), then every step falls back: the liveness limit, 5 skipped steps, again.
    first = statuses.index(fallback)
    assert killed_at[0] <= first < steps - 5
    assert statuses == [0] * first + [fallback] * (steps - first)
    final = run.statuses[-1]
    assert final.done and (final.sim_fallback_steps, final.planner_fallback_steps,
                           final.predictor_fallback_steps) == (0, count, count)
    sim_log = run.log("sim_node")
    assert "ended WITH FALLBACKS" in sim_log and f'"predictor_fallback_steps": {count}' in sim_log
    planner_log = run.log("planner_node")
    assert "fallback episode started: constant-velocity predictor fallback" in planner_log
    # The planner also answered the final state (step `steps`), which ends the episode and is
    # never applied: one command more than the simulator counted.
    assert (f"fallback episode ended: constant-velocity predictor fallback: {count + 1} "
            f"commands (steps {first}-{steps})") in planner_log
    line, fell_back = fallback_verdict(final, "student")
    assert fell_back and line.startswith("  FALLBACKS:") and f"{count} with constant" in line
