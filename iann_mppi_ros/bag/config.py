"""Typed parameters of bag_recorder and bag_replay (``params/bag_*.yaml``)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from iann_mppi_ros.core.config import bounded, check, check_fields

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
    discovery_period_s: float = bounded(0.2, MIN_PERIOD_S, MAX_PERIOD_S, note=" (a timer period)")
    # How often buffered messages are written out [s]; bounds what a SIGKILL loses.
    flush_period_s: float = bounded(
        0.5, MIN_PERIOD_S, 1, note=" so a killed recorder loses at most ~1 s")
    # Chunk size [bytes]; a full chunk is written out at once.
    chunk_size: int = bounded(768 * 1024, 1024, MAX_CHUNK_SIZE,
                              note=" (a chunk is held in memory)")
    # History depth of the recording subscriptions (raise for bursty high-rate topics).
    qos_depth: int = bounded(100, 1, MAX_QOS_DEPTH)
    # Stop after this long [s] / this many messages (0 = until SIGINT/SIGTERM).
    max_duration_s: float = bounded(0.0, 0)
    max_messages: int = bounded(0, 0)

    def __post_init__(self) -> None:
        check_fields(self)
        try:
            re.compile(self.exclude_regex)
        except re.error as err:
            check(False, "exclude_regex", f"invalid regular expression: {err}")


@dataclass(frozen=True)
class ReplayConfig:
    # Bag directory (or .mcap file) to play.
    bag: str = ""
    # Playback speed factor (2.0 = twice as fast).
    rate: float = bounded(1.0, 0, low_open=True)
    # Start over at the end, until stopped.
    loop: bool = False
    # Skip this much of the bag's beginning [s].
    start_offset_s: float = bounded(0.0, 0)
    # Topics to play (empty = all recorded topics).
    topics: tuple[str, ...] = ()
    # "old:=new" topic renames.
    remap: tuple[str, ...] = ()
    # Publish /clock (rosgraph_msgs/Clock) with the bag's time; the recorded /clock topic is
    # then not replayed (two clock sources would fight), unless selected in `topics`.
    clock: bool = True
    clock_hz: float = bounded(40.0, 0, 1.0 / MIN_PERIOD_S, low_open=True, note=" (a timer rate)")
    # Before playing, wait up to this long for every publisher to match a subscriber [s].
    wait_for_subscribers_s: float = bounded(1.0, 0)

    def __post_init__(self) -> None:
        check_fields(self)
        parse_remaps(self.remap)
