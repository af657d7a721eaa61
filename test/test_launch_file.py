"""launch/merge.launch.py names only console scripts that exist and params files that exist.

There is no `launch` package here, so the file is read with `ast`, not executed.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "merge.launch.py"


def _console_scripts() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "CONSOLE_SCRIPTS" for t in node.targets):
            entries = ast.literal_eval(node.value)
            return {entry.split("=")[0].strip() for entry in entries}
    raise AssertionError("setup.py has no CONSOLE_SCRIPTS list")


def _node_calls(tree: ast.AST) -> list[ast.Call]:
    """The launch file's ``node(executable, parameters, ...)`` calls, one per node."""
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and isinstance(n.func, ast.Name) and n.func.id == "node"]


def _executable(call: ast.Call) -> str:
    return ast.literal_eval(call.args[0])


def _parameters(call: ast.Call) -> ast.List:
    return call.args[1]


def _keyword(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def _helper() -> ast.FunctionDef:
    return next(n for n in ast.walk(ast.parse(LAUNCH.read_text()))
                if isinstance(n, ast.FunctionDef) and n.name == "node")


def test_launch_file_executables_and_params_exist() -> None:
    tree = ast.parse(LAUNCH.read_text())
    calls = _node_calls(tree)
    executables = {_executable(c) for c in calls}
    assert executables == {"sim_node", "planner_node", "predictor_node", "bag_recorder",
                           "predictor_probe", "lifecycle_manager"}
    assert executables <= _console_scripts()
    # Every string literal that names a params file (directly or through params_file(...)).
    names = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
             and isinstance(n.value, str) and n.value.endswith((".yaml", ".xml"))}
    assert {"sim.yaml", "planner.yaml", "predictor.yaml", "bag_recorder.yaml"} <= names
    for name in names:
        assert (ROOT / "params" / name).is_file(), f"params/{name} is missing"
    for call in calls:  # each node gets its params file
        params = _parameters(call)
        assert isinstance(params, ast.List) and params.elts, ast.unparse(call)


def test_launch_params_files_apply_under_a_namespace_and_another_node_name() -> None:
    from iann_mppi_ros.core.config import read_ros_params

    tree = ast.parse(LAUNCH.read_text())
    for call in _node_calls(tree):
        first = _parameters(call).elts[0]
        if isinstance(first, ast.Dict):  # no params file of its own (predictor_probe)
            continue
        name = _executable(call)
        file = next(n.value for n in ast.walk(_parameters(call))
                    if isinstance(n, ast.Constant) and str(n.value).endswith(".yaml"))
        own = read_ros_params(ROOT / "params" / file, name)
        assert own, f"{file} sets nothing for {name}"
        assert read_ros_params(ROOT / "params" / file, "renamed", "/car1/front") == own


def test_launch_arguments_namespace_sim_time_params_dir_and_shutdown() -> None:
    text = LAUNCH.read_text()
    tree = ast.parse(text)
    declared = {ast.literal_eval(n.args[0]) for n in ast.walk(tree) if isinstance(n, ast.Call)
                and isinstance(n.func, ast.Name) and n.func.id == "DeclareLaunchArgument"}
    assert declared == {"record", "bag", "namespace", "use_sim_time", "params_dir",
                        "clock_topic"}
    # Every node is made by the helper, which gives it the namespace and use_sim_time.
    helper = _helper()
    inner = next(n for n in ast.walk(helper) if isinstance(n, ast.Call)
                 and isinstance(n.func, ast.Name) and n.func.id == "Node")
    assert ast.unparse(_keyword(inner, "namespace")) == "namespace"
    assert "sim_time" in ast.unparse(_keyword(inner, "parameters"))
    assert 'LaunchConfiguration("use_sim_time")' in text
    # ... and the clock_topic remap of /clock (several stacks: one /clock source).
    assert ast.unparse(_keyword(inner, "remappings")) == \
        "[('/clock', LaunchConfiguration('clock_topic'))]"
    # The grace period between SIGINT and SIGTERM is stated, at least launch's default 5 s.
    assert ast.unparse(_keyword(inner, "sigterm_timeout")) == "SIGTERM_TIMEOUT_S"
    stated = next(n.value for n in ast.walk(tree) if isinstance(n, ast.Assign)
                  and any(getattr(t, "id", "") == "SIGTERM_TIMEOUT_S" for t in n.targets))
    assert float(ast.literal_eval(stated)) >= 5.0
    # Every params file comes from params_dir.
    assert 'PathJoinSubstitution([LaunchConfiguration("params_dir"), name])' in text
    # The episode's end (sim_node's exit) ends the launch.
    sim = next(c for c in _node_calls(tree) if _executable(c) == "sim_node")
    on_exit = _keyword(sim, "on_exit")
    assert on_exit is not None and "Shutdown(" in ast.unparse(on_exit)


def _handler_names(tree: ast.AST, name: str) -> set[str]:
    handler = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)
                   and n.name == name)
    return {n.id for n in ast.walk(handler) if isinstance(n, ast.Name)}


def test_sim_node_starts_only_after_the_managed_nodes_are_active_and_the_probe_exits() -> None:
    """Step 0 must not meet a cold predictor: sim_node is not in the launch description itself,
    only in the handler of predictor_probe's exit, the probe only in the handler of the
    lifecycle manager's exit, and the probe asks at the planner's size. The managed nodes start
    with autostart off, for the manager to configure and activate, predictor first."""
    text = LAUNCH.read_text()
    tree = ast.parse(text)
    calls = {_executable(c): c for c in _node_calls(tree)}
    description = next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                       and isinstance(n.func, ast.Name) and n.func.id == "LaunchDescription")
    listed = {n.id for n in description.args[0].elts if isinstance(n, ast.Name)}
    assert "manager" in listed and "probe" not in listed and "sim" not in listed
    assert "probe" in _handler_names(tree, "after_manager")
    assert "sim" in _handler_names(tree, "after_probe")
    assert "OnProcessExit(target_action=manager, on_exit=after_manager)" in text
    assert "OnProcessExit(target_action=probe, on_exit=after_probe)" in text
    manager = ast.literal_eval(_parameters(calls["lifecycle_manager"]).elts[0])
    assert manager == {"node_names": ["predictor_node", "planner_node"]}
    predictor = _parameters(calls["predictor_node"]).elts[1]
    assert [ast.literal_eval(k) for k in predictor.keys] == ["autostart", "planner_params"]
    assert ast.literal_eval(predictor.values[0]) is False
    # What the predictor shares with the planner comes from the planner's file.
    assert "planner.yaml" in ast.unparse(predictor.values[1])
    assert ast.literal_eval(_parameters(calls["planner_node"]).elts[1])["node.autostart"] is False
    probe_params = _parameters(calls["predictor_probe"]).elts[0]
    assert ast.literal_eval(probe_params.keys[0]) == "planner_params"
    assert "planner.yaml" in ast.unparse(probe_params.values[0])
