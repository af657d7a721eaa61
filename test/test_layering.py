"""The layers import one way only (README, "Architecture"): the core knows no ROS, no predictor
and no simulator; the predictors and the simulator's world know only the core; the ROS layer
knows no node or tool; nothing but the tools imports a tool. Every import counts, including
those inside functions."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROS = {"rclpy", "iann_mppi_msgs", "std_msgs", "geometry_msgs", "nav_msgs", "visualization_msgs",
       "diagnostic_msgs", "rosgraph_msgs", "tf2_msgs", "ackermann_msgs", "builtin_interfaces",
       "rcl_interfaces", "launch", "launch_ros", "ament_index_python", "lifecycle_msgs", "tf2_ros",
       "autoware_perception_msgs", "autoware_control_msgs", "autoware_planning_msgs",
       "unique_identifier_msgs"}
# Layer -> the layers of this repository it may import (ROS: the ROS Python packages).
ALLOWED = {
    "core": {"core"},
    "predictors": {"core", "predictors"},
    "planning": {"core", "predictors"},
    "node_config": {"core", "predictors", "planning", "node_config"},  # the nodes' configs
    "closed_loop": {"core", "sim_world"},  # the headless episode loop, beside planning
    "output_path": set(),
    "package": set(),  # iann_mppi_ros/__init__.py
    "sim_world": {"core", "sim_world"},
    "bag": {"bag", "core", "output_path", "ROS"},
    "ros": {"ros", "core", "ROS"},
    "sim_ros": {"core", "ros", "sim_world", "sim_ros", "ROS"},
    "nodes": {"core", "predictors", "planning", "node_config", "output_path", "bag", "ros",
              "nodes", "ROS"},
    "tools": {"core", "predictors", "planning", "node_config", "closed_loop", "output_path",
              "bag", "ros", "nodes", "tools",
              "sim_world", "sim_ros", "ROS"},
}
SIM_ROS = {"node.py", "messages.py"}  # sim_node's ROS wrapper; the rest is its world


def layer_of_file(path: Path) -> str:
    rel = path.relative_to(ROOT)
    if rel.parts[0] == "sim_node":
        return "sim_ros" if rel.name in SIM_ROS else "sim_world"
    if len(rel.parts) == 2:  # iann_mppi_ros/<module>.py
        return rel.stem if rel.stem != "__init__" else "package"
    return rel.parts[1]


def layer_of_import(name: str) -> str | None:
    parts = name.split(".")
    if parts[0] in ROS:
        return "ROS"
    if parts[0] == "sim_node":
        return "sim_ros" if len(parts) > 1 and f"{parts[1]}.py" in SIM_ROS else "sim_world"
    if parts[0] == "iann_mppi_ros" and len(parts) > 1:
        return parts[1]
    return None  # stdlib or a third-party library


def imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
            if node.module == "iann_mppi_ros":  # from iann_mppi_ros import planning
                names += [f"iann_mppi_ros.{alias.name}" for alias in node.names]
    return names


def violations(path: Path) -> list[str]:
    own = layer_of_file(path)
    return [f"{path.relative_to(ROOT)} ({own}) imports {name}"
            for name in imports(path)
            if (layer := layer_of_import(name)) is not None and layer not in ALLOWED[own]]


FILES = sorted([*(ROOT / "iann_mppi_ros").rglob("*.py"), *(ROOT / "sim_node").rglob("*.py")])


def test_every_file_belongs_to_a_layer() -> None:
    assert {layer_of_file(f) for f in FILES} <= set(ALLOWED)


def test_imports_run_one_way_only() -> None:
    found = [v for f in FILES for v in violations(f)]
    assert not found, "\n".join(found)


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(files: list[Path]) -> dict[str, set[str]]:
    """Module -> the repository modules it imports (an import of a name inside a module counts
    for that module; a package's own submodules are not a dependency of it)."""
    known = {module_name(f): f for f in files}

    def owner(name: str) -> str | None:
        while name and name not in known:
            name = name.rpartition(".")[0]
        return name or None

    def imported(path: Path) -> list[str]:  # ``from package import module`` names the module
        names = imports(path)
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names += [f"{node.module}.{alias.name}" for alias in node.names
                          if f"{node.module}.{alias.name}" in known]
        return names

    graph = {}
    for name, path in known.items():
        deps = {owner(n) for n in imported(path)} - {None, name}
        graph[name] = {d for d in deps if d is not None and not d.startswith(name + ".")}
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    cycles.append(sorted(component))
    return cycles


def test_no_import_cycle() -> None:
    """No two modules import each other, directly or around a circle (imports inside
    functions count: they hide a cycle, they do not break it)."""
    cycles = import_cycles(import_graph(FILES))
    assert not cycles, cycles


def test_the_cycle_check_can_fail() -> None:
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_the_rule_can_fail(tmp_path: Path) -> None:
    core = ROOT / "iann_mppi_ros" / "core" / "planner.py"
    assert layer_of_file(core) == "core"
    assert layer_of_import("rclpy.node") == "ROS"
    assert layer_of_import("iann_mppi_ros.predictors.student") == "predictors"
    assert layer_of_import("sim_node.world") == "sim_world"
    assert "ROS" not in ALLOWED["core"] and "predictors" not in ALLOWED["core"]


@pytest.mark.parametrize("modules", [
    ["iann_mppi_ros.core." + p.stem for p in sorted((ROOT / "iann_mppi_ros" / "core").glob("*.py"))
     if p.stem != "__init__"]
    + ["iann_mppi_ros.core.config", "iann_mppi_ros.planning", "iann_mppi_ros.predictors",
       "sim_node.world", "sim_node.behaviors", "sim_node.metrics", "sim_node.config",
       "iann_mppi_ros.bag.config"]
    + ["iann_mppi_ros.node_config." + p.stem
       for p in sorted((ROOT / "iann_mppi_ros" / "node_config").glob("*.py"))],
], ids=["core, predictors, planning, node configs, simulator world"])
def test_the_ros_free_layers_import_without_rclpy(modules: list[str]) -> None:
    """Transitively too: importing them (in a fresh interpreter) loads no ROS package."""
    code = (f"import importlib, sys\nfor m in {modules!r}: importlib.import_module(m)\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {sorted(ROS)!r}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]", out.stdout
