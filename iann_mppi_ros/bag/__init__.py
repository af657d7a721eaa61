"""rosbag2-compatible MCAP bags without a ROS install: write, read, reindex, compare.

ROS-free (no rclpy): the recorder and player nodes in :mod:`iann_mppi_ros.nodes` wrap it.
"""

from iann_mppi_ros.bag.compare import CommandComparison, compare_bags
from iann_mppi_ros.bag.metadata import BagError, BagInfo, TopicInfo
from iann_mppi_ros.bag.qos import QosSpec
from iann_mppi_ros.bag.reader import Bag, DecodedMessage, RawMessage, open_bag, read_bag
from iann_mppi_ros.bag.reindex import ReindexResult, reindex
from iann_mppi_ros.bag.writer import BagWriter

__all__ = [
    "Bag",
    "BagError",
    "BagInfo",
    "BagWriter",
    "CommandComparison",
    "DecodedMessage",
    "QosSpec",
    "RawMessage",
    "ReindexResult",
    "TopicInfo",
    "compare_bags",
    "open_bag",
    "read_bag",
    "reindex",
]
