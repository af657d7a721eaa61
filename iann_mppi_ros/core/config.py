"""Typed configuration: nested frozen dataclasses built from ROS 2 parameter YAML.

One validation path serves the headless tools (which read ``params/*.yaml`` directly) and the
nodes (which get the same values from rclpy as dotted parameter names). Every error names the
offending key, so a bad params file stops a node at start-up with a message a user can act on.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import functools
import inspect
import io
import math
import tokenize
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

from iann_mppi_ros.core.errors import first_line

T = TypeVar("T")


class ConfigError(ValueError):
    """A parameter is unknown, has the wrong type or an invalid value. ``key`` names it."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"parameter '{key}': {message}")
        self.key = key


class ParamsFileError(ConfigError):
    """A params file as a whole is unusable (unreadable, or no section for the node)."""

    def __init__(self, path: str | Path, message: str) -> None:
        ValueError.__init__(self, f"params file '{path}': {message}")
        self.key = str(path)


def section_applies(section: str, node_fqn: str) -> bool:
    """Whether params-file section ``section`` applies to the node ``node_fqn`` (``/ns/name``),
    as rcl matches them: a relative name is absolute from ``/``, ``*`` stands for one name
    token and ``**`` for any number of them (``/**`` applies to every node)."""
    want = [t for t in section.split("/") if t]
    have = [t for t in node_fqn.split("/") if t]

    def match(i: int, j: int) -> bool:
        if i == len(want):
            return j == len(have)
        if want[i] == "**":
            return any(match(i + 1, k) for k in range(j, len(have) + 1))
        return j < len(have) and fnmatch.fnmatchcase(have[j], want[i]) and match(i + 1, j + 1)

    return match(0, 0)


def check(condition: bool, key: str, message: str) -> None:
    """Raise ConfigError for ``key`` unless ``condition`` holds (used in ``__post_init__``)."""
    if not condition:
        raise ConfigError(key, message)


@dataclasses.dataclass(frozen=True)
class Bounds:
    """A plain numeric range of one config field; ``None`` = unbounded on that side."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def contains(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or (value < self.high if self.high_open else value <= self.high)

    def describe(self) -> str:
        """``> 0``, ``>= 0``, ``<= 20``, ``in [2, 1000]`` or ``in (0, 10]``."""
        if self.low is not None and self.high is not None:
            return (f"in {'(' if self.low_open else '['}{self.low}, {self.high}"
                    f"{')' if self.high_open else ']'}")
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low}"
        return f"{'<' if self.high_open else '<='} {self.high}"


# (config class, field name) -> the range its check_bounds call enforces; filled as configs
# are validated, so a node that has built its config can describe its parameters' ranges.
_BOUNDS: dict[tuple[type, str], Bounds] = {}


def check_bounds(config: Any, name: str, low: float | None = None, high: float | None = None,
                 *, low_open: bool = False, high_open: bool = False, note: str = "") -> None:
    """check() of a constant range for field ``name`` of ``config`` (in ``__post_init__``).

    The one statement of that range: it validates the value and records the range, which
    :func:`field_bounds` hands to the ROS layer for the parameter's descriptor.
    """
    bounds = Bounds(low, high, low_open, high_open)
    _BOUNDS[(type(config), name)] = bounds
    value = getattr(config, name)
    check(bounds.contains(value), name, f"must be {bounds.describe()}{note}, got {value}")


def field_bounds(cls: type, name: str) -> Bounds | None:
    """The range :func:`check_bounds` enforced on ``cls.name`` (None: no plain range)."""
    return _BOUNDS.get((cls, name))


@functools.cache
def field_comments(cls: type) -> dict[str, str]:
    """The comment on each field's line of a config dataclass's source, by field name: the
    fields' documentation, as the parameters' descriptions (empty where the source is not
    available or a field has none)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    fields = {f.name for f in dataclasses.fields(cls)}
    comments: dict[str, str] = {}
    current: str | None = None  # the field whose declaration this line belongs to
    depth = 0
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.OP and token.string in "([{":
            depth += 1
        elif token.type == tokenize.OP and token.string in ")]}":
            depth -= 1
        elif token.type == tokenize.NAME and depth == 0 and token.start[1] == 4:
            current = token.string if token.string in fields else None
        elif token.type == tokenize.COMMENT and current is not None:
            text = token.string.lstrip("#").strip()
            comments[current] = f"{comments[current]} {text}" if current in comments else text
        elif token.type == tokenize.NEWLINE:
            current = None
    return comments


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
        if prefix and not err.key.startswith(prefix + "."):
            raise ConfigError(f"{prefix}.{err.key}", str(err).split(": ", 1)[1]) from None
        raise


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}`` (rclpy hands parameters over with dotted names)."""
    nested: dict[str, Any] = {}
    for dotted, value in flat.items():
        parts = dotted.split(".")
        node = nested
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(dotted, f"'{part}' is both a value and a namespace")
            node = child
        node[parts[-1]] = value
    return nested


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """Command-line ``KEY=VALUE`` items -> ``{KEY: value}``, values read as YAML (so ``3`` is
    an int, ``0.5`` a float, ``true`` a bool, ``[1, 2]`` a list)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(item, "expected KEY=VALUE")
        out[key] = yaml.safe_load(value)
    return out


def deep_update(base: dict, extra: Mapping[str, Any]) -> None:
    """Merge nested ``extra`` into ``base`` in place (a later params file over an earlier one)."""
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            deep_update(base[key], value)
        else:
            base[key] = value


def flatten(nested: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Inverse of :func:`unflatten` (used to declare ROS parameters from a config)."""
    flat: dict[str, Any] = {}
    for name, value in nested.items():
        key = f"{prefix}.{name}" if prefix else name
        if isinstance(value, Mapping) and value:
            flat.update(flatten(value, key))
        else:
            flat[key] = value
    return flat


def read_ros_params(path: str | Path, node_name: str, namespace: str = "/") -> dict[str, Any]:
    """The ``ros__parameters`` the node ``namespace/node_name`` gets from a ROS 2 params file.

    What rcl does, so the headless tools read a file as the node does: every section that
    applies to the node (:func:`section_applies`: its name, ``/**``, ``/**/name``, ...) in
    file order, a later section's key replacing an earlier one's.
    """
    path = Path(path)
    document = read_params_document(path)
    fqn = f"{namespace.rstrip('/')}/{node_name}"
    merged: dict[str, Any] = {}
    found = False
    for section, body in document.items():
        if not section_applies(str(section), fqn):
            continue
        if not isinstance(body, Mapping) or "ros__parameters" not in body:
            raise ConfigError(str(section), "expected a 'ros__parameters' mapping")
        # Per key, as ROS does with its dotted parameter names: a node section that sets
        # planner.horizon keeps the wildcard's planner.dt.
        merged.update(flatten(body["ros__parameters"] or {}))
        found = True
    if not found:
        raise ParamsFileError(path, f"no section for node '{fqn}' (sections: "
                                    f"{sorted(map(str, document))})")
    return unflatten(merged)


def read_params_document(path: str | Path) -> Mapping[str, Any]:
    """The top level of a ROS 2 params file: node sections by name (ParamsFileError if not)."""
    try:
        with Path(path).open() as f:
            document = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ParamsFileError(path, f"cannot be read: {first_line(err)}") from None
    if not isinstance(document, Mapping):
        raise ParamsFileError(path, "a ROS 2 params file must be a mapping of node names")
    return document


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
