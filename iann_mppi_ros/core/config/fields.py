"""A config field's range declared with the field, and the checks of a config's values.

    horizon: int = bounded(17, 2, MAX_HORIZON)  # the field's comment: its description
    dt: float = bounded(0.3, 0, MAX_DT_S, low_open=True)

The range lives in the field's metadata: ``check_fields`` (first in ``__post_init__``) enforces
it, :func:`field_bounds` hands it to the ROS layer for the parameter's descriptor. Ranges that
depend on other fields stay :func:`check` calls in ``__post_init__``.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import io
import tokenize
from typing import Any

from iann_mppi_ros.core.config.errors import ConfigError

BOUNDS_METADATA = "iann_mppi_ros.bounds"


@dataclasses.dataclass(frozen=True)
class Bounds:
    """A plain numeric range of one config field; ``None`` = unbounded on that side. ``note``
    is added to the error message (why the range is what it is)."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    note: str = dataclasses.field(default="", compare=False)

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


def bounded(default: Any, low: float | None = None, high: float | None = None, *,
            low_open: bool = False, high_open: bool = False, note: str = "") -> Any:
    """A dataclass field with ``default`` and the range ``low``..``high`` (None: open-ended),
    the one statement of that range (see the module docstring)."""
    if low is None and high is None:
        raise TypeError("bounded() needs low or high")
    bounds = Bounds(low, high, low_open, high_open, note)
    return dataclasses.field(default=default, metadata={BOUNDS_METADATA: bounds})


def field_bounds(cls: type, name: str) -> Bounds | None:
    """The range declared with field ``name`` of config class ``cls`` (None: no plain range)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get(BOUNDS_METADATA)
    return None


def check(condition: bool, key: str, message: str) -> None:
    """Raise ConfigError for ``key`` unless ``condition`` holds (used in ``__post_init__``)."""
    if not condition:
        raise ConfigError(key, message)


def check_fields(config: Any) -> None:
    """Every declared range of ``config``'s fields (first in its ``__post_init__``)."""
    for f in dataclasses.fields(config):
        bounds = f.metadata.get(BOUNDS_METADATA)
        if bounds is not None:
            value = getattr(config, f.name)
            check(bounds.contains(value), f.name,
                  f"must be {bounds.describe()}{bounds.note}, got {value}")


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
