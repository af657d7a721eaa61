"""Bag files without a ROS graph: rosbag2 layout, readers, reindex, compare, error handling.

Bags here are written with :class:`BagWriter` from CDR bytes made by rclpy's serializer, so
every field value is known; the recorder/player over ROS are in test_bag_ros.py.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
msgs = pytest.importorskip("iann_mppi_msgs.msg")
if not hasattr(msgs, "TrafficState"):
    pytest.skip("iann_mppi_msgs is not built", allow_module_level=True)

from iann_mppi_msgs.msg import (  # noqa: E402
    ControlCommand,
    RoadGeometry,
    TrafficState,
    VehicleState,
)
from mcap.reader import make_reader  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from iann_mppi_ros.bag import (  # noqa: E402
    BagError,
    BagWriter,
    QosSpec,
    compare_bags,
    msgdefs,
    open_bag,
    reindex,
)
from iann_mppi_ros.bag.config import RecorderConfig, ReplayConfig  # noqa: E402
from iann_mppi_ros.bag.metadata import read_metadata  # noqa: E402
from iann_mppi_ros.bag.qos import (  # noqa: E402
    INFINITE,
    dump_qos_profiles,
    parse_qos_profiles,
    replay_qos,
    subscription_qos,
)
from iann_mppi_ros.bag.yaml_emit import dump_yaml  # noqa: E402
from iann_mppi_ros.core.config import ConfigError, build_config  # noqa: E402
from iann_mppi_ros.tools import cli  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
T0 = 1_700_000_000_000_000_000  # ns since epoch
# What Fast DDS reports for remote publishers in Jazzy (history is not on the wire).
OFFER = QosSpec(history="unknown", depth=0, reliability="reliable", durability="volatile",
                deadline=INFINITE, lifespan=INFINITE, liveliness="automatic",
                liveliness_lease_duration=INFINITE)
LATCHED = QosSpec(**{**vars(OFFER), "durability": "transient_local"})
CMD_TYPE = "iann_mppi_msgs/msg/ControlCommand"
STATE_TYPE = "iann_mppi_msgs/msg/TrafficState"
ROAD_TYPE = "iann_mppi_msgs/msg/RoadGeometry"


def command(step: int, steering: float, acceleration: float) -> bytes:
    return serialize_message(ControlCommand(step=step, steering_angle=steering,
                                            acceleration=acceleration, status_text=f"s{step}"))


def state(step: int) -> bytes:
    vehicles = [VehicleState(id=k, x=10.0 * k + step, y=4.0, speed=2.5) for k in (1, 2, 3)]
    return serialize_message(TrafficState(step=step, ego=VehicleState(id=0, x=0.5 * step),
                                          vehicles=vehicles))


def write_command_bag(path: Path, commands: dict[int, tuple[float, float]],
                      dt_ns: int = 100_000_000, with_state: bool = False) -> None:
    """A bag with /control_command (one message per step, dt_ns apart) and optionally
    /traffic_state and a latched /road_geometry."""
    with BagWriter(path) as writer:
        writer.add_topic("/control_command", CMD_TYPE, [OFFER])
        if with_state:
            writer.add_topic("/road_geometry", ROAD_TYPE, [LATCHED])
            writer.add_topic("/traffic_state", STATE_TYPE, [OFFER])
            road = RoadGeometry(lane_centers_y=[0.0, 4.0], lane_width=4.0, target_lane=1)
            writer.write("/road_geometry", serialize_message(road), T0)
        for i, (step, (steering, accel)) in enumerate(sorted(commands.items())):
            if with_state:
                writer.write("/traffic_state", state(step), T0 + i * dt_ns + 1)
            writer.write("/control_command", command(step, steering, accel), T0 + i * dt_ns + 2)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bags") / "run_a"
    write_command_bag(path, {s: (0.01 * s, -0.1 * s) for s in range(10)}, with_state=True)
    return path


def run_cli(*argv: str, capsys) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# -- YAML layout, definitions, QoS ------------------------------------------------------------
def test_yaml_emitter_matches_yaml_cpp_layout():
    doc = {"a": {"b": [{"c": 1, "d": ""}, {"c": 2, "d": "x y"}], "e": None, "f": []},
           "g": "true", "h": False}
    text = dump_yaml(doc)
    assert text == ('a:\n  b:\n    - c: 1\n      d: ""\n    - c: 2\n      d: x y\n'
                    '  e: ~\n  f: []\ng: "true"\nh: false')
    assert yaml.safe_load(text) == doc


def test_definition_concatenates_dependencies_like_rosbag2():
    definition = msgdefs.message_definition(STATE_TYPE)
    assert definition.encoding == "ros2msg"
    own = (Path(sys.prefix) / "share/iann_mppi_msgs/msg/TrafficState.msg").read_text()
    assert definition.text.startswith(own)
    # Dependencies, as written in the .msg files, depth first in sorted order, each once.
    headers = re.findall(r"^={80}\nMSG: (\S+)\n", definition.text, flags=re.M)
    assert headers == ["iann_mppi_msgs/VehicleState", "std_msgs/Header",
                       "builtin_interfaces/Time"]
    assert msgdefs.message_definition("no_such_pkg/msg/Nope").encoding == "unknown"


def test_type_hash_comes_from_rosidl_json():
    digest = msgdefs.type_hash(CMD_TYPE)
    assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", digest)
    doc = json.loads((Path(sys.prefix) / "share/iann_mppi_msgs/msg/ControlCommand.json")
                     .read_text())
    assert digest == doc["type_hashes"][0]["hash_string"]


def test_qos_strings_and_adaptation():
    text = dump_qos_profiles([LATCHED])
    assert text.startswith("- history: unknown\n  depth: 0\n  reliability: reliable\n"
                           "  durability: transient_local\n  deadline:\n    sec: 9223372036\n")
    assert parse_qos_profiles(text) == [LATCHED]
    # Version <= 8 bags store rmw enum integers.
    old = yaml.safe_load(text)
    old[0].update(history=3, reliability=1, durability=1, liveliness=1)
    assert parse_qos_profiles(old) == [LATCHED]
    assert subscription_qos([LATCHED], 100).durability == "transient_local"
    mixed = subscription_qos([LATCHED, QosSpec(reliability="best_effort")], 100)
    assert (mixed.reliability, mixed.durability) == ("best_effort", "volatile")
    assert replay_qos([LATCHED]).durability == "transient_local"
    assert replay_qos([LATCHED]).depth == 10


def test_configs_name_bad_keys():
    with pytest.raises(ConfigError) as err:
        build_config(RecorderConfig, {"bogus": 1})
    assert err.value.key == "bogus"
    with pytest.raises(ConfigError) as err:
        build_config(RecorderConfig, {"flush_period_s": 5.0})
    assert err.value.key == "flush_period_s"
    with pytest.raises(ConfigError) as err:
        build_config(ReplayConfig, {"remap": ["nonsense"]})
    assert err.value.key == "remap[0]"


# -- the bag layout -----------------------------------------------------------------------------
def test_metadata_yaml_is_rosbag2_version_9(bag):
    text = (bag / "metadata.yaml").read_text()
    assert not text.endswith("\n")  # like rosbag2's yaml-cpp output
    doc = yaml.safe_load(text)["rosbag2_bagfile_information"]
    assert list(doc) == ["version", "storage_identifier", "duration", "starting_time",
                         "message_count", "topics_with_message_count", "compression_format",
                         "compression_mode", "relative_file_paths", "files", "custom_data",
                         "ros_distro"]
    assert doc["version"] == 9 and doc["storage_identifier"] == "mcap"
    assert doc["ros_distro"] == "jazzy" and doc["custom_data"] is None
    assert doc["relative_file_paths"] == ["run_a_0.mcap"]
    assert doc["message_count"] == 21
    assert doc["starting_time"]["nanoseconds_since_epoch"] == T0
    assert doc["duration"]["nanoseconds"] == 9 * 100_000_000 + 2
    assert doc["files"] == [{"path": "run_a_0.mcap", "starting_time": doc["starting_time"],
                             "duration": doc["duration"], "message_count": 21}]
    topics = {t["topic_metadata"]["name"]: t for t in doc["topics_with_message_count"]}
    assert {n: t["message_count"] for n, t in topics.items()} == {
        "/control_command": 10, "/road_geometry": 1, "/traffic_state": 10}
    road = topics["/road_geometry"]["topic_metadata"]
    assert road["type"] == ROAD_TYPE and road["serialization_format"] == "cdr"
    assert road["type_description_hash"] == msgdefs.type_hash(ROAD_TYPE)
    # Version 9: a YAML list of profiles with policy names.
    assert road["offered_qos_profiles"][0]["durability"] == "transient_local"


def test_mcap_layout_is_rosbag2s(bag):
    with (bag / "run_a_0.mcap").open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {CMD_TYPE, STATE_TYPE, ROAD_TYPE}
        for schema in schemas.values():
            assert schema.encoding == "ros2msg"
            assert schema.data.decode() == msgdefs.message_definition(schema.name).text
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert channel.metadata["topic_type_hash"] == msgdefs.type_hash(
                summary.schemas[channel.schema_id].name)
            assert parse_qos_profiles(channel.metadata["offered_qos_profiles"])
        assert summary.statistics.message_count == 21
        assert summary.chunk_indexes and all(c.compression == "" for c in summary.chunk_indexes)
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(records) == 1
        inner = yaml.safe_load(records[0].metadata["serialized_metadata"])
        assert inner == yaml.safe_load((bag / "metadata.yaml").read_text())[
            "rosbag2_bagfile_information"]
        assert sum(1 for _ in reader.iter_messages()) == 21


def test_rosbags_anyreader_decodes_values(bag):
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert reader.message_count == 21
        decoded = [(c.topic, t, reader.deserialize(raw, c.msgtype))
                   for c, t, raw in reader.messages()]
    commands = [m for topic, _, m in decoded if topic == "/control_command"]
    assert [c.step for c in commands] == list(range(10))
    assert commands[3].steering_angle == pytest.approx(0.03)
    assert commands[3].status_text == "s3"
    states = [m for topic, _, m in decoded if topic == "/traffic_state"]
    assert [v.x for v in states[4].vehicles] == [14.0, 24.0, 34.0]
    road = next(m for topic, _, m in decoded if topic == "/road_geometry")
    assert list(road.lane_centers_y) == [0.0, 4.0] and road.target_lane == 1


def test_info_lists_topics(bag, capsys):
    code, out, _ = run_cli("bag", "info", str(bag), capsys=capsys)
    assert code == 0
    assert "Messages:          21" in out
    assert ("Topic: /control_command | Type: iann_mppi_msgs/msg/ControlCommand | Count: 10 | "
            "Serialization Format: cdr") in out
    assert "Duration:          0.900000002s" in out


def test_bag_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["bag", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for name in ("info", "play", "reindex", "compare"):
        assert name in out


# -- compare ----------------------------------------------------------------------------------
def test_compare_reports_the_known_difference(tmp_path, capsys):
    base = {s: (0.01 * s, 0.1) for s in range(10)}
    other = {s: base.get(s, (0.0, 0.0)) for s in range(2, 12)}
    other[5] = (other[5][0] + 0.02, other[5][1])
    other[7] = (other[7][0], other[7][1] - 0.3)
    write_command_bag(tmp_path / "a", base)
    write_command_bag(tmp_path / "b", other, dt_ns=50_000_000)  # timing must not matter
    result = compare_bags(tmp_path / "a", tmp_path / "b")
    assert result.common_steps == 8
    assert result.only_in_a == [0, 1] and result.only_in_b == [10, 11]
    assert result.max_abs_d_steering == pytest.approx(0.02)
    assert result.mean_abs_d_steering == pytest.approx(0.02 / 8)
    assert result.max_abs_d_acceleration == pytest.approx(0.3)
    assert result.mean_abs_d_acceleration == pytest.approx(0.3 / 8)

    code, out, _ = run_cli("bag", "compare", str(tmp_path / "a"), str(tmp_path / "b"),
                           "--json", capsys=capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["max_abs_d_steering"] == pytest.approx(0.02)
    assert doc["only_in_b"] == [10, 11]
    code, out, _ = run_cli("bag", "compare", str(tmp_path / "a"), str(tmp_path / "a"),
                           capsys=capsys)
    assert code == 0 and "max 0 " in out


def test_a_topic_filter_with_an_absent_topic_reads_nothing_for_it(tmp_path, capsys):
    """It read every message (622 of the sample bag for '/nonexistent'); now nothing for the
    absent topic, with a warning naming it; `bag compare --topic` refuses it (exit 2)."""
    from iann_mppi_ros.bag.reader import MissingTopicsWarning, read_bag

    sample = ROOT / "bags" / "sample_merge"
    with pytest.warns(MissingTopicsWarning, match="no /nonexistent in the bag"):
        assert read_bag(sample, topics=["/nonexistent"]) == []
    with pytest.warns(MissingTopicsWarning, match="/nonexistent"):
        mixed = read_bag(sample, topics=["/nonexistent", "/control_command"])
    commands = read_metadata(sample).topics
    expected = next(t.message_count for t in commands if t.name == "/control_command")
    assert {m.topic for m in mixed} == {"/control_command"} and len(mixed) == expected > 0
    with pytest.warns(MissingTopicsWarning, match="/nonexistent"):
        assert list(open_bag(sample).messages(topics=["/nonexistent"])) == []
    assert read_bag(sample, topics=[]) == []

    code, out, err = run_cli("bag", "compare", str(sample), str(sample), "--topic",
                             "/nonexistent", capsys=capsys)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "topic '/nonexistent' is not in" in err and "/control_command" in err


def test_multi_clock_report_names_a_clock_the_bag_lacks(bag):
    """`multi`'s clock report crashed with KeyError '/rosout' on a bag without a clock."""
    from iann_mppi_ros.tools.stack.multi_vehicle import bag_clock_report

    assert bag_clock_report(bag, 2) == ["  /clock: not in the bag (no clock recorded)",
                                        "  /car2/clock: not in the bag (no clock recorded)"]
    (line,) = bag_clock_report(bag.parent / "missing", 2)
    assert line.startswith("  no clock report: ") and "missing" in line


