"""Start the node stack as separate processes and stop it cleanly (the demo, the end-to-end
test and the latency benchmark share this; ``launch/merge.launch.py`` is the ROS-install twin).

Each node runs its console script from the virtual environment's ``bin`` (the interpreter's
directory), ``--ros-args --params-file params/<node>.yaml --params-file <overrides>``: the
shipped file first, then a small file of this run's overrides (rcl applies them in order), in
one ``ROS_DOMAIN_ID`` of its own so concurrent runs never see each other. Output goes to one log
file per node. Stopping: SIGINT (what ``ros2 launch`` sends), then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from iann_mppi_ros.core.config import unflatten
from iann_mppi_ros.tools.paths import default_params

# Fast DDS: 7400 + 250 * domain must stay below 65535 (ids 0..232); 0 is everyone's default.
MAX_DOMAIN_ID = 232
_DOMAIN_RANGE = (1, 200)


def fastdds_profile() -> Path | None:
    """The stack's Fast DDS profile (``params/fastdds_shm.xml``: large shared-memory segment)."""
    try:
        return default_params("fastdds_shm.xml")
    except FileNotFoundError:
        return None


def bin_dir() -> Path:
    """Where the package's console scripts are: next to the running interpreter."""
    return Path(sys.executable).parent


def executable(name: str) -> Path | None:
    candidate = bin_dir() / name
    if candidate.exists():
        return candidate
    found = shutil.which(name)
    return Path(found) if found else None


def unique_domain_id(avoid: set[int] | None = None) -> int:
    """A domain id from the pid and chance, away from the caller's own one."""
    avoid = set(avoid or ())
    if os.environ.get("ROS_DOMAIN_ID", "").isdigit():
        avoid.add(int(os.environ["ROS_DOMAIN_ID"]))
    rng = random.Random(os.getpid() ^ time.time_ns())
    low, high = _DOMAIN_RANGE
    while True:
        domain = rng.randint(low, high)
        if domain not in avoid:
            return domain


@dataclass
class NodeProcess:
    name: str
    command: list[str]
    process: subprocess.Popen
    log_path: Path

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass
class Stack:
    """Processes of one run, sharing ``domain_id`` and the log folder ``log_dir``."""

    log_dir: Path
    domain_id: int = field(default_factory=unique_domain_id)
    fastdds_profile: Path | None = None
    processes: list[NodeProcess] = field(default_factory=list)

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(self.domain_id)
        env["ROS_LOG_DIR"] = str(self.log_dir / "ros_log")
        env["PYTHONUNBUFFERED"] = "1"
        if self.fastdds_profile is not None:
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(self.fastdds_profile)
            # The same large-answer tuning where the stack runs on Cyclone DDS (a real ROS
            # install: the venv has no rmw_cyclonedds_cpp); a URI the caller set wins.
            cyclone = self.fastdds_profile.with_name("cyclonedds.xml")
            if (env.get("RMW_IMPLEMENTATION") == "rmw_cyclonedds_cpp"
                    and "CYCLONEDDS_URI" not in env and cyclone.is_file()):
                env["CYCLONEDDS_URI"] = cyclone.resolve().as_uri()
        return env

    def start(self, script: str, node_name: str, overrides: Mapping[str, Any] | None = None,
              params_file: Path | str | None = None, extra_args: list[str] | None = None,
              remaps: Mapping[str, str] | None = None, namespace: str | None = None,
              label: str | None = None) -> NodeProcess:
        """Start console script ``script`` (node ``node_name``) with ``params_file`` (e.g.
        :func:`shipped_params`) and then ``overrides`` (dotted keys) on top, and the name
        ``remaps`` (``-r old:=new``), in ``namespace`` (``/car1``; None: the root). ``label``
        names its log and overrides files (default ``script``; several stacks need their own,
        e.g. ``car1.sim_node``)."""
        path = executable(script)
        if path is None:
            raise FileNotFoundError(f"console script '{script}' not found in {bin_dir()}")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        label = label or script
        command = [str(path), *(extra_args or []), "--ros-args"]
        if namespace:
            command += ["-r", f"__ns:={namespace}"]
        for old, new in (remaps or {}).items():
            command += ["-r", f"{old}:={new}"]
        if params_file is not None:
            command += ["--params-file", str(params_file)]
        if overrides:
            override_file = self.log_dir / f"{label}.overrides.yaml"
            # '/**/<name>': the node under any namespace (the root one included).
            override_file.write_text(yaml.safe_dump(
                {f"/**/{node_name}": {"ros__parameters": unflatten(overrides)}},
                sort_keys=False))
            command += ["--params-file", str(override_file)]
        log_path = self.log_dir / f"{label}.log"
        log = log_path.open("w")
        # Own session: a Ctrl-C in the terminal reaches only us, and we stop the nodes in order.
        # SIGINT back to its default: a shell's background job inherits it ignored, and then
        # the node would never see our SIGINT.
        process = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, env=self.env(), start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        log.close()
        node = NodeProcess(label, command, process, log_path)
        self.processes.append(node)
        return node

    def failed(self) -> list[NodeProcess]:
        """Processes that exited with an error."""
        return [p for p in self.processes if p.returncode not in (None, 0)]

    def stop(self, node: NodeProcess, grace_s: float = 10.0, interrupted: bool = False) -> int:
        """SIGINT, then SIGTERM after ``grace_s``, then SIGKILL; returns the exit code.
        ``interrupted``: SIGINT was sent already."""
        steps = [(signal.SIGINT, grace_s), (signal.SIGTERM, grace_s / 2), (signal.SIGKILL, 5.0)]
        if interrupted:
            steps[0] = (None, grace_s)
        for sig, wait_s in steps:
            if node.process.poll() is not None:
                break
            if sig is not None:
                try:
                    node.process.send_signal(sig)
                except ProcessLookupError:
                    break
            try:
                node.process.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        return node.process.wait()

    def stop_all(self, grace_s: float = 10.0) -> dict[str, int]:
        """Stop every process (SIGINT to all at once first, so they wind down together)."""
        for node in self.processes:
            if node.process.poll() is None:
                node.process.send_signal(signal.SIGINT)
        return {node.name: self.stop(node, grace_s, interrupted=True) for node in self.processes}


