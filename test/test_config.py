"""The config package (``iann_mppi_ros.core.config``): one builder, one params-file reader, one
override convention, ranges declared with their fields, errors that carry their key; and the
node configs (``iann_mppi_ros.node_config``) built through them."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from iann_mppi_ros.bag.config import RecorderConfig, ReplayConfig
from iann_mppi_ros.core.config import (
    Bounds,
    ConfigError,
    ParamsFileError,
    apply_overrides,
    bounded,
    build_config,
    check_fields,
    field_bounds,
    load_config,
)
from iann_mppi_ros.core.planner_config import CostWeights, PlannerConfig, load_planner_config
from iann_mppi_ros.node_config.lifecycle_manager import LifecycleManagerConfig
from iann_mppi_ros.node_config.planner_node import PlannerNodeConfig, load_planner_node_config
from iann_mppi_ros.node_config.predictor_node import (
    FROM_PLANNER,
    PredictorNodeConfig,
    load_predictor_node_config,
    predictor_node_config,
)
from iann_mppi_ros.node_config.predictor_probe import ProbeConfig
from iann_mppi_ros.planning import load_planner_setup
from sim_node.config import SimNodeConfig, load_sim_node_config

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ROOT / "params"
NODE_CONFIGS = [PlannerNodeConfig(), PredictorNodeConfig(), SimNodeConfig(), RecorderConfig(),
                ReplayConfig(), LifecycleManagerConfig(), ProbeConfig()]


def test_a_config_error_carries_its_key_and_reason_and_nests_without_parsing_text() -> None:
    err = ConfigError("horizon", "must be in [2, 1000], got 1: a colon: inside")
    assert (err.key, err.reason) == ("horizon", "must be in [2, 1000], got 1: a colon: inside")
    nested = err.within("planner")
    assert nested.key == "planner.horizon" and nested.reason == err.reason
    assert str(nested) == f"parameter 'planner.horizon': {err.reason}"
    assert nested.within("planner") is nested  # already there
    assert ParamsFileError("x.yaml", "cannot be read").within("planner").key == "x.yaml"


def test_a_nested_error_names_the_whole_dotted_key() -> None:
    with pytest.raises(ConfigError) as caught:
        build_config(PlannerConfig, {"sampling": {"num_samples": 1}}, prefix="planner")
    assert caught.value.key == "planner.sampling.num_samples"
    assert caught.value.reason == "must be in [2, 100000], got 1"
    # A check across fields (__post_init__ of the outer config) is prefixed too.
    with pytest.raises(ConfigError) as caught:
        build_config(PlannerNodeConfig, {"road": {"lane_width": 3.0}})
    assert caught.value.key == "road.lane_width"


def test_ranges_live_with_their_fields_not_in_a_registry() -> None:
    """A class never built still describes its ranges; two classes with a field of one name
    keep their own."""

    @dataclasses.dataclass(frozen=True)
    class Fresh:
        speed: float = bounded(1.0, 0, 10.0, low_open=True)
        count: int = 3

        def __post_init__(self) -> None:
            check_fields(self)

    @dataclasses.dataclass(frozen=True)
    class Other:
        speed: float = bounded(1.0, -5.0, 5.0)

    assert field_bounds(Fresh, "speed") == Bounds(0, 10.0, low_open=True)
    assert field_bounds(Other, "speed") == Bounds(-5.0, 5.0)
    assert field_bounds(Fresh, "count") is None
    with pytest.raises(ConfigError, match=r"'speed': must be in \(0, 10.0\], got 0"):
        Fresh(speed=0)
    assert Fresh(speed=10.0).speed == 10.0


def _leaves(config: Any, prefix: str = "") -> list[tuple[Any, str, str]]:
    """(config instance, field name, dotted key) of every field of ``config``'s tree."""
    found = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            found += _leaves(value, f"{prefix}{f.name}.")
        else:
            found.append((config, f.name, f"{prefix}{f.name}"))
    return found


def _outside(bounds: Bounds, integer: bool) -> float:
    if bounds.low is not None:
        return bounds.low if bounds.low_open else bounds.low - (1 if integer else 1e-3)
    assert bounds.high is not None
    return bounds.high if bounds.high_open else bounds.high + (1 if integer else 1e-3)


@pytest.mark.parametrize("root", NODE_CONFIGS, ids=lambda c: type(c).__name__)
def test_every_declared_range_is_enforced_on_construction_naming_its_key(root: Any) -> None:
    """Each config with a bounded field calls check_fields: a value just outside the declared
    range, set directly or through the builder, stops with the field's dotted key."""
    checked = 0
    for config, name, key in _leaves(root):
        bounds = field_bounds(type(config), name)
        if bounds is None:
            continue
        bad = _outside(bounds, isinstance(getattr(config, name), int))
        with pytest.raises(ConfigError) as caught:
            dataclasses.replace(config, **{name: bad})
        assert caught.value.key == name
        values: dict[str, Any] = {}
        node = values
        *path, leaf = key.split(".")
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = bad
        with pytest.raises(ConfigError) as caught:
            build_config(type(root), values)
        assert caught.value.key == key, caught.value
        checked += 1
    assert checked >= 1


def test_every_cost_weight_is_at_least_zero() -> None:
    for f in dataclasses.fields(CostWeights):
        assert field_bounds(CostWeights, f.name) == Bounds(0), f.name


