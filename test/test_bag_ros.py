"""bag_recorder and bag_replay over ROS: recording (in process and as a process stopped by
SIGINT/SIGTERM/SIGKILL), reading back with rosbags and mcap, replay with /clock, rate, remap.

Topics live under a per-run namespace so a colliding ROS_DOMAIN_ID of another test run on
the machine cannot add messages to the counts.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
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
from mcap.records import Message  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from iann_mppi_ros.bag import (  # noqa: E402
    BagError,
    BagWriter,
    msgdefs,
    open_bag,
    read_bag,
    reindex,
)
from iann_mppi_ros.bag.qos import parse_qos_profiles  # noqa: E402
from iann_mppi_ros.nodes.bag_recorder import Recording, record  # noqa: E402
from iann_mppi_ros.nodes.bag_replay import play  # noqa: E402

BIN = Path(sys.executable).parent
NS = f"/bagtest{os.getpid()}"
STATE, COMMAND, ROAD = f"{NS}/traffic_state", f"{NS}/control_command", f"{NS}/road_geometry"
TOPICS = [STATE, COMMAND, ROAD]
N = 20
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def traffic(i: int) -> TrafficState:
    msg = TrafficState(step=i, ego=VehicleState(id=0, x=0.5 * i, y=0.25, speed=2.5),
                       vehicles=[VehicleState(id=k, x=10.0 * k + i, y=4.0) for k in (1, 2, 3)])
    msg.header.stamp.sec = i
    return msg


def command(i: int) -> ControlCommand:
    return ControlCommand(step=i, steering_angle=0.01 * i - 0.05,
                          acceleration=0.1 * (i % 5) - 0.2, status_text=f"s{i}")


ROAD_MSG = RoadGeometry(lane_centers_y=[0.0, 4.0], lane_width=4.0, boundary_low_y=-2.0,
                        boundary_high_y=6.0, source_lane=0, target_lane=1)


class Talker(Node):
    """The publishers a simulator and planner would have (road latched, published at once)."""

    def __init__(self, context: Context) -> None:
        super().__init__("bag_test_talker", context=context)
        self.road = self.create_publisher(RoadGeometry, ROAD, LATCHED)
        self.state = self.create_publisher(TrafficState, STATE, RELIABLE)
        self.command = self.create_publisher(ControlCommand, COMMAND, RELIABLE)
        self.road.publish(ROAD_MSG)

    def wait_matched(self, timeout_s: float = 10.0) -> None:
        """Until the recorder's subscriptions matched all three publishers."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in (self.road, self.state, self.command)):
                return
            time.sleep(0.02)
        raise AssertionError("the recorder never subscribed")

    def publish(self, count: int, period_s: float = 0.0, first: int = 0) -> None:
        for i in range(first, first + count):
            self.state.publish(traffic(i))
            self.command.publish(command(i))
            if period_s:
                time.sleep(period_s)


class Listener(Node):
    """Subscribes what a replay should publish; spun in a background thread."""

    def __init__(self, context: Context, command_topic: str = COMMAND) -> None:
        super().__init__("bag_test_listener", context=context)
        self.got: dict[str, list] = {STATE: [], command_topic: [], ROAD: []}
        self.times: dict[str, list[float]] = {k: [] for k in self.got}
        self.clock: list[int] = []
        for topic, kind, qos in ((STATE, TrafficState, RELIABLE),
                                 (command_topic, ControlCommand, RELIABLE),
                                 (ROAD, RoadGeometry, LATCHED)):
            self.create_subscription(kind, topic, self._keep(topic), qos)
        self.create_subscription(
            Clock, "/clock",
            lambda m: self.clock.append(m.clock.sec * 10**9 + m.clock.nanosec), RELIABLE)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _keep(self, topic: str) -> Callable:
        def keep(msg) -> None:
            self.got[topic].append(msg)
            self.times[topic].append(time.monotonic())
        return keep

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.02)

    def wait_for(self, topic: str, count: int, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.got[topic]) < count and time.monotonic() < deadline:
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._executor.shutdown()
        self.destroy_node()


