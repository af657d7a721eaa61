"""The planner as a library: the params-file constructor, the Observation's contract (period,
history length, optional reference speed and ego size) and episode boundaries."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest
from planner_helpers import observation

from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.observation import padded_history
from iann_mppi_ros.core.planner import IannMppiPlanner, InvalidObservation, NewEpisodeWarning
from iann_mppi_ros.core.planner_config import PlannerConfig, load_planner_config
from iann_mppi_ros.planning import (
    PlannerSetup,
    PredictorSettings,
    load_planner_setup,
    planner_from_config,
    planner_from_params,
)
from iann_mppi_ros.predictors import make_predictor

PARAMS = Path(__file__).resolve().parents[1] / "params" / "planner.yaml"
CPU = {"planner": {"device": "cpu"}}
SMALL = PlannerConfig(device="cpu", horizon=10, prediction_horizon=8,
                      sampling=dataclasses.replace(PlannerConfig().sampling, num_samples=200,
                                                   samples_per_spline=40))
VEHICLE = [6.0, 4.0, 0.0, 2.0]


# -- one constructor ------------------------------------------------------------------------
def test_params_file_builds_the_predictor_it_names() -> None:
    planner = planner_from_params(PARAMS, CPU)
    # params/planner.yaml says predictor.model: student; the bare constructor plans with cv.
    assert planner.predictor.name == "student"
    assert planner.config == load_planner_config(PARAMS, {"device": "cpu"})
    capabilities = planner.predictor.capabilities
    assert (capabilities.history_steps, capabilities.sample_period_s) == (8, 0.3)
    assert IannMppiPlanner(planner.config).predictor.name == "cv"
    cv = planner_from_params(PARAMS, {**CPU, "predictor": {"model": "cv"}})
    assert cv.predictor.name == "cv" and cv.config == planner.config


def test_config_object_builds_the_same_planner_as_the_file() -> None:
    setup = load_planner_setup(PARAMS, CPU)
    assert setup == PlannerSetup(PlannerConfig(device="cpu"), PredictorSettings(model="student"))
    from_file = planner_from_params(PARAMS, CPU)
    from_object = planner_from_config(PlannerConfig(device="cpu"))  # default: student
    obs = observation([0.0, 0.0, 0.0, 2.5], [VEHICLE])
    a, b = from_file.plan(obs), from_object.plan(obs)
    assert from_object.predictor.name == "student"
    assert (a.steering, a.acceleration) == (b.steering, b.acceleration)
    idm = planner_from_config(PlannerSetup(PlannerConfig(device="cpu"), PredictorSettings("idm")))
    assert idm.predictor.name == "idm"


def test_params_file_errors_name_the_key_or_the_mode(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        planner_from_params(PARAMS, {"predictor": {"modle": "cv"}})
    assert err.value.key == "predictor.modle"
    with pytest.raises(ConfigError) as err:
        planner_from_params(PARAMS, {"predictor": {"model": "crystal_ball"}})
    assert err.value.key == "predictor.model"
    with pytest.raises(ValueError, match="predictor.mode 'service'.*planner_node"):
        planner_from_params(PARAMS, {"predictor": {"mode": "service"}})
    # A predictor that cannot serve the file's dt is refused with the key named.
    with pytest.raises(ConfigError) as err:
        planner_from_params(PARAMS, {"planner": {"device": "cpu", "dt": 0.2}})
    assert err.value.key == "dt" and "0.3" in str(err.value)


# -- the Observation's contract ---------------------------------------------------------------
def test_neural_predictor_refuses_another_period_or_history_length() -> None:
    planner = IannMppiPlanner(SMALL, make_predictor("student"))
    obs = observation([0.0, 0.0, 0.0, 2.5], [VEHICLE])
    planner.plan(obs)
    with pytest.raises(InvalidObservation, match=r"dt = 0.1 s.*'student'.*0.3 s"):
        planner.plan(dataclasses.replace(obs, dt=0.1))
    short = dataclasses.replace(obs, ego_history=obs.ego_history[-6:],
                                vehicle_history=obs.vehicle_history[:, -6:])
    with pytest.raises(InvalidObservation, match="6 rows.*'student'.*trained on 8"):
        planner.plan(short)
    with pytest.raises(InvalidObservation, match="vehicle_history must be"):
        planner.plan(dataclasses.replace(obs, vehicle_history=obs.vehicle_history[:, -6:]))
    # Constant velocity reads only the current state: any period and length will do.
    cv = IannMppiPlanner(SMALL).plan(dataclasses.replace(short, dt=0.1))
    assert np.isfinite([cv.steering, cv.acceleration]).all()


@pytest.mark.parametrize(("field", "value", "match"), [
    ("dt", 0.0, "dt > 0"), ("time", float("nan"), "time must be finite"),
    ("reference_speed", -1.0, "reference_speed"), ("ego_size", (4.5, 0.0), "ego_size"),
])
def test_bad_scalars_are_refused_by_name(field: str, value, match: str) -> None:
    obs = dataclasses.replace(observation([0.0, 0.0, 0.0, 2.5]), **{field: value})
    with pytest.raises(InvalidObservation, match=match):
        IannMppiPlanner(SMALL).plan(obs)


def test_reference_speed_and_ego_size_default_to_the_config() -> None:
    config = dataclasses.replace(SMALL, reference_speed=3.0, ego_length=5.0, ego_width=2.2)
    obs = observation([0.0, 0.0, 0.0, 2.5], [VEHICLE])

    def command(o):
        result = IannMppiPlanner(config).plan(o)
        return result.steering, result.acceleration, result.total_cost

    unset = dataclasses.replace(obs, reference_speed=None, ego_size=None)
    assert command(unset) == command(dataclasses.replace(obs, reference_speed=3.0,
                                                         ego_size=(5.0, 2.2)))
    # Each one is used when given: another value gives another plan.
    assert command(unset) != command(dataclasses.replace(unset, reference_speed=2.0))
    assert command(unset) != command(dataclasses.replace(unset, ego_size=(4.0, 1.8)))


# -- episode boundaries -------------------------------------------------------------------------
def _drive(planner: IannMppiPlanner, start_x: float, steps: int, t0: float = 0.0):
    """Plans along a straight drive at 2.5 m/s; the last result."""
    result = None
    for k in range(steps):
        state = np.array([start_x + 0.75 * k, 0.0, 0.0, 2.5])
        obs = dataclasses.replace(observation(state, step=k), time=t0 + 0.3 * k,
                                  ego_history=padded_history([state], 8, 0.3))
        result = planner.plan(obs)
    return result


def test_consecutive_steps_and_announced_episodes_do_not_warn() -> None:
    planner = IannMppiPlanner(SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error", NewEpisodeWarning)
        assert _drive(planner, 0.0, 5).new_episode is None
        planner.reset(3)  # announced: time may restart, the ego may be anywhere
        assert _drive(planner, 100.0, 3).new_episode is None
    assert planner.episodes_detected == 0


@pytest.mark.parametrize(("start_x", "t0", "reason"), [
    (0.0, 0.0, "time went back from 1.200 s to 0.000 s"),  # the clock restarted
    (60.0, 1.5, "the ego moved 57.0 m in 0.30 s"),  # a teleport
])
def test_unannounced_episode_warns_and_starts_fresh(start_x: float, t0: float,
                                                     reason: str) -> None:
    planner = IannMppiPlanner(SMALL)
    _drive(planner, 0.0, 5)  # t = 1.2 s, x = 3 m
    state = np.array([start_x, 0.0, 0.0, 2.5])
    obs = dataclasses.replace(observation(state), time=t0)
    with pytest.warns(NewEpisodeWarning, match="new episode without reset"):
        result = planner.plan(obs)
    assert result.new_episode is not None and result.new_episode.startswith(reason)
    assert planner.episodes_detected == 1
    # No stale warm start: the same plan a fresh planner makes.
    fresh = IannMppiPlanner(SMALL).plan(obs)
    assert (result.steering, result.acceleration) == (fresh.steering, fresh.acceleration)
    np.testing.assert_array_equal(result.controls, fresh.controls)
