"""Two merge stacks side by side (issue 14 item 3): ``/car1`` and ``/car2``, each a sim_node and
a planner_node as separate processes, one bag_recorder at the root (``iann-mppi multi``).

Kept light: each planner predicts with constant velocity in process (no predictor_node); the
cooperative behavior, in which that planner merges (seed 0: 20.7 s, seed 1: 9.6 s). Checked:
both stacks merge with exactly their headless episodes' outcome (lockstep: the other stack
cannot change it), the bag's ``/clock`` is car1's alone and never runs backwards (car2's clock
is ``/car2/clock``), and the frames and markers are per namespace.
"""

from __future__ import annotations

import math

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("iann_mppi_msgs.msg")

from iann_mppi_ros.tools.stack.multi_vehicle import (  # noqa: E402
    MultiRun,
    clock_runs_backwards,
    run_stacks,
)
from iann_mppi_ros.tools.stack.processes import executable  # noqa: E402

BEHAVIOR = "cooperative"
DOMAIN_OFFSET = 41

pytestmark = pytest.mark.skipif(
    executable("bag_recorder") is None or executable("planner_node") is None,
    reason="the console scripts are not installed (run `make setup`)")


@pytest.fixture(scope="module")
def multi(tmp_path_factory, ros_domain) -> MultiRun:
    folder = tmp_path_factory.mktemp("multi")
    run = run_stacks(2, behavior=BEHAVIOR, predictor="cv", seed=0, log_dir=folder / "logs",
                     bag=folder / "bag", timeout_s=300.0, domain_id=ros_domain + DOMAIN_OFFSET)
    assert run.clean, (run.problem, {name: (folder / "logs" / f"{name}.log").read_text()[-1500:]
                                     for name, code in run.codes.items()})
    return run


@pytest.fixture(scope="module")
def bag_messages(multi: MultiRun) -> dict[str, list]:
    from iann_mppi_ros.bag import read_bag

    assert multi.bag is not None
    by_topic: dict[str, list] = {}
    for m in read_bag(multi.bag):
        by_topic.setdefault(m.topic, []).append(m.msg)
    return by_topic


def headless(seed: int):
    import torch

    from iann_mppi_ros.closed_loop import run_episode
    from iann_mppi_ros.planning import planner_from_params
    from iann_mppi_ros.tools.paths import default_params
    from sim_node.config import load_sim_node_config
    from sim_node.world import TrafficWorld

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        planner = planner_from_params(default_params("planner.yaml"), {
            "planner": {"device": "cpu", "seed": seed},
            "predictor": {"model": "cv", "mode": "inprocess"}})
        world = TrafficWorld(load_sim_node_config(default_params("sim.yaml")).scenario)
        return run_episode(world, planner, seed, BEHAVIOR)
    finally:
        torch.set_num_threads(threads)


def test_both_stacks_merge_as_their_headless_episodes(multi: MultiRun) -> None:
    assert [v.namespace for v in multi.vehicles] == ["/car1", "/car2"]
    for vehicle in multi.vehicles:
        final = vehicle.final
        episode = headless(vehicle.seed)
        assert final.merged and not final.collided, vehicle.namespace
        assert (final.planner_fallback_steps, final.sim_fallback_steps) == (0, 0)
        assert final.step == episode.metrics.steps
        assert final.merge_time == pytest.approx(episode.metrics.merge_time, abs=1e-9)
    # Different episodes, so the two stacks' clocks run to different ends.
    assert multi.vehicles[0].final.time != multi.vehicles[1].final.time


def test_bag_clock_is_one_source_and_never_runs_backwards(multi: MultiRun,
                                                          bag_messages: dict) -> None:
    def seconds(msgs: list) -> list[float]:
        return [m.clock.sec + 1e-9 * m.clock.nanosec for m in msgs]

    clock, car2_clock = seconds(bag_messages["/clock"]), seconds(bag_messages["/car2/clock"])
    car1, car2 = (v.final for v in multi.vehicles)
    assert clock_runs_backwards(clock) == 0 and clock_runs_backwards(car2_clock) == 0
    # /clock is car1's simulator alone: one message per step, ending at car1's episode end.
    assert len(clock) == car1.step + 1 and clock[-1] == pytest.approx(car1.time)
    assert len(car2_clock) == car2.step + 1 and car2_clock[-1] == pytest.approx(car2.time)


def test_clock_check_counts_each_step_back() -> None:
    """What two simulators on one /clock gave (issue 14): interleaved times going back."""
    assert clock_runs_backwards([0.0, 0.3, 0.0, 0.6, 0.3, 0.9]) == 2
    assert clock_runs_backwards([0.0, 0.3, 0.3, 0.6]) == 0


