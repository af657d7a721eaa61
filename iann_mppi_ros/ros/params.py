"""The one way every node of the package reads its parameters and runs its process.

A node is created with ``automatically_declare_parameters_from_overrides=True``, so whatever a
params file (or ``-p``, or a test's ``parameter_overrides``) sets is declared as given; this
module gathers those values, nests the dotted names and builds the node's typed config with
:func:`iann_mppi_ros.core.config.build_config`. An unknown key, a wrong type or an invalid
value raises :class:`ConfigError` naming the key: :func:`run_node` logs it and the process
exits with :data:`EXIT_INVALID_PARAMS`, so a launcher or CI sees the failure at start-up.
"""

from __future__ import annotations

import array
import dataclasses
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from iann_mppi_ros.core.config import (
    Bounds,
    ConfigError,
    ParamsFileError,
    build_config,
    field_bounds,
    field_comments,
    read_params_document,
    section_applies,
    unflatten,
)

T = TypeVar("T")

EXIT_OK = 0
EXIT_INVALID_PARAMS = 2

# Declared by rclpy (Jazzy) on every node; they belong to ROS, not to a node's config.
ROS_OWNED_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def collect_parameters(node: Node, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Every parameter the node was given except rclpy's own, nested by their dots, with the
    top-level entries of ``overrides`` replacing them."""
    flat: dict[str, Any] = {}
    for name, parameter in node.get_parameters_by_prefix("").items():
        if name in ROS_OWNED_PARAMETERS:
            continue
        value = parameter.value
        # Array parameters may come back as array.array; the typed config wants lists.
        flat[name] = list(value) if isinstance(value, array.array) else value
    values = unflatten(flat)
    values.update(overrides or {})
    return values


def read_node_config(node: Node, config: type[T] | Callable[[Mapping[str, Any]], T]) -> T:
    """The node's typed config from its parameters, then every field of it declared
    (:func:`declare_config_parameters`).

    ``config`` is a config dataclass (built with ``build_config``) or a builder taking the nested
    mapping. A ConfigError is logged through the node's logger (naming the key) and re-raised.
    """
    values = collect_parameters(node)
    try:
        built = build_config(config, values) if isinstance(config, type) else config(values)
    except ConfigError as err:
        node.get_logger().error(f"invalid parameters: {err}")
        raise
    declare_config_parameters(node, built)
    return built


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
READ_ONLY_NOTE = "read once at start-up into the node's typed config; read-only at run time"


def _config_fields(config: Any, prefix: str = "") -> Iterator[tuple[type, str, str, Any, Any]]:
    """(config class, field name, dotted parameter name, annotation, value) of every leaf."""
    hints = get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from _config_fields(value, f"{name}.")
        else:
            yield type(config), f.name, name, hints[f.name], value


def parameter_descriptor(cls: type, field: str, annotation: Any) -> ParameterDescriptor:
    """The descriptor of config field ``cls.field``: its source comment as the description,
    the range its ``check_bounds`` enforces, read-only (nothing re-reads a parameter after
    start-up, so a change at run time could not take effect: ROS refuses it instead).
    Types stay dynamic: the typed config is where a value's type is checked (an integer for a
    float field is fine there)."""
    bounds = field_bounds(cls, field)
    parts = [field_comments(cls).get(field, "") or f"{cls.__name__}.{field}"]
    if bounds is not None:
        parts.append(f"must be {bounds.describe()}")
    if get_origin(annotation) is Literal:
        parts.append(f"one of {list(get_args(annotation))}")
    parts.append(READ_ONLY_NOTE)
    descriptor = ParameterDescriptor(description="; ".join(parts), read_only=True,
                                     dynamic_typing=True)
    if bounds is not None:
        descriptor.additional_constraints = f"must be {bounds.describe()}"
        if annotation is int:
            descriptor.integer_range = [_integer_range(bounds)]
        elif annotation is float:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=-sys.float_info.max if bounds.low is None else float(bounds.low),
                to_value=sys.float_info.max if bounds.high is None else float(bounds.high),
                step=0.0)]
    return descriptor


def _integer_range(bounds: Bounds) -> IntegerRange:
    low = INT64_MIN if bounds.low is None else int(bounds.low) + int(bounds.low_open)
    high = INT64_MAX if bounds.high is None else int(bounds.high) - int(bounds.high_open)
    return IntegerRange(from_value=low, to_value=high, step=0)


def declare_config_parameters(node: Node, config: Any) -> None:
    """Declare every field of ``config`` on ``node`` with its descriptor, so ``ros2 param
    list/describe`` show what the node runs with; those the params file or ``-p`` set are
    declared already (with their values) and get the descriptor. A field ROS cannot hold
    (None, an empty list) stays undeclared: its default applies and nothing can set it."""
    new: list[tuple[str, Any, ParameterDescriptor]] = []
    for cls, field, name, annotation, value in _config_fields(config):
        descriptor = parameter_descriptor(cls, field, annotation)
        if node.has_parameter(name):
            node.set_descriptor(name, descriptor)
            continue
        value = list(value) if isinstance(value, tuple) else value
        if value is None or value == []:
            continue
        new.append((name, value, descriptor))
    # In one call: one /parameter_events message, not one per parameter.
    node.declare_parameters("", new)


def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` arguments inside the ``--ros-args`` parts of ``argv``."""
    files: list[str] = []
    in_ros = False
    items = iter(argv)
    for arg in items:
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg == "--params-file":
            files.append(next(items, ""))
    return files


