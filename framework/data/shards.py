"""Writing, verifying and reading dataset shards: TensorDict memmaps under ``shards/<split>/<index>/``.

A shard is the episodes of one fixed block of scenarios (``shard_size`` seeds), so the dataset is
identical whatever the number of ranks that wrote it. Each shard is written to a temporary folder
and renamed into place; its completion marker ``.complete`` is written last and records what the
shard must hold — the sha256 of its files, its scenario seeds and the hash of the dataset config
it belongs to. Reading a shard checks all three against the bytes on disk and the manifest, so a
truncated or edited file, or a shard copied from another dataset, is refused by name instead of
being read (a truncated memmap would otherwise read as zeros). ``swarmcast simulate`` rerun on the
folder moves exactly the damaged shards aside and simulates them again (:func:`damaged_shards`).

Example:
    >>> from swarmcast.data.shards import shard_dir
    >>> shard_dir("/tmp/ds", "train", 3).name
    '00003'
"""

from __future__ import annotations

import datetime as dt
import errno
import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.files import folder_digest, process_alive
from swarmcast.data.manifest import DatasetError, read_manifest

COMPLETE = ".complete"
LEGACY_MARKER = "ok"  # markers of datasets written before shards carried checksums


def shard_dir(root: str | Path, split: str, index: int) -> Path:
    return Path(root) / "shards" / split / f"{index:05d}"


def shard_complete(root: str | Path, split: str, index: int) -> bool:
    """Whether shard ``index`` of ``split`` has its completion marker (not whether it is intact:
    see :func:`shard_problem`)."""
    return (shard_dir(root, split, index) / COMPLETE).is_file()


def expected_seeds(manifest: dict[str, Any], split: str, index: int) -> list[int]:
    """The scenario seeds shard ``index`` of ``split`` must hold, from the manifest."""
    seeds = (manifest.get("seeds") or {}).get(split) or []
    size = int(manifest.get("shard_size") or len(seeds) or 1)
    return [int(s) for s in seeds[index * size:(index + 1) * size]]


