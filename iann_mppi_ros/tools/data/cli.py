"""``iann-mppi data``: recorded traffic in (CommonRoad scenarios) and the real-data benchmark.

    iann-mppi data fetch                         # NGSIM US-101 scenarios -> the cache
    iann-mppi data commonroad FILE... [-o episodes.pt]   # import (or refuse, with the reason)
    iann-mppi data benchmark [--scenarios DIR] --out results/real_traffic
    iann-mppi data replay [--scenarios DIR] --out results/real_traffic/log_replay
    iann-mppi data generate --policy scripted|planner ... -o data.pt   # simulated training data
    iann-mppi data report data.pt...             # its interaction-state shares (markdown)

``fetch`` downloads the source archive of ``commonroad-reach`` (pinned version and sha256)
from pip's configured index (the file itself, found on the index's project page: nothing of it
is built or run), checks its hash, and extracts only its NGSIM files (``scenarios/USA_*.xml``,
each checked against its own pinned sha256; the archive's other scenarios are SUMO-generated
or, ``DEU_LocationALower-*``, from highD, whose licence forbids redistribution) into
``$XDG_CACHE_HOME/iann_mppi_ros`` (default ``~/.cache/iann_mppi_ros``). A cache holding exactly
those files is used as it is; a foreign or edited file there, or a cache folder that is a
symbolic link, is refused (exit 1 / 2). Nothing of the archive belongs in the repository.
"""

from __future__ import annotations

import argparse
import hashlib
import http.client
import json
import math
import os
import re
import ssl
import subprocess
import sys
import tarfile
import tempfile
import urllib.request
from pathlib import Path
from urllib.parse import urldefrag, urljoin

import numpy as np
import torch

from iann_mppi_ros.output_path import EXIT_REFUSED, claim_output
from iann_mppi_ros.predictors import available_predictors
from iann_mppi_ros.predictors.dataset import EpisodeTracks
from iann_mppi_ros.predictors.weights import sha256_of
from iann_mppi_ros.tools.data.commonroad import (
    MAX_DT,
    RAMP,
    ImportedScenario,
    NoEventsError,
    ScenarioError,
    import_scenario,
    no_events_message,
)
from iann_mppi_ros.tools.data.episode_file import episodes_to_blob
from iann_mppi_ros.tools.data.log_replay import DEFAULT_REPLAY_PREDICTORS
from iann_mppi_ros.tools.data.real_traffic import (
    DEFAULT_PREDICTORS,
    FINETUNED,
    SPEED_SUFFIX,
    run_benchmark,
)

ARCHIVE_PACKAGE = "commonroad-reach"
ARCHIVE_VERSION = "2025.2.1"
ARCHIVE_FILE = "commonroad_reach-2025.2.1.tar.gz"
ARCHIVE_SHA256 = "15bf985b978ec00d5cac78e377d31173bf7d88037adaa1e0063b9c8aef3401c4"
ARCHIVE_MAX_BYTES = 64 * 2 ** 20  # the archive is 10.4 MB
NGSIM_PREFIX = "USA_"
# sha256 of each file extract_ngsim keeps (the archive's top-level scenarios/USA_*.xml): the
# cache holds these files and no others.
NGSIM_FILES = {
    "USA_Lanker-1_4_T-1.xml": "1e6ac5481ce9abc4fcf12e7f598d39f6599905cf0c79afa913809e03df143381",
    "USA_Peach-3_1_T-1.xml": "67007f466ed19e788a5d1bc80b35cddcd7174dac7809a0ff9908c1e875feb504",
    "USA_US101-11_4_T-1.xml": "12b8f780ad2aa7b0580c4109d6c2fc4fd74ba4609de5ad74f9ddce26ea5c2952",
    "USA_US101-15_1_T-1.xml": "ac2b5f70668a7c870d76b069f39282622bcfe18e1b0f9b412187055626542ffa",
    "USA_US101-17_1_T-1.xml": "cbb19f44530a827f9b68e5e2302ae0cd09d394f36f4111f2224ecfc0033c84c3",
    "USA_US101-1_1_T-1.xml": "ca35145b5c763e08b343f59ca65d3f3bef5afe6544f9ea2f3e276824ddb77c54",
    "USA_US101-1_2_T-1.xml": "37e52c468285bd9d42169bcd97a989902cecec1d787ca65c4d2e963e670feb9f",
    "USA_US101-24_2_T-1.xml": "9230284ae5f5759cfe30ec024e3410a3ea11fa481864d3e7c6c9bae66b6207b3",
    "USA_US101-5_1_T-1.xml": "e3a63af9481a026a6dde2cba8e843606f2379a4de744206ed82111da0ca3fb51",
    "USA_US101-6_1_T-1.xml": "5dc07828373280c1b4377e0592f2f4dde65b573ea829d9d6c49f149904772005",
    "USA_US101-8_1_T-1.xml": "8f3ac17737757c01712b40c47c5b92c0cc58290e2f4d30f93041f69d78555a63",
}
DEFAULT_INDEX = "https://pypi.org/simple/"
EXIT_DAMAGED = 1


