"""``iann-mppi bag replan``: open-loop re-planning of recorded traffic.

Replays only the simulator's topics of a bag (``road_geometry``, then each ``traffic_state``)
into a fresh ``planner_node`` process and records what it answers (``control_command``,
``planner_diagnostics``) into a new bag. The replay is lockstep: state k goes out, then the
driver waits for the command answering step k (or ``--timeout``) before sending k + 1, so the
result does not depend on how fast the planner under test is. Compare two runs with
``iann-mppi bag compare OLD NEW``: a regression test of a planner change against recorded
traffic. It is open loop: the recorded ego keeps driving as it did, whatever the new commands
say.

With ``predictor.mode: service`` (in the planner's params or ``--set``) a ``predictor_node``
(``--predictor-params``, ``--predictor-set``) is started as well and fed the same replayed
traffic, and step 0 goes out only after it answered a full-size warm-up probe, as in the demo:
a bag recorded by the service-mode stack is then reproduced exactly. Both are managed nodes
started unconfigured; the tool configures, then activates them (the predictor first).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iann_mppi_ros.bag.metadata import BagError
from iann_mppi_ros.core.config import ConfigError, parse_assignments
from iann_mppi_ros.output_path import EXIT_REFUSED, OutputPathError, claim_output
from iann_mppi_ros.predictors.weights import WeightsError

STATE_TOPIC = "/traffic_state"
ROAD_TOPIC = "/road_geometry"
RECORDED_TOPICS = ("/control_command", "/planner_diagnostics")
STACK_LOG_FILES = ("*.log", "*.overrides.yaml", "ros_log")  # what stack.processes.Stack writes


@dataclass
class ReplanResult:
    output: Path
    states: int
    answered: int
    missing_steps: list[int] = field(default_factory=list)
    planner_exit_code: int | None = None


def add_subparser(bag_sub: argparse._SubParsersAction) -> None:
    p = bag_sub.add_parser("replan", help="re-plan a bag's recorded traffic with planner_node",
                           description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", type=Path, help="bag with /traffic_state and /road_geometry")
    p.add_argument("--output", "-o", type=Path, required=True,
                   help="bag to write (and OUTPUT_logs beside it); never the input bag")
    p.add_argument("--force", action="store_true",
                   help="replace an existing bag at OUTPUT (a folder holding anything else is "
                        "never replaced)")
    p.add_argument("--planner-params", type=Path, default=None,
                   help="planner_node params file (default: params/planner.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="planner_node parameter override (YAML value), e.g. "
                        "--set planner.sampling.num_samples=500 --set predictor.model=cv")
    p.add_argument("--predictor-params", type=Path, default=None,
                   help="predictor_node params file, service mode (default: params/predictor.yaml)")
    p.add_argument("--predictor-set", action="append", default=[], metavar="KEY=VALUE",
                   help="predictor_node parameter override, e.g. --predictor-set model=cv")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="seconds to wait for each step's command (a liveness limit: above the "
                        "planner's predictor.lockstep_timeout_s)")
    p.set_defaults(func=run)


def check_predictor(planner_config: Any, predictor_params: Path | None,
                    predictor_overrides: dict[str, Any] | None) -> None:
    """Build the model the replay's planner_node (or, in service mode, predictor_node) would
    run, once, here: unusable weights raise their one-line WeightsError before any node starts
    instead of a node's exit in its log."""
    from iann_mppi_ros.node_config.predictor_node import load_predictor_node_config
    from iann_mppi_ros.planning import make_configured_predictor
    from iann_mppi_ros.predictors import make_predictor
    from iann_mppi_ros.tools.stack.processes import shipped_params

    if planner_config.predictor.mode == "inprocess":
        make_configured_predictor(planner_config.predictor)
        return
    config = load_predictor_node_config(predictor_params or shipped_params("predictor_node"),
                                        predictor_overrides)
    make_predictor(config.model)


