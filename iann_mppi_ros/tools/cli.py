"""``iann-mppi``: the umbrella command. Each subcommand is one tool with its own ``--help``."""

from __future__ import annotations

import argparse
import sys

from iann_mppi_ros.output_path import EXIT_REFUSED, OutputPathError
from iann_mppi_ros.predictors.weights import WeightsError
from iann_mppi_ros.tools import (
    bag_cli,
    bench,
    data_cli,
    demo,
    eval_compare,
    evaluate,
    multi_vehicle,
    ros_bench,
    train,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iann-mppi",
        description="IANN-MPPI interaction-aware merge planner: tools.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for tool in (demo, multi_vehicle, evaluate, eval_compare, bench, ros_bench, bag_cli, train,
                 data_cli):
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