def check_params_files(argv: Sequence[str], node: Node) -> None:
    """ParamsFileError for a params file none of whose sections applies to ``node``.

    rcl applies only the sections matching the node's name and silently skips the rest, so
    a typo, another namespace or a renamed node would otherwise run the node on its defaults.
    """
    fqn = node.get_fully_qualified_name()
    for path in params_files(argv):
        sections = [str(s) for s in read_params_document(path)]
        if not any(section_applies(section, fqn) for section in sections):
            raise ParamsFileError(path, f"no section applies to node '{fqn}' (sections: "
                                        f"{sorted(sections)}); check the node name and "
                                        "namespace, or use '/**'")


def own_arguments(prog: str, argv: Sequence[str]) -> list[str]:
    """``argv`` without its ROS arguments; ConfigError naming the rule rcl cannot parse."""
    from rclpy.utilities import remove_ros_args

    try:
        return remove_ros_args([prog, *argv])[1:]
    except Exception as err:  # noqa: BLE001 - rclpy's RCLInvalidROSArgsError and kin
        reason = str(err).split(", at ")[0].strip() or type(err).__name__
        raise ConfigError("--ros-args", reason) from None


def run_node(
    name: str,
    make_node: Callable[[], Node],
    args: Sequence[str] | None = None,
    *,
    executor: Callable[[], Executor] = SingleThreadedExecutor,
    flush_s: float = 0.5,
) -> int:
    """``main()`` body shared by the nodes: init, build, spin, shut down; returns the exit code.

    Spins until ROS shuts down (SIGINT) or the node sets a true ``finished`` attribute; after
    ``finished`` it keeps spinning ``flush_s`` so reliable subscribers get the last messages.
    A node may set ``exit_code`` to report a failure discovered while running.
    """
    argv = list(sys.argv[1:] if args is None else args)
    own = argv[: argv.index("--ros-args")] if "--ros-args" in argv else argv
    if "-h" in own or "--help" in own:
        module = sys.modules.get(getattr(make_node, "__module__", ""))
        print(f"usage: {name} [--ros-args --params-file FILE [-p KEY:=VALUE ...]]\n\n"
              f"{(module.__doc__ or '').strip() if module else ''}\n\n"
              f"Parameters: params/ holds the shipped file with every key and its meaning; an "
              f"unknown key or a wrong type stops the node with exit code "
              f"{EXIT_INVALID_PARAMS}.")
        return EXIT_OK
    try:
        rclpy.init(args=args)
    except Exception as err:  # noqa: BLE001 - e.g. a params file rclpy itself cannot parse
        print(f"[{name}] could not start: {err}", file=sys.stderr)
        return EXIT_INVALID_PARAMS
    try:
        node = make_node()
        try:
            check_params_files(argv, node)
        except ConfigError:
            node.destroy_node()
            raise
    except ConfigError as err:
        # The node logged it already; stderr as well, in case logging is routed elsewhere.
        print(f"[{name}] invalid parameters: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_INVALID_PARAMS
    except (KeyboardInterrupt, ExternalShutdownException):
        rclpy.try_shutdown()
        return EXIT_OK
    spinner = executor()
    spinner.add_node(node)
    try:
        while rclpy.ok() and not getattr(node, "finished", False):
            spinner.spin_once(timeout_sec=0.1)
        flush_until = time.monotonic() + flush_s
        while rclpy.ok() and time.monotonic() < flush_until:
            spinner.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # rclpy's RCLError when a signal's shutdown lands between rclpy.ok() and the
        # executor's wait set ("the given context is not valid"): a shutdown all the same.
        if rclpy.ok():
            raise
    finally:
        spinner.remove_node(node)
        close = getattr(node, "close", None)
        if callable(close):
            close()
        node.destroy_node()
        spinner.shutdown()
        rclpy.try_shutdown()
    return int(getattr(node, "exit_code", EXIT_OK))
