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


# Autoware (vendor_msgs/autoware_*_msgs). Control, Lateral, Longitudinal: the values CARLA's
# ROS 2 native interface lists as golden, from a real build of autoware_control_msgs. The
# perception and planning ones: no published value was found; these are what rosbags' own
# RIHS01 implementation gives over upstream's field lists (autoware_msgs 1.12.0, below), the
# same as this rosidl build.
AUTOWARE_HASHES = {
    "autoware_control_msgs/msg/Control":
        "RIHS01_7818be59aa790ebb777db06e55a2c15e3756de4cc35c80b1e8271afc5bab2e9d",
    "autoware_control_msgs/msg/Lateral":
        "RIHS01_94d39634041a92db4e460dae93def564fbeb89142e9c64f9c2ed540a182935a1",
    "autoware_control_msgs/msg/Longitudinal":
        "RIHS01_4ac4a6b5085ee6bb12067b763568abbf68ec3f2baf64b49e1da360aa6413edc1",
    "autoware_perception_msgs/msg/ObjectClassification":
        "RIHS01_38131fef2df46486c20c12c238faf778328309f4c3e9daa6ffd621732e48dd19",
    "autoware_perception_msgs/msg/Shape":
        "RIHS01_1a32ac3073c17e4822d39b7f4c263eb1c4a2bacbf707d6db96e77e867063562b",
    "autoware_perception_msgs/msg/TrackedObject":
        "RIHS01_3feae2f15953814466d9c0b88485f423d18d94c351877d8fd1645270222c3526",
    "autoware_perception_msgs/msg/TrackedObjectKinematics":
        "RIHS01_9bcc5af91f7802926c091b89fea44d29f8ce04cb34bd62b98844afab21e49ec7",
    "autoware_perception_msgs/msg/TrackedObjects":
        "RIHS01_3559bd4e62ce8a4d96e32720c02bbe656cc090bb2b3f3f91f52a7c3ab095417a",
    "autoware_planning_msgs/msg/LaneletPrimitive":
        "RIHS01_1823a1e661272381454d62c1100d871f0271fee35a69ab6b7856c33762168825",
    "autoware_planning_msgs/msg/LaneletRoute":
        "RIHS01_ad6699d22cb153b658bad201b9e36a7870230388902c1b0d052d3198062f64ed",
    "autoware_planning_msgs/msg/LaneletSegment":
        "RIHS01_723019ec2e5059db25a3a8fbcbca8788095a179457f4f3c031d0b043ba4a9e2b",
    "autoware_planning_msgs/msg/Trajectory":
        "RIHS01_8259168af0abd0d3fa8297048f83aae4dad0955bd2d4e0904bcdc4f6f99a61b2",
    "autoware_planning_msgs/msg/TrajectoryPoint":
        "RIHS01_7c702c786bee4e719bb38aa03d89ec917c55f7e89369351db51125052f6328c6",
}
# Upstream's field lists (the interface; constants do not enter the hash).
AUTOWARE_FIELDS = {
    "autoware_control_msgs/msg/Lateral":
        "builtin_interfaces/Time stamp\nbuiltin_interfaces/Time control_time\n"
        "float32 steering_tire_angle\nfloat32 steering_tire_rotation_rate\n"
        "bool is_defined_steering_tire_rotation_rate\n",
    "autoware_control_msgs/msg/Longitudinal":
        "builtin_interfaces/Time stamp\nbuiltin_interfaces/Time control_time\n"
        "float32 velocity\nfloat32 acceleration\nfloat32 jerk\nbool is_defined_acceleration\n"
        "bool is_defined_jerk\n",
    "autoware_control_msgs/msg/Control":
        "builtin_interfaces/Time stamp\nbuiltin_interfaces/Time control_time\n"
        "Lateral lateral\nLongitudinal longitudinal\n",
    "autoware_perception_msgs/msg/ObjectClassification": "uint8 label\nfloat32 probability\n",
    "autoware_perception_msgs/msg/Shape":
        "uint8 type\ngeometry_msgs/Polygon footprint\ngeometry_msgs/Vector3 dimensions\n",
    "autoware_perception_msgs/msg/TrackedObjectKinematics":
        "geometry_msgs/PoseWithCovariance pose_with_covariance\n"
        "geometry_msgs/TwistWithCovariance twist_with_covariance\n"
        "geometry_msgs/AccelWithCovariance acceleration_with_covariance\n"
        "uint8 orientation_availability\nbool is_stationary\n",
    "autoware_perception_msgs/msg/TrackedObject":
        "unique_identifier_msgs/UUID object_id\nfloat32 existence_probability\n"
        "ObjectClassification[] classification\nTrackedObjectKinematics kinematics\n"
        "Shape shape\n",
    "autoware_perception_msgs/msg/TrackedObjects":
        "std_msgs/Header header\nTrackedObject[] objects\n",
    "autoware_planning_msgs/msg/TrajectoryPoint":
        "builtin_interfaces/Duration time_from_start\ngeometry_msgs/Pose pose\n"
        "float32 longitudinal_velocity_mps\nfloat32 lateral_velocity_mps\n"
        "float32 acceleration_mps2\nfloat32 heading_rate_rps\nfloat32 front_wheel_angle_rad\n"
        "float32 rear_wheel_angle_rad\n",
    "autoware_planning_msgs/msg/Trajectory":
        "std_msgs/Header header\nautoware_planning_msgs/TrajectoryPoint[] points\n",
    "autoware_planning_msgs/msg/LaneletPrimitive": "int64 id\nstring primitive_type\n",
    "autoware_planning_msgs/msg/LaneletSegment":
        "autoware_planning_msgs/LaneletPrimitive preferred_primitive\n"
        "autoware_planning_msgs/LaneletPrimitive[] primitives\n",
    "autoware_planning_msgs/msg/LaneletRoute":
        "std_msgs/Header header\ngeometry_msgs/Pose start_pose\ngeometry_msgs/Pose goal_pose\n"
        "autoware_planning_msgs/LaneletSegment[] segments\nunique_identifier_msgs/UUID uuid\n"
        "bool allow_modification\n",
}


