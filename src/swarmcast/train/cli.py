"""``swarmcast fit|validate|test|predict``: a ``LightningCLI`` over ``PredictionTask`` and
``PredictionDataModule``, with registered plugins preloaded (short ``class_path`` names in YAML),
MLflow on an explicit sqlite store by default, the resolved config logged as a run artifact, and
resumption from a checkpoint continuing the same MLflow run.

Example:
    >>> from swarmcast.train.cli import default_logger
    >>> default_logger("runs")["class_path"]
    'lightning.pytorch.loggers.MLFlowLogger'
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

from swarmcast.data.datamodule import PredictionDataModule
from swarmcast.train.task import RUN_ID_TAG, PredictionTask
from swarmcast.core.tracking import default_tracking_uri


def default_logger(runs_dir: str = "runs", experiment: str = "swarmcast-train") -> dict[str, Any]:
    runs = Path(runs_dir).resolve()
    return {
        "class_path": "lightning.pytorch.loggers.MLFlowLogger",
        "init_args": {"experiment_name": experiment, "tracking_uri": default_tracking_uri(runs),
                      "artifact_location": (runs / "artifacts").as_uri(), "log_model": False},
    }


def preload_plugins() -> None:
    """Import every registered predictor so jsonargparse resolves short class names."""
    import warnings

    from swarmcast.core.registry import registry

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        registry("predictors").load_all(warn=False)


class ConfigToTracking(SaveConfigCallback):
    """Save the resolved config next to the checkpoints and as an MLflow artifact, with run tags."""

    def setup(self, trainer, pl_module, stage: str) -> None:
        if self.already_saved:
            return
        # MLflow has no local log_dir: keep a copy in the trainer's root folder instead.
        folder = Path(trainer.log_dir or trainer.default_root_dir)
        if trainer.is_global_zero:
            folder.mkdir(parents=True, exist_ok=True)
            self.parser.save(self.config, str(folder / self.config_filename), skip_none=False, overwrite=True,
                             multifile=self.multifile)
            self.save_config(trainer, pl_module, stage)
            self.already_saved = True
        self.already_saved = trainer.strategy.broadcast(self.already_saved)

    def save_config(self, trainer, pl_module, stage: str) -> None:
        logger = trainer.logger
        if logger is None or not hasattr(logger, "run_id") or not hasattr(logger, "experiment"):
            return
        text = self.parser.dump(self.config, skip_none=False)
        logger.experiment.log_text(logger.run_id, text, "config.yaml")
        predictor = type(pl_module.predictor).__name__
        tags = {"predictor": predictor, "stage": stage,
                "loss": "kkt" if pl_module.hparams.kkt_beta > 0 else "l2",
                "latent_dim": str(getattr(pl_module.predictor, "latent_dim", "")),
                "dataset": str(getattr(trainer.datamodule, "dataset", ""))}
        from swarmcast.core.tracking import git_sha

        tags["git_sha"] = git_sha()
        datamodule = trainer.datamodule
        if getattr(datamodule, "dataset_hash", None):
            tags["dataset_hash"] = datamodule.dataset_hash
        for key, value in tags.items():
            logger.experiment.set_tag(logger.run_id, key, value)


class SwarmcastCLI(LightningCLI):
    """The Lightning CLI of swarmcast (see the module docstring)."""

    def __init__(self, args: list[str] | None = None, runs_dir: str = "runs") -> None:
        preload_plugins()
        super().__init__(
            PredictionTask, PredictionDataModule, args=args,
            save_config_callback=ConfigToTracking, save_config_kwargs={"overwrite": True},
            trainer_defaults={"logger": default_logger(runs_dir),
                              "default_root_dir": str(Path(runs_dir) / "lightning")},
            parser_kwargs={"prog": "swarmcast"}, auto_configure_optimizers=False,
        )

    def before_instantiate_classes(self) -> None:
        # Resuming from a checkpoint continues the MLflow run it came from.
        sub = self.config.get(self.subcommand, self.config) if self.subcommand else self.config
        ckpt = sub.get("ckpt_path") if hasattr(sub, "get") else None
        logger = sub.get("trainer", {}).get("logger") if hasattr(sub, "get") else None
        if ckpt and Path(str(ckpt)).is_file() and isinstance(logger, dict) and "MLFlowLogger" in str(
                logger.get("class_path", "")):
            run_id = torch.load(str(ckpt), map_location="cpu", weights_only=False).get(RUN_ID_TAG)
            if run_id:
                logger.setdefault("init_args", {})["run_id"] = run_id


def expand_bases(argv: list[str], scratch: Path | None = None) -> list[str]:
    """Expand ``--config X`` whose YAML has ``__base__: path`` into ``--config base --config X'``.

    The base path is relative to X; bases may chain. ``X'`` (X without the ``__base__`` key) is
    written next to the scratch folder so jsonargparse sees plain LightningCLI configs.
    """
    import tempfile

    import yaml

    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        value = None
        if arg == "--config" and i + 1 < len(argv):
            value, i = argv[i + 1], i + 2
        elif arg.startswith("--config="):
            value, i = arg.split("=", 1)[1], i + 1
        else:
            out.append(arg)
            i += 1
            continue
        chain: list[str] = []
        path = Path(value)
        while path.is_file():
            data = yaml.safe_load(path.read_text()) or {}
            base = data.pop("__base__", None) if isinstance(data, dict) else None
            task = data.pop("__task__", None) if isinstance(data, dict) else None
            if base is None and task is None:
                chain.insert(0, str(path))
                break
            if base is None:  # only the task marker to strip
                folder = Path(tempfile.mkdtemp(prefix="swarmcast-config-", dir=scratch))
                (folder / path.name).write_text(yaml.safe_dump(data, sort_keys=False))
                chain.insert(0, str(folder / path.name))
                break
            folder = Path(tempfile.mkdtemp(prefix="swarmcast-config-", dir=scratch))
            stripped = folder / path.name
            stripped.write_text(yaml.safe_dump(data, sort_keys=False))
            chain.insert(0, str(stripped))
            path = (path.parent / base).resolve()
        else:
            chain.insert(0, str(path))  # let jsonargparse report the missing file
        for item in chain:
            out += ["--config", item]
    return out


def recipe_task(argv: list[str]) -> str | None:
    """The ``__task__`` marker of the recipes named by ``--config`` (or their bases), if any."""
    import yaml

    for n, arg in enumerate(argv):
        value = argv[n + 1] if arg == "--config" and n + 1 < len(argv) else (
            arg.split("=", 1)[1] if arg.startswith("--config=") else None)
        path = Path(value) if value else None
        while path is not None and path.is_file():
            data = yaml.safe_load(path.read_text()) or {}
            if not isinstance(data, dict):
                break
            if data.get("__task__"):
                return str(data["__task__"])
            base = data.get("__base__")
            path = (path.parent / base) if base else None
    return None


class ClosedLoopCLI(LightningCLI):
    """``swarmcast test --config <eval recipe>``: :class:`ClosedLoopEval` over a ``ScenarioDataModule``
    (recipes marked ``__task__: closed_loop``)."""

    def __init__(self, args: list[str] | None = None, runs_dir: str = "runs") -> None:
        from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule

        preload_plugins()
        super().__init__(
            ClosedLoopEval, ScenarioDataModule, args=args, save_config_callback=None,
            trainer_defaults={"logger": default_logger(runs_dir, experiment="swarmcast-eval"),
                              "default_root_dir": str(Path(runs_dir) / "lightning"), "enable_checkpointing": False},
            parser_kwargs={"prog": "swarmcast"}, auto_configure_optimizers=False,
        )


def main(argv: list[str] | None = None) -> int:
    import warnings

    # We pass the expanded argv ourselves (``__base__`` chains), which LightningCLI warns about.
    warnings.filterwarnings("ignore", message=".*LightningCLI's args parameter.*")
    raw = list(argv if argv is not None else sys.argv[1:])
    task = recipe_task(raw)
    args = expand_bases(raw)
    if task == "closed_loop":
        if args and args[0] != "test":
            raise SystemExit(f"swarmcast {args[0]}: closed-loop recipes run with `swarmcast test`")
        ClosedLoopCLI(args=args)
        return 0
    if task is not None:
        raise SystemExit(f"unknown recipe __task__ {task!r} (known: closed_loop)")
    SwarmcastCLI(args=args)
    return 0
