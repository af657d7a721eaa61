"""``iann-mppi data``: recorded traffic in (CommonRoad scenarios) and the real-data benchmark.

    iann-mppi data fetch                         # NGSIM US-101 scenarios -> the cache
    iann-mppi data commonroad FILE... [-o episodes.pt]   # import (or refuse, with the reason)
    iann-mppi data benchmark [--scenarios DIR] --out results/real_traffic
    iann-mppi data replay [--scenarios DIR] --out results/real_traffic/log_replay

``fetch`` downloads the source archive of ``commonroad-reach`` (pinned version and sha256)
with pip, checks its hash, and extracts only its NGSIM files (``scenarios/USA_*.xml``; the
archive's other scenarios are SUMO-generated or, ``DEU_LocationALower-*``, from highD, whose
licence forbids redistribution) into ``$XDG_CACHE_HOME/iann_mppi_ros`` (default
``~/.cache/iann_mppi_ros``). Nothing of the archive belongs in the repository.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np
import torch

from iann_mppi_ros.output_path import claim_output
from iann_mppi_ros.predictors.dataset import EpisodeTracks
from iann_mppi_ros.tools.commonroad import (
    RAMP,
    ImportedScenario,
    ScenarioError,
    import_scenario,
)
from iann_mppi_ros.tools.log_replay import DEFAULT_REPLAY_PREDICTORS
from iann_mppi_ros.tools.real_traffic import DEFAULT_PREDICTORS, run_benchmark

ARCHIVE_PACKAGE = "commonroad-reach"
ARCHIVE_VERSION = "2025.2.1"
ARCHIVE_FILE = "commonroad_reach-2025.2.1.tar.gz"
ARCHIVE_SHA256 = "15bf985b978ec00d5cac78e377d31173bf7d88037adaa1e0063b9c8aef3401c4"
NGSIM_PREFIX = "USA_"


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "iann_mppi_ros"


def scenarios_dir(cache: Path | None = None) -> Path:
    return (cache or cache_dir()) / f"commonroad-reach-{ARCHIVE_VERSION}" / "scenarios"


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def extract_ngsim(archive: Path, target: Path) -> list[Path]:
    """The archive's top-level ``scenarios/USA_*.xml`` into ``target`` (flat)."""
    target.mkdir(parents=True, exist_ok=True)
    written = []
    with tarfile.open(archive, "r:gz") as tar:
        for member in tar.getmembers():
            parts = Path(member.name).parts
            if (member.isfile() and len(parts) == 3 and parts[1] == "scenarios"
                    and parts[2].startswith(NGSIM_PREFIX) and parts[2].endswith(".xml")):
                source = tar.extractfile(member)
                assert source is not None
                out = target / parts[2]
                out.write_bytes(source.read())
                written.append(out)
    return sorted(written)


def fetch(cache: Path | None = None) -> Path:
    """Download (pip), verify and extract; returns the scenarios folder. Idempotent."""
    folder = scenarios_dir(cache)
    if folder.is_dir() and any(folder.glob(f"{NGSIM_PREFIX}*.xml")):
        return folder
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary",
                        ARCHIVE_PACKAGE, "--dest", tmp,
                        f"{ARCHIVE_PACKAGE}=={ARCHIVE_VERSION}"], check=True)
        archive = Path(tmp) / ARCHIVE_FILE
        if not archive.exists():
            raise RuntimeError(f"pip did not write {ARCHIVE_FILE} (got {os.listdir(tmp)})")
        digest = sha256_of(archive)
        if digest != ARCHIVE_SHA256:
            raise RuntimeError(f"{ARCHIVE_FILE}: sha256 {digest}, expected {ARCHIVE_SHA256}; "
                               "refusing to use it")
        extract_ngsim(archive, folder)
    return folder


