"""The ``swarmcast simulate`` job, in the order it runs: check every scenario can be placed, prepare the
dataset folder (a new manifest, or resume one: damaged shards moved aside), shard the scenarios over
ranks with a Lightning Trainer (``SimulationModule.predict_step`` simulates one shard with the oracle
and writes it, skipping shards already complete), then (rank 0) finalise the manifest and log the
oracle's metrics and plots. Its configuration is :mod:`swarmcast.data.simulate_config`; its storage
layer is :mod:`swarmcast.data.shards` and :mod:`swarmcast.data.manifest`.

``ShardDataModule`` hands each rank the shards ``index % world_size == rank`` (whole shards, so the
dataset does not depend on the number of ranks).

Example:
    >>> from swarmcast.data.simulate import ShardJobs, prepare_dataset_dir
    >>> len(ShardJobs([{"split": "train", "index": 0, "seeds": [0]}]))
    1
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import lightning as L
import matplotlib.pyplot as plt
import torch
import yaml
from tensordict import TensorDict
from torch.utils.data import DataLoader, Dataset

from swarmcast.core import keys
from swarmcast.core.config import ConfigError, to_mapping
from swarmcast.core.files import atomic_save_figure, atomic_write_text
from swarmcast.core.fingerprint import code_fingerprint
from swarmcast.core.output import is_verbose, quiet_libraries, result_line, stage_bar
from swarmcast.core.registry import instantiate, role_class
from swarmcast.core.signals import lightning_interrupted
from swarmcast.core.tracking import (
    check_tracking_uri,
    default_tracking_uri,
    flatten,
    save_figure,
    tracked_run,
    tracker_backend,
)
from swarmcast.data.manifest import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST,
    DatasetError,
    check_delivery,
    package_versions,
    read_manifest,
    write_manifest,
)
from swarmcast.data.shards import (
    clean_leftovers,
    damaged_shards,
    load_episodes,
    move_aside,
    shard_complete,
    write_shard,
)
from swarmcast.data.simulate_config import SimulateConfig, split_seeds
from swarmcast.sim.comm import recorded_regime
from swarmcast.sim.metrics import MetricsConfig, episode_metrics, summarise
from swarmcast.sim.plotting import distance_over_time, top_view
from swarmcast.sim.rollout import build_rollout, run_episodes, to_episodes
from swarmcast.sim.scenario import sample_one, sample_scenarios


def run_simulate(cfg: SimulateConfig, show_progress: bool = True,
                 source: str | Path | None = None) -> SimulateResult | None:
    """Run (or resume) the job. Returns the result on rank 0, ``None`` on other ranks. ``source``
    (the recipe file) is named in the error of a scenario that cannot be placed."""

    if cfg.tracking.enabled:  # an unusable tracker fails before any simulation
        tracker_backend()
        check_tracking_uri(cfg.tracking.uri)
    check_scenarios(cfg, source)  # a swarm that cannot be placed fails before anything is written
    root, manifest, complete = prepare_dataset_dir(cfg)
    if complete:
        metrics = {}
        return SimulateResult(root, manifest, metrics, None, root / "report", already_complete=True)

    quiet_libraries()
    os.environ.setdefault("OMP_NUM_THREADS", str(cfg.trainer.threads_per_rank))
    trainer = L.Trainer(
        accelerator=cfg.trainer.accelerator, devices=cfg.trainer.devices, num_nodes=cfg.trainer.num_nodes,
        strategy=cfg.trainer.strategy, logger=False, enable_checkpointing=False, enable_model_summary=False,
        use_distributed_sampler=False, enable_progress_bar=show_progress and is_verbose(),
    )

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


def check_scenarios(cfg: SimulateConfig, source: str | Path | None = None) -> None:
    """Place every scenario of every split before any simulation: :class:`ConfigError` naming the
    first seed whose drones do not fit (spacing, start box, obstacles), the dart budget and the
    volume bound of the start box, instead of a failure hours into a run. Drawing the starts and
    obstacles is cheap (about 40 ms per 150-drone scenario, 1 ms per paper scenario).

    >>> cfg = SimulateConfig()
    >>> cfg.scenario = dataclasses.replace(cfg.scenario, n_agents_range=(200, 200), max_agents=200)
    >>> check_scenarios(cfg, "crowded.yaml")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    swarmcast.core.config.ConfigError: crowded.yaml: scenario: train scenario 0 (seed 0) cannot be placed: ...
    """

    where = f"{source}: scenario" if source is not None else "scenario"
    try:
        cfg.scenario.validate()
    except ValueError as err:
        raise ConfigError(f"{where}: {err}") from err
    sc = cfg.scenario
    for split, seeds in split_seeds(cfg).items():
        for i, seed in enumerate(seeds):
            try:
                sample_one(seed, sc)
            except ValueError as err:
                raise ConfigError(
                    f"{where}: {split} scenario {i} (seed {seed}) cannot be placed: {err}. The start box holds at "
                    f"most {sc.packing_bound()} drones {sc.min_spacing} m apart (a volume bound; random dart "
                    f"throwing fills about a third of it) and max_dart_tries={sc.max_dart_tries} candidates "
                    "were drawn") from err


def shard_jobs(cfg: SimulateConfig) -> list[dict[str, Any]]:
    """Every shard of every split: ``{"split", "index", "seeds"}`` in a fixed order."""
    size = cfg.simulation.shard_size
    jobs = []
    for split, seeds in split_seeds(cfg).items():
        for index in range(0, len(seeds), size):
            jobs.append({"split": split, "index": index // size, "seeds": seeds[index : index + size]})
    return jobs


def oracle_rollout(cfg: SimulateConfig, scenarios: TensorDict, steps: int,
                   device: Any = "cpu") -> tuple[Any, Any]:
    """``(env, policy)`` of the job's oracle, controller, sensing and channel over ``scenarios``."""

    predictor = instantiate(cfg.predictor, "predictors", role="oracle", where="predictor")
    env, policy = build_rollout(
        scenarios, steps, predictor, model=cfg.model, dmpc=cfg.dmpc, sigma=cfg.sensing.sigma,
        sensing=cfg.sensing.component(), channels=[cfg.channel], controller=cfg.controller,
        backend=cfg.simulation.backend, solver_options=cfg.simulation.solver_options, device=device)
    return env, policy.to(device)


