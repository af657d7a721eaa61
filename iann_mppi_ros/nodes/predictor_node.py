"""``predictor_node``: a trajectory predictor served over ``PredictBatch`` (thin wrapper).

    predictor_node --ros-args --params-file params/predictor.yaml

Keeps the observed history from ``traffic_state`` (the same :class:`TrafficHistory` as the
planner, so both see the same padded observation) and the road from ``road_geometry``, and
serves ``predict_batch``: K candidate ego futures in, the requested vehicles' futures
``[K, N, H_pred, 4]`` out, conditioned on each candidate (a non-interactive model answers one
future for all K, see PredictBatch.srv). Recent observations are kept by step. The planner and
this node get the same TrafficState, so a request may come before this node has dispatched it:
the request then takes the waiting TrafficStates off the subscription itself (what the
executor would do next) for up to ``history_wait_s``: only for a step that can be on its way
(the next two after the latest state, or 0) and only once per step until a state comes, so
requests for other steps cannot starve the executor.

Payloads are checked (shape, size limits, NaN/inf, unknown ids): a bad request gets
``success=false`` and a message, never an exception out of the node. Reported inference time =
the model call plus the conversions on this side.

Warm before it serves: before the service exists, the node answers ``warmup_requests``
full-size requests (``warmup_candidates`` K, ``warmup_vehicles`` N, ``prediction_horizon``
H_pred, the planner's defaults) in process, through the same path as a real one, on a made-up
scene (:func:`warm_up_observation`), and logs their times. A request with ``warm_up`` set is
answered from that scene too: clients (the demo, ``predictor_probe``) send one through the real
service before an episode starts.

For the plan the planner executed, it subscribes ``planned_path`` (stamped with the state's
stamp), predicts for that single ego future (speeds from the pose spacing) for the vehicles the
planner asked about at that step, and publishes ``predicted_trajectories`` and
``predictor_markers``.

Health: ``/diagnostics`` with the checks service (answer times, failed requests), queue
(other clients' requests held behind the planner's) and inputs (``core/health.py``;
thresholds ``diagnostics.*``); every topic's QoS is a ``qos.<topic>.*`` parameter.

Managed (lifecycle) node (``ros/lifecycle.py``): configure loads the model and answers the
warm-up requests, activate subscribes and starts serving, deactivate stops both; ``autostart``
(default true) configures and activates at start-up. ``/diagnostics`` is published from
configure to cleanup: while inactive every check is a WARN saying so (``lifecycle_state``
inactive), so a monitor tells a deactivated node from a dead one (whose status goes stale).

Executor: single-threaded. (rclpy's MultiThreadedExecutor was tried for the wait above: it
stalled some requests past 100 ms here, on a loaded 2-core machine; taking the message in the
request is deterministic and costs nothing when the state is already there.)

The configured planner first: run as a process (:class:`PredictorExecutor`), the node knows
which client sent each request (the client's reply reader, matched to its node in the ROS
graph). Requests of the planner's client (``planner_client``, planner_node's
``<name>_predict_client``) are answered at once. Another client's request waits while the
planner's answer to the latest TrafficState is still due (at most ``planner_due_s`` after that
state came), and each other client gets at most one answer per TrafficState, right after the
planner's; both only while the planner is active (answered within the last second: an absent
or renamed planner holds no one back). Each other client has at most one request waiting: an
older one is refused at once, as superseded. So another client's requests, however many and
however expensive, use only the time the planner leaves between its answer and the next state,
and the planner's request never waits behind them. Without client identity (an rclpy that does
not expose it, or the plain executor in tests) every request is answered in order, as from the
planner.
"""

from __future__ import annotations

import atexit
import ctypes
import math
import os
import sys
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any, NoReturn, cast

