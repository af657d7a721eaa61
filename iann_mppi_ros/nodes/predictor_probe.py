"""``predictor_probe``: wait until ``predictor_node`` answers a full-size request warm, then exit.

    predictor_probe --ros-args -p planner_params:=params/planner.yaml [-r predict_batch:=x]

Sends warm-up probes (``PredictBatch.Request.warm_up``) of the planner's own size (K =
``planner.sampling.num_samples``, N = ``planner.num_vehicles``, H = ``planner.prediction_horizon``
of the ``planner_params`` file) through the real service until one answers within the planner's
realtime deadline (``predictor.service_timeout_s``), or ``timeout_s`` passes. Exit 0 once warm,
1 if the service never answered. ``launch/merge.launch.py`` starts sim_node when it exits 0;
``iann-mppi demo`` calls :func:`wait_for_warm_predictor` itself.
"""

from __future__ import annotations

import statistics
import sys
from collections.abc import Sequence
from typing import Any

from rclpy.node import Node

from iann_mppi_ros.core.fallback_predictor import PredictorUnavailable
from iann_mppi_ros.node_config.planner_node import (  # noqa: F401 - here too
    PlannerNodeConfig,
    load_planner_node_config,
)
from iann_mppi_ros.node_config.predictor_probe import ProbeConfig
from iann_mppi_ros.ros.params import read_node_config, run_node
from iann_mppi_ros.ros.service_predictor import (
    ProbeResult,
    ServicePolicy,
    ServicePredictor,
    wait_until_warm,
)

NODE_NAME = "predictor_probe"
EXIT_NOT_WARM = 1


def wait_for_warm_predictor(client: ServicePredictor, config: PlannerNodeConfig,
                            timeout_s: float) -> list[ProbeResult]:
    """Probe at the planner's size until warm (see the module docstring)."""
    planner = config.planner
    return wait_until_warm(client, planner.sampling.num_samples, planner.num_vehicles,
                           planner.prediction_horizon, 1e3 * config.predictor.service_timeout_s,
                           timeout_s)


def describe(results: list[ProbeResult], config: PlannerNodeConfig) -> str:
    planner = config.planner
    last = results[-1]
    warm = last.round_trip_ms <= 1e3 * config.predictor.service_timeout_s
    return (f"predictor {'warm' if warm else 'NOT warm'}: a full-size PredictBatch (K="
            f"{planner.sampling.num_samples}, N={planner.num_vehicles}, H="
            f"{planner.prediction_horizon}) answered in {last.round_trip_ms:.1f} ms "
            f"(server {last.inference_ms:.1f} ms) after {len(results)} probe(s), first "
            f"{results[0].round_trip_ms:.1f} ms, median "
            f"{statistics.median(r.round_trip_ms for r in results):.1f} ms")


class PredictorProbe(Node):
    """Probes in its constructor's caller (:func:`main`); ``finished`` once done."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True,
                         **node_kwargs)
        self.config: ProbeConfig = read_node_config(self, ProbeConfig)
        self.planner_config = load_planner_node_config(self.config.planner_params or None)
        self.exit_code = EXIT_NOT_WARM
        self.finished = False
        client = ServicePredictor(
            self.resolve_service_name(self.config.service_name), context=self.context,
            namespace=self.get_namespace(), node_name=f"{NODE_NAME}_client",
            policy=ServicePolicy("wait", self.config.timeout_s))
        try:
            results = wait_for_warm_predictor(client, self.planner_config, self.config.timeout_s)
        except PredictorUnavailable as err:
            self.get_logger().error(f"predictor did not answer: {err}")
        else:
            self.get_logger().info(describe(results, self.planner_config))
            self.exit_code = 0
        finally:
            client.close()
        self.finished = True


def main(args: Sequence[str] | None = None) -> int:
    return run_node(NODE_NAME, PredictorProbe, args, flush_s=0.0)


if __name__ == "__main__":
    sys.exit(main())