# -- damage: clean errors, reindex ------------------------------------------------------------
def test_truncated_and_corrupt_bags_give_one_line_errors(bag, tmp_path, capsys):
    truncated = tmp_path / "truncated"
    shutil.copytree(bag, truncated)
    mcap = truncated / "run_a_0.mcap"
    mcap.write_bytes(mcap.read_bytes()[:-300])
    with pytest.raises(BagError, match="truncated"):
        open_bag(truncated)

    corrupt = tmp_path / "corrupt"
    shutil.copytree(bag, corrupt)
    data = bytearray((corrupt / "run_a_0.mcap").read_bytes())
    data[600:640] = b"\xff" * 40  # inside the first chunk: its CRC no longer matches
    (corrupt / "run_a_0.mcap").write_bytes(bytes(data))
    with pytest.raises(BagError, match="corrupt"):
        list(open_bag(corrupt).messages())

    (tmp_path / "no_metadata").mkdir()
    with pytest.raises(BagError, match="reindex"):
        open_bag(tmp_path / "no_metadata")

    for path in (truncated, corrupt, tmp_path / "missing"):
        code, out, err = run_cli("bag", "info", str(path), capsys=capsys) if path != corrupt \
            else run_cli("bag", "compare", str(path), str(bag), capsys=capsys)
        assert code == 1
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err

    # The console scripts, as users run them: one line, no traceback, non-zero.
    for argv in ([str(BIN / "iann-mppi"), "bag", "play", str(truncated)],
                 [str(BIN / "bag_replay"), str(corrupt / "run_a_0.mcap"), "--rate", "10"]):
        done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        assert done.returncode == 1, done.stderr
        assert "Traceback" not in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_reindex_recovers_flushed_chunks(tmp_path):
    path = tmp_path / "killed"
    writer = BagWriter(path)
    writer.add_topic("/control_command", CMD_TYPE, [OFFER])
    sizes = []
    for i in range(30):
        writer.write("/control_command", command(i, 0.0, 0.0), T0 + i * 10_000_000)
        if i % 10 == 9:
            writer.flush()
            sizes.append(writer.mcap_path.stat().st_size)
    # A "SIGKILL" after 25 messages: the file as the OS holds it, no footer, no metadata.yaml.
    writer.write("/control_command", command(99, 0.0, 0.0), T0 + 10**9)
    cut = writer.mcap_path.read_bytes()
    killed = cut[:sizes[1]] + b"\x06\x10\x00\x00"  # plus the start of a half-written record
    writer.close()
    writer.mcap_path.write_bytes(killed)
    (path / "metadata.yaml").unlink()
    with pytest.raises(BagError):
        open_bag(path)

    result = reindex(path)
    assert result.message_count == 20 and not result.complete
    info = read_metadata(path)
    assert info.message_count == 20 and info.topics[0].message_count == 20
    assert info.topics[0].offered_qos_profiles == [OFFER]
    steps = [m.log_time_ns for m in open_bag(path).messages()]
    assert steps == [T0 + i * 10_000_000 for i in range(20)]
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert reader.message_count == 20


