"""bag_replay: publish a recorded bag again (``ros2 bag play`` here).

    bag_replay BAG [--rate R] [--loop] [--start-offset S] [--topics T ...] [--remap A:=B ...]
               [--no-clock] [--ros-args --params-file params/bag_replay.yaml]
    iann-mppi bag play BAG ...                      (the same)

Publishes each message's recorded CDR bytes (no deserialization) at its recorded log time,
scaled by ``rate``, with the QoS rosbag2's player derives from the recorded offered profiles
(the common profile of the publishers, keep-last 10), and ``/clock`` with the bag time at
``clock_hz``. Before the first message it waits (``wait_for_subscribers_s``) until every
publisher has matched a subscriber, so subscribers started first receive everything. A
corrupt or truncated bag stops it with one line on stderr and exit status 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from iann_mppi_ros.bag import msgdefs
from iann_mppi_ros.bag.config import REPLAY_NODE, ReplayConfig, normalize_topic, parse_remaps
from iann_mppi_ros.bag.metadata import BagError
from iann_mppi_ros.bag.qos import replay_qos, to_rclpy
from iann_mppi_ros.bag.reader import Bag
from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.ros.params import (
    EXIT_INVALID_PARAMS,
    check_params_files,
    collect_parameters,
    declare_config_parameters,
    own_arguments,
)

EXIT_BAG_ERROR = 1
CLOCK_TOPIC = "/clock"
_MAX_SLEEP_S = 0.05  # bounds the reaction time to stop requests


@dataclass
class PlayStats:
    published: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    clock_messages: int = 0
    wall_s: float = 0.0


class BagPlayer(Node):
    """Publishers for a bag's topics; :meth:`play` runs the playback in the calling thread."""

    def __init__(self, config: ReplayConfig | None = None, *,
                 overrides: Mapping[str, Any] | None = None, **node_kwargs: Any) -> None:
        super().__init__(REPLAY_NODE, automatically_declare_parameters_from_overrides=True,
                         **node_kwargs)
        try:
            if config is None:
                config = build_config(ReplayConfig, collect_parameters(self, overrides))
            declare_config_parameters(self, config)
            if not config.bag:
                raise ConfigError("bag", "no bag given (positional argument or parameter)")
        except ConfigError as err:
            self.get_logger().error(f"invalid parameters: {err}")
            self.destroy_node()
            raise
        self.config = config
        try:
            self.bag = Bag(config.bag)
        except BagError:
            self.destroy_node()
            raise
        remaps = parse_remaps(config.remap)
        recorded = {t.name: t for t in self.bag.info.topics}
        selected = [normalize_topic(t) for t in config.topics] or list(recorded)
        for topic in selected:
            if topic not in recorded:
                self.get_logger().warning(f"{topic} is not in the bag")
        explicit_clock = CLOCK_TOPIC in {normalize_topic(t) for t in config.topics}
        self.publishers_by_topic: dict[str, Any] = {}
        for topic in selected:
            info = recorded.get(topic)
            if info is None or (topic == CLOCK_TOPIC and config.clock and not explicit_clock):
                continue
            try:
                msg_type = msgdefs.python_type(info.type)
            except LookupError as err:
                self.get_logger().warning(f"not playing {topic}: {err}")
                continue
            qos = to_rclpy(replay_qos(info.offered_qos_profiles))
            self.publishers_by_topic[topic] = self.create_publisher(
                msg_type, remaps.get(topic, topic), qos)
        self.clock_pub = (self.create_publisher(
            Clock, CLOCK_TOPIC, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            if config.clock else None)

    def wait_for_subscribers(self, timeout_s: float | None = None) -> bool:
        """True when every topic publisher has matched at least one subscriber in time."""
        timeout_s = self.config.wait_for_subscribers_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        while True:
            if all(p.get_subscription_count() > 0 for p in self.publishers_by_topic.values()):
                return True
            if time.monotonic() >= deadline or not self.context.ok():
                return False
            time.sleep(0.01)

    def _publish_clock(self, bag_time_ns: int, stats: PlayStats) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_time_ns), 1_000_000_000)
        self.clock_pub.publish(msg)
        stats.clock_messages += 1

    def play(self, stop: Callable[[], bool] = lambda: False, drain_s: float = 1.0
             ) -> PlayStats:
        """Publish the bag (``loop``: until ``stop`` or shutdown), then wait up to ``drain_s``
        for reliable subscribers to acknowledge. Raises BagError on damage found reading."""
        cfg = self.config
        stats = PlayStats(per_topic={t: 0 for t in self.publishers_by_topic})
        start_ns = self.bag.info.starting_time_ns + int(round(cfg.start_offset_s * 1e9))
        clock_period = 1.0 / cfg.clock_hz
        began = time.monotonic()

        def running() -> bool:
            return not stop() and self.context.ok()

        while running():
            wall0 = time.monotonic()
            next_clock = wall0
            published_before = stats.published
            for message in self.bag.messages(list(self.publishers_by_topic), start_ns):
                due = wall0 + (message.log_time_ns - start_ns) / 1e9 / cfg.rate
                while True:
                    if not running():
                        stats.wall_s = time.monotonic() - began
                        return stats
                    now = time.monotonic()
                    if self.clock_pub is not None and now >= next_clock:
                        self._publish_clock(start_ns + (now - wall0) * cfg.rate * 1e9, stats)
                        next_clock = max(next_clock + clock_period, now)
                    if now >= due:
                        break
                    wake = min(due, next_clock) if self.clock_pub is not None else due
                    time.sleep(min(max(wake - now, 0.0), _MAX_SLEEP_S))
                self.publishers_by_topic[message.topic].publish(message.data)
                stats.published += 1
                stats.per_topic[message.topic] += 1
            stats.loops += 1
            if not cfg.loop or stats.published == published_before:
                break  # (an empty selection would otherwise loop without pause)
        self._drain(drain_s)
        stats.wall_s = time.monotonic() - began
        return stats

    def _drain(self, timeout_s: float) -> None:
        """Let reliable subscribers acknowledge the last messages before the process ends
        (Fast DDS acks at its heartbeat period, so this often takes the whole timeout)."""
        deadline = time.monotonic() + timeout_s
        for pub in self.publishers_by_topic.values():
            remaining = max(0.0, deadline - time.monotonic())
            try:
                pub.wait_for_all_acked(Duration(seconds=remaining))
            except Exception:  # noqa: BLE001 - best effort publishers cannot be acked
                pass


