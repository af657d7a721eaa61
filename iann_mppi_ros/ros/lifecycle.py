"""Managed (lifecycle) nodes: the transitions' common handling, autostart, and a client that
brings other managed nodes up.

A :class:`ManagedNode` maps the ROS 2 lifecycle's transitions onto four methods of its
subclass: ``configure()`` (read and validate the parameters, load the model), ``activate()``
(start the inputs, timers and services; its lifecycle publishers are enabled just before),
``deactivate()`` (stop them; the publishers are disabled just after, so a last message still
goes out) and ``cleanup()`` (release what configure made). A transition that raises fails:
the reason is logged, kept in ``transition_error`` and the node stays where it was (a failed
configure: unconfigured, with whatever it had made released). ``shutdown`` from active or
inactive runs deactivate and cleanup first. rclpy itself would swallow the exception without a
word.

Autostart: a node whose autostart parameter is true (the default, so ``ros2 run`` and the
tests get a working node) configures and activates itself in its constructor, and a failed
configure raises its ConfigError there (the process exits with 2, as before managed nodes).
Set it false for a lifecycle manager: the node then starts unconfigured and waits for its
transitions (``change_state`` under its name, as every lifecycle node).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node

from iann_mppi_ros.core.config import ConfigError

SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE
# The primary states by label, as lifecycle_msgs/State names them.
UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = "unconfigured", "inactive", "active", "finalized"


def read_autostart(node: Node, name: str) -> bool:
    """The node's autostart parameter ``name`` (true when not given); ConfigError if not a
    bool. Read before configure, so apart from the typed config that validates it again."""
    if not node.has_parameter(name):
        return True
    value = node.get_parameter(name).value
    if not isinstance(value, bool):
        node.get_logger().error(f"invalid parameters: parameter '{name}': must be a bool, "
                                f"got {value!r}")
        raise ConfigError(name, f"must be a bool, got {value!r}")
    return value


class ManagedNode(LifecycleNode):
    """See the module docstring. Subclasses implement ``configure``, ``activate``,
    ``deactivate`` and ``cleanup`` and call :meth:`start` at the end of their constructor."""

    def __init__(self, node_name: str, autostart_parameter: str, **node_kwargs: Any) -> None:
        super().__init__(node_name, automatically_declare_parameters_from_overrides=True,
                         **node_kwargs)
        self.transition_error: str | None = None  # why the latest transition failed
        self.configure_error: ConfigError | None = None  # the latest failed configure's
        self.closing = False  # see shut_down
        self._autostart_parameter = autostart_parameter

    # -- what a subclass implements ------------------------------------------------------------
    def configure(self) -> None:
        raise NotImplementedError

    def activate(self) -> None:
        raise NotImplementedError

    def deactivate(self) -> None:
        raise NotImplementedError

    def cleanup(self) -> None:
        raise NotImplementedError

    def release_outputs(self, publishers: tuple[str, ...]) -> None:
        """cleanup's common part: destroy the lifecycle publishers held in the attributes
        ``publishers`` (None where absent) and close the /diagnostics publisher."""
        for name in publishers:
            publisher = getattr(self, name, None)
            if publisher is not None:
                self.destroy_lifecycle_publisher(publisher)
            setattr(self, name, None)
        diagnostics = getattr(self, "diagnostics", None)
        if diagnostics is not None:
            diagnostics.close()
        self.diagnostics = None

    # -- the state machine ---------------------------------------------------------------------
    @property
    def lifecycle_state(self) -> str:
        """The current state's label (``unconfigured``, ``inactive``, ``active``, ...)."""
        return self._state_machine.current_state[1]

    def start(self) -> None:
        """Autostart (see the module docstring): configure and activate now, or wait."""
        try:
            autostart = read_autostart(self, self._autostart_parameter)
        except ConfigError:
            self.destroy_node()
            raise
        if not autostart:
            self.get_logger().info("unconfigured: waiting for a lifecycle manager's configure")
            return
        if self.trigger_configure() != SUCCESS:
            error = self.configure_error or ConfigError("configure", str(self.transition_error))
            self.destroy_node()
            raise error
        if self.trigger_activate() != SUCCESS:
            self.destroy_node()
            raise RuntimeError(f"activate failed: {self.transition_error}")

    def _run(self, transition: str, state: LifecycleState,
             *steps: Callable[[], Any]) -> TransitionCallbackReturn:
        """Run ``steps`` of ``transition`` from ``state``; FAILURE with the reason logged."""
        self.transition_error = None
        try:
            for step in steps:
                step()
        except Exception as err:  # noqa: BLE001 - a failed transition is reported, not raised
            self.transition_error = str(err)
            if isinstance(err, ConfigError):
                self.configure_error = err
            self.get_logger().error(f"{transition} failed, the node stays {state.label}: {err}")
            return FAILURE
        self.get_logger().info(f"{transition}: done")
        return SUCCESS

    def _release(self) -> None:
        try:
            self.cleanup()
        except Exception as err:  # noqa: BLE001 - the configure error is the one to report
            self.get_logger().error(f"releasing after the failed configure failed: {err!r}")

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.configure_error = None
        result = self._run("configure", state, self.configure)
        if result != SUCCESS:
            self._release()
        return result

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("activate", state, lambda: super(ManagedNode, self).on_activate(state),
                         self.activate)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("deactivate", state, self.deactivate,
                         lambda: super(ManagedNode, self).on_deactivate(state))

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        return self._run("cleanup", state, self.cleanup)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        steps: list[Callable[[], Any]] = []
        if state.label == ACTIVE:
            steps += [self.deactivate, lambda: super(ManagedNode, self).on_deactivate(state)]
        if state.label in (ACTIVE, INACTIVE):
            steps.append(self.cleanup)
        return self._run("shutdown", state, *steps)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return SUCCESS  # back to unconfigured

    def shut_down(self) -> None:
        """The process ends: the shutdown transition from whichever state the node is in (a
        node already finalized, or one whose context is gone, only releases). ``closing`` is
        true from here on: a node that commands something sends no last message then (its
        peers see it gone, as when a process dies), only when a manager deactivates it."""
        self.closing = True
        if self.lifecycle_state in (UNCONFIGURED, INACTIVE, ACTIVE) and self.context.ok():
            try:
                self.trigger_shutdown()
            except RuntimeError:  # rclpy's RCLError
                # The context went away during the transition (a signal's shutdown racing
                # this one): the shutdown callback has run, only publishing the transition
                # event failed; there is no one left to tell.
                if self.context.ok():
                    raise
        elif self.lifecycle_state in (INACTIVE, ACTIVE):
            self._release()


