"""What it would cost for PredictBatch to carry the selected vehicles' histories (a stateless
predictor_node) instead of predictor_node following traffic_state itself.

    .venv/bin/python docs/benchmarks/predict_batch_history_cost.py [repeats]

Measured in process, one thread, at the shipped sizes (K = 1500 candidates, H_pred = 8, N = 5
vehicles, 8 history rows): the request's CDR size and its serialize + deserialize time with
the candidates alone and with the histories appended (ego [8, 4], vehicles [5, 8, 4], sizes
[5, 2]: 202 floats more, the same CDR cost as a float32[] field of their own), and the
student's encoding of one context (what predictor_node computes ahead, as each state
arrives, and a stateless server would compute inside the request, on the round trip). Prints
one JSON line of medians [ms].
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np
import torch
from iann_mppi_msgs.srv import PredictBatch
from rclpy.serialization import deserialize_message, serialize_message

from iann_mppi_ros.nodes.predictor_node import prediction_context, warm_up_observation
from iann_mppi_ros.predictors import make_predictor
from iann_mppi_ros.ros.predict_batch import encode_request

K, H_PRED, N, T = 1500, 8, 5, 8
HISTORY_FLOATS = T * 4 + N * T * 4 + N * 2


def median_ms(run, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(1e3 * (time.perf_counter() - start))
    return statistics.median(times)


def main(repeats: int) -> None:
    torch.set_num_threads(1)
    futures = np.random.default_rng(0).normal(size=(K, H_PRED, 4)).astype(np.float32)
    plain = encode_request(7, list(range(N)), futures)
    with_history = encode_request(7, list(range(N)), futures)
    with_history.ego_futures = np.concatenate(  # the histories' floats, appended
        [futures.ravel(), np.zeros(HISTORY_FLOATS, np.float32)]).tolist()
    sizes = {name: len(serialize_message(r)) for name, r in
             (("plain", plain), ("with_history", with_history))}

    def round_trip(request):
        return lambda: deserialize_message(serialize_message(request), PredictBatch.Request)

    student = make_predictor("student")
    obs = warm_up_observation(np.arange(N), T, 0.3, (4.5, 2.0))
    contexts = [prediction_context(obs, np.arange(N), torch.device("cpu"), 0.3)
                for _ in range(repeats)]
    it = iter(contexts)
    student.encode(contexts[0], torch.device("cpu"))  # warm
    result = {
        "request_bytes": sizes["plain"], "request_bytes_with_history": sizes["with_history"],
        "extra_bytes": sizes["with_history"] - sizes["plain"],
        "cdr_round_trip_ms": median_ms(round_trip(plain), repeats),
        "cdr_round_trip_with_history_ms": median_ms(round_trip(with_history), repeats),
        "student_encode_ms": median_ms(lambda: student.encode(next(it), torch.device("cpu")),
                                       repeats - 1),
    }
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v
                      for k, v in result.items()}))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 50)
