"""``iann-mppi train``: regenerate the predictors' weights (SGAN teacher, then the student).

Stages, each cached in ``--out`` so an interrupted run resumes where it stopped:

1. data: scripted simulator episodes (all three behavior models; ``training_data``) cut into
   planner-view windows, plus the episodes of any ``--from-bag`` recordings, of
   ``--from-episodes`` files (``iann-mppi data generate``: planner-driven or push-abort
   episodes) and of the imported real traffic of ``--from-import`` (``imported``: whole groups
   of files sharing vehicles held out with ``--holdout-groups``, recorded in the manifest's
   ``training.imports``), 15 % of the recorded and generated episodes to validation;
   validation (model selection) and test (the reported ADE/FDE) episodes have their own seeds;
2. teacher: adversarial + best-of-k variety training (checkpoint ``teacher.ckpt``);
3. distillation: teacher rollouts on the training histories for the recorded ego futures and
   sampled candidates, then the student regressed on them and on the truth (``student.ckpt``);
4. two-mode student (``student_modes``): the student's weights copied into a two-mode student
   (futures under yield and under no yield, and P(yield)) fine-tuned on the same distillation
   set with the simulator's yield labels (``training.two_mode_losses``);
5. stochastic student: the student's weights frozen, a noise pathway trained on the energy
   score of its sampled futures against the recorded truth (``train_student_noise``);
6. evaluation: ADE/FDE on the test episodes for cv, idm, teacher, student and student_modes,
   the two-mode student's per-mode accuracy and yield-probability calibration
   (``mode_evaluation``), the cut-in
   probe, the student's response to the candidates against the teacher's on the validation
   windows (``candidate_response``), the sampled futures' calibration (minADE_S, minFDE_S,
   range coverage; stochastic student and the teacher's own noise) and their cut-in probe,
   written to ``evaluation.json``; the weights go to ``<out>/weights`` (manifest with
   sha256), and ``--install`` copies them into the package (``predictors/weights``).

Deterministic for a ``--seed`` (and thread count). ``--quick`` is a tiny run for tests
(about 20 s); the defaults take about 20 minutes on a 2-core CPU with one thread.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from iann_mppi_ros.core.predictor import ConstantVelocityPredictor, Predictor
from iann_mppi_ros.core.yield_zones import YieldRule
from iann_mppi_ros.predictors.dataset import BEHAVIOR_IDS, WindowSet, build_windows
from iann_mppi_ros.predictors.evaluation import (
    interaction_probe,
    prediction_errors,
    scenario_calibration,
    scenario_probe,
    summarize_errors,
)
from iann_mppi_ros.predictors.idm_predictor import IdmPredictor
from iann_mppi_ros.predictors.mode_evaluation import mode_report
from iann_mppi_ros.predictors.sgan import (
    SganConfig,
    SganDiscriminator,
    SganGenerator,
    TeacherPredictor,
)
from iann_mppi_ros.predictors.student import (
    StudentConfig,
    StudentNet,
    StudentPredictor,
    stochastic_student,
    two_mode_student,
)
from iann_mppi_ros.predictors.training import (
    DistillationSet,
    TrainSettings,
    agents_of,
    build_distillation_set,
    candidate_response,
    counterfactual_yield_labels,
    noise_training_set,
    scenario_futures,
    teacher_rollouts,
    train_student,
    train_student_noise,
    train_teacher,
)
from iann_mppi_ros.predictors.weights import (
    SHIPPED_WEIGHTS,
    load_student,
    load_teacher,
    write_weights,
)
from iann_mppi_ros.tools.data.episode_file import load_episodes
from iann_mppi_ros.tools.data.imported import (
    FRACTION_PREFIX,
    HOLDOUT_EVENTS,
    HOLDOUT_NONE,
    SCENARIO_GLOB,
    ImportSourceError,
    imported_training_files,
    split_imports,
)
from iann_mppi_ros.tools.data.training_data import read_bag_episodes, simulate_episodes
from sim_node.config import BEHAVIORS, SimConfig

TRAIN_SEED_BASE, VALIDATION_SEED_BASE, TEST_SEED_BASE = 0, 500_000, 900_000


@dataclass(frozen=True)
class Plan:
    """Sizes of one run (``--quick`` or the defaults, then the command-line overrides)."""

    train_episodes: int
    validation_episodes: int
    test_episodes: int
    window_stride: int
    teacher_iterations: int
    student_iterations: int
    batch_size: int
    candidates: int
    eval_every: int
    noise_iterations: int  # the stochastic student's noise pathway
    noise_batch_size: int
    noise_samples: int  # S of its energy score in training
    modes_iterations: int = 0  # the two-mode student's fine-tuning (0: none)


DEFAULT_PLAN = Plan(train_episodes=420, validation_episodes=30, test_episodes=60,
                    window_stride=1, teacher_iterations=4000, student_iterations=4000,
                    batch_size=128, candidates=4, eval_every=250, noise_iterations=1500,
                    noise_batch_size=256, noise_samples=8, modes_iterations=2000)
QUICK_PLAN = Plan(train_episodes=18, validation_episodes=3, test_episodes=3, window_stride=3,
                  teacher_iterations=50, student_iterations=60, batch_size=64, candidates=2,
                  eval_every=25, noise_iterations=30, noise_batch_size=64, noise_samples=4,
                  modes_iterations=40)
NOISE_SIZE = 8  # z per (scenario, vehicle) of the stochastic student, as the teacher's
CALIBRATION_SAMPLES = (4, 8)  # S of the reported calibration (the planner's Table III values)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the SGAN teacher and distill the student",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("build/training"),
                   help="run directory: data, checkpoints, weights, evaluation")
    p.add_argument("--quick", action="store_true", help="tiny run for tests (< 1 min)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (determinism: fix it)")
    p.add_argument("--from-bag", type=Path, action="append", default=[], metavar="PATH",
                   help="add the TrafficState episodes of a recorded bag (repeatable)")
    p.add_argument("--from-episodes", type=Path, action="append", default=[], metavar="FILE",
                   help="add the episodes of a file of `iann-mppi data generate` (or "
                        "`data commonroad -o`), split by episode like a bag (repeatable)")
    p.add_argument("--bag-only", action="store_true",
                   help="train on the recordings only (--from-bag, --from-episodes, "
                        "--from-import; no scripted simulated training episodes)")
    p.add_argument("--from-import", type=Path, action="append", default=[], metavar="PATH",
                   help="add imported real traffic (repeatable): a folder of CommonRoad files "
                        f"({SCENARIO_GLOB}, as `iann-mppi data benchmark --scenarios` reads "
                        "it) or a file of `iann-mppi data commonroad -o`")
    p.add_argument("--holdout-groups", default=HOLDOUT_EVENTS, metavar="SPEC",
                   help="imported files kept out of training, whole groups of files sharing "
                        f"vehicles: '{HOLDOUT_EVENTS}' (default: every group with a lane change, "
                        f"the groups `data benchmark` evaluates), '{HOLDOUT_NONE}', "
                        f"'{FRACTION_PREFIX}F' (a share of the groups, --holdout-seed) or "
                        "FILE[,FILE...] (their groups)")
    p.add_argument("--import-share", type=float, default=0.0, metavar="F",
                   help="repeat the imported training windows (whole copies) until they are "
                        "about this share of the training windows (0: each once; model "
                        "selection unchanged); recorded in training.imports")
    p.add_argument("--holdout-seed", type=int, default=0,
                   help=f"draw of --holdout-groups {FRACTION_PREFIX}F")
    p.add_argument("--episodes", type=int, default=None, help="simulated training episodes")
    p.add_argument("--teacher-iterations", type=int, default=None)
    p.add_argument("--student-iterations", type=int, default=None)
    p.add_argument("--noise-iterations", type=int, default=None,
                   help="iterations of the stochastic student's noise pathway")
    p.add_argument("--init-from", type=Path, default=None, metavar="WEIGHTS",
                   help="start the teacher and the student from this weights directory "
                        "(fine-tuning; recorded in the manifest) instead of a fresh "
                        "initialization")
    p.add_argument("--modes-iterations", type=int, default=None,
                   help="fine-tuning iterations of the two-mode student (0: none)")
    p.add_argument("--counterfactual-yields", action=argparse.BooleanOptionalAction,
                   default=True,
                   help="supervise the two-mode student's yield probability on the sampled "
                        "candidates too, with the simulator's yield rule applied to each "
                        "(the label re-simulating the window would converge to); simulated "
                        "windows only")
    p.add_argument("--fresh", action="store_true", help="ignore cached data and checkpoints")
    p.add_argument("--install", action="store_true",
                   help=f"copy the resulting weights into the package ({SHIPPED_WEIGHTS})")
    p.set_defaults(func=run)


def make_plan(args: argparse.Namespace) -> Plan:
    plan = QUICK_PLAN if args.quick else DEFAULT_PLAN
    overrides = {k: v for k, v in (("train_episodes", args.episodes),
                                   ("teacher_iterations", args.teacher_iterations),
                                   ("student_iterations", args.student_iterations),
                                   ("modes_iterations", args.modes_iterations),
                                   ("noise_iterations", args.noise_iterations))
                 if v is not None}
    return Plan(**{**asdict(plan), **overrides})


def _windows(path: Path, make, fresh: bool) -> WindowSet:
    if path.exists() and not fresh:
        return WindowSet.load(path)
    windows = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    windows.save(path)
    return windows


def _simulated(count: int, seed: int, stride: int, label: str) -> WindowSet:
    bar = tqdm(range(count), desc=f"simulate {label}", dynamic_ncols=True, mininterval=1.0)
    return build_windows(simulate_episodes(count, seed, progress=bar), stride=stride)


def imported_windows(args: argparse.Namespace, plan: Plan, dt: float,
                     ) -> tuple[WindowSet, WindowSet, dict]:
    """(training windows, model-selection windows, the manifest's ``training.imports``) of the
    ``--from-import`` sources, the ``--holdout-groups`` files never cut into windows."""
    try:
        split = split_imports(args.from_import, args.holdout_groups, args.holdout_seed)
    except ImportSourceError as err:
        raise SystemExit(f"iann-mppi train: error: {err}") from None
    episodes = split.train_episodes()
    wrong = sorted({e.termination for e in episodes if abs(e.dt - dt) > 1e-6})
    if wrong:
        raise SystemExit(f"iann-mppi train: error: imported episode {wrong[0]} is not at the "
                         f"training data's {dt} s step (import it with --dt {dt})")
    try:
        windows = build_windows(episodes, stride=plan.window_stride)
    except ValueError as err:  # e.g. no step with a complete future and a vehicle near
        raise SystemExit(f"iann-mppi train: error: the imported training files "
                         f"({', '.join(split.train_files)}) give no window: {err}") from None
    # Model selection sees the training files' traffic too; the held-out files none of it.
    train, validation = windows.split_by_episode(0.15, args.seed)
    for group in split.held_out_groups:
        print(f"held out (read for grouping, never windowed): {', '.join(group)}")
    print(f"imported: {len(split.train_files)} files for training "
          f"({', '.join(split.train_files)}), {len(episodes)} episodes, {len(train)} + "
          f"{len(validation)} windows (training + model selection)")
    return train, validation, split.manifest({"train_windows": len(train),
                                              "validation_windows": len(validation)})


def import_copies(share: float, others: int, imported: int) -> int:
    """How many copies of ``imported`` training windows make them about ``share`` of the
    training windows beside ``others`` (at least one; 0 or no other windows: one)."""
    if not 0.0 <= share < 1.0:
        raise SystemExit(f"iann-mppi train: error: --import-share must be in [0, 1), got {share}")
    if share == 0.0 or others == 0 or imported == 0:
        return 1
    return max(1, round(share * others / ((1.0 - share) * imported)))


def _check_cached_imports(args: argparse.Namespace, imports: dict | None) -> None:
    """Checkpoints of a run on other imported data are not resumed (they would be reused as
    they are): refused unless --fresh or another --out."""
    record = args.out / "data" / "imports.json"
    previous = json.loads(record.read_text()) if record.exists() else None
    if previous != json.loads(json.dumps(imports)) and (args.out / "teacher.ckpt").exists():
        raise SystemExit(f"iann-mppi train: error: {args.out} holds checkpoints trained on "
                         "other imported data (--from-import / --holdout-groups); add --fresh "
                         "or give another --out")
    record.parent.mkdir(parents=True, exist_ok=True)
    if imports is None:
        record.unlink(missing_ok=True)
    else:
        record.write_text(json.dumps(imports, indent=1) + "\n")


def inherit_imports(imports: dict, init_from: Path) -> None:
    """Weights started from ``init_from`` carry what those trained on: its imported training
    files go into ``training.imports`` (``inherited_train_files``, which the real-traffic
    benchmark refuses like ``train_files``); a file held out here but trained on there is
    reported."""
    inherited = sorted(set().union(*(imported_training_files(init_from, model)
                                     for model in ("teacher", "student"))))
    if not inherited:
        return
    imports.setdefault("train_files", [])
    imports.update(inherited_train_files=inherited, inherited_from=str(init_from))
    clash = sorted(set(inherited) & set(imports.get("held_out_files", [])))
    if clash:
        print(f"warning: {init_from} trained on {', '.join(clash)}, held out here: the new "
              "weights are not independent of them (the benchmark refuses them there)")


def prepare_data(args: argparse.Namespace, plan: Plan, imports: dict | None = None,
                 ) -> tuple[WindowSet, WindowSet, WindowSet]:
    """Training, validation and test windows; ``imports`` receives the manifest's
    ``training.imports`` where there are ``--from-import`` sources."""
    data = args.out / "data"
    seed = args.seed
    parts = []
    if not args.bag_only:
        # Cache names carry the sizes and seed, so a changed plan never reuses stale data.
        parts.append(_windows(data / f"train-s{seed}-n{plan.train_episodes}-"
                              f"k{plan.window_stride}.pt", lambda: _simulated(
            plan.train_episodes, TRAIN_SEED_BASE + 10_000 * seed, plan.window_stride, "train"),
            args.fresh))
    validation = _windows(data / f"validation-s{seed}-n{plan.validation_episodes}.pt",
                          lambda: _simulated(
        plan.validation_episodes, VALIDATION_SEED_BASE + 10_000 * seed, 2, "validation"),
        args.fresh)
    test = _windows(data / f"test-s{seed}-n{plan.test_episodes}.pt", lambda: _simulated(
        plan.test_episodes, TEST_SEED_BASE + 10_000 * seed, 2, "test"), args.fresh)
    sources = [(bag, read_bag_episodes, "TrafficState") for bag in args.from_bag] + [
        (file, load_episodes, "") for file in args.from_episodes]
    for path, read, kind in sources:
        episodes = read(path)
        if not episodes:
            raise SystemExit(f"{path}: no {kind + ' ' if kind else ''}episodes")
        windows = build_windows(episodes, stride=1)
        # These episodes are split too, so validation also sees the user's traffic.
        extra_train, extra_val = windows.split_by_episode(0.15, seed)
        print(f"{path}: {len(episodes)} episodes, {len(windows)} windows")
        parts.append(extra_train)
        if len(extra_val):
            validation = WindowSet.concatenate([validation, extra_val])
    record = None
    if args.from_import:
        real_train, real_val, record = imported_windows(args, plan, validation.dt)
        copies = import_copies(args.import_share, sum(len(p) for p in parts), len(real_train))
        record["copies"] = copies
        parts.extend([real_train] * copies)
        if len(real_val):
            validation = WindowSet.concatenate([validation, real_val])
        if imports is not None:
            imports.update(record)
    _check_cached_imports(args, record)
    if not parts:
        raise SystemExit("--bag-only needs at least one --from-bag, --from-episodes or "
                         "--from-import")
    train = WindowSet.concatenate(parts)
    return train, validation, test


def _distillation(path: Path, generator: SganGenerator, windows: WindowSet, candidates: int,
                  seed: int, fresh: bool) -> DistillationSet:
    """Teacher targets, cached with a fingerprint of the teacher and the windows: a retrained
    teacher or other data rebuild them."""
    fingerprint = torch.cat([p.detach().flatten()[:64] for p in generator.parameters()])
    shape = torch.tensor([len(windows), candidates, seed])
    if path.exists() and not fresh:
        blob = torch.load(path, weights_only=True)
        if torch.equal(blob["fingerprint"], fingerprint) and torch.equal(blob["shape"], shape):
            return DistillationSet(windows, blob["candidates"], blob["teacher"])
    data = build_distillation_set(generator, windows, candidates, seed)
    torch.save({"candidates": data.candidates, "teacher": data.teacher,
                "fingerprint": fingerprint, "shape": shape}, path)
    return data


def simulator_yield_rules(config: SimConfig | None = None) -> dict[int, YieldRule]:
    """The simulated drivers' yield rule per behavior id (``BEHAVIOR_IDS``) of the traffic
    the data came from (the SimConfig defaults, as ``scenario_summary`` reports)."""
    config = config or SimConfig()
    return {BEHAVIOR_IDS[name]: config.behaviors.get(name).yield_rule(config.zones)
            for name in BEHAVIORS}


def label_counterfactual_yields(data: DistillationSet, rules: dict[int, YieldRule]) -> dict:
    """Attach the candidates' counterfactual yield labels to ``data``; return the labeler's
    check on the recorded future, where the outcome was drawn: the mean label against the
    outcome rate, and the labels' Brier score against the outcomes (a label that is a good
    probability scores below the outcome rate's own variance), on every labelled vehicle
    and on the interacting ones."""
    data.candidate_yield = counterfactual_yield_labels(data.windows, data.candidates, rules)
    recorded = data.candidate_yield[:, 0]
    outcome = data.windows["veh_yield"].float()
    report: dict = {"sampled_mean": None}
    for name, subset in (("all", torch.ones_like(recorded, dtype=torch.bool)),
                         ("interacting", data.windows["interacting"])):
        known = (recorded >= 0) & subset
        if not known.any():
            report[name] = None
            continue
        label, drawn = recorded[known], outcome[known]
        rate = float(drawn.mean())
        report[name] = {"vehicles": int(known.sum()), "mean_label": float(label.mean()),
                        "outcome_rate": rate,
                        "brier": float(((label - drawn) ** 2).mean()),
                        "brier_constant": rate * (1.0 - rate)}
    sampled = data.candidate_yield[:, 1:]
    if (sampled >= 0).any():
        report["sampled_mean"] = float(sampled[sampled >= 0].mean())
    return report


def evaluate(predictors: list[Predictor], test: WindowSet) -> dict[str, dict]:
    report: dict[str, dict] = {}
    for predictor in predictors:
        start = time.perf_counter()
        summary = summarize_errors(prediction_errors(predictor, test))
        probe = interaction_probe(predictor)
        report[predictor.name] = {
            "accuracy": summary,
            "probe": {**asdict(probe), "margin": probe.margin, "far_margin": probe.far_margin},
            "seconds": time.perf_counter() - start,
        }
    return report


def stochastic_report(stochastic: StudentNet, generator: SganGenerator, test: WindowSet,
                      seed: int) -> dict[str, dict]:
    """Calibration of sampled futures on the test windows (recorded ego futures): the
    stochastic student and, for reference, the teacher with z ~ N(0, I) (the noise it was
    trained with), S in CALIBRATION_SAMPLES; and both on the cut-in probe."""
    data = noise_training_set(stochastic, test)
    index = torch.arange(len(test))
    n = test["mask"].shape[1]
    report: dict[str, dict] = {"student_stochastic": {}, "teacher": {}}
    for count in CALIBRATION_SAMPLES:
        rng = torch.Generator().manual_seed(seed * 1_000_003 + 77 + count)
        noise = torch.randn(count, len(test), n, NOISE_SIZE, generator=rng)
        with torch.no_grad():
            futures = scenario_futures(stochastic, data, index, noise)
            teacher = torch.cat([
                teacher_rollouts(generator, agents_of(test, chunk), count,
                                 noise[:, chunk].transpose(0, 1), test.dt).transpose(0, 1)
                for chunk in index.split(512)], 1)
        report["student_stochastic"][f"S{count}"] = scenario_calibration(futures, test)
        report["teacher"][f"S{count}"] = scenario_calibration(teacher, test)
    report["student_stochastic"]["probe"] = asdict(scenario_probe(
        StudentPredictor(stochastic), seed=seed))
    report["teacher"]["probe"] = asdict(scenario_probe(TeacherPredictor(generator), seed=seed))
    return report


def print_stochastic(report: dict[str, dict]) -> None:
    print(f"{'sampled':>18} {'S':>2} {'minADE int.':>11} {'minFDE int.':>11} "
          f"{'cover x int.':>12} {'nominal':>7}  [m]")
    for name in ("student_stochastic", "teacher"):
        for key, entry in report[name].items():
            if key == "probe":
                continue
            group = entry["groups"]["interacting"]
            print(f"{name:>18} {entry['samples']:2d} {group['min_ade']:11.4f} "
                  f"{group['min_fde']:11.4f} {group['coverage_x']:12.3f} "
                  f"{entry['nominal_coverage']:7.3f}")
        probe = report[name]["probe"]
        print(f"{name:>18} cut-in probe: decel quantiles 5/50/95 % "
              f"{probe['cut_in_q05']:.3f} / {probe['cut_in_q50']:.3f} / "
              f"{probe['cut_in_q95']:.3f} m/s^2 (keep lane median {probe['keep_lane_q50']:.3f}); "
              f"bimodality coefficient {probe['bimodality']:.2f}")


def scenario_summary() -> dict[str, object]:
    """The simulated traffic's yield reading the data came from (the SimConfig defaults)."""
    behaviors = SimConfig().behaviors
    return {"probabilistic_yield_model": behaviors.probabilistic.yield_model,
            "sticky": asdict(behaviors.probabilistic.sticky),
            "uncooperative_gap_draw_max": behaviors.uncooperative.gap_draw_max}


def yield_base_rate(windows: WindowSet) -> float:
    """The share of labelled vehicle-windows whose vehicle yielded (0.5 without labels)."""
    label = windows["veh_yield"][windows["mask"]]
    known = label >= 0
    return float((label[known] == 1).float().mean()) if known.any() else 0.5


def print_modes(report: dict) -> None:
    own, nearer = report["own_mode"], report["nearer_mode"]
    print(f"student_modes: own-mode ADE yielded {own['yielded']['ade']:.4f} m "
          f"({own['yielded']['count']}), did not {own['did_not_yield']['ade']:.4f} m "
          f"({own['did_not_yield']['count']}); nearer mode ADE int. "
          f"{nearer['interacting']['ade']:.4f} m; expectation ADE int. "
          f"{report['expectation']['interacting']['ade']:.4f} m")
    if "yield_probability" in report:
        y = report["yield_probability"]
        print(f"student_modes: P(yield) Brier {y['brier']:.4f} (constant base rate "
              f"{y['base_rate']:.3f}: {y['brier_base_rate']:.4f}), log loss {y['log_loss']:.4f}, "
              f"{y['labelled']} labelled vehicle-windows, yield share {y['yield_share']:.3f}")


def print_labeler(report: dict) -> None:
    for name in ("all", "interacting"):
        row = report.get(name)
        if row:
            print(f"counterfactual yield labels, recorded futures ({name}, {row['vehicles']} "
                  f"vehicle-windows): mean label {row['mean_label']:.4f} vs drawn outcome rate "
                  f"{row['outcome_rate']:.4f}; Brier {row['brier']:.4f} (constant "
                  f"{row['brier_constant']:.4f})")
    if report.get("sampled_mean") is not None:
        print(f"counterfactual yield labels, sampled candidates: mean {report['sampled_mean']:.4f}")


def print_report(report: dict[str, dict]) -> None:
    print(f"{'predictor':>13} {'ADE int.':>9} {'FDE int.':>9} {'ADE all':>8} {'FDE all':>8} "
          f"{'cut-in':>7} {'keep':>7} {'far':>7}  [m, m/s^2]")
    for name, entry in report.items():
        acc, probe = entry["accuracy"], entry["probe"]
        print(f"{name:>13} {acc['interacting']['ade']:9.4f} {acc['interacting']['fde']:9.4f} "
              f"{acc['all']['ade']:8.4f} {acc['all']['fde']:8.4f} "
              f"{probe['cut_in_decel']:7.3f} {probe['keep_lane_decel']:7.3f} "
              f"{probe['far_margin']:7.3f}")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(max(1, args.threads))
    plan = make_plan(args)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    if args.fresh:
        for name in ("teacher.ckpt", "student.ckpt", "student_modes.ckpt",
                     "data/distill_train.pt",
                     "data/distill_validation.pt"):
            (out / name).unlink(missing_ok=True)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    imports: dict = {}
    train, validation, test = prepare_data(args, plan, imports)
    timings["data_s"] = time.perf_counter() - t0
    print(f"windows: train {len(train)}, validation {len(validation)}, test {len(test)}")

    torch.manual_seed(args.seed)
    sgan_config, student_config = SganConfig(), StudentConfig()
    generator, discriminator = SganGenerator(sgan_config), SganDiscriminator(sgan_config)
    student = StudentNet(student_config)
    if args.init_from is not None:
        generator.load_state_dict(load_teacher(args.init_from).state_dict())
        student.load_state_dict(load_student(args.init_from).state_dict())
        print(f"teacher and student start from {args.init_from}")
        inherit_imports(imports, args.init_from)
    common = {"batch_size": plan.batch_size, "eval_every": plan.eval_every,
              "checkpoint_every": plan.eval_every, "seed": args.seed}

    t0 = time.perf_counter()
    teacher_result = train_teacher(
        generator, discriminator, train, validation,
        TrainSettings(iterations=plan.teacher_iterations, **common), out / "teacher.ckpt")
    timings["teacher_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    distill_train = _distillation(out / "data" / "distill_train.pt", generator, train,
                                  plan.candidates, args.seed, args.fresh)
    distill_val = _distillation(out / "data" / "distill_validation.pt", generator, validation,
                                plan.candidates, args.seed + 1, args.fresh)
    labeler = None
    if args.counterfactual_yields:
        rules = simulator_yield_rules()
        labeler = {"train": label_counterfactual_yields(distill_train, rules),
                   "validation": label_counterfactual_yields(distill_val, rules)}
        print_labeler(labeler["train"])
    timings["distillation_set_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    student_result = train_student(
        student, distill_train, distill_val,
        TrainSettings(iterations=plan.student_iterations, candidates=plan.candidates,
                      **common), out / "student.ckpt")
    timings["student_s"] = time.perf_counter() - t0

    two_mode, modes_result = None, None
    if plan.modes_iterations > 0:
        t0 = time.perf_counter()
        two_mode = two_mode_student(student.eval())
        modes_result = train_student(
            two_mode, distill_train, distill_val,
            TrainSettings(iterations=plan.modes_iterations, candidates=plan.candidates,
                          **common), out / "student_modes.ckpt")
        two_mode.eval()
        timings["modes_s"] = time.perf_counter() - t0

    # Stochastic student: the student above, frozen, plus a trained noise pathway.
    t0 = time.perf_counter()
    torch.manual_seed(args.seed + 3)  # the noise pathway's initialization
    stochastic = stochastic_student(student.eval(), NOISE_SIZE)
    noise_result = train_student_noise(
        stochastic, noise_training_set(stochastic, train),
        noise_training_set(stochastic, validation),
        TrainSettings(iterations=plan.noise_iterations, batch_size=plan.noise_batch_size,
                      learning_rate=3e-3, eval_every=plan.eval_every, seed=args.seed),
        samples=plan.noise_samples)
    stochastic.eval()
    timings["noise_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    predictors: list[Predictor] = [ConstantVelocityPredictor(), IdmPredictor(),
                                   TeacherPredictor(generator.eval()),
                                   StudentPredictor(student.eval())]
    modes_report = None
    if two_mode is not None:
        predictors.append(StudentPredictor(two_mode, name="student_modes"))
        modes_report = mode_report(two_mode, test, yield_base_rate(train))
    report = evaluate(predictors, test)
    # The student's response to the candidates against its teacher's, on the validation
    # windows' own scenes (the probes above use one hand-built scene).
    response = asdict(candidate_response(student, distill_val))
    sampled = stochastic_report(stochastic, generator.eval(), test, args.seed)
    timings["evaluation_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started
    print_report(report)
    if modes_report is not None:
        print_modes(modes_report)
    print_stochastic(sampled)
    print(f"candidate response (validation, {response['pairs']} vehicle-windows, final-x spread "
          f"over candidates): teacher / student median {response['teacher_median']:.4f} / "
          f"{response['student_median']:.4f} m; spread > {response['threshold']} m for "
          f"{100 * response['responsive_share']:.1f} %, there "
          f"{response['responsive_teacher_median']:.3f} / "
          f"{response['responsive_student_median']:.3f} m; correlation "
          f"{response['correlation']:.3f}")

    command = "iann-mppi train" + (" --quick" if args.quick else "") + (
        f" --seed {args.seed}" if args.seed else "") + "".join(
        f" --{flag.replace('_', '-')} {getattr(args, flag)}"
        for flag in ("episodes", "teacher_iterations", "student_iterations",
                     "modes_iterations", "noise_iterations", "init_from")
        if getattr(args, flag) is not None) + "".join(
        f" --from-import {p}" for p in args.from_import) + "".join(
        f" --from-episodes {p}" for p in args.from_episodes) + "".join(
        f" --from-bag {p}" for p in args.from_bag) + (
        "" if args.counterfactual_yields else " --no-counterfactual-yields") + (
        " --bag-only" if args.bag_only else "")
    if args.from_import:
        command += f" --holdout-groups {args.holdout_groups}" + (
            f" --holdout-seed {args.holdout_seed}" if args.holdout_seed else "") + (
            f" --import-share {args.import_share}" if args.import_share else "")
    info = {"training": {"command": command, "plan": asdict(plan), "seed": args.seed,
                         "threads": torch.get_num_threads(),
                         "bags": [str(b) for b in args.from_bag],
                         # Imported real traffic: files trained on and held out (whole
                         # groups); `iann-mppi data benchmark` reads it.
                         "imports": imports or None,
                         "episode_files": [str(f) for f in args.from_episodes],
                         "counterfactual_yields": bool(args.counterfactual_yields),
                         "train_windows": len(train), "validation_windows": len(validation),
                         "scenario": scenario_summary(),
                         "init_from": None if args.init_from is None else str(args.init_from)},
            # The history shape the models learnt; the planner refuses any other.
            "inputs": {"history_steps": int(train.tensors["ego_hist"].shape[1]),
                       "sample_period_s": float(train.dt)}}
    weights = out / "weights"
    write_weights(weights, "teacher", generator, sgan_config.as_dict(),
                  {**info, "best_validation": teacher_result.best_validation})
    write_weights(weights, "student", student, student_config.as_dict(),
                  {**info, "best_validation": student_result.best_validation})
    if two_mode is not None and modes_result is not None:
        write_weights(weights, "student_modes", two_mode, two_mode.config.as_dict(),
                      {**info, "best_validation": modes_result.best_validation,
                       "base": "student (copied, then fine-tuned with the yield labels)"})
    write_weights(weights, "student_stochastic", stochastic, stochastic.config.as_dict(),
                  {**info, "best_validation": noise_result.best_validation,
                   "base": "student (frozen: the same tensors)"})
    summary = {"plan": asdict(plan), "timings": timings, "evaluation": report,
               "candidate_response": response, "sampled_futures": sampled,
               "noise_history": noise_result.history,
               "teacher_history": teacher_result.history,
               "student_history": student_result.history,
               "modes_history": modes_result.history if modes_result else [],
               "modes": modes_report,
               "counterfactual_yield_labels": labeler,
               "windows": {"train": len(train), "validation": len(validation),
                           "test": len(test)}}
    (out / "evaluation.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"weights: {weights}; report: {out / 'evaluation.json'}; "
          f"total {timings['total_s'] / 60:.1f} min")
    if args.install:
        SHIPPED_WEIGHTS.mkdir(parents=True, exist_ok=True)
        for file in weights.iterdir():
            shutil.copy2(file, SHIPPED_WEIGHTS / file.name)
        print(f"installed into {SHIPPED_WEIGHTS}")
    return 0
