"""Training data sets: the push-abort data policy, planner-driven episodes, the random streams
and the interaction-state report."""

from __future__ import annotations

import re

import numpy as np
import pytest

from iann_mppi_ros.core.observation import RoadGeometry
from iann_mppi_ros.core.planner import IannMppiPlanner
from iann_mppi_ros.core.planner_config import load_planner_config
from iann_mppi_ros.core.predictor import ConstantVelocityPredictor
from iann_mppi_ros.core.yield_zones import YieldZoneGeometry
from iann_mppi_ros.predictors.dataset import EpisodeTracks, WindowSet, build_windows
from iann_mppi_ros.tools.cli import build_parser
from iann_mppi_ros.tools.data import generate as generate_tool
from iann_mppi_ros.tools.data.data_report import data_report
from iann_mppi_ros.tools.data.episode_file import load_episodes
from iann_mppi_ros.tools.data.planner_episodes import Exploration, run_planner_episode
from iann_mppi_ros.tools.data.training_data import PolicyMix, run_scripted_episode
from iann_mppi_ros.tools.paths import default_params
from sim_node.world import TrafficWorld

STICKY = "scenario.behaviors.probabilistic.sticky.p_yield"


def sticky_world(p_yield: float) -> TrafficWorld:
    overrides = dict(generate_tool.STICKY_TRAFFIC)
    overrides[STICKY] = p_yield
    return TrafficWorld(generate_tool.scenario_config(str(default_params("sim.yaml")),
                                                      tuple(sorted(overrides.items()))))


def push_episodes(p_yield: float, seeds: range) -> list[tuple[str, list[str], np.ndarray]]:
    world = sticky_world(p_yield)
    out = []
    for seed in seeds:
        tracks, policy = run_scripted_episode(world, seed, "probabilistic",
                                              PolicyMix(push_abort_share=1.0))
        out.append((tracks.termination, list(policy.push_outcomes), tracks.vehicle_yielding))
    return out


def test_push_abort_aborts_when_no_driver_ever_yields():
    episodes = push_episodes(0.0, range(10))
    outcomes = [o for _, attempts, _ in episodes for o in attempts]
    assert len(outcomes) >= 8  # most episodes attempt, several retry
    assert set(outcomes) == {"aborted"}
    assert all(termination == "time_limit" for termination, _, _ in episodes)
    assert all((labels != 1).all() for _, _, labels in episodes)


def test_push_abort_commits_when_every_driver_yields():
    episodes = push_episodes(1.0, range(10))
    first = [attempts[0] for _, attempts, _ in episodes if attempts]
    # A yield is seen on (nearly) every first push; "gave_up" is a seen yield whose gap was
    # still too short at the line. The only episodes that merge are those that committed.
    assert sum(o != "aborted" for o in first) >= 8
    assert sum(o == "committed" for o in first) >= 4
    for termination, attempts, _ in episodes:
        assert (termination == "merged") == ("committed" in attempts)
        assert termination != "collision"


def small_planner(predictor=None) -> IannMppiPlanner:
    config = load_planner_config(default_params("planner.yaml"),
                                 {"sampling": {"num_samples": 200, "samples_per_spline": 50}})
    return IannMppiPlanner(config, predictor or ConstantVelocityPredictor())


EXPLORE = Exploration(steer_std=0.05, accel_std=0.3, correlation_s=0.6,
                      reference_speed_scale=0.3)


def test_planner_episodes_are_deterministic_for_a_seed_and_explore():
    world = sticky_world(0.3)
    first = run_planner_episode(world, small_planner(), 5, "probabilistic", EXPLORE, 40)
    again = run_planner_episode(world, small_planner(), 5, "probabilistic", EXPLORE, 40)
    np.testing.assert_array_equal(first.tracks.ego_states, again.tracks.ego_states)
    np.testing.assert_array_equal(first.tracks.vehicle_yielding, again.tracks.vehicle_yielding)
    assert first.speed_factor == again.speed_factor != 1.0
    plain = run_planner_episode(world, small_planner(), 5, "probabilistic", Exploration(), 40)
    assert plain.mean_abs_perturbation == (0.0, 0.0) and plain.speed_factor == 1.0
    assert first.mean_abs_perturbation[1] > 0.01
    assert np.abs(first.tracks.ego_states - plain.tracks.ego_states).max() > 0.05


