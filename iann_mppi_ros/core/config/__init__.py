"""Typed configuration: nested frozen dataclasses built from ROS 2 parameter YAML, ROS-free.

One typed builder (:func:`build_config`), one params-file reader (:func:`read_ros_params`), one
override convention (dotted keys, :mod:`.overrides`) and one loader over them
(:func:`load_config`) serve the library, the headless tools (which read ``params/*.yaml``
directly) and the nodes (which get the same values from rclpy as dotted parameter names:
``ros/params.py``). A field's range is declared with the field (:func:`bounded`), so the check
and the ROS parameter descriptor come from one statement. Every error is a
:class:`ConfigError` carrying the offending key.
"""

from iann_mppi_ros.core.config.builder import build_config, config_to_dict
from iann_mppi_ros.core.config.errors import ConfigError, ParamsFileError
from iann_mppi_ros.core.config.fields import (
    Bounds,
    bounded,
    check,
    check_fields,
    field_bounds,
    field_comments,
)
from iann_mppi_ros.core.config.overrides import (
    apply_overrides,
    dotted_overrides,
    load_config,
    parse_assignments,
)
from iann_mppi_ros.core.config.params_file import (
    flatten,
    read_params_document,
    read_ros_params,
    section_applies,
    unflatten,
)

__all__ = [
    "Bounds", "ConfigError", "ParamsFileError", "apply_overrides", "bounded", "build_config",
    "check", "check_fields", "config_to_dict", "dotted_overrides", "field_bounds",
    "field_comments", "flatten", "load_config", "parse_assignments", "read_params_document",
    "read_ros_params", "section_applies", "unflatten",
]