def test_overrides_are_dotted_keys_and_a_nested_mapping_is_the_same() -> None:
    base = {"planner": {"dt": 0.3, "sampling": {"num_samples": 1500, "samples_per_spline": 300}}}
    dotted = apply_overrides(base, {"planner.sampling.num_samples": 700})
    nested = apply_overrides(base, {"planner": {"sampling": {"num_samples": 700}}})
    assert dotted == nested == {"planner": {"dt": 0.3, "sampling": {
        "num_samples": 700, "samples_per_spline": 300}}}
    assert base["planner"]["sampling"]["num_samples"] == 1500  # not changed in place
    # A value replaces everything under its key; a namespace replaces a value.
    assert apply_overrides(base, {"planner.sampling": 3}) == {"planner": {"dt": 0.3,
                                                                          "sampling": 3}}
    assert apply_overrides({"a": 1}, {"a.b": 2}) == {"a": {"b": 2}}
    assert apply_overrides(base, {"planner": {}}) == base  # an empty mapping sets nothing


def test_every_loader_takes_the_same_overrides(tmp_path: Path) -> None:
    library = load_planner_config(PARAMS / "planner.yaml", {"sampling.num_samples": 700})
    assert library == load_planner_config(PARAMS / "planner.yaml",
                                          {"sampling": {"num_samples": 700}})
    node = load_planner_node_config(PARAMS / "planner.yaml",
                                    {"planner.sampling.num_samples": 700})
    setup = load_planner_setup(PARAMS / "planner.yaml", {"planner.sampling.num_samples": 700})
    assert library == node.planner == setup.planner
    assert library.sampling.num_samples == 700
    sim = load_sim_node_config(PARAMS / "sim.yaml", {"scenario.episode.dt": 0.2})
    assert sim.scenario.episode.dt == 0.2
    # The library reads planner.* and predictor.* only; node.* belongs to the node.
    path = tmp_path / "planner.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"node": {"bogus": 1}}}}))
    assert load_planner_setup(path).planner == PlannerConfig()
    with pytest.raises(ConfigError) as caught:
        load_planner_node_config(path)
    assert caught.value.key == "node.bogus"
    # A section's error names the full key, its overrides are relative to it.
    with pytest.raises(ConfigError) as caught:
        load_planner_config(PARAMS / "planner.yaml", {"horizon": 1})
    assert caught.value.key == "planner.horizon"
    with pytest.raises(ParamsFileError):
        load_config(PlannerConfig, tmp_path / "missing.yaml", "planner_node", section="planner")


def _planner_file(tmp_path: Path, name: str = "planner.yaml", **planner: Any) -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
        "planner": {"sampling": {"num_samples": 600, "samples_per_spline": 100},
                    "num_vehicles": 3, "prediction_horizon": 6, "dt": 0.2, **planner},
        "node": {"history_steps": 5, "frame_id": "world"}}}}))
    return path


def test_the_predictor_takes_what_it_shares_with_the_planner_from_the_planners_file(
        tmp_path: Path) -> None:
    planner = _planner_file(tmp_path)
    config = predictor_node_config({"planner_params": str(planner), "model": "cv"})
    assert (config.dt, config.history_steps, config.prediction_horizon, config.frame_id,
            config.warmup_candidates, config.warmup_vehicles) == (0.2, 5, 6, "world", 600, 3)
    assert set(FROM_PLANNER) == {"dt", "history_steps", "prediction_horizon", "frame_id",
                                 "warmup_candidates", "warmup_vehicles"}
    # Stated once: a shared key set here as well stops the node, naming it.
    for key in FROM_PLANNER:
        with pytest.raises(ConfigError, match="comes from planner_params") as caught:
            predictor_node_config({"planner_params": str(planner), key: 1})
        assert caught.value.key == key
    # A planner file that cannot serve names planner_params, with the planner's own key.
    bad = _planner_file(tmp_path, "bad.yaml", horizon=1)
    with pytest.raises(ConfigError, match="planner.horizon") as caught:
        predictor_node_config({"planner_params": str(bad)})
    assert caught.value.key == "planner_params"
    with pytest.raises(ConfigError) as caught:
        predictor_node_config({"planner_params": str(tmp_path / "none.yaml")})
    assert caught.value.key == "planner_params"
    # The predictor's own limits still apply to what it takes (K above max_candidates).
    with pytest.raises(ConfigError) as caught:
        predictor_node_config({"planner_params": str(planner), "max_candidates": 100})
    assert caught.value.key == "warmup_candidates"


def test_the_shipped_files_state_each_shared_quantity_once_and_agree() -> None:
    """predictor.yaml states none of what it takes from the planner (its defaults are the
    planner's values, for ros2 run on its own); the simulator, the world the stack runs in,
    states its step, history and frame, and the planner's file agrees with them."""
    predictor_file = yaml.safe_load((PARAMS / "predictor.yaml").read_text())
    stated = predictor_file["/**"]["ros__parameters"]
    assert not set(FROM_PLANNER) & set(stated)
    planner = load_planner_node_config(PARAMS / "planner.yaml")
    alone = load_predictor_node_config(PARAMS / "predictor.yaml")
    launched = load_predictor_node_config(PARAMS / "predictor.yaml",
                                          {"planner_params": str(PARAMS / "planner.yaml")})
    assert dataclasses.replace(launched, planner_params="") == alone
    sim = load_sim_node_config(PARAMS / "sim.yaml")
    episode = sim.scenario.episode
    assert math.isclose(planner.planner.dt, episode.dt)
    assert planner.node.history_steps == episode.history_steps
    assert planner.node.frame_id == sim.frame_id