def write_shard(root: str | Path, split: str, index: int, episodes: TensorDictBase,
                dataset_hash: str = "") -> Path:
    """Write ``episodes [S_shard]`` as shard ``index`` of ``split``; atomic, idempotent.

    The marker (last file written, inside the temporary folder before the rename) records the
    files' sha256, the episodes' scenario seeds and ``dataset_hash`` (the manifest's
    ``config_hash``)."""
    final = shard_dir(root, split, index)
    if (final / COMPLETE).is_file():
        return final
    tmp = final.parent / f".tmp-{index:05d}-{os.getpid()}"
    if tmp.exists():  # our own leftover from a killed attempt with the same pid
        shutil.rmtree(tmp)
    try:
        tmp.parent.mkdir(parents=True, exist_ok=True)
        _reserve(tmp, episodes)
        episodes.memmap(tmp, num_threads=0)
        marker = {"sha256": folder_digest(tmp), "seeds": [int(s) for s in episodes[keys.SCENARIO_SEED].tolist()],
                  "dataset": dataset_hash}
        (tmp / COMPLETE).write_text(json.dumps(marker) + "\n")
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)  # our own half-written temporary folder
        if err.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DatasetError(f"dataset {root}: the disk is full (no space left for shard {split}/{index:05d}); "
                               "free some space (or simulate into a folder on a larger disk with --out), then rerun "
                               "the same command: the finished shards are kept") from err
        raise
    if final.exists():  # an unfinished shard of a killed run (no marker): never complete data
        shutil.rmtree(final)
    try:
        os.rename(tmp, final)
    except OSError:  # another rank finished the same shard first
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def _reserve(tmp: Path, episodes: TensorDictBase) -> None:
    """Claim the shard's bytes on disk before it is memory-mapped: writing through a memory map on a
    full file system is a SIGBUS (a bare "Bus error"), a real write is an ``OSError(ENOSPC)``."""
    need = sum(t.numel() * t.element_size() for t in episodes.values(True, True)) + (1 << 16)
    tmp.mkdir()
    reserve = tmp / ".reserve"
    fd = os.open(reserve, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        if hasattr(os, "posix_fallocate"):
            os.posix_fallocate(fd, 0, need)
        else:  # pragma: no cover - not Linux
            os.pwrite(fd, bytes(need), 0)
    finally:
        os.close(fd)
        reserve.unlink()


def clean_leftovers(root: str | Path) -> list[Path]:
    """Remove the temporary shard folders (``shards/<split>/.tmp-<index>-<pid>``) of runs that are no
    longer alive (killed, or stopped by a full disk); a live process's (another rank's) are kept, and
    nothing but these folders is touched. Returns what was removed."""
    removed = []
    for path in sorted(Path(root).glob("shards/*/.tmp-*")):
        match = re.fullmatch(r"\.tmp-\d{5}-(\d+)", path.name)
        if match is None or not path.is_dir() or path.is_symlink() or _alive(int(match[1])):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed


def _alive(pid: int) -> bool:
    # ours, from before (a pid reused by this run): not being written now
    return pid != os.getpid() and process_alive(pid)


def _read_marker(path: Path) -> dict[str, Any] | None:
    """The marker's record; ``{}`` for a legacy marker; ``None`` if unreadable."""
    text = (path / COMPLETE).read_text(errors="replace").strip()
    if text == LEGACY_MARKER:
        return {}
    try:
        marker = json.loads(text)
    except json.JSONDecodeError:
        return None
    return marker if isinstance(marker, dict) else None


def shard_problem(root: str | Path, split: str, index: int, manifest: dict[str, Any] | None = None,
                  check_contents: bool = True) -> str | None:
    """Why shard ``index`` of ``split`` cannot be used, or ``None`` if it is intact.

    Checks, in order: the marker exists and is readable; it belongs to this dataset (config hash);
    its seeds are the ones the manifest assigns to this shard; the files' sha256 matches the
    marker's (skipped with ``check_contents=False``). A legacy one-word marker (no record) is a
    problem: nothing could tell its files from zeros or another dataset's, so ``swarmcast
    simulate`` rerun on the folder moves such a shard aside and simulates it again."""
    path = shard_dir(root, split, index)
    if not (path / COMPLETE).is_file():
        return "missing or unfinished (no completion marker)"
    marker = _read_marker(path)
    if marker is None:
        return f"its marker {path / COMPLETE} is unreadable"
    if not marker:  # no checksum, seeds or dataset: a zero-filled or foreign shard would pass, so it is not used
        return (f"its marker {path / COMPLETE} is a legacy one-word {LEGACY_MARKER!r} without a checksum, so its "
                "content cannot be verified")
    manifest = manifest if manifest is not None else read_manifest(root)
    if marker.get("dataset") and marker["dataset"] != manifest.get("config_hash"):
        return (f"it belongs to another dataset (config hash {marker['dataset']}, this dataset's is "
                f"{manifest.get('config_hash')})")
    want = expected_seeds(manifest, split, index)
    if want and marker.get("seeds") != want:
        return f"it holds the scenarios {marker.get('seeds')}, the manifest assigns {want}"
    if check_contents and marker.get("sha256") != folder_digest(path, exclude=(COMPLETE,)):
        return "its files do not match their checksum (truncated, edited or damaged)"
    return None


def damaged_shards(root: str | Path, manifest: dict[str, Any],
                   jobs: list[dict[str, Any]]) -> dict[tuple[str, int], str]:
    """``{(split, index): problem}`` for every shard of ``jobs`` that has a marker but fails
    :func:`shard_problem`, and for every marker-less shard of a dataset marked complete."""
    complete = manifest.get("status") == "complete"
    damaged = {}
    for job in jobs:
        split, index = job["split"], int(job["index"])
        if not shard_complete(root, split, index) and not complete:
            continue  # simply not simulated yet
        problem = shard_problem(root, split, index, manifest)
        if problem is not None:
            damaged[(split, index)] = problem
    return damaged


def move_aside(root: str | Path, split: str, index: int) -> Path | None:
    """Move a damaged shard folder to ``shards/<split>/.damaged-<index>-<UTC time>`` (kept as
    evidence, never deleted); returns the new place, ``None`` if there was no folder."""
    path = shard_dir(root, split, index)
    if not path.exists():
        return None
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%f")
    target = path.with_name(f".damaged-{index:05d}-{stamp}")
    os.rename(path, target)
    return target


def read_shard(root: str | Path, split: str, index: int, manifest: dict[str, Any] | None = None) -> TensorDict:
    """Shard ``index`` of ``split``, verified (:func:`shard_problem`) before a byte is mapped."""
    path = shard_dir(root, split, index)
    manifest = manifest if manifest is not None else read_manifest(root)
    problem = shard_problem(root, split, index, manifest)
    if problem is not None:
        raise DatasetError(f"shard {path} is unusable: {problem}; rerun `swarmcast simulate` with the same "
                           "arguments: it moves the damaged shard aside and simulates it again")
    try:
        episodes = TensorDict.load_memmap(path).to_tensordict()
    except Exception as err:
        raise DatasetError(f"shard {path} is corrupt ({type(err).__name__}: {err}); rerun `swarmcast simulate` "
                           "with the same arguments to rebuild it") from err
    want = expected_seeds(manifest, split, index)
    have = [int(s) for s in episodes[keys.SCENARIO_SEED].tolist()] if keys.SCENARIO_SEED in episodes.keys(True) else []
    if want and have != want:
        raise DatasetError(f"shard {path} holds the scenarios {have}, the manifest assigns {want} (a shard of "
                           "another dataset?); rerun `swarmcast simulate` with the same arguments to rebuild it")
    return episodes


def load_episodes(root: str | Path, split: str = "train", successful_only: bool = False,
                  require_complete: bool = True) -> TensorDict:
    """All episodes of ``split`` as one TensorDict with batch ``[S]`` (keys: ``docs/dataset.md``).

    ``successful_only`` keeps the episodes flagged ``("episode","success")`` (the paper trains on
    successful episodes only). ``require_complete=False`` reads the shards of a dataset whose
    manifest is not yet marked complete (what ``simulate`` does while finalising it).

    Example:
        >>> # episodes = load_episodes("datasets/tiny", "train"); episodes["agents", "plan"].shape
        >>> # torch.Size([S, T, N, 16, 3])
    """
    manifest = read_manifest(root)
    if require_complete and manifest.get("status") != "complete":
        raise DatasetError(f"dataset {root} is not complete (status {manifest.get('status')!r}); rerun "
                           "`swarmcast simulate` with the same arguments to resume it")
    shards = manifest.get("shards")
    if not isinstance(shards, dict):
        raise DatasetError(f"{Path(root) / 'manifest.json'}: field 'shards' must map each split to its shard "
                           f"count, got {type(shards).__name__}; rerun `swarmcast simulate` into a new folder")
    n_shards = shards.get(split)
    if n_shards is None:
        raise DatasetError(f"dataset {root} has no split {split!r}; it has {sorted(shards)}")
    parts = [read_shard(root, split, i, manifest) for i in range(int(n_shards))]
    if not parts:
        raise DatasetError(f"split {split!r} of {root} is empty")
    episodes = torch.cat(parts, dim=0)
    if successful_only:
        episodes = episodes[episodes.get(keys.EPISODE_SUCCESS)]
    return episodes
