"""The one override convention, and the loader every reader of a params file goes through.

Overrides are parameters by dotted name, relative to the config being built (``{"sampling.
num_samples": 400}``); a nested mapping is the same thing written out (``{"sampling":
{"num_samples": 400}}``). An override replaces that key and everything under it and keeps the
rest, as a later ``-p`` over a params file does. The command line's ``KEY=VALUE`` items
(:func:`parse_assignments`) are overrides of this kind.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from iann_mppi_ros.core.config.builder import build_config
from iann_mppi_ros.core.config.errors import ConfigError
from iann_mppi_ros.core.config.params_file import flatten, read_ros_params, unflatten

T = TypeVar("T")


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


def dotted_overrides(overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """``overrides`` as ``{dotted key: value}``; a nested mapping's empty mappings set nothing."""
    flat: dict[str, Any] = {}
    for name, value in (overrides or {}).items():
        if isinstance(value, Mapping):
            flat.update(dotted_overrides({f"{name}.{k}": v for k, v in value.items()}))
        else:
            flat[str(name)] = value
    return flat


def apply_overrides(values: Mapping[str, Any],
                    overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """Nested ``values`` with ``overrides`` (module docstring) over them, as a new mapping."""
    flat = flatten(values)
    for key, value in dotted_overrides(overrides).items():
        parts = key.split(".")
        # A value where the override needs a namespace goes, as does everything under the key.
        above = {".".join(parts[:i]) for i in range(1, len(parts))}
        flat = {k: v for k, v in flat.items()
                if k != key and not k.startswith(key + ".") and k not in above}
        flat[key] = value
    return unflatten(flat)


def load_config(config: type[T] | Callable[[Mapping[str, Any]], T], path: str | Path | None,
                node_name: str, overrides: Mapping[str, Any] | None = None, *,
                namespace: str = "/", section: str = "",
                only: Collection[str] | None = None) -> T:
    """The typed config node ``namespace/node_name`` gets from params file ``path`` (None or
    "": the defaults), with ``overrides`` over it.

    ``config`` is a config dataclass or a builder taking the nested values. ``section`` builds
    the config of one namespace of the node's parameters (``planner``: a PlannerConfig; the
    overrides are relative to it, the error keys are not); ``only`` keeps the node's top-level
    namespaces this config reads (the others belong to the node). ConfigError names a bad key,
    ParamsFileError an unusable file.
    """
    values: Mapping[str, Any] = read_ros_params(path, node_name, namespace) if path else {}
    if section:
        values = values.get(section, {})
        if not isinstance(values, Mapping):
            raise ConfigError(section, f"expected a mapping of parameters, got {values!r}")
    if only is not None:
        values = {key: value for key, value in values.items() if key in only}
    values = apply_overrides(values, overrides)
    if isinstance(config, type):
        return build_config(config, values, prefix=section)
    try:
        return config(values)
    except ConfigError as err:
        raise err.within(section) from None
