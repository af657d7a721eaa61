"""Print, as JSON, every file and executable ``launch/merge.launch.py`` names once installed.

Run in a sourced workspace (``source install/setup.bash``): the package's share directory comes
from the real ament index, exactly as ``ros2 launch iann_mppi_ros merge.launch.py`` finds it,
and the installed launch file is executed. The ``launch`` and ``launch_ros`` packages have no
PyPI wheels, so where they are not importable the file runs against recording stand-ins: each
of their classes records its arguments, and the launch arguments' defaults then resolve the
substitutions (``LaunchConfiguration``, ``PathJoinSubstitution``) into paths.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import types

from ament_index_python.packages import get_package_prefix, get_package_share_directory

PACKAGE = "iann_mppi_ros"


class Recorded:
    """One launch entity or substitution: its class name and arguments."""

    kind = "?"

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


def _module(name: str) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__path__ = []  # a package, so submodules import

    def getattr_(attr: str) -> type:
        if attr.startswith("__"):
            raise AttributeError(attr)
        return type(attr, (Recorded,), {"kind": attr})
    module.__getattr__ = getattr_
    return module


def _install_stand_ins() -> None:
    for name in ("launch", "launch.actions", "launch.conditions", "launch.event_handlers",
                 "launch.events", "launch.substitutions", "launch_ros", "launch_ros.actions",
                 "launch_ros.parameter_descriptions"):
        sys.modules[name] = _module(name)


def _walk(value, out: list[Recorded]) -> None:
    if isinstance(value, Recorded):
        out.append(value)
        for item in (*value.args, *value.kwargs.values()):
            _walk(item, out)
    elif isinstance(value, list | tuple):
        for item in value:
            _walk(item, out)
    elif isinstance(value, dict):
        for item in value.values():
            _walk(item, out)


def main() -> None:
    share = get_package_share_directory(PACKAGE)
    lib = os.path.join(get_package_prefix(PACKAGE), "lib", PACKAGE)
    if importlib.util.find_spec("launch") is None:
        _install_stand_ins()
    else:  # a real install: its launch package is what the user runs; check it loads
        print(json.dumps({"real_launch": True, "share": share}))
        return
    spec = importlib.util.spec_from_file_location("merge_launch",
                                                  os.path.join(share, "launch", "merge.launch.py"))
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    entities: list[Recorded] = []
    _walk(launch_file.generate_launch_description(), entities)
    # What an event handler launches (the probe once the lifecycle manager exited 0, sim_node
    # once the probe did) is in its callback.
    for handler in [e for e in entities if e.kind == "OnProcessExit"]:
        on_exit = handler.kwargs["on_exit"]
        if callable(on_exit):
            _walk(on_exit(types.SimpleNamespace(returncode=0), None), entities)
    defaults = {e.args[0]: e.kwargs["default_value"] for e in entities
                if e.kind == "DeclareLaunchArgument"}

    def resolve(value):
        if isinstance(value, Recorded) and value.kind == "LaunchConfiguration":
            return defaults[value.args[0]]
        if isinstance(value, Recorded) and value.kind == "PathJoinSubstitution":
            return os.path.join(*(resolve(part) for part in value.args[0]))
        return value
    files = sorted({resolve(e) for e in entities if e.kind == "PathJoinSubstitution"})
    nodes = [e for e in entities if e.kind == "Node"]
    print(json.dumps({
        "real_launch": False, "share": share, "files": files,
        "executables": sorted(os.path.join(lib, n.kwargs["executable"]) for n in nodes),
        "packages": sorted({n.kwargs["package"] for n in nodes}),
    }))


if __name__ == "__main__":
    main()
