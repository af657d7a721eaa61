"""The one typed builder: nested frozen config dataclasses from a nested mapping of values.

Every value is coerced to its field's annotation (bool, int, float, str, Literal, tuples,
unions, nested configs) and the dataclass validates itself in ``__post_init__``; every error is a
:class:`ConfigError` naming the dotted key, so a bad params file stops a node at start-up with a
message a user can act on.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from iann_mppi_ros.core.config.errors import ConfigError

T = TypeVar("T")


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    origin = get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a mapping of parameters, got {type(value).__name__}")
        return build_config(annotation, value, prefix=key)
    if origin is Literal:
        allowed = get_args(annotation)
        if value not in allowed:
            raise ConfigError(key, f"must be one of {list(allowed)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(annotation)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError:
                continue
        raise ConfigError(key, f"has the wrong type: {value!r} fits none of {args}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"must be a list, got {type(value).__name__} {value!r}")
        args = get_args(annotation)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(key, f"must have {len(args)} elements, got {len(value)}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in pairs)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"must be a bool, got {type(value).__name__} {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"must be an integer, got {type(value).__name__} {value!r}")
        if not -(2**63) <= value < 2**63:  # what a ROS integer parameter can hold
            raise ConfigError(key, f"must fit in 64 bits, got {value}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"must be a number, got {type(value).__name__} {value!r}")
        # Every numeric parameter passes here: NaN and inf compare unexpectedly (inf passes
        # "> 0", NaN fails nothing written as "not < x"), so they never reach a range check.
        # An int too large for a float (10**400) is refused the same way.
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise ConfigError(key, f"must be a finite number, got {value!r}")
        return number
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"must be a string, got {type(value).__name__} {value!r}")
        return value
    raise TypeError(f"unsupported config annotation {annotation!r} for '{key}'")


def _over_field_default(f: dataclasses.Field, annotation: Any, value: Any) -> Any:
    """A nested config's values over its field's default instance where that is not the
    class's default (``qos.road_geometry`` defaults to transient local, a plain TopicQos to
    volatile): a mapping that sets one key keeps the field's other defaults. Only the
    default's plain values are taken; its nested configs come from their own defaults."""
    if not (isinstance(value, Mapping) and dataclasses.is_dataclass(annotation)
            and f.default_factory is not dataclasses.MISSING):
        return value
    default = f.default_factory()
    leaves = {g.name: getattr(default, g.name) for g in dataclasses.fields(default)
              if g.init and not dataclasses.is_dataclass(getattr(default, g.name))}
    return {**leaves, **value}


def build_config(cls: type[T], values: Mapping[str, Any], prefix: str = "") -> T:
    """Build dataclass ``cls`` from a nested mapping; missing keys keep their defaults."""
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        key = f"{prefix}.{name}" if prefix else str(name)
        if name not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(key, f"unknown parameter (known here: {known})")
        kwargs[name] = _coerce(_over_field_default(fields[name], hints[name], value),
                               hints[name], key)
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise err.within(prefix) from None


def config_to_dict(config: Any) -> dict[str, Any]:
    """Nested plain-dict view of a config dataclass (tuples become lists for YAML/ROS)."""

    def convert(value: Any) -> Any:
        if isinstance(value, tuple):
            return [convert(v) for v in value]
        return value

    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        out[f.name] = config_to_dict(value) if dataclasses.is_dataclass(value) else convert(value)
    return out
