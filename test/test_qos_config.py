"""core/qos.py and the qos.* / diagnostics.* sections of the shipped params files (no ROS):
the files state the defaults (today's QoS, planned_path latched), a key set alone keeps its
topic's other defaults, and bad values are refused naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from iann_mppi_ros.core.config import ConfigError, build_config, read_ros_params
from iann_mppi_ros.core.health import PlannerHealthConfig, PredictorHealthConfig, SimHealthConfig
from iann_mppi_ros.core.qos import PlannerQos, PredictorQos, SimQos, TopicQos

ROOT = Path(__file__).resolve().parents[1]
FILES = [("planner.yaml", "planner_node", PlannerQos, PlannerHealthConfig),
         ("predictor.yaml", "predictor_node", PredictorQos, PredictorHealthConfig),
         ("sim.yaml", "sim_node", SimQos, SimHealthConfig)]


@pytest.mark.parametrize(("file", "node", "qos", "health"), FILES, ids=[f[0] for f in FILES])
def test_shipped_files_state_every_default(file, node, qos, health) -> None:
    values = read_ros_params(ROOT / "params" / file, node)
    assert build_config(qos, values["qos"]) == qos()
    assert build_config(health, values["diagnostics"]) == health()
    # every topic of the config is listed, with all four policies
    assert set(values["qos"]) == set(qos.__dataclass_fields__)
    assert all(set(v) == {"reliability", "durability", "history", "depth"}
               for v in values["qos"].values())


def test_defaults_are_todays_qos_with_the_path_latched() -> None:
    planner = PlannerQos()
    assert planner.traffic_state == TopicQos("reliable", "volatile", "keep_last", 10)
    assert planner.road_geometry == TopicQos("reliable", "transient_local", "keep_last", 1)
    assert planner.planned_path == TopicQos("reliable", "transient_local", "keep_last", 10)
    assert SimQos().tf.depth == 100 and SimQos().road_geometry.durability == "transient_local"
    assert PredictorQos().planned_path.durability == "volatile"  # matches a latched publisher


def test_one_key_keeps_the_topics_other_defaults() -> None:
    qos = build_config(PlannerQos, {"road_geometry": {"depth": 3},
                                    "traffic_state": {"reliability": "best_effort"}})
    assert qos.road_geometry == TopicQos("reliable", "transient_local", "keep_last", 3)
    assert qos.traffic_state == TopicQos("best_effort", "volatile", "keep_last", 10)
    assert qos.planned_path == PlannerQos().planned_path
    assert qos.traffic_state.describe() == "best_effort, volatile, keep_last 10"
    assert TopicQos(history="keep_all").describe() == "reliable, volatile, keep_all"


@pytest.mark.parametrize(("values", "key"), [
    ({"traffic_state": {"reliability": "mostly"}}, "traffic_state.reliability"),
    ({"traffic_state": {"durability": "persistent"}}, "traffic_state.durability"),
    ({"planned_path": {"depth": 0}}, "planned_path.depth"),
    ({"planned_path": {"depth": 10_001}}, "planned_path.depth"),
    ({"planned_path": {"depth": 2.5}}, "planned_path.depth"),
    ({"tf": {"depth": 5}}, "tf"),  # planner_node has no tf topic
])
def test_bad_values_are_refused_naming_the_key(values, key) -> None:
    with pytest.raises(ConfigError) as err:
        build_config(PlannerQos, values)
    assert err.value.key == key