def recorded_yield_uniforms(monkeypatch) -> list[np.ndarray]:
    """Every uniform the world's yield decisions draw, step by step."""
    import sim_node.world as world_module

    recorded: list[np.ndarray] = []
    real = world_module.decide_yield

    def recording(zones, rule, uniforms, previous=None):
        recorded.append(np.array(uniforms))
        return real(zones, rule, uniforms, previous)

    monkeypatch.setattr(world_module, "decide_yield", recording)
    return recorded


def test_policy_and_exploration_draws_leave_the_yield_uniforms_unchanged(monkeypatch):
    """The scripted policy, the exploration and the world's yield draws are separate streams:
    other ego draws (another mix, exploration on or off) meet the same yield uniforms."""
    recorded = recorded_yield_uniforms(monkeypatch)
    world = sticky_world(0.3)

    def run(fn) -> tuple[list[np.ndarray], np.ndarray]:
        recorded.clear()
        ego = fn()
        return list(recorded), ego

    seed = 4
    runs = [
        run(lambda: run_scripted_episode(world, seed, "probabilistic")[0].ego_states),
        run(lambda: run_scripted_episode(world, seed, "probabilistic",
                                         PolicyMix(push_abort_share=1.0))[0].ego_states),
        run(lambda: run_planner_episode(world, small_planner(), seed, "probabilistic",
                                        Exploration(), 30).tracks.ego_states),
        run(lambda: run_planner_episode(world, small_planner(), seed, "probabilistic",
                                        EXPLORE, 30).tracks.ego_states),
    ]
    reference = runs[0][0]
    for uniforms, _ in runs[1:]:
        common = min(len(uniforms), len(reference))
        assert common >= 30
        np.testing.assert_array_equal(np.stack(uniforms[:common]), np.stack(reference[:common]))
    # ... while the ego's own driving did differ.
    for (_, a), (_, b) in ((runs[0], runs[1]), (runs[2], runs[3])):
        common = min(len(a), len(b))
        assert np.abs(a[:common] - b[:common]).max() > 0.05


# -- the report on a hand-made episode -------------------------------------------------------
def hand_made_episode() -> EpisodeTracks:
    """24 steps, one target-lane driver 5 m behind the ego: steps 0-5 the ego hovers 0.3 m
    short of the line, 6-11 it pushes (lateral speed 0.25 m/s, 1 m short of the line) with no
    yield, 12-23 its centre is in the driver's lane (forced zone) and the driver yields,
    braking 0.25 m/s per step (0.83 m/s^2)."""
    steps = 24
    t = np.arange(steps)
    ego = np.zeros((steps, 4))
    ego[:, 0] = 10.0 + 0.75 * t
    ego[:, 3] = 2.5
    ego[:6, 1] = 1.7
    ego[6:12, 1], ego[6:12, 2] = 1.0, 0.1
    ego[12:, 1] = 3.0
    driver = np.zeros((steps, 1, 4))
    driver[:, 0, 0] = ego[:, 0] - 5.0
    driver[:, 0, 1] = 4.0
    driver[:, 0, 3] = 3.0 - 0.25 * np.clip(t - 12, 0, None)
    yielding = np.zeros((steps, 1), dtype=np.int8)
    yielding[12:] = 1
    yielding[-1] = -1
    road = RoadGeometry((0.0, 4.0), 4.0, -2.0, 6.0, 0, 1)
    return EpisodeTracks(dt=0.3, road=road, ego_states=ego, ego_size=(4.5, 2.0),
                         vehicle_states=driver, vehicle_sizes=np.array([[4.5, 2.0]]),
                         behavior="probabilistic", termination="merged",
                         vehicle_yielding=yielding)


def test_report_shares_on_a_hand_made_episode():
    episode = hand_made_episode()
    sticky = YieldZoneGeometry().active_push(0.2)
    report = data_report([episode], [sticky])
    # Windows at t = 0..15 (8 future steps). Hover: t = 0-5. Forced: t = 12-15. Real yield:
    # the future holds a yield and >= 5 braking steps (0.25 * 5 / 2.4 s >= 0.5 m/s^2): t =
    # 9-15. Push, no yield: >= 4 pushing steps in a row end at 9, 10 or 11, in the future of
    # t = 2-11.
    assert report.windows == 16
    assert report.counts == {"hover": 6, "forced": 4, "real_yield": 7, "push_no_yield": 10}
    assert report.share("hover") == pytest.approx(6 / 16)
    # The per-step reading's zone also counts an ego within 0.5 m of the line as pushing.
    per_step = data_report([episode], [YieldZoneGeometry()])
    assert per_step.counts["push_no_yield"] == 12
    assert report.terminations["merged"] == 1


