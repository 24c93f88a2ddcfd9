"""Read training recipes outside the Lightning CLI: the merged YAML, the predictor it builds, and the
trained weights it produced — what closed-loop evaluation and ``swarmcast reproduce`` need.

A recipe may name a ``__base__`` YAML (relative path); bases chain and are deep-merged (mappings
merge key by key, everything else is replaced), as ``swarmcast fit`` does through jsonargparse.

Example:
    >>> from swarmcast.core.recipes import deep_merge
    >>> deep_merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}})
    {'a': {'b': 1, 'c': 3}}
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from swarmcast.core.config import ConfigError


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` merged into a copy of ``base`` (mappings recursively, other values replaced)."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_recipe(path: str | Path) -> dict[str, Any]:
    """The recipe at ``path`` with its ``__base__`` chain merged (``ConfigError`` if missing/bad)."""
    path = Path(path)
    seen: list[Path] = []
    layers: list[dict[str, Any]] = []
    while True:
        if not path.is_file():
            raise ConfigError(f"recipe {path} does not exist" + (f" (named as __base__ by {seen[-1]})" if seen else ""))
        if path.resolve() in seen:
            raise ConfigError(f"recipe {path}: __base__ cycle through {[str(p) for p in seen]}")
        seen.append(path.resolve())
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as err:
            raise ConfigError(f"recipe {path} is not valid YAML: {err}") from err
        if not isinstance(data, dict):
            raise ConfigError(f"recipe {path} must be a mapping at the top level")
        base = data.pop("__base__", None)
        data.pop("__task__", None)
        layers.insert(0, data)
        if base is None:
            break
        path = path.parent / str(base)
    merged: dict[str, Any] = {}
    for layer in layers:
        merged = deep_merge(merged, layer)
    return merged


def checkpoint_dir(recipe: dict[str, Any]) -> Path | None:
    """The ``dirpath`` of the recipe's first ``ModelCheckpoint`` callback (where ``best.ckpt`` goes)."""
    for callback in (recipe.get("trainer") or {}).get("callbacks") or []:
        if isinstance(callback, dict) and str(callback.get("class_path", "")).endswith("ModelCheckpoint"):
            dirpath = (callback.get("init_args") or {}).get("dirpath")
            if dirpath:
                return Path(dirpath)
    return None


def _set_closed_loop(spec: dict[str, Any]) -> dict[str, Any]:
    """Closed loop: every message comes from the channel (``message_source: received``), recursively."""
    spec = copy.deepcopy(spec)
    args = spec.setdefault("init_args", {}) or {}
    spec["init_args"] = args
    if "message_source" in args or spec.get("class_path") in ("BayesFusion", "VAE"):
        args["message_source"] = "received"
    for name in ("prior", "observation"):
        if isinstance(args.get(name), dict):
            args[name] = _set_closed_loop(args[name])
            if name == "observation":
                args[name]["init_args"].pop("message_source", None)  # the fusion drives its decoder
    return spec


def build_predictor(spec: dict[str, Any]):
    """Instantiate a ``{"class_path", "init_args"}`` predictor spec through the registry."""
    from swarmcast.core.contracts import Predictor
    from swarmcast.core.registry import resolve_class_path

    if not isinstance(spec, dict) or "class_path" not in spec:
        raise ConfigError(f"a predictor spec needs class_path (and optional init_args), got {spec!r}")
    cls = resolve_class_path("predictors", spec["class_path"], base=Predictor)
    try:
        return cls(**(spec.get("init_args") or {}))
    except TypeError as err:
        raise ConfigError(f"predictor {spec['class_path']}: bad init_args {spec.get('init_args')}: {err}") from err


def trained_predictor(recipe_path: str | Path, checkpoint: str | Path | None = None, closed_loop: bool = True):
    """The predictor a training recipe builds, with the weights it trained; returns ``(predictor, info)``.

    Weights: ``checkpoint`` if given, else ``best.ckpt`` in the recipe's ModelCheckpoint folder if
    the recipe trains (``max_epochs > 0``), else the recipe's ``model.init_from`` (e.g. the fusion
    of separately trained EG and VAE), else none (parameter-free predictors).
    ``info`` = ``{"recipe", "checkpoint", "predictor", "features"}`` (features: the recipe's
    ``data.features`` mapping, so the closed loop builds the inputs the model was trained on).
    """
    import torch

    from swarmcast.train.task import PREDICTOR_TAG

    recipe = load_recipe(recipe_path)
    model = recipe.get("model") or {}
    spec = model.get("predictor")
    if spec is None:
        raise ConfigError(f"recipe {recipe_path} has no model.predictor")
    if closed_loop:
        spec = _set_closed_loop(spec)
    predictor = build_predictor(spec)
    trains = int((recipe.get("trainer") or {}).get("max_epochs", 1) or 0) > 0
    folder = checkpoint_dir(recipe)
    if checkpoint is None and trains and folder is not None:
        checkpoint = folder / "best.ckpt"
    loaded: list[str] = []
    if checkpoint is not None:
        if not Path(checkpoint).is_file():
            raise FileNotFoundError(f"{recipe_path}: checkpoint {checkpoint} does not exist; train it first: "
                                    f"swarmcast fit --config {recipe_path}")
        ckpt = torch.load(str(checkpoint), map_location="cpu", weights_only=False)
        saved = ckpt.get(PREDICTOR_TAG)
        if saved is not None and saved != type(predictor).__name__:
            raise ConfigError(f"checkpoint {checkpoint} holds a {saved} predictor but {recipe_path} builds "
                              f"{type(predictor).__name__}; point the evaluation to a {type(predictor).__name__} "
                              "checkpoint")
        _load(predictor, ckpt, str(checkpoint))
        loaded.append(str(checkpoint))
    else:
        init_from = model.get("init_from")
        items = {None: init_from} if isinstance(init_from, str) else dict(init_from or {})
        for sub, path in items.items():
            target = predictor if sub is None else getattr(predictor, sub)
            if not Path(path).is_file():
                raise FileNotFoundError(f"{recipe_path}: model.init_from {path} does not exist; train that row first")
            _load(target, torch.load(str(path), map_location="cpu", weights_only=False), str(path))
            loaded.append(str(path))
    features = ((recipe.get("data") or {}).get("features")) or {}
    info = {"recipe": str(recipe_path), "checkpoint": ";".join(loaded), "predictor": type(predictor).__name__,
            "features": features}
    return predictor.eval(), info


def _load(target: Any, ckpt: dict[str, Any], where: str) -> None:
    state = {k.removeprefix("predictor."): v for k, v in ckpt["state_dict"].items() if k.startswith("predictor.")}
    try:
        target.load_state_dict(state)
    except RuntimeError as err:
        raise ConfigError(f"checkpoint {where} does not fit {type(target).__name__} as the recipe builds it "
                          f"(different init_args?): {str(err).splitlines()[0]}") from err
