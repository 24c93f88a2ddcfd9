"""The ``swarmcast simulate`` job: prepare the dataset folder, shard the scenarios over ranks with a
Lightning Trainer, then (rank 0) finalise the manifest and log the oracle's metrics and plots to MLflow.

Example:
    >>> from swarmcast.data.simulate_job import prepare_dataset_dir
    >>> callable(prepare_dataset_dir)
    True
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import os
from pathlib import Path
from typing import Any

import yaml

from swarmcast.core import keys
from swarmcast.core.config import to_mapping
from swarmcast.core.files import atomic_save_figure, atomic_write_text
from swarmcast.core.fingerprint import code_fingerprint
from swarmcast.data.manifest import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST,
    DatasetError,
    package_versions,
    read_manifest,
    write_manifest,
)
from swarmcast.data.shards import damaged_shards, load_episodes, move_aside, shard_complete
from swarmcast.data.simulate import SimulateConfig, check_scenarios, shard_jobs, split_seeds


@dataclasses.dataclass
class SimulateResult:
    """Where the results are and the headline numbers (per split)."""

    dataset: Path
    manifest: dict[str, Any]
    metrics: dict[str, dict[str, float]]
    run_id: str | None
    report_dir: Path | None
    tracking_uri: str | None = None
    already_complete: bool = False


def prepare_dataset_dir(cfg: SimulateConfig) -> tuple[Path, dict[str, Any], bool]:
    """Create or resume ``cfg.output_dir``. Returns ``(root, manifest, already_complete)``.

    Refuses (``DatasetError``) a folder holding a dataset of another config, a folder holding
    other files, and never rewrites a finished dataset.
    """
    root = Path(cfg.output_dir)
    digest = cfg.dataset_hash()
    if (root / MANIFEST).is_file():
        manifest = read_manifest(root)
        if manifest.get("config_hash") != digest:
            raise DatasetError(
                f"{root} holds a dataset of another config (hash {manifest.get('config_hash')} vs this recipe's "
                f"{digest}); pass --out with a new folder, or delete {root} to rebuild it")
        damaged = damaged_shards(root, manifest, shard_jobs(cfg))
        if damaged:
            _repair(root, manifest, damaged)
            return root, read_manifest(root), False
        return root, manifest, manifest.get("status") == "complete"
    if root.exists() and any(root.iterdir()):
        raise DatasetError(f"{root} exists and is not a swarmcast dataset (no {MANIFEST}); pass --out with an "
                           "empty or new folder")
    root.mkdir(parents=True, exist_ok=True)
    jobs = shard_jobs(cfg)
    manifest = {
        "format": FORMAT_NAME, "format_version": FORMAT_VERSION, "status": "in_progress",
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "config_hash": digest, "config": cfg.dataset_mapping(), "seeds": split_seeds(cfg),
        "shard_size": cfg.simulation.shard_size,
        "shards": {split: sum(1 for j in jobs if j["split"] == split) for split in cfg.simulation.splits},
        "versions": package_versions(), "code": code_fingerprint(),
    }
    write_manifest(root, manifest)
    return root, manifest, False


def _repair(root: Path, manifest: dict[str, Any], damaged: dict[tuple[str, int], str]) -> None:
    """Move every damaged shard aside (one line each) and reopen the dataset, so the run simulates
    exactly those shards again and finalises the manifest anew."""
    from swarmcast.core.output import result_line

    for (split, index), problem in sorted(damaged.items()):
        moved = move_aside(root, split, index)
        result_line(f"shard {split}/{index:05d} of {root}: {problem}; "
                    + (f"moved to {moved.name}, " if moved else "") + "simulating it again")
    write_manifest(root, dict(manifest, status="in_progress"))


def _episode_stats(split: str, episodes, metrics) -> list[dict[str, Any]]:
    rows = []
    for i in range(episodes.batch_size[0]):
        rows.append({
            "split": split, "seed": int(episodes[keys.SCENARIO_SEED][i]),
            "n_agents": int(episodes[keys.SCENARIO_N_AGENTS][i]),
            "success": bool(metrics["success"][i]), "collisions": int(metrics["collisions"][i]),
            "qp_failures": int(episodes[keys.EPISODE_QP_FAILURES][i]),
            "min_distance": round(float(metrics["min_distance"][i]), 4),
            "min_obstacle_distance": round(float(metrics["min_obstacle_distance"][i]), 4),
            "goal_distance": round(float(metrics["goal_distance"][i]), 4),
            "total_cost_1e5": round(float(metrics["total"][i]) / 1e5, 4),
        })
    return rows


def finalise(cfg: SimulateConfig, root: Path, manifest: dict[str, Any]) -> SimulateResult:
    """Compute the oracle metrics, log them (MLflow) with plots, then mark the dataset complete."""
    from swarmcast.sim.metrics import MetricsConfig, episode_metrics, summarise

    missing = [j for j in shard_jobs(cfg) if not shard_complete(root, j["split"], j["index"])]
    if missing:
        raise DatasetError(f"{len(missing)} shards of {root} are not complete (first: {missing[0]['split']} "
                           f"{missing[0]['index']}); rerun the same command to finish them")
    mcfg = MetricsConfig.from_dmpc(cfg.dmpc)
    per_split, stats, all_metrics, all_episodes = {}, [], {}, {}
    for split, count in cfg.simulation.splits.items():
        if count == 0:
            continue
        episodes = load_episodes(root, split, require_complete=False)
        metrics = episode_metrics(episodes, mcfg)
        per_split[split] = summarise(metrics)
        per_split[split]["episode/qp_failures"] = float(episodes[keys.EPISODE_QP_FAILURES].sum())
        stats += _episode_stats(split, episodes, metrics)
        all_metrics[split], all_episodes[split] = metrics, episodes
    manifest.update({
        "episodes": {s: int(c) for s, c in cfg.simulation.splits.items()},
        "successes": {s: int(m["success"].sum()) for s, m in all_metrics.items()},
        "episode_stats": stats,
        "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "status": "complete",
    })
    run_id, report_dir = _log_run(cfg, root, manifest, per_split, all_metrics, all_episodes)
    # The completion mark is the last thing written: a kill before it only repeats the finalising.
    write_manifest(root, manifest)
    from swarmcast.core.tracking import default_tracking_uri

    uri = cfg.tracking.uri or default_tracking_uri(cfg.tracking.runs_dir)
    return SimulateResult(root, manifest, per_split, run_id, report_dir, tracking_uri=uri)


def _log_run(cfg, root, manifest, per_split, all_metrics, all_episodes) -> tuple[str | None, Path | None]:
    from swarmcast.core.tracking import flatten, save_figure, tracked_run
    from swarmcast.sim.plotting import distance_over_time, top_view

    report_dir = root / "report"
    report_dir.mkdir(exist_ok=True)
    atomic_write_text(report_dir / "config.yaml", yaml.safe_dump(to_mapping(cfg), sort_keys=False))
    figures = []
    for split, metrics in all_metrics.items():
        figures.append((distance_over_time(metrics, cfg.model.dt, cfg.dmpc.r_min, f"DMPC oracle ({split})"),
                        f"plots/{split}_distance_over_time.png"))
        figures.append((top_view(all_episodes[split], 0, f"DMPC oracle ({split})"), f"plots/{split}_top_view.png"))
    if not cfg.tracking.enabled:
        import matplotlib.pyplot as plt

        for fig, name in figures:
            atomic_save_figure(fig, report_dir / Path(name).name, dpi=120, bbox_inches="tight")
            plt.close(fig)
        return None, report_dir
    from swarmcast.core.registry import role_class

    tags = {"job": "simulate", "predictor": cfg.predictor.class_path or role_class("oracle").__name__,
            "channel": cfg.channel.class_path or role_class("channel").__name__,
            "noise": str(cfg.sensing.sigma), "seed": str(cfg.simulation.seed),
            "dataset_hash": manifest["config_hash"], "dataset": str(root.resolve()),
            "qp_backend": cfg.simulation.backend}
    with tracked_run(cfg.tracking.runs_dir, cfg.tracking.experiment, cfg.tracking.run_name, tags,
                     uri=cfg.tracking.uri, job_type="simulate") as run:
        run.log_params({k: str(v)[:500] for k, v in flatten(to_mapping(cfg)).items()})
        for split, summary in per_split.items():
            run.log_metrics({f"{split}/{k}": v for k, v in summary.items()})
        run.log_dict(to_mapping(cfg), "config.yaml")
        run.log_dict({k: v for k, v in manifest.items() if k != "episode_stats"}, "manifest.json")
        for fig, name in figures:
            save_figure(run, fig, name, also_to=report_dir)
        run_id = run.run_id
    return run_id, report_dir


def run_simulate(cfg: SimulateConfig, show_progress: bool = True,
                 source: str | Path | None = None) -> SimulateResult | None:
    """Run (or resume) the job. Returns the result on rank 0, ``None`` on other ranks. ``source``
    (the recipe file) is named in the error of a scenario that cannot be placed."""
    import lightning as L

    from swarmcast.core.tracking import check_tracking_uri, tracker_backend

    if cfg.tracking.enabled:  # an unusable tracker fails before any simulation
        tracker_backend()
        check_tracking_uri(cfg.tracking.uri)
    check_scenarios(cfg, source)  # a swarm that cannot be placed fails before anything is written
    root, manifest, complete = prepare_dataset_dir(cfg)
    if complete:
        metrics = {}
        return SimulateResult(root, manifest, metrics, None, root / "report", already_complete=True)
    from swarmcast.core.output import is_verbose, quiet_libraries
    from swarmcast.data.simulate_module import ShardDataModule, SimulationModule

    quiet_libraries()
    os.environ.setdefault("OMP_NUM_THREADS", str(cfg.trainer.threads_per_rank))
    trainer = L.Trainer(
        accelerator=cfg.trainer.accelerator, devices=cfg.trainer.devices, num_nodes=cfg.trainer.num_nodes,
        strategy=cfg.trainer.strategy, logger=False, enable_checkpointing=False, enable_model_summary=False,
        use_distributed_sampler=False, enable_progress_bar=show_progress and is_verbose(),
    )
    from swarmcast.core.signals import lightning_interrupted

    try:
        trainer.predict(SimulationModule(cfg, root, show_steps=show_progress), datamodule=ShardDataModule(cfg),
                        return_predictions=False)
    except SystemExit:
        if lightning_interrupted(trainer):
            raise KeyboardInterrupt from None
        raise
    trainer.strategy.barrier()
    if not trainer.is_global_zero:
        return None
    return finalise(cfg, root, read_manifest(root))
