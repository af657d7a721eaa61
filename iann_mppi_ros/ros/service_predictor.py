"""``ServicePredictor``: the core ``Predictor`` interface over the ``PredictBatch`` service.

The planner calls it like any in-process predictor, once per planning step with all K
candidates; it sends one request (the step, the selected vehicle ids, the ``[K, H_pred, 4]``
float32 candidates) and blocks until the answer or ``timeout_s``. It owns a small client node
with its own executor, spun only inside :meth:`predict`, so the calling node can stay on a
single-threaded executor and plan inside its subscription callback.

Failures raise :class:`PredictorUnavailable` (the node's ``FallbackPredictor`` then uses
constant velocity for the step): service not (yet) available, a timeout (then no call is tried
again for ``retry_period_s``, so a dead server does not cost a timeout every step), or an
answer that fails the payload checks. Recovery is automatic once the service answers again.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from iann_mppi_msgs.srv import PredictBatch
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from iann_mppi_ros.core.fallback_predictor import PredictorUnavailable
from iann_mppi_ros.core.predictor import PredictionContext
from iann_mppi_ros.ros.predict_batch import PayloadError, decode_response, encode_request


class ServicePredictor:
    """Predictions from a remote ``predictor_node`` (or anything serving PredictBatch)."""

    name = "service"
    interactive = True

    def __init__(
        self,
        service_name: str,
        *,
        context: Context | None = None,
        namespace: str | None = None,
        node_name: str = "planner_predict_client",
        timeout_s: float = 0.1,
        retry_period_s: float = 1.0,
    ) -> None:
        self.service_name = service_name
        self.timeout_s = timeout_s
        self.retry_period_s = retry_period_s
        # Same namespace as the planner, so a relative service name resolves the same way.
        self._node = Node(node_name, context=context, namespace=namespace,
                          use_global_arguments=False, start_parameter_services=False)
        self._client = self._node.create_client(PredictBatch, service_name)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self._node)
        self._retry_at = 0.0
        self.calls = 0
        self.failures = 0
        self.last_round_trip_ms = float("nan")
        self.last_inference_ms = float("nan")

    def wait_for_service(self, timeout_s: float) -> bool:
        return self._client.wait_for_service(timeout_sec=timeout_s)

    def close(self) -> None:
        self._executor.remove_node(self._node)
        self._executor.shutdown()
        self._node.destroy_client(self._client)
        self._node.destroy_node()

    def _fail(self, message: str, back_off: bool) -> PredictorUnavailable:
        self.failures += 1
        if back_off:
            self._retry_at = time.monotonic() + self.retry_period_s
        return PredictorUnavailable(message)

    def predict(self, context: PredictionContext, ego_futures: torch.Tensor) -> torch.Tensor:
        k, horizon = int(ego_futures.shape[0]), int(ego_futures.shape[1])
        ids = np.asarray(context.vehicle_ids, dtype=np.int64)
        if len(ids) != context.num_vehicles:
            raise PredictorUnavailable("the prediction context carries no vehicle ids")
        wait = self._retry_at - time.monotonic()
        if wait > 0.0:
            raise PredictorUnavailable(
                f"service '{self.service_name}' timed out recently; retrying in {wait:.1f} s")
        if not self._client.service_is_ready():
            raise self._fail(f"service '{self.service_name}' is not available", back_off=False)
        self.calls += 1
        start = time.perf_counter()
        request = encode_request(context.step, ids, ego_futures.detach().to("cpu").numpy())
        future = self._client.call_async(request)
        self._executor.spin_until_future_complete(future, timeout_sec=self.timeout_s)
        if not future.done():
            # Drop the call: a late answer must not be taken for the next step's.
            self._client.remove_pending_request(future)
            raise self._fail(f"service '{self.service_name}' did not answer within "
                             f"{self.timeout_s * 1e3:.0f} ms", back_off=True)
        response = future.result()
        try:
            predictions = decode_response(response, k, ids, horizon)
        except PayloadError as err:
            raise self._fail(f"service '{self.service_name}': {err}", back_off=False) from None
        self.last_round_trip_ms = 1e3 * (time.perf_counter() - start)
        self.last_inference_ms = float(response.inference_time_ms)
        # A view on the response buffer; torch.from_numpy keeps it alive.
        out = torch.from_numpy(predictions).to(ego_futures.device)
        return out.expand(k, -1, -1, -1) if out.shape[0] == 1 else out