def play(bag: str | Path, *, context: Any = None, stop: Callable[[], bool] = lambda: False,
         drain_s: float = 0.0, **options: Any) -> PlayStats:
    """Play ``bag`` on ``context`` in the calling thread; ``options`` are ReplayConfig fields
    (``rate=2.0``, ``topics=[...]``, ``remap=["/a:=/b"]``, ``loop=True`` ...). The publishers
    are destroyed on return: pass ``drain_s`` when subscribers must get retransmissions."""
    config = build_config(ReplayConfig, {"bag": str(bag), **options})
    player = BagPlayer(config, context=context)
    try:
        player.wait_for_subscribers()
        return player.play(stop, drain_s)
    finally:
        player.destroy_node()


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags shared by ``bag_replay`` and ``iann-mppi bag play``; unset ones keep the params."""
    parser.add_argument("bag", nargs="?", help="bag directory (or .mcap file)")
    parser.add_argument("-r", "--rate", type=float, help="playback speed factor (default 1)")
    parser.add_argument("-l", "--loop", action="store_true", default=None,
                        help="start over at the end until stopped")
    parser.add_argument("--start-offset", type=float, dest="start_offset_s", metavar="S",
                        help="skip the first S seconds of the bag")
    parser.add_argument("--topics", nargs="+", help="topics to play (default: all)")
    parser.add_argument("--remap", nargs="+", metavar="OLD:=NEW", help="rename topics")
    parser.add_argument("--no-clock", action="store_false", dest="clock", default=None,
                        help="do not publish /clock")
    parser.add_argument("--clock-hz", type=float, help="/clock rate (default 40)")
    parser.add_argument("--wait-for-subscribers", type=float, dest="wait_for_subscribers_s",
                        metavar="S", help="wait up to S s for subscribers first (default 1)")


def run(args: argparse.Namespace, ros_args: Sequence[str] = ()) -> int:
    """Playback from parsed flags (+ ROS arguments): the body of both command lines."""
    overrides = {k: v for k, v in vars(args).items()
                 if k in ReplayConfig.__dataclass_fields__ and v is not None}
    if overrides.get("bag"):
        try:  # fail fast, before ROS starts, on a bag that cannot be played
            Bag(overrides["bag"])
        except BagError as err:
            print(f"{REPLAY_NODE}: error: {err}", file=sys.stderr)
            return EXIT_BAG_ERROR
    try:
        rclpy.init(args=[REPLAY_NODE, *ros_args])
    except Exception as err:  # noqa: BLE001 - e.g. a params file rclpy cannot parse
        print(f"{REPLAY_NODE}: could not start: {err}", file=sys.stderr)
        return EXIT_INVALID_PARAMS
    code = 0
    player = None
    try:
        player = BagPlayer(overrides=overrides)
        check_params_files(ros_args, player)
        player.wait_for_subscribers()
        stats = player.play()
        summary = (f"published {stats.published} messages in {stats.wall_s:.2f} s "
                   f"({stats.loops} complete loop(s), {stats.clock_messages} /clock)")
        if player.context.ok():
            player.get_logger().info(summary)
        else:  # stopped by a signal: the logger can no longer reach /rosout
            print(f"[{REPLAY_NODE}] {summary}", file=sys.stderr)
    except ConfigError as err:
        print(f"{REPLAY_NODE}: invalid parameters: {err}", file=sys.stderr)
        code = EXIT_INVALID_PARAMS
    except BagError as err:
        print(f"{REPLAY_NODE}: error: {err}", file=sys.stderr)
        code = EXIT_BAG_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if player is not None:
            player.destroy_node()
        rclpy.try_shutdown()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        own = own_arguments(REPLAY_NODE, argv)
    except ConfigError as err:
        print(f"{REPLAY_NODE}: invalid parameters: {err}", file=sys.stderr)
        return EXIT_INVALID_PARAMS
    parser = argparse.ArgumentParser(
        prog=REPLAY_NODE,
        description="Play a rosbag2 MCAP bag: its topics with recorded timing, and /clock. "
                    "Flags override the node's parameters (params/bag_replay.yaml).",
    )
    add_play_arguments(parser)
    args = parser.parse_args(own)
    return run(args, argv)


if __name__ == "__main__":
    sys.exit(main())
