"""examples/: each script runs as a user would run it, and its printed outcome is checked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _outcome(*args: str) -> tuple[int, dict[str, str]]:
    done = subprocess.run([sys.executable, str(ROOT / "examples" / "merge_without_ros.py"),
                           *args], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode in (0, 1), done.stderr  # 1: ran, but no merge
    last = done.stdout.strip().splitlines()[-1]
    return done.returncode, dict(item.split("=", 1) for item in last.split())


def test_merge_without_ros_merges_into_the_gap_with_the_files_predictor() -> None:
    code, out = _outcome()
    assert out["predictor"] == "student"  # params/planner.yaml's, through planner_from_params
    assert (code, out["merged"], out["collision"]) == (0, "True", "False")
    # Into the 30 m gap (centres at -15 m and +15 m of the ego's start, cars at 2 m/s): about
    # 10 s, centred on the target lane, clear of both neighbours (4.5 m = touching).
    assert 6.0 <= float(out["merge_time_s"]) <= 15.0
    assert abs(float(out["final_y_m"]) - 4.0) < 0.3
    assert float(out["gap_ahead_m"]) > 6.0 and float(out["gap_behind_m"]) > 6.0
    assert float(out["gap_ahead_m"]) + float(out["gap_behind_m"]) == pytest.approx(30.0)


def test_readme_library_snippet_runs_with_the_files_predictor(monkeypatch, capsys) -> None:
    """The README's "The planner without ROS" code, as printed, on a 6 s episode."""
    import dataclasses
    import re

    import sim_node.world
    from sim_node.config import SimConfig

    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("### The planner without ROS"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert "planner_from_params(" in code and "planner.reset(" in code
    short = dataclasses.replace(SimConfig(), episode=dataclasses.replace(
        SimConfig().episode, time_limit=6.0))

    class ShortWorld(sim_node.world.TrafficWorld):
        def __init__(self) -> None:
            super().__init__(short)

    monkeypatch.setattr(sim_node.world, "TrafficWorld", ShortWorld)
    monkeypatch.chdir(ROOT)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)  # noqa: S102 - our own documentation
    assert scope["planner"].predictor.name == "student"
    printed = capsys.readouterr().out
    assert "steps=20" in printed and "collision=False" in printed
