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
import os
import platform
from pathlib import Path
from typing import Any

FORMAT_NAME = "swarmcast-dataset"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"


class DatasetError(ValueError):
    """A dataset folder that cannot be used as asked (foreign, corrupt, another config, finished)."""


def package_versions() -> dict[str, str]:
    """Versions of the packages a dataset depends on, plus the registered plugins."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("swarmcast", "torch", "tensordict", "torchrl", "numpy", "piqp", "clarabel", "qpth"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    from swarmcast.core.registry import plugin_versions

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
        got = f"format={data.get('format')!r}" if isinstance(data, dict) else f"a JSON {type(data).__name__}"
        raise DatasetError(f"{path} is not a swarmcast dataset manifest ({got}); point to a folder written by "
                           "`swarmcast simulate`")
    _check_shape(path, data)
    if int(data.get("format_version", -1)) > FORMAT_VERSION:
        raise DatasetError(f"{path} has format_version {data['format_version']}, newer than this swarmcast "
                           f"({FORMAT_VERSION}); upgrade swarmcast")
    return data


_FIELD_TYPES: dict[str, tuple[type, ...]] = {
    "format_version": (int,), "status": (str,), "config_hash": (str,), "config": (dict,),
    "seeds": (dict,), "shard_size": (int,), "shards": (dict,),
}


def _check_shape(path: Path, data: dict[str, Any]) -> None:
    """A manifest of our format whose fields have the wrong types (hand-edited, or written by a
    tool that only looks like ours) is refused with the field named."""
    for field, types in _FIELD_TYPES.items():
        if field in data and not isinstance(data[field], types):
            raise DatasetError(f"{path}: field {field!r} must be {' or '.join(t.__name__ for t in types)}, got "
                               f"{type(data[field]).__name__}; the manifest was edited or damaged — rerun "
                               "`swarmcast simulate` into a new folder")
    for field in ("shards", "seeds"):
        for split, value in (data.get(field) or {}).items():
            ok = isinstance(value, int) if field == "shards" else isinstance(value, list)
            if not ok:
                raise DatasetError(f"{path}: {field}.{split} must be {'an integer' if field == 'shards' else 'a list'}"
                                   f", got {type(value).__name__}; rerun `swarmcast simulate` into a new folder")


def write_manifest(root: str | Path, manifest: dict[str, Any]) -> None:
    """Atomically (re)write ``root/manifest.json``."""
    path = Path(root) / MANIFEST
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True, default=str))
    os.replace(tmp, path)
