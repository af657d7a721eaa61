"""``iann-mppi bench-ros``: what the ROS transport adds, measured between real processes.

Two measurements, each against its in-process twin on the same inputs:

- ``predict``: PredictBatch round trip at K candidates (default 1500) from this process to a
  ``predictor_node`` process (``ServicePredictor.predict``: encode, DDS both ways, decode), vs
  the same model's ``predict`` called in this process. ``broadcast_non_interactive`` is off, so
  the full ``[K, N, H_pred, 4]`` answer crosses (what an interactive model sends). With
  ``--profile`` the predictor and this process load a Fast DDS XML profile
  (FASTRTPS_DEFAULT_PROFILES_FILE).
- ``realtime``: sim_node (realtime), planner_node (realtime, predictions through
  PredictBatch) and predictor_node as processes, ``--episodes`` probabilistic episodes from
  seed 0; counted: the planner's commands by status, of which ``STATUS_FALLBACK_PREDICTOR``
  (an answer past the planner's 100 ms deadline, or the retry period after one). With
  ``--junk-hz`` a second client sends junk requests meanwhile (``--junk-kind``).
- ``lockstep``: this process plays the simulator (the real ``TrafficWorld``): it publishes
  TrafficState k, waits for ControlCommand k from a ``planner_node`` process and steps the
  world with it; latency = state published -> command received. The reference is the same
  planner with the same predictor model (``--model``), ``plan`` in this process over the same
  observations (headless), each timed right after its lockstep step, so that a change of the
  machine's load during the run reaches both alike. In service mode the first step waits for a
  warm full-size answer from predictor_node (as the demo does), and the planner waits for every
  answer (lockstep), so ``command_status_counts`` should be all ok.

Results print as a table and go to ``--json``. Keep the machine otherwise idle for numbers
worth recording; medians are reported because the CPU here is shared.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from iann_mppi_ros.output_path import claim_output


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench-ros", help="PredictBatch round trip and lockstep latency over ROS",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--what", default="predict,lockstep",
                   help="comma list: predict, lockstep, realtime")
    p.add_argument("--samples", type=int, default=1500, help="K")
    p.add_argument("--model", default="cv", help="predictor model of predictor_node")
    p.add_argument("--calls", type=int, default=100, help="timed round trips")
    p.add_argument("--junk-hz", type=float, default=0.0,
                   help="predict: also send this many requests/s for a step that never comes "
                        "(the starvation attack of docs/reliability.md, promise 9)")
    p.add_argument("--junk-kind", default="step", choices=["step", "latest"],
                   help="junk requests: 'step', for a step that never comes (empty); 'latest', "
                        "full-size (--samples K, 5 vehicles) for the latest TrafficState's step")
    p.add_argument("--episodes", type=int, default=2, help="realtime: episodes run")
    p.add_argument("--steps", type=int, default=100, help="timed lockstep steps")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--profile", type=Path, default=None,
                   help="Fast DDS XML profile for both processes")
    p.add_argument("--predictor-mode", default="inprocess", choices=["inprocess", "service"],
                   help="lockstep: planner_node's predictor.mode")
    p.add_argument("--subscribe-outputs", action="store_true",
                   help="lockstep: also subscribe planned_path and planner_markers (as a bag "
                        "recorder or RViz would), so the planner builds them every step")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads here and in the nodes (the nodes' default is 1)")
    p.add_argument("--out", type=Path, default=Path("out/bench_ros"), help="logs folder")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--force", action="store_true", help="replace an existing --json file")
    p.set_defaults(func=run)


def _summary(times_ms: list[float]) -> dict[str, float]:
    return {"median_ms": statistics.median(times_ms),
            "p90_ms": float(np.percentile(times_ms, 90)),
            "min_ms": min(times_ms), "n": len(times_ms)}


def _observations(count: int, samples: int) -> list[Any]:
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.tools.bench.timers import collect_observations
    from iann_mppi_ros.tools.paths import default_params

    config = load_planner_config(default_params("planner.yaml"),
                                 {"device": "cpu", "sampling": {"num_samples": samples}})
    return collect_observations(config, count)


class JunkRequests:
    """PredictBatch requests from a client of their own, ``rate_hz`` of them per second, sent
    from a thread of their own without waiting for the answers. ``kind`` "step": for a step
    that never comes, no vehicles; "latest": full-size (``samples`` K, the
    first 5 vehicles, H = 8) for the step of the latest TrafficState this client has seen, a
    request the predictor cannot tell from real work by its content."""

    def __init__(self, context: Any, rate_hz: float, kind: str = "step",
                 samples: int = 1500) -> None:
        import threading

        import rclpy
        from iann_mppi_msgs.msg import TrafficState
        from iann_mppi_msgs.srv import PredictBatch
        from rclpy.executors import SingleThreadedExecutor

        from iann_mppi_ros.ros.predict_batch import encode_request

        self._encode = encode_request
        self._node = rclpy.create_node("bench_ros_junk", context=context)
        self._client = self._node.create_client(PredictBatch, "predict_batch")
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self._node)
        self._latest: Any = None
        if kind == "latest":
            self._node.create_subscription(TrafficState, "traffic_state", self._on_state, 10)
        self._futures = np.zeros((samples, 8, 4), dtype=np.float32)
        self._request = encode_request(10**9, [], np.zeros((1, 8, 4), dtype=np.float32))
        self._kind = kind
        self._period_s = 1.0 / rate_hz
        self._stop = threading.Event()
        self.sent = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_state(self, msg: Any) -> None:
        ids = [v.id for v in msg.vehicles][:5]
        self._latest = self._encode(int(msg.step), ids, self._futures)

    def _run(self) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            request = self._request if self._kind == "step" else self._latest
            if time.monotonic() >= due:
                if request is not None:
                    self._client.call_async(request)
                    self.sent += 1
                due += self._period_s
            self._executor.spin_once(timeout_sec=0.002)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._executor.shutdown()
        self._node.destroy_node()


def bench_predict(args: argparse.Namespace, stack: Any, context: Any) -> dict[str, Any]:
    """Round trip through predictor_node vs the model in this process."""
    import rclpy
    import torch
    from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
    from iann_mppi_msgs.msg import TrafficState
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from iann_mppi_ros.core.bicycle_model import bicycle_rollout
    from iann_mppi_ros.core.fallback_predictor import PredictorUnavailable
    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import PlannerConfig
    from iann_mppi_ros.core.predictor import PredictionContext
    from iann_mppi_ros.predictors import make_predictor
    from iann_mppi_ros.ros.service_predictor import ServicePolicy, ServicePredictor
    from iann_mppi_ros.tools.stack.processes import shipped_params
    from sim_node import messages

    stack.start("predictor_node", "predictor_node",
                {"model": args.model, "broadcast_non_interactive": False,
                 "warmup_candidates": args.samples,
                 "publish_plan_predictions": False, "torch_threads": args.threads},
                params_file=shipped_params("predictor_node"))
    obs = _observations(1, args.samples)[0]
    node = rclpy.create_node("bench_ros_sim", context=context)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    road_pub = node.create_publisher(RoadGeometryMsg, "road_geometry", latched)
    state_pub = node.create_publisher(TrafficState, "traffic_state", 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    client = ServicePredictor("predict_batch", context=context,
                              policy=ServicePolicy("wait", 2.0))
    if not client.wait_for_service(60.0):
        raise RuntimeError("predictor_node did not come up:\n" + stack.processes[-1].log_tail())
    deadline = time.monotonic() + 30.0
    while state_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    road_pub.publish(messages.road_geometry(obs.road, 0.0, "map", obs.reference_speed))
    state_pub.publish(messages.traffic_state(obs, 0.0, "map"))

    config = PlannerConfig(device="cpu")
    planner = IannMppiPlanner(config)
    selected = planner.select_vehicles(obs)
    ctx = PredictionContext(
        ego_history=torch.as_tensor(obs.ego_history, dtype=torch.float32),
        vehicle_history=torch.as_tensor(obs.vehicle_history[selected], dtype=torch.float32),
        vehicle_size=torch.as_tensor(obs.vehicle_size[selected], dtype=torch.float32),
        ego_size=obs.ego_size, road=obs.road, dt=config.dt,
        vehicle_ids=tuple(int(i) for i in obs.vehicle_ids[selected]), step=obs.step)
    controls = 0.05 * torch.randn(args.samples, config.horizon, 2,
                                  generator=torch.Generator().manual_seed(0))
    ego = bicycle_rollout(ctx.ego_history[-1], controls, config.dt, config.bicycle)
    futures = ego[:, : config.prediction_horizon].contiguous()

    model = make_predictor(args.model)
    junk = JunkRequests(context, args.junk_hz, args.junk_kind, args.samples) \
        if args.junk_hz > 0 else None
    local, remote, server = [], [], []
    failed = 0  # calls not answered within the client's 2 s (or refused while it backs off)
    answer = None
    try:
        for i in range(args.warmup + args.calls):
            t0 = time.perf_counter()
            reference = model.predict(ctx, futures)
            reference = reference.contiguous()  # what an interactive model materializes
            t1 = time.perf_counter()
            try:
                answer = client.predict(ctx, futures)
            except PredictorUnavailable:
                failed += 1
                continue
            t2 = time.perf_counter()
            if i >= args.warmup:
                local.append(1e3 * (t1 - t0))
                remote.append(1e3 * (t2 - t1))
                server.append(client.last_inference_ms)
    finally:
        if junk is not None:
            junk.close()
    if answer is None or not remote:
        raise RuntimeError(f"predictor_node answered none of {args.warmup + args.calls} calls")
    max_error = float((answer - reference).abs().max())
    payload = 4 * (futures.numel() + reference.numel())
    client.close()
    executor.shutdown()
    node.destroy_node()
    result = {"K": args.samples, "N": ctx.num_vehicles, "H_pred": config.prediction_horizon,
              "payload_bytes": payload, "model": args.model, "max_abs_error": max_error,
              "junk_hz": args.junk_hz, "junk_requests_sent": junk.sent if junk else 0,
              "failed_calls": failed,
              "in_process": _summary(local), "round_trip": _summary(remote),
              "server_side": _summary(server)}
    result["added_ms"] = result["round_trip"]["median_ms"] - result["in_process"]["median_ms"]
    return result


def bench_lockstep(args: argparse.Namespace, stack: Any, context: Any) -> dict[str, Any]:
    """state published -> command received, with planner_node in its own process."""
    import rclpy
    from iann_mppi_msgs.msg import ControlCommand, PlannerDiagnostics, TrafficState
    from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from iann_mppi_ros.core.planner import IannMppiPlanner
    from iann_mppi_ros.core.planner_config import load_planner_config
    from iann_mppi_ros.predictors import make_predictor
    from iann_mppi_ros.tools.paths import default_params
    from iann_mppi_ros.tools.stack.processes import shipped_params
    from sim_node import messages
    from sim_node.config import SimConfig
    from sim_node.world import TrafficWorld

    overrides: dict[str, Any] = {"planner.device": "cpu",
                                 "planner.sampling.num_samples": args.samples,
                                 "predictor.mode": args.predictor_mode,
                                 "node.torch_threads": args.threads}
    if args.predictor_mode == "service":
        stack.start("predictor_node", "predictor_node",
                    {"model": args.model, "torch_threads": args.threads,
                     "warmup_candidates": args.samples},
                    params_file=shipped_params("predictor_node"))
    else:
        overrides["predictor.model"] = args.model
    stack.start("planner_node", "planner_node", overrides,
                params_file=shipped_params("planner_node"))

    node = rclpy.create_node("bench_ros_lockstep", context=context)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    road_pub = node.create_publisher(RoadGeometryMsg, "road_geometry", latched)
    state_pub = node.create_publisher(TrafficState, "traffic_state", reliable)
    received: dict[int, tuple[float, ControlCommand]] = {}
    solve_ms: list[float] = []
    node.create_subscription(PlannerDiagnostics, "planner_diagnostics",
                             lambda m: solve_ms.append(m.solve_time_ms), reliable)
    node.create_subscription(ControlCommand, "control_command",
                             lambda m: received.setdefault(m.step, (time.perf_counter(), m)),
                             reliable)
    if args.subscribe_outputs:
        from nav_msgs.msg import Path as PathMsg
        from visualization_msgs.msg import MarkerArray

        # Raw bytes, like bag_recorder: the planner pays for building and sending them; this
        # process does not deserialize on the simulator's critical path.
        node.create_subscription(PathMsg, "planned_path", lambda m: None, reliable, raw=True)
        node.create_subscription(MarkerArray, "planner_markers", lambda m: None, reliable,
                                 raw=True)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    wanted = 2 if args.predictor_mode == "service" else 1
    deadline = time.monotonic() + 60.0
    while (state_pub.get_subscription_count() < wanted
           or node.count_publishers("control_command") == 0) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if stack.failed():
            raise RuntimeError("a node failed:\n" + stack.failed()[0].log_tail())
    if args.predictor_mode == "service":
        from iann_mppi_ros.node_config.planner_node import load_planner_node_config
        from iann_mppi_ros.nodes.predictor_probe import wait_for_warm_predictor
        from iann_mppi_ros.ros.service_predictor import ServicePolicy, ServicePredictor

        probe = ServicePredictor("predict_batch", context=context, node_name="bench_ros_probe",
                                 policy=ServicePolicy("wait", 60.0))
        try:
            wait_for_warm_predictor(probe, load_planner_node_config(
                shipped_params("planner_node"), overrides), 60.0)
        finally:
            probe.close()

    # The reference: the same planner and model in this process on the same observations,
    # each planned right after its lockstep step (the node is idle then), so both see the
    # same machine state even when another job's load changes during the run.
    config = load_planner_config(default_params("planner.yaml"),
                                 {"device": "cpu", "sampling": {"num_samples": args.samples}})
    planner = IannMppiPlanner(config, make_predictor(args.model))
    plan_times: list[float] = []

    world = TrafficWorld(SimConfig())
    seed, total = 0, args.warmup + args.steps
    latencies: list[float] = []
    observations = []
    statuses: dict[int, int] = {}
    while len(observations) < total:
        obs = world.reset(seed, "probabilistic")
        road_pub.publish(messages.road_geometry(world.road, 0.0, "map", obs.reference_speed))
        time.sleep(0.2)  # the road (a different topic) first
        status = world.status
        while not status.done and len(observations) < total:
            observations.append(obs)
            received.clear()
            t0 = time.perf_counter()
            state_pub.publish(messages.traffic_state(obs, status.time, "map"))
            limit = time.monotonic() + 5.0
            while obs.step not in received and time.monotonic() < limit:
                executor.spin_once(timeout_sec=0.01)
            if obs.step not in received:
                raise RuntimeError(f"no command for step {obs.step}")
            t1, command = received[obs.step]
            statuses[command.status] = statuses.get(command.status, 0) + 1
            if obs.step == 0:
                planner.reset()
            t2 = time.perf_counter()
            planner.plan(obs)
            t3 = time.perf_counter()
            if len(observations) > args.warmup:
                latencies.append(1e3 * (t1 - t0))
                plan_times.append(1e3 * (t3 - t2))
            obs, status = world.step((command.steering_angle, command.acceleration))
        seed += 1
    executor.shutdown()
    node.destroy_node()
    result = {"K": args.samples, "predictor_mode": args.predictor_mode, "model": args.model,
              "outputs_subscribed": args.subscribe_outputs,
              "latency": _summary(latencies), "in_process_plan": _summary(plan_times),
              "node_solve_time": _summary(solve_ms[args.warmup:] or [float("nan")]),
              "command_status_counts": statuses}
    result["ratio"] = result["latency"]["median_ms"] / result["in_process_plan"]["median_ms"]
    return result


def bench_realtime(args: argparse.Namespace, stack: Any, context: Any) -> dict[str, Any]:
    """Realtime service mode: how many of the planner's commands were predictor fallbacks."""
    import rclpy
    from iann_mppi_msgs.msg import ControlCommand
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from iann_mppi_ros.node_config.planner_node import load_planner_node_config
    from iann_mppi_ros.nodes.predictor_probe import wait_for_warm_predictor
    from iann_mppi_ros.ros.service_predictor import ServicePolicy, ServicePredictor
    from iann_mppi_ros.tools.stack.processes import shipped_params

    stack.start("predictor_node", "predictor_node",
                {"model": args.model, "torch_threads": args.threads,
                 "warmup_candidates": args.samples},
                params_file=shipped_params("predictor_node"))
    overrides: dict[str, Any] = {"planner.device": "cpu",
                                 "planner.sampling.num_samples": args.samples,
                                 "predictor.mode": "service", "node.mode": "realtime",
                                 "node.torch_threads": args.threads}
    stack.start("planner_node", "planner_node", overrides,
                params_file=shipped_params("planner_node"))
    node = rclpy.create_node("bench_ros_realtime", context=context)
    statuses: dict[int, int] = {}

    def count(msg: ControlCommand) -> None:
        statuses[int(msg.status)] = statuses.get(int(msg.status), 0) + 1

    node.create_subscription(ControlCommand, "control_command", count,
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    probe = ServicePredictor("predict_batch", context=context, node_name="bench_ros_probe",
                             policy=ServicePolicy("wait", 60.0))
    try:
        if not probe.wait_for_service(120.0):
            raise RuntimeError("predictor_node did not come up:\n"
                               + stack.processes[0].log_tail())
        wait_for_warm_predictor(probe, load_planner_node_config(
            shipped_params("planner_node"), overrides), 60.0)
    finally:
        probe.close()
    junk = JunkRequests(context, args.junk_hz, args.junk_kind, args.samples) \
        if args.junk_hz > 0 else None
    sim = stack.start("sim_node", "sim_node",
                      {"mode": "realtime", "num_episodes": args.episodes, "seed": 0,
                       "behavior": "probabilistic", "min_subscribers": 2 + (junk is not None
                                                                            and args.junk_kind
                                                                            == "latest"),
                       "wait_for_peers_s": 60.0},
                      params_file=shipped_params("sim_node"))
    try:
        while sim.returncode is None:
            executor.spin_once(timeout_sec=0.05)
            if [p for p in stack.failed() if p is not sim]:
                raise RuntimeError("a node failed:\n" + stack.failed()[0].log_tail())
        for _ in range(10):
            executor.spin_once(timeout_sec=0.05)
    finally:
        if junk is not None:
            junk.close()
        executor.shutdown()
        node.destroy_node()
    total = sum(statuses.values())
    predictor = statuses.get(ControlCommand.STATUS_FALLBACK_PREDICTOR, 0)
    return {"K": args.samples, "model": args.model, "episodes": args.episodes,
            "junk_hz": args.junk_hz, "junk_kind": args.junk_kind,
            "junk_requests_sent": junk.sent if junk else 0, "commands": total,
            "command_status_counts": statuses, "predictor_fallbacks": predictor,
            "predictor_fallback_share": predictor / total if total else float("nan")}


def run(args: argparse.Namespace) -> int:
    import os

    import rclpy
    import torch
    from rclpy.context import Context

    from iann_mppi_ros.tools.stack.processes import Stack

    if args.json:  # refused before hours of measuring, not after
        claim_output(args.json, kind="file", force=args.force)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    stack = Stack(log_dir=args.out, fastdds_profile=args.profile)
    os.environ.update({k: v for k, v in stack.env().items()
                       if k in ("ROS_DOMAIN_ID", "ROS_LOG_DIR", "FASTRTPS_DEFAULT_PROFILES_FILE")})
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    results: dict[str, Any] = {"profile": str(args.profile) if args.profile else None,
                               "threads": args.threads}
    try:
        for what in [w for w in args.what.split(",") if w]:
            bench = {"predict": bench_predict, "lockstep": bench_lockstep,
                     "realtime": bench_realtime}[what]
            results[what] = bench(args, stack, context)
            stack.stop_all()
            stack.processes.clear()
            print(json.dumps({what: results[what]}, indent=2), flush=True)
    finally:
        stack.stop_all()
        context.try_shutdown()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
