"""``swarmcast fit|validate|test|predict``: a ``LightningCLI`` over ``PredictionTask`` and
``PredictionDataModule``, with registered plugins preloaded (short ``class_path`` names in YAML),
MLflow on an explicit sqlite store by default, the resolved config logged as a run artifact, and
resumption from a checkpoint continuing the same MLflow run.

Example:
    >>> from swarmcast.tasks.lightning_cli import default_logger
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
from swarmcast.tasks.prediction import RUN_ID_TAG, PredictionTask
from swarmcast.tracking import default_tracking_uri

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

    from swarmcast.registry import registry

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        registry("predictors").load_all(warn=False)


class ConfigToTracking(SaveConfigCallback):
    """Save the resolved config next to the checkpoints and as an MLflow artifact, with run tags."""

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
        from swarmcast.tracking import git_sha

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
            trainer_defaults={"logger": default_logger(runs_dir), "default_root_dir": str(Path(runs_dir) / "lightning")},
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


def main(argv: list[str] | None = None) -> int:
    SwarmcastCLI(args=argv if argv is not None else sys.argv[1:])
    return 0