def test_metadata_yaml_and_mcap_record_byte_for_byte_as_recorded(tmp_path):
    """The shipped sample bag's metadata.yaml (written by bag_recorder, in yaml-cpp's layout),
    re-emitted from what it says, is the same bytes; so is its MCAP rosbag2 record, and the
    QoS strings of its channels."""
    from iann_mppi_ros.bag.metadata import metadata_yaml, read_metadata, serialized_metadata

    sample = ROOT / "bags" / "sample_merge"
    info = read_metadata(sample)
    assert metadata_yaml(info) == (sample / "metadata.yaml").read_text()
    (mcap_file,) = sample.glob("*.mcap")
    with mcap_file.open("rb") as f:
        reader = make_reader(f)
        record = next(m for m in reader.iter_metadata() if m.name == "rosbag2")
        channels = list(reader.get_summary().channels.values())
    assert serialized_metadata(info) == record.metadata["serialized_metadata"]
    for channel in channels:
        text = channel.metadata["offered_qos_profiles"]
        assert dump_qos_profiles(parse_qos_profiles(text)) == text


def test_qos_policy_names_round_trip_through_rclpy():
    """The policy tables (rosbags') name rclpy's enum values as rosbag2 writes them, and every
    named policy maps back to the same rclpy value."""
    from rclpy import qos as rq

    from iann_mppi_ros.bag import qos

    pairs = ((qos.HISTORY, rq.HistoryPolicy), (qos.RELIABILITY, rq.ReliabilityPolicy),
             (qos.DURABILITY, rq.DurabilityPolicy), (qos.LIVELINESS, rq.LivelinessPolicy))
    for table, enum in pairs:
        for member in enum:
            assert table[member.value] == member.name.lower()
    assert qos.RELIABILITY[2] == "best_effort" and qos.DURABILITY[1] == "transient_local"
    spec = qos.QosSpec(reliability="best_effort", durability="transient_local",
                       liveliness="manual_by_topic")
    profile = qos.to_rclpy(spec)
    assert profile.reliability == rq.ReliabilityPolicy.BEST_EFFORT
    assert profile.durability == rq.DurabilityPolicy.TRANSIENT_LOCAL
    assert profile.liveliness == rq.LivelinessPolicy.MANUAL_BY_TOPIC
    assert qos.qos_from_rclpy(profile).reliability == "best_effort"
