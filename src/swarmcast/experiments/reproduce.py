"""``swarmcast reproduce --preset tiny|small|paper``: dataset → every training row → closed-loop
Table I → the four sweeps → tables and figures, skipping work already done.

Skipping: the dataset resumes/skips through its manifest (config hash); a training row is skipped
when its ``best.ckpt`` exists next to a ``recipe.json`` stamp holding the same hash of the merged
recipe and the dataset (else it is retrained from scratch); closed-loop cells skip or resume per
episode (:mod:`swarmcast.experiments.sweeps`). An interrupted reproduce therefore resumes where it stopped.

Example:
    >>> from swarmcast.experiments.reproduce import TRAIN_ORDER
    >>> TRAIN_ORDER[:3]
    ('lia', 'ynet', 'eg')
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Literal

from swarmcast.core.config import config_hash

Preset = Literal["tiny", "small", "paper"]
#: Training rows in dependency order (KKT rows fine-tune from eg/vae; the L sweep's from vae_L*).
TRAIN_ORDER = ("lia", "ynet", "eg", "vae", "vae_eg", "eg_kkt", "vae_kkt", "vae_eg_kkt")
SWEEP_ORDER = ("table1", "latent", "frequency", "packet_loss", "noise")


def recipes_dir(preset: str) -> Path:
    return Path("recipes") / preset


def training_recipes(preset: str) -> list[Path]:
    """Every training recipe of a preset in dependency order (the L-sweep rows after their bases)."""
    folder = recipes_dir(preset)
    rows = [folder / f"{name}.yaml" for name in TRAIN_ORDER if (folder / f"{name}.yaml").is_file()]
    rows += sorted(folder.glob("vae_L*.yaml"), key=lambda p: int(p.stem.split("L")[-1]))
    rows += sorted(folder.glob("vae_eg_kkt_L*.yaml"), key=lambda p: int(p.stem.split("L")[-1]))
    return rows


def _stamp(recipe: Path) -> str:
    from swarmcast.core.recipes import load_recipe
    from swarmcast.data.manifest import read_manifest

    merged = load_recipe(recipe)
    dataset = (merged.get("data") or {}).get("dataset")
    digest = read_manifest(dataset).get("config_hash") if dataset and Path(dataset, "manifest.json").is_file() else ""
    return config_hash({"recipe": merged, "dataset": digest})


def train_row(recipe: Path, log: list[str]) -> None:
    """Fit one recipe unless its checkpoint is current; a stale checkpoint folder is replaced."""
    from swarmcast.core.recipes import checkpoint_dir, load_recipe
    from swarmcast.train.cli import main as lightning_main

    merged = load_recipe(recipe)
    if int((merged.get("trainer") or {}).get("max_epochs", 1) or 0) == 0:
        log.append(f"{recipe}: nothing to train (max_epochs 0)")
        return
    folder = checkpoint_dir(merged)
    if folder is None:
        raise ValueError(f"{recipe} has no ModelCheckpoint callback with a dirpath; reproduce cannot find its weights")
    stamp = folder / "recipe.json"
    digest = _stamp(recipe)
    if (folder / "best.ckpt").is_file() and stamp.is_file() and json.loads(stamp.read_text()).get("hash") == digest:
        log.append(f"{recipe}: up to date ({folder / 'best.ckpt'})")
        return
    if folder.exists():
        shutil.rmtree(folder)  # another recipe's or a half-finished run's checkpoints
    start = time.time()
    print(f"\n=== training {recipe} ===", flush=True)
    lightning_main(["fit", "--config", str(recipe)])
    if not (folder / "best.ckpt").is_file():
        raise RuntimeError(f"{recipe}: training finished without {folder / 'best.ckpt'}")
    trained = time.time() - start
    # Offline prediction metrics of the held-out scenarios (test/error_step_h, the error plot) in MLflow.
    lightning_main(["test", "--config", str(recipe), "--ckpt_path", str(folder / "best.ckpt")])
    stamp.write_text(json.dumps({"hash": digest, "recipe": str(recipe)}))
    log.append(f"{recipe}: trained in {trained:.0f} s, tested in {time.time() - start - trained:.0f} s")


def reproduce(preset: Preset, sweeps: tuple[str, ...] = SWEEP_ORDER, runs_dir: str = "runs") -> str:
    """Run the whole pipeline for ``preset``; returns the printed report (Table I first)."""
    from swarmcast.data.simulate import load_simulate_config
    from swarmcast.data.simulate_job import run_simulate
    from swarmcast.experiments.sweeps import load_sweep, run_sweep
    from swarmcast.experiments.tables import build_tables

    if preset not in ("tiny", "small", "paper"):
        raise ValueError(f"--preset must be tiny, small or paper, got {preset!r}")
    timings: dict[str, float] = {}
    log: list[str] = []
    t0 = time.time()
    cfg = load_simulate_config(recipes_dir(preset) / "simulate.yaml")
    cfg.tracking.runs_dir = runs_dir
    result = run_simulate(cfg)
    log.append(f"dataset {result.dataset}: " + ("already complete" if result.already_complete else "simulated"))
    timings["dataset"] = time.time() - t0
    t1 = time.time()
    for recipe in training_recipes(preset):
        train_row(recipe, log)
    timings["training"] = time.time() - t1
    t2 = time.time()
    for name in sweeps:
        path = recipes_dir(preset) / "sweeps" / f"{name}.yaml"
        if not path.is_file():
            log.append(f"sweep {name}: no recipe {path}, skipped")
            continue
        sweep = load_sweep(path)
        sweep.runs_dir = runs_dir
        print(f"\n=== sweep {name} ({len(sweep.cells)} cells) ===", flush=True)
        run_sweep(sweep)
    timings["closed loop"] = time.time() - t2
    report = Path(runs_dir) / "report" / preset
    build_tables(runs_dir, preset, report)  # every table, to tables.md / tables.tex
    tables = build_tables(runs_dir, preset, only=("table1",))  # the console shows Table I
    for name in sweeps:
        folder = Path("runs/eval") / preset / name / "report"
        if folder.is_dir():
            shutil.copytree(folder, report / name, dirs_exist_ok=True)
    lines = [*log, "", tables, "", f"all tables (I–X): {report / 'tables.md'} (LaTeX: {report / 'tables.tex'})",
             "time: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in timings.items())
             + f", total {(time.time() - t0) / 60:.1f} min"]
    (report / "log.txt").write_text("\n".join(lines) + "\n")
    return "\n".join(lines)
