"""Trained weights: the one checkpoint loader (weights only) and the predictor a training recipe trained.

Every path that reads a checkpoint goes through :func:`load_checkpoint`, which unpickles with
``torch.load(weights_only=True)``: tensors, plain containers and numbers only, so a hostile
``.ckpt`` cannot run code. A file that is not a checkpoint, or is truncated, is one clear error
naming the file.

Example:
    >>> from swarmcast.predictors.weights import PREDICTOR_TAG
    >>> PREDICTOR_TAG
    'swarmcast_predictor'
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import warnings
from pathlib import Path
from typing import Any

import torch

from swarmcast.core.config import ConfigError
from swarmcast.core.recipes import checkpoint_dir, load_recipe
from swarmcast.core.registry import instantiate

PREDICTOR_TAG = "swarmcast_predictor"  # the predictor class a checkpoint holds
RUN_ID_TAG = "swarmcast_mlflow_run_id"  # resuming continues the same MLflow run
TRAINED_IN_TAG = "swarmcast.trained_in"  # a test/validate/predict run: the MLflow run that trained its checkpoint
DATASET_TAG = "swarmcast_dataset"  # the dataset a checkpoint was trained on: {"path", "hash", "config"}
CHECKPOINT_MAGIC = (b"PK\x03\x04", b"\x80")  # a torch zip archive, or a legacy pickle


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used (missing, not a checkpoint, unsafe, another predictor)."""


def weights_stamp(path: str | Path) -> list[Any]:
    """``[path, size, sha256]`` of a weights file: what a cached result computed with it records.

    Stamped by content, not by modification time (a file rewritten within the same second, or with
    its time restored, is seen); the digest is cached by ``(path, size, mtime_ns, ctime_ns)`` (a
    write or ``os.utime`` always moves the change time, which no user call can set back).

    >>> import tempfile
    >>> with tempfile.NamedTemporaryFile() as f:
    ...     _ = f.write(b"w"); f.flush(); weights_stamp(f.name)[1:]
    [1, '50e721e49c013f00c62cf59f2163542a9d8df02464efeb615d31051b0fddc326']
    """
    stat = os.stat(path)
    return [str(path), stat.st_size, _file_sha256(str(path), stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns)]


@functools.lru_cache(maxsize=256)
def _file_sha256(path: str, size: int, mtime_ns: int, ctime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_checkpoint(path: str | Path, where: str = "checkpoint") -> dict[str, Any]:
    """The checkpoint dict at ``path``, loaded weights-only on the CPU."""

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{where}: checkpoint {path} does not exist; train it first (swarmcast fit)")
    with path.open("rb") as file:
        head = file.read(4)
    if not head.startswith(CHECKPOINT_MAGIC):
        raise CheckpointError(f"{where}: {path} is not a checkpoint (it begins {head!r}; torch checkpoints are zip "
                              "archives); point to a .ckpt written by swarmcast fit")
    try:
        with warnings.catch_warnings():  # e.g. "Detected pickle protocol 4": the error below says it all
            warnings.simplefilter("ignore")
            ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        lines = [line.strip() for line in str(err).splitlines()]
        found = next((line for line in lines if "GLOBAL" in line or "Unsupported" in line), "")
        raise CheckpointError(f"{where}: {path} holds objects other than weights{f' ({found})' if found else ''}; "
                              "swarmcast loads checkpoints weights-only and will not run code from a file: point "
                              "to a checkpoint written by swarmcast fit") from err
    except Exception as err:  # a damaged file raises whatever the unpickler trips on
        first = str(err).strip().splitlines()[0].split(". ")[0] if str(err).strip() else ""
        raise CheckpointError(f"{where}: {path} is not a readable checkpoint ({type(err).__name__}: {first}); it "
                              "may be truncated: retrain it or point to another file") from err
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("state_dict"), dict):
        raise CheckpointError(f"{where}: {path} is not a Lightning checkpoint (no state_dict)")
    return ckpt


def predictor_state(ckpt: dict[str, Any]) -> dict[str, Any]:
    """The predictor's ``state_dict`` inside a :class:`~swarmcast.train.task.PredictionTask` checkpoint."""
    return {k.removeprefix("predictor."): v for k, v in ckpt["state_dict"].items() if k.startswith("predictor.")}


