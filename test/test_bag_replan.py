"""Open-loop re-planning of the shipped sample bag (``bags/sample_merge``, recorded by the
demo): one command per recorded step, and ``bag compare`` sees them all."""

import json
import math
from pathlib import Path

from iann_mppi_ros.bag.reader import read_bag
from iann_mppi_ros.tools.cli import main as cli_main
from iann_mppi_ros.tools.stack.replan import replan

SAMPLE = Path(__file__).resolve().parents[1] / "bags" / "sample_merge"


def test_sample_bag_is_small_and_complete():
    size = sum(f.stat().st_size for f in SAMPLE.iterdir())
    assert size < 4 * 2**20
    steps = [m.msg.step for m in read_bag(SAMPLE, ["/traffic_state"])]
    assert steps == list(range(len(steps))) and len(steps) >= 30


def test_replaying_the_sample_bag_gives_one_command_per_recorded_step(tmp_path, capsys):
    out = tmp_path / "replanned"
    result = replan(SAMPLE, out, overrides={"planner.sampling.num_samples": 300,
                                            "planner.sampling.samples_per_spline": 60,
                                            "predictor.model": "cv"})
    recorded = [m.msg.step for m in read_bag(SAMPLE, ["/traffic_state"])]
    assert result.missing_steps == [] and result.planner_exit_code == 0
    commands = read_bag(out, ["/control_command"])
    assert sorted(m.msg.step for m in commands) == recorded
    assert all(math.isfinite(m.msg.steering_angle) and math.isfinite(m.msg.acceleration)
               for m in commands)
    assert len(read_bag(out, ["/planner_diagnostics"])) == len(recorded)
    # A different planner (K = 300, constant velocity) plans differently on the same traffic.
    assert cli_main(["bag", "compare", str(SAMPLE), str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["common_steps"] == len(recorded)
    assert report["only_in_a"] == [] and report["only_in_b"] == []
    assert report["max_abs_d_steering"] > 0.0
