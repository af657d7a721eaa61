"""The one way every node of the package reads its parameters and runs its process.

A node is created with ``automatically_declare_parameters_from_overrides=True``, so whatever a
params file (or ``-p``, or a test's ``parameter_overrides``) sets is declared as given; this
module gathers those values, nests the dotted names and builds the node's typed config with
:func:`iann_mppi_ros.core.config.build_config`. An unknown key, a wrong type or an invalid
value raises :class:`ConfigError` naming the key: :func:`run_node` logs it and the process
exits with :data:`EXIT_INVALID_PARAMS`, so a launcher or CI sees the failure at start-up.

Command-line overrides are checked against what rcl made of them (:func:`dropped_overrides`):
where a params file set a key first, rcl keeps the file's value for a ``-p`` of another type
(its parameter variant holds both, and the bool, integer, double, string order of reading
picks the file's), so ``-p seed:=abc`` over a file's ``seed: 0`` would run with 0. Such an
override is put back and validated like any other value: a wrong type stops the node naming
the key.
"""

from __future__ import annotations

import array
import dataclasses
import math
import re
import sys
import time
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import rclpy
import yaml
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.utilities import get_default_context, remove_ros_args

from iann_mppi_ros.core.config import (
    Bounds,
    ConfigError,
    ParamsFileError,
    apply_overrides,
    build_config,
    field_bounds,
    field_comments,
    flatten,
    read_params_document,
    section_applies,
    unflatten,
)

T = TypeVar("T")

EXIT_OK = 0
EXIT_INVALID_PARAMS = 2

# Declared by rclpy (Jazzy) on every node; they belong to ROS, not to a node's config.
ROS_OWNED_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def _flat_parameters(node: Node) -> dict[str, Any]:
    """Every parameter the node was given except rclpy's own, by dotted name."""
    flat: dict[str, Any] = {}
    for name, parameter in node.get_parameters_by_prefix("").items():
        if name in ROS_OWNED_PARAMETERS:
            continue
        value = parameter.value
        # Array parameters may come back as array.array; the typed config wants lists.
        flat[name] = list(value) if isinstance(value, array.array) else value
    return flat


