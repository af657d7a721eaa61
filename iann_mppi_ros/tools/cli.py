"""``iann-mppi``: the umbrella command. Each subcommand is one tool with its own ``--help``."""

from __future__ import annotations

import argparse
import sys

from iann_mppi_ros.output_path import EXIT_REFUSED, OutputPathError
from iann_mppi_ros.predictors.weights import WeightsError
from iann_mppi_ros.tools import bag_cli
from iann_mppi_ros.tools.bench import ros as ros_bench
from iann_mppi_ros.tools.bench import step as bench
from iann_mppi_ros.tools.data import cli as data_cli
from iann_mppi_ros.tools.data import train
from iann_mppi_ros.tools.eval import compare as eval_compare
from iann_mppi_ros.tools.eval import evaluate, response_probe
from iann_mppi_ros.tools.stack import demo, multi_vehicle


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iann-mppi",
        description="IANN-MPPI interaction-aware merge planner: tools.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for tool in (demo, multi_vehicle, evaluate, eval_compare, response_probe, bench, ros_bench,
                 bag_cli, train, data_cli):
        tool.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (OutputPathError, WeightsError) as err:
        # The output-path policy and unusable weights, for every subcommand: one line, exit 2.
        print(f"iann-mppi {args.command}: error: {err}", file=sys.stderr)
        return EXIT_REFUSED


if __name__ == "__main__":
    sys.exit(main())
