"""Encoding and checking of ``PredictBatch`` payloads, shared by the client and the server.

Both arrays travel as flat float32 plus an explicit shape, through the buffer-protocol helpers
of :mod:`iann_mppi_ros.ros.arrays` (no per-element Python work at K = 1500). Only what the
cost needs crosses: the H_pred-step ego candidates of the selected vehicles' step, x, y, yaw,
speed in float32; a non-interactive predictor answers one future for all candidates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from iann_mppi_msgs.srv import PredictBatch

from iann_mppi_ros.ros.arrays import array_to_msg_field, msg_field_to_array

STATE_DIM = 4  # x, y, yaw, speed


class PayloadError(ValueError):
    """A PredictBatch request or response does not have the documented shape or values."""


@dataclass(frozen=True)
class RequestLimits:
    """What a server accepts; larger payloads are refused with success=false."""

    max_candidates: int = 4096
    max_horizon: int = 64
    max_vehicles: int = 64
    horizon: int | None = None  # the one H_pred the served model predicts (None: any)


def encode_request(step: int, vehicle_ids: np.ndarray | list[int],
                   ego_futures: np.ndarray) -> PredictBatch.Request:
    """``ego_futures [K, H_pred, 4]`` (any float dtype; sent as float32)."""
    request = PredictBatch.Request(step=int(step))
    array_to_msg_field(request, "vehicle_ids", np.asarray(vehicle_ids, dtype=np.int32))
    shape = array_to_msg_field(request, "ego_futures", ego_futures)
    request.ego_futures_shape = list(shape)
    return request


def decode_request(
    request: PredictBatch.Request, limits: RequestLimits
) -> tuple[int, np.ndarray, np.ndarray]:
    """``(step, vehicle_ids [N] int, ego_futures [K, H, 4] float32 view)``; PayloadError if bad."""
    shape = tuple(int(n) for n in request.ego_futures_shape)
    if len(shape) != 3 or shape[2] != STATE_DIM:
        raise PayloadError(f"ego_futures_shape must be [K, H_pred, {STATE_DIM}], got {list(shape)}")
    k, horizon, _ = shape
    if not 1 <= k <= limits.max_candidates:
        raise PayloadError(f"K={k} outside [1, {limits.max_candidates}]")
    if not 1 <= horizon <= limits.max_horizon:
        raise PayloadError(f"H_pred={horizon} outside [1, {limits.max_horizon}]")
    if limits.horizon is not None and horizon != limits.horizon:
        raise PayloadError(f"H_pred={horizon}: the model predicts {limits.horizon} steps only")
    if len(request.ego_futures) != math.prod(shape):
        raise PayloadError(
            f"ego_futures has {len(request.ego_futures)} values, shape {list(shape)} needs "
            f"{math.prod(shape)}")
    ids = msg_field_to_array(request, "vehicle_ids").astype(np.int64)
    if len(ids) > limits.max_vehicles:
        raise PayloadError(f"{len(ids)} vehicle ids, more than {limits.max_vehicles}")
    if len(np.unique(ids)) != len(ids):
        raise PayloadError("vehicle_ids has duplicates")
    ego = msg_field_to_array(request, "ego_futures", shape)
    if not np.isfinite(ego).all():
        raise PayloadError("ego_futures contains NaN or inf")
    return int(request.step), ids, ego


def encode_response(
    response: PredictBatch.Response, predictions: np.ndarray, vehicle_ids: np.ndarray,
    inference_time_ms: float,
) -> PredictBatch.Response:
    """``predictions [K or 1, N, H, 4]`` into ``response`` (success)."""
    response.predictions_shape = list(array_to_msg_field(response, "predictions", predictions))
    array_to_msg_field(response, "vehicle_ids", np.asarray(vehicle_ids, dtype=np.int32))
    response.success = True
    response.message = ""
    response.inference_time_ms = float(inference_time_ms)
    return response


def failure(response: PredictBatch.Response, message: str) -> PredictBatch.Response:
    response.success = False
    response.message = message
    response.predictions_shape = []
    response.vehicle_ids = []
    return response


def decode_response(
    response: PredictBatch.Response, k: int, vehicle_ids: np.ndarray, horizon: int
) -> np.ndarray:
    """``[K or 1, N, H, 4]`` float32 view of a successful response; PayloadError if it is not
    the answer to a request with these K, ids and horizon."""
    if not response.success:
        raise PayloadError(response.message or "predictor reported failure")
    n = len(vehicle_ids)
    shape = tuple(int(d) for d in response.predictions_shape)
    if len(shape) != 4 or shape[0] not in (1, k) or shape[1:] != (n, horizon, STATE_DIM):
        raise PayloadError(
            f"predictions_shape {list(shape)} does not answer [K={k}, N={n}, H={horizon}, 4]")
    if not np.array_equal(np.asarray(response.vehicle_ids, dtype=np.int64),
                          np.asarray(vehicle_ids, dtype=np.int64)):
        raise PayloadError("response vehicle_ids differ from the request's")
    predictions = msg_field_to_array(response, "predictions", shape)
    if not np.isfinite(predictions).all():
        raise PayloadError("predictions contain NaN or inf")
    return predictions