def test_topics_frames_and_markers_are_per_namespace(bag_messages: dict) -> None:
    topics = set(bag_messages)
    for ns in ("/car1", "/car2"):
        assert {f"{ns}/{t}" for t in ("traffic_state", "control_command", "ego_odom",
                                      "sim_markers", "planned_path", "planner_diagnostics",
                                      "episode_status")} <= topics
    assert "/traffic_state" not in topics and "/control_command" not in topics
    children: dict[str, list] = {}
    for tf in bag_messages["/tf"]:
        for transform in tf.transforms:
            assert transform.header.frame_id == "map"
            children.setdefault(transform.child_frame_id, []).append(transform)
    assert set(children) == {"car1/ego", "car2/ego"}
    for ns in ("car1", "car2"):
        states = {(m.header.stamp.sec, m.header.stamp.nanosec): m.ego
                  for m in bag_messages[f"/{ns}/traffic_state"]}
        assert len(children[f"{ns}/ego"]) == len(states)
        for transform in children[f"{ns}/ego"]:
            ego = states[(transform.header.stamp.sec, transform.header.stamp.nanosec)]
            assert transform.transform.translation.x == pytest.approx(ego.x)
            assert transform.transform.translation.y == pytest.approx(ego.y)
        assert {m.child_frame_id for m in bag_messages[f"/{ns}/ego_odom"]} == {f"{ns}/ego"}
        marker_ns = {m.ns for array in bag_messages[f"/{ns}/sim_markers"] for m in array.markers
                     if m.ns}
        assert marker_ns == {f"{ns}/ego", f"{ns}/vehicles", f"{ns}/road"}
    assert all(math.isfinite(m.acceleration) for m in bag_messages["/car2/control_command"])


def test_planner_outputs_ready_needs_every_output_published_and_recorded() -> None:
    """The wait before the simulators start (a once-seen race: a bag without car1's planner
    topics, the recorder's discovery having missed a one-second episode)."""
    from types import SimpleNamespace

    from iann_mppi_ros.tools.stack.processes import (
        PLANNER_OUTPUTS,
        RECORDER_NODE,
        planner_outputs_ready,
    )

    class Graph:
        def __init__(self, publishers: dict, subscribers: dict) -> None:
            self.publishers, self.subscribers = publishers, subscribers

        def count_publishers(self, topic: str) -> int:
            return self.publishers.get(topic, 0)

        def get_subscriptions_info_by_topic(self, topic: str) -> list:
            return [SimpleNamespace(node_name=n) for n in self.subscribers.get(topic, [])]

    published = {f"/car1/{t}": 1 for t in PLANNER_OUTPUTS}
    recorded = {f"/car1/{t}": [RECORDER_NODE] for t in PLANNER_OUTPUTS}
    assert planner_outputs_ready(Graph(published, recorded), "/car1", recorded=True)
    assert planner_outputs_ready(Graph(published, {}), "/car1/")  # no bag: publishers suffice
    assert not planner_outputs_ready(Graph(published, {}), "/car1", recorded=True)
    assert not planner_outputs_ready(Graph(published, recorded), "/car2")
    # Another node's subscription (the demo's monitor, the predictor node) is not the recorder's.
    others = {topic: ["demo_monitor", "predictor_node"] for topic in published}
    assert not planner_outputs_ready(Graph(published, others), "/car1", recorded=True)
    for topic in published:
        assert not planner_outputs_ready(Graph({**published, topic: 0}, recorded), "/car1")
        assert not planner_outputs_ready(Graph(published, {**recorded, topic: ["x"]}), "/car1",
                                         recorded=True)
    root = {f"/{t}": 1 for t in PLANNER_OUTPUTS}
    assert planner_outputs_ready(Graph(root, {t: [RECORDER_NODE] for t in root}),
                                 recorded=True)  # the demo's root namespace


def test_a_killed_planner_ends_only_its_own_stack(tmp_path) -> None:
    """car2's planner killed mid-episode: car1's episode used to end with it ("did not
    finish"). car1 now finishes as its headless episode; car2 is reported as failed, naming
    its planner's exit code, and the run is not clean (``multi`` exits 1)."""
    from iann_mppi_ros.tools.stack.multi_vehicle import report_lines

    killed: list[int] = []

    def kill_car2_planner(stack, vehicles) -> None:
        car2 = vehicles[1]
        if not killed and car2.statuses and car2.statuses[-1].step >= 10:
            planner = next(p for p in stack.processes if p.name == "car2.planner_node")
            planner.process.kill()
            killed.append(car2.statuses[-1].step)

    run = run_stacks(2, behavior=BEHAVIOR, predictor="cv", seed=0, log_dir=tmp_path / "logs",
                     timeout_s=300.0, on_spin=kill_car2_planner)
    assert killed, (run.problem, [len(v.statuses) for v in run.vehicles])
    car1, car2 = run.vehicles
    episode = headless(car1.seed)
    assert car1.final is not None, report_lines(run)
    assert car1.failure is None
    assert car1.final.merged and car1.final.step == episode.metrics.steps
    assert car1.final.merge_time == pytest.approx(episode.metrics.merge_time, abs=1e-9)
    assert (car1.final.planner_fallback_steps, car1.final.sim_fallback_steps) == (0, 0)
    assert car2.final is None and car2.statuses[-1].step < episode.metrics.steps
    assert car2.failure is not None
    assert car2.failure.startswith("car2.planner_node exited with code -9 at step ")
    assert run.codes["car2.planner_node"] == -9 and not run.clean
    lines = report_lines(run)
    assert any(line.startswith("  /car1 (seed 0): merged; merged: True; merge time: "
                               f"{episode.metrics.merge_time:.1f} s") for line in lines), lines
    failed = next(line for line in lines if line.startswith("  /car2 (seed 1): FAILED: "))
    assert "car2.planner_node exited with code -9" in failed and "its simulator reached" in failed
