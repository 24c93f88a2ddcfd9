"""Scenario sharding over ranks with a Lightning strategy: the ``simulate`` job as a ``predict`` loop.

``ShardDataModule`` hands each rank the shards ``index % world_size == rank`` (whole shards, so
the dataset does not depend on the number of ranks); ``SimulationModule.predict_step`` simulates
one shard and writes it (skipping shards already complete, which is how a killed run resumes).

Example:
    >>> from swarmcast.data.simulate_module import ShardJobs
    >>> len(ShardJobs([{"split": "train", "index": 0, "seeds": [0]}]))
    1
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from swarmcast.data.shards import shard_complete, write_shard
from swarmcast.data.simulate import SimulateConfig, shard_jobs, simulate_shard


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
            from swarmcast.core.output import stage_bar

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