def collect_parameters(node: Node, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Every parameter the node was given except rclpy's own, nested by their dots, with
    ``overrides`` (dotted keys, ``core.config.apply_overrides``) over them.

    A command-line override rcl dropped (:func:`dropped_overrides`) takes the place of the
    value rcl kept, so the typed config validates what the user asked for; its parameter is
    undeclared, to be declared again with the config's value (:func:`declare_config_parameters`).
    """
    flat = _flat_parameters(node)
    argv = _COMMAND_LINES.get(node.context)
    dropped = {} if argv is None else dropped_overrides(argv, node.get_fully_qualified_name(),
                                                        flat)
    for name, value in dropped.items():
        node.get_logger().info(f"parameter '{name}': the command line's {value!r} replaces "
                               f"the params file's {flat.get(name)!r}, which rcl kept")
        if node.has_parameter(name):
            node.undeclare_parameter(name)
    flat.update(dropped)
    return apply_overrides(unflatten(flat), overrides)


# The command line each context was initialised with (run_node registers it): rclpy keeps no
# copy, and a node's parameters alone cannot show an override rcl dropped.
_COMMAND_LINES: weakref.WeakKeyDictionary[Context, list[str]] = weakref.WeakKeyDictionary()


def register_command_line(context: Context, argv: Sequence[str]) -> None:
    """Record ``argv`` (without the program name) as ``context``'s command line, so the nodes
    created in it check their ``-p`` overrides (:func:`collect_parameters`)."""
    _COMMAND_LINES[context] = list(argv)


def read_node_config(node: Node, config: type[T] | Callable[[Mapping[str, Any]], T],
                     runtime_settable: Sequence[str] = ()) -> T:
    """The node's typed config from its parameters (:func:`collect_parameters`), then every
    field of it declared (:func:`declare_config_parameters`; those whose dotted names start
    with one of ``runtime_settable`` writable, the node validating changes itself).

    ``config`` is a config dataclass (built with ``build_config``) or a builder taking the nested
    mapping. A ConfigError is logged through the node's logger (naming the key) and re-raised.
    """
    try:
        values = collect_parameters(node)
        built = build_config(config, values) if isinstance(config, type) else config(values)
    except ConfigError as err:
        node.get_logger().error(f"invalid parameters: {err}")
        raise
    declare_config_parameters(node, built, runtime_settable)
    return built


# -- command-line overrides ---------------------------------------------------------------------
# rcl flags inside --ros-args that take the next argument as their value.
_VALUE_FLAGS = frozenset({"-r", "--remap", "-p", "--param", "--params-file", "-e", "--enclave",
                          "--log-level", "--log-config-file", "--log-file-name"})
_TRUE = frozenset({"Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"})
_FALSE = frozenset({"N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"})
_STRTOL = re.compile(r"\s*([+-]?)(?:0[xX]([0-9a-fA-F]+)|(0[0-7]*)|([1-9][0-9]*))")
_STRTOD = re.compile(r"\s*[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
                     r"|inf(?:inity)?|nan(?:\([0-9A-Za-z_]*\))?)", re.IGNORECASE)
_STRTOD_HEX = re.compile(r"\s*[+-]?0x(?:[0-9a-f]+\.?[0-9a-f]*|\.[0-9a-f]+)(?:p[+-]?[0-9]+)?",
                         re.IGNORECASE)
_YAML_SPECIAL_FLOATS = {f"{sign}.{word}": sign_value * math.inf
                        for sign, sign_value in (("", 1), ("+", 1), ("-", -1))
                        for word in ("inf", "Inf", "INF")}
_YAML_SPECIAL_FLOATS.update({f".{word}": math.nan for word in ("nan", "NaN", "NAN")})
INT64_LIMIT = 2**63


def ros_arguments(argv: Sequence[str]) -> list[tuple[str, str]]:
    """``(flag, value)`` of every value-taking rcl flag inside the ``--ros-args`` parts of
    ``argv``, in order (``("--params-file", path)``, ``("-p", "name:=value")``, ...)."""
    found: list[tuple[str, str]] = []
    in_ros = False
    items = iter(argv)
    for arg in items:
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg in _VALUE_FLAGS:
            found.append((arg, next(items, "")))
    return found


def _scalar_value(text: str, quoted: bool) -> bool | int | float | str:
    """One YAML scalar as rcl types it (rcl_yaml_param_parser's get_value): a bool word, then
    a whole-string ``strtol(.., 0)`` integer within int64, then a whole-string ``strtod``
    double (or ``.inf``/``.nan``), else a string; quoted scalars are strings."""
    if quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    integer = _STRTOL.fullmatch(text)
    if integer:
        sign, hexa, octal, decimal = integer.groups()
        value = (int(hexa, 16) if hexa is not None
                 else int(octal, 8) if octal is not None else int(decimal))
        value = -value if sign == "-" else value
        if -INT64_LIMIT <= value < INT64_LIMIT:
            return value
    if text in _YAML_SPECIAL_FLOATS:
        return _YAML_SPECIAL_FLOATS[text]
    if _STRTOD.fullmatch(text):
        number = float(text.split("(")[0])  # nan(...) is strtod's too
        if math.isfinite(number) or "inf" in text.lower() or "nan" in text.lower():
            return number  # an overflow is ERANGE in strtod: a string then
    elif _STRTOD_HEX.fullmatch(text):
        number = float.fromhex(text)
        if math.isfinite(number):
            return number
    return text


def override_value(text: str) -> Any:
    """The parameter value rcl gives ``-p name:=text`` (a scalar or a list of one type); None
    where rcl refuses the value (its init fails then, with its own message) or this reading
    does not model it (a mapping, an empty list)."""
    try:
        node = yaml.compose(text)
    except yaml.YAMLError:
        return None
    if isinstance(node, yaml.ScalarNode):
        if not node.value and node.style is None:
            return None
        return _scalar_value(node.value, node.style in ("'", '"'))
    if isinstance(node, yaml.SequenceNode) and node.value:
        items = []
        for item in node.value:
            if not isinstance(item, yaml.ScalarNode):
                return None
            items.append(_scalar_value(item.value, item.style in ("'", '"')))
        if len({type(item) for item in items}) != 1:
            return None  # rcl: "Sequence should be of same type"
        return items
    return None


def command_line_overrides(argv: Sequence[str], node_fqn: str) -> dict[str, tuple[str, Any]]:
    """``{name: (text, value)}`` of the ``-p``/``--param`` overrides that apply to the node
    ``node_fqn`` and that nothing later on the command line sets again: rcl applies the
    ``--params-file`` and ``-p`` arguments in their order, so a later one wins. A
    ``node_name:name:=value`` override applies where a params-file section of that name would.
    ``value`` is :func:`override_value`'s (None: not modelled)."""
    last: dict[str, tuple[str, Any] | None] = {}  # None: a params file set it last
    for flag, argument in ros_arguments(argv):
        if flag == "--params-file":
            try:
                document = read_params_document(argument)
            except ConfigError:
                continue  # rcl refused the file already, or check_params_files will
            for section, body in document.items():
                if (section_applies(str(section), node_fqn) and isinstance(body, Mapping)
                        and isinstance(body.get("ros__parameters"), Mapping)):
                    last.update(dict.fromkeys(flatten(body["ros__parameters"])))
        elif flag in ("-p", "--param"):
            rule, separator, text = argument.partition(":=")
            if not separator:
                continue
            prefix, colon, name = rule.rpartition(":")
            if colon and not section_applies(prefix, node_fqn):
                continue
            last[name] = (text, override_value(text))
    return {name: entry for name, entry in last.items() if entry is not None}


def _same_value(a: Any, b: Any) -> bool:
    """Equal values of the same type (``True`` is not ``1``, NaN is NaN), lists item-wise."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b, strict=True))
    if type(a) is not type(b):
        return False
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


def dropped_overrides(argv: Sequence[str], node_fqn: str,
                      parameters: Mapping[str, Any]) -> dict[str, Any]:
    """``{name: value}`` of the command-line overrides of ``argv`` that should have set the
    node's parameter but did not (``parameters``: what the node got, by dotted name, rclpy's
    own left out, as they are here). rcl drops an override silently when an earlier params
    file gave the key another type."""
    return {name: value for name, (_, value) in command_line_overrides(argv, node_fqn).items()
            if value is not None and name not in ROS_OWNED_PARAMETERS
            and not _same_value(parameters.get(name), value)}


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
READ_ONLY_NOTE = "read once at start-up into the node's typed config; read-only at run time"
RUNTIME_NOTE = ("settable at run time (ros2 param set): validated like the params file, in "
                "force from the next step; a refused value names the key and the reason")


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


def parameter_descriptor(cls: type, field: str, annotation: Any,
                         read_only: bool = True) -> ParameterDescriptor:
    """The descriptor of config field ``cls.field``: its source comment as the description,
    the range declared with the field (``bounded``), read-only (nothing re-reads a parameter
    after start-up, so a change at run time could not take effect: ROS refuses it instead)
    unless ``read_only`` is false (a field the node re-reads, validating the change itself).
    Types stay dynamic: the typed config is where a value's type is checked (an integer for a
    float field is fine there)."""
    bounds = field_bounds(cls, field)
    parts = [field_comments(cls).get(field, "") or f"{cls.__name__}.{field}"]
    if bounds is not None:
        parts.append(f"must be {bounds.describe()}")
    if get_origin(annotation) is Literal:
        parts.append(f"one of {list(get_args(annotation))}")
    parts.append(READ_ONLY_NOTE if read_only else RUNTIME_NOTE)
    descriptor = ParameterDescriptor(description="; ".join(parts), read_only=read_only,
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


def declare_config_parameters(node: Node, config: Any,
                              runtime_settable: Sequence[str] = ()) -> None:
    """Declare every field of ``config`` on ``node`` with its descriptor, so ``ros2 param
    list/describe`` show what the node runs with; those the params file or ``-p`` set are
    declared already (with their values) and get the descriptor. A field ROS cannot hold
    (None, an empty list) stays undeclared: its default applies and nothing can set it."""
    new: list[tuple[str, Any, ParameterDescriptor]] = []
    for cls, field, name, annotation, value in _config_fields(config):
        descriptor = parameter_descriptor(
            cls, field, annotation,
            read_only=not any(name.startswith(prefix) for prefix in runtime_settable))
        if node.has_parameter(name):
            node.set_descriptor(name, descriptor)
            continue
        value = list(value) if isinstance(value, tuple) else value
        if value is None or value == []:
            continue
        new.append((name, value, descriptor))
    # In one call: one /parameter_events message, not one per parameter. Overrides ignored:
    # every override was declared at construction, but for one rcl dropped, undeclared by
    # collect_parameters, whose stored override is the value rcl kept, not the config's.
    node.declare_parameters("", new, ignore_override=True)


def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` arguments inside the ``--ros-args`` parts of ``argv``."""
    return [value for flag, value in ros_arguments(argv) if flag == "--params-file"]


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
    register_command_line(get_default_context(), argv)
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
