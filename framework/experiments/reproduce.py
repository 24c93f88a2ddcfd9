"""``swarmcast reproduce --preset tiny|small|paper [--variant V] [--seeds 0 1 2]``: dataset → every
training row → closed-loop Table I → the four sweeps → tables and figures, skipping work already done.

Variants and seeds derive recipes from the preset's (:class:`Plan`): a variant swaps in
``recipes/<preset>/variants/<V>/simulate.yaml`` (e.g. ``compact``, the regime before the paper's)
and moves datasets, checkpoints and evaluations to ``<preset>-<V>`` folders; a training seed ``s``
sets ``seed_everything`` and ``data.seed`` and moves checkpoints to ``.../seed<s>/``. Derived
recipes are written, merged, to ``runs/recipes/<plan>/``; seed 0 of the plain preset uses the
recipes as they are. With several seeds, seed 0 runs every sweep and the other seeds train the
Table I rows and run Table I only (the tables say how many seeds each cell has).

Skipping: the dataset resumes/skips through its manifest (config hash); a training row is skipped
when its ``best.ckpt`` exists next to a ``recipe.json`` stamp holding the same hash of the merged
recipe, the dataset and the code (:func:`~swarmcast.core.fingerprint.code_fingerprint`); else its
folder is moved to a dated backup and it is retrained; closed-loop
cells skip or resume per episode (:mod:`swarmcast.experiments.sweeps`). An interrupted reproduce
therefore resumes where it stopped.

Example:
    >>> from swarmcast.experiments.reproduce import Plan
    >>> Plan("small", "compact", 2).name, Plan("small", None, 0).name
    ('small-compact', 'small')
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path
from typing import Any, Literal

import yaml

from swarmcast.core.config import ConfigError, config_hash
from swarmcast.core.files import atomic_write_text, set_aside
from swarmcast.core.fingerprint import code_fingerprint
from swarmcast.core.recipes import checkpoint_dir, load_recipe, portable_paths
from swarmcast.core.tracking import tracked_run
from swarmcast.data.manifest import read_manifest
from swarmcast.data.simulate import dataset_code, run_simulate
from swarmcast.data.simulate_config import load_simulate_config
from swarmcast.experiments.claims import message_rows_check
from swarmcast.experiments.frontier import write_frontier
from swarmcast.experiments.sweeps import load_sweep, run_sweep
from swarmcast.experiments.tables import build_tables
from swarmcast.train.cli import main as lightning_main

Preset = Literal["tiny", "small", "paper", "benchmark"]
#: Training rows in dependency order (KKT rows fine-tune from eg/vae; the L sweep's from vae_L*).
TRAIN_ORDER = ("lia", "ynet", "eg", "vae", "vae_eg", "eg_kkt", "vae_kkt", "vae_eg_kkt")
SWEEP_ORDER = ("table1", "latent", "frequency", "packet_loss", "noise")
#: The benchmark's sweeps (recipes/benchmark/sweeps): Table I on 64 scenarios and five axes past the
#: breaking point, each with the no-learning control row.
BENCHMARK_SWEEPS = ("table1", "rate", "loss", "burst", "delay", "bits")
#: A preset flown with another preset's weights: the benchmark is the small preset's training rows
#: evaluated on its own, larger test set.
TRAINS_WITH = {"benchmark": "small"}


def sweep_order(preset: str) -> tuple[str, ...]:
    """The sweeps ``reproduce`` runs for ``preset`` by default, in order."""
    return BENCHMARK_SWEEPS if preset in TRAINS_WITH else SWEEP_ORDER


def recipes_dir(preset: str) -> Path:
    return Path("recipes") / preset


@dataclasses.dataclass(frozen=True)
class Plan:
    """One (preset, variant, training seed) of ``reproduce``: where its recipes, data and results live."""

    preset: str
    variant: str | None = None
    seed: int = 0

    @property
    def name(self) -> str:
        """The preset tag of its runs and tables (``small``, ``small-compact``)."""
        return self.preset if self.variant is None else f"{self.preset}-{self.variant}"

    @property
    def derived(self) -> bool:
        return self.variant is not None or self.seed != 0

    @property
    def recipe_root(self) -> Path:
        return Path("runs") / "recipes" / self.name / f"seed{self.seed}"

    def simulate_recipe(self) -> Path:
        if self.variant is None:
            return recipes_dir(self.preset) / "simulate.yaml"
        path = recipes_dir(self.preset) / "variants" / self.variant / "simulate.yaml"
        if not path.is_file():
            known = sorted(p.name for p in (recipes_dir(self.preset) / "variants").glob("*") if p.is_dir())
            raise ConfigError(f"--variant {self.variant}: no {path}; variants of {self.preset}: {known or 'none'}")
        return path

    def rewrite(self, value: Any) -> Any:
        """Paths of the plain preset moved to this plan's folders (recursively through a recipe)."""
        if isinstance(value, dict):
            return {k: self.rewrite(v) for k, v in value.items()}
        if isinstance(value, list):
            return [self.rewrite(v) for v in value]
        if not isinstance(value, str):
            return value
        p = self.preset
        checkpoints = f"runs/checkpoints/{self.name}" + (f"/seed{self.seed}" if self.seed else "")
        for old, new in ((f"runs/checkpoints/{p}/", f"{checkpoints}/"), (f"runs/eval/{p}", f"runs/eval/{self.name}"),
                         (f"datasets/{p}", f"datasets/{self.name}")):
            if value == old.rstrip("/") or value.startswith(old):
                return new + value[len(old):] if value.startswith(old) else new.rstrip("/")
        if value.startswith(f"recipes/{p}/") and value.endswith(".yaml"):
            return str(self.derive_training(Path(value)))  # a sweep cell's recipe: derived too
        return value

    def training_recipe(self, path: Path) -> Path:
        """The recipe this plan trains for ``path`` (``path`` itself for seed 0 of the plain preset)."""
        if not self.derived:
            return path
        return self.recipe_root / path.name

    def derive_training(self, path: Path) -> Path:
        target = self.training_recipe(path)
        if target == path:
            return path
        merged = self.rewrite(load_recipe(path))
        merged["seed_everything"] = self.seed
        merged.setdefault("data", {})["seed"] = self.seed
        _write_yaml(target, merged)
        return target

    def derive_sweep(self, path: Path) -> Path:
        if not self.derived:
            return path
        merged = self.rewrite(load_recipe(path))
        merged["preset"] = self.name
        merged["train_seed"] = self.seed
        target = self.recipe_root / "sweeps" / path.name
        _write_yaml(target, merged)
        return target


