"""In-process A/B of the whole planning step against an earlier revision's: that revision's
``iann_mppi_ros/core/`` (planner, cost, sampling, rollout: every module of the core) loaded
under another package name, both planners with the same config and the same kind of predictor,
taking turns on each observation.

    .venv/bin/python docs/benchmarks/planner_step_ab.py [runs] [revision] [predictor ...]

``revision`` defaults to HEAD (the committed step against the working tree's); predictors
default to ``cv student``. The core imports nothing outside itself, so the old one runs as it
was, except for the predictor interface (``core/predictor.py``): both planners use this
revision's, with this revision's predictors. Both planners must give the same command at every
step (asserted): a restructuring changes no number. Prints one JSON line per run and predictor
(medians [ms] of the timed steps after 5 of warm-up, after / before as ``ratio``, and the 1-min
load average before and after).
"""

from __future__ import annotations

import importlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import load_planner_config
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.tools.bench.timers import collect_observations, interleaved
from iann_mppi_ros.tools.paths import default_params

sys.path.insert(0, str(Path(__file__).parent))
from student_decode_ab import Timer  # noqa: E402  (a planner timed per step, its command kept)

ROOT = Path(__file__).resolve().parents[2]
OLD = "core_before"
# Every core module but the predictor interface, which both planners share with the predictors
# they are given (this revision's).
SHARED = r"iann_mppi_ros\.core(?!\.predictor\b)"


def old_core(revision: str):
    """``revision``'s core package, importable as ``core_before`` (its absolute imports of
    ``iann_mppi_ros.core`` rewritten to it); returns its planner module."""
    folder = Path(tempfile.mkdtemp()) / OLD
    folder.mkdir()
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", revision,
                            "iann_mppi_ros/core/"], check=True, capture_output=True,
                           text=True).stdout.split()
    for name in names:
        if not name.endswith(".py") or Path(name).name == "predictor.py":
            continue
        source = subprocess.run(["git", "-C", str(ROOT), "show", f"{revision}:{name}"],
                                check=True, capture_output=True, text=True).stdout
        (folder / Path(name).name).write_text(re.sub(SHARED, OLD, source))
    sys.path.insert(0, str(folder.parent))
    return importlib.import_module(f"{OLD}.planner")


def main(runs: int, revision: str, predictors: list[str]) -> None:
    torch.set_num_threads(1)
    old = old_core(revision)
    old_config = importlib.import_module(f"{OLD}.planner_config")
    config = load_planner_config(default_params("planner.yaml"), {"device": "cpu"})
    before_config = old_config.load_planner_config(default_params("planner.yaml"),
                                                   {"device": "cpu"})
    observations = collect_observations(config, 105)
    for _ in range(runs):
        for name in predictors:
            load = os.getloadavg()[0]
            before, after = interleaved(
                [Timer(old.IannMppiPlanner(before_config, make_predictor(name))),
                 Timer(IannMppiPlanner(config, make_predictor(name)))], observations, 5)
            assert [s for _, s in before] == [s for _, s in after], "the commands differ"
            b, a = (statistics.median(t for t, _ in r) for r in (before, after))
            print(json.dumps({"predictor": name, "before_ms": round(b, 3),
                              "after_ms": round(a, 3), "ratio": round(a / b, 4),
                              "before": revision, "load": [load, os.getloadavg()[0]]}),
                  flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3,
         sys.argv[2] if len(sys.argv) > 2 else "HEAD",
         sys.argv[3:] or ["cv", "student"])
