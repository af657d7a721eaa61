"""lifecycle_manager's parameters: which managed nodes it brings up and how long it waits."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from iann_mppi_ros.core.config import bounded, build_config, check, check_fields


@dataclass(frozen=True)
class LifecycleManagerConfig:
    # managed nodes to bring up, in this order (relative names: in this node's namespace)
    node_names: tuple[str, ...] = ("predictor_node", "planner_node")
    discovery_timeout_s: float = bounded(  # [s] wait this long for each node's lifecycle services
        60.0, 0, low_open=True)
    # [s] each transition's answer (predictor_node's configure loads and warms up its model)
    transition_timeout_s: float = bounded(300.0, 0, low_open=True)

    def __post_init__(self) -> None:
        check_fields(self)
        check(bool(self.node_names) and all(self.node_names), "node_names",
              f"must name at least one node, got {list(self.node_names)}")


def lifecycle_manager_config(values: Mapping[str, Any]) -> LifecycleManagerConfig:
    return build_config(LifecycleManagerConfig, values)
