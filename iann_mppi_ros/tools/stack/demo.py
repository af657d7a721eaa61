"""``iann-mppi demo``: one closed-loop merge episode, summarized, with a bag and a PNG of it.

Default: the ROS node stack as separate processes, the way a user runs it. ``bag_recorder``
(when installed), ``predictor_node`` (the chosen model) and ``planner_node`` (predictions
through the PredictBatch service) start first, in the user's ``ROS_DOMAIN_ID`` when it is set
(so a tool on that domain can watch them) or else in a domain picked for the run (the first
line says which), with the Fast DDS shared-memory profile ``params/fastdds_shm.xml``. The two
managed nodes start unconfigured (autostart off) and the demo configures, then activates them,
predictor_node first, as the launch file's ``lifecycle_manager`` does; once the
planner and the predictor serve and a full-size PredictBatch (the planner's K, N, H_pred) has
come back warm through the real service (``predictor_probe.wait_for_warm_predictor``),
``sim_node`` runs one lockstep episode (probabilistic IDM, seed 0 by default) and exits. Then
every node gets SIGINT (SIGTERM, SIGKILL if it hangs), and the summary is printed. Its first
line says whether any command was a fallback (the simulator's counts in the last
``episode_status``); a run with any exits 1, since it is not a run of the chosen predictor.
Then: merged, merge time, collision, steps, mean planning step time and the command statuses
(from ``planner_diagnostics``, received by this process), the bag and its topics. The PNG is
written by sim_node itself (``plot_dir``: ``sim_node.plot.render_episode`` of the exact episode
log). Node logs: ``<out>/logs``.

``--headless``: the planner driving the simulator in this one process (no ROS transport).
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import statistics
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from iann_mppi_ros.output_path import EXIT_REFUSED
from iann_mppi_ros.predictors import available_predictors
from iann_mppi_ros.tools.stack.monitor import Monitor
from iann_mppi_ros.tools.stack.processes import (
    AUTOSTART_OFF,
    MAX_DOMAIN_ID,
    RECORDER_NODE,
    Stack,
    bring_up_managed,
    executable,
    fastdds_profile,
    shipped_params,
    unique_domain_id,
)

BEHAVIORS = ["probabilistic", "uncooperative", "cooperative"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run one closed-loop merge episode and summarize it",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--headless", action="store_true",
                   help="planner and simulator in this process, no ROS")
    p.add_argument("--behavior", default="probabilistic", choices=BEHAVIORS)
    p.add_argument("--predictor", default="student", choices=available_predictors())
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", choices=["auto", "cpu", "cuda"],
                   help="planner and predictor device")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads per process (0 = torch's default, one per core)")
    p.add_argument("--time-limit", type=float, default=None, help="episode time limit [s]")
    p.add_argument("--planner-params", type=Path, default=None)
    p.add_argument("--sim-params", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument("--bag-dir", type=Path, default=Path("bags"), help="where the bag goes")
    p.add_argument("--no-bag", action="store_true", help="do not record a bag")
    p.add_argument("--no-shm-profile", action="store_true",
                   help="default Fast DDS transports instead of params/fastdds_shm.xml")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this long [s]")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_headless(args) if args.headless else run_stack(args)


# -- headless -----------------------------------------------------------------------------------
def run_headless(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from iann_mppi_ros.closed_loop import run_episode
    from iann_mppi_ros.planning import planner_from_params
    from iann_mppi_ros.tools.paths import default_params
    from sim_node.config import load_sim_node_config
    from sim_node.plot import render_episode
    from sim_node.world import TrafficWorld

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    try:  # everything a user can get wrong, refused in one line before the episode
        sim = load_sim_node_config(args.sim_params or default_params("sim.yaml"))
        scenario = sim.scenario
        if args.time_limit is not None:
            scenario = dataclasses.replace(scenario, episode=dataclasses.replace(
                scenario.episode, time_limit=args.time_limit))
        world = TrafficWorld(scenario)
        # ConfigError (a bad key), WeightsError (tampered or unsafe weights), ValueError (a
        # horizon the predictor cannot serve), RuntimeError (device cuda without a GPU). In
        # process whatever the file's predictor.mode: there is no predictor_node here.
        planner = planner_from_params(
            args.planner_params or default_params("planner.yaml"),
            {"planner": {"device": args.device},
             "predictor": {"model": args.predictor, "mode": "inprocess"}})
        planner_config = planner.config
    except (ValueError, RuntimeError) as err:
        print(f"iann-mppi demo: error: {err}", file=sys.stderr)
        return EXIT_REFUSED
    print("iann-mppi demo --headless: planner + simulator in one process (no ROS transport)")
    print(f"  scenario: {args.behavior} IDM traffic, seed {args.seed}; predictor "
          f"'{args.predictor}'; K={planner_config.sampling.num_samples}, "
          f"H={planner_config.horizon}, device {planner.device}")
    start = time.perf_counter()
    episode = run_episode(world, planner, args.seed, args.behavior)
    wall = time.perf_counter() - start
    m = episode.metrics
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / f"episode_{args.behavior}_{args.predictor}_seed{args.seed}.png"
    render_episode(episode.log, png, title=f"{args.behavior} IDM, {args.predictor} predictor, "
                                           f"seed {args.seed}")
    merge = f"{m.merge_time:.1f} s" if not math.isnan(m.merge_time) else "-"
    # In process the predictor has no fallback: a failing model raises instead.
    print(f"  fallbacks: none; all {m.steps} commands were planned with '{args.predictor}' in "
          "process")
    print(f"  result: {episode.status.termination_reason}; merged: {m.success}; "
          f"merge time: {merge}; collision: {m.collision}")
    print(f"  {m.steps} steps ({m.steps * world.config.episode.dt:.1f} s simulated) in "
          f"{wall:.1f} s wall; mean planning step {episode.mean_plan_time_ms:.1f} ms")
    print(f"  mean |a| {m.mean_abs_acceleration:.3f} m/s^2, mean |steering rate| "
          f"{m.mean_abs_steering_rate:.4f} rad/s, mean planning cost {m.planning_cost:.2f}")
    print(f"  plot: {png}")
    return 0


# -- the node stack -----------------------------------------------------------------------------
def fallback_verdict(final: Any, predictor: str) -> tuple[str, bool]:
    """The summary's first line from the last EpisodeStatus, and whether any command was a
    fallback."""
    if final is None:
        return "  no verdict on fallbacks: the episode did not finish", True
    planner, cv, sim = (int(final.planner_fallback_steps), int(final.predictor_fallback_steps),
                        int(final.sim_fallback_steps))
    if planner + sim == 0:
        return (f"  fallbacks: none; all {final.step} commands were planned with "
                f"'{predictor}' through PredictBatch"), False
    return (f"  FALLBACKS: {planner + sim} of {final.step} commands were fallbacks (planner "
            f"{planner}, of them {cv} with constant velocity instead of '{predictor}'; "
            f"simulator {sim}): not a clean '{predictor}' run, exit code 1"), True


def _summary(monitor: Monitor, wall_s: float, png: Path, bag: Path | None,
             predictor: str) -> tuple[list[str], bool]:
    from iann_mppi_msgs.msg import ControlCommand

    final = next((s for s in reversed(monitor.statuses) if s.done), None)
    verdict, fell_back = fallback_verdict(final, predictor)
    lines = [verdict]
    if final is None:
        lines.append("  result: the episode did not finish")
    else:
        merge = f"{final.merge_time:.1f} s" if math.isfinite(final.merge_time) else "-"
        lines.append(f"  result: {final.termination_reason}; merged: {final.merged}; "
                     f"merge time: {merge}; collision: {final.collided}")
        lines.append(f"  {final.step} steps ({final.time:.1f} s simulated) in {wall_s:.1f} s "
                     "wall (the stack's start-up included)")
    planned = [d for d in monitor.diagnostics if d.status in (
        ControlCommand.STATUS_OK, ControlCommand.STATUS_FALLBACK_PREDICTOR)]
    if planned:
        solve = [d.solve_time_ms for d in planned]
        prediction = [d.prediction_time_ms for d in planned]
        lines.append(f"  planning step (planner_diagnostics, {len(planned)} steps): mean "
                     f"{statistics.fmean(solve):.1f} ms, median {statistics.median(solve):.1f} "
                     f"ms; of it prediction (PredictBatch round trip) mean "
                     f"{statistics.fmean(prediction):.1f} ms")
    counts: dict[int, int] = {}
    for d in monitor.diagnostics:
        counts[d.status] = counts.get(d.status, 0) + 1
    names = {ControlCommand.STATUS_OK: "ok",
             ControlCommand.STATUS_FALLBACK_STALE_STATE: "stale state",
             ControlCommand.STATUS_FALLBACK_INVALID_INPUT: "invalid input",
             ControlCommand.STATUS_FALLBACK_PREDICTOR: "cv fallback (predictor)"}
    lines.append("  command status: " + ", ".join(
        f"{names.get(k, k)} {v}" for k, v in sorted(counts.items())))
    lines.append(f"  plot: {png}" if png.exists() else f"  plot: missing ({png})")
    if bag is not None:
        try:
            from iann_mppi_ros.bag import open_bag

            info = open_bag(bag).info
            topics = ", ".join(f"{t.name} {t.message_count}" for t in
                               sorted(info.topics, key=lambda t: t.name))
            lines.append(f"  bag: {bag} ({info.message_count} messages: {topics})")
        except Exception as err:  # noqa: BLE001 - the summary reports, it does not fail
            lines.append(f"  bag: {bag} could not be read: {err}")
    return lines, fell_back


def demo_domain_id(environ: Mapping[str, str]) -> tuple[int, str]:
    """``(domain id, where it comes from)``: the user's ``ROS_DOMAIN_ID`` when it is set (a
    tool connected to that domain sees the demo), else a free one picked for this run.
    ValueError for a value that is no domain id Fast DDS can use."""
    value = environ.get("ROS_DOMAIN_ID", "").strip()
    if not value:
        return unique_domain_id(), "none set: picked for this run"
    if not value.isdigit() or int(value) > MAX_DOMAIN_ID:
        raise ValueError(f"ROS_DOMAIN_ID {value!r} is not a domain id from 0 to "
                         f"{MAX_DOMAIN_ID}; unset it to let the demo pick one")
    return int(value), "yours, from ROS_DOMAIN_ID"


def run_stack(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.context import Context

    from iann_mppi_ros.core.fallback_predictor import PredictorUnavailable
    from iann_mppi_ros.node_config.planner_node import load_planner_node_config
    from iann_mppi_ros.nodes.predictor_probe import describe, wait_for_warm_predictor
    from iann_mppi_ros.ros.lifecycle import LifecycleError
    from iann_mppi_ros.tools.paths import default_params

    try:
        domain_id, domain_source = demo_domain_id(os.environ)
    except ValueError as err:
        print(f"iann-mppi demo: error: {err}", file=sys.stderr)
        return EXIT_REFUSED
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    profile = None if args.no_shm_profile else fastdds_profile()
    stack = Stack(log_dir=out / "logs", domain_id=domain_id, fastdds_profile=profile)
    record = not args.no_bag and executable("bag_recorder") is not None
    stamp = dt.datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
    bag = (args.bag_dir / f"demo_{args.behavior}_{args.predictor}_seed{args.seed}_{stamp}"
           if record else None)
    png = out / f"episode000_{args.behavior}_seed{args.seed}.png"
    print(f"iann-mppi demo: sim_node, predictor_node, planner_node"
          f"{', bag_recorder' if record else ''} as separate processes "
          f"(ROS_DOMAIN_ID={stack.domain_id}, {domain_source}; Fast DDS profile: "
          f"{profile or 'default'})")
    if not args.no_bag and not record:
        print("  bag_recorder is not installed: no bag this time")
    print(f"  scenario: {args.behavior} IDM traffic, seed {args.seed}, lockstep; predictor "
          f"'{args.predictor}' through PredictBatch; logs in {stack.log_dir}")

    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    monitor = Monitor(context)
    start = time.monotonic()
    code = 0
    try:
        if record:
            stack.start("bag_recorder", RECORDER_NODE, {"output": str(bag)},
                        params_file=default_params("bag_recorder.yaml"))
        planner_overrides = {"predictor.mode": "service", "planner.device": args.device,
                             "planner.seed": args.seed, "node.torch_threads": args.threads}
        planner_params = args.planner_params or shipped_params("planner_node")
        planner_config = load_planner_node_config(planner_params, planner_overrides)
        # What the predictor shares with the planner (its history, horizon, frame, warm-up
        # size) comes from the planner's params file, as under the launch file.
        stack.start("predictor_node", "predictor_node",
                    {"model": args.predictor, "device": args.device,
                     "torch_threads": args.threads, "planner_params": str(planner_params),
                     **AUTOSTART_OFF["predictor_node"]},
                    params_file=shipped_params("predictor_node"))
        stack.start("planner_node", "planner_node",
                    {**planner_overrides, **AUTOSTART_OFF["planner_node"]},
                    params_file=planner_params)
        # Managed nodes: configured, then activated, predictor first (as the launch file's
        # lifecycle_manager does).
        try:
            bring_up_managed(monitor.node, monitor.spin_once, stack,
                             ["/predictor_node", "/planner_node"])
        except LifecycleError as err:
            return _abort(stack, str(err))
        print("  predictor_node and planner_node configured and active")
        # The recorder subscribes to a topic once it has a publisher: to the planner's outputs
        # before sim_node starts (waited for here), to sim_node's after; sim_node itself waits
        # for traffic_state's subscribers (planner, predictor, this monitor and the recorder)
        # before step 0.
        subscribers = 4 if record else 3
        deadline = time.monotonic() + 120.0
        while not monitor.ready(2, recorded=record):
            monitor.spin(0.1)
            if stack.failed() or time.monotonic() > deadline:
                return _abort(stack, "the planner and predictor did not come up" + (
                    ", or the recorder did not subscribe to the planner's outputs"
                    if record else ""))
        try:
            print("  " + describe(wait_for_warm_predictor(monitor.predictor, planner_config,
                                                          60.0), planner_config))
        except PredictorUnavailable as err:
            return _abort(stack, f"the predictor never answered a warm-up probe: {err}")
        sim_overrides: dict[str, Any] = {
            "mode": "lockstep", "num_episodes": 1, "seed": args.seed,
            "behavior": args.behavior, "min_subscribers": subscribers,
            "wait_for_peers_s": 30.0, "plot_dir": str(out)}
        if args.time_limit is not None:
            sim_overrides["scenario.episode.time_limit"] = args.time_limit
        sim = stack.start("sim_node", "sim_node", sim_overrides,
                          params_file=args.sim_params or shipped_params("sim_node"))
        while sim.returncode is None:
            monitor.spin(0.1)
            others = [p for p in stack.failed() if p is not sim]
            if others or time.monotonic() - start > args.timeout:
                return _abort(stack, f"{others[0].name} failed" if others else "timed out")
        monitor.spin(0.5)  # the last diagnostics
        if sim.returncode != 0:
            code = 1
            print(f"  sim_node exited with {sim.returncode}:\n{sim.log_tail()}")
    finally:
        codes = stack.stop_all()
        monitor.close()
        context.try_shutdown()
    wall = time.monotonic() - start
    for name, rc in codes.items():
        if rc != 0:
            code = 1
            print(f"  {name} exited with {rc} (log: {stack.log_dir / (name + '.log')})")
    lines, fell_back = _summary(monitor, wall, png, bag, args.predictor)
    for line in lines:
        print(line)
    return 1 if fell_back else code


def _abort(stack: Any, why: str) -> int:
    print(f"  aborted: {why}")
    for node in stack.processes:
        if node.returncode not in (None, 0):
            print(f"--- {node.name} exited with {node.returncode}; log tail:\n{node.log_tail()}")
    return 1