def derive_evaluation_sweep(plan: Plan, preset: str, path: Path) -> Path:
    """A sweep of ``preset`` (flown with ``plan``'s weights, e.g. the benchmark with the small preset's
    seed-``s`` rows): its recipe paths moved to the plan's, its preset kept, under ``runs/recipes/<preset>``."""
    if not plan.derived:
        return path
    merged = plan.rewrite(load_recipe(path))
    merged["preset"] = preset
    merged["train_seed"] = plan.seed
    target = Path("runs") / "recipes" / preset / f"seed{plan.seed}" / "sweeps" / path.name
    _write_yaml(target, merged)
    return target


def _write_yaml(path: Path, data: dict[str, Any]) -> None:
    """A derived recipe, its (resolved) paths written ``${cwd}/...`` so they name the same folders from
    ``runs/recipes/...`` (docs/recipes.md, Paths)."""
    atomic_write_text(path, yaml.safe_dump(portable_paths(data), sort_keys=False))


def training_recipes(preset: str, table1_only: bool = False) -> list[Path]:
    """Every training recipe of a preset in dependency order (the L-sweep rows after their bases)."""
    folder = recipes_dir(preset)
    rows = [folder / f"{name}.yaml" for name in TRAIN_ORDER if (folder / f"{name}.yaml").is_file()]
    if table1_only:
        return rows
    rows += sorted(folder.glob("vae_L*.yaml"), key=lambda p: int(p.stem.split("L")[-1]))
    rows += sorted(folder.glob("vae_eg_kkt_L*.yaml"), key=lambda p: int(p.stem.split("L")[-1]))
    return rows