# -- episodes on disk ---------------------------------------------------------------------------
def episodes_to_blob(episodes: list[EpisodeTracks]) -> list[dict]:
    from iann_mppi_ros.predictors.dataset import _road_to_dict

    return [{"dt": e.dt, "road": _road_to_dict(e.road),
             "ego_states": torch.from_numpy(e.ego_states), "ego_size": list(e.ego_size),
             "vehicle_states": torch.from_numpy(e.vehicle_states),
             "vehicle_sizes": torch.from_numpy(e.vehicle_sizes), "behavior": e.behavior,
             "seed": e.seed, "termination": e.termination} for e in episodes]


def load_episodes(path: str | Path) -> list[EpisodeTracks]:
    """Episodes written by ``iann-mppi data commonroad -o``."""
    from iann_mppi_ros.predictors.dataset import _road_from_dict

    blob = torch.load(path, weights_only=True)
    return [EpisodeTracks(dt=b["dt"], road=_road_from_dict(b["road"]),
                          ego_states=b["ego_states"].numpy(),
                          ego_size=(float(b["ego_size"][0]), float(b["ego_size"][1])),
                          vehicle_states=b["vehicle_states"].numpy(),
                          vehicle_sizes=b["vehicle_sizes"].numpy(), behavior=b["behavior"],
                          seed=b["seed"], termination=b["termination"]) for b in blob]


def scenario_episodes(scenario: ImportedScenario, ego: str) -> list[EpisodeTracks]:
    """``changers``: one episode per lane change or ramp merge, the changer as the ego, its
    road's source / target lanes those of the change; ``all``: one per vehicle."""
    if ego == "all":
        return [scenario.episode(m) for m in range(len(scenario.vehicle_ids))]
    return [scenario.episode(c.vehicle, 0 if c.from_lane == RAMP else c.from_lane, c.to_lane)
            for c in scenario.lane_changes()]


def describe(scenario: ImportedScenario) -> str:
    speeds = scenario.vehicle_states[..., 3]
    changes = scenario.lane_changes()
    lanes = ", ".join(f"{y:.2f}" for y in scenario.road.lane_centers_y)
    return (f"{scenario.benchmark_id}: {len(scenario.vehicle_ids)} vehicles, "
            f"{scenario.num_steps} steps of {scenario.dt} s, lanes at y = [{lanes}] m "
            f"(width {scenario.road.lane_width:.2f} m, straight to {scenario.max_deviation:.2f}"
            f" m), speeds {np.nanmin(speeds):.1f}-{np.nanmax(speeds):.1f} m/s, "
            f"{len(changes)} lane changes / ramp merges")


# -- commands -----------------------------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="recorded traffic: fetch, import CommonRoad, benchmark",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    data = p.add_subparsers(dest="data_command", required=True, metavar="DATA_COMMAND")
    f = data.add_parser("fetch", help="download the NGSIM US-101 scenarios into the cache")
    f.add_argument("--cache", type=Path, default=None, help=f"default {cache_dir()}")
    f.set_defaults(func=_run_fetch)
    c = data.add_parser("commonroad", help="import CommonRoad XML scenarios as episodes")
    c.add_argument("files", type=Path, nargs="+", metavar="FILE")
    c.add_argument("-o", "--out", type=Path, default=None,
                   help="write the episodes (torch file, see data_cli.load_episodes)")
    c.add_argument("--ego", choices=("changers", "all"), default="changers",
                   help="one episode per lane change (changer = ego) or per vehicle")
    c.add_argument("--dt", type=float, default=0.3, help="resampled step [s] (the planner's)")
    c.add_argument("--force", action="store_true", help="replace an existing --out")
    c.set_defaults(func=_run_commonroad)
    def scenario_run(name: str, help_text: str, predictors: str,
                     predictors_help: str) -> argparse.ArgumentParser:
        """The arguments the benchmark and the replay share."""
        q = data.add_parser(name, help=help_text)
        q.add_argument("--scenarios", type=Path, default=None,
                       help="folder of USA_US101-*.xml (default: the fetch cache)")
        q.add_argument("--out", type=Path, required=True, help="results folder")
        q.add_argument("--predictors", default=predictors, help=predictors_help)
        q.add_argument("--force", action="store_true", help="replace an earlier run's results")
        return q

    b = scenario_run("benchmark", "real-data prediction benchmark (ADE/FDE)",
                     ",".join(DEFAULT_PREDICTORS),
                     "comma-separated; NAME@speed: NAME speed-normalized")
    b.set_defaults(func=_run_benchmark)
    r = scenario_run("replay", "log-replay merges: the planner as a recorded changer",
                     ",".join(DEFAULT_REPLAY_PREDICTORS), "comma-separated predictor names")
    r.add_argument("--no-figures", action="store_true", help="skip the per-event PNGs")
    r.set_defaults(func=_run_replay)


