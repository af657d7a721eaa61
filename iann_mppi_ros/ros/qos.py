"""rclpy QoS profiles from the nodes' ``qos.<topic>`` parameters, and incompatible-QoS reports.

A subscription whose QoS a publisher cannot serve (a ``reliable`` subscription and a
best-effort sensor-data publisher; ``transient_local`` asked of a volatile publisher) gets
nothing from it; the middleware only tells through an event. :func:`incompatible_qos_events`
turns that event into a log line naming the parameter to change and a call the node passes to
its health tracker (an ERROR on ``/diagnostics``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from iann_mppi_ros.core.qos import TopicQos

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE,
                "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE,
               "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}
_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}


def qos_profile(settings: TopicQos) -> QoSProfile:
    """The rclpy profile of ``settings`` (depth only with keep_last)."""
    return QoSProfile(reliability=_RELIABILITY[settings.reliability],
                      durability=_DURABILITY[settings.durability],
                      history=_HISTORY[settings.history], depth=settings.depth)


def _policy_name(info: Any) -> str:
    """``reliability``, ``durability``, ... from the event's ``last_policy_kind``
    (``QoSPolicyKind.RELIABILITY``, named ``RMW_QOS_POLICY_RELIABILITY`` in Jazzy)."""
    kind = getattr(info, "last_policy_kind", None)
    name = str(getattr(kind, "name", kind)).lower()
    return name.removeprefix("rmw_qos_policy_").removesuffix("_qos_policy")


def _hint(policy: str, settings: TopicQos, key: str, subscription: bool) -> str:
    """What to set so the peer matches (``policy`` as the middleware names it)."""
    if policy == "reliability":
        want = "best_effort" if subscription else "reliable"
        return f"set {key}.reliability: {want} or change the peer"
    if policy == "durability":
        want = "volatile" if subscription else "transient_local"
        return f"set {key}.durability: {want} or change the peer"
    return f"policy {policy}; {key} is {settings.describe()}"


def subscription_events(topic: str, settings: TopicQos, key: str, logger: Any,
                        report: Callable[[str, str], None]) -> SubscriptionEventCallbacks:
    """Event callbacks of a subscription on ``topic`` (parameter ``key``): an incompatible
    publisher is logged (once per event) and ``report(topic, hint)`` is called."""

    def on_incompatible(info: Any) -> None:
        hint = _hint(_policy_name(info), settings, key, subscription=True)
        logger.error(f"{topic}: a publisher offers a QoS this subscription ({settings.describe()}) "
                     f"cannot match ({_policy_name(info)}); nothing is received from it: {hint}")
        report(topic, hint)

    return SubscriptionEventCallbacks(incompatible_qos=on_incompatible)


def publisher_events(topic: str, settings: TopicQos, key: str,
                     logger: Any) -> PublisherEventCallbacks:
    """Event callbacks of a publisher on ``topic``: a subscription asking for more than it
    offers (reliable of a best-effort publisher, transient local of a volatile one) is
    logged; it is that subscriber's input, so this node's health does not change."""

    def on_incompatible(info: Any) -> None:
        hint = _hint(_policy_name(info), settings, key, subscription=False)
        logger.warning(f"{topic}: a subscription asks for a QoS this publisher "
                       f"({settings.describe()}) does not offer ({_policy_name(info)}); it "
                       f"receives nothing: {hint}")

    return PublisherEventCallbacks(incompatible_qos=on_incompatible)
