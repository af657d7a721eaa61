"""The one params-file reader: what a node gets from a ROS 2 params file, without ROS.

rcl's reading, so the library and the tools read a file as the node does: every section that
applies to the node (its name, ``/**``, ``/**/name``, ...) in file order, a later section's key
replacing an earlier one's, per dotted parameter name.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from iann_mppi_ros.core.config.errors import ConfigError, ParamsFileError
from iann_mppi_ros.core.errors import first_line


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


def flatten(nested: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Inverse of :func:`unflatten` (dotted keys; an empty mapping stays a value)."""
    flat: dict[str, Any] = {}
    for name, value in nested.items():
        key = f"{prefix}.{name}" if prefix else str(name)
        if isinstance(value, Mapping) and value:
            flat.update(flatten(value, key))
        else:
            flat[key] = value
    return flat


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


def read_ros_params(path: str | Path, node_name: str, namespace: str = "/") -> dict[str, Any]:
    """The ``ros__parameters`` the node ``namespace/node_name`` gets from a ROS 2 params file,
    nested by their dots (see the module docstring for which sections apply)."""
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
