"""``iann-mppi bench``: planning-step latency per predictor, against the pytorch-mppi peer.

Times full planning steps (spline prior, sampling, rollout, prediction, cost, update, up to the
command) in one process over the observations of real simulator episodes (probabilistic IDM,
the planner in the loop), after a warm-up; and the same steps followed by the executed plan's
evaluation (its rollout, predictions and cost breakdown: the diagnostics a node publishes after
the command). The peer, ``pytorch_mppi.MPPI``, gets the same kinematic bicycle dynamics and
the same non-risk running cost (every term of J but risk, with the steering-rate and jerk
terms fed by the previous action carried in its state), the same K, H, lambda and noise, on the
same observations. ``peer_ratio`` = peer median / our median with the constant-velocity
predictor and the risk term on: ours does strictly more work. ``peer_ratio_same_work`` times
our planner doing only what the peer does (no vehicles, hence no prediction and no safety
terms, no spline prior). Our planning step runs in torch's inference mode (no autograd
bookkeeping); the peer runs as its library ships it, and once more wrapped in inference mode
(``pytorch_mppi_inference_mode``, ``peer_ratio_peer_in_inference_mode``), so the share of the
ratio that any torch code could get that way is on record. Ours, the peer (both ways) and
ours-on-the-peer's-work take turns on every observation, so load from other jobs slows all
alike.

``--scenarios 1,4,8`` times the risk over sampled futures instead: the stochastic
student with ``planner.risk.samples`` = each S (the aggregate given by ``--aggregate``),
interleaved with the deterministic student on the same observations, and reports each
median and its ratio to the deterministic step.

``--modes`` times the two-mode planner instead (``planner.modes.enabled`` with the safety
combination given by ``--modes-safety``, the two-mode IDM ``idm_modes``), interleaved with the
single-future planner on the same IDM predictor (its yield future alone) and with the
single-future student, and reports each median and the two-mode step's ratio to both.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace
from pathlib import Path

import torch

from iann_mppi_ros.core.config import build_config, config_to_dict
from iann_mppi_ros.core.observation import Observation
from iann_mppi_ros.core.planner import IannMppiPlanner, resolve_device
from iann_mppi_ros.core.planner_config import (
    ModesConfig,
    PlannerConfig,
    RiskConfig,
    load_planner_config,
)
from iann_mppi_ros.output_path import claim_output
from iann_mppi_ros.predictors import available_predictors, make_predictor
from iann_mppi_ros.tools.bench.sweep import plot_sweep, run_sweep
from iann_mppi_ros.tools.bench.timers import (
    PeerTimer,
    PlannerTimer,
    collect_observations,
    interleaved,
    summarize,
    summarize_planner,
)
from iann_mppi_ros.tools.paths import default_params
from iann_mppi_ros.tools.provenance import cpu_model, git_revision, utc_now


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="planning-step latency per predictor and vs pytorch-mppi",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=60, help="timed steps per predictor (>= 50)")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    p.add_argument("--predictors", default=",".join(available_predictors()),
                   help=f"comma list from {available_predictors()}")
    p.add_argument("--device", default="cpu", choices=["auto", "cpu", "cuda"])
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    p.add_argument("--no-peer", action="store_true", help="skip the pytorch-mppi peer")
    p.add_argument("--params", type=Path, default=None, help="planner params file")
    p.add_argument("--json", type=Path, default=None, help="write results to this JSON file")
    p.add_argument("--force", action="store_true", help="replace an existing --json file")
    p.add_argument("--sweep", nargs="?", const="axes", choices=["axes", "full"], default=None,
                   help="time the step over K, N and H instead (axes: one axis at a time "
                        "around K=1500, N=5, H=17; full: every combination); --steps >= 10")
    p.add_argument("--plot", type=Path, default=None, help="--sweep: write a log-log plot")
    p.add_argument("--repeat", type=int, default=1,
                   help="--sweep: passes over the grid, each figure the median over them")
    p.add_argument("--scenarios", default=None, metavar="S,S,...",
                   help="time student_stochastic with planner.risk.samples = each S against "
                        "the deterministic student (e.g. 1,4,8)")
    p.add_argument("--aggregate", default="expectation",
                   choices=["expectation", "cvar", "worst"],
                   help="--scenarios: planner.risk.aggregate")
    p.add_argument("--modes", action="store_true",
                   help="time the two-mode planner (idm_modes, planner.modes.enabled) against "
                        "the single-future step (the same IDM, and the student)")
    p.add_argument("--modes-safety", default="expectation", choices=["expectation", "chance"],
                   help="--modes: planner.modes.safety")
    p.set_defaults(func=run)


def parse_scenarios(text: str) -> list[int]:
    """``"1,4,8"`` -> [1, 4, 8]; a SystemExit naming the bad item otherwise."""
    counts = []
    for item in text.split(","):
        try:
            counts.append(int(item))
        except ValueError:
            raise SystemExit(f"--scenarios: '{item}' is not an integer") from None
    if not counts or min(counts) < 1:
        raise SystemExit(f"--scenarios needs counts >= 1, got {text}")
    return counts


def run_scenarios(config: PlannerConfig, observations: list[Observation], warmup: int,
                  counts: list[int], aggregate: str) -> dict[str, object]:
    """The stochastic student at each S, interleaved with the deterministic student."""
    stochastic = make_predictor("student_stochastic")
    timers = [PlannerTimer(IannMppiPlanner(config, make_predictor("student")))]
    timers += [PlannerTimer(IannMppiPlanner(replace(config, risk=RiskConfig(
        samples=s, aggregate=aggregate, cvar_alpha=config.risk.cvar_alpha)), stochastic))
        for s in counts]
    times = interleaved(timers, observations, warmup)
    base = summarize_planner(times[0])
    _report("student", base)
    out: dict[str, object] = {"student": base, "aggregate": aggregate, "by_samples": {}}
    for s, result in zip(counts, times[1:], strict=True):
        summary = summarize_planner(result)
        summary["ratio_to_student"] = summary["median_ms"] / base["median_ms"]
        out["by_samples"][str(s)] = summary  # type: ignore[index]
        _report(f"S={s}", summary)
        print(f"{'':>12}  {summary['ratio_to_student']:.2f}x the deterministic student")
    return out


def run_modes(config: PlannerConfig, observations: list[Observation], warmup: int,
              safety: str) -> dict[str, object]:
    """The two-mode step, interleaved with the single-future step on the same IDM predictor
    (modes off: its yield future alone) and with the single-future student."""
    idm = make_predictor("idm_modes")
    two_mode = replace(config, modes=ModesConfig(True, safety, config.modes.chance_epsilon))
    single = replace(config, modes=ModesConfig(False))
    timers = [PlannerTimer(IannMppiPlanner(single, idm)),
              PlannerTimer(IannMppiPlanner(single, make_predictor("student"))),
              PlannerTimer(IannMppiPlanner(two_mode, idm))]
    times = interleaved(timers, observations, warmup)
    out: dict[str, object] = {"safety": safety}
    for name, result in zip(("idm_single", "student", "idm_modes"), times, strict=True):
        out[name] = summarize_planner(result)
        _report(name, out[name])  # type: ignore[arg-type]
    modes = out["idm_modes"]["median_ms"]  # type: ignore[index]
    for base in ("idm_single", "student"):
        ratio = modes / out[base]["median_ms"]  # type: ignore[index]
        out[f"ratio_to_{base}"] = ratio
        print(f"{'':>12}  two-mode step {ratio:.2f}x the single-future {base} step")
    return out


def _report(name: str, result: dict) -> None:
    print(f"{name:>12}: median {result['median_ms']:.2f} ms, p95 {result['p95_ms']:.2f} ms; "
          f"with the executed plan's evaluation {result['with_diagnostics']['median_ms']:.2f} ms",
          flush=True)


def run(args: argparse.Namespace) -> int:
    # The revision measured, read before the outputs are claimed: replacing a committed result
    # file (--force) would otherwise mark the run "-dirty" by its own output.
    revision = git_revision()
    if args.json:  # refused before hours of measuring, not after
        claim_output(args.json, kind="file", force=args.force)
    if args.steps < (10 if args.sweep else 50):
        raise SystemExit(f"--steps must be >= {10 if args.sweep else 50}")
    if args.plot and not args.sweep:
        raise SystemExit("--plot needs --sweep")
    if args.plot:
        claim_output(args.plot, kind="file", force=args.force)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    config = load_planner_config(args.params or default_params("planner.yaml"),
                                 {"device": args.device})
    device = resolve_device(args.device)
    observations = collect_observations(
        load_planner_config(args.params or default_params("planner.yaml"), {"device": "cpu"}),
        args.warmup + args.steps)
    load_before = os.getloadavg()
    if args.modes:
        results = {"modes": run_modes(config, observations, args.warmup, args.modes_safety)}
        results["meta"] = _meta(config, device, load_before, revision)
        _write(args, results)
        return 0
    if args.scenarios:
        results = {"scenarios": run_scenarios(config, observations, args.warmup,
                                              parse_scenarios(args.scenarios), args.aggregate)}
        results["meta"] = _meta(config, device, load_before, revision)
        _write(args, results)
        return 0
    if args.sweep:

        results: dict[str, object] = run_sweep(config, device, observations, args.warmup,
                                               args.sweep, with_peer=not args.no_peer,
                                               passes=max(1, args.repeat))
        results["meta"] = _meta(config, device, load_before, revision)
        _write(args, results)
        if args.plot:
            meta = results["meta"]
            plot_sweep(results, args.plot,
                       f"iann-mppi bench --sweep {args.sweep}: {meta['machine']}, "
                       f"{meta['torch_threads']} thread(s), {meta['device']}, "
                       f"git {meta['git_revision']}, {meta['date']}, "
                       f"load {meta['load_average'][0]:.1f}")
            print(f"wrote {args.plot}")
        return 0
    results = {}
    names = [n for n in args.predictors.split(",") if n]
    for name in names:
        if name == "cv" and not args.no_peer:
            continue  # timed below, interleaved with the peer
        timer = PlannerTimer(IannMppiPlanner(config, make_predictor(name)))
        results[name] = summarize_planner(interleaved([timer], observations, args.warmup)[0])
        _report(name, results[name])
    if not args.no_peer:
        # Ours with constant velocity, the peer, and ours doing only the peer's work (no
        # vehicles, hence no prediction and no safety terms, no spline prior, no executed-plan
        # evaluation; every other term of J, K, H unchanged), taking turns per observation.
        same_work = build_config(PlannerConfig, {
            **config_to_dict(config), "num_vehicles": 0, "report_predictions": False,
            "sampling": {**config_to_dict(config.sampling), "use_spline_prior": False}})
        ours, peer_times, same, peer_inference = interleaved(
            [PlannerTimer(IannMppiPlanner(config, make_predictor("cv"))),
             PeerTimer(config, device, observations[0]),
             PlannerTimer(IannMppiPlanner(same_work)),
             PeerTimer(config, device, observations[0], inference_mode=True)],
            observations, args.warmup)
        cv = summarize_planner(ours)
        if "cv" in names:
            results["cv"] = cv
            _report("cv", cv)
        results["pytorch_mppi"] = summarize(peer_times)
        peer = results["pytorch_mppi"]["median_ms"]
        print(f"pytorch_mppi: median {peer:.2f} ms, p95 {results['pytorch_mppi']['p95_ms']:.2f} ms")
        results["peer_ratio"] = peer / cv["median_ms"]
        results["peer_ratio_with_diagnostics"] = peer / cv["with_diagnostics"]["median_ms"]
        print(f"peer_ratio (pytorch_mppi median / ours with cv): {results['peer_ratio']:.2f}"
              f"; with our diagnostics: {results['peer_ratio_with_diagnostics']:.2f}")
        results["ours_same_work_as_peer"] = summarize([t[0] for t in same])
        ratio = peer / results["ours_same_work_as_peer"]["median_ms"]
        results["peer_ratio_same_work"] = ratio
        print(f"ours, same work as the peer: median "
              f"{results['ours_same_work_as_peer']['median_ms']:.2f} ms; ratio {ratio:.2f}")
        results["pytorch_mppi_inference_mode"] = summarize(peer_inference)
        peer_inf = results["pytorch_mppi_inference_mode"]["median_ms"]
        results["peer_ratio_peer_in_inference_mode"] = peer_inf / cv["median_ms"]
        print(f"pytorch_mppi in inference mode: median {peer_inf:.2f} ms; ratio "
              f"{results['peer_ratio_peer_in_inference_mode']:.2f}")
    results["meta"] = _meta(config, device, load_before, revision)
    _write(args, results)
    return 0


def _meta(config: PlannerConfig, device: torch.device,
          load_before: tuple[float, float, float], revision: str) -> dict[str, object]:
    return {
        "date": utc_now(),
        "machine": cpu_model(),
        "git_revision": revision,
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "device": str(device),
        "torch": torch.__version__,
        "K": config.sampling.num_samples, "H": config.horizon,
        "H_pred": config.prediction_horizon, "N": config.num_vehicles,
        # 1, 5, 15 min load averages before and after: the machine's other work, for the record
        "load_average_before": list(load_before), "load_average": list(os.getloadavg()),
    }


def _write(args: argparse.Namespace, results: dict[str, object]) -> None:
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {args.json}")
