"""``iann-mppi bag``: inspect, play, recover and compare rosbag2 MCAP bags.

    iann-mppi bag info PATH                 duration, message counts and types per topic
    iann-mppi bag play PATH [--rate R] ...  publish the bag again (same flags as bag_replay)
    iann-mppi bag reindex PATH              rebuild a killed recorder's or a damaged bag
    iann-mppi bag compare A B [--json]      per-step differences of two bags' control commands

Errors (missing, truncated or corrupt bags) are one line on stderr and exit status 1; a
refused output path (``replan -o``: exists without --force, or is the input) or a ``compare
--topic`` that a bag does not hold exits 2.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import sys
from pathlib import Path

from iann_mppi_ros.bag.compare import DEFAULT_TOPIC, TopicNotInBag, compare_bags
from iann_mppi_ros.bag.metadata import BagError, BagInfo
from iann_mppi_ros.bag.reader import Bag
from iann_mppi_ros.bag.reindex import reindex
from iann_mppi_ros.output_path import EXIT_REFUSED

EXIT_ERROR = 1
_LABEL = 19  # width of ros2 bag info's labels ("Topic information: ")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bag", help="inspect, play, reindex, compare and re-plan bags",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bag_sub = p.add_subparsers(dest="bag_command", required=True, metavar="BAG_COMMAND")

    info = bag_sub.add_parser("info", help="summary of a bag (like ros2 bag info)",
                              description="Files, size, duration, start/end and, per topic, "
                                          "type, message count and serialization format.")
    info.add_argument("path", type=Path, help="bag directory (or .mcap file)")
    info.set_defaults(func=run_info)

    from iann_mppi_ros.nodes.bag_replay import add_play_arguments

    play = bag_sub.add_parser("play", help="publish a bag's messages again (like ros2 bag play)",
                              description="Publish a bag with its recorded timing and /clock. "
                                          "ROS arguments go after --ros-args.")
    add_play_arguments(play)
    play.add_argument("--ros-args", nargs=argparse.REMAINDER, dest="ros_args", default=None,
                      help="ROS arguments (e.g. --params-file FILE), up to the end")
    play.set_defaults(func=run_play)

    rx = bag_sub.add_parser("reindex", help="recover a killed recorder's or a damaged bag",
                            description="Rewrite the bag's MCAP file and metadata.yaml from "
                                        "every record that reads and checks (inside a damaged "
                                        "uncompressed chunk only the damaged records are "
                                        "lost; a damaged compressed chunk is skipped); the "
                                        "old files are kept as <name>.bak (.bak1, ... if "
                                        "taken).")
    rx.add_argument("path", type=Path, help="bag directory (or the .mcap inside it)")
    rx.add_argument("--no-backup", action="store_false", dest="backup",
                    help="do not keep the old files")
    rx.set_defaults(func=run_reindex)

    cmp = bag_sub.add_parser("compare", help="per-step control command differences of two bags",
                             description="Match the ControlCommand messages of two bags by "
                                         "their step field and report |d steering| and "
                                         "|d acceleration| (b - a) and the unmatched steps.")
    cmp.add_argument("a", type=Path)
    cmp.add_argument("b", type=Path)
    cmp.add_argument("--topic", default=DEFAULT_TOPIC, help=f"default {DEFAULT_TOPIC}")
    cmp.add_argument("--json", action="store_true", help="print the result as JSON")
    cmp.add_argument("--steps", action="store_true", help="include every step's difference")
    cmp.set_defaults(func=run_compare)

    from iann_mppi_ros.tools.stack.replan import add_subparser as add_replan

    add_replan(bag_sub)


def _size(n: int) -> str:
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{value:.1f} {unit}" if unit != "B" else f"{n} B"
        value /= 1024
    return f"{n} B"


def _stamp(ns: int) -> str:
    sec, nsec = divmod(ns, 1_000_000_000)
    local = dt.datetime.fromtimestamp(sec).strftime("%b %e %Y %H:%M:%S")
    return f"{local}.{nsec:09d} ({sec}.{nsec:09d})"


def format_info(bag: Bag) -> str:
    """``ros2 bag info``'s layout."""
    info: BagInfo = bag.info
    topics = sorted(info.topics, key=lambda t: t.name)
    lines = [
        ("Files:", "\n".join(info.relative_file_paths) or "-"),
        ("Bag size:", _size(bag.size_bytes())),
        ("Storage id:", info.storage_identifier),
        ("ROS Distro:", info.ros_distro or "unknown"),
        ("Duration:", f"{info.duration_ns / 1e9:.9f}s"),
        ("Start:", _stamp(info.starting_time_ns)),
        ("End:", _stamp(info.end_time_ns)),
        ("Messages:", str(info.message_count)),
        ("Topic information:", "\n".join(
            f"Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | "
            f"Serialization Format: {t.serialization_format}" for t in topics)),
    ]
    out = []
    for label, value in lines:
        first, *rest = value.split("\n") if value else [""]
        out.append(f"{label:<{_LABEL}}{first}".rstrip())
        out.extend(" " * _LABEL + r for r in rest)
    return "\n".join(out)


