"""QoS profiles as rosbag2 (Jazzy, bag metadata version 9) records them.

rosbag2 stores each topic's *offered* QoS profiles (one per publisher seen at subscription
time): in ``metadata.yaml`` as a YAML list, in the MCAP channel's ``offered_qos_profiles``
metadata as the same list dumped to a YAML string. Version 9 writes the policies as rmw's
lower-case names ("reliable", "transient_local", ...) and durations as ``{sec, nsec}``;
older bags (version <= 8) used the rmw enum integers, which :func:`parse_qos_profiles` also
reads. This module is ROS-free: profiles from rclpy are read duck-typed, and the policy
tables are rosbags' (its enums carry rmw's values and names).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Any

import yaml
from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability

from iann_mppi_ros.bag.yaml_emit import dump_yaml


def _names(policy: type[IntEnum]) -> dict[int, str]:
    """rmw enum value -> the name rosbag2 writes (rmw_qos_*_to_str: the lower-case name)."""
    return {member.value: member.name.lower() for member in policy}


HISTORY = _names(QosHistory)
RELIABILITY = _names(QosReliability)
DURABILITY = _names(QosDurability)
LIVELINESS = _names(QosLiveliness)

NS_PER_S = 1_000_000_000
# RMW_DURATION_INFINITE (INT64_MAX ns) as rmw_time_t; what Jazzy publishers report by default.
INFINITE = (9223372036, 854775807)
# rosbag2's Rosbag2QoS default history depth (used for replay publishers).
DEFAULT_DEPTH = 10


@dataclass(frozen=True)
class QosSpec:
    """One offered QoS profile, in rosbag2's vocabulary (names, ``(sec, nsec)`` durations)."""

    history: str = "keep_last"
    depth: int = DEFAULT_DEPTH
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: tuple[int, int] = (0, 0)
    lifespan: tuple[int, int] = (0, 0)
    liveliness: str = "system_default"
    liveliness_lease_duration: tuple[int, int] = (0, 0)
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Key order of rosbag2's YAML encoder."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": _time_dict(self.deadline),
            "lifespan": _time_dict(self.lifespan),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": _time_dict(self.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }


def _time_dict(value: tuple[int, int]) -> dict[str, int]:
    return {"sec": value[0], "nsec": value[1]}


def _split_ns(nanoseconds: int) -> tuple[int, int]:
    return divmod(int(nanoseconds), NS_PER_S)


def _policy_name(table: dict[int, str], value: Any) -> str:
    return table.get(int(value), "unknown")