def recorder_process(output: Path, *extra: str) -> subprocess.Popen:
    topics = "[" + ", ".join(TOPICS) + "]"
    return subprocess.Popen(
        [str(BIN / "bag_recorder"), "--output", str(output), "--ros-args",
         "-p", f"topics:={topics}", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def messages_on_disk(path: Path) -> int:
    """Messages in the flushed part of a bag being written (read like reindex does)."""
    count = 0
    try:
        with next(path.glob("*.mcap")).open("rb") as f:
            for item in StreamReader(f).records:
                count += isinstance(item, Message)
    except Exception:  # noqa: BLE001 - the unflushed end of the file
        pass
    return count


def wait_on_disk(path: Path, count: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while messages_on_disk(path) < count:
        assert time.monotonic() < deadline, f"the recorder wrote {messages_on_disk(path)}"
        time.sleep(0.1)


def assert_messages_match(path: Path, count: int) -> None:
    """Every published value comes back through rosbags' AnyReader."""
    messages = read_bag(path)
    by_topic: dict[str, list] = {t: [] for t in TOPICS}
    for m in messages:
        by_topic[m.topic].append(m.msg)
    assert [m.step for m in by_topic[STATE]] == list(range(count))
    assert [m.step for m in by_topic[COMMAND]] == list(range(count))
    for i, (s, c) in enumerate(zip(by_topic[STATE], by_topic[COMMAND], strict=True)):
        assert s.header.stamp.sec == i and s.ego.x == 0.5 * i
        assert [v.x for v in s.vehicles] == [10.0 * k + i for k in (1, 2, 3)]
        assert c.steering_angle == pytest.approx(command(i).steering_angle)
        assert c.acceleration == pytest.approx(command(i).acceleration)
        assert c.status_text == f"s{i}"
    assert len(by_topic[ROAD]) == 1
    assert list(by_topic[ROAD][0].lane_centers_y) == [0.0, 4.0]


@pytest.fixture(scope="module")
def recorded(ros_domain, tmp_path_factory) -> Path:
    """N states and commands at 20 Hz plus the latched road, recorded in process."""
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    path = tmp_path_factory.mktemp("rec") / "inproc"
    try:
        talker = Talker(context)  # the road is published before the recorder exists
        with Recording(path, TOPICS, context=context) as rec:
            assert rec.wait_for_topics(TOPICS)
            talker.wait_matched()
            talker.publish(N, period_s=0.05)
            deadline = time.monotonic() + 5.0
            while rec.message_count < 2 * N + 1 and time.monotonic() < deadline:
                time.sleep(0.02)
        talker.destroy_node()
    finally:
        context.try_shutdown()
    return path


def test_in_process_recording_reads_back(recorded):
    info = open_bag(recorded).info
    assert {t.name: t.message_count for t in info.topics} == {STATE: N, COMMAND: N, ROAD: 1}
    assert info.message_count == 2 * N + 1
    assert_messages_match(recorded, N)

    with (recorded / "inproc_0.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(TOPICS)
        for topic, channel in channels.items():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            # The hash rclpy reported for the publisher is rosidl's.
            assert channel.metadata["topic_type_hash"] == msgdefs.type_hash(schema.name)
            offered = parse_qos_profiles(channel.metadata["offered_qos_profiles"])
            assert [q.reliability for q in offered] == ["reliable"]
            assert offered[0].durability == ("transient_local" if topic == ROAD else "volatile")
        assert summary.statistics.message_count == 2 * N + 1
    with AnyReader([recorded], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert reader.message_count == 2 * N + 1


def test_record_api_stops_after_duration(ros_context, tmp_path):
    talker = Talker(ros_context)  # only the latched road: published before recording
    try:
        started = time.monotonic()
        info = record(tmp_path / "bag", [ROAD], duration_s=0.5, context=ros_context)
        elapsed = time.monotonic() - started
    finally:
        talker.destroy_node()
    assert 0.4 < elapsed < 3.0
    assert info.message_count == 1 and info.topics[0].name == ROAD
    assert [m.msg.target_lane for m in read_bag(tmp_path / "bag")] == [1]


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_recorder_process_stops_cleanly(ros_context, tmp_path, stop_signal):
    talker = Talker(ros_context)
    proc = recorder_process(tmp_path / "bag")
    try:
        talker.wait_matched()
        talker.publish(N)
        wait_on_disk(tmp_path / "bag", 2 * N + 1)  # everything is recorded before the signal
        proc.send_signal(stop_signal)
        _, err = proc.communicate(timeout=15)
    finally:
        proc.kill()
        talker.destroy_node()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    info = open_bag(tmp_path / "bag").info  # metadata.yaml exists: the bag was finished
    assert {t.name: t.message_count for t in info.topics} == {STATE: N, COMMAND: N, ROAD: 1}
    assert_messages_match(tmp_path / "bag", N)


def test_sigkill_loses_at_most_the_last_second(ros_context, tmp_path):
    talker = Talker(ros_context)
    proc = recorder_process(tmp_path / "bag", "-p", "flush_period_s:=0.5")
    rate_hz, count = 20, 50
    try:
        talker.wait_matched()
        talker.publish(count, period_s=1.0 / rate_hz)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        proc.kill()
        proc.communicate()
        talker.destroy_node()
    assert not (tmp_path / "bag" / "metadata.yaml").exists()
    with pytest.raises(BagError):
        open_bag(tmp_path / "bag")

    result = reindex(tmp_path / "bag")
    assert not result.complete
    info = open_bag(tmp_path / "bag").info
    counts = {t.name: t.message_count for t in info.topics}
    # All but at most ~1 s (flush period 0.5 s plus scheduling slack) survive, as a prefix.
    assert counts.get(ROAD) == 1
    for topic in (STATE, COMMAND):
        assert count - rate_hz * 1.0 <= counts.get(topic, 0) <= count
    steps = [m.msg.step for m in read_bag(tmp_path / "bag", topics=[COMMAND])]
    assert steps == list(range(len(steps)))


def test_replay_publishes_the_recording_with_clock(ros_context, recorded):
    remapped = f"{NS}/replayed_command"
    listener = Listener(ros_context, command_topic=remapped)
    try:
        stats = play(str(recorded), context=ros_context, rate=2.0,
                     remap=[f"{COMMAND}:={remapped}"], wait_for_subscribers_s=5.0)
        listener.wait_for(remapped, N)
        listener.wait_for(STATE, N)
    finally:
        listener.close()
    assert stats.published == 2 * N + 1
    assert [m.step for m in listener.got[STATE]] == list(range(N))
    assert [m.step for m in listener.got[remapped]] == list(range(N))
    assert [m.status_text for m in listener.got[remapped]] == [f"s{i}" for i in range(N)]
    assert [v.x for v in listener.got[STATE][7].vehicles] == [17.0, 27.0, 37.0]
    assert list(listener.got[ROAD][0].lane_centers_y) == [0.0, 4.0]
    info = open_bag(recorded).info
    ours = [t for t in listener.clock if info.starting_time_ns <= t <= info.end_time_ns + 10**8]
    assert stats.clock_messages >= 10 and len(ours) >= 10
    assert ours == sorted(ours)


@pytest.fixture(scope="module")
def timed_bag(tmp_path_factory) -> Path:
    """A hand-written bag with exact timing: 11 commands 0.1 s apart."""
    from rclpy.serialization import serialize_message

    path = tmp_path_factory.mktemp("timed") / "timed"
    with BagWriter(path) as writer:
        writer.add_topic(COMMAND, "iann_mppi_msgs/msg/ControlCommand")
        for i in range(11):
            writer.write(COMMAND, serialize_message(command(i)), 10**18 + i * 10**8)
    return path


def test_rate_two_takes_about_half_the_time(ros_context, timed_bag):
    path = timed_bag
    listener = Listener(ros_context)
    spans = {}
    try:
        for rate in (1.0, 2.0):
            listener.times[COMMAND].clear()
            play(str(path), context=ros_context, rate=rate, clock=False,
                 wait_for_subscribers_s=5.0)
            listener.wait_for(COMMAND, 11 * (1 + (rate == 2.0)))
            t = listener.times[COMMAND]
            spans[rate] = t[-1] - t[0]
    finally:
        listener.close()
    # 1.0 s of bag time: ~1.0 s at rate 1, ~0.5 s at rate 2 (ratio tolerant of load jitter).
    assert 0.85 < spans[1.0] < 1.25
    assert 0.38 < spans[2.0] / spans[1.0] < 0.62


def test_start_offset_and_loop(ros_context, timed_bag):
    listener = Listener(ros_context)
    try:
        stats = play(str(timed_bag), context=ros_context, rate=4.0, start_offset_s=0.55,
                     clock=False, wait_for_subscribers_s=5.0)
        listener.wait_for(COMMAND, 5)
        offset_steps = [m.step for m in listener.got[COMMAND]]
        listener.got[COMMAND].clear()
        looped = play(str(timed_bag), context=ros_context, rate=8.0, loop=True, clock=False,
                      stop=lambda: len(listener.got[COMMAND]) >= 15, wait_for_subscribers_s=5.0)
    finally:
        listener.close()
    assert stats.published == 5 and offset_steps == [6, 7, 8, 9, 10]
    assert looped.loops >= 1 and looped.published >= 15
    steps = [m.step for m in listener.got[COMMAND]]
    assert steps[:12] == [*range(11), 0]


def test_replay_console_script_with_params_file(ros_context, recorded, tmp_path):
    params = tmp_path / "replay.yaml"
    params.write_text(yaml.safe_dump({"bag_replay": {"ros__parameters": {
        "bag": str(recorded), "rate": 4.0, "topics": [STATE, ROAD],
        "wait_for_subscribers_s": 5.0}}}))
    listener = Listener(ros_context)
    try:
        done = subprocess.run([str(BIN / "bag_replay"), "--ros-args", "--params-file",
                               str(params)], capture_output=True, text=True, timeout=30)
        listener.wait_for(STATE, N)
    finally:
        listener.close()
    assert done.returncode == 0, done.stderr
    assert [m.step for m in listener.got[STATE]] == list(range(N))
    assert listener.got[COMMAND] == []  # not selected
    assert len(listener.got[ROAD]) == 1


@pytest.mark.parametrize("override, key", [("bogus_key:=1", "bogus_key"),
                                           ("flush_period_s:=fast", "flush_period_s")])
def test_recorder_rejects_bad_parameters(ros_domain, tmp_path, override, key):
    done = subprocess.run(
        [str(BIN / "bag_recorder"), "--output", str(tmp_path / "bag"), "--ros-args",
         "-p", override], capture_output=True, text=True, timeout=30)
    assert done.returncode != 0
    assert key in done.stderr
    assert "Traceback" not in done.stderr
