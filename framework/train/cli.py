"""``swarmcast fit|validate|test|predict``: a ``LightningCLI`` over ``PredictionTask`` and
``PredictionDataModule``, with registered plugins preloaded (short ``class_path`` names in YAML),
MLflow on an explicit sqlite store by default, the resolved config logged as a run artifact, and
resumption from a checkpoint continuing the same MLflow run.

The predictor is built once, by the registry (:class:`swarmcast.core.lightning_cli.SwarmcastLightningCLI`),
and that object is the one checked for trainable weights before the trainer is made.

Example:
    >>> from swarmcast.train.cli import RunTags
    >>> RunTags("recipes/tiny/eg.yaml", seed=0).seed
    0
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import mlflow
from lightning.pytorch.cli import SaveConfigCallback

from swarmcast.core.config import ConfigError
from swarmcast.core.contracts import Predictor, message_codec
from swarmcast.core.lightning_cli import SwarmcastLightningCLI, default_logger, lightning_args, run_name
from swarmcast.core.lightning_cli import config_get as _get
from swarmcast.core.output import is_verbose
from swarmcast.core.preflight import preflight
from swarmcast.core.registry import plugin_versions
from swarmcast.core.store import StoreClient, process_tags
from swarmcast.core.tracking import (
    LIGHTNING_MLFLOW_LOGGERS,
    MLFLOW_LOGGER,
    git_sha,
    logger_text,
    prepare_logger_store,
    tag_logger,
)
from swarmcast.data.datamodule import PredictionDataModule
from swarmcast.data.manifest import DatasetError
from swarmcast.predictors.weights import (
    PREDICTOR_TAG,
    RUN_ID_TAG,
    TRAINED_IN_TAG,
    CheckpointError,
    load_checkpoint,
)
from swarmcast.train.checkpoint_io import use_atomic_checkpoints
from swarmcast.train.checkpoint_lock import first_rank, lock_checkpoint_folder
from swarmcast.train.progress import StageProgress
from swarmcast.train.task import PredictionTask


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
        logger_text(logger, self.parser.dump(self.config, skip_none=False), "config.yaml")


def predictor_plugins(predictor: Any) -> dict[str, str]:
    """``{"plugin.<Class>": "dist==version"}`` for the predictor and every predictor inside it."""

    versions = plugin_versions(["predictors"])
    names = {type(m).__name__ for m in predictor.modules() if isinstance(m, Predictor)}
    return {f"plugin.{name}": versions.get(name, "unregistered") for name in sorted(names)}


class RunTags(L.Callback):
    """Tags every fit/validate/test run: recipe, seed, predictor and its plugins' versions, loss,
    latent size, dataset and its hash, git sha (MLflow or any logger with ``experiment.set_tag``)."""

    def __init__(self, recipe: str = "", seed: int | None = None) -> None:
        self.recipe, self.seed = recipe, seed

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        logger = trainer.logger
        if not trainer.is_global_zero or logger is None or not hasattr(logger, "experiment"):
            return

        predictor = pl_module.predictor
        codec = message_codec(predictor)
        datamodule = trainer.datamodule
        tags = {"predictor": type(predictor).__name__, "stage": stage, "job": "train",
                "loss": "kkt" if pl_module.hparams.kkt_beta > 0 else "l2",
                "latent_dim": str(codec.latent_dim) if codec is not None else "",
                "dataset": str(getattr(datamodule, "dataset", "")), "recipe": self.recipe,
                "seed": "" if self.seed is None else str(self.seed), "git_sha": git_sha(),
                **predictor_plugins(predictor)}
        dataset_hash = getattr(datamodule, "dataset_hash", None)
        if dataset_hash:
            tags["dataset_hash"] = str(dataset_hash)

        tag_logger(logger, {**tags, **process_tags()})


class SwarmcastCLI(SwarmcastLightningCLI):
    """The Lightning CLI of swarmcast (see the module docstring)."""

    def __init__(self, args: list[str] | None = None, runs_dir: str = "runs", recipe: str | None = None) -> None:
        self.recipe = recipe
        self._checkpoint: dict[str, Any] | None = None  # --ckpt_path, loaded weights-only before Lightning does
        self._resumed: tuple[str | None, str] | None = None  # (tracking URI, run id) a fit resumes
        logger = default_logger(runs_dir, run_name=run_name(recipe))
        # The data module shards over ranks itself (evaluation without padding: exact gathered metrics).
        defaults: dict[str, Any] = {"logger": logger, "default_root_dir": str(Path(runs_dir) / "lightning"),
                                    "use_distributed_sampler": False}
        if not is_verbose():
            defaults["enable_progress_bar"] = False  # StageProgress shows one bar per fit/test instead
            defaults["enable_model_summary"] = False
        super().__init__(
            PredictionTask, PredictionDataModule, args=args,
            save_config_callback=ConfigToTracking, save_config_kwargs={"overwrite": True},
            trainer_defaults=defaults, parser_kwargs={"prog": "swarmcast"}, auto_configure_optimizers=False,
        )

    def instantiate_trainer(self, **kwargs: Any):
        self._refuse_untrained()  # the model just built, before the trainer exists
        self._refuse_other_predictor()
        if self._resumed is not None:  # only now, once the checkpoint is known to fit this model
            _reopen_run(*self._resumed)
        trainer = use_atomic_checkpoints(super().instantiate_trainer(**kwargs))  # best.ckpt replaced whole
        sub = self.config.get(self.subcommand, self.config) if self.subcommand else self.config
        seed = sub.get("seed_everything") if hasattr(sub, "get") else None
        trainer.callbacks.append(RunTags(self.recipe or "", seed if isinstance(seed, int) else None))
        if not is_verbose():
            trainer.callbacks.append(StageProgress(run_name(self.recipe) or ""))
        return trainer

    def instantiate_classes(self) -> None:
        """Build model, data and trainer; a constructor's ``ValueError`` (a rejected recipe value) is one
        :class:`ConfigError` naming the recipe, and a learned predictor evaluated without weights is refused
        before the trainer is made (:meth:`instantiate_trainer`), so before any data is read."""

        try:
            super().instantiate_classes()
        except (ConfigError, DatasetError) as err:
            if self.recipe and str(self.recipe) not in str(err):
                raise type(err)(f"{self.recipe}: {err}") from err
            raise
        except ValueError as err:
            raise ConfigError(f"{self.recipe or 'config'}: {' '.join(str(err).split())}") from err

    def _refuse_untrained(self) -> None:
        """``swarmcast test|validate|predict`` of a predictor with trainable weights and no ``--ckpt_path``,
        ``model.init_from`` or ``model.allow_untrained: true``: a :class:`CheckpointError` naming the recipe
        and the checkpoint its ModelCheckpoint writes; checked on the model the registry just built."""
        if self.subcommand not in ("test", "validate", "predict"):
            return
        sub = self.config.get(self.subcommand, self.config)
        model = self.model
        if _get(sub, "ckpt_path") or model._has_weights or model.hparams.allow_untrained:
            return
        raise self._untrained_error(type(model.predictor).__name__, sub)

    def _refuse_other_predictor(self) -> None:
        """``--ckpt_path`` of another predictor class: one :class:`CheckpointError`, before the trainer
        (so before a resumed run is reopened, or any data is read)."""
        saved = (self._checkpoint or {}).get(PREDICTOR_TAG)
        mine = type(self.model.predictor).__name__
        if saved is not None and saved != mine:
            sub = self.config.get(self.subcommand, self.config)
            raise CheckpointError(
                f"--ckpt_path: {_get(sub, 'ckpt_path')} holds a {saved} predictor but {self.recipe or 'the config'} "
                f"builds {mine}; point --ckpt_path to a {mine} checkpoint or change model.predictor")

    def _untrained_error(self, predictor: str, sub: Any) -> CheckpointError:
        hint = _checkpoint_hint(_get(_get(sub, "trainer"), "callbacks"))
        return CheckpointError(
            f"{self.recipe or 'config'}: {predictor} has trainable weights but none are loaded (no --ckpt_path, no "
            f"model.init_from): `swarmcast {self.subcommand}` would evaluate random weights; pass --ckpt_path "
            f"{hint or 'PATH/best.ckpt'} (train it first with swarmcast fit), set model.init_from, or pass "
            "--model.allow_untrained true if random weights are what you want")

    def _parse_ckpt_path(self) -> None:
        """``--ckpt_path`` loaded by us first (weights-only, a missing, truncated, text or unsafe file one
        :class:`CheckpointError` naming it), then Lightning reads its hyperparameters from it."""
        subcommand = self.config.get("subcommand")
        ckpt = _get(self.config.get(subcommand) if subcommand else None, "ckpt_path")
        if _is_local_checkpoint(ckpt):
            self._checkpoint = load_checkpoint(str(ckpt), "--ckpt_path")
        super()._parse_ckpt_path()

    def before_instantiate_classes(self) -> None:
        sub = self.config.get(self.subcommand, self.config) if self.subcommand else self.config
        preflight(sub, where=self.recipe or "config")  # every plugin's contract, before any data or run
        if self.subcommand == "fit":
            _refuse_unmonitored_checkpoint(sub, self.recipe or "config")
            _lock_checkpoint_folders(sub)
        # The store made safe for concurrent processes; resuming from a checkpoint continues the
        # MLflow run it came from (back to RUNNING: the killed process could not close it).
        logger = _get(_get(sub, "trainer"), "logger")
        if "MLFlowLogger" not in str(_get(logger, "class_path") or ""):
            return
        if str(_get(logger, "class_path")) in LIGHTNING_MLFLOW_LOGGERS:  # a recipe naming Lightning's own
            logger["class_path"] = MLFLOW_LOGGER  # same arguments; locked writes retried, a stop ends KILLED

        init_args = _get(logger, "init_args")
        if init_args is not None:
            prepare_logger_store(init_args)  # an MLflow server that does not answer: one line, now
        run_id = (self._checkpoint or {}).get(RUN_ID_TAG)
        if not run_id:
            return
        if init_args is None:
            logger["init_args"] = init_args = {}
        if self.subcommand != "fit":
            # test/validate/predict open a run of their own, linked to the training run: continuing
            # the fit's run would reopen a killed fit as FINISHED, and MLflow refuses the test's
            # parameters wherever they differ from the fit's (e.g. data.max_samples).
            tags = dict(_get(init_args, "tags") or {})
            init_args["tags"] = {**tags, TRAINED_IN_TAG: run_id}
            return
        init_args["run_id"] = run_id
        self._resumed = (_get(init_args, "tracking_uri"), str(run_id))  # reopened once the model is checked


def _is_local_checkpoint(ckpt: Any) -> bool:
    """A ``--ckpt_path`` naming a local file (not Lightning's ``last``/``best``/``hpc``/``registry`` or a URL)."""
    text = str(ckpt or "")
    return bool(text) and text not in ("last", "best", "hpc") and not text.startswith("registry") and "://" not in text


def _lock_checkpoint_folders(sub: Any) -> None:
    """Hold every ``ModelCheckpoint`` folder of this fit for the process (one fit per folder)."""
    if not first_rank():
        return
    for _, init_args in _checkpoint_callbacks(_get(_get(sub, "trainer"), "callbacks")):
        dirpath = _get(init_args, "dirpath")
        if dirpath and "://" not in str(dirpath):
            lock_checkpoint_folder(str(dirpath))


def _reopen_run(uri: str | None, run_id: str) -> None:
    """Mark a resumed run ``RUNNING`` again (it ends ``FINISHED`` or ``FAILED`` with this process)."""
    if not uri:
        return


    client = StoreClient(str(uri))
    try:
        client.update_run(run_id, status="RUNNING")
        for key, value in process_tags().items():  # this process owns it now (see reap_orphans)
            client.set_tag(run_id, key, value)
    except mlflow.exceptions.MlflowException:
        return  # the run is gone (another store, deleted): Lightning opens it or reports it


def _checkpoint_callbacks(callbacks: Any) -> list[tuple[int, Any]]:
    """``(index, init_args)`` of every ``ModelCheckpoint`` among ``trainer.callbacks`` (config form)."""
    found = []
    for n, callback in enumerate(callbacks or []):
        if str(_get(callback, "class_path") or "").endswith("ModelCheckpoint"):
            found.append((n, _get(callback, "init_args")))
    return found


def _checkpoint_hint(callbacks: Any) -> str | None:
    """``<dirpath>/best.ckpt`` of the first ``ModelCheckpoint`` with a ``dirpath`` (where fit writes it)."""
    for _, init_args in _checkpoint_callbacks(callbacks):
        dirpath = _get(init_args, "dirpath")
        if dirpath:
            return str(Path(str(dirpath)) / f"{_get(init_args, 'filename') or 'best'}.ckpt")
    return None


def _refuse_unmonitored_checkpoint(sub: Any, recipe: str) -> None:
    """A ``ModelCheckpoint`` monitoring a ``val/`` metric with no validation split (``data.val_fraction: 0``
    or ``trainer.limit_val_batches: 0``) never writes its best checkpoint: refuse before training."""
    data, trainer = _get(sub, "data"), _get(sub, "trainer")
    val_fraction, limit = _get(data, "val_fraction"), _get(trainer, "limit_val_batches")
    field = ("data.val_fraction" if val_fraction is not None and float(val_fraction) == 0 else
             "trainer.limit_val_batches" if limit is not None and float(limit) == 0 else None)
    if field is None:
        return
    for n, init_args in _checkpoint_callbacks(_get(trainer, "callbacks")):
        monitor = str(_get(init_args, "monitor") or "")
        if monitor.startswith("val/"):

            raise ConfigError(
                f"{recipe}: {field} is 0, so no validation runs, but trainer.callbacks[{n}] (ModelCheckpoint) "
                f"monitors {monitor!r}: it would never write its best checkpoint; set {field} > 0 (e.g. "
                "data.val_fraction: 0.2) or monitor a training metric (monitor: train/loss)")


def main(argv: list[str] | None = None) -> int:
    """``swarmcast fit|validate|test|predict`` of a training recipe (closed-loop recipes: :mod:`swarmcast.eval.cli`)."""
    args, task, recipe = lightning_args(argv)
    if task is not None:
        raise SystemExit(f"unknown recipe __task__ {task!r} for training (closed-loop recipes: swarmcast test)")
    SwarmcastCLI(args=args, recipe=recipe)
    return 0
