"""bag_recorder: record topics into a rosbag2-compatible MCAP bag (``ros2 bag record`` here).

    bag_recorder [--output DIR] [--topics T ...] --ros-args --params-file params/bag_recorder.yaml
    bag_recorder --ros-args -p output:=bags/run1          (what a launcher passes)

Discovers topics periodically (``get_topic_names_and_types``), subscribes to each one that has
a publisher with ``raw=True`` (CDR bytes, never deserialized) and a QoS matching every offer
(reliable / transient-local only when all publishers offer it, so latched topics such as
``road_geometry`` arrive), and records the publishers' offered profiles and type hash.
SIGINT / SIGTERM finish the bag cleanly; buffered messages are written out every
``flush_period_s`` so a SIGKILL loses at most about that much (``iann-mppi bag reindex``).

Python API: :func:`record` (blocking) and :class:`Recording` (background thread), e.g.::

    with Recording("bags/x", topics=["/traffic_state"], context=ctx) as rec:
        rec.wait_for_topics(["/traffic_state"])
        ...
    rec.info.message_count
"""

from __future__ import annotations

import argparse
import datetime as dt
import functools
import re
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from iann_mppi_ros.bag import msgdefs
from iann_mppi_ros.bag.config import RECORDER_NODE, RecorderConfig, normalize_topic
from iann_mppi_ros.bag.metadata import BagError, BagInfo
from iann_mppi_ros.bag.qos import qos_from_rclpy, subscription_qos, to_rclpy
from iann_mppi_ros.bag.writer import BagWriter
from iann_mppi_ros.core.config import ConfigError, build_config
from iann_mppi_ros.output_path import OutputPathError
from iann_mppi_ros.ros.clock import steady_timer
from iann_mppi_ros.ros.params import (
    EXIT_INVALID_PARAMS,
    collect_parameters,
    declare_config_parameters,
    own_arguments,
    run_node,
)


def default_output(now: dt.datetime | None = None) -> str:
    """``bags/rosbag2_YYYY_MM_DD-HH_MM_SS``, the name ``ros2 bag record`` would choose."""
    return str(Path("bags") / f"rosbag2_{(now or dt.datetime.now()).strftime('%Y_%m_%d-%H_%M_%S')}")


def _is_hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/") if part)


class BagRecorder(Node):
    """The recorder node. ``config`` given: used as is; else built from the node's parameters
    with ``overrides`` on top (ConfigError naming the key on a bad value)."""

    def __init__(self, config: RecorderConfig | None = None, *,
                 overrides: Mapping[str, Any] | None = None, **node_kwargs: Any) -> None:
        super().__init__(RECORDER_NODE, automatically_declare_parameters_from_overrides=True,
                         **node_kwargs)
        try:
            if config is None:
                config = build_config(RecorderConfig, collect_parameters(self, overrides))
            self.config = config
            declare_config_parameters(self, config)
            output = config.output or default_output()
            try:
                self.writer = BagWriter(output, overwrite=config.overwrite,
                                        chunk_size=config.chunk_size)
            except (BagError, OSError, OutputPathError) as err:
                raise ConfigError("output", str(err)) from None
        except ConfigError as err:
            self.get_logger().error(f"invalid parameters: {err}")
            self.destroy_node()
            raise
        self.output = self.writer.directory
        self._include = {normalize_topic(t) for t in config.topics}
        self._exclude = {normalize_topic(t) for t in config.exclude_topics}
        self._exclude_re = re.compile(config.exclude_regex) if config.exclude_regex else None
        self._recorded: dict[str, Any] = {}
        self._ignored: set[str] = set()  # topics reported once as not recordable
        self._started = time.monotonic()
        self.finished = False
        self.exit_code = 0
        self._info: BagInfo | None = None
        steady_timer(self, config.discovery_period_s, self._discover)
        steady_timer(self, config.flush_period_s, self.writer.flush)
        self.get_logger().info(f"recording to '{self.output}'")
        self._discover()

    # -- discovery ---------------------------------------------------------------------------
    def wanted(self, topic: str) -> bool:
        if topic in self._exclude or (self._exclude_re and self._exclude_re.fullmatch(topic)):
            return False
        if self._include:
            return topic in self._include
        return self.config.include_hidden_topics or not _is_hidden(topic)

    @property
    def recorded_topics(self) -> list[str]:
        return list(self._recorded)

    def _ignore(self, topic: str, why: str) -> None:
        if topic not in self._ignored:
            self._ignored.add(topic)
            self.get_logger().warning(f"not recording {topic}: {why}")

    def _discover(self) -> None:
        self.check_duration()  # the discovery timer doubles as the max_duration_s watchdog
        if self.finished:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self._ignored or not self.wanted(topic):
                continue
            if len(types) != 1:
                self._ignore(topic, f"more than one type {types}")
                continue
            # Wait for a publisher: its offered QoS decides ours (a latched message is only
            # delivered to a transient-local subscription created with knowledge of it).
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            try:
                msg_type = msgdefs.python_type(types[0])
            except LookupError as err:
                self._ignore(topic, str(err))
                continue
            self._subscribe(topic, types[0], msg_type, publishers)

    def _subscribe(self, topic: str, type_name: str, msg_type: type,
                   publishers: Sequence[Any]) -> None:
        offers = [qos_from_rclpy(p.qos_profile) for p in publishers]
        hashes = [str(p.topic_type_hash) for p in publishers]
        type_hash = next((h for h in hashes if h.startswith("RIHS01_")), "")
        self.writer.add_topic(topic, type_name, offers, type_hash or None)
        qos = to_rclpy(subscription_qos(offers, self.config.qos_depth))
        self._recorded[topic] = self.create_subscription(
            msg_type, topic, functools.partial(self._on_message, topic), qos, raw=True)
        self.get_logger().info(f"subscribed to {topic} ({type_name})")

    # -- recording ---------------------------------------------------------------------------
    def _on_message(self, topic: str, data: bytes, info: Mapping[str, Any]) -> None:
        if self.finished:
            return
        received = self.get_clock().now().nanoseconds
        sent = info.get("source_timestamp") or received
        self.writer.write(topic, data, received, sent,
                          info.get("publication_sequence_number") or 0)
        cfg = self.config
        if (cfg.max_messages and self.writer.message_count >= cfg.max_messages) or (
                cfg.max_duration_s and time.monotonic() - self._started >= cfg.max_duration_s):
            self.finished = True

    def check_duration(self) -> None:
        if self.config.max_duration_s and (
                time.monotonic() - self._started >= self.config.max_duration_s):
            self.finished = True

    def close(self) -> BagInfo:
        """Finish the bag (idempotent); returns its metadata."""
        if self._info is None:
            self.finished = True
            self._info = self.writer.close()
            summary = (f"bag '{self.output}' closed: {self._info.message_count} messages on "
                       f"{len(self._info.topics)} topics")
            if self.context.ok():
                self.get_logger().info(summary)
            else:  # after a signal shut ROS down the logger cannot reach /rosout any more
                print(f"[{RECORDER_NODE}] {summary}", file=sys.stderr)
        return self._info


