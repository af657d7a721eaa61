"""``lifecycle_manager``: brings managed nodes up (configure, then activate, in order), then exits.

    lifecycle_manager --ros-args -p node_names:="[predictor_node, planner_node]"

What the launch file runs beside planner_node and predictor_node started with autostart off:
every node of ``node_names`` (relative names resolve in this node's namespace) is configured
in order, then each is activated in order, so predictor_node serves before the planner plans.
Exit code 0 once all are active; 1 when one is missing (no lifecycle services within
``discovery_timeout_s``) or refuses or fails a transition (the node and the transition named;
the node's own log says why, e.g. its weights); 2 for invalid parameters. A stack's own lifecycle
manager (Nav2's, Autoware's) can take this one's place: the nodes are ordinary managed nodes.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.node_config.lifecycle_manager import (  # noqa: F401 - here too
    LifecycleManagerConfig,
    lifecycle_manager_config,
)
from iann_mppi_ros.ros.lifecycle import LifecycleError, bring_up
from iann_mppi_ros.ros.params import EXIT_INVALID_PARAMS, EXIT_OK, read_node_config

NODE_NAME = "lifecycle_manager"
EXIT_FAILED = 1


def resolve(node: Node, name: str) -> str:
    """``name`` as a fully qualified node name, relative names in ``node``'s namespace."""
    if name.startswith("/"):
        return name
    return f"{node.get_namespace().rstrip('/')}/{name}"


def main(args: Sequence[str] | None = None) -> int:
    rclpy.init(args=args)
    node = Node(NODE_NAME, automatically_declare_parameters_from_overrides=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        config = read_node_config(node, lifecycle_manager_config)
        targets = [resolve(node, name) for name in config.node_names]
        bring_up(node, targets, lambda timeout_s: executor.spin_once(timeout_sec=timeout_s),
                 discovery_timeout_s=config.discovery_timeout_s,
                 transition_timeout_s=config.transition_timeout_s,
                 log=node.get_logger().info)
        node.get_logger().info(f"active: {', '.join(targets)}")
    except ConfigError as err:
        print(f"[{NODE_NAME}] invalid parameters: {err}", file=sys.stderr)
        return EXIT_INVALID_PARAMS
    except LifecycleError as err:
        node.get_logger().error(str(err))
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_OK
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
