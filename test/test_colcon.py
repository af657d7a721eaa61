"""The repository cloned into a ROS workspace builds and tests with colcon (issue 14).

One workspace per test session, in a temporary directory: the checkout's files (what a clone
has: tracked and not-ignored files) copied to ``ws/src/iann_mppi_ros``, then the README's
build command, run with colcon from requirements.txt against this venv's ROS 2 wheels, the
way the README's "In this venv" section sets it up (``AMENT_PREFIX_PATH`` = the venv). The
build is real (cmake, rosidl, compiler: about a minute here); the ``colcon test`` run checks
that colcon finds and runs the pytest suite, on two of its modules to keep the time bounded
(the whole suite is what ``make test`` runs anyway).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PREFIX = Path(sys.prefix)  # in the venv: where the ROS 2 wheels and colcon are
# The README's command (section "colcon"), from the workspace root.
BUILD_COMMAND = ["colcon", "build", "--base-paths", "src", "src/iann_mppi_ros/msg_defs"]
TEST_MODULES = ["test/test_interfaces.py", "test/test_sim_config.py"]


def _clone_files() -> list[str]:
    """The files a clone of this checkout would have (committed or not, never ignored)."""
    out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT,
                         capture_output=True, check=True).stdout
    return [f for f in out.decode().split("\0") if f and (ROOT / f).is_file()]


def _env(ws: Path) -> dict[str, str]:
    """In a venv: the venv activated as the underlay and nothing of this process's ROS
    environment (the README's "In this venv"). In a ROS install (``colcon test`` there): the
    sourced environment as it is."""
    env = dict(os.environ)
    if sys.prefix != sys.base_prefix:
        env = {k: v for k, v in env.items()
               if not k.startswith(("AMENT_", "COLCON_", "CMAKE_PREFIX_PATH", "PYTHONPATH"))}
        env["VIRTUAL_ENV"] = str(PREFIX)
        env["PATH"] = f"{PREFIX / 'bin'}{os.pathsep}{env.get('PATH', '')}"
        env["AMENT_PREFIX_PATH"] = str(PREFIX)
    env["ROS_LOG_DIR"] = str(ws / "ros_log")
    return env


def _run(command: list[str] | str, ws: Path, timeout: float, **kw) -> subprocess.CompletedProcess:
    result = subprocess.run(command, cwd=ws, env=_env(ws), capture_output=True, text=True,
                            timeout=timeout, **kw)
    assert result.returncode == 0, (
        f"{command} exited {result.returncode}\n--- stdout\n{result.stdout[-4000:]}\n"
        f"--- stderr\n{result.stderr[-4000:]}")
    return result


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.fail("test_colcon needs the git checkout (it builds what a clone contains)")
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / "iann_mppi_ros"
    for name in _clone_files():
        target = src / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    _run(BUILD_COMMAND, ws, timeout=900)
    return ws


def _in_workspace(ws: Path, script: str, timeout: float) -> subprocess.CompletedProcess:
    """``script`` in bash after ``source install/setup.bash``."""
    return _run(["bash", "-c", f"set -e; source install/setup.bash; {script}"], ws, timeout)


def test_both_packages_build_with_the_install_layout(workspace: Path) -> None:
    install = workspace / "install"
    index = "share/ament_index/resource_index/packages"
    for package in ("iann_mppi_ros", "iann_mppi_msgs"):
        assert (install / package / index / package).is_file(), package
    lib = install / "iann_mppi_ros" / "lib" / "iann_mppi_ros"
    for exe in ("sim_node", "planner_node", "predictor_node", "predictor_probe",
                "lifecycle_manager", "bag_recorder", "bag_replay", "iann-mppi"):
        assert os.access(lib / exe, os.X_OK), f"{exe} not installed in {lib}"
    share = install / "iann_mppi_ros" / "share" / "iann_mppi_ros"
    assert {p.name for p in (share / "params").iterdir()} >= {
        "sim.yaml", "planner.yaml", "predictor.yaml", "bag_recorder.yaml", "bag_replay.yaml",
        "fastdds_shm.xml"}
    assert (share / "launch" / "merge.launch.py").is_file()
    assert (share / "rviz" / "iann_mppi.rviz").is_file()
    assert (install / "iann_mppi_msgs" / "lib" / "libiann_mppi_msgs__rosidl_generator_py.so"
            ).is_file()


def test_installed_packages_are_the_ones_imported(workspace: Path) -> None:
    out = _in_workspace(workspace, "python -c 'import iann_mppi_msgs.msg, iann_mppi_ros, sim_node;"
                        "[print(m.__file__) for m in (iann_mppi_msgs.msg, iann_mppi_ros, "
                        "sim_node)]'", timeout=120).stdout.split()
    assert len(out) == 3
    for path in out:
        assert Path(path).resolve().is_relative_to((workspace / "install").resolve()), path


def test_installed_nodes_run_an_episode(workspace: Path) -> None:
    """sim_node and planner_node from the install space, lockstep, three steps: every step is
    answered by the planner (no simulator fallback) and both exit 0."""
    lib = "install/iann_mppi_ros/lib/iann_mppi_ros"
    script = f"""
export ROS_DOMAIN_ID={150 + os.getpid() % 50}
{lib}/planner_node --ros-args -p predictor.model:=cv -p planner.device:=cpu \\
    -p planner.sampling.num_samples:=64 -p planner.sampling.samples_per_spline:=8 &
planner=$!
{lib}/sim_node --ros-args -p scenario.episode.time_limit:=0.9 -p wait_for_peers_s:=60.0 \\
    -p lockstep_timeout_s:=60.0 > sim.log 2>&1 || {{ kill $planner; cat sim.log; exit 1; }}
kill -INT $planner; wait $planner
cat sim.log
"""
    log = _in_workspace(workspace, script, timeout=240)
    text = log.stdout + log.stderr
    assert "episode 0 ended:" in text, text
    assert '"steps": 3' in text and '"fallback_steps": 0' in text, text


def test_colcon_test_runs_the_pytest_suite(workspace: Path) -> None:
    _in_workspace(workspace, "colcon test --packages-select iann_mppi_ros --pytest-args "
                  + " ".join(TEST_MODULES), timeout=600)
    report = ET.parse(workspace / "build" / "iann_mppi_ros" / "pytest.xml").getroot()
    suite = report if report.tag == "testsuite" else report.find("testsuite")
    assert suite is not None
    counts = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
    collected = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                                *TEST_MODULES], cwd=ROOT, capture_output=True, text=True)
    expected = sum("::" in line for line in collected.stdout.splitlines())
    assert expected > 5, collected.stdout
    assert counts == {"tests": expected, "failures": 0, "errors": 0, "skipped": 0}, counts
    result = _in_workspace(workspace, "colcon test-result --all", timeout=120)
    assert "0 errors, 0 failures" in result.stdout, result.stdout


def test_the_ament_index_finds_the_package_and_every_file_its_launch_file_names(
        workspace: Path) -> None:
    """What ``ros2 launch iann_mppi_ros merge.launch.py`` needs: the share directory through the
    ament index (only a package colcon built as ``ros.ament_python`` is registered there), and
    each params file and executable the launch file names, installed."""
    script = ROOT / "test" / "launch_file_names.py"
    found = json.loads(_in_workspace(workspace, f"python {script}", timeout=120).stdout)
    share = workspace / "install" / "iann_mppi_ros" / "share" / "iann_mppi_ros"
    assert Path(found["share"]).resolve() == share.resolve()
    if found["real_launch"]:
        return  # a real install: the launch package itself is what the user runs
    assert found["packages"] == ["iann_mppi_ros"]
    names = {Path(f).name for f in found["files"]}
    assert names == {"sim.yaml", "planner.yaml", "predictor.yaml", "bag_recorder.yaml",
                     "fastdds_shm.xml"}, names
    for file in found["files"]:
        assert Path(file).is_file(), f"the launch file names {file}, which is not installed"
    assert {Path(e).name for e in found["executables"]} == {
        "sim_node", "planner_node", "predictor_node", "bag_recorder", "predictor_probe",
        "lifecycle_manager"}
    for exe in found["executables"]:
        assert os.access(exe, os.X_OK), f"the launch file starts {exe}, which is not installed"
