"""Sweeps: many closed-loop cells on the same test seeds, one MLflow parent run, one child per cell.

A sweep recipe (``recipes/<preset>/sweeps/*.yaml``)::

    sweep: packet_loss            # which paper table it fills (see swarmcast.experiments.paper)
    preset: small
    dataset: ${cwd}/datasets/small      # the scenarios (its test split); paths are relative to this file
    scenarios_per_batch: 8
    output_dir: ${cwd}/runs/eval/small  # cells: <output_dir>/cells/<cell hash>/, reports: <output_dir>/<sweep>/
    defaults: {row: "Fused + KKT", recipe: ../vae_eg_kkt.yaml}   # ClosedLoopEval args
    cells:
      - {label: "1/2", tags: {p_loss: "0.5"}, channels: [{class_path: Lossy, init_args: {p_loss: 0.5}}]}

Each cell is ``defaults`` deep-merged with the cell (minus ``label``) and run by
``trainer.test(ClosedLoopEval(...), ScenarioDataModule(...))`` under an ``MLFlowLogger`` whose run is
a child of the sweep's parent run (MLflow: tag ``mlflow.parentRunId``; W&B: the sweep is a group and
each cell a job type), tagged with sweep, cell, row, predictor, controller, L, period, p_loss,
noise, seed, dataset hash, git sha and ``plugin.<Name>`` versions. A cell whose summary already
holds the same cell hash (same recipe, weights, channel, controller, noise, scenarios, dataset) is skipped, so an
interrupted sweep resumes; a half-finished cell resumes per episode.

Example:
    >>> from swarmcast.experiments.sweeps import SweepConfig
    >>> SweepConfig(sweep="table1", dataset="datasets/tiny").scenarios_per_batch
    8
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import difflib
import json
import re
from pathlib import Path
from typing import Any, Literal

import lightning as L

from swarmcast.core.config import ConfigError, from_mapping
from swarmcast.core.contracts import message_codec
from swarmcast.core.files import atomic_write_text
from swarmcast.core.fingerprint import code_fingerprint
from swarmcast.core.output import is_verbose, quiet_libraries
from swarmcast.core.recipes import deep_merge, load_recipe
from swarmcast.core.registry import instantiate
from swarmcast.core.signals import lightning_interrupted
from swarmcast.core.tracking import (
    git_commit,
    git_sha,
    lightning_logger,
    save_figure,
    set_tracker,
    tracked_run,
    tracker_backend,
)
from swarmcast.eval.episodes import read_json_file
from swarmcast.eval.summary import prediction_errors
from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule, eval_arguments
from swarmcast.sim.bezier import PlanLayout
from swarmcast.sim.plotting import animate_episode, distance_comparison, distances_per_method, error_vs_horizon
from swarmcast.sim.quantize import bits_per_second


@dataclasses.dataclass
class SweepConfig:
    """One sweep recipe (see the module docstring)."""

    sweep: str
    dataset: str
    preset: str = "custom"
    split: str = "test"
    scenarios_per_batch: int = 8
    max_scenarios: int | None = None
    output_dir: str = "runs/eval"
    runs_dir: str = "runs"
    experiment: str = "swarmcast-eval"
    defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    cells: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    devices: int = 1
    strategy: str = "auto"
    train_seed: int = 0  # the training seed of the recipes' weights (tables group runs by it)
    tracker: Literal["mlflow", "wandb"] | None = None  # None: --tracker / SWARMCAST_TRACKER / mlflow
    rows: list[dict[str, Any]] = dataclasses.field(default_factory=list)  # a grid: rows × points
    points: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    axis: str = ""  # the grid's axis (rate, loss, burst, delay, bits), tagged on its cells
    control: str | None = None  # the grid row every other row is paired with, point by point
    only_rows: list[str] | None = None  # fly only these grid rows (e.g. the control row, before any training)

    def __post_init__(self) -> None:
        if self.rows or self.points:
            self.cells = [*self.cells, *grid_cells(self)]

    def validate(self) -> None:
        if self.scenarios_per_batch < 1:
            raise ValueError(f"scenarios_per_batch must be >= 1 (scenarios flown in one env batch), got "
                             f"{self.scenarios_per_batch}")
        if bool(self.rows) != bool(self.points):
            raise ValueError(f"sweep {self.sweep}: a grid needs both rows and points (got {len(self.rows)} rows, "
                             f"{len(self.points)} points)")
        unknown = sorted(set(self.only_rows or []) - {str(r.get("label")) for r in self.rows})
        if unknown:
            raise ValueError(f"sweep {self.sweep}: rows {unknown} are not rows of its grid "
                             f"{[r.get('label') for r in self.rows]}")
        if self.control is not None and self.control not in [str(r.get("label")) for r in self.rows]:
            raise ValueError(f"sweep {self.sweep}: control {self.control!r} is not the label of one of its rows "
                             f"{[r.get('label') for r in self.rows]}")
        if not self.cells:
            raise ValueError(f"sweep {self.sweep}: cells must list at least one cell")
        labels = [str(c.get("label", "")) for c in self.cells]
        if any(not label for label in labels):
            raise ValueError(f"sweep {self.sweep}: every cell needs a label (the table's row name)")
        if len(set(labels)) != len(labels):
            raise ValueError(f"sweep {self.sweep}: cell labels must be unique, got {labels}")


#: The separator of a grid cell's label: ``"<row> @ <point>"``.
GRID_SEPARATOR = " @ "


def grid_label(row: str, point: str) -> str:
    """A grid cell's label: ``"<row> @ <point>"``, or the row alone for a point labelled ``""``."""
    return f"{row}{GRID_SEPARATOR}{point}" if point else row


