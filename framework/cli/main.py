"""The ``swarmcast`` command. Subcommands import their heavy dependencies only when they run, so
``swarmcast --help`` imports neither lightning nor mlflow.

Example:
    >>> from swarmcast.cli.main import build_parser
    >>> build_parser().parse_args(["simulate", "--config", "x.yaml"]).command
    'simulate'
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

LIGHTNING_COMMANDS = ("fit", "validate", "test", "predict")


def build_parser() -> argparse.ArgumentParser:
    from swarmcast.cli.plugins import EXIT_HELP  # the registry only: no torch

    parser = argparse.ArgumentParser(
        prog="swarmcast", description="Control-aware trajectory prediction for DMPC drone swarms.",
        epilog="A recipe, dataset, plugin or checkpoint problem is one line on stderr (exit status 2); "
        "--traceback (anywhere on the line, or SWARMCAST_TRACEBACK=1) shows the Python traceback instead.")
    parser.add_argument("--traceback", action="store_true",
                        help="show the Python traceback of an error instead of its one-line message")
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
    _common(sim)
    for name in LIGHTNING_COMMANDS:
        sub.add_parser(name, help=f"Lightning {name} of a predictor recipe (see `swarmcast {name} --help`)",
                       add_help=False)
    sweep = sub.add_parser("sweep", help="closed-loop evaluation of every cell of a sweep recipe (MLflow parent + "
                           "children)", description="Run (or resume) a sweep: one ClosedLoopEval per cell on the "
                           "same test seeds, one MLflow parent run with a child per cell.")
    sweep.add_argument("--config", required=True, help="sweep recipe, e.g. recipes/small/sweeps/table1.yaml")
    sweep.add_argument("--devices", type=int, help="ranks to shard scenarios over (Lightning devices)")
    sweep.add_argument("--strategy", help="Lightning strategy, e.g. ddp")
    sweep.add_argument("--runs", help="runs folder holding mlflow.db (default: runs)")
    sweep.add_argument("--rows", help="comma-separated grid rows to fly (e.g. the control row, which needs no "
                       "training); default: every row")
    _common(sweep)
    tables = sub.add_parser("tables", help="rebuild the paper's tables from the MLflow runs of the sweeps")
    tables.add_argument("--preset", help="preset whose sweeps to tabulate (tiny, small, paper, small-compact; "
                        "default tiny, or any preset with --sweep)")
    tables.add_argument("--sweep", help="one sweep by name (any sweep recipe's `sweep:`), from its records")
    tables.add_argument("--runs", default="runs", help="runs folder holding mlflow.db")
    tables.add_argument("--format", choices=["markdown", "latex"], default="markdown")
    tables.add_argument("--latex", dest="format", action="store_const", const="latex", help="same as --format latex")
    tables.add_argument("--out", help="folder for tables.md and tables.tex (default runs/report/<preset>; with "
                        "--sweep only where --out is given)")
    rep = sub.add_parser("reproduce", help="dataset → training of every row → closed loop → sweeps → tables",
                         description="The whole paper pipeline for one preset, skipping work already done.")
    rep.add_argument("--preset", choices=["tiny", "small", "paper", "benchmark"], default="tiny",
                     help="benchmark: the small preset's weights on 64 stratified test scenarios, the sweeps past "
                          "the breaking point with their control rows, the frontier")
    rep.add_argument("--sweeps", help="comma-separated subset of table1,latent,frequency,packet_loss,noise "
                                      "(benchmark: table1,rate,loss,burst,delay,bits)")
    rep.add_argument("--runs", default="runs", help="runs folder holding mlflow.db")
    rep.add_argument("--seeds", type=int, nargs="+", default=[0],
                     help="training seeds: every Table I row is trained with each (the other sweeps use the first)")
    rep.add_argument("--variant", help="a regime variant of the preset: recipes/<preset>/variants/<V>/ (e.g. compact)")
    rep.add_argument("--check", action="store_true",
                     help="exit 1 unless Table I's message rows fly with 0 collisions within 10%% of the oracle")
    _common(rep)
    bench = sub.add_parser("bench", help="time the QP solve, a closed-loop step and a KKT training step on the "
                           "CPU (and a GPU beside it)",
                           description="One table of the hot paths: condensed QP forward and forward+backward, a "
                           "closed-loop env step, one KKT training step; CPU always, CUDA beside it with "
                           "--device cuda (the same run).")
    bench.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="also time on this device")
    bench.add_argument("--size", choices=["tiny", "full"], default="full",
                       help="full: 1400 QPs and 50 scenarios (under 5 minutes); tiny: a CI smoke run")
    bench.add_argument("--out", help="also write the numbers to this JSON file")
    plugins = sub.add_parser("plugins", help="list registered plugins (predictors, controllers, channels)")
    plugins_sub = plugins.add_subparsers(dest="plugins_command", metavar="ACTION")
    lst = plugins_sub.add_parser("list", help="name, kind, distribution, version and load status",
                                 description="Every registered plugin, loaded and checked against its contract. "
                                 + EXIT_HELP)
    lst.add_argument("--kind", action="append", choices=["predictors", "controllers", "channels"])
    return parser


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tracker", choices=["mlflow", "wandb"],
                        help="experiment tracker (default mlflow; wandb needs pip install 'swarmcast[wandb]', offline "
                        "unless WANDB_MODE says otherwise); also SWARMCAST_TRACKER")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the libraries' own output too")


def _apply_common(args: argparse.Namespace) -> None:
    from swarmcast.core.output import quiet_libraries, set_verbose
    from swarmcast.core.tracking import set_tracker

    if getattr(args, "verbose", False):
        set_verbose(True)
    quiet_libraries()  # before MLflow is imported: it reads its log level then
    set_tracker(getattr(args, "tracker", None))


def user_errors() -> tuple[type[Exception], ...]:
    """The errors that are the user's to fix (recipe, plugin, checkpoint, dataset): one line, exit 2.
    ``DatasetError`` only if its module was imported (else none was raised; importing it costs torch)."""
    from swarmcast.core.config import ConfigError

    manifest = sys.modules.get("swarmcast.data.manifest")
    return (ConfigError,) if manifest is None else (ConfigError, manifest.DatasetError)


def _simulate(args: argparse.Namespace) -> int:
    from swarmcast.data.simulate_config import check_output_dir, load_simulate_config

    cfg = load_simulate_config(args.config, out=args.out, seed=args.seed, scenarios=args.scenarios,
                               steps=args.steps)
    preflight_plugins(args.config)
    check_output_dir(cfg.output_dir, "--out" if args.out is not None else f"{args.config}: output_dir")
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
    from swarmcast.data.simulate import run_simulate

    result = run_simulate(cfg, show_progress=not args.no_progress, source=args.config)
    if result is None:
        return 0
    if result.already_complete:
        print(f"dataset {result.dataset} is already complete for this config (hash "
              f"{result.manifest['config_hash']}); nothing to do. Use --out for a new dataset.")
        return 0
    print(format_simulate_summary(result, runs_dir=cfg.tracking.runs_dir))
    return 0


def format_simulate_summary(result, runs_dir: str = "runs") -> str:
    from swarmcast.core.tracking import default_tracking_uri, tracker_backend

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
    if result.run_id is not None and tracker_backend() == "wandb":  # the run line names the tracker used
        runs = os.path.abspath(runs_dir)
        lines.append(f"W&B run {result.run_id} in {runs}/wandb (offline unless WANDB_MODE says otherwise); upload "
                     f"with: wandb sync {runs}/wandb/offline-run-*")
    elif result.run_id is not None:
        uri = result.tracking_uri or default_tracking_uri()
        lines.append(f"MLflow run {result.run_id} in {uri}; browse with: mlflow ui --backend-store-uri {uri}")
    return "\n".join(lines)


def _sweep(args: argparse.Namespace) -> int:
    from swarmcast.experiments.sweeps import load_sweep, run_sweep

    cfg = load_sweep(args.config, [r.strip() for r in args.rows.split(",")] if args.rows else None)
    preflight_plugins(args.config)
    cfg.devices = args.devices or cfg.devices
    cfg.strategy = args.strategy or cfg.strategy
    cfg.runs_dir = args.runs or cfg.runs_dir
    try:
        results = run_sweep(cfg)
    except FileNotFoundError as err:
        print(f"swarmcast sweep: {err}", file=sys.stderr)
        return 2
    from swarmcast.experiments.tables import sweep_table

    print(sweep_table(cfg.runs_dir, cfg.sweep, cfg.preset))
    print(f"\n{len(results)} cells; reports in {cfg.output_dir}/{cfg.sweep}/report; MLflow UI: "
          f"mlflow ui --backend-store-uri sqlite:///{os.path.abspath(cfg.runs_dir)}/mlflow.db")
    return 0


def _tables(args: argparse.Namespace) -> int:
    from swarmcast.experiments.tables import build_tables, latest_records, sweep_table

    if args.sweep:
        print(sweep_table(args.runs, args.sweep, args.preset, args.format))
        if args.out and latest_records(args.runs, args.preset, args.sweep):
            from swarmcast.core.files import atomic_write_text  # each replaced whole (a sibling, then a rename)

            for name, fmt in (("tables.md", "markdown"), ("tables.tex", "latex")):
                atomic_write_text(Path(args.out) / name, sweep_table(args.runs, args.sweep, args.preset, fmt) + "\n")
            print(f"\nwritten: {Path(args.out) / 'tables.md'}, {Path(args.out) / 'tables.tex'}")
        return 0
    preset = args.preset or "tiny"
    print(build_tables(args.runs, preset, args.out or os.path.join(args.runs, "report", preset), args.format))
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from swarmcast.experiments.reproduce import reproduce, sweep_order

    known = sweep_order(args.preset)
    sweeps = tuple(s.strip() for s in args.sweeps.split(",")) if args.sweeps else known
    unknown = [s for s in sweeps if s not in known]
    if unknown:
        print(f"swarmcast reproduce: unknown sweeps {unknown} for --preset {args.preset}; known: {', '.join(known)}",
              file=sys.stderr)
        return 2
    preflight_plugins(*_preset_recipes(args.preset))
    try:
        report, claim_holds = reproduce(args.preset, sweeps, args.runs, seeds=tuple(args.seeds),
                                        variant=args.variant)
    except FileNotFoundError as err:
        print(f"swarmcast reproduce: {err}", file=sys.stderr)
        return 2
    runs = os.path.abspath(args.runs)
    print(report)
    name = args.preset if args.variant is None else f"{args.preset}-{args.variant}"
    print(f"\nreport folder: {runs}/report/{name}  (tables.md, tables.tex, figures, GIFs)")
    from swarmcast.core.tracking import tracker_backend

    if tracker_backend() == "wandb":
        print(f"W&B runs:      {runs}/wandb (offline unless WANDB_MODE says otherwise); upload with: "
              f"wandb sync {runs}/wandb/offline-run-*")
    else:
        print(f"MLflow UI:     mlflow ui --backend-store-uri sqlite:///{runs}/mlflow.db   then open http://127.0.0.1:5000")
    if args.check and not claim_holds:
        print("swarmcast reproduce --check: the message rows do not hold the claim (line above Table I's "
              "folder); see the report", file=sys.stderr)
        return 1
    return 0


def preflight_plugins(*recipes: str | os.PathLike) -> None:
    """Every plugin the recipes will build checked against its contract, channels built on a two-scenario
    batch, before any data is set up (:mod:`swarmcast.core.preflight`; a problem is one line, exit 2)."""
    from swarmcast.core.preflight import preflight

    preflight(*recipes, built_checks={"channels": _check_channel})


def _check_channel(cls: type, init_args: dict) -> None:
    try:
        cls(**init_args)
    except Exception:  # a rejected argument: its builder says so, naming the recipe's field
        return
    import logging

    import torch

    from swarmcast.testing import check_channel

    torchrl, level = logging.getLogger("torchrl"), logging.getLogger("torchrl").level
    torchrl.setLevel(logging.WARNING)  # its "check_env_specs succeeded!" is our check's, not the command's
    try:
        with torch.random.fork_rng(devices=[]):  # the check seeds the global RNG; the command's own draws stay
            check_channel(cls, init_args)
    finally:
        torchrl.setLevel(level)


def _preset_recipes(preset: str) -> list[Path]:
    from swarmcast.experiments.reproduce import TRAINS_WITH, recipes_dir

    folders = [recipes_dir(preset), *([recipes_dir(TRAINS_WITH[preset])] if preset in TRAINS_WITH else [])]
    return sorted(path for folder in folders for path in folder.rglob("*.yaml"))


def _plugins(args: argparse.Namespace) -> int:
    from swarmcast.cli.plugins import print_plugins

    return print_plugins(args.kind)  # 1 if one is broken, like python -m swarmcast.cli.plugins


def main(argv: Sequence[str] | None = None) -> int:
    """``swarmcast ...``: the command's exit code; Ctrl-C and SIGTERM end it with one line (130 / 143),
    its tracking runs closed as ``KILLED``, its finished work kept for a rerun to resume."""
    from swarmcast.core.signals import Terminated, stop_behind, terminate_as_exception

    previous = terminate_as_exception()
    command = next(iter(sys.argv[1:] if argv is None else argv), "")
    try:
        try:
            return _main(argv)
        except Exception as error:  # a cleanup that failed while a stop unwound: the stop, not a traceback
            stop = stop_behind(error)
            if stop is None:
                raise
            raise stop from None
    except (KeyboardInterrupt, Terminated) as stop:
        why = "interrupted" if isinstance(stop, KeyboardInterrupt) else str(stop)
        print(f"swarmcast {command}: {why}; rerun the same command to resume", file=sys.stderr)
        return 130 if isinstance(stop, KeyboardInterrupt) else 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None = None) -> int:
    # Small batched factorisations (the QP solvers) run several times slower with 2 intra-op threads
    # than with 1 on small CPUs; scale out with ranks instead. Set OMP_NUM_THREADS to override.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Tensors of 2 MiB and more get transparent huge pages (torch's CPU allocator reads this before its
    # first allocation): a closed-loop step allocates many of 5-40 MB, each of which otherwise costs a
    # page fault per 4 KiB page (docs/dmpc.md §8.2). Set THP_MEM_ALLOC_ENABLE=0 to override.
    os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")
    from swarmcast.core.registry import PluginLoadWarning

    # The registry warns of a broken plugin just before the PluginError it raises: the error is the one line.
    warnings.filterwarnings("ignore", category=PluginLoadWarning)
    argv = list(sys.argv[1:] if argv is None else argv)
    show_traceback = "--traceback" in argv or os.environ.get("SWARMCAST_TRACEBACK", "") not in ("", "0")
    argv = [a for a in argv if a != "--traceback"]
    command = argv[0] if argv and not argv[0].startswith("-") else "error"
    try:
        return _dispatch(argv)
    except user_errors() as err:
        if show_traceback:
            raise
        print(f"swarmcast {command}: {err}", file=sys.stderr)
        return 2


def _lightning(argv: list[str]) -> int:
    """``swarmcast fit|validate|test|predict``: a training recipe's LightningCLI, or the closed-loop one for
    recipes marked ``__task__: closed_loop`` (only ``test``)."""
    from swarmcast.core.lightning_cli import lightning_args

    args, task, recipe = lightning_args(argv)
    if task == "closed_loop":
        if args and args[0] != "test":
            raise SystemExit(f"swarmcast {args[0]}: closed-loop recipes run with `swarmcast test`")
        from swarmcast.eval.cli import ClosedLoopCLI, check_recipe_keys

        if recipe:
            check_recipe_keys(recipe)
            preflight_plugins(recipe)

        ClosedLoopCLI(args=args)
        return 0
    if task is not None:
        raise SystemExit(f"unknown recipe __task__ {task!r} (known: closed_loop)")
    from swarmcast.train.cli import SwarmcastCLI

    SwarmcastCLI(args=args, recipe=recipe)
    return 0


def _dispatch(argv: list[str]) -> int:
    """Run one command; the user's errors propagate to :func:`main`, which prints them in one line."""
    if argv and argv[0] in LIGHTNING_COMMANDS:
        from swarmcast.core.tracking import set_tracker

        if "--tracker" in argv[:-1]:  # ours, not Lightning's: choose the tracker, then drop it
            at = argv.index("--tracker")
            set_tracker(argv[at + 1])
            argv = argv[:at] + argv[at + 2:]
        return _lightning(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    _apply_common(args)
    if args.command == "simulate":
        return _simulate(args)
    if args.command == "sweep":
        return _sweep(args)
    if args.command == "tables":
        return _tables(args)
    if args.command == "reproduce":
        return _reproduce(args)
    if args.command == "bench":
        from swarmcast.experiments.bench import run_bench

        run_bench(args.device, args.size, args.out)
        return 0
    if args.command == "plugins":
        if args.plugins_command != "list":
            parser.parse_args(["plugins", "--help"])
        return _plugins(args)
    parser.print_help()
    return 0


if __name__ == "__main__":
    sys.exit(main())