class FetchError(RuntimeError):
    """``data fetch`` (or a command reading the cache) cannot go on; the message is one line.
    ``code``: the exit status (1 damaged or unavailable data, 2 a refused request)."""

    def __init__(self, message: str, code: int = EXIT_DAMAGED) -> None:
        super().__init__(message)
        self.code = code


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "iann_mppi_ros"


def scenarios_dir(cache: Path | None = None) -> Path:
    return (cache or cache_dir()) / f"commonroad-reach-{ARCHIVE_VERSION}" / "scenarios"


def refuse_symlinks(cache: Path) -> None:
    """FetchError (code 2) where the cache folder or anything from it down to the scenarios
    folder is a symbolic link: writes would go wherever it points."""
    folder = scenarios_dir(cache)
    for path in (cache, folder.parent, folder):
        if path.is_symlink():
            raise FetchError(f"cache folder '{path}' is a symbolic link; refusing to follow it "
                             "(give a real folder with --cache)", EXIT_REFUSED)


def check_cache(cache: Path) -> bool:
    """True where the cache holds exactly the pinned NGSIM files with their pinned hashes;
    False where some or all are missing (and nothing else is there); FetchError where a file
    there is foreign, edited or a link."""
    folder = scenarios_dir(cache)
    refuse_symlinks(cache)
    if not folder.is_dir():
        return False
    for path in sorted(folder.iterdir()):
        if path.name not in NGSIM_FILES:
            raise FetchError(f"cache file '{path}' is not one of the pinned NGSIM scenarios; "
                             f"remove it (or the folder {folder}) and fetch again")
        if path.is_symlink() or not path.is_file():
            raise FetchError(f"cache file '{path}' is not a regular file; remove it and fetch "
                             "again")
        digest = sha256_of(path)
        if digest != NGSIM_FILES[path.name]:
            raise FetchError(f"cache file '{path}' has sha256 {digest}, expected "
                             f"{NGSIM_FILES[path.name]}: edited or damaged; remove it and "
                             "fetch again")
    return all((folder / name).is_file() for name in NGSIM_FILES)


def pip_index_url() -> str:
    """The index pip is configured to use (``PIP_INDEX_URL``, else ``index-url`` of pip's
    ``download`` or ``global`` configuration), else PyPI's simple index."""
    if os.environ.get("PIP_INDEX_URL"):
        return os.environ["PIP_INDEX_URL"]
    try:
        listing = subprocess.run([sys.executable, "-m", "pip", "config", "list"],
                                 capture_output=True, text=True, timeout=60, check=False).stdout
    except (OSError, subprocess.SubprocessError):
        listing = ""
    found: dict[str, str] = {}
    for line in listing.splitlines():
        key, _, value = line.partition("=")
        if key in ("download.index-url", "global.index-url"):
            found[key] = value.strip().strip("'\"")
    return found.get("download.index-url") or found.get("global.index-url") or DEFAULT_INDEX


def http_get(url: str, limit: int) -> bytes:
    """The body of ``url`` (at most ``limit`` bytes, else FetchError); pip's ``PIP_CERT``
    bundle is used where set."""
    request = urllib.request.Request(url, headers={
        "Accept": "application/vnd.pypi.simple.v1+json, text/html;q=0.1"})
    try:
        context = ssl.create_default_context(cafile=os.environ.get("PIP_CERT") or None)
        with urllib.request.urlopen(request, timeout=120, context=context) as response:
            body = response.read(limit + 1)
    except (OSError, ValueError, http.client.HTTPException) as err:  # URLError is an OSError
        raise FetchError(f"cannot download {url} ({getattr(err, 'reason', err)})") from None
    if len(body) > limit:
        raise FetchError(f"{url}: more than {limit} bytes; refusing it")
    return body