def simulate_shard(
    cfg: SimulateConfig, seeds: list[int], on_step: Callable[[int], None] | None = None
) -> TensorDict:
    """Simulate the scenarios ``seeds`` as one batch; returns episodes ``[len(seeds)]`` (dataset layout)."""

    scenarios = sample_scenarios(seeds, cfg.scenario)
    env, policy = oracle_rollout(cfg, scenarios, cfg.simulation.steps)
    rollout = run_episodes(env, policy, cfg.simulation.steps, on_step=on_step)
    return to_episodes(rollout, scenarios, MetricsConfig.from_dmpc(cfg.dmpc))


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
    regime = channel_regime(cfg)
    if (root / MANIFEST).is_file():
        manifest = read_manifest(root)
        if manifest.get("config_hash") != digest:
            raise DatasetError(
                f"{root} holds a dataset of another config (hash {manifest.get('config_hash')} vs this recipe's "
                f"{digest}); pass --out with a new folder, or delete {root} to rebuild it")
        if regime is not None:  # a dataset begun before graph delivery must not be resumed with it
            check_delivery(manifest, root, cfg.channel.class_path or "channel", str(regime["delivery"]))
        clean_leftovers(root)  # the temporary shard folders of a dead run (killed, or a full disk)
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
        "versions": package_versions(), "code": dataset_code(cfg), "regime": regime,
    }
    write_manifest(root, manifest)
    return root, manifest, False


def dataset_code(cfg: SimulateConfig) -> str:
    """The code fingerprint of a dataset: the framework and the plugins simulating it (recorded as ``code``)."""
    return code_fingerprint([cfg.channel.class_path, cfg.predictor.class_path, cfg.controller.class_path,
                             cfg.sensing.class_path])


def channel_regime(cfg: SimulateConfig) -> dict[str, Any] | None:
    """The dataset channel's communication regime and delivery (:func:`swarmcast.sim.comm.recorded_regime`),
    recorded in the manifest as ``regime``."""
    channel = instantiate(cfg.channel, "channels", role="channel", where="channel",
                          defaults={"n_neighbours": cfg.dmpc.n_neighbours})
    return recorded_regime(channel)


def _repair(root: Path, manifest: dict[str, Any], damaged: dict[tuple[str, int], str]) -> None:
    """Move every damaged shard aside (one line each) and reopen the dataset, so the run simulates
    exactly those shards again and finalises the manifest anew."""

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
    check_solved(root, cfg, all_episodes, all_metrics)
    manifest.update({
        "episodes": {s: int(c) for s, c in cfg.simulation.splits.items()},
        "successes": {s: int(m["success"].sum()) for s, m in all_metrics.items()},
        "episode_stats": stats,
        "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "status": "complete",
    })
    run_id, report_dir = _log_run(cfg, root, manifest, per_split, all_metrics, all_episodes)
    # The completion mark is the last thing written: a kill before it only repeats the finalising.
    write_manifest(root, manifest)

    uri = cfg.tracking.uri or default_tracking_uri(cfg.tracking.runs_dir)
    return SimulateResult(root, manifest, per_split, run_id, report_dir, tracking_uri=uri)