def grid_cells(cfg: SweepConfig) -> list[dict[str, Any]]:
    """The cells of a grid sweep: every row at every point, point by point.

    A row (``{label, control?, recipe | predictor, ...}``) and a point (``{label, channels?, noise?,
    bits?, reference?, tags?}``) are ``ClosedLoopEval`` arguments; the cell is their deep merge
    (the row wins), labelled ``"<row> @ <point>"`` (:func:`grid_label`) and tagged ``row``, ``point``, ``axis``, and
    ``control: "true"`` for the control row or ``control_of: "<control> @ <point>"`` for the others
    (the cell its paired differences are taken against). A point marked ``reference`` is the sweep's
    ideal channel: its cells are tagged ``ideal: "true"`` and its control cell is the sweep's reference.
    A row may list ``only_points`` (point labels): e.g. a sensing-only row, the same at every point.

    >>> cfg = SweepConfig(sweep="rate", dataset="d", axis="rate", control="Oracle",
    ...                   rows=[{"label": "Oracle", "predictor": {"class_path": "Oracle"}},
    ...                         {"label": "EG", "recipe": "eg.yaml"}],
    ...                   points=[{"label": "1", "reference": True},
    ...                           {"label": "4", "channels": [{"class_path": "Periodic"}]}])
    >>> [c["label"] for c in cfg.cells]
    ['Oracle @ 1', 'EG @ 1', 'Oracle @ 4', 'EG @ 4']
    >>> cfg.cells[3]["tags"]["control_of"], cfg.cells[2]["tags"]["control"]
    ('Oracle @ 4', 'true')
    """
    cells = []
    for point in cfg.points:
        p_label = str(point.get("label", ""))
        p_body = {k: v for k, v in point.items() if k not in ("label", "reference")}
        for row in cfg.rows:
            r_label = str(row.get("label", ""))
            if "only_points" in row and p_label not in [str(x) for x in row["only_points"]]:
                continue
            if cfg.only_rows is not None and r_label not in cfg.only_rows:
                continue
            r_body = {k: v for k, v in row.items() if k not in ("label", "control", "only_points")}
            cell = deep_merge(p_body, r_body)
            tags = {**(p_body.get("tags") or {}), **(r_body.get("tags") or {}), "row": r_label, "point": p_label,
                    "axis": cfg.axis or cfg.sweep}
            if point.get("reference"):
                tags["ideal"] = "true"
            if cfg.control is not None:
                if r_label == cfg.control:
                    tags["control"] = "true"
                else:
                    tags["control_of"] = grid_label(cfg.control, p_label)
            if point.get("reference") and r_label == cfg.control:
                cell["reference"] = True  # the tables' oracle: totals are divided by this cell's
            cell.update(label=grid_label(r_label, p_label), row=r_label, tags=tags)
            cells.append(cell)
    return cells