def _stamp(recipe: Path) -> str:
    merged = load_recipe(recipe)
    dataset = (merged.get("data") or {}).get("dataset")
    digest = read_manifest(dataset).get("config_hash") if dataset and Path(dataset, "manifest.json").is_file() else ""
    plugins = list(_class_paths(merged.get("model") or {}))  # nested ones too (a fusion's EvolveGCN, VAE)
    return config_hash({"recipe": merged, "dataset": digest, "code": code_fingerprint(plugins)})


def _class_paths(node: Any) -> Any:
    """Every ``class_path`` in a (nested) recipe section, the outer ones first."""
    if isinstance(node, dict):
        if isinstance(node.get("class_path"), str):
            yield node["class_path"]
        for value in node.values():
            yield from _class_paths(value)
    elif isinstance(node, list):
        for value in node:
            yield from _class_paths(value)


def backup(folder: Path) -> Path:
    """Move ``folder`` aside to ``<folder>.bak-<UTC time>`` (never delete what a user trained)."""
    return set_aside(folder, "bak")


def train_row(recipe: Path, log: list[str]) -> None:
    """Fit one recipe unless its checkpoint is current; a stale checkpoint folder is moved to a backup."""

    merged = load_recipe(recipe)
    if int((merged.get("trainer") or {}).get("max_epochs", 1) or 0) == 0:
        _say(log, f"{recipe}: nothing to train (max_epochs 0)")
        return
    folder = checkpoint_dir(merged)
    if folder is None:
        raise ConfigError(f"{recipe} has no ModelCheckpoint callback with a dirpath; reproduce cannot find its weights")
    stamp = folder / "recipe.json"
    digest = _stamp(recipe)
    if (folder / "best.ckpt").is_file() and stamp.is_file() and json.loads(stamp.read_text()).get("hash") == digest:
        _say(log, f"{recipe}: up to date ({folder / 'best.ckpt'})")
        return
    if folder.exists():
        moved = backup(folder)
        _say(log, f"{recipe}: {folder} was trained by another recipe or is unfinished; moved to {moved}")
    start = time.time()
    lightning_main(["fit", "--config", str(recipe)])
    if not (folder / "best.ckpt").is_file():
        raise RuntimeError(f"{recipe}: training finished without {folder / 'best.ckpt'}")
    trained = time.time() - start
    # Offline prediction metrics of the held-out scenarios (test/error_step_h, the error plot) in MLflow.
    lightning_main(["test", "--config", str(recipe), "--ckpt_path", str(folder / "best.ckpt")])
    atomic_write_text(stamp, json.dumps({"hash": digest, "recipe": str(recipe)}))
    log.append(f"{recipe}: trained in {trained:.0f} s, tested in {time.time() - start - trained:.0f} s")


def _say(log: list[str], line: str) -> None:
    """A stage's one-line result: printed now and kept for ``log.txt``."""
    log.append(line)
    print(line, flush=True)


def _simulate(recipe: Path, runs_dir: str, log: list[str]) -> None:
    """Simulate (or resume, or skip) the dataset of ``recipe``."""
    cfg = load_simulate_config(recipe)
    cfg.tracking.runs_dir = runs_dir
    result = run_simulate(cfg)
    _say(log, f"dataset {result.dataset}: " + ("already complete" if result.already_complete else "simulated"))
    simulated_by = read_manifest(result.dataset).get("code")
    if result.already_complete and simulated_by != dataset_code(cfg):
        _say(log, f"dataset {result.dataset}: simulated by other code ({simulated_by or 'unrecorded'}, now "
                  f"{dataset_code(cfg)}); reused — move the folder aside to resimulate it")