def load_weights(target: Any, path: str | Path, where: str = "checkpoint") -> dict[str, Any]:
    """Load a checkpoint's predictor weights into ``target`` (refusing another predictor class);
    returns the checkpoint."""
    ckpt = load_checkpoint(path, where)
    saved = ckpt.get(PREDICTOR_TAG)
    if saved is not None and saved != type(target).__name__:
        raise CheckpointError(f"{where}: {path} holds a {saved} predictor but {type(target).__name__} is built here; "
                              f"point it to a {type(target).__name__} checkpoint")
    try:
        target.load_state_dict(predictor_state(ckpt))
    except RuntimeError as err:
        raise CheckpointError(f"{where}: {path} does not fit {type(target).__name__} as configured (different "
                              f"init_args?): {str(err).splitlines()[0]}") from err
    return ckpt


def build_predictor(spec: Any, where: str = "model.predictor") -> Any:
    """A predictor from a ``{"class_path", "init_args"}`` spec (through the registry)."""

    if not isinstance(spec, dict) or "class_path" not in spec:
        raise ConfigError(f"{where} needs class_path (and optional init_args), got {spec!r}")
    return instantiate(spec, "predictors", where=where)


def trained_predictor(recipe_path: str | Path, checkpoint: str | Path | None = None, closed_loop: bool = True,
                      allow_untrained: bool = False):
    """The predictor a training recipe builds, with the weights it trained; returns ``(predictor, info)``.

    Weights: ``checkpoint`` if given, else ``best.ckpt`` in the recipe's ModelCheckpoint folder if
    the recipe trains (``max_epochs > 0``), else the recipe's ``model.init_from`` (e.g. the fusion
    of a separately trained prior and observation), else none (parameter-free predictors). ``closed_loop``
    switches it to what the closed loop runs (:meth:`~swarmcast.core.contracts.Predictor.for_closed_loop`).
    A predictor with trainable weights that loads none is a :class:`CheckpointError` unless
    ``allow_untrained`` (a sweep cell's ``allow_untrained: true``) or the recipe's ``model.allow_untrained``.
    ``info`` = ``{"recipe", "checkpoint", "predictor", "features", "trained_on"}`` (features: the recipe's
    ``data.features`` mapping, so the closed loop builds the inputs the model was trained on; trained_on:
    the ``DATASET_TAG`` record of every loaded checkpoint that has one).
    """

    recipe = load_recipe(recipe_path)
    model = recipe.get("model") or {}
    spec = model.get("predictor")
    if spec is None:
        raise ConfigError(f"recipe {recipe_path} has no model.predictor")
    predictor = build_predictor(spec, f"{recipe_path}: model.predictor")
    trains = int((recipe.get("trainer") or {}).get("max_epochs", 1) or 0) > 0
    folder = checkpoint_dir(recipe)
    if checkpoint is None and trains and folder is not None:
        checkpoint = folder / "best.ckpt"
    loaded: list[str] = []
    trained_on: list[dict[str, Any]] = []  # the datasets the loaded checkpoints were trained on (as fit resolved them)
    if checkpoint is not None:
        trained_on.append(load_weights(predictor, checkpoint, f"{recipe_path}").get(DATASET_TAG))
        loaded.append(str(checkpoint))
    else:
        init_from = model.get("init_from")
        items = {None: init_from} if isinstance(init_from, str) else dict(init_from or {})
        for sub, path in items.items():
            target = predictor if sub is None else getattr(predictor, sub, None)
            if target is None:
                raise ConfigError(f"{recipe_path}: model.init_from names {sub!r}, which "
                                  f"{type(predictor).__name__} does not have")
            trained_on.append(load_weights(target, path, f"{recipe_path}: model.init_from").get(DATASET_TAG))
            loaded.append(str(path))
    trainable = any(p.requires_grad for p in predictor.parameters())
    if trainable and not loaded and not (allow_untrained or model.get("allow_untrained", False)):
        raise CheckpointError(f"{recipe_path}: {type(predictor).__name__} has trainable weights but the recipe loads "
                              "none (max_epochs 0 and no model.init_from): it would fly with random weights; train it, "
                              "point model.init_from (or the sweep cell's checkpoint) to a checkpoint, or set "
                              "allow_untrained: true in the sweep cell (model.allow_untrained: true in the recipe) "
                              "if random weights are intended")
    if closed_loop:
        predictor = predictor.for_closed_loop()
    features = ((recipe.get("data") or {}).get("features")) or {}
    info = {"recipe": str(recipe_path), "checkpoint": ";".join(loaded), "predictor": type(predictor).__name__,
            "features": features, "trained_on": [r for r in trained_on if isinstance(r, dict)]}
    return predictor.eval(), info
