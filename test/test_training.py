"""Training pipeline: data collection, bag extraction, determinism, resume, ``--quick``."""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np
import pytest
import torch

from iann_mppi_ros.core.bicycle_model import X, Y
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.predictors.dataset import build_windows
from iann_mppi_ros.predictors.sgan import SganDiscriminator, SganGenerator
from iann_mppi_ros.predictors.student import StudentNet
from iann_mppi_ros.predictors.training import (
    DistillationSet,
    TrainSettings,
    build_distillation_set,
    candidate_response,
    final_x_spread,
    student_candidate_predictions,
    train_student,
    train_teacher,
)
from iann_mppi_ros.tools.cli import build_parser
from iann_mppi_ros.tools.data import train as train_tool
from iann_mppi_ros.tools.data.training_data import (
    TRAFFIC_STATE_TYPE,
    project_typestore,
    read_bag_episodes,
    simulate_episode,
    simulate_episodes,
)
from sim_node.config import SimConfig
from sim_node.world import YIELD_STREAM, TrafficWorld, episode_stream


@pytest.fixture(scope="module")
def episodes():
    return simulate_episodes(9, 123)


@pytest.fixture(scope="module")
def windows(episodes):
    return build_windows(episodes, stride=4)


def test_data_policy_draws_are_independent_of_the_yield_draws(monkeypatch):
    """The scripted ego's stream is not the drivers' yield stream of the same seed, and the
    world's own draws are those of a world run without the policy."""
    from iann_mppi_ros.tools.data import training_data

    captured = []
    real_policy = training_data.ScriptedMergePolicy

    def recording_policy(rng, *args, **kwargs):
        captured.append(np.random.Generator(type(rng.bit_generator)()))
        captured[-1].bit_generator.state = rng.bit_generator.state
        return real_policy(rng, *args, **kwargs)

    monkeypatch.setattr(training_data, "ScriptedMergePolicy", recording_policy)
    world = TrafficWorld(SimConfig())
    for seed in (0, 7, 123):
        simulate_episode(world, seed, "probabilistic")
        policy_draws = captured[-1].random(64)
        yield_draws = episode_stream(seed, YIELD_STREAM).random(64)
        assert not np.allclose(policy_draws, yield_draws)
        assert np.corrcoef(policy_draws, yield_draws)[0, 1] < 0.5
        world.reset(seed, "probabilistic")
        assert np.array_equal(world._rng.random(64), yield_draws)


def test_data_policy_mixes_outcomes():
    """Yielding and non-yielding interactions, merges and aborts all appear, and collisions
    (which end an episode) stay a minority."""
    world = TrafficWorld(SimConfig())
    outcomes = Counter()
    yield_steps = 0
    near_without_yield = 0
    for i in range(24):
        behavior = ("probabilistic", "uncooperative", "cooperative")[i % 3]
        episode = simulate_episode(world, 40 + i, behavior)
        outcomes[episode.termination] += 1
        yielding = np.array(world.log.yielding)
        yield_steps += int(yielding.sum())
        # Target-lane vehicles beside the ego while it is off its lane centre, not yielding.
        ego = episode.ego_states[1:]
        gap = np.abs(episode.vehicle_states[1:, :, X] - ego[:, None, X]) < 6.0
        crossing = (ego[:, Y] > 0.8)[:, None]
        near_without_yield += int((gap & crossing & ~yielding).sum())
    assert outcomes["merged"] >= 3 and outcomes["time_limit"] >= 3
    assert outcomes["collision"] <= 0.4 * sum(outcomes.values())
    assert yield_steps > 50 and near_without_yield > 50


def test_windows_are_deterministic_and_planner_shaped(episodes, windows):
    again = build_windows(simulate_episodes(9, 123), stride=4)
    for key, value in windows.tensors.items():
        assert torch.equal(value, again[key]), key
    assert windows["veh_hist"].shape[1:] == (5, 8, 4)
    assert windows["ego_fut"].shape[1:] == (8, 4)
    assert windows["mask"].any(1).all()
    assert windows["interacting"].any()


