"""End to end: sim_node, predictor_node, planner_node and bag_recorder as separate processes.

One short lockstep episode (``test/params/e2e.yaml``: 9.6 s = 32 steps), then the bag is read
back: every topic of the stack is there, one TrafficState per simulated step and one
ControlCommand per state, with no gap in the step numbers, every process exits 0, and the
applied commands are the headless planner's on the same episode.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("iann_mppi_msgs.msg")

from iann_mppi_ros.tools.stack import Stack, executable, fastdds_profile  # noqa: E402

PARAMS = Path(__file__).resolve().parent / "params" / "e2e.yaml"
TOPICS = {
    "/traffic_state", "/road_geometry", "/clock", "/episode_status", "/ego_odom", "/sim_markers",
    "/applied_command", "/control_command", "/planned_path", "/planner_diagnostics",
    "/planner_markers", "/predicted_trajectories", "/predictor_markers",
}


@pytest.mark.skipif(executable("bag_recorder") is None or executable("planner_node") is None,
                    reason="the bag_recorder / planner_node console scripts are not installed "
                           "(run `make setup`)")
def test_stack_episode_is_recorded_completely(tmp_path: Path, ros_domain) -> None:
    from rclpy.context import Context

    from iann_mppi_ros.bag import open_bag, read_bag
    from iann_mppi_ros.tools.demo import Monitor

    bag = tmp_path / "bag"
    stack = Stack(log_dir=tmp_path / "logs", domain_id=ros_domain + 17,
                  fastdds_profile=fastdds_profile())
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    monitor = Monitor(context)
    try:
        stack.start("bag_recorder", "bag_recorder", {"output": str(bag)})
        stack.start("predictor_node", "predictor_node", params_file=PARAMS)
        stack.start("planner_node", "planner_node", params_file=PARAMS)
        deadline = time.monotonic() + 60.0
        while not monitor.ready(2):
            monitor.spin(0.1)
            assert not stack.failed(), stack.failed()[0].log_tail()
            assert time.monotonic() < deadline, "planner/predictor did not come up"
        sim = stack.start("sim_node", "sim_node", params_file=PARAMS)
        while sim.returncode is None:
            monitor.spin(0.1)
            assert not stack.failed(), stack.failed()[0].log_tail()
            assert time.monotonic() < deadline + 60.0, "the episode did not finish"
        monitor.spin(0.3)
    finally:
        codes = stack.stop_all()
        monitor.close()
        context.try_shutdown()
    assert codes == {"bag_recorder": 0, "predictor_node": 0, "planner_node": 0, "sim_node": 0}, (
        {n.name: n.log_tail() for n in stack.processes})

    info = open_bag(bag).info
    assert TOPICS <= {t.name for t in info.topics}
    by_topic: dict[str, list] = {}
    for m in read_bag(bag, topics=sorted(TOPICS)):
        by_topic.setdefault(m.topic, []).append(m.msg)
    assert all(by_topic.get(t) for t in TOPICS), TOPICS - set(by_topic)

    final = by_topic["/episode_status"][-1]
    steps = int(final.step)
    assert final.done and steps >= 30
    states = [int(m.step) for m in by_topic["/traffic_state"]]
    assert states == list(range(steps + 1))  # one per simulated step, 0..final, no gaps
    commands = sorted(int(m.step) for m in by_topic["/control_command"])
    assert commands == states  # exactly one answer per state
    applied = by_topic["/applied_command"]
    assert [int(m.step) for m in applied] == list(range(steps))
    assert all(m.status == 0 for m in applied)  # the simulator never had to fall back
    statuses = {int(m.step): int(m.status) for m in by_topic["/control_command"]}
    assert all(statuses[k] == 0 for k in range(3, steps + 1))  # service predictions throughout
    assert {int(m.step) for m in by_topic["/planner_diagnostics"]} == set(states)
    assert len(by_topic["/road_geometry"]) == 1

    # The stack drove exactly like the headless loop with the same parameters and seed (the
    # nodes run torch with one thread; so does this comparison).
    import torch

    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.tools.closed_loop import run_episode
    from sim_node.config import load_sim_node_config
    from sim_node.world import TrafficWorld

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        headless = run_episode(TrafficWorld(load_sim_node_config(PARAMS).scenario),
                               IannMppiPlanner(load_planner_config(PARAMS)), 0, "probabilistic")
    finally:
        torch.set_num_threads(threads)
    recorded = [(m.steering_angle, m.acceleration) for m in applied]
    assert len(recorded) == len(headless.log.commands)
    for (steering, acceleration), expected in zip(recorded, headless.log.commands, strict=True):
        assert steering == pytest.approx(expected[0], abs=1e-9)
        assert acceleration == pytest.approx(expected[1], abs=1e-9)
