"""Writing and reading dataset shards: TensorDict memmaps under ``shards/<split>/<index>/``.

A shard is the episodes of one fixed block of scenarios (``shard_size`` seeds), so the dataset is
identical whatever the number of ranks that wrote it. Each shard is written to a temporary folder
and renamed into place, and carries a ``.complete`` marker: a killed run loses at most the shard in
flight, and a rerun with the same arguments skips complete shards.

Example:
    >>> from swarmcast.data.shards import shard_dir
    >>> shard_dir("/tmp/ds", "train", 3).name
    '00003'
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.data.manifest import DatasetError, read_manifest

COMPLETE = ".complete"


def shard_dir(root: str | Path, split: str, index: int) -> Path:
    return Path(root) / "shards" / split / f"{index:05d}"


def shard_complete(root: str | Path, split: str, index: int) -> bool:
    return (shard_dir(root, split, index) / COMPLETE).is_file()


def write_shard(root: str | Path, split: str, index: int, episodes: TensorDictBase) -> Path:
    """Write ``episodes [S_shard]`` as shard ``index`` of ``split``; atomic, idempotent."""
    final = shard_dir(root, split, index)
    if (final / COMPLETE).is_file():
        return final
    tmp = final.parent / f".tmp-{index:05d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    episodes.memmap(tmp, num_threads=0)
    (tmp / COMPLETE).write_text("ok\n")
    if final.exists():  # an incomplete leftover of a killed run
        shutil.rmtree(final)
    try:
        os.rename(tmp, final)
    except OSError:  # another rank finished the same shard first
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def read_shard(root: str | Path, split: str, index: int) -> TensorDict:
    path = shard_dir(root, split, index)
    if not (path / COMPLETE).is_file():
        raise DatasetError(f"shard {path} is missing or incomplete; rerun `swarmcast simulate` with the same "
                           "arguments to finish it")
    try:
        return TensorDict.load_memmap(path).to_tensordict()
    except Exception as err:
        raise DatasetError(f"shard {path} is corrupt ({type(err).__name__}: {err}); delete that folder and "
                           "rerun `swarmcast simulate` with the same arguments to rebuild it") from err


def load_episodes(root: str | Path, split: str = "train", successful_only: bool = False) -> TensorDict:
    """All episodes of ``split`` as one TensorDict with batch ``[S]`` (keys: ``docs/dataset.md``).

    ``successful_only`` keeps the episodes flagged ``("episode","success")`` (the paper trains on
    successful episodes only).

    Example:
        >>> # episodes = load_episodes("datasets/tiny", "train"); episodes["agents", "plan"].shape
        >>> # torch.Size([S, T, N, 16, 3])
    """
    manifest = read_manifest(root)
    if manifest.get("status") != "complete":
        raise DatasetError(f"dataset {root} is not complete (status {manifest.get('status')!r}); rerun "
                           "`swarmcast simulate` with the same arguments to resume it")
    n_shards = manifest.get("shards", {}).get(split)
    if n_shards is None:
        raise DatasetError(f"dataset {root} has no split {split!r}; it has {sorted(manifest.get('shards', {}))}")
    parts = [read_shard(root, split, i) for i in range(int(n_shards))]
    if not parts:
        raise DatasetError(f"split {split!r} of {root} is empty")
    episodes = torch.cat(parts, dim=0)
    if successful_only:
        episodes = episodes[episodes.get(keys.EPISODE_SUCCESS)]
    return episodes