def _make_config(output: str | Path, topics: Iterable[str], options: Mapping[str, Any]
                 ) -> RecorderConfig:
    values = {"output": str(output), "topics": list(topics), **options}
    return build_config(RecorderConfig, values)


class Recording:
    """A recorder spinning in a background thread on ``context`` (tests, tools, demos).
    ``options`` are RecorderConfig fields (e.g. ``overwrite=True``, ``exclude_topics=[...]``)."""

    def __init__(self, output: str | Path, topics: Iterable[str] = (), *,
                 context: Any = None, **options: Any) -> None:
        self.node = BagRecorder(_make_config(output, topics, options), context=context)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._context = self.node.context
        self.info: BagInfo | None = None
        self._thread = threading.Thread(target=self._spin, name="bag_recorder", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while not self._stop.is_set() and self._context.ok() and not self.node.finished:
                self._executor.spin_once(timeout_sec=0.05)
                self.node.check_duration()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass

    def wait_for_topics(self, topics: Iterable[str], timeout_s: float = 5.0) -> bool:
        """True once every topic is subscribed (publish after this to lose nothing)."""
        wanted = {normalize_topic(t) for t in topics}
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if wanted <= set(self.node.recorded_topics):
                return True
            time.sleep(0.01)
        return False

    @property
    def message_count(self) -> int:
        return self.node.writer.message_count

    def stop(self) -> BagInfo:
        if self.info is None:
            self._stop.set()
            self._thread.join()
            self._executor.remove_node(self.node)
            self.info = self.node.close()
            self.node.destroy_node()
            self._executor.shutdown()
        return self.info

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def record(output: str | Path, topics: Iterable[str] = (), *, duration_s: float | None = None,
           stop: threading.Event | Callable[[], bool] | None = None, context: Any = None,
           **options: Any) -> BagInfo:
    """Record in the calling thread until ``duration_s`` passes, ``stop`` is set/returns true,
    ``max_messages`` is reached or ROS shuts down; returns the bag's metadata."""
    if duration_s is not None:
        options["max_duration_s"] = float(duration_s)
    should_stop: Callable[[], bool]
    if stop is None:
        should_stop = lambda: False  # noqa: E731
    elif isinstance(stop, threading.Event):
        should_stop = stop.is_set
    else:
        should_stop = stop
    node = BagRecorder(_make_config(output, topics, options), context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        while node.context.ok() and not node.finished and not should_stop():
            executor.spin_once(timeout_sec=0.05)
            node.check_duration()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.remove_node(node)
        info = node.close()
        node.destroy_node()
        executor.shutdown()
    return info


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bag_recorder",
        description="Record ROS 2 topics into a rosbag2-compatible MCAP bag. Flags override "
                    "the node's parameters (params/bag_recorder.yaml); ROS arguments follow "
                    "--ros-args.",
    )
    parser.add_argument("-o", "--output", help="bag directory to create")
    parser.add_argument("--topics", nargs="+", help="topics to record (default: all)")
    parser.add_argument("--exclude-topics", nargs="+", help="topics not to record")
    parser.add_argument("--force", "--overwrite", action="store_true", default=None,
                        dest="overwrite",
                        help="replace an existing bag at the output (never other files)")
    parser.add_argument("--max-duration", type=float, dest="max_duration_s",
                        help="stop after this many seconds")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        own = own_arguments(RECORDER_NODE, argv)
    except ConfigError as err:
        print(f"[{RECORDER_NODE}] invalid parameters: {err}", file=sys.stderr)
        return EXIT_INVALID_PARAMS
    args = build_arg_parser().parse_args(own)
    overrides = {k: v for k, v in vars(args).items() if v is not None}
    return run_node(RECORDER_NODE, lambda: BagRecorder(overrides=overrides),
                    ["bag_recorder", *argv])


if __name__ == "__main__":
    sys.exit(main())
