"""A small YAML emitter with yaml-cpp's block layout (what rosbag2 writes with YAML::Dump).

PyYAML would write an equivalent document, but not the same text: yaml-cpp indents sequences
under their key ("key:\\n  - item"), writes ``~`` for null and ``""`` for empty strings, and
ends without a newline. Matching it keeps our metadata.yaml byte-compatible in layout with
``ros2 bag record``'s, which makes diffs against real bags readable.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

_INDENT = 2
# Characters that start a YAML indicator or need quoting anywhere in a plain scalar.
_BAD_START = set("-?:,[]{}#&*!|>'\"%@`~ ")


def _scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    text = str(value)
    plain = (
        text != ""
        and text[0] not in _BAD_START
        and text[-1] != " "
        and ": " not in text
        and " #" not in text
        and "\n" not in text
        and text.isprintable()
    )
    if plain:
        try:
            plain = yaml.safe_load(text) == text  # "true", "1", "null", ... must be quoted
        except yaml.YAMLError:
            plain = False
    # JSON string escapes are valid in YAML double-quoted scalars.
    return text if plain else json.dumps(text)


def _is_container(value: Any) -> bool:
    return isinstance(value, Mapping) or (
        isinstance(value, Sequence) and not isinstance(value, str | bytes)
    )


def _empty(value: Any) -> str:
    return "{}" if isinstance(value, Mapping) else "[]"


def _lines(value: Any, indent: int) -> list[str]:
    pad = " " * indent
    if isinstance(value, Mapping):
        out = []
        for key, item in value.items():
            head = f"{pad}{_scalar(key)}:"
            if _is_container(item) and len(item):
                out.append(head)
                out.extend(_lines(item, indent + _INDENT))
            else:
                out.append(f"{head} {_empty(item) if _is_container(item) else _scalar(item)}")
        return out
    if _is_container(value):
        out = []
        for item in value:
            if _is_container(item) and len(item):
                # The item's first line shares the "- " line; the rest align under it.
                inner = _lines(item, indent + _INDENT)
                out.append(f"{pad}- {inner[0][indent + _INDENT:]}")
                out.extend(inner[1:])
            else:
                out.append(f"{pad}- {_empty(item) if _is_container(item) else _scalar(item)}")
        return out
    return [pad + _scalar(value)]


def dump_yaml(value: Any) -> str:
    """``value`` (nested dicts/lists/scalars) as block YAML, without a trailing newline."""
    if _is_container(value) and not len(value):
        return _empty(value)
    return "\n".join(_lines(value, 0))