def reproduce(preset: Preset, sweeps: tuple[str, ...] | None = None, runs_dir: str = "runs",
              seeds: tuple[int, ...] = (0,), variant: str | None = None) -> tuple[str, bool]:
    """Run the whole pipeline for ``preset`` (and variant, and training seeds); returns the printed
    report (Table I first) and whether the message rows of Table I passed
    :func:`~swarmcast.experiments.claims.message_rows_check`."""

    if preset not in ("tiny", "small", "paper", "benchmark"):
        raise ConfigError(f"--preset must be tiny, small, paper or benchmark, got {preset!r}")
    if preset in TRAINS_WITH and variant is not None:
        raise ConfigError(f"--variant: the {preset} preset has no variants (it flies the {TRAINS_WITH[preset]} "
                          "preset's weights in that preset's regime)")
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds must be distinct integers >= 0, got {list(seeds)}")
    sweeps = sweep_order(preset) if sweeps is None else sweeps
    timings: dict[str, float] = {}
    log: list[str] = []
    t0 = time.time()
    claim = ("message rows: not checked (no Table I sweep)", False)
    trains_with = TRAINS_WITH.get(preset, preset)
    first = Plan(preset, variant, seeds[0])
    datasets = [Plan(trains_with, variant, seeds[0]).simulate_recipe()] if trains_with != preset else []
    for recipe in [*datasets, first.simulate_recipe()]:
        _simulate(recipe, runs_dir, log)
    timings["dataset"] = time.time() - t0
    for n, seed in enumerate(seeds):
        plan = Plan(trains_with, variant, seed)
        t1 = time.time()
        # The L-sweep rows serve only the latent sweep, which runs for the first seed alone.
        table1_only = n > 0 or "latent" not in sweeps
        for recipe in training_recipes(trains_with, table1_only=table1_only):
            train_row(plan.derive_training(recipe), log)
        timings[f"training seed {seed}"] = time.time() - t1
        t2 = time.time()
        for name in sweeps if n == 0 else tuple(s for s in sweeps if s == "table1"):
            path = recipes_dir(preset) / "sweeps" / f"{name}.yaml"
            if not path.is_file():
                _say(log, f"sweep {name}: no recipe {path}, skipped")
                continue
            sweep = load_sweep(plan.derive_sweep(path) if trains_with == preset
                               else derive_evaluation_sweep(plan, preset, path))
            sweep.runs_dir = runs_dir
            _say(log, f"sweep {name} (training seed {seed}): {len(sweep.cells)} cells")
            results = run_sweep(sweep)
            if name == "table1" and n == 0:
                claim = message_rows_check(results)
        timings[f"closed loop seed {seed}"] = time.time() - t2
    report = Path(runs_dir) / "report" / first.name
    build_tables(runs_dir, first.name, report)  # every table, to tables.md / tables.tex
    axes = [name for name in sweeps if name != "table1"]
    frontier_files = write_frontier(runs_dir, first.name, axes, report) if preset in TRAINS_WITH else []
    if frontier_files:
        with tracked_run(runs_dir, "swarmcast-eval", f"{first.name}/frontier",
                         {"job": "frontier", "preset": first.name, "sweeps": ",".join(axes)}) as run:
            for path in frontier_files:
                run.log_artifact(path, "frontier")
        _say(log, f"frontier and breaking points: {', '.join(str(p) for p in frontier_files)}")
    tables = build_tables(runs_dir, first.name, only=("table1",))  # the console shows Table I
    for name in sweeps:
        folder = Path("runs/eval") / first.name / name / "report"
        if folder.is_dir():
            shutil.copytree(folder, report / name, dirs_exist_ok=True)
    skipped = [s for s in sweep_order(preset) if s not in sweeps]
    lines = ["", tables, "", claim[0], f"all tables: {report / 'tables.md'} (LaTeX: {report / 'tables.tex'})"]
    if skipped:
        lines.append(f"not run: the sweeps {', '.join(skipped)} (Tables III–X): swarmcast reproduce --preset {preset}")
    lines.append("time: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in timings.items())
                 + f", total {(time.time() - t0) / 60:.1f} min")
    atomic_write_text(report / "log.txt", "\n".join([*log, *lines]) + "\n")
    return "\n".join(lines), claim[1]