def shipped_params(script: str) -> Path:
    """``params/<name>.yaml`` for a node's console script (``planner_node`` -> planner.yaml)."""
    name = {"sim_node": "sim", "planner_node": "planner", "predictor_node": "predictor"}.get(
        script, script)
    return default_params(f"{name}.yaml")


# What a planner_node publishes on every step; a recorder must have subscribed to these before
# the simulator's step 0, or a short lockstep episode can end before the recorder's periodic
# discovery sees the planner (the simulator only waits for traffic_state's subscribers).
PLANNER_OUTPUTS = ("control_command", "planned_path", "planner_diagnostics")
RECORDER_NODE = "bag_recorder"  # the recorder's node name, as the tools start it


def namespaced(namespace: str, name: str) -> str:
    """The absolute name of topic ``name`` in ``namespace`` (``""`` or ``/``: the root;
    ``/car1`` or ``/car1/``)."""
    return f"{namespace.rstrip('/')}/{name}"


def planner_outputs_ready(node: Any, namespace: str = "", recorded: bool = False) -> bool:
    """Whether ``node``'s graph shows the planner in ``namespace`` publishing each of
    :data:`PLANNER_OUTPUTS` and, with ``recorded``, the recorder (a node named
    :data:`RECORDER_NODE`) subscribed to each. Other subscribers do not count: the demo's
    monitor reads the diagnostics and the predictor node the planned path."""
    for name in PLANNER_OUTPUTS:
        topic = namespaced(namespace, name)
        if node.count_publishers(topic) == 0:
            return False
        if recorded and not any(info.node_name == RECORDER_NODE
                                for info in node.get_subscriptions_info_by_topic(topic)):
            return False
    return True


# The managed nodes' autostart parameters, by console script: the tools start them with it off
# and drive their transitions (bring_up_managed), as the launch file's lifecycle_manager does.
AUTOSTART_OFF: dict[str, dict[str, Any]] = {"planner_node": {"node.autostart": False},
                                            "predictor_node": {"autostart": False}}


def bring_up_managed(node: Any, spin_once: Callable[[float], None], stack: Stack,
                     targets: list[str], timeout_s: float = 300.0) -> None:
    """Configure, then activate, the managed nodes ``targets`` (fully qualified names) of
    ``stack`` from ``node``; LifecycleError naming the node and the transition that failed, or
    the process that exited meanwhile."""
    from iann_mppi_ros.ros.lifecycle import LifecycleError, bring_up  # rclpy: stack tools only

    def spin(seconds: float) -> None:
        failed = stack.failed()
        if failed:
            raise LifecycleError(f"{failed[0].name} exited with {failed[0].returncode} "
                                 "before it was active")
        spin_once(seconds)

    bring_up(node, targets, spin, discovery_timeout_s=min(120.0, timeout_s),
             transition_timeout_s=timeout_s)