import numpy as np
import torch
from iann_mppi_msgs.msg import PredictedTrajectories, TrafficState
from iann_mppi_msgs.msg import RoadGeometry as RoadGeometryMsg
from iann_mppi_msgs.srv import PredictBatch
from nav_msgs.msg import Path
from rclpy.exceptions import InvalidHandle
from rclpy.executors import SingleThreadedExecutor
from rclpy.service import Service
from rclpy.timer import Timer
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from iann_mppi_ros.core.config import ConfigError
from iann_mppi_ros.core.health import PredictorHealth, PredictorQueue
from iann_mppi_ros.core.observation import Observation, RoadGeometry, padded_history
from iann_mppi_ros.core.planner import resolve_device
from iann_mppi_ros.core.predictor import (
    EncodingPredictor,
    PredictionContext,
    Predictor,
    check_capabilities,
    history_mismatch,
)
from iann_mppi_ros.node_config.predictor_node import (  # noqa: F401 - the node's config, here too
    MAX_HISTORY_WAIT_S,
    PredictorNodeConfig,
    predictor_node_config,
)
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.ros import inputs as ros_in
from iann_mppi_ros.ros import markers as ros_markers
from iann_mppi_ros.ros import outputs as ros_out
from iann_mppi_ros.ros import traffic_history as ros_history
from iann_mppi_ros.ros.arrays import array_to_msg_field
from iann_mppi_ros.ros.clock import steady_timer
from iann_mppi_ros.ros.diagnostics import DiagnosticsPublisher
from iann_mppi_ros.ros.lifecycle import ManagedNode
from iann_mppi_ros.ros.params import read_node_config, run_node
from iann_mppi_ros.ros.predict_batch import (
    PayloadError,
    RequestLimits,
    decode_request,
    encode_request,
    encode_response,
    failure,
)
from iann_mppi_ros.ros.qos import publisher_events, qos_profile, subscription_events

NODE_NAME = "predictor_node"
WAIT_AHEAD_STEPS = 2  # a request may wait for a state this many steps past the latest one
PLANNER_ACTIVE_S = 1.0  # [s] the planner counts as active this long after its last answer


def prediction_context(obs: Observation, ids: np.ndarray, device: torch.device,
                       dt: float) -> PredictionContext:
    """The context for vehicles ``ids`` of ``obs`` (KeyError naming an unknown id)."""
    index = {int(v): i for i, v in enumerate(obs.vehicle_ids)}
    missing = [int(v) for v in ids if int(v) not in index]
    if missing:
        raise KeyError(f"vehicle ids {missing} are not in the observation of step {obs.step}")
    rows = np.asarray([index[int(v)] for v in ids], dtype=np.int64)

    def tensor(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device)

    return PredictionContext(
        ego_history=tensor(obs.ego_history),
        # Integer-array indexing keeps [N, T, 4] and [N, 2], also for N = 0 (no reshape:
        # reshape(0, -1, 4) cannot infer the history length).
        vehicle_history=tensor(obs.vehicle_history[rows]),
        vehicle_size=tensor(obs.vehicle_size[rows]),
        ego_size=obs.ego_size,
        road=obs.road,
        dt=dt,
        vehicle_ids=tuple(int(v) for v in ids),
        step=obs.step,
    )


