"""The merge-scenario traffic simulator (ROS-free core) and its rclpy node wrapper (``node``).

Headless use::

    from sim_node import SimConfig, TrafficWorld
    world = TrafficWorld(SimConfig())
    obs = world.reset(seed=0, behavior="probabilistic")
    obs, status = world.step((0.0, 0.0))
"""

from sim_node.config import SimConfig, SimNodeConfig, load_sim_node_config
from sim_node.metrics import EpisodeLog, EpisodeMetrics, episode_metrics
from sim_node.world import EpisodeStatus, TrafficWorld

__all__ = [
    "EpisodeLog",
    "EpisodeMetrics",
    "EpisodeStatus",
    "SimConfig",
    "SimNodeConfig",
    "TrafficWorld",
    "episode_metrics",
    "load_sim_node_config",
]