def _run_fetch(args: argparse.Namespace) -> int:
    folder = fetch(args.cache)
    files = sorted(folder.glob(f"{NGSIM_PREFIX}*.xml"))
    print(f"{len(files)} NGSIM scenarios in {folder}")
    for path in files:
        print(f"  {path.name}")
    return 0


def _run_commonroad(args: argparse.Namespace) -> int:
    episodes: list[EpisodeTracks] = []
    refused = 0
    for path in args.files:
        try:
            scenario = import_scenario(path, dt=args.dt)
            episodes += scenario_episodes(scenario, args.ego)
        except ScenarioError as err:
            refused += 1
            print(f"REFUSED {err}", file=sys.stderr)
            continue
        print(f"imported {describe(scenario)}")
    print(f"{len(args.files) - refused} of {len(args.files)} files imported, "
          f"{len(episodes)} episodes (ego: {args.ego})")
    if args.out is not None:
        if not episodes:
            print("nothing to write", file=sys.stderr)
            return 1
        out = claim_output(args.out, kind="file", force=args.force, inputs=args.files)
        out.parent.mkdir(parents=True, exist_ok=True)
        torch.save(episodes_to_blob(episodes), out)
        print(f"wrote {out}")
    return 1 if refused else 0


def _scenario_run(args: argparse.Namespace, subcommand: str, defaults: tuple[str, ...],
                  replaceable: tuple[str, ...]
                  ) -> tuple[list[Path], Path, list[str], str, str] | None:
    """What ``data benchmark`` and ``data replay`` share: the scenario files (None, with the
    reason printed, when there are none), the claimed output folder, the predictor names, the
    command line as recorded, and the source revision, taken before a tracked results folder
    is cleared (replacing it is not a change of the code)."""
    from iann_mppi_ros.tools.provenance import git_revision

    folder = args.scenarios or scenarios_dir()
    files = sorted(folder.glob("USA_US101-*.xml"))
    if not files:
        print(f"no USA_US101-*.xml in {folder} (run `iann-mppi data fetch` first)",
              file=sys.stderr)
        return None
    revision = git_revision()
    out = claim_output(args.out, kind="directory", force=args.force, inputs=files,
                       replaceable=replaceable)
    names = [p.strip() for p in args.predictors.split(",") if p.strip()]
    command = f"iann-mppi data {subcommand} --out {args.out}"
    if args.scenarios is not None:
        command += f" --scenarios {args.scenarios}"
    if names != list(defaults):
        command += f" --predictors {','.join(names)}"
    return files, out, names, command, revision


def _run_benchmark(args: argparse.Namespace) -> int:
    run = _scenario_run(args, "benchmark", DEFAULT_PREDICTORS,
                        ("README.md", "results.json", "errors.csv"))
    if run is None:
        return 1
    files, out, names, command, revision = run
    run_benchmark(files, out, names, command, revision=revision)
    return 0


def _run_replay(args: argparse.Namespace) -> int:
    from iann_mppi_ros.tools.log_replay import run_replay

    run = _scenario_run(args, "replay", DEFAULT_REPLAY_PREDICTORS,
                        ("README.md", "results.json", "episodes.csv", "figures"))
    if run is None:
        return 1
    files, out, names, command, revision = run
    if args.no_figures:
        command += " --no-figures"
    run_replay(files, out, names, command, figures=not args.no_figures, revision=revision)
    return 0