def replan(bag_path: Path, output: Path, planner_params: Path | None = None,
           overrides: dict[str, Any] | None = None, timeout_s: float = 30.0,
           force: bool = False, predictor_params: Path | None = None,
           predictor_overrides: dict[str, Any] | None = None) -> ReplanResult:
    """Run the replay; raises BagError for an unreadable bag or one without traffic and
    OutputPathError for an output the policy refuses (before anything is started)."""
    import rclpy
    from iann_mppi_msgs.msg import ControlCommand, TrafficState
    from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message

    from iann_mppi_ros.bag.reader import open_bag
    from iann_mppi_ros.bag.writer import BAG_FILES
    from iann_mppi_ros.core.fallback_predictor import PredictorUnavailable
    from iann_mppi_ros.node_config.planner_node import load_planner_node_config
    from iann_mppi_ros.nodes.bag_recorder import Recording
    from iann_mppi_ros.nodes.predictor_probe import wait_for_warm_predictor
    from iann_mppi_ros.ros.lifecycle import LifecycleError
    from iann_mppi_ros.ros.service_predictor import ServicePolicy, ServicePredictor
    from iann_mppi_ros.tools.stack.processes import (
        AUTOSTART_OFF,
        Stack,
        bring_up_managed,
        fastdds_profile,
        shipped_params,
    )

    bag = open_bag(bag_path)
    # Both topics in recorded order: each episode's road precedes its first state.
    inputs = list(bag.messages(topics=[STATE_TOPIC, ROAD_TOPIC]))
    states = [m for m in inputs if m.topic == STATE_TOPIC]
    if not states or len(states) == len(inputs):
        raise BagError(f"{bag_path} needs {STATE_TOPIC} and {ROAD_TOPIC} messages to re-plan")
    params = {"node.mode": "lockstep", **(overrides or {})}
    planner_params = planner_params or shipped_params("planner_node")
    planner_config = load_planner_node_config(planner_params, params)
    service = planner_config.predictor.mode == "service"
    check_predictor(planner_config, predictor_params, predictor_overrides)
    output = claim_output(output, kind="directory", force=force, inputs=[bag_path],
                          replaceable=BAG_FILES)
    log_dir = claim_output(output.parent / f"{output.name}_logs", kind="directory",
                           force=force, inputs=[bag_path], replaceable=STACK_LOG_FILES)
    stack = Stack(log_dir=log_dir, fastdds_profile=fastdds_profile())
    if service:
        stack.start("predictor_node", "predictor_node",
                    {**(predictor_overrides or {}), **AUTOSTART_OFF["predictor_node"]},
                    params_file=predictor_params or shipped_params("predictor_node"))
    planner = stack.start("planner_node", "planner_node",
                          {**params, **AUTOSTART_OFF["planner_node"]}, params_file=planner_params)
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    answered: dict[int, Any] = {}
    total_answered = 0
    recording = None
    try:
        node = Node("bag_replan", context=context)
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        state_pub = node.create_publisher(TrafficState, "traffic_state", reliable)
        road_pub = node.create_publisher(RoadGeometryMsg, "road_geometry", latched)
        node.create_subscription(
            ControlCommand, "control_command",
            lambda msg: answered.setdefault(int(msg.step), msg), reliable)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        recording = Recording(output, RECORDED_TOPICS, context=context)

        def spin_until(done, limit_s: float) -> bool:
            deadline = time.monotonic() + limit_s
            while time.monotonic() < deadline:
                if done():
                    return True
                if planner.returncode is not None:
                    return False
                executor.spin_once(timeout_sec=0.01)
            return done()

        try:  # managed nodes: configured, then activated, the predictor first
            bring_up_managed(node, lambda t: executor.spin_once(timeout_sec=t), stack,
                             [*(["/predictor_node"] if service else []), "/planner_node"])
        except LifecycleError as err:
            raise RuntimeError(f"planner_node did not come up: {err}\n"
                               + planner.log_tail()) from None
        subscribers = 2 if service else 1  # the planner (and the predictor)
        ready = spin_until(lambda: state_pub.get_subscription_count() >= subscribers
                           and road_pub.get_subscription_count() >= subscribers, 60.0)
        # Both outputs subscribed before the first state: the planner publishes its diagnostics
        # only to a matched subscriber, and the tool reaches here right after activating it.
        if not ready or not recording.wait_for_topics(RECORDED_TOPICS, timeout_s=30.0):
            raise RuntimeError("planner_node did not come up:\n" + planner.log_tail())
        if service:
            name = node.resolve_service_name(planner_config.predictor.service_name)
            probe = ServicePredictor(name, context=context, node_name="bag_replan_probe",
                                     policy=ServicePolicy("wait", 60.0))
            try:
                wait_for_warm_predictor(probe, planner_config, 60.0)
            except PredictorUnavailable as err:
                raise RuntimeError(f"predictor_node did not answer: {err}") from None
            finally:
                probe.close()
        missing = []
        total_answered = 0
        previous_step = -1
        for raw in inputs:
            if raw.topic == ROAD_TOPIC:
                road_pub.publish(raw.data)
                continue
            step = int(deserialize_message(raw.data, TrafficState).step)
            if step <= previous_step:  # a new episode starts: its steps count again from 0
                total_answered += len(answered)
                answered.clear()
            previous_step = step
            state_pub.publish(raw.data)
            if not spin_until(lambda s=step: s in answered, timeout_s):
                missing.append(step)
                if planner.returncode is not None:
                    break
        total_answered += len(answered)
        # Let the recorder take the last answers before it stops (a bound for a loaded machine:
        # the diagnostics of the last step follow its command and took over 2 s under load).
        spin_until(lambda: recording.message_count >= 2 * total_answered, 10.0)
    finally:
        if recording is not None:
            recording.stop()
        codes = stack.stop_all()
        context.try_shutdown()
    return ReplanResult(output, len(states), total_answered, missing,
                        codes.get("planner_node"))


def run(args: argparse.Namespace) -> int:
    try:
        result = replan(args.bag, args.output, args.planner_params,
                        parse_assignments(args.set), args.timeout, args.force,
                        args.predictor_params, parse_assignments(args.predictor_set))
    except (OutputPathError, ConfigError, WeightsError) as err:
        print(f"iann-mppi bag replan: error: {err}", file=sys.stderr)
        return EXIT_REFUSED
    except (BagError, RuntimeError) as err:
        print(f"iann-mppi bag replan: error: {err}", file=sys.stderr)
        return 1
    print(f"re-planned {result.answered} of {result.states} recorded steps into "
          f"{result.output}" + (f"; no answer for steps {result.missing_steps[:10]}"
                                 if result.missing_steps else ""))
    print(f"compare with: iann-mppi bag compare {args.bag} {result.output}")
    return 0 if not result.missing_steps else 1