def test_generate_writes_a_file_that_train_and_report_read(tmp_path, capsys):
    out = tmp_path / "push.pt"
    args = build_parser().parse_args([
        "data", "generate", "--policy", "scripted", "--push-abort-share", "1",
        "--traffic", "sticky", "--episodes", "3", "--seed", "4", "--workers", "1",
        "-o", str(out)])
    assert args.func(args) == 0
    assert "| push |" in capsys.readouterr().out
    episodes = load_episodes(out)
    assert [e.seed for e in episodes] == [4, 5, 6]
    assert [e.behavior for e in episodes] == ["probabilistic", "uncooperative", "cooperative"]
    assert all(e.vehicle_yielding is not None for e in episodes)
    windows = build_windows(episodes)
    assert (windows["veh_yield"] >= 0).any()
    args = build_parser().parse_args(["data", "report", str(out)])
    assert args.func(args) == 0
    assert "push, no yield %" in capsys.readouterr().out
    meta = (tmp_path / "push.pt.json").read_text()
    assert '"push_abort_share": 1.0' in meta and "scenario.behaviors" in meta


def test_train_reads_generated_episodes(tmp_path):
    from iann_mppi_ros.tools.data import train as train_tool

    out = tmp_path / "planner.pt"
    args = build_parser().parse_args([
        "data", "generate", "--policy", "planner", "--predictor", "cv", "--traffic", "sticky",
        "--episodes", "2", "--workers", "1", "--behaviors", "probabilistic",
        "--set", "planner.sampling.num_samples=200", "--set",
        "planner.sampling.samples_per_spline=50", "--explore-accel", "0.2", "-o", str(out)])
    assert args.func(args) == 0
    args = build_parser().parse_args(["train", "--quick", "--out", str(tmp_path / "run"),
                                      "--from-episodes", str(out), "--bag-only"])
    train, validation, _ = train_tool.prepare_data(args, train_tool.make_plan(args))
    generated = build_windows(load_episodes(out))
    simulated = WindowSet.load(next((tmp_path / "run" / "data").glob("validation-*.pt")))
    held_out = len(validation) - len(simulated)
    assert len(train) + held_out == len(generated) and held_out > 0
    # The generated episodes' yield labels reach the training windows.
    assert (train["veh_yield"][train["mask"]] >= 0).all()


@pytest.mark.parametrize("extra, message", [
    (["--push-abort-share", "2"], "push_abort_share must be in [0, 1]"),
    (["--policy", "planner", "--explore-steer", "-0.1"], "steer_std must be >= 0"),
    (["--policy", "planner", "--predictor", "nope"], "unknown predictor 'nope'"),
    (["--policy", "planner", "--weights", "w"], "--weights is for a neural predictor"),
    (["--sim-set", "scenario.behaviors.probabilistic.sticky.p_yield=3"], "p_yield"),
])
def test_generate_refuses_bad_settings_naming_them(tmp_path, extra, message):
    args = build_parser().parse_args(["data", "generate", "-o", str(tmp_path / "x.pt"),
                                      *extra])
    with pytest.raises(SystemExit, match=re.escape(message)):
        args.func(args)
    assert not (tmp_path / "x.pt").exists()


def test_generate_drives_the_planner_with_a_student_from_weights(tmp_path):
    from iann_mppi_ros.predictors.weights import SHIPPED_WEIGHTS

    out = tmp_path / "student.pt"
    args = build_parser().parse_args([
        "data", "generate", "--policy", "planner", "--predictor", "student",
        "--weights", str(SHIPPED_WEIGHTS), "--behaviors", "cooperative", "--episodes", "1",
        "--workers", "1", "--set", "planner.sampling.num_samples=200",
        "--set", "planner.sampling.samples_per_spline=50", "-o", str(out)])
    assert args.func(args) == 0
    (episode,) = generate_tool.load_generated(out)
    assert episode.info["predictor"] == "student" and episode.tracks.num_steps > 10
    assert '"weights": "' + str(SHIPPED_WEIGHTS) in (tmp_path / "student.pt.json").read_text()
