"""The standard interfaces built into the venv where no ROS install provides them
(vendor_msgs/, scripts/setup.sh): their RIHS01 type hashes must equal a real Jazzy install's,
or a bag recorded here would not match the same topic recorded on a robot, and DDS peers
that check type hashes would not match."""

from __future__ import annotations

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from iann_mppi_ros.bag.msgdefs import type_hash

# Upstream Jazzy values. tf2_msgs: the ROS2_JAZZY type store of rosbags (generated from a real
# install) holds TFMessage and TF2Error; ackermann_msgs is not in it, and these two are the
# "golden" values another project's test (CARLA's ROS 2 native interface) lists for the
# canonical ackermann_msgs package. The rosidl type description of this build gives them.
UPSTREAM_HASHES = {
    "tf2_msgs/msg/TFMessage":
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "tf2_msgs/msg/TF2Error":
        "RIHS01_db2485e7d6a0ec75bf087e058ee45df682acc3a621ca7780503d10aac141809a",
    "ackermann_msgs/msg/AckermannDrive":
        "RIHS01_acf287a224a947dd1b0b87d6d76cdb73f497b0237b8fc73be2173b2ebbb82c99",
    "ackermann_msgs/msg/AckermannDriveStamped":
        "RIHS01_48ca7612a08d3bb72744fd98b71b7cf2ea24c6ad50fa4e1aa0bbad963c90d8cf",
}


@pytest.mark.parametrize("type_name", sorted(UPSTREAM_HASHES))
def test_type_hash_equals_upstream(type_name: str) -> None:
    assert type_hash(type_name) == UPSTREAM_HASHES[type_name]


def test_tf2_hashes_equal_the_rosbags_jazzy_store() -> None:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for name in ("tf2_msgs/msg/TFMessage", "tf2_msgs/msg/TF2Error"):
        assert store.hash_rihs01(name) == type_hash(name)


def test_ackermann_definition_hash_computed_independently() -> None:
    """rosbags' own RIHS01 implementation over the upstream field list gives the same hash."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = get_types_from_msg(
        "float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\n"
        "float32 acceleration\nfloat32 jerk\n", "ackermann_msgs/msg/AckermannDrive")
    types |= get_types_from_msg("std_msgs/Header header\nAckermannDrive drive\n",
                                "ackermann_msgs/msg/AckermannDriveStamped")
    store.register(types)
    for name in ("ackermann_msgs/msg/AckermannDrive", "ackermann_msgs/msg/AckermannDriveStamped"):
        assert store.hash_rihs01(name) == type_hash(name)


def test_messages_round_trip() -> None:
    from ackermann_msgs.msg import AckermannDrive, AckermannDriveStamped
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    tf = TFMessage(transforms=[TransformStamped(child_frame_id="car1/ego")])
    tf.transforms[0].transform.translation.x = 12.5
    back = deserialize_message(serialize_message(tf), TFMessage)
    assert back.transforms[0].child_frame_id == "car1/ego"
    assert back.transforms[0].transform.translation.x == 12.5
    drive = AckermannDriveStamped(drive=AckermannDrive(steering_angle=0.05, acceleration=-1.5))
    back = deserialize_message(serialize_message(drive), AckermannDriveStamped)
    assert back.drive.steering_angle == pytest.approx(0.05)
    assert back.drive.acceleration == -1.5
