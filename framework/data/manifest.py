"""The dataset manifest (``manifest.json``): what made a dataset, and whether it is complete.

A dataset folder holds ``manifest.json`` and ``shards/<split>/<index>/`` TensorDict memmaps. The
manifest records the format, the resolved config and its hash, the seeds of every split, the
package and plugin versions, and (once complete) the episode counts, successes and per-episode
stats. It is written atomically (temp file + rename) so a killed run never leaves half a manifest.

Example:
    >>> from swarmcast.data.manifest import FORMAT_NAME
    >>> FORMAT_NAME
    'swarmcast-dataset'
"""

from __future__ import annotations

import json
import platform
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from swarmcast.core.config import config_hash
from swarmcast.core.files import atomic_write_text
from swarmcast.core.registry import plugin_versions

FORMAT_NAME = "swarmcast-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
#: The config sections that determine a dataset's content: the manifest's ``config`` and the hash of
#: exactly these (``config_hash``, also sealed into every shard's marker).
CONFIG_SECTIONS = ("simulation", "scenario", "dmpc", "model", "sensing", "channel", "predictor", "controller")


class DatasetError(ValueError):
    """A dataset folder that cannot be used as asked (foreign, corrupt, another config, finished)."""


def package_versions() -> dict[str, str]:
    """Versions of the packages a dataset depends on, plus the registered plugins."""

    out = {"python": platform.python_version()}
    for name in ("swarmcast", "torch", "tensordict", "torchrl", "numpy", "piqp", "clarabel", "qpth"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"

    out.update({f"plugin:{k}": v for k, v in plugin_versions().items()})
    return out


def read_manifest(root: str | Path) -> dict[str, Any]:
    """Parsed manifest of ``root``; :class:`DatasetError` if missing, unreadable or foreign."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{root} is not a swarmcast dataset (no {MANIFEST}); create one with "
                           "`swarmcast simulate --config recipes/tiny/simulate.yaml --out DIR`")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path} is corrupt ({err}); move the folder aside and rerun `swarmcast simulate`") from err
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        if not isinstance(data, dict):
            raise DatasetError(f"{path} holds a JSON {type(data).__name__}, not a swarmcast dataset manifest (a "
                               "mapping); point to a folder written by `swarmcast simulate`")
        raise DatasetError(f"{path} is not a swarmcast dataset manifest (format={data.get('format')!r}); point "
                           "to a folder written by `swarmcast simulate`")
    _check_shape(path, data)
    if int(data.get("format_version", -1)) > FORMAT_VERSION:
        raise DatasetError(f"{path} has format_version {data['format_version']}, newer than this swarmcast "
                           f"({FORMAT_VERSION}); upgrade swarmcast")
    _check_sealed(path, data)
    return data


def _check_sealed(path: Path, data: dict[str, Any]) -> None:
    """The manifest's ``config`` must hash to its ``config_hash``, and that hash must be the one the
    shards' markers were sealed with (written beside the shards' files, so an edit of the manifest's
    config, with or without its hash, does not pass): otherwise the config no longer describes the
    episodes, and loaders would take the edited one as the truth."""
    fix = "restore the manifest.json the dataset was written with, or simulate the dataset again into a new folder"
    if "config" not in data or "config_hash" not in data:
        return
    recomputed = config_hash({k: data["config"][k] for k in CONFIG_SECTIONS if k in data["config"]})
    if recomputed != data["config_hash"]:
        raise DatasetError(f"{path}: its config does not hash to its config_hash {data['config_hash']} (it hashes "
                           f"to {recomputed}): the manifest was edited; {fix}")
    sealed = set()
    for marker in sorted(path.parent.glob("shards/*/[0-9]*/.complete"))[:64]:
        try:
            record = json.loads(marker.read_text(errors="replace"))
        except (OSError, json.JSONDecodeError):
            continue  # a damaged or legacy marker: the shard check names it
        if isinstance(record, dict) and record.get("dataset"):
            sealed.add(record["dataset"])
    if sealed and data["config_hash"] not in sealed:
        raise DatasetError(f"{path}: its config_hash {data['config_hash']} is not the one its shards were written "
                           f"with ({', '.join(sorted(sealed))}): the manifest was edited; {fix}")


#: Top-level manifest fields the loaders index, and the JSON type each must have.
MANIFEST_FIELDS: dict[str, tuple[type, str]] = {
    "format_version": (int, "an integer"), "status": (str, "a string"), "config": (dict, "a mapping"),
    "config_hash": (str, "a string"), "shard_size": (int, "an integer"),
    "shards": (dict, "a mapping of split to shard count"), "seeds": (dict, "a mapping of split to seeds"),
}


def _check_shape(path: Path, data: dict[str, Any]) -> None:
    """A manifest of our format whose fields have the wrong types (hand-edited, or written by a
    tool that only looks like ours) is refused with the field named, not a crash in a loader."""
    fix = "point to a folder written by `swarmcast simulate` (or simulate it again into a new folder)"
    for name, (kind, text) in MANIFEST_FIELDS.items():
        if name in data and not isinstance(data[name], kind):
            raise DatasetError(f"{path}: field {name!r} must be {text}, got {type(data[name]).__name__} "
                               f"{str(data[name])[:60]!r}; the manifest is damaged: {fix}")
    for name in ("shards", "seeds"):
        for split, value in (data.get(name) or {}).items():
            ok = isinstance(value, int) and not isinstance(value, bool) if name == "shards" else isinstance(value, list)
            if not ok:
                raise DatasetError(f"{path}: field {name}.{split} must be "
                                   f"{'an integer' if name == 'shards' else 'a list of seeds'}, got "
                                   f"{str(value)[:60]!r}; the manifest is damaged: {fix}")


def check_delivery(manifest: dict[str, Any], dataset: str | Path, channel: str, delivery: str) -> None:
    """Refuse a ``delivery: graph`` channel on a dataset whose manifest records no delivery rule
    (``manifest["regime"]["delivery"]``): it was simulated before graph delivery, when every drone
    heard every broadcast, so its oracle plans and metrics are of another radio.

    >>> check_delivery({"regime": {"delivery": "graph"}}, "d", "Lossy", "graph")
    >>> try:
    ...     check_delivery({}, "datasets/old", "Lossy", "graph")
    ... except DatasetError as err:
    ...     print(str(err)[:58])
    dataset datasets/old records no channel delivery (simulate
    """
    recorded = (manifest.get("regime") or {}).get("delivery")
    if recorded is None and delivery == "graph":
        raise DatasetError(
            f"dataset {dataset} records no channel delivery (simulated before graph delivery, every drone "
            f"hearing every broadcast) and cannot be evaluated with channel {channel} (delivery: graph): "
            "rebuild it with `swarmcast simulate`, or give the channel `delivery: broadcast`")


def write_manifest(root: str | Path, manifest: dict[str, Any]) -> None:
    """Atomically (re)write ``root/manifest.json``."""
    atomic_write_text(Path(root) / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True, default=str))