def qos_from_rclpy(profile: Any) -> QosSpec:
    """A :class:`QosSpec` from an ``rclpy.qos.QoSProfile`` (e.g. from
    ``get_publishers_info_by_topic``; remote endpoints report history unknown, depth 0)."""
    return QosSpec(
        history=_policy_name(HISTORY, profile.history),
        depth=int(profile.depth),
        reliability=_policy_name(RELIABILITY, profile.reliability),
        durability=_policy_name(DURABILITY, profile.durability),
        deadline=_split_ns(profile.deadline.nanoseconds),
        lifespan=_split_ns(profile.lifespan.nanoseconds),
        liveliness=_policy_name(LIVELINESS, profile.liveliness),
        liveliness_lease_duration=_split_ns(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def qos_list(profiles: Iterable[QosSpec]) -> list[dict[str, Any]]:
    """The YAML list rosbag2 (version 9) puts under ``offered_qos_profiles`` in metadata.yaml."""
    return [p.to_dict() for p in profiles]


def dump_qos_profiles(profiles: Sequence[QosSpec]) -> str:
    """The YAML string rosbag2 stores in the MCAP channel metadata (yaml-cpp layout, no final
    newline; an empty list dumps as ``[]``)."""
    return dump_yaml(qos_list(profiles))


def _parse_policy(value: Any, table: dict[int, str]) -> str:
    if isinstance(value, bool):
        raise ValueError(f"bad QoS policy {value!r}")
    if isinstance(value, int):  # metadata version <= 8
        return table.get(value, "unknown")
    name = str(value).lower()
    return name if name in table.values() else "unknown"


def _parse_time(value: Any) -> tuple[int, int]:
    return int(value["sec"]), int(value["nsec"])


def parse_qos_profiles(value: str | Sequence[Any] | None) -> list[QosSpec]:
    """Profiles from a metadata.yaml list or a YAML string (versions 4 to 9). Raises ValueError
    on malformed input."""
    if value is None or value == "" or value == []:
        return []
    items = yaml.safe_load(value) if isinstance(value, str) else value
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError("offered_qos_profiles must be a list")
    out = []
    try:
        for item in items:
            out.append(QosSpec(
                history=_parse_policy(item["history"], HISTORY),
                depth=int(item["depth"]),
                reliability=_parse_policy(item["reliability"], RELIABILITY),
                durability=_parse_policy(item["durability"], DURABILITY),
                deadline=_parse_time(item["deadline"]),
                lifespan=_parse_time(item["lifespan"]),
                liveliness=_parse_policy(item["liveliness"], LIVELINESS),
                liveliness_lease_duration=_parse_time(item["liveliness_lease_duration"]),
                avoid_ros_namespace_conventions=bool(item["avoid_ros_namespace_conventions"]),
            ))
    except (KeyError, TypeError) as err:
        raise ValueError(f"malformed QoS profile: {err}") from None
    return out


def subscription_qos(offers: Sequence[QosSpec], depth: int) -> QosSpec:
    """What a recorder should request to connect to every offer (rosbag2's
    ``adapt_request_to_offers``): reliable / transient-local only if *all* publishers offer
    it, so a best-effort or volatile publisher is never left unmatched."""
    reliable = bool(offers) and all(p.reliability == "reliable" for p in offers)
    latched = bool(offers) and all(p.durability == "transient_local" for p in offers)
    return QosSpec(
        history="keep_last",
        depth=depth,
        reliability="reliable" if reliable else "best_effort",
        durability="transient_local" if latched else "volatile",
    )


def _compatibility_key(p: QosSpec) -> tuple[Any, ...]:
    # Everything but history/depth and lifespan, which do not affect matching.
    return (p.reliability, p.durability, p.deadline, p.liveliness, p.liveliness_lease_duration)


def replay_qos(offers: Sequence[QosSpec]) -> QosSpec:
    """What a player should offer (rosbag2's ``adapt_offer_to_recorded_offers``): the recorded
    profile when all publishers agreed on the compatibility-relevant policies, with the default
    keep-last history; otherwise (or when nothing was recorded) rosbag2's default profile."""
    if not offers or len({_compatibility_key(p) for p in offers}) != 1:
        return QosSpec()
    return replace(offers[0], history="keep_last", depth=DEFAULT_DEPTH)


def is_unset_duration(value: tuple[int, int]) -> bool:
    """True for the "use the default" durations (zero and infinite)."""
    return value == (0, 0) or value == INFINITE


def to_rclpy(spec: QosSpec) -> Any:
    """An ``rclpy.qos.QoSProfile`` for ``spec`` (rclpy imported here, so this module stays
    usable without it). Zero/infinite durations and unknown policies map to rclpy's defaults."""
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    def policy(enum: Any, name: str, default: Any) -> Any:
        # By name: rclpy's enums use rmw's names too; "unknown" and names rclpy lacks
        # (rmw's deprecated manual_by_node) get the default.
        member = getattr(enum, name.upper(), None)
        return default if member is None or name == "unknown" else member

    profile = QoSProfile(
        history=HistoryPolicy.KEEP_ALL if spec.history == "keep_all" else HistoryPolicy.KEEP_LAST,
        depth=max(1, spec.depth),
        reliability=policy(ReliabilityPolicy, spec.reliability, ReliabilityPolicy.RELIABLE),
        durability=policy(DurabilityPolicy, spec.durability, DurabilityPolicy.VOLATILE),
        liveliness=policy(LivelinessPolicy, spec.liveliness, LivelinessPolicy.SYSTEM_DEFAULT),
    )
    for name in ("deadline", "lifespan", "liveliness_lease_duration"):
        value = getattr(spec, name)
        if not is_unset_duration(value):
            setattr(profile, name, Duration(seconds=value[0], nanoseconds=value[1]))
    return profile