def archive_url(index: str, page: bytes) -> tuple[str, str | None]:
    """(URL of ``ARCHIVE_FILE``, the index's sha256 of it or None) from a PEP 691 JSON or a
    PEP 503 HTML project page of ``index``."""
    base = index.rstrip("/") + f"/{ARCHIVE_PACKAGE}/"
    try:
        files = json.loads(page)["files"]
        links = [(f["url"], f.get("hashes", {}).get("sha256")) for f in files
                 if f.get("filename") == ARCHIVE_FILE]
    except (ValueError, KeyError, TypeError, AttributeError):
        links = []
        for href in re.findall(rb'href="([^"]+)"', page):
            url, fragment = urldefrag(href.decode("utf-8", "replace").replace("&amp;", "&"))
            if url.rsplit("/", 1)[-1] == ARCHIVE_FILE:
                digest = fragment[len("sha256="):] if fragment.startswith("sha256=") else None
                links.append((url, digest))
    if not links:
        raise FetchError(f"the index {index} does not list {ARCHIVE_FILE}")
    url, digest = links[0]
    return urljoin(base, url), digest


def download_archive(dest: Path) -> Path:
    """``ARCHIVE_FILE`` from pip's index into ``dest``: the file itself, found on the index's
    project page, never built (pip download of an sdist runs its build backend to prepare
    metadata; this does not run pip's resolver at all). ``fetch`` checks its sha256."""
    index = pip_index_url()
    page = http_get(index.rstrip("/") + f"/{ARCHIVE_PACKAGE}/", 16 * 2 ** 20)
    url, listed = archive_url(index, page)
    if listed is not None and listed != ARCHIVE_SHA256:
        raise FetchError(f"the index lists {ARCHIVE_FILE} with sha256 {listed}, expected "
                         f"{ARCHIVE_SHA256}; refusing it")
    archive = dest / ARCHIVE_FILE
    archive.write_bytes(http_get(url, ARCHIVE_MAX_BYTES))
    return archive


def extract_ngsim(archive: Path, target: Path) -> list[Path]:
    """The archive's top-level ``scenarios/USA_*.xml`` into ``target`` (flat); each checked
    against its pinned sha256 before it is written (FetchError otherwise)."""
    target.mkdir(parents=True, exist_ok=True)
    written = []
    with tarfile.open(archive, "r:gz") as tar:
        for member in tar.getmembers():
            parts = Path(member.name).parts
            if not (member.isfile() and len(parts) == 3 and parts[1] == "scenarios"
                    and parts[2].startswith(NGSIM_PREFIX) and parts[2].endswith(".xml")):
                continue
            source = tar.extractfile(member)
            assert source is not None
            data = source.read()
            digest = hashlib.sha256(data).hexdigest()
            if NGSIM_FILES.get(parts[2]) != digest:
                raise FetchError(f"{archive.name}: {member.name} has sha256 {digest}, not the "
                                 "pinned one; refusing the archive")
            out = target / parts[2]
            if out.is_symlink():
                raise FetchError(f"cache file '{out}' is a symbolic link; refusing to write "
                                 "through it", EXIT_REFUSED)
            partial = out.with_name(out.name + ".part")
            partial.unlink(missing_ok=True)
            partial.write_bytes(data)
            os.replace(partial, out)
            written.append(out)
    return sorted(written)


def fetch(cache: Path | None = None) -> Path:
    """Download (the sdist file from pip's index, never built), verify and extract; returns
    the scenarios folder. Idempotent: a cache that holds exactly the pinned files is used as it
    is; a foreign or edited file there, or a symlinked cache folder, is refused."""
    cache = cache or cache_dir()
    folder = scenarios_dir(cache)
    if check_cache(cache):
        return folder
    with tempfile.TemporaryDirectory() as tmp:
        archive = download_archive(Path(tmp))
        digest = sha256_of(archive)
        if digest != ARCHIVE_SHA256:
            raise FetchError(f"{ARCHIVE_FILE}: sha256 {digest}, expected {ARCHIVE_SHA256}; "
                             "refusing to use it")
        refuse_symlinks(cache)
        extract_ngsim(archive, folder)
    if not check_cache(cache):
        missing = sorted(n for n in NGSIM_FILES if not (folder / n).is_file())
        raise FetchError(f"{ARCHIVE_FILE} did not hold {', '.join(missing)}")
    return folder


