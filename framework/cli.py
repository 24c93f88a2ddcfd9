"""The ``swarmcast`` command. Subcommands import their heavy dependencies only when they run, so
``swarmcast --help`` imports neither lightning nor mlflow.

Example:
    >>> from swarmcast.cli import build_parser
    >>> build_parser().parse_args(["simulate", "--config", "x.yaml"]).command
    'simulate'
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

LIGHTNING_COMMANDS = ("fit", "validate", "test", "predict")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarmcast", description="Control-aware trajectory prediction for DMPC drone swarms.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim = sub.add_parser("simulate", help="simulate DMPC swarms (the oracle) and write a dataset",
                         description="Simulate funnel scenarios with the DMPC oracle, write the dataset "
                         "(TensorDict memmap shards + manifest) and log the oracle's metrics to MLflow. "
                         "Rerunning the same command resumes an interrupted run.")
    sim.add_argument("--config", required=True, help="recipe YAML, e.g. recipes/tiny/simulate.yaml")
    sim.add_argument("--out", help="dataset folder (default: the recipe's output_dir)")
    sim.add_argument("--seed", type=int, help="base seed (scenario seeds derive from it)")
    sim.add_argument("--scenarios", type=int, help="number of training scenarios (first split)")
    sim.add_argument("--steps", type=int, help="steps per episode (150 = 30 s)")
    sim.add_argument("--devices", type=int, help="ranks to shard scenarios over (Lightning devices)")
    sim.add_argument("--strategy", help="Lightning strategy, e.g. ddp")
    sim.add_argument("--backend", help="QP backend: piqp, clarabel, qpth or condensed")
    sim.add_argument("--tracking-uri", help="MLflow tracking URI (default sqlite:///runs/mlflow.db)")
    sim.add_argument("--no-progress", action="store_true", help="hide progress bars")
    for name in LIGHTNING_COMMANDS:
        sub.add_parser(name, help=f"Lightning {name} of a predictor recipe (see `swarmcast {name} --help`)",
                       add_help=False)
    plugins = sub.add_parser("plugins", help="list registered plugins (predictors, controllers, channels)")
    plugins_sub = plugins.add_subparsers(dest="plugins_command", metavar="ACTION")
    lst = plugins_sub.add_parser("list", help="name, kind, distribution, version and load status")
    lst.add_argument("--kind", action="append", choices=["predictors", "controllers", "channels"])
    return parser


def _simulate(args: argparse.Namespace) -> int:
    from swarmcast.config import ConfigError
    from swarmcast.data.manifest import DatasetError
    from swarmcast.simulation import load_simulate_config

    try:
        cfg = load_simulate_config(args.config, out=args.out, seed=args.seed, scenarios=args.scenarios,
                                   steps=args.steps)
    except ConfigError as err:
        print(f"swarmcast simulate: config error: {err}", file=sys.stderr)
        return 2
    if args.devices is not None:
        cfg.trainer.devices = args.devices
    if args.strategy is not None:
        cfg.trainer.strategy = args.strategy
    if args.backend is not None:
        from swarmcast.qp.solve import BACKENDS

        if args.backend not in BACKENDS:
            print(f"swarmcast simulate: --backend must be one of {list(BACKENDS)}", file=sys.stderr)
            return 2
        cfg.simulation.backend = args.backend
    if args.tracking_uri is not None:
        cfg.tracking.uri = args.tracking_uri
    from swarmcast.tasks.simulate_job import run_simulate

    try:
        result = run_simulate(cfg, show_progress=not args.no_progress)
    except (ConfigError, DatasetError) as err:
        print(f"swarmcast simulate: {err}", file=sys.stderr)
        return 2
    if result is None:
        return 0
    if result.already_complete:
        print(f"dataset {result.dataset} is already complete for this config (hash "
              f"{result.manifest['config_hash']}); nothing to do. Use --out for a new dataset.")
        return 0
    print(format_simulate_summary(result))
    return 0


def format_simulate_summary(result) -> str:
    from swarmcast.tracking import default_tracking_uri

    lines = [f"dataset: {result.dataset.resolve()}  (manifest.json, shards/)"]
    for split, summary in result.metrics.items():
        lines.append(
            f"[{split}] episodes {int(summary['episode/count'])}, success {summary['episode/success_rate']:.0%}, "
            f"collisions {int(summary['safety/collisions'])}, QP failures {int(summary['episode/qp_failures'])}, "
            f"total cost {summary['cost/total']:.3f}e5 (migration {summary['cost/migration']:.3f}, "
            f"effort {summary['cost/effort']:.3f}, cohesion {summary['cost/cohesion']:.3f}, safe-agent "
            f"{summary['cost/safe_agent']:.4f}, safe-obs {summary['cost/safe_obstacle']:.4f}), distances "
            f"min/avg/max {summary['distance/min_distance']:.3f}/{summary['distance/avg_distance']:.3f}/"
            f"{summary['distance/max_distance']:.3f} m, min obstacle {summary['distance/min_obstacle_distance']:.3f} m")
    if result.report_dir is not None:
        lines.append(f"plots and config: {result.report_dir.resolve()}")
    if result.run_id is not None:
        uri = result.tracking_uri or default_tracking_uri()
        lines.append(f"MLflow run {result.run_id} in {uri}; browse with: mlflow ui --backend-store-uri {uri}")
    return "\n".join(lines)


def _plugins(args: argparse.Namespace) -> int:
    from swarmcast.plugins_cli import list_plugins

    print(list_plugins(args.kind))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    # Small batched factorisations (the QP solvers) run several times slower with 2 intra-op threads
    # than with 1 on small CPUs; scale out with ranks instead. Set OMP_NUM_THREADS to override.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in LIGHTNING_COMMANDS:
        from swarmcast.tasks.lightning_cli import main as lightning_main

        return lightning_main(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "simulate":
        return _simulate(args)
    if args.command == "plugins":
        if args.plugins_command != "list":
            parser.parse_args(["plugins", "--help"])
        return _plugins(args)
    parser.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())