def warm_up_observation(ids: np.ndarray, history_steps: int, dt: float,
                        ego_size: tuple[float, float]) -> Observation:
    """A made-up two-lane scene for warm-up requests: the ego at 2.5 m/s on lane 0, vehicles
    ``ids`` in lane 1, 8 m apart around it, all with a constant-speed history."""
    road = RoadGeometry((0.0, 4.0), 4.0, -2.0, 6.0, 0, 1)

    def history(x: float, y: float) -> np.ndarray:
        return padded_history([np.array([x, y, 0.0, 2.5])], history_steps, dt)

    n = len(ids)
    xs = 8.0 * (np.arange(n) - n // 2)
    vehicles = np.stack([history(x, 4.0) for x in xs]) if n else np.zeros((0, history_steps, 4))
    return Observation(time=0.0, step=0, dt=dt, ego_history=history(0.0, 0.0),
                       vehicle_ids=np.asarray(ids, dtype=np.int64), vehicle_history=vehicles,
                       vehicle_size=np.tile([[4.5, 2.0]], (n, 1)), road=road,
                       ego_size=ego_size)


def request_client_gid(header: Any) -> bytes | None:
    """The GID of the reply reader of the client that sent a request (what the middleware
    routes the answer by), from the header ``service_take_request`` returns; None when it
    cannot be read. rclpy exposes only the request's sequence number, so the C struct behind
    the header's ``request_id`` (``int8 writer_guid[16]``, then ``int64 sequence_number``) is
    read where its holder points, and trusted only if the sequence number read there is the
    one rclpy reports."""
    try:
        request_id = header.request_id
        address = ctypes.c_void_p.from_address(id(request_id) + 2 * ctypes.sizeof(
            ctypes.c_void_p)).value
        if not address:
            return None
        if ctypes.c_int64.from_address(address + 16).value != request_id.sequence_number:
            return None
        return ctypes.string_at(address, 16)
    except (AttributeError, ValueError, OSError):
        return None


class PredictorExecutor(SingleThreadedExecutor):
    """The single-threaded executor, except that a service with an ``identified_callback``
    gets each request with its header (:func:`request_client_gid`) and answers it itself
    (``Service.send_response``), now or later."""

    def _take_service(self, srv: Any) -> Any:
        callback = getattr(srv, "identified_callback", None)
        if callback is None:
            return super()._take_service(srv)
        try:
            with srv.handle:
                taken = srv.handle.service_take_request(srv.srv_type.Request)
        except InvalidHandle:
            return None

        async def _execute() -> None:
            request, header = taken
            if header is not None:
                callback(request, header)
        return _execute


class PredictorNode(ManagedNode):
    """See the module docstring. A managed node (``ros/lifecycle.py``): configure loads the
    model and warms it up, activate starts the inputs and the service, deactivate stops them
    (a request still waiting is refused); with ``autostart`` (the default) the constructor does
    the first two. ``close()`` ends the node's lifecycle (shutdown)."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, "autostart", **node_kwargs)
        self._inputs: list[Any] = []  # road_geometry and traffic_state, while active
        self._serving: list[Any] = []  # the service, planned_path and the timer, while active
        self.start()

    # -- lifecycle --------------------------------------------------------------------------------
    def configure(self) -> None:
        if not hasattr(self, "config"):  # read-only parameters: read once, the same each time
            self.config: PredictorNodeConfig = read_node_config(self, predictor_node_config)
        self.device = self._device()
        self.model: Predictor = self._model()
        cfg = self.config
        if cfg.torch_threads > 0:
            torch.set_num_threads(cfg.torch_threads)
        self.limits = RequestLimits(cfg.max_candidates, cfg.max_horizon, cfg.max_vehicles,
                                    self.model.capabilities.prediction_horizon)
        self.history = ros_history.TrafficHistory(cfg.history_steps, cfg.dt, cfg.max_vehicles,
                                                  cfg.frame_id)
        self._max_state_bytes = ros_in.max_traffic_state_bytes(cfg.max_vehicles)
        self.road: RoadGeometry | None = None
        self.reference_speed = 0.0
        self.requests = 0
        self.failed_requests = 0
        self.rejected_messages = 0
        self.last_inference_ms = math.nan
        self._observations: OrderedDict[int, Observation] = OrderedDict()  # step -> obs
        self._steps_by_stamp: dict[tuple[int, int], int] = {}
        self._selection: dict[int, np.ndarray] = {}  # step -> ids the planner asked about
        self._latest_stamp = (0, 0)
        self._waited_out: set[int] = set()  # steps whose wait timed out since the last state
        self.timed_out_waits = 0
        self.refused_waits = 0
        self.warm_up_times_ms: list[float] = []
        # (observation, vehicle ids, context) last used (see _request_context), and the ids
        # the planner asked about last (see _encode_ahead)
        self._last_context: tuple[Observation, tuple[int, ...], PredictionContext] | None = None
        self._last_request_ids: np.ndarray | None = None
        self.encoded_ahead = 0  # history encodings computed before their request came
        # Client identity and the other clients' waiting requests (module docstring).
        self._client_names: dict[bytes, str] = {}  # reply reader GID -> client node name
        self._held: dict[str, tuple[PredictBatch.Request, Any, float]] = {}
        self._from_planner = True  # whether the request being answered is the planner's
        self._planner_answered_step: int | None = None
        self._planner_answer_time = -math.inf  # when the planner was last answered
        self._answered_step: dict[str, int | None] = {}  # other client -> latest step then
        self._state_time = -math.inf  # when the latest TrafficState came (monotonic)
        self.other_requests = 0  # requests from other clients, and of them:
        self.superseded_requests = 0  # refused, a newer one of the same client waiting
        self.held_requests = 0  # answered only after the planner's
        self.health = PredictorHealth(cfg.diagnostics, cfg.model)
        self._warm_up()
        self.predictions_pub = self._publisher(PredictedTrajectories, "predicted_trajectories")
        self.marker_pub = self._publisher(MarkerArray, "predictor_markers")
        # Inactive until activate (see the module docstring).
        self.diagnostics = DiagnosticsPublisher(
            self, lambda now: self.health.checks(now, self.queue()), cfg.diagnostics.period_s,
            cfg.qos.diagnostics, active=False)
        self.get_logger().info(f"model={cfg.model} "
                               f"(interactive={self.model.capabilities.interactive}) "
                               f"device={self.device} "
                               f"service={self.resolve_service_name(cfg.service_name)}")

    def activate(self) -> None:
        cfg = self.config
        # Raw and decoded here (as in planner_node): bad payloads are counted, not dropped.
        self._inputs = [
            self._subscription(RoadGeometryMsg, "road_geometry", self._on_road_data, raw=True),
            self._subscription(TrafficState, "traffic_state", self._on_state_data, raw=True),
        ]
        self._serving = [self._subscription(Path, "planned_path", self._on_path)]
        self._service = self.create_service(PredictBatch, cfg.service_name, self._on_request)
        self._serving.append(self._service)
        if cfg.planner_client:
            self._service.identified_callback = self._on_identified_request
            # Another client's waiting request is looked at again this often.
            self._serving.append(steady_timer(self, 0.02, self._serve_held))
        self.diagnostics.set_active(True)

    def deactivate(self) -> None:
        """The service and the inputs off; the other clients' waiting requests are refused.
        ``/diagnostics`` goes on, every check a WARN saying the node is inactive."""
        for _, header, _ in self._held.values():
            self._service.send_response(failure(
                PredictBatch.Response(), "predictor_node deactivated"), header)
        self._held.clear()
        for entity in [*self._inputs, *self._serving]:
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, Service):
                self.destroy_service(entity)
            else:
                self.destroy_subscription(entity)
        self._inputs, self._serving = [], []
        self.diagnostics.set_active(False, publish=not self.closing)

    def cleanup(self) -> None:
        self.release_outputs(("predictions_pub", "marker_pub"))
        self.model = None  # type: ignore[assignment]

    def close(self) -> None:
        self.shut_down()

    def _publisher(self, msg_type: type, topic: str) -> Any:
        settings = getattr(self.config.qos, topic)
        return self.create_lifecycle_publisher(
            msg_type, topic, qos_profile(settings),
            event_callbacks=publisher_events(topic, settings, f"qos.{topic}", self.get_logger()))

    def _subscription(self, msg_type: type, topic: str, callback: Any, raw: bool = False) -> Any:
        """A subscription with its ``qos.<topic>`` parameters; a publisher it cannot match is
        logged (naming the parameter to change)."""
        settings = getattr(self.config.qos, topic)
        return self.create_subscription(
            msg_type, topic, callback, qos_profile(settings), raw=raw,
            event_callbacks=subscription_events(topic, settings, f"qos.{topic}",
                                                self.get_logger(), self._incompatible_input))

    def _incompatible_input(self, topic: str, hint: str) -> None:
        self.health.rejected_input(time.monotonic(), f"{topic}: incompatible QoS ({hint})")

    def queue(self) -> PredictorQueue:
        """The request bookkeeping now, for the ``queue`` check."""
        return PredictorQueue(len(self._held), self.other_requests, self.held_requests,
                              self.superseded_requests, self.refused_waits,
                              self.timed_out_waits)

    def _device(self) -> torch.device:
        try:
            return resolve_device(self.config.device)
        except RuntimeError as err:
            self.get_logger().error(f"invalid parameters: parameter 'device': {err}")
            raise ConfigError("device", str(err)) from None

    def _model(self) -> Predictor:
        cfg = self.config
        try:
            model = make_predictor(cfg.model)
        except Exception as err:  # noqa: BLE001 - e.g. missing weights: a start-up error
            message = f"could not create predictor: {err}"
            self.get_logger().error(f"invalid parameters: parameter 'model': {message}")
            raise ConfigError("model", message) from err
        # A network trained for one horizon cannot serve another: refuse at start-up, as the
        # planner does, rather than fail every request.
        fixed = check_capabilities(model).prediction_horizon
        if fixed is not None and fixed != cfg.prediction_horizon:
            message = (f"model '{cfg.model}' predicts {fixed} steps, not "
                       f"{cfg.prediction_horizon}")
            self.get_logger().error(f"invalid parameters: parameter 'prediction_horizon': "
                                    f"{message}")
            raise ConfigError("prediction_horizon", message)
        mismatch = history_mismatch(model, cfg.history_steps, cfg.dt)
        if mismatch is not None:
            self.get_logger().error(f"invalid parameters: parameter '{mismatch[0]}': "
                                    f"{mismatch[1]}")
            raise ConfigError(*mismatch)
        return model

    def _warm_up(self) -> None:
        """Full-size requests through the request path before serving, so the first real one
        pays no start-up cost (lazy allocations, first-call kernels)."""
        cfg = self.config
        futures = np.zeros((cfg.warmup_candidates, cfg.prediction_horizon, 4), dtype=np.float32)
        futures[..., 0] = 2.5 * cfg.dt * np.arange(1, cfg.prediction_horizon + 1)  # 2.5 m/s
        futures[..., 3] = 2.5
        request = encode_request(0, np.arange(cfg.warmup_vehicles), futures)
        request.warm_up = True
        times = self.warm_up_times_ms
        for _ in range(cfg.warmup_requests):
            start = time.perf_counter()
            response = self._answer(request, PredictBatch.Response())
            times.append(1e3 * (time.perf_counter() - start))
            if not response.success:
                self.get_logger().warning(f"warm-up request failed: {response.message}")
                return
        if times:
            self.get_logger().info(
                f"warm-up: {len(times)} requests at K={cfg.warmup_candidates}, "
                f"N={cfg.warmup_vehicles}, H={cfg.prediction_horizon}: "
                + ", ".join(f"{t:.1f}" for t in times) + " ms")

    # -- inputs ---------------------------------------------------------------------------------
    def _reject(self, topic: str, reason: str) -> None:
        self.rejected_messages += 1
        self.health.rejected_input(time.monotonic(), f"{topic}: {reason}")
        self.get_logger().warning(f"rejected {topic}: {reason}", throttle_duration_sec=1.0)

    def _on_road_data(self, data: bytes) -> None:
        try:
            self._on_road(ros_in.decode_message(data, RoadGeometryMsg,
                                                ros_in.MAX_ROAD_GEOMETRY_BYTES))
        except ros_in.MessageRejected as err:
            self._reject("road_geometry", err.reason)

    def _on_state_data(self, data: bytes) -> None:
        try:
            msg = ros_in.decode_message(data, TrafficState, self._max_state_bytes)
        except ros_in.MessageRejected as err:
            self._reject("traffic_state", err.reason)
            return
        self._on_state(msg)

    def _on_road(self, msg: RoadGeometryMsg) -> None:
        try:
            road, speed = ros_in.road_from_msg(msg)
        except ros_in.MessageRejected as err:
            self._reject("road_geometry", err.reason)
            return
        self.road, self.reference_speed = road, speed
        step = self.history.last_step
        if step is not None and step not in self._observations:
            # The state came first (different topics are not ordered): observe it now.
            self._store(step, self._latest_stamp)

    def _on_state(self, msg: TrafficState) -> None:
        try:
            new_episode = self.history.add(msg, self.road)
        except ros_in.MessageRejected as err:
            self._reject("traffic_state", err.reason)
            return
        if new_episode:  # steps restart: older observations would answer the wrong scene
            self._observations.clear()
            self._steps_by_stamp.clear()
            self._selection.clear()
        self._latest_stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self._state_time = time.monotonic()
        if self.road is not None:
            self._store(int(msg.step), self._latest_stamp)

    def _store(self, step: int, stamp: tuple[int, int]) -> None:
        """Keep the latest observation under its step."""
        assert self.road is not None
        self._observations[step] = self.history.observation(self.road,
                                                            self.reference_speed or None)
        self._waited_out.clear()  # a state came: the next steps may be waited for again
        self._encode_ahead(self._observations[step])
        self._observations.move_to_end(step)
        self._steps_by_stamp[stamp] = step
        while len(self._observations) > self.config.observations_kept:
            old, _ = self._observations.popitem(last=False)
            self._selection.pop(old, None)
        if len(self._steps_by_stamp) > 4 * self.config.observations_kept:
            kept = set(self._observations)
            self._steps_by_stamp = {k: s for k, s in self._steps_by_stamp.items() if s in kept}

    def _take_inputs(self) -> None:
        """Dispatch the road and states that arrived but the executor has not handed over yet
        (it is busy with the current request). The same take the executor does, so each
        message is still handled exactly once."""
        for sub in self._inputs:
            while True:
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                sub.callback(taken[0])

    def _may_wait_for(self, step: int) -> bool:
        """Whether a request for ``step`` may wait for its TrafficState.

        Every wait holds the single-threaded executor, so only a step that can be on its way
        waits: the next few after the latest state, or 0 (a new episode), and only until one
        wait for it has timed out since the latest state came. Requests for other steps fail
        at once, so a flood of them (20/s) cannot push the planner's requests back."""
        if step in self._waited_out:
            return False
        last = self.history.last_step
        return last is None or step == 0 or last < step <= last + WAIT_AHEAD_STEPS

    def _observation(self, step: int, wait_s: float) -> Observation | None:
        deadline = time.monotonic() + wait_s
        # Take what is queued first: a new episode's state for this step may be waiting, and
        # the previous episode's observation under the same step number must not answer.
        self._take_inputs()
        if step not in self._observations and not self._may_wait_for(step):
            self.refused_waits += 1
            return None
        while step not in self._observations:
            self._take_inputs()
            if step in self._observations:
                break
            if time.monotonic() >= deadline:
                self._waited_out.add(step)
                self.timed_out_waits += 1
                return None
            time.sleep(0.0005)
        return self._observations[step]

    # -- PredictBatch ---------------------------------------------------------------------------
    def _client_name(self, gid: bytes | None) -> str | None:
        """The node name of the client whose reply reader is ``gid`` (the graph is asked again
        for a client not seen yet)."""
        if gid is None:
            return None
        if gid not in self._client_names:
            reply = f"rr{self.resolve_service_name(self.config.service_name)}Reply"
            for info in self.get_subscriptions_info_by_topic(reply, no_mangle=True):
                self._client_names[bytes(info.endpoint_gid)[:16]] = (
                    f"{info.node_namespace.rstrip('/')}/{info.node_name}")
        return self._client_names.get(gid)

    def _is_planner(self, client: str | None) -> bool:
        """Unknown identity counts as the planner's (nothing is held back then)."""
        wanted = self.config.planner_client
        if client is None:
            return True
        if wanted.startswith("/"):
            return client == wanted
        return client == f"{self.get_namespace().rstrip('/')}/{wanted}"

    def _planner_active(self) -> bool:
        """Whether the configured planner was answered within the last PLANNER_ACTIVE_S: a
        planner that is absent or runs under another name never holds anyone back."""
        return time.monotonic() - self._planner_answer_time < PLANNER_ACTIVE_S

    def _planner_due(self) -> bool:
        """Whether the active planner's request for the latest TrafficState is to come."""
        last = self.history.last_step
        return (self._planner_active() and last is not None
                and self._planner_answered_step != last
                and time.monotonic() - self._state_time < self.config.planner_due_s)

    def _may_answer(self, client: str) -> bool:
        """Whether another client's request may be answered now (module docstring)."""
        if not self._planner_active():
            return True
        return not self._planner_due() and self._answered_step.get(client, -1) != \
            self.history.last_step

    def _on_identified_request(self, request: PredictBatch.Request, header: Any) -> None:
        self._take_inputs()  # a state that came meanwhile makes the planner's request due
        client = self._client_name(request_client_gid(header))
        if self._is_planner(client):
            self._respond(request, header)
            self._serve_held()
            return
        self.other_requests += 1
        assert client is not None
        older = self._held.pop(client, None)
        if older is not None:
            self.superseded_requests += 1
            self._service.send_response(failure(
                PredictBatch.Response(), "superseded by a newer request from the same "
                "client before it could be answered"), older[1])
        if not self._may_answer(client):
            self.held_requests += 1
            self._held[client] = (request, header, time.monotonic())
            return
        self._respond(request, header, client)

    def _serve_held(self) -> None:
        """Answer the other clients' waiting requests that may be answered now."""
        self._take_inputs()
        for client in [c for c in self._held if self._may_answer(c)]:
            request, header, _ = self._held.pop(client)
            self._respond(request, header, client)

    def _respond(self, request: PredictBatch.Request, header: Any,
                 client: str | None = None) -> None:
        """Answer ``request``: the planner's (``client`` None) or another client's."""
        self._from_planner = client is None
        try:
            response = self._on_request(request, PredictBatch.Response())
        finally:
            self._from_planner = True
        self._service.send_response(response, header)
        if client is None:
            self._planner_answer_time = time.monotonic()
        else:
            self._answered_step[client] = self.history.last_step

    def _on_request(self, request: PredictBatch.Request,
                    response: PredictBatch.Response) -> PredictBatch.Response:
        self.requests += 1
        response = self._answer(request, response)
        if response.success:
            self.health.answered(time.monotonic(), None, self.last_inference_ms)
        else:
            self.failed_requests += 1
            self.health.answered(time.monotonic(), response.message, math.nan)
            self.get_logger().warning(f"PredictBatch failed: {response.message}",
                                      throttle_duration_sec=1.0)
            self.diagnostics.publish_if_changed()  # a failure shows now, not at the period
        return response

    def _answer(self, request: PredictBatch.Request,
                response: PredictBatch.Response) -> PredictBatch.Response:
        """The answer to ``request``; a failure response (never an exception) if it is bad."""
        try:
            return self._predict(request, response)
        except Exception as err:  # noqa: BLE001 - a bad request must never take the node down
            return failure(response, str(err))

    def _predict(self, request: PredictBatch.Request,
                 response: PredictBatch.Response) -> PredictBatch.Response:
        start = time.perf_counter()
        cfg = self.config
        try:
            step, ids, ego = decode_request(request, self.limits)
        except PayloadError as err:
            raise PayloadError(f"bad request: {err}") from None
        if request.warm_up:
            obs = warm_up_observation(ids, cfg.history_steps, cfg.dt,
                                      (cfg.ego_length, cfg.ego_width))
        else:
            obs = self._observation(step, cfg.history_wait_s)
            if obs is None:
                raise LookupError(f"no observation for step {step} (road received: "
                                  f"{self.road is not None})")
            if self._from_planner:  # another client's choice must not steer these
                self._selection[step] = ids
                self._last_request_ids = ids
                self._planner_answered_step = step
        context = self._request_context(obs, ids)
        if len(ids) == 0:
            predictions = np.zeros((ego.shape[0], 0, ego.shape[1], 4), dtype=np.float32)
        else:
            candidates = torch.from_numpy(ego).to(self.device)
            if cfg.broadcast_non_interactive and not self.model.capabilities.interactive:
                candidates = candidates[:1]  # the same future for every candidate: send one
            futures = self.model.predict(context, candidates)
            predictions = futures.detach().to("cpu", torch.float32).numpy()
            if not np.isfinite(predictions).all():
                raise FloatingPointError(f"model '{cfg.model}' returned NaN or inf")
        elapsed = 1e3 * (time.perf_counter() - start)
        self.last_inference_ms = elapsed
        return encode_response(response, predictions, ids, elapsed)

    def _request_context(self, obs: Observation, ids: np.ndarray) -> PredictionContext:
        """The prediction context of ``ids`` in ``obs``: the one last used when it was for the
        same vehicles of the same observation, so a model that caches its history encoding per
        context object (Student-SGAN) finds it (see :meth:`_encode_ahead`; the executed plan's
        prediction of ``_on_path`` reuses the request's)."""
        key = tuple(int(i) for i in ids)
        cached = self._last_context
        if cached is not None and cached[0] is obs and cached[1] == key:
            return cached[2]
        context = prediction_context(obs, ids, self.device, self.config.dt)
        self._last_context = (obs, key, context)
        return context

    def _encode_ahead(self, obs: Observation) -> None:
        """Encode the history of a new observation before its request comes, for the vehicles
        the planner asked about at its previous request (its selection of the nearest ones
        rarely changes from one step to the next). Student-SGAN's encoding (the LSTMs and the
        pooling, about 1 ms) then runs while the planner samples and rolls out its candidates,
        off the step's critical path. Only a model with a per-context encoding cache
        (declared with ``encodes``: ``encode(context, device)``) gains; a request for other
        vehicles builds its own context, so the answer never depends on the guess, only its
        time."""
        ids = self._last_request_ids
        if not self.model.capabilities.encodes or ids is None or len(ids) == 0:
            return
        encode = cast(EncodingPredictor, self.model).encode
        present = {int(v) for v in obs.vehicle_ids}
        if not all(int(i) in present for i in ids):
            return
        try:
            encode(self._request_context(obs, ids), self.device)
        except Exception as err:  # noqa: BLE001 - a guess only: the request will say what fails
            self.get_logger().warning(f"encoding ahead failed: {err}", throttle_duration_sec=2.0)
            return
        self.encoded_ahead += 1

    # -- the executed plan ----------------------------------------------------------------------
    def _on_path(self, msg: Path) -> None:
        if not self.config.publish_plan_predictions or len(msg.poses) < 2:
            return
        if (self.predictions_pub.get_subscription_count() == 0
                and self.marker_pub.get_subscription_count() == 0):
            return  # nobody listens: do not spend CPU beside the planner's next step
        try:
            self._publish_plan_prediction(msg)
        except Exception as err:  # noqa: BLE001 - visualization only; never fatal
            self.get_logger().warning(f"plan prediction failed: {err}", throttle_duration_sec=2.0)

    def _publish_plan_prediction(self, msg: Path) -> None:
        stamp = msg.header.stamp
        step = self._steps_by_stamp.get((stamp.sec, stamp.nanosec))
        obs = None if step is None else self._observations.get(step)
        ids = None if step is None else self._selection.get(step)
        if obs is None:
            return
        if ids is None:  # the planner did not ask (in-process planner): every vehicle
            ids = np.asarray(obs.vehicle_ids, dtype=np.int64)
        horizon = self.config.prediction_horizon
        states = ros_out.path_to_states(msg, self.config.dt)[1: horizon + 1]
        if len(ids) == 0 or not np.isfinite(states).all():
            return
        context = self._request_context(obs, ids)
        future = torch.as_tensor(states, dtype=torch.float32, device=self.device)[None]
        predicted = self.model.predict(context, future)[0].detach().to("cpu").numpy()
        out = PredictedTrajectories(header=Header(stamp=stamp, frame_id=self.config.frame_id),
                                    step=int(step), dt=float(self.config.dt),
                                    horizon=int(predicted.shape[1]))
        array_to_msg_field(out, "vehicle_ids", np.asarray(ids, dtype=np.int32))
        array_to_msg_field(out, "states", predicted.astype(np.float32))
        self.predictions_pub.publish(out)
        header = Header(stamp=stamp, frame_id=self.config.frame_id)
        markers = [Marker(header=header, action=Marker.DELETEALL)]
        markers += ros_markers.prediction_markers(ids, predicted, header)
        self.marker_pub.publish(MarkerArray(markers=markers))


def exit_now(code: int) -> NoReturn:
    """End this process with ``code``: the exit handlers run (rclpy's, coverage's) and the
    standard streams are flushed, but the interpreter's teardown of the thousand-odd modules
    torch loads is skipped. That teardown, after the node itself has stopped, took longer
    than a launch file's SIGTERM grace period on a loaded machine (BENCHMARKS.md,
    "predictor_node exit on SIGINT"); nothing of this process needs it."""
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or broken: nothing left to save
            pass
    os._exit(code)


def main(args: Sequence[str] | None = None) -> int:
    """The node's process. Called as the console script (``args`` None) it ends the process
    itself once the node has stopped (:func:`exit_now`); with ``args`` it returns the code."""
    code = run_node(NODE_NAME, PredictorNode, args, executor=PredictorExecutor)
    if args is None:
        exit_now(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
