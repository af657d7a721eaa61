"""``iann-mppi multi``: N merge stacks side by side on one ROS graph, one per namespace.

Vehicle ``k`` (1..N) runs in namespace ``/car<k>``: its own ``sim_node`` (episode seed
``seed + k - 1``) and ``planner_node`` (predictions in process, ``--predictor``, default
constant velocity: N PredictBatch servers would not add anything this tool checks), as
separate processes in one ROS domain, with one ``bag_recorder`` at the root recording every
topic. The planners start unconfigured (autostart off); this tool configures each, then
activates each, through their lifecycle services before any simulator starts. What keeps the
stacks apart:

- **Topics and services**: every relative name resolves under the namespace
  (``/car1/traffic_state``, ``/car2/control_command``, ``/car2/predict_batch``).
- **One clock source**: ``/clock`` is car1's simulator's, the one source of ROS time on the
  graph. Every other stack's nodes run with ``-r /clock:=/car<k>/clock``: their simulator
  publishes its clock there, and their ``use_sim_time`` (if set) follows it. Each simulator's
  clock keeps running across its episodes, so neither ``/clock`` nor any ``/car<k>/clock``
  ever runs backwards (two simulators on one ``/clock`` did: their episodes interleave).
- **Frames**: one shared fixed frame ``map``; each ego is ``car<k>/ego`` (``/tf``: ``map ->
  car<k>/ego``, ``ego_odom``'s child frame) and each stack's markers carry the prefix in their
  namespaces (``car1/vehicles``), on the stack's own marker topics.

Lockstep: each simulator waits for its own planner, so the outcome of vehicle k equals the
headless episode with its seed (``iann-mppi demo --headless --seed ...``) whatever the others
do. A stack that fails (its planner or simulator exits before its episode ends) is reported as
what it is, its simulator left running (it applies its lockstep fallback when no command
comes) until the healthy stacks have finished their episodes: a failure of one never ends
another's episode. Exit code 0 when every stack finished and exited cleanly, 1 otherwise.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from iann_mppi_ros.predictors import available_predictors

BEHAVIORS = ["probabilistic", "uncooperative", "cooperative"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("multi", help="N namespaced merge stacks side by side, one bag",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicles", type=int, default=2, help="number of stacks (car1..carN)")
    p.add_argument("--behavior", default="probabilistic", choices=BEHAVIORS)
    p.add_argument("--predictor", default="cv", choices=available_predictors(),
                   help="each planner's in-process predictor")
    p.add_argument("--seed", type=int, default=0, help="car<k> runs episode seed + k - 1")
    p.add_argument("--time-limit", type=float, default=None, help="episode time limit [s]")
    p.add_argument("--planner-set", action="append", default=[], metavar="KEY=VALUE",
                   help="planner_node parameter for every stack (repeatable)")
    p.add_argument("--out", type=Path, default=Path("out/multi"), help="logs folder")
    p.add_argument("--bag-dir", type=Path, default=Path("bags"), help="where the bag goes")
    p.add_argument("--no-bag", action="store_true", help="do not record a bag")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this long [s]")
    p.set_defaults(func=run)


def namespaces(count: int) -> list[str]:
    return [f"/car{k}" for k in range(1, count + 1)]


def clock_remap(index: int, namespace: str) -> dict[str, str]:
    """The first stack owns ``/clock``; the others publish (and follow) ``<ns>/clock``."""
    return {} if index == 0 else {"/clock": f"{namespace}/clock"}


@dataclass
class VehicleRun:
    namespace: str
    seed: int
    statuses: list[Any] = field(default_factory=list)
    failure: str | None = None  # which of its processes exited before its episode's end

    @property
    def final(self) -> Any | None:
        return next((s for s in reversed(self.statuses) if s.done), None)

    @property
    def label(self) -> str:
        return self.namespace.strip("/")


@dataclass
class MultiRun:
    vehicles: list[VehicleRun]
    codes: dict[str, int]
    bag: Path | None
    log_dir: Path
    wall_s: float = 0.0
    problem: str | None = None  # why the simulators were not started

    @property
    def clean(self) -> bool:
        return (self.problem is None
                and all(v.final is not None and v.failure is None for v in self.vehicles)
                and set(self.codes.values()) <= {0})


def _failure(vehicle: VehicleRun, planner: Any, sim: Any) -> str | None:
    """Why ``vehicle``'s stack cannot finish its episode, if it cannot: its planner gone while
    its simulator runs, or its simulator exiting with an error."""
    last = vehicle.statuses[-1].step if vehicle.statuses else None
    at = f" at step {last}" if last is not None else " before its first step"
    if planner.returncode is not None and sim.returncode is None:
        return f"{planner.name} exited with code {planner.returncode}{at}"
    if sim.returncode not in (None, 0):
        return f"{sim.name} exited with code {sim.returncode}{at}"
    return None


def run_stacks(count: int, *, behavior: str = "probabilistic", predictor: str = "cv",
               seed: int = 0, time_limit: float | None = None,
               planner_overrides: dict[str, Any] | None = None, log_dir: Path,
               bag: Path | None = None, timeout_s: float = 600.0,
               domain_id: int | None = None,
               on_spin: Callable[[Any, list[VehicleRun]], None] | None = None) -> MultiRun:
    """Run ``count`` stacks to the end of one episode each (see the module docstring).
    ``on_spin(stack, vehicles)`` is called between spins while the episodes run (a test's
    fault injection: it may stop a process)."""
    import rclpy
    from rclpy.context import Context

    from iann_mppi_ros.ros.lifecycle import LifecycleError
    from iann_mppi_ros.tools.paths import default_params
    from iann_mppi_ros.tools.stack.monitor import Monitor
    from iann_mppi_ros.tools.stack.processes import (
        AUTOSTART_OFF,
        RECORDER_NODE,
        Stack,
        bring_up_managed,
        fastdds_profile,
        shipped_params,
    )

    if count < 1:
        raise ValueError("--vehicles must be at least 1")
    stack = Stack(log_dir=log_dir, fastdds_profile=fastdds_profile())
    if domain_id is not None:
        stack.domain_id = domain_id
    vehicles = [VehicleRun(ns, seed + i) for i, ns in enumerate(namespaces(count))]
    context = Context()
    rclpy.init(context=context, domain_id=stack.domain_id)
    # Its traffic_state subscriptions are counted among each simulator's min_subscribers:
    # step 0 waits for this monitor too. No predictor service: the planners predict in process.
    monitor = Monitor(context, service_name=None, namespaces=[v.namespace for v in vehicles],
                      node_name="multi_monitor")
    for vehicle in vehicles:
        vehicle.statuses = monitor.statuses_by_namespace[vehicle.namespace]
    spin = monitor.spin

    start = time.monotonic()
    sims = []
    planners = []
    problem = None
    try:
        if bag is not None:
            stack.start("bag_recorder", RECORDER_NODE, {"output": str(bag)},
                        params_file=default_params("bag_recorder.yaml"))
        for i, vehicle in enumerate(vehicles):
            label = vehicle.label
            overrides = {"predictor.mode": "inprocess", "predictor.model": predictor,
                         "planner.seed": vehicle.seed, "node.torch_threads": 1,
                         **(planner_overrides or {}), **AUTOSTART_OFF["planner_node"]}
            planners.append(stack.start(
                "planner_node", "planner_node", overrides,
                params_file=shipped_params("planner_node"), namespace=vehicle.namespace,
                remaps=clock_remap(i, vehicle.namespace), label=f"{label}.planner_node"))
        # Managed planners: each configured, then each activated.
        try:
            bring_up_managed(monitor.node, monitor.spin_once, stack,
                             [f"{v.namespace}/planner_node" for v in vehicles],
                             timeout_s=min(300.0, timeout_s))
        except LifecycleError as err:
            problem = str(err)
        # Every planner up, and with a bag the recorder subscribed to its outputs, before any
        # simulator starts: a lockstep episode can be over within a second.
        deadline = time.monotonic() + min(120.0, timeout_s)
        while problem is None and not monitor.ready(1, recorded=bag is not None):
            spin(0.1)
            if stack.failed() or time.monotonic() > deadline:
                failed = stack.failed()
                problem = (f"{failed[0].name} exited before the episodes" if failed else
                           "the planners did not subscribe to traffic_state and publish their "
                           "outputs" + (" (subscribed by the recorder)" if bag is not None
                                        else "") + f" within {deadline - start:.0f} s")
                break
        for i, vehicle in enumerate(vehicles if problem is None else []):
            label = vehicle.label
            sim_overrides: dict[str, Any] = {
                "mode": "lockstep", "num_episodes": 1, "seed": vehicle.seed,
                "behavior": behavior, "min_subscribers": 3 if bag is not None else 2,
                "wait_for_peers_s": 60.0}
            if time_limit is not None:
                sim_overrides["scenario.episode.time_limit"] = time_limit
            sims.append(stack.start("sim_node", "sim_node", sim_overrides,
                                    params_file=shipped_params("sim_node"),
                                    namespace=vehicle.namespace,
                                    remaps=clock_remap(i, vehicle.namespace),
                                    label=f"{label}.sim_node"))
        # Until every healthy stack's simulator has ended its episode: a failed stack's
        # simulator keeps running (its lockstep fallback), the others are not stopped for it.
        stacks = list(zip(vehicles, planners, sims, strict=False))
        while True:
            spin(0.1)
            if on_spin is not None:
                on_spin(stack, vehicles)
            for vehicle, planner, sim in stacks:
                if vehicle.failure is None:
                    vehicle.failure = _failure(vehicle, planner, sim)
            running = [v for v, _, sim in stacks if v.failure is None and sim.returncode is None]
            if not running or time.monotonic() - start > timeout_s:
                break
        spin(0.5)  # the last statuses
    finally:
        codes = stack.stop_all()
        monitor.close()
        context.try_shutdown()
    return MultiRun(vehicles, codes, bag, stack.log_dir, time.monotonic() - start, problem)


def report_lines(result: MultiRun) -> list[str]:
    """Each vehicle's outcome (a failed stack's: what failed and how far its simulator got,
    with its fallbacks) and each process that exited with an error."""
    lines = [f"  no episode ran: {result.problem}"] if result.problem is not None else []
    for vehicle in result.vehicles:
        final, head = vehicle.final, f"  {vehicle.namespace} (seed {vehicle.seed})"
        if final is None or vehicle.failure is not None:
            last = vehicle.statuses[-1] if vehicle.statuses else None
            progress = "" if last is None else (
                f"; its simulator reached step {last.step} with {last.sim_fallback_steps} "
                f"lockstep fallback steps (no command in time) and {last.planner_fallback_steps}"
                f" planner fallback steps")
            ended = " (its episode ended)" if final is not None else ""
            lines.append(f"{head}: FAILED{ended}: {vehicle.failure or 'did not finish'}"
                         f"{progress}")
            continue
        merge = f"{final.merge_time:.1f} s" if math.isfinite(final.merge_time) else "-"
        lines.append(f"{head}: {final.termination_reason}; merged: {final.merged}; merge time: "
                     f"{merge}; collision: {final.collided}; {final.step} steps; fallbacks: "
                     f"planner {final.planner_fallback_steps}, simulator "
                     f"{final.sim_fallback_steps}")
    for name, code in result.codes.items():
        if code != 0:
            lines.append(f"  {name} exited with {code} (log: {result.log_dir / (name + '.log')})")
    return lines


def clock_runs_backwards(times: list[float]) -> int:
    """How often a clock sequence goes back."""
    return sum(1 for a, b in zip(times, times[1:], strict=False) if b < a)


def bag_clock_report(bag: Path, count: int) -> list[str]:
    """One line per clock topic of the bag: messages, span and how often it ran backwards; a
    clock topic the bag does not hold, or a bag that cannot be read, is said so."""
    from iann_mppi_ros.bag import BagError, open_bag, read_bag

    topics = ["/clock", *(f"{ns}/clock" for ns in namespaces(count)[1:])]
    try:
        recorded = set(open_bag(bag).types)
        present = [t for t in topics if t in recorded]
        clocks: dict[str, list[float]] = {t: [] for t in present}
        for m in read_bag(bag, topics=present) if present else []:
            clocks[m.topic].append(m.msg.clock.sec + 1e-9 * m.msg.clock.nanosec)
    except BagError as err:
        return [f"  no clock report: {err}"]
    lines = []
    for topic in topics:
        if topic not in clocks:
            lines.append(f"  {topic}: not in the bag (no clock recorded)")
            continue
        times = clocks[topic]
        span = f"{times[0]:.1f}-{times[-1]:.1f} s" if times else "-"
        lines.append(f"  {topic}: {len(times)} messages, {span}, ran backwards "
                     f"{clock_runs_backwards(times)} times")
    return lines


def run(args: argparse.Namespace) -> int:
    from iann_mppi_ros.core.config import parse_assignments
    from iann_mppi_ros.tools.stack.processes import executable

    record = not args.no_bag and executable("bag_recorder") is not None
    stamp = dt.datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
    bag = args.bag_dir / f"multi_{args.vehicles}_{args.behavior}_seed{args.seed}_{stamp}" \
        if record else None
    print(f"iann-mppi multi: {args.vehicles} stacks ({', '.join(namespaces(args.vehicles))}): "
          f"sim_node + planner_node ('{args.predictor}' in process) each"
          f"{', one bag_recorder' if record else ''}; /clock from car1's simulator")
    result = run_stacks(args.vehicles, behavior=args.behavior, predictor=args.predictor,
                        seed=args.seed, time_limit=args.time_limit,
                        planner_overrides=parse_assignments(args.planner_set),
                        log_dir=args.out / "logs", bag=bag, timeout_s=args.timeout)
    for line in report_lines(result):
        print(line)
    if bag is not None:
        print(f"  bag: {bag}")
        for line in bag_clock_report(bag, args.vehicles):
            print(line)
    print(f"  {result.wall_s:.1f} s wall; logs in {result.log_dir}")
    return 0 if result.clean else 1