# -- driving other nodes ---------------------------------------------------------------------------
class LifecycleError(RuntimeError):
    """A managed node did not make a transition; the message names the node, the transition
    and the state it is in."""


class LifecycleClient:
    """Drives one managed node's transitions through its ``change_state`` and ``get_state``
    services, from ``node`` (any node; ``spin_once(timeout_s)`` spins the executor it is in)."""

    def __init__(self, node: Node, target: str, spin_once: Callable[[float], None]) -> None:
        self.target = target  # the managed node's fully qualified name
        self._spin_once = spin_once
        self._change = node.create_client(ChangeState, f"{target}/change_state")
        self._get = node.create_client(GetState, f"{target}/get_state")
        self._node = node

    def _wait(self, future: Any, deadline: float) -> Any:
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError
            self._spin_once(0.05)
        return future.result()

    def wait_for_services(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not (self._change.service_is_ready() and self._get.service_is_ready()):
            if time.monotonic() > deadline:
                return False
            self._spin_once(0.05)
        return True

    def state(self, timeout_s: float = 5.0) -> str:
        response = self._wait(self._get.call_async(GetState.Request()),
                              time.monotonic() + timeout_s)
        return response.current_state.label

    def change(self, transition: str, timeout_s: float) -> None:
        """Make ``transition`` (``configure``, ``activate``, ``deactivate``, ``cleanup``,
        ``shutdown``); LifecycleError when the node refuses it, fails it or does not answer
        within ``timeout_s`` (a configure loading a model may take a while)."""
        request = ChangeState.Request(transition=Transition(label=transition))
        deadline = time.monotonic() + timeout_s
        try:
            response = self._wait(self._change.call_async(request), deadline)
        except TimeoutError:
            raise LifecycleError(f"{self.target}: no answer to {transition} within "
                                 f"{timeout_s} s") from None
        if not response.success:
            try:
                state = self.state()
            except TimeoutError:
                state = "unknown"
            raise LifecycleError(f"{self.target}: {transition} failed; the node is {state} "
                                 "(its log says why)")

    def close(self) -> None:
        self._node.destroy_client(self._change)
        self._node.destroy_client(self._get)


def bring_up(node: Node, targets: Sequence[str], spin_once: Callable[[float], None], *,
             discovery_timeout_s: float = 30.0, transition_timeout_s: float = 120.0,
             log: Callable[[str], None] | None = None) -> None:
    """Configure every node of ``targets`` (fully qualified names) in order, then activate each
    in order (so a service its successor needs exists before that one plans). LifecycleError
    naming the node and the transition that failed."""
    clients = [LifecycleClient(node, target, spin_once) for target in targets]
    try:
        for client in clients:
            if not client.wait_for_services(discovery_timeout_s):
                raise LifecycleError(f"{client.target}: no lifecycle services within "
                                     f"{discovery_timeout_s} s (not started, or not managed)")
        for transition in ("configure", "activate"):
            for client in clients:
                client.change(transition, transition_timeout_s)
                if log is not None:
                    log(f"{client.target}: {transition}d")
    finally:
        for client in clients:
            client.close()