@pytest.mark.parametrize("type_name", sorted(AUTOWARE_HASHES))
def test_autoware_type_hash(type_name: str) -> None:
    pytest.importorskip(type_name.split("/")[0] + ".msg")
    assert type_hash(type_name) == AUTOWARE_HASHES[type_name]


def test_autoware_hashes_computed_independently_from_upstream_fields() -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = get_types_from_msg("uint8[16] uuid", "unique_identifier_msgs/msg/UUID")
    for name, fields in AUTOWARE_FIELDS.items():
        types |= get_types_from_msg(fields, name)
    store.register(types)
    assert {n: store.hash_rihs01(n) for n in AUTOWARE_FIELDS} == AUTOWARE_HASHES


def test_autoware_messages_round_trip() -> None:
    pytest.importorskip("autoware_perception_msgs.msg")
    from autoware_control_msgs.msg import Control
    from autoware_perception_msgs.msg import ObjectClassification, TrackedObject, TrackedObjects
    from autoware_planning_msgs.msg import Trajectory, TrajectoryPoint

    objects = TrackedObjects(objects=[TrackedObject(existence_probability=0.5)])
    objects.objects[0].classification = [ObjectClassification(label=ObjectClassification.BUS)]
    objects.objects[0].object_id.uuid[3] = 200
    back = deserialize_message(serialize_message(objects), TrackedObjects)
    assert back.objects[0].classification[0].label == 3
    assert back.objects[0].object_id.uuid[3] == 200
    control = Control()
    control.lateral.steering_tire_angle = 0.25
    control.longitudinal.is_defined_acceleration = True
    back = deserialize_message(serialize_message(control), Control)
    assert (back.lateral.steering_tire_angle, back.longitudinal.is_defined_acceleration) == \
        (0.25, True)
    trajectory = Trajectory(points=[TrajectoryPoint(longitudinal_velocity_mps=3.5)])
    back = deserialize_message(serialize_message(trajectory), Trajectory)
    assert back.points[0].longitudinal_velocity_mps == 3.5
