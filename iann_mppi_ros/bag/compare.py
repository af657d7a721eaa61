"""``compare``: per-step differences between the control commands of two bags.

Commands (``iann_mppi_msgs/msg/ControlCommand``) are matched by their ``step`` field, not by
time or order, so two runs of the same scenario compare even if their timing differed. When a
bag holds several commands for one step, the last one counts (the one the simulator applied).
A topic that a bag does not hold is refused (:class:`TopicNotInBag`), naming the topic, the bag
and the topics it does hold.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

from iann_mppi_ros.bag.metadata import BagError
from iann_mppi_ros.bag.reader import Bag, read_bag

DEFAULT_TOPIC = "/control_command"
COMMAND_TYPE = "iann_mppi_msgs/msg/ControlCommand"


@dataclass(frozen=True)
class StepDiff:
    step: int
    d_steering: float  # b - a [rad]
    d_acceleration: float  # b - a [m/s^2]


@dataclass
class CommandComparison:
    topic: str
    common_steps: int
    only_in_a: list[int]
    only_in_b: list[int]
    max_abs_d_steering: float
    mean_abs_d_steering: float
    max_abs_d_acceleration: float
    mean_abs_d_acceleration: float
    duplicates_a: int = 0
    duplicates_b: int = 0
    steps: list[StepDiff] = field(default_factory=list)

    def to_dict(self, with_steps: bool = False) -> dict:
        out = asdict(self)
        if not with_steps:
            out.pop("steps")
        return out


Commands = dict[int, tuple[float, float]]


class TopicNotInBag(BagError):
    """The requested topic is not in the bag: a refused request, not a damaged bag."""


def check_topic(path: str | Path, topic: str) -> None:
    """TopicNotInBag unless the bag at ``path`` holds ``topic`` (BagError if it is damaged)."""
    types = Bag(path).types
    if topic not in types:
        raise TopicNotInBag(f"topic '{topic}' is not in {path} (its topics: "
                            f"{', '.join(sorted(types)) or 'none'})")


def load_commands(path: str | Path, topic: str = DEFAULT_TOPIC) -> tuple[Commands, int]:
    """step -> (steering_angle, acceleration), and how many duplicate steps were overridden."""
    check_topic(path, topic)
    messages = read_bag(path, topics=[topic])
    if not messages:
        raise BagError(f"{path}: no messages on {topic}")
    commands: Commands = {}
    duplicates = 0
    for m in messages:
        if m.type != COMMAND_TYPE:
            raise BagError(f"{path}: {topic} has type {m.type}, expected {COMMAND_TYPE}")
        step = int(m.msg.step)
        duplicates += step in commands
        commands[step] = (float(m.msg.steering_angle), float(m.msg.acceleration))
    return commands, duplicates


def _stats(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    return max(values), sum(values) / len(values)


def compare_commands(a: Mapping[int, tuple[float, float]],
                     b: Mapping[int, tuple[float, float]],
                     topic: str = DEFAULT_TOPIC) -> CommandComparison:
    common = sorted(set(a) & set(b))
    steps = [StepDiff(s, b[s][0] - a[s][0], b[s][1] - a[s][1]) for s in common]
    max_steer, mean_steer = _stats([abs(d.d_steering) for d in steps])
    max_acc, mean_acc = _stats([abs(d.d_acceleration) for d in steps])
    return CommandComparison(
        topic=topic,
        common_steps=len(common),
        only_in_a=sorted(set(a) - set(b)),
        only_in_b=sorted(set(b) - set(a)),
        max_abs_d_steering=max_steer,
        mean_abs_d_steering=mean_steer,
        max_abs_d_acceleration=max_acc,
        mean_abs_d_acceleration=mean_acc,
        steps=steps,
    )


def compare_bags(path_a: str | Path, path_b: str | Path,
                 topic: str = DEFAULT_TOPIC) -> CommandComparison:
    check_topic(path_a, topic)  # both refused before either is read
    check_topic(path_b, topic)
    a, dup_a = load_commands(path_a, topic)
    b, dup_b = load_commands(path_b, topic)
    result = compare_commands(a, b, topic)
    result.duplicates_a, result.duplicates_b = dup_a, dup_b
    return result
