"""Typed parameters of bag_recorder and bag_replay (``params/bag_*.yaml``)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from iann_mppi_ros.core.config import check

# Bounds of the timers and buffers: a period of 1e-300 s is a busy loop, a 1e12-byte chunk
# or QoS depth exhausts memory.
MIN_PERIOD_S, MAX_PERIOD_S = 1e-3, 3600.0
MAX_CHUNK_SIZE = 1 << 30
MAX_QOS_DEPTH = 100_000

RECORDER_NODE = "bag_recorder"
REPLAY_NODE = "bag_replay"


def normalize_topic(name: str) -> str:
    """Fully qualified topic name (the recorder and player live in the root namespace)."""
    return name if name.startswith("/") else "/" + name


def parse_remaps(remaps: tuple[str, ...], key: str = "remap") -> dict[str, str]:
    """``("old:=new", ...)`` -> {"/old": "/new"}; ConfigError naming ``key`` when malformed."""
    out: dict[str, str] = {}
    for i, rule in enumerate(remaps):
        old, sep, new = rule.partition(":=")
        check(bool(sep and old.strip() and new.strip()), f"{key}[{i}]",
              f"expected 'old:=new', got {rule!r}")
        out[normalize_topic(old.strip())] = normalize_topic(new.strip())
    return out


@dataclass(frozen=True)
class RecorderConfig:
    # Bag directory to create; "" = bags/rosbag2_<date>-<time> (as ros2 bag record names it).
    output: str = ""
    # Replace an existing bag at output instead of refusing to start (a folder holding
    # anything but bag files is never replaced).
    overwrite: bool = False
    # Topics to record (empty = every topic discovered, like `ros2 bag record -a`).
    topics: tuple[str, ...] = ()
    # Topics never recorded, and a regular expression of more (full match; "" = none).
    exclude_topics: tuple[str, ...] = ()
    exclude_regex: str = ""
    # Record hidden topics (a name part starting with "_", e.g. service events) too.
    include_hidden_topics: bool = False
    # How often to look for new topics [s].
    discovery_period_s: float = 0.2
    # How often buffered messages are written out [s]; bounds what a SIGKILL loses.
    flush_period_s: float = 0.5
    # Chunk size [bytes]; a full chunk is written out at once.
    chunk_size: int = 768 * 1024
    # History depth of the recording subscriptions (raise for bursty high-rate topics).
    qos_depth: int = 100
    # Stop after this long [s] / this many messages (0 = until SIGINT/SIGTERM).
    max_duration_s: float = 0.0
    max_messages: int = 0

    def __post_init__(self) -> None:
        check(MIN_PERIOD_S <= self.discovery_period_s <= MAX_PERIOD_S, "discovery_period_s",
              f"must be in [{MIN_PERIOD_S}, {MAX_PERIOD_S}] (a timer period)")
        check(MIN_PERIOD_S <= self.flush_period_s <= 1.0, "flush_period_s",
              "must be in (0, 1] so a killed recorder loses at most ~1 s")
        check(1024 <= self.chunk_size <= MAX_CHUNK_SIZE, "chunk_size",
              f"must be in [1024, {MAX_CHUNK_SIZE}] (a chunk is held in memory)")
        check(1 <= self.qos_depth <= MAX_QOS_DEPTH, "qos_depth",
              f"must be in [1, {MAX_QOS_DEPTH}]")
        check(self.max_duration_s >= 0, "max_duration_s", "must be >= 0")
        check(self.max_messages >= 0, "max_messages", "must be >= 0")
        try:
            re.compile(self.exclude_regex)
        except re.error as err:
            check(False, "exclude_regex", f"invalid regular expression: {err}")


@dataclass(frozen=True)
class ReplayConfig:
    # Bag directory (or .mcap file) to play.
    bag: str = ""
    # Playback speed factor (2.0 = twice as fast).
    rate: float = 1.0
    # Start over at the end, until stopped.
    loop: bool = False
    # Skip this much of the bag's beginning [s].
    start_offset_s: float = 0.0
    # Topics to play (empty = all recorded topics).
    topics: tuple[str, ...] = ()
    # "old:=new" topic renames.
    remap: tuple[str, ...] = ()
    # Publish /clock (rosgraph_msgs/Clock) with the bag's time; the recorded /clock topic is
    # then not replayed (two clock sources would fight), unless selected in `topics`.
    clock: bool = True
    clock_hz: float = 40.0
    # Before playing, wait up to this long for every publisher to match a subscriber [s].
    wait_for_subscribers_s: float = 1.0

    def __post_init__(self) -> None:
        check(self.rate > 0, "rate", "must be > 0")
        check(self.start_offset_s >= 0, "start_offset_s", "must be >= 0")
        check(0 < self.clock_hz <= 1.0 / MIN_PERIOD_S, "clock_hz",
              f"must be in (0, {1.0 / MIN_PERIOD_S:g}] (a timer rate)")
        check(self.wait_for_subscribers_s >= 0, "wait_for_subscribers_s", "must be >= 0")
        parse_remaps(self.remap)