def _bag(path, episodes):
    """A rosbag2 MCAP bag of ``TrafficState`` messages, written with rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = project_typestore()
    types = store.types
    traffic_state, vehicle_state = types[TRAFFIC_STATE_TYPE], types[
        "iann_mppi_msgs/msg/VehicleState"]
    header, time_msg = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    clock = 0.0
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection("/traffic_state", TRAFFIC_STATE_TYPE, typestore=store)
        for episode in episodes:
            for step in range(episode.num_steps):
                def vehicle(vid, state, size):
                    return vehicle_state(id=vid, x=float(state[0]), y=float(state[1]),
                                         yaw=float(state[2]), speed=float(state[3]),
                                         length=float(size[0]), width=float(size[1]),
                                         lane_index=0)
                ns = round(clock * 1e9)
                msg = traffic_state(
                    header=header(stamp=time_msg(sec=ns // 10**9, nanosec=ns % 10**9),
                                  frame_id="map"),
                    step=step,
                    ego=vehicle(0, episode.ego_states[step], episode.ego_size),
                    vehicles=[vehicle(m + 1, episode.vehicle_states[step, m],
                                      episode.vehicle_sizes[m])
                              for m in range(episode.vehicle_states.shape[1])])
                writer.write(connection, ns, store.serialize_cdr(msg, TRAFFIC_STATE_TYPE))
                clock += episode.dt


def test_bag_extraction_round_trip(tmp_path, episodes):
    _bag(tmp_path / "bag", episodes[:2])
    read = read_bag_episodes(tmp_path / "bag")
    assert len(read) == 2
    for original, back in zip(episodes[:2], read, strict=True):
        assert back.dt == pytest.approx(original.dt)
        np.testing.assert_allclose(back.ego_states, original.ego_states)
        np.testing.assert_allclose(back.vehicle_states, original.vehicle_states)
    ours = build_windows(episodes[:2])
    theirs = build_windows(read)
    for key in ("ego_hist", "veh_hist", "veh_fut", "mask"):
        assert torch.allclose(ours[key], theirs[key]), key


def _tiny_settings(iterations: int, stop_at: int | None = None) -> TrainSettings:
    return TrainSettings(iterations=iterations, batch_size=16, eval_every=3, checkpoint_every=3,
                         seed=5, candidates=2, stop_at=stop_at)


def _teacher_run(windows, iterations, checkpoint=None, stop_at=None):
    torch.manual_seed(0)
    generator, discriminator = SganGenerator(), SganDiscriminator()
    train, validation = windows.split_by_episode(0.25, 0)
    result = train_teacher(generator, discriminator, train, validation,
                           _tiny_settings(iterations, stop_at), checkpoint, log=lambda _: None)
    return generator, result


def test_training_is_deterministic_and_resumes_exactly(tmp_path, windows):
    first, _ = _teacher_run(windows, 6)
    second, _ = _teacher_run(windows, 6)
    for key, value in first.state_dict().items():
        assert torch.equal(value, second.state_dict()[key]), key
    # Interrupted after 4 of 6 iterations, then resumed with freshly initialised models, as a
    # new process would.
    checkpoint = tmp_path / "teacher.ckpt"
    _, stopped = _teacher_run(windows, 6, checkpoint, stop_at=4)
    assert stopped.iterations == 4
    resumed, result = _teacher_run(windows, 6, checkpoint)
    assert result.iterations == 6
    for key, value in first.state_dict().items():
        assert torch.equal(value, resumed.state_dict()[key]), key


def test_student_distillation_runs_on_teacher_targets(windows):
    generator, _ = _teacher_run(windows, 3)
    train, validation = windows.split_by_episode(0.25, 0)
    data = build_distillation_set(generator, train, 2, 0, progress=False)
    assert data.candidates.shape[1] == 3  # the recorded future + 2 sampled
    assert data.teacher.shape[:3] == (len(train), 3, 5)
    torch.testing.assert_close(data.candidates[:, 0], train["ego_fut"])
    val = build_distillation_set(generator, validation, 2, 1, progress=False)
    torch.manual_seed(0)
    result = train_student(StudentNet(), data, val, _tiny_settings(9), log=lambda _: None)
    assert result.history[-1]["validation"] < result.history[0]["validation"]


def test_final_x_spread_is_the_std_over_candidates_of_the_last_x():
    pred = torch.zeros(1, 3, 2, 4, 4)
    pred[0, :, 0, -1, 0] = torch.tensor([1.0, 2.0, 3.0])  # vehicle 0: std 1 over candidates
    pred[0, :, 1, 0, 0] = torch.tensor([5.0, 0.0, 9.0])   # vehicle 1: only an earlier step moves
    torch.testing.assert_close(final_x_spread(pred), torch.tensor([[1.0, 0.0]]))


def test_candidate_response_compares_the_student_with_its_targets(windows):
    generator, _ = _teacher_run(windows, 3)
    _, validation = windows.split_by_episode(0.25, 0)
    data = build_distillation_set(generator, validation, 3, 1, progress=False)
    torch.manual_seed(0)
    student = StudentNet()
    with torch.no_grad():
        own, _ = student_candidate_predictions(student, data, torch.arange(len(validation)))
    # Targets equal to the student's own predictions: the same spreads, correlation 1.
    same = candidate_response(student, DistillationSet(validation, data.candidates, own))
    assert same.teacher_median == pytest.approx(same.student_median)
    assert same.correlation == pytest.approx(1.0, abs=1e-5)
    assert same.pairs == int(validation["mask"].sum()) > 0  # every real vehicle-window, once
    # Targets that ignore the candidate (the recorded one's, repeated): no teacher spread, so no
    # responsive vehicle, while the untrained student's own spread is unchanged.
    flat = data.teacher[:, :1].expand_as(data.teacher).clone()
    ignored = candidate_response(student, DistillationSet(validation, data.candidates, flat))
    assert ignored.teacher_median == 0.0 and ignored.responsive_share == 0.0
    assert ignored.student_median == pytest.approx(same.student_median)


def test_quick_training_lowers_validation_loss_and_writes_loadable_weights(tmp_path):
    out = tmp_path / "run"
    args = build_parser().parse_args(["train", "--quick", "--out", str(out)])
    assert isinstance(args, argparse.Namespace)
    assert train_tool.run(args) == 0
    summary = json.loads((out / "evaluation.json").read_text())
    for stage in ("teacher_history", "student_history", "noise_history"):
        history = summary[stage]
        assert history[0]["iteration"] == 0
        assert min(h["validation"] for h in history[1:]) < history[0]["validation"], stage
    assert set(summary["evaluation"]) == {"cv", "idm", "teacher", "student", "student_modes"}
    manifest = json.loads((out / "weights" / "manifest.json").read_text())
    assert set(manifest["models"]) == {"teacher", "student", "student_stochastic",
                                       "student_modes"}
    assert manifest["models"]["student_modes"]["config"]["modes"] == 2
    modes = make_predictor("student_modes", weights=out / "weights")
    assert modes.net.config.modes == 2
    assert min(h["validation"] for h in summary["modes_history"][1:]) < \
        summary["modes_history"][0]["validation"]
    calibration = summary["modes"]["yield_probability"]
    assert 0.0 <= calibration["brier"] <= 1.0 and calibration["labelled"] > 0
    assert sum(row["count"] for row in calibration["reliability"]) == calibration["labelled"]
    student = make_predictor("student", weights=out / "weights")
    teacher = make_predictor("teacher", weights=out / "weights")
    assert student.name == "student" and teacher.name == "teacher"
    # The stochastic student: the student's tensors, frozen, and a trained noise pathway.
    stochastic = make_predictor("student_stochastic", weights=out / "weights")
    assert stochastic.name == "student_stochastic"
    assert stochastic.capabilities.noise_size == 8
    base = student.net.state_dict()
    for name, tensor in stochastic.net.state_dict().items():
        if name in base:
            assert torch.equal(tensor, base[name]), name
    sampled = summary["sampled_futures"]["student_stochastic"]
    for key, count in (("S4", 4), ("S8", 8)):
        assert sampled[key]["samples"] == count
        assert sampled[key]["nominal_coverage"] == pytest.approx((count - 1) / (count + 1))
        assert 0.0 <= sampled[key]["groups"]["all"]["coverage_x"] <= 1.0


def test_from_bag_feeds_the_training_data(tmp_path, episodes):
    _bag(tmp_path / "bag", episodes[:4])
    args = build_parser().parse_args(["train", "--quick", "--out", str(tmp_path / "run"),
                                      "--from-bag", str(tmp_path / "bag"), "--bag-only"])
    train, validation, _ = train_tool.prepare_data(args, train_tool.make_plan(args))
    from_bag = build_windows(read_bag_episodes(tmp_path / "bag"))
    simulated = next((tmp_path / "run" / "data").glob("validation-*.pt"))
    held_out = len(validation) - len(torch.load(simulated, weights_only=True)["tensors"]["step"])
    assert len(train) + held_out == len(from_bag) and held_out > 0


def test_yield_labels_follow_the_worlds_yield_decisions(episodes, windows):
    """``veh_yield`` is 1 exactly where the slot's vehicle yielded during one of the window's
    future steps (the world's own log), 0 elsewhere, -1 for padded slots; bags carry none."""
    from iann_mppi_ros.predictors.dataset import yield_labels

    checked = 0
    for w in range(0, len(windows), 7):
        episode = episodes[int(windows["episode"][w])]
        t = int(windows["step"][w])
        for slot, column in enumerate(windows["vehicle_index"][w].tolist()):
            label = int(windows["veh_yield"][w, slot])
            if column < 0:
                assert label == -1
                continue
            steps = episode.vehicle_yielding[t:t + 8, column]
            assert (steps >= 0).all()  # a window's future steps were all taken
            assert label == int(steps.any())
            now = int(windows["veh_yield_now"][w, slot])
            assert now == (-1 if t == 0 else int(episode.vehicle_yielding[t - 1, column]))
            checked += 1
    assert checked > 100
    assert (windows["veh_yield"] == 1).any() and (windows["veh_yield"] == 0).any()
    assert episodes[0].vehicle_yielding[-1].tolist() == [-1] * episodes[0].vehicle_yielding.shape[1]
    # No record, no labels; a future step that is unknown and none that yields: unknown.
    columns = np.array([0, 1, -1])
    assert yield_labels(None, 3, 8, columns)[0].tolist() == [-1, -1, -1]
    record = np.zeros((12, 2), dtype=np.int8)
    record[5, 0] = 1
    record[9:, 1] = -1
    future, now = yield_labels(record, 2, 8, columns)
    assert future.tolist() == [1, -1, -1] and now.tolist() == [0, 0, -1]


def test_window_sets_without_labels_concatenate_as_unknown(windows):
    from iann_mppi_ros.predictors.dataset import WindowSet

    old = WindowSet({k: v for k, v in windows.tensors.items()
                     if k not in ("veh_yield", "veh_yield_now")}, windows.roads, windows.dt)
    both = WindowSet.concatenate([windows, old])
    assert len(both) == 2 * len(windows)
    assert (both["veh_yield"][len(windows):] == -1).all()
    assert torch.equal(both["veh_yield"][:len(windows)], windows["veh_yield"])