def _fail(err: Exception) -> int:
    print(f"iann-mppi bag: error: {err}", file=sys.stderr)
    return EXIT_REFUSED if isinstance(err, TopicNotInBag) else EXIT_ERROR


def run_info(args: argparse.Namespace) -> int:
    try:
        print(format_info(Bag(args.path)))
    except BagError as err:
        return _fail(err)
    return 0


def run_play(args: argparse.Namespace) -> int:
    from iann_mppi_ros.nodes import bag_replay

    ros_args = ["--ros-args", *args.ros_args] if args.ros_args is not None else []
    return bag_replay.run(args, ros_args)


def run_reindex(args: argparse.Namespace) -> int:
    try:
        result = reindex(args.path, keep_backup=args.backup)
    except BagError as err:
        return _fail(err)
    state = "complete" if result.complete else "damaged" if result.skipped else "cut off"
    print(f"reindexed {result.mcap_path}: {result.message_count} messages on "
          f"{result.topic_count} topics recovered; old file was {state}")
    for skipped in result.skipped:
        print(f"  skipped damaged {skipped}")
    if result.stopped_at:
        print(f"  reading stopped at {result.stopped_at}")
    for backup in result.backups:
        print(f"  old file kept as {backup}")
    return 0


def _fmt(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.6g}"


def run_compare(args: argparse.Namespace) -> int:
    try:
        result = compare_bags(args.a, args.b, args.topic)
    except BagError as err:
        return _fail(err)
    if args.json:
        document = result.to_dict(with_steps=args.steps)
        # NaN is not JSON: no common steps -> null.
        for key, value in document.items():
            if isinstance(value, float) and math.isnan(value):
                document[key] = None
        print(json.dumps(document, indent=2))
        return 0
    print(f"topic {result.topic}: {result.common_steps} common steps")
    print(f"|d steering|     max {_fmt(result.max_abs_d_steering)}  "
          f"mean {_fmt(result.mean_abs_d_steering)} rad")
    print(f"|d acceleration| max {_fmt(result.max_abs_d_acceleration)}  "
          f"mean {_fmt(result.mean_abs_d_acceleration)} m/s^2")
    print(f"only in A: {len(result.only_in_a)} steps {_preview(result.only_in_a)}")
    print(f"only in B: {len(result.only_in_b)} steps {_preview(result.only_in_b)}")
    if args.steps:
        for d in result.steps:
            print(f"step {d.step}: d_steering {d.d_steering:+.6g} d_acceleration "
                  f"{d.d_acceleration:+.6g}")
    return 0


def _preview(steps: list[int], limit: int = 10) -> str:
    if not steps:
        return ""
    shown = ", ".join(map(str, steps[:limit]))
    return f"[{shown}{', ...' if len(steps) > limit else ''}]"
