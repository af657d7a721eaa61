"""In-process A/B of the student planning step (issue 16): the student network of an earlier
revision (its whole ``StudentNet``, loaded from that revision's ``predictors/student.py``, with
the shipped weights) against this revision's, with the pytorch-mppi peer and ours-cv taking
turns on each observation.

    .venv/bin/python docs/benchmarks/student_decode_ab.py [runs] [revision]

``revision`` defaults to 1d8a18b (main before issue 16); cfd00f9 is the start of session 6's
vehicle-major, chunked decode. Both student planners must give the same command at every step
(asserted): the speed-ups change the arithmetic's layout, not its numbers. Prints one JSON line
per run (medians [ms] of 50 timed steps after 5, the ratios and the 1, 5, 15 min load
averages)."""

from __future__ import annotations

import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import torch

from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import load_planner_config
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.predictors.sgan import ModuleOnDevice
from iann_mppi_ros.tools.bench.timers import PeerTimer, collect_observations, interleaved
from iann_mppi_ros.tools.paths import default_params

BEFORE = "1d8a18b"  # main before issue 16


def old_student_module(revision: str = BEFORE) -> types.ModuleType:
    """``predictors/student.py`` as of ``revision``, imported under another name."""
    root = Path(__file__).resolve().parents[2]
    source = subprocess.run(["git", "-C", str(root), "show",
                             f"{revision}:iann_mppi_ros/predictors/student.py"],
                            check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "student_before.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("student_before", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["student_before"] = module
    spec.loader.exec_module(module)
    return module


class Timer:
    def __init__(self, planner: IannMppiPlanner) -> None:
        self.planner = planner
        planner.reset()

    def __call__(self, obs) -> tuple[float, float]:
        start = time.perf_counter()
        result = self.planner.plan(obs)
        return 1e3 * (time.perf_counter() - start), result.steering


def main(runs: int, revision: str) -> None:
    torch.set_num_threads(1)
    old = old_student_module(revision)
    config = load_planner_config(default_params("planner.yaml"), {"device": "cpu"})
    observations = collect_observations(config, 55)
    for _ in range(runs):
        before_predictor, after_predictor = make_predictor("student"), make_predictor("student")
        # The earlier revision's network, with the same weights, inside today's predictor.
        fields = old.StudentConfig.__dataclass_fields__  # (older ones have no noise field)
        before_net = old.StudentNet(old.StudentConfig(**{
            k: v for k, v in after_predictor.net.config.as_dict().items() if k in fields}))
        before_net.load_state_dict(after_predictor.net.state_dict())
        before_net.eval()
        before_predictor._net = ModuleOnDevice(before_net)
        load = os.getloadavg()
        before, after, peer, cv = interleaved(
            [Timer(IannMppiPlanner(config, before_predictor)),
             Timer(IannMppiPlanner(config, after_predictor)),
             PeerTimer(config, torch.device("cpu"), observations[0]),
             Timer(IannMppiPlanner(config, make_predictor("cv")))], observations, 5)
        assert [s for _, s in before] == [s for _, s in after], "the commands differ"
        b, a = (statistics.median(t for t, _ in r) for r in (before, after))
        p, c = statistics.median(peer), statistics.median(t for t, _ in cv)
        print(json.dumps({
            "student_before_ms": round(b, 3), "student_after_ms": round(a, 3),
            "peer_ms": round(p, 3), "cv_ms": round(c, 3), "speedup": round(b / a, 3),
            "peer_over_student_before": round(p / b, 3),
            "peer_over_student_after": round(p / a, 3), "peer_ratio_cv": round(p / c, 3),
            "before": revision, "load_before": load, "load_after": os.getloadavg()}),
            flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3,
         sys.argv[2] if len(sys.argv) > 2 else BEFORE)
