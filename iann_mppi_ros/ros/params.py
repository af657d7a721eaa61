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
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from iann_mppi_ros.core.config import (
    ConfigError,
    ParamsFileError,
    build_config,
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
    """The node's typed config from its parameters.

    ``config`` is a config dataclass (built with ``build_config``) or a builder taking the nested
    mapping. A ConfigError is logged through the node's logger (naming the key) and re-raised.
    """
    values = collect_parameters(node)
    try:
        if isinstance(config, type):
            return build_config(config, values)
        return config(values)
    except ConfigError as err:
        node.get_logger().error(f"invalid parameters: {err}")
        raise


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
    finally:
        spinner.remove_node(node)
        close = getattr(node, "close", None)
        if callable(close):
            close()
        node.destroy_node()
        spinner.shutdown()
        rclpy.try_shutdown()
    return int(getattr(node, "exit_code", EXIT_OK))