def load_sweep(path: str | Path, only_rows: list[str] | None = None) -> SweepConfig:
    """The sweep recipe at ``path`` (``only_rows``: fly only these grid rows); every problem is a
    :class:`ConfigError` naming the file."""
    recipe = load_recipe(path)
    if only_rows is not None:
        recipe["only_rows"] = list(only_rows)
    try:
        cfg = from_mapping(SweepConfig, recipe)
        cfg.validate()
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from err
    check_cell_keys(cfg, str(path))
    return cfg


#: What a cell takes besides the ``ClosedLoopEval`` arguments.
CELL_KEYS = ("label", "reference")


def check_cell_keys(cfg: SweepConfig, where: str) -> None:
    """One :class:`ConfigError` naming ``where`` (the sweep file), the cell (or ``defaults``), the
    unknown key, a close name and every valid key, for a key that is no ``ClosedLoopEval`` argument.

    >>> cfg = SweepConfig(sweep="s", dataset="d", cells=[{"label": "A", "predictor": {}, "contoller": {}}])
    >>> try:
    ...     check_cell_keys(cfg, "s.yaml")
    ... except ConfigError as err:
    ...     print(str(err)[:71])
    s.yaml: cell 'A': unknown key 'contoller' (did you mean 'controller'?);
    """
    valid = [*CELL_KEYS, *eval_arguments()]
    for name, keys in [("defaults", list(cfg.defaults)), *((f"cell {str(c.get('label'))!r}", list(c))
                                                           for c in cfg.cells)]:
        for key in keys:
            if key not in valid:
                close = difflib.get_close_matches(str(key), valid, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ConfigError(f"{where}: {name}: unknown key {key!r}{hint}; valid keys: {', '.join(valid)}")


def slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_") or "cell"


def cell_args(cfg: SweepConfig, cell: dict[str, Any]) -> dict[str, Any]:
    """The ``ClosedLoopEval`` arguments of one cell (``defaults`` ⊕ cell) with its tags; the output
    folder is set by :func:`run_sweep` from the cell hash."""

    body = {k: v for k, v in cell.items() if k not in ("label", "reference")}
    args = deep_merge(cfg.defaults, body)
    label = str(cell["label"])
    args.setdefault("row", label)
    args["tags"] = {"sweep": cfg.sweep, "preset": cfg.preset, "cell": label, **(args.get("tags") or {})}
    if cell.get("reference"):
        args["tags"]["reference"] = "true"  # the oracle: tables divide every total by this cell's
    return args


def _cell_tags(args: dict[str, Any], module: Any, dataset_hash: str, seed: int) -> dict[str, str]:
    """Run tags of one cell: the row, the predictor and its message size, the training loss, the
    controller (class name), each channel by its own ``class_path`` and ``init_args`` and its arguments
    as built (``channel.<arg>``, the dataset's regime included), noise, seed, provenance and every
    plugin's distribution (``plugin.<Name>``)."""

    channels = module.channel_specs(module._sim_config())
    predictor = module.build_predictor()
    inner = getattr(predictor, "predictor", predictor)  # the closed-loop wrapper's predictor
    codec = message_codec(inner)
    recipe = load_recipe(args["recipe"]) if args.get("recipe") else {}
    trained_with = "kkt" if float((recipe.get("model") or {}).get("kkt_beta", 0) or 0) > 0 else (
        "l2" if recipe else "none")
    tags = {**{k: str(v) for k, v in (args.get("tags") or {}).items()},
            "row": str(args["row"]), "predictor": type(inner).__name__, "controller": module.controller_name,
            "latent_dim": str(codec.latent_dim) if codec is not None else "", "loss": trained_with,
            "noise": str(module.sigma(module._sim_config())),
            "channel": "+".join(_describe(spec) for spec in channels),
            "seed": str(seed), "dataset_hash": dataset_hash, "git_sha": git_sha(), "code": module.code(),
            "job": "closed_loop_eval", **module.plugin_tags()}
    for name, value in module.channel_tags().items():
        tags.setdefault(name, value)
    tags.setdefault("bits_per_second", f"{link_bits_per_second(module, predictor, channels):g}")
    return tags


def link_bits_per_second(module: Any, predictor: Any, channels: list[dict[str, Any]]) -> float:
    """Bits per second on one directed link of a cell: numbers per message × bits per number ×
    transmissions per second (the frontier's x-axis, :func:`swarmcast.sim.quantize.bits_per_second`).

    A codec's message is its ``latent_dim`` numbers at the cell's ``bits`` (float32 when unset); a
    plan message (no codec) is the ``P × 3`` plan numbers at its channel's ``bits``, plus the 3 float32
    numbers of the sender's position when quantized. Transmissions per second: ``1/dt`` × each
    channel's ``transmissions_per_step`` (Periodic: ``1/period``)."""
    inner = getattr(predictor, "predictor", predictor)
    codec = message_codec(inner)
    built = [instantiate(spec, "channels", where="channels") for spec in channels if spec.get("class_path")]
    rate = 1.0 / float(module._sim_config().model.dt)
    for channel in built:
        rate *= float(getattr(channel, "transmissions_per_step", 1.0))
    if codec is not None:
        return bits_per_second(int(codec.latent_dim), getattr(module.hparams, "bits", None), rate)
    horizon = PlanLayout().horizon
    bits = next((getattr(c, "bits", None) for c in built if getattr(c, "bits", None) is not None), None)
    extra = 0.0 if bits is None else bits_per_second(3, None, rate)  # the float32 sender position
    return bits_per_second(3 * horizon, bits, rate) + extra


def _describe(spec: dict[str, Any]) -> str:
    args = ", ".join(f"{k}={v}" for k, v in (spec.get("init_args") or {}).items())
    return f"{spec.get('class_path') or 'dataset channel'}({args})"


def run_sweep(cfg: SweepConfig, show_progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) every cell; returns ``[{"label", "metrics", "tags", "skipped"}]`` in cell order."""


    quiet_libraries()

    set_tracker(cfg.tracker)
    backend = tracker_backend()  # a tracker that is not installed fails here, before any work
    datamodule = ScenarioDataModule(cfg.dataset, cfg.split, cfg.scenarios_per_batch, cfg.max_scenarios)
    datamodule.setup("test")
    seed = int(datamodule.sim_config.simulation.seed)
    check_cell_keys(cfg, f"sweep {cfg.sweep}")
    modules, all_args = [], []
    for cell in cfg.cells:  # build every cell first: a bad cell fails before any work is done
        args = cell_args(cfg, cell)
        try:
            module = ClosedLoopEval(**args)
            module.prepare(datamodule)
        except (TypeError, ValueError) as err:  # ConfigError, CheckpointError, PluginError, DatasetError
            raise ConfigError(f"sweep {cfg.sweep}, cell {cell['label']!r}: {err}") from err
        # Content-addressed: the same cell in two sweeps (e.g. Table I's fused KKT row and the L = 24
        # cell) is simulated once.
        args["output_dir"] = str(Path(cfg.output_dir) / "cells" / module.cell_hash()[:16])
        module.hparams.output_dir = args["output_dir"]
        modules.append(module)
        all_args.append(args)
    sim = datamodule.sim_config
    regime = modules[0].dataset_regime(sim)
    regime_text = (f"{sim.scenario.init} start, {regime.get('neighbour_rule', '?')} {regime.get('n_neighbours', '?')} "
                   f"within {regime.get('comm_range', '?')} m")
    parent_tags = {"sweep": cfg.sweep, "preset": cfg.preset, "job": "sweep", "dataset_hash": datamodule.dataset_hash,
                   "regime": regime_text,
                   "dataset": str(Path(cfg.dataset).resolve()), "seed": str(seed), "train_seed": str(cfg.train_seed)}
    results = []
    group = f"{cfg.preset}/{cfg.sweep}"  # W&B: the sweep is a group, every cell a job type
    devices, strategy = cfg.devices, cfg.strategy
    if backend == "wandb" and devices > 1:  # a W&B run object cannot follow the cell into spawned ranks
        print(f"sweep {cfg.sweep}: the wandb tracker runs cells in one process (devices 1)", flush=True)
        devices, strategy = 1, "auto"
    with tracked_run(cfg.runs_dir, cfg.experiment, group, parent_tags, group=group, job_type="sweep") as parent:
        parent_id = parent.run_id
        parent.log_dict(dataclasses.asdict(cfg), "sweep.yaml")
        for module, args in zip(modules, all_args, strict=True):
            label = args["tags"]["cell"]
            tags = {**_cell_tags(args, module, datamodule.dataset_hash, seed), "cell_hash": module.cell_hash(),
                    "train_seed": str(cfg.train_seed), "tracker": backend}
            if backend == "mlflow":
                tags["mlflow.parentRunId"] = parent_id
            summary_path = Path(args["output_dir"]) / "summary.json"
            summary = read_json_file(summary_path, "the cell is evaluated again (finished episodes are kept)")
            done = (summary is not None and isinstance(summary.get("metrics"), dict)
                    and (summary.get("tags") or {}).get("cell_hash") == tags["cell_hash"] and module.episodes_done())
            if done:
                metrics = summary["metrics"]
                with tracked_run(cfg.runs_dir, cfg.experiment, f"{cfg.sweep}/{label}",
                                 {**tags, "resumed_from": str(summary_path)}, group=group, job_type=label) as child:
                    child.log_metrics(metrics)
                results.append({"label": label, "metrics": metrics, "tags": tags, "skipped": True,
                                "scenario_seeds": list(datamodule.seeds)})
                print(f"{cfg.sweep}/{label}: already evaluated (same cell hash), logged from {summary_path}",
                      flush=True)
                continue
            logger = lightning_logger(cfg.runs_dir, cfg.experiment, f"{cfg.sweep}/{label}", tags, group=group,
                                      job_type=label)
            trainer = L.Trainer(accelerator="cpu", devices=devices, strategy=strategy, logger=logger,
                                enable_checkpointing=False, enable_model_summary=False,
                                enable_progress_bar=show_progress and is_verbose())
            try:
                trainer.test(module, datamodule=datamodule, verbose=False)
            except SystemExit:  # Lightning ends a Ctrl-C with exit 1: the sweep ends it like every command
                if lightning_interrupted(trainer):
                    raise KeyboardInterrupt from None
                raise
            if hasattr(logger, "experiment") and hasattr(logger.experiment, "finish"):
                logger.experiment.finish()  # W&B: close the cell's run before the next one opens
            # Read back from disk: under a spawning strategy the ranks ran in child processes.
            metrics = json.loads(summary_path.read_text())["metrics"]
            results.append({"label": label, "metrics": metrics, "tags": tags, "skipped": False,
                            "scenario_seeds": list(datamodule.seeds)})
        figures_for_sweep(parent, cfg, modules, results)
    write_record(cfg, results, {**parent_tags, "git_sha": results[0]["tags"].get("git_sha", "") if results else ""})
    return results


RECORD_INDEX = "sweeps.jsonl"  # under runs_dir: one line per finished sweep record


def write_record(cfg: SweepConfig, results: list[dict[str, Any]], tags: dict[str, str]) -> Path:
    """The sweep's record, written atomically once every cell is done (tables read only these, so an
    unfinished or killed sweep never reaches a table), and its line in ``<runs_dir>/sweeps.jsonl``."""

    folder = Path(cfg.output_dir) / cfg.sweep
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ("record.json" if cfg.train_seed == 0 else f"record-seed{cfg.train_seed}.json")

    tags = {**tags, "commit": git_commit(), "code": code_fingerprint()}
    record = {"sweep": cfg.sweep, "preset": cfg.preset, "train_seed": cfg.train_seed,
              "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "tags": tags,
              "cells": [{"label": r["label"], "reference": r["tags"].get("reference") == "true",
                         "tags": r["tags"], "metrics": r["metrics"], "scenario_seeds": r.get("scenario_seeds", [])}
                        for r in results]}
    atomic_write_text(path, json.dumps(record, indent=1, default=str))
    runs = Path(cfg.runs_dir)
    runs.mkdir(parents=True, exist_ok=True)
    line = json.dumps({"sweep": cfg.sweep, "preset": cfg.preset, "train_seed": cfg.train_seed,
                       "record": str(path.resolve()), "finished": record["finished"]})
    with open(runs / RECORD_INDEX, "a", encoding="utf-8") as index:  # one short line: an atomic append
        index.write(line + "\n")
    return path


def figures_for_sweep(run: Any, cfg: SweepConfig, modules: list[Any], results: list[dict[str, Any]]) -> None:
    """Fig. 4 (distance comparison), Fig. 5 (distances over time, first scenario), error against
    horizon per cell and a GIF of the first scenario of the first and last cells, to the parent run
    and ``<output_dir>/<sweep>/report/``."""

    report = Path(cfg.output_dir) / cfg.sweep / ("report" if cfg.train_seed == 0 else f"report-seed{cfg.train_seed}")
    report.mkdir(parents=True, exist_ok=True)
    records = {r["label"]: m.load_records() for r, m in zip(results, modules, strict=True)}
    dt = modules[0]._sim_config().model.dt
    r_min = modules[0]._sim_config().dmpc.r_min
    save_figure(run, distance_comparison({r["label"]: r["metrics"] for r in results}), "plots/distance_comparison.png",
               also_to=report)
    first = {label: {k: recs[0]["metrics"][k].numpy() for k in ("min_distance_t", "avg_distance_t",
                                                                 "max_distance_t", "min_obstacle_distance_t")}
             for label, recs in records.items()}
    save_figure(run, distances_per_method(first, dt, r_min), "plots/distances_over_time.png", also_to=report)
    errors = {label: prediction_errors(recs)[0].numpy() for label, recs in records.items()}
    save_figure(run, error_vs_horizon(errors, f"{cfg.sweep}: closed-loop prediction error"),
                "plots/error_vs_horizon.png",
               also_to=report)
    for label in dict.fromkeys([results[0]["label"], results[-1]["label"]]):
        rec = records[label][0]
        gif = report / f"episode_{slug(label)}_seed{rec['seed']}.gif"
        animate_episode(rec["pos"], rec["mask"], rec["obstacle_center"], rec["obstacle_axes"], rec["goal"], gif,
                        title=f"{label} (seed {rec['seed']})", every=3)
        run.log_artifact(gif, "animations")
    summary = {r["label"]: r["metrics"] for r in results}
    atomic_write_text(report / "summary.json", json.dumps(summary, indent=1))