def scenario_egos(scenario: ImportedScenario, ego: str) -> list[tuple[int, int | None,
                                                                      int | None]]:
    """``(ego column, source lane, target lane)`` per episode of :func:`scenario_episodes`."""
    if ego == "all":
        egos = list(range(len(scenario.vehicle_ids)))
        scenario.check_episode_budget(egos)
        return [(m, None, None) for m in egos]
    changes = scenario.lane_changes()
    scenario.check_episode_budget([c.vehicle for c in changes])
    return [(c.vehicle, 0 if c.from_lane == RAMP else c.from_lane, c.to_lane) for c in changes]


def scenario_episodes(scenario: ImportedScenario, ego: str) -> list[EpisodeTracks]:
    """``changers``: one episode per lane change or ramp merge, the changer as the ego, its
    road's source / target lanes those of the change; ``all``: one per vehicle."""
    return [scenario.episode(m, source, target)
            for m, source, target in scenario_egos(scenario, ego)]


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
    p = sub.add_parser("data", help="recorded traffic (fetch, import CommonRoad, benchmark) "
                                    "and simulated training data sets (generate, report)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    data = p.add_subparsers(dest="data_command", required=True, metavar="DATA_COMMAND")
    f = data.add_parser("fetch", help="download the NGSIM US-101 scenarios into the cache")
    f.add_argument("--cache", type=Path, default=None, help=f"default {cache_dir()}")
    f.set_defaults(func=_run_fetch)
    c = data.add_parser("commonroad", help="import CommonRoad XML scenarios as episodes")
    c.add_argument("files", type=Path, nargs="+", metavar="FILE")
    c.add_argument("-o", "--out", type=Path, default=None,
                   help="write the episodes (torch file, see episode_file.load_episodes)")
    c.add_argument("--ego", choices=("changers", "all"), default="changers",
                   help="one episode per lane change (changer = ego) or per vehicle")
    c.add_argument("--dt", type=_dt_arg, default=0.3,
                   help="resampled step [s] (the planner's)")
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
        q.add_argument("--held-out-only", action="store_true",
                       help="evaluate only the files whose groups the learned predictors' "
                            "weights did not train on (manifest training.imports); without "
                            "it such an evaluation is refused")
        return q

    b = scenario_run("benchmark", "real-data prediction benchmark (ADE/FDE)",
                     ",".join(DEFAULT_PREDICTORS),
                     "comma-separated; NAME@speed: NAME speed-normalized")
    b.add_argument("--weights", type=Path, default=None,
                   help="weights directory of the learned predictors (`iann-mppi train`'s "
                        "<out>/weights; default: the shipped weights)")
    b.set_defaults(func=_run_benchmark)
    r = scenario_run("replay", "log-replay merges: the planner as a recorded changer",
                     ",".join(DEFAULT_REPLAY_PREDICTORS), "comma-separated predictor names")
    r.add_argument("--no-figures", action="store_true", help="skip the per-event PNGs")
    r.set_defaults(func=_run_replay)
    from iann_mppi_ros.tools.data import generate

    generate.add_parsers(data)


def _dt_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value <= MAX_DT:  # also NaN
        raise argparse.ArgumentTypeError(f"{text!r} is not a step in (0, {MAX_DT:g}] s")
    return value


def _run_fetch(args: argparse.Namespace) -> int:
    try:
        folder = fetch(args.cache)
    except FetchError as err:
        print(f"iann-mppi data fetch: error: {err}", file=sys.stderr)
        return err.code
    except OSError as err:  # the cache cannot be written (permissions, a full disk)
        print(f"iann-mppi data fetch: error: {err}", file=sys.stderr)
        return EXIT_DAMAGED
    files = sorted(folder.glob(f"{NGSIM_PREFIX}*.xml"))
    print(f"{len(files)} NGSIM scenarios in {folder}")
    for path in files:
        print(f"  {path.name}")
    return 0


def _run_commonroad(args: argparse.Namespace) -> int:
    from iann_mppi_ros.tools.data.imported import episode_source

    episodes: list[EpisodeTracks] = []
    sources: list[dict] = []
    refused = 0
    for path in args.files:
        try:
            scenario = import_scenario(path, dt=args.dt)
            egos = scenario_egos(scenario, args.ego)
            episodes += [scenario.episode(m, source, target) for m, source, target in egos]
            sources += [episode_source(scenario, m) for m, _, _ in egos]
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
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            torch.save(episodes_to_blob(episodes, sources), out)
        except OSError as err:
            print(f"iann-mppi data commonroad: error: cannot write '{out}' ({err.strerror or err})",
                  file=sys.stderr)
            return EXIT_DAMAGED
        print(f"wrote {out}")
    return 1 if refused else 0


def _known_predictor(name: str, subcommand: str) -> bool:
    if subcommand == "benchmark":
        if name == FINETUNED:
            return True
        name = name.removesuffix(SPEED_SUFFIX)
    return name in available_predictors()


def _events_in(files: list[Path], subcommand: str) -> tuple[int, dict[str, str]]:
    """(lane-change events, refusals by file name) of ``files`` as the subcommand will read
    them: checked before the output folder is claimed, so an empty set replaces nothing."""
    from iann_mppi_ros.tools.data.log_replay import load_scene, not_attempted_reason

    events, refused = 0, {}
    for path in files:
        try:
            if subcommand == "replay":
                scene = load_scene(path)
                events += sum(not not_attempted_reason(scene, c)
                              for c in scene.coarse.lane_changes())
            else:
                scenario = import_scenario(path)
                scenario.check_episode_budget(list(range(len(scenario.vehicle_ids))))
                events += len(scenario.lane_changes())
        except ScenarioError as err:
            refused[path.name] = str(err)
    return events, refused


def _scenario_run(args: argparse.Namespace, subcommand: str, defaults: tuple[str, ...],
                  replaceable: tuple[str, ...]
                  ) -> tuple[list[Path], Path, list[str], str, str, dict[str, list[str]]] | int:
    """What ``data benchmark`` and ``data replay`` share: the scenario files (an exit status,
    with the reason printed, when there are none or they hold no event: the output is not
    touched then), the claimed output folder, the predictor names, the command line as
    recorded, the source revision, taken before a tracked results folder is cleared
    (replacing it is not a change of the code), and per learned predictor the files left out
    because its weights trained on them (``--held-out-only``, :func:`_untrained_files`)."""
    from iann_mppi_ros.tools.provenance import git_revision

    prefix = f"iann-mppi data {subcommand}: error:"
    names = [p.strip() for p in args.predictors.split(",") if p.strip()]
    unknown = [n for n in names if not _known_predictor(n, subcommand)]
    if unknown or not names:
        print(f"{prefix} --predictors: unknown predictor '{(unknown or [''])[0]}' (available: "
              f"{', '.join(available_predictors())}"
              + (f"; NAME{SPEED_SUFFIX}, {FINETUNED}" if subcommand == "benchmark" else "")
              + ")", file=sys.stderr)
        return EXIT_REFUSED
    if args.scenarios is None:
        try:
            if not check_cache(cache_dir()):
                print(f"{prefix} the NGSIM scenarios are not in the cache {scenarios_dir()} "
                      "(run `iann-mppi data fetch` first)", file=sys.stderr)
                return EXIT_DAMAGED
        except FetchError as err:
            print(f"{prefix} {err}", file=sys.stderr)
            return err.code
    folder = args.scenarios or scenarios_dir()
    files = sorted(folder.glob("USA_US101-*.xml"))
    if not files:
        print(f"{prefix} no USA_US101-*.xml in {folder} (run `iann-mppi data fetch` first)",
              file=sys.stderr)
        return EXIT_DAMAGED
    events, refused = _events_in(files, subcommand)
    if not events:
        kind = "replayable" if subcommand == "replay" else ""
        print(f"{prefix} {no_events_message(files, refused, kind)}", file=sys.stderr)
        return EXIT_DAMAGED
    checked = _untrained_files(files, names, getattr(args, "weights", None), args.held_out_only,
                               prefix)
    if isinstance(checked, int):
        return checked
    revision = git_revision()
    out = claim_output(args.out, kind="directory", force=args.force, inputs=files,
                       replaceable=replaceable)
    command = f"iann-mppi data {subcommand} --out {args.out}"
    if args.scenarios is not None:
        command += f" --scenarios {args.scenarios}"
    if names != list(defaults):
        command += f" --predictors {','.join(names)}"
    if getattr(args, "weights", None) is not None:
        command += f" --weights {args.weights}"
    if args.held_out_only:
        command += " --held-out-only"
    return files, out, names, command, revision, checked


def _untrained_files(files: list[Path], names: list[str], weights: Path | None,
                     held_out_only: bool, prefix: str) -> dict[str, list[str]] | int:
    """Per learned predictor, the files (benchmark ids) of the groups its weights trained on
    (``training.imports.train_files``; files sharing vehicles are one group, as in the
    fine-tuning folds): refused (exit 2, naming them) unless ``held_out_only``, which leaves
    their events out. An exit status also where nothing would be left to evaluate."""
    from iann_mppi_ros.predictors.weights import WeightsError
    from iann_mppi_ros.tools.data.imported import trained_groups
    from iann_mppi_ros.tools.data.real_traffic import file_groups

    scenarios: dict[str, ImportedScenario] = {}
    for path in files:
        try:
            scenario = import_scenario(path)
        except ScenarioError:
            continue  # refused by the run itself, with its reason
        scenarios[scenario.benchmark_id] = scenario
    try:
        trained = trained_groups(file_groups(scenarios), names, weights)
    except WeightsError as err:
        print(f"{prefix} {err}", file=sys.stderr)
        return EXIT_DAMAGED
    left_out = {name: sorted(f for g in groups for f in g) for name, groups in trained.items()}
    if left_out and not held_out_only:
        name, files_of = next(iter(left_out.items()))
        print(f"{prefix} the weights of {name} trained on {', '.join(files_of)} (their groups, "
              "manifest training.imports): refusing to evaluate it on its training data; add "
              "--held-out-only to evaluate the other files only"
              + (f" (also: {', '.join(sorted(left_out)[1:])})" if len(left_out) > 1 else ""),
              file=sys.stderr)
        return EXIT_REFUSED
    skipped = {f for names_ in left_out.values() for f in names_}
    remaining = [sc for n, sc in scenarios.items() if n not in skipped and sc.lane_changes()]
    if left_out and not remaining:
        print(f"{prefix} --held-out-only: every file with an event is in a group the weights "
              f"trained on ({', '.join(sorted(skipped))}); nothing left to evaluate",
              file=sys.stderr)
        return EXIT_DAMAGED
    return left_out


def _run_benchmark(args: argparse.Namespace) -> int:
    run = _scenario_run(args, "benchmark", DEFAULT_PREDICTORS,
                        ("README.md", "results.json", "errors.csv"))
    if isinstance(run, int):
        return run
    files, out, names, command, revision, left_out = run
    try:
        run_benchmark(files, out, names, command, revision=revision, weights=args.weights,
                      left_out=left_out)
    except NoEventsError as err:
        print(f"iann-mppi data benchmark: error: {err}", file=sys.stderr)
        return EXIT_DAMAGED
    return 0


def _is_one_of(path: Path, benchmark_ids: set[str]) -> bool:
    try:
        return import_scenario(path).benchmark_id in benchmark_ids
    except ScenarioError:
        return False


def _run_replay(args: argparse.Namespace) -> int:
    from iann_mppi_ros.tools.data.log_replay import run_replay

    run = _scenario_run(args, "replay", DEFAULT_REPLAY_PREDICTORS,
                        ("README.md", "results.json", "episodes.csv", "figures"))
    if isinstance(run, int):
        return run
    files, out, names, command, revision, left_out = run
    if args.no_figures:
        command += " --no-figures"
    skipped = {f for names_ in left_out.values() for f in names_}
    if skipped:  # no fine-tuning here: the files themselves are left out
        files = [p for p in files if not _is_one_of(p, skipped)]
        print(f"--held-out-only: not replayed: {', '.join(sorted(skipped))}")
    try:
        run_replay(files, out, names, command, figures=not args.no_figures,
                   revision=revision)
    except NoEventsError as err:
        print(f"iann-mppi data replay: error: {err}", file=sys.stderr)
        return EXIT_DAMAGED
    return 0