def check_solved(root: Path, cfg: SimulateConfig, episodes: dict[str, Any], metrics: dict[str, Any]) -> None:
    """:class:`DatasetError` if an episode's every QP failed or its cost is not finite: such a dataset
    is not the oracle's, so it is not marked complete (it stays in progress; a rerun says the same).

    A few failed QPs among many are normal (the step keeps the previous plan) and pass."""
    bad, solves, failed, first = 0, 0, 0, ""
    for split, eps in episodes.items():
        fails = eps[keys.EPISODE_QP_FAILURES]
        per_episode = cfg.simulation.steps * eps[keys.SCENARIO_N_AGENTS]
        broken = (fails >= per_episode) | ~torch.isfinite(metrics[split]["total"])
        solves, failed, bad = solves + int(per_episode.sum()), failed + int(fails.sum()), bad + int(broken.sum())
        if broken.any() and not first:
            i = int(broken.nonzero()[0, 0])
            first = (f"{split} seed {int(eps[keys.SCENARIO_SEED][i])}: {int(fails[i])} of {int(per_episode[i])} "
                     f"QPs failed, cost {float(metrics[split]['total'][i]):g}")
    if bad:
        raise DatasetError(f"{root}: {bad} episodes have every QP failed or a non-finite cost (first: {first}; "
                           f"{failed} of {solves} QPs failed in all); not marked complete: check the recipe's dmpc "
                           "and model settings, then simulate into a new folder (--out)")


def _log_run(cfg, root, manifest, per_split, all_metrics, all_episodes) -> tuple[str | None, Path | None]:
    report_dir = root / "report"
    report_dir.mkdir(exist_ok=True)
    atomic_write_text(report_dir / "config.yaml", yaml.safe_dump(to_mapping(cfg), sort_keys=False))
    figures = []
    for split, metrics in all_metrics.items():
        figures.append((distance_over_time(metrics, cfg.model.dt, cfg.dmpc.r_min, f"DMPC oracle ({split})"),
                        f"plots/{split}_distance_over_time.png"))
        figures.append((top_view(all_episodes[split], 0, f"DMPC oracle ({split})"), f"plots/{split}_top_view.png"))
    if not cfg.tracking.enabled:

        for fig, name in figures:
            atomic_save_figure(fig, report_dir / Path(name).name, dpi=120, bbox_inches="tight")
            plt.close(fig)
        return None, report_dir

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


class ShardJobs(Dataset):
    """A list of shard jobs ``{"split", "index", "seeds"}`` as a map-style dataset."""

    def __init__(self, jobs: list[dict[str, Any]]) -> None:
        self.jobs = jobs

    def __len__(self) -> int:
        return len(self.jobs)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.jobs[i]


class ShardDataModule(L.LightningDataModule):
    """Shards of a :class:`SimulateConfig`, split over ranks round-robin."""

    def __init__(self, config: SimulateConfig) -> None:
        super().__init__()
        self.config = config

    def predict_dataloader(self) -> DataLoader:
        rank = self.trainer.global_rank if self.trainer is not None else 0
        world = self.trainer.world_size if self.trainer is not None else 1
        jobs = [job for i, job in enumerate(shard_jobs(self.config)) if i % world == rank]
        return DataLoader(ShardJobs(jobs), batch_size=None, shuffle=False, collate_fn=lambda job: job)


class SimulationModule(L.LightningModule):
    """Simulates and writes one shard per ``predict_step``; returns the shard's outcome counts."""

    def __init__(self, config: SimulateConfig, root: str | Path, show_steps: bool = True) -> None:
        super().__init__()
        self.config = config
        self.root = Path(root)
        self.show_steps = show_steps
        self.dataset_hash = config.dataset_hash()

    def on_predict_start(self) -> None:
        torch.set_num_threads(max(1, self.config.trainer.threads_per_rank))
        self._bar_context = None
        if self.show_steps and self.trainer.is_global_zero:

            world = self.trainer.world_size
            mine = [j for i, j in enumerate(shard_jobs(self.config)) if i % world == self.trainer.global_rank]
            todo = [j for j in mine if not shard_complete(self.root, j["split"], j["index"])]
            self._bar_context = stage_bar(len(todo) * self.config.simulation.steps,
                                          f"simulate {self.root.name} ({len(todo)} shards)")
            self._bar = self._bar_context.__enter__()

    def on_predict_end(self) -> None:
        if self._bar_context is not None:
            self._bar_context.__exit__(None, None, None)

    def predict_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, Any]:
        split, index, seeds = batch["split"], batch["index"], batch["seeds"]
        if shard_complete(self.root, split, index):
            return {"split": split, "index": index, "skipped": True}
        bar = self._bar if self._bar_context is not None else None
        episodes = simulate_shard(self.config, seeds, on_step=(lambda _k: bar.update(1)) if bar is not None else None)
        write_shard(self.root, split, index, episodes, self.dataset_hash)
        return {"split": split, "index": index, "skipped": False}

    def configure_optimizers(self) -> None:
        return None
