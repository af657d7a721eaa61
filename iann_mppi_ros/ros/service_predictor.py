"""``ServicePredictor``: the core ``Predictor`` interface over the ``PredictBatch`` service.

The planner calls it like any in-process predictor, once per planning step with all K
candidates; it sends one request (the step, the selected vehicle ids, the ``[K, H_pred, 4]``
float32 candidates) and blocks until the answer or the policy's limit. It owns a small client
node and waits for the answer on a wait set of its own that holds only the client, taking the
response itself (no executor: rclpy's executor machinery of futures, tasks and a wait set
rebuilt per spin cost a measurable part of each answer, on the lockstep step's critical
path), so the calling node can stay on a single-threaded executor and plan inside its
subscription callback.
An answer to a call it gave up on (a timeout) is recognized by its sequence number and
dropped. The service name is used as given: the planner passes the name resolved through its
own node (namespace and remaps), because this client node ignores the command line.

Two policies (:class:`ServicePolicy`), one per planner mode:

- **deadline** (realtime): an answer later than ``timeout_s`` is a failure, after which no call
  is tried for ``retry_period_s`` seconds (a dead server must not cost a timeout every step); a
  service that is not discovered fails at once.
- **wait** (lockstep): the call waits for the answer to this step; ``timeout_s`` is only a
  liveness limit for a dead peer (seconds, far above any answer time), and the back-off after it
  is ``retry_steps`` calls, not seconds, so what happens at step k never depends on how fast the
  nodes are. A service that is not discovered yet is waited for, within the same limit.

Failures raise :class:`PredictorUnavailable` (the node's ``FallbackPredictor`` then uses
constant velocity for the step). Recovery is automatic once the service answers again.

``submit`` sends the request and returns a callable that waits for the answer (``predict`` is
the two at once): the planner computes the part of its cost that needs no predictions while
predictor_node works (``core.predictor.submit_prediction``). ``last_round_trip_ms`` is then
from encoding the request to the decoded answer, the planner's work in between included.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from iann_mppi_msgs.srv import PredictBatch
from rclpy.context import Context
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from iann_mppi_ros.core.fallback_predictor import PredictorUnavailable
from iann_mppi_ros.core.predictor import (
    PendingPrediction,
    PredictionContext,
    PredictorCapabilities,
)
from iann_mppi_ros.ros.predict_batch import PayloadError, decode_response, encode_request

WAIT_SLICE_S = 0.1  # the longest single block of a wait (then shutdown is checked)


@dataclass(frozen=True)
class ServicePolicy:
    """How long a call may take and what a failure costs (see the module docstring)."""

    kind: Literal["deadline", "wait"] = "deadline"
    timeout_s: float = 0.1  # deadline: the answer is due by then; wait: liveness limit
    retry_period_s: float = 1.0  # deadline: no call for this long after a timeout
    retry_steps: int = 10  # wait: no call for this many steps after a timeout


@dataclass(frozen=True)
class ProbeResult:
    """A warm-up probe's answer: round trip through DDS and the server's own time [ms]."""

    round_trip_ms: float
    inference_ms: float


class ServicePredictor:
    """Predictions from a remote ``predictor_node`` (or anything serving PredictBatch)."""

    name = "service"
    # The remote model's horizon and history shape are predictor_node's to check (it refuses
    # a model that does not fit its parameters at start-up); PredictBatch carries no noise, so
    # no scenarios. Its requests go out before the answer is needed: submit.
    capabilities = PredictorCapabilities(interactive=True, submits=True)

    def __init__(
        self,
        service_name: str,
        *,
        context: Context | None = None,
        namespace: str | None = None,
        node_name: str = "planner_predict_client",
        policy: ServicePolicy | None = None,
    ) -> None:
        self.service_name = service_name
        self.policy = policy or ServicePolicy()
        self._node = Node(node_name, context=context, namespace=namespace,
                          use_global_arguments=False, start_parameter_services=False)
        self._client = self._node.create_client(PredictBatch, service_name)
        with self._node.context.handle:
            # One client, nothing else: what _wait blocks on.
            self._wait_set = _rclpy.WaitSet(0, 0, 0, 1, 0, 0, self._node.context.handle)
        self._retry_at = 0.0  # deadline policy: monotonic time of the next try
        self._skip_calls = 0  # wait policy: calls left to skip
        self.calls = 0
        self.failures = 0
        # calls not answered (or, waiting, the service not found) within the policy's limit
        self.timeouts = 0
        self.last_round_trip_ms = float("nan")
        self.last_inference_ms = float("nan")

    def wait_for_service(self, timeout_s: float) -> bool:
        return self._client.wait_for_service(timeout_sec=timeout_s)

    def service_is_ready(self) -> bool:
        return self._client.service_is_ready()

    def close(self) -> None:
        self._wait_set.destroy_when_not_in_use()
        self._node.destroy_client(self._client)
        self._node.destroy_node()

    def _fail(self, message: str, back_off: bool) -> PredictorUnavailable:
        self.failures += 1
        if back_off:
            self._retry_at = time.monotonic() + self.policy.retry_period_s
            self._skip_calls = self.policy.retry_steps
        return PredictorUnavailable(message)

    def _backing_off(self) -> str | None:
        """Why this call is skipped, or None to try."""
        if self.policy.kind == "wait":
            if self._skip_calls <= 0:
                return None
            self._skip_calls -= 1
            return (f"service '{self.service_name}' timed out recently; retrying in "
                    f"{self._skip_calls + 1} steps")
        wait = self._retry_at - time.monotonic()
        if wait <= 0.0:
            return None
        return f"service '{self.service_name}' timed out recently; retrying in {wait:.1f} s"

    def call(self, request: PredictBatch.Request) -> PredictBatch.Response:
        """One request under the policy; the response (success or not) or PredictorUnavailable."""
        return self._wait(*self._send(request))

    def _send(self, request: PredictBatch.Request) -> tuple[int, float]:
        """Send ``request`` (waiting for the service first under the wait policy); its sequence
        number and the monotonic time the policy's limit counts from."""
        limit = self.policy.timeout_s
        waits = self.policy.kind == "wait"
        start = time.monotonic()
        if not self._client.service_is_ready() and not (
                waits and self._client.wait_for_service(timeout_sec=limit)):
            if waits:  # it waited the liveness limit for the service
                self.timeouts += 1
            raise self._fail(f"service '{self.service_name}' is not available", back_off=waits)
        self.calls += 1
        with self._client.handle:
            sequence = self._client.handle.send_request(request)
        return sequence, (start if waits else time.monotonic())

    def _wait(self, sequence: int, start: float) -> PredictBatch.Response:
        """The answer to the request ``sequence``, within the policy's limit counted from
        ``start`` (an answer already here is taken however late the caller comes for it)."""
        limit = self.policy.timeout_s
        context = self._node.context
        while True:
            response = self._take(sequence)
            if response is not None:
                return response
            remaining = limit - (time.monotonic() - start)
            if remaining <= 0.0 or not context.ok():
                break
            # In slices, so a shutdown (Ctrl-C) ends a long lockstep wait promptly.
            with self._client.handle, context.handle:
                self._wait_set.clear_entities()
                self._wait_set.add_client(self._client.handle)
                self._wait_set.wait(int(1e9 * min(remaining, WAIT_SLICE_S)))
        # Given up: its answer, should it still come, is dropped by _take (sequence number).
        self.timeouts += 1
        raise self._fail(f"service '{self.service_name}' did not answer within "
                         f"{limit * 1e3:.0f} ms", back_off=True)

    def _take(self, sequence: int) -> PredictBatch.Response | None:
        """The response to ``sequence`` if it is here; responses to earlier calls, given up
        on, are taken and dropped."""
        while True:
            with self._client.handle:
                header, response = self._client.handle.take_response(PredictBatch.Response)
            if header is None:
                return None
            if header.request_id.sequence_number == sequence:
                return response

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        return self.submit(context, ego_futures)()

    def submit(self, context: PredictionContext, ego_futures: torch.Tensor) -> PendingPrediction:
        """Send the request now; the returned callable waits for the answer and decodes it (or
        raises PredictorUnavailable), so the planner computes the part of its cost that needs
        no predictions while predictor_node works (:func:`submit_prediction`)."""
        k, horizon = int(ego_futures.shape[0]), int(ego_futures.shape[1])
        ids = np.asarray(context.vehicle_ids, dtype=np.int64)
        if len(ids) != context.num_vehicles:
            raise PredictorUnavailable("the prediction context carries no vehicle ids")
        skipped = self._backing_off()
        if skipped is not None:
            raise PredictorUnavailable(skipped)
        start = time.perf_counter()
        request = encode_request(context.step, ids, ego_futures.detach().to("cpu").numpy())
        sent = self._send(request)

        def answer() -> torch.Tensor:
            response = self._wait(*sent)
            try:
                predictions = decode_response(response, k, ids, horizon)
            except PayloadError as err:
                raise self._fail(f"service '{self.service_name}': {err}",
                                 back_off=False) from None
            self.last_round_trip_ms = 1e3 * (time.perf_counter() - start)
            self.last_inference_ms = float(response.inference_time_ms)
            # A view on the response buffer; torch.from_numpy keeps it alive.
            out = torch.from_numpy(predictions).to(ego_futures.device)
            return out.expand(k, -1, -1, -1) if out.shape[0] == 1 else out

        return answer

    def probe(self, k: int, n: int, horizon: int) -> ProbeResult:
        """One full-size warm-up request (``PredictBatch.Request.warm_up``: the server's own
        scene, no traffic needed) under the policy; PredictorUnavailable if it fails."""
        ids = np.arange(n, dtype=np.int64)
        futures = np.zeros((k, horizon, 4), dtype=np.float32)
        futures[..., 0] = np.arange(1, horizon + 1, dtype=np.float32)  # 1 m per step
        futures[..., 3] = 1.0 / 0.3
        request = encode_request(0, ids, futures)
        request.warm_up = True
        start = time.perf_counter()
        response = self.call(request)
        try:
            decode_response(response, k, ids, horizon)
        except PayloadError as err:
            raise self._fail(f"service '{self.service_name}': {err}", back_off=False) from None
        return ProbeResult(1e3 * (time.perf_counter() - start), float(response.inference_time_ms))


def wait_until_warm(client: ServicePredictor, k: int, n: int, horizon: int, warm_ms: float,
                    timeout_s: float) -> list[ProbeResult]:
    """Probe until one full-size answer comes back within ``warm_ms`` (the realtime deadline) or
    ``timeout_s`` passes; returns every probe's result, the warm one last (PredictorUnavailable
    if none answered at all). Used before an episode starts (the demo, ``predictor_probe``)."""
    results: list[ProbeResult] = []
    deadline = time.monotonic() + timeout_s
    error: PredictorUnavailable | None = None
    while time.monotonic() < deadline:
        try:
            results.append(client.probe(k, n, horizon))
        except PredictorUnavailable as err:
            error = err
            time.sleep(0.1)
            continue
        if results[-1].round_trip_ms <= warm_ms:
            break
    if not results:
        raise error or PredictorUnavailable(f"service '{client.service_name}' did not answer")
    return results
