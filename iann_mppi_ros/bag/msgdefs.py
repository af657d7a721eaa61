"""Message definitions and type hashes of installed interfaces, as rosbag2 stores them.

rosbag2 (``LocalMessageDefinitionSource``) puts into each MCAP schema the type's ``.msg``
text followed by the text of every type it depends on, transitively, each once, depth first
in sorted order, each introduced by a line of 80 ``=`` and ``MSG: <type as written>``. The
dependencies are the first token of each field line (``std_msgs/Header header`` ->
``std_msgs/Header``; a bare ``VehicleState`` -> ``<package>/VehicleState``). Without a ``.msg``
file it falls back to the ``.idl`` files (encoding ``ros2idl``). The schema encoding is
``ros2msg`` for the first, ``unknown`` (with an empty text) when nothing is found.

Files come from ``<prefix>/share/<package>/<msg|srv|action>/`` of every ament prefix, with the
Python environment's own prefix last (the ROS wheels install there, and so does iann_mppi_msgs).
Type hashes (RIHS01) come from the ``.json`` type descriptions rosidl generates beside them.
"""

from __future__ import annotations

import json
import os
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

SEPARATOR = "=" * 80
_NAME = "[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_2 = re.compile(rf"^({_NAME})/({_NAME})$")
_TYPE_3 = re.compile(rf"^({_NAME})/({_NAME})/({_NAME})$")
# Same expressions as rosbag2 uses, so the same dependencies are found.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r"(?:^|\n)#include\s+(?:\"|<)([a-zA-Z0-9_/]+)\.idl(?:\"|>)")
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string",
})
_MAX_DEPTH = 50


class DefinitionNotFound(LookupError):
    """No interface file for a type."""


@dataclass(frozen=True)
class MessageDefinition:
    type_name: str
    encoding: str  # "ros2msg", "ros2idl" or "unknown"
    text: str


def ament_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    own = Path(sys.prefix)
    if own not in prefixes:
        prefixes.append(own)
    return prefixes


def split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (package, namespace, type)."""
    if m := _TYPE_2.match(type_name):
        return m.group(1), "msg", m.group(2)
    if m := _TYPE_3.match(type_name):
        return m.group(1), m.group(2), m.group(3)
    raise ValueError(f"invalid type name {type_name!r}")


def interface_file(type_name: str, extension: str) -> Path | None:
    package, namespace, name = split_type(type_name)
    for prefix in ament_prefixes():
        candidate = prefix / "share" / package / namespace / f"{name}{extension}"
        if candidate.is_file():
            return candidate
    return None


@lru_cache(maxsize=512)
def _load(type_name: str, extension: str) -> tuple[str, tuple[str, ...]]:
    path = interface_file(type_name, extension)
    if path is None:
        raise DefinitionNotFound(type_name)
    text = path.read_text()
    package = split_type(type_name)[0]
    deps: set[str] = set()
    if extension == ".msg":
        for match in _MSG_FIELD_TYPE.finditer(text):
            token = match.group(1)
            if token not in _PRIMITIVES:
                deps.add(token if "/" in token else f"{package}/{token}")
    else:
        deps.update(m.group(1) for m in _IDL_INCLUDE.finditer(text))
    # std::set iteration order in rosbag2: byte-wise sorted.
    return text, tuple(sorted(deps))


def _delimiter(type_name: str, extension: str) -> str:
    kind = "MSG" if extension == ".msg" else "IDL"
    return f"{SEPARATOR}\n{kind}: {type_name}\n"


def _full_text(root: str, extension: str) -> str:
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {root} nests too deeply")
        text, deps = _load(type_name, extension)
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                text += "\n" + _delimiter(dep, extension) + append(dep, depth - 1)
        return text

    return append(root, _MAX_DEPTH)


@lru_cache(maxsize=256)
def message_definition(type_name: str) -> MessageDefinition:
    """The schema rosbag2 would write for ``type_name`` (``pkg/msg/Type``)."""
    try:
        return MessageDefinition(type_name, "ros2msg", _full_text(type_name, ".msg"))
    except DefinitionNotFound:
        pass
    except (ValueError, RecursionError, OSError):
        return MessageDefinition(type_name, "unknown", "")
    try:
        text = _delimiter(type_name, ".idl") + _full_text(type_name, ".idl")
        return MessageDefinition(type_name, "ros2idl", text)
    except (DefinitionNotFound, RecursionError, OSError):
        return MessageDefinition(type_name, "unknown", "")


@lru_cache(maxsize=256)
def type_hash(type_name: str) -> str:
    """The RIHS01 type hash from rosidl's ``.json`` type description, "" when unavailable."""
    try:
        path = interface_file(type_name, ".json")
    except ValueError:
        return ""
    if path is None:
        return ""
    try:
        document = json.loads(path.read_text())
        for entry in document.get("type_hashes", []):
            if entry.get("type_name") == type_name:
                return str(entry["hash_string"])
    except (OSError, ValueError, KeyError, AttributeError):
        pass
    return ""


def python_type(type_name: str) -> type:
    """The generated Python class of ``pkg/msg/Type`` (what rclpy needs for a raw
    subscription or publisher). Raises LookupError when the interface is not installed."""
    import importlib

    try:
        package, namespace, name = split_type(type_name)
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ValueError, ImportError, AttributeError) as err:
        raise LookupError(f"message type {type_name} is not installed ({err})") from None
