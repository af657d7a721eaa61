"""PyYAML set up to write yaml-cpp's block layout (what rosbag2 writes with YAML::Dump).

PyYAML's defaults give an equivalent document, not the same text. yaml-cpp indents a sequence
under its key ("key:\\n  - item"), writes ``~`` for null, double-quotes a string that cannot be
plain (``""``, ``"true"``), never folds long lines and ends without a newline. Matching it keeps
our metadata.yaml byte-compatible in layout with ``ros2 bag record``'s (test_bag_format checks
the shipped sample bag byte for byte), which makes diffs against real bags readable.
"""

from __future__ import annotations

import math
from typing import Any

import yaml


class _YamlCppDumper(yaml.SafeDumper):
    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        # PyYAML writes a mapping's sequence "indentless" (the "-" under the key's column).
        super().increase_indent(flow, False)

    def choose_scalar_style(self) -> str:
        # Where PyYAML would single-quote, yaml-cpp double-quotes.
        style = super().choose_scalar_style()
        return '"' if style == "'" else style


def _represent_none(dumper: yaml.SafeDumper, _: None) -> yaml.ScalarNode:
    return dumper.represent_scalar("tag:yaml.org,2002:null", "~")


_YamlCppDumper.add_representer(type(None), _represent_none)
# Tuples as plain sequences (SafeDumper refuses them).
_YamlCppDumper.add_representer(tuple, yaml.SafeDumper.represent_list)


def dump_yaml(value: Any) -> str:
    """``value`` (nested dicts/lists/scalars) as block YAML, without a trailing newline."""
    text = yaml.dump(value, Dumper=_YamlCppDumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=math.inf)
    # A lone scalar ends with the document-end marker ("...\n"); yaml-cpp writes neither.
    return text.removesuffix("\n...\n").removesuffix("\n")
