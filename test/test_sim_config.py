"""Simulator config: params/sim.yaml is the defaults; bad keys, types and values are named."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from iann_mppi_ros.core.config import ConfigError
from sim_node.config import SimNodeConfig, load_sim_node_config, sim_node_config

PARAMS = Path(__file__).resolve().parents[1] / "params" / "sim.yaml"


def test_shipped_params_file_equals_the_defaults() -> None:
    config = load_sim_node_config(PARAMS)
    assert config == SimNodeConfig()
    scenario = config.scenario
    assert scenario.episode.dt == 0.3 and scenario.episode.history_steps == 8
    assert scenario.behaviors.cooperative.driver.time_headway == 1.6
    assert scenario.behaviors.cooperative.driver.s0 == 3.0
    assert scenario.behaviors.cooperative.p_yield == 1.0
    assert not scenario.behaviors.uncooperative.probabilistic_zone
    assert scenario.behaviors.probabilistic.p_yield == 0.125


def test_overrides_apply() -> None:
    config = sim_node_config(
        {"behavior": "cooperative",
         "scenario": {"traffic": {"num_vehicles": 5, "vehicles_behind_ego": 2}}}
    )
    assert config.behavior == "cooperative" and config.scenario.traffic.num_vehicles == 5
    assert config.scenario.road.lane_width == 4.0


@pytest.mark.parametrize(
    ("values", "key"),
    [
        ({"scenario": {"road": {"lane_widht": 4.0}}}, "scenario.road.lane_widht"),
        ({"scenario": {"traffic": {"num_vehicles": "eight"}}}, "scenario.traffic.num_vehicles"),
        ({"scenario": {"traffic": {"num_vehicles": 8.0}}}, "scenario.traffic.num_vehicles"),
        ({"scenario": {"episode": {"dt": "fast"}}}, "scenario.episode.dt"),
        ({"scenario": {"episode": {"dt": -0.3}}}, "scenario.episode.dt"),
        ({"mode": "sometimes"}, "mode"),
        ({"behavior": "polite"}, "behavior"),
        ({"seed": 1.5}, "seed"),
        ({"scenario": {"zones": {"forced_range": 0.0}}}, "scenario.zones.forced_range"),
        (
            {"scenario": {"behaviors": {"cooperative": {"p_yield": 1.5}}}},
            "scenario.behaviors.cooperative.p_yield",
        ),
        (
            {"scenario": {"behaviors": {"cooperative": {"driver": {"s0": -1.0}}}}},
            "scenario.behaviors.cooperative.driver.s0",
        ),
        (
            {"scenario": {"behaviors": {"probabilistic": {"driver": {"v0": 3.0}}}}},
            "scenario.behaviors.probabilistic.driver.v0",
        ),
        (
            {"scenario": {"behaviors": {"probabilistic": {"yield_model": "sometimes"}}}},
            "scenario.behaviors.probabilistic.yield_model",
        ),
        (
            {"scenario": {"behaviors": {"probabilistic": {"sticky": {"p_yield": -0.1}}}}},
            "scenario.behaviors.probabilistic.sticky.p_yield",
        ),
        (
            {"scenario": {"behaviors": {"probabilistic": {"sticky": {
                "lateral_speed_threshold": -0.2}}}}},
            "scenario.behaviors.probabilistic.sticky.lateral_speed_threshold",
        ),
        (
            {"scenario": {"behaviors": {"uncooperative": {"gap_draw_max": -1.0}}}},
            "scenario.behaviors.uncooperative.gap_draw_max",
        ),
        ({"scenario": {"road": {"target_lane": 5}}}, "scenario.road.target_lane"),
        ({"scenario": {"road": 4}}, "scenario.road"),
        ({"command_timeout_s": 0}, "command_timeout_s"),
    ],
)
def test_bad_values_raise_config_error_naming_the_key(values: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        sim_node_config(values)
    assert err.value.key == key
    assert key in str(err.value)


def test_bad_params_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"sim_node": {"ros__parameters": {"scenario": {"egoo": {}}}}}))
    with pytest.raises(ConfigError) as err:
        load_sim_node_config(path)
    assert err.value.key == "scenario.egoo"
