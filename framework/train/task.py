"""``PredictionTask``: a predictor plugin trained with its own loss terms and the paper's KKT loss (Lightning).

Loss = ``Σ_name w_name · term_name`` over the predictor's :meth:`~swarmcast.core.contracts.Predictor.loss_terms`
(weights: the predictor's ``loss_weights``, overridden by ``loss_weights`` here; a missing name
weighs 1) and, when ``kkt_beta > 0``, the ``l2`` term is replaced by the KKT loss
``kkt_alpha·‖Ũ−U‖² + kkt_beta·‖Ũ−U*_QP‖²`` where ``U*_QP`` solves the target's DMPC QP rebuilt with
the *predicted* plans of the target's neighbours (the batch must then carry the ``("kkt", ...)``
entries built by ``PredictionDataModule(kkt=True)``; docs/predictors.md §4). After every validation
epoch the predictor calibrates itself on its own residuals
(:meth:`~swarmcast.core.contracts.Predictor.calibration_residuals`)::

    reads   the predictor's in_keys [b], ("target","plan") [b,16,3] (m, world)
            optionally ("kkt","slots") TensorDict [b,K] of the neighbours' predictor inputs,
            ("kkt","slot_valid"|"slot_is_ego") [b,K], ("kkt","ego_plan") [b,16,3], ("kkt","qp",·) [b,...]
    logs    train/loss, train/<term> for every loss term, train/kkt, train/qp_fail_rate,
            val/loss, val/l2, val/error_step_{1..16} (mean Euclidean error, m), val/rmse_step_{h}, val/ade,
            and the same under test/; a plot of error against horizon step at test time

Example:
    >>> from swarmcast.train.task import PredictionTask
    >>> from swarmcast.core.registry import role_class
    >>> PredictionTask(role_class("oracle")()).hparams.lr
    0.0001
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import matplotlib.pyplot as plt
import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import MessagePredictor, Predictor
from swarmcast.core.files import atomic_save_figure
from swarmcast.core.tracking import logger_figure
from swarmcast.dmpc.kkt import KKTLayer
from swarmcast.dmpc.problem import DMPCInputs
from swarmcast.nn.losses import horizon_errors, kkt_loss, l2
from swarmcast.predictors.weights import DATASET_TAG, PREDICTOR_TAG, RUN_ID_TAG, CheckpointError, load_weights
from swarmcast.qp.solve import Backend
from swarmcast.sim.plotting import use_agg


class PredictionTask(L.LightningModule):
    """Train/evaluate one predictor. ``init_from`` warm-starts from a checkpoint (KKT fine-tuning)."""

    def __init__(
        self,
        predictor: Predictor,
        lr: float = 1e-4,
        loss_weights: dict[str, float] | None = None,
        kkt_alpha: float = 1.0,
        kkt_beta: float = 0.0,
        kkt_backend: Backend = "condensed",
        init_from: str | dict[str, str] | None = None,
        allow_untrained: bool = False,
    ) -> None:
        super().__init__()
        for name, weight in (loss_weights or {}).items():
            if not isinstance(weight, int | float) or weight < 0:
                raise ValueError(f"model.loss_weights.{name} must be a number >= 0, got {weight!r}")
        self.save_hyperparameters(ignore=["predictor"])
        self.predictor = predictor
        self._weights = {**predictor.loss_weights, **(loss_weights or {})}
        self._checked_weights = False
        self._kkt_layer = None
        self._errors: dict[str, list[torch.Tensor]] = {"val": [], "test": []}
        self._loss_sums: dict[str, list[torch.Tensor]] = {"val": [], "test": []}  # [loss·b, l2·b, b] per batch
        self._residuals: dict[str, list[torch.Tensor]] = {}
        self._has_weights = not any(p.requires_grad for p in predictor.parameters())  # nothing to train
        if isinstance(init_from, str):
            self.load_predictor_weights(init_from)
        elif init_from:
            for name, path in init_from.items():
                self.load_predictor_weights(path, submodule=name)

    # --- checkpoints -------------------------------------------------------------------------
    def load_predictor_weights(self, path: str, submodule: str | None = None) -> None:
        """Load a checkpoint's predictor weights into the predictor (or into one of its sub-predictors,
        e.g. ``prior``/``observation`` of a fusion, trained separately as the paper does)."""
        target = self.predictor if submodule is None else getattr(self.predictor, submodule, None)
        if target is None:
            raise ValueError(f"model.init_from: {type(self.predictor).__name__} has no sub-predictor {submodule!r}")
        load_weights(target, path, "model.init_from" + (f".{submodule}" if submodule else ""))
        self._has_weights = True

    def _check_predictor_class(self, checkpoint: dict[str, Any]) -> None:
        saved = checkpoint.get(PREDICTOR_TAG)
        mine = type(self.predictor).__name__
        if saved is not None and saved != mine:
            raise ValueError(f"checkpoint holds a {saved} predictor but the recipe builds {mine}; point "
                             f"ckpt_path/init_from to a {mine} checkpoint or change model.predictor")

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint[PREDICTOR_TAG] = type(self.predictor).__name__
        run_id = getattr(self.logger, "run_id", None)
        if run_id:
            checkpoint[RUN_ID_TAG] = run_id
        trained_on = self.trained_on()
        if trained_on is not None:
            checkpoint[DATASET_TAG] = trained_on

    #: The manifest sections a closed-loop evaluation compares with the dataset it flies.
    DATASET_SECTIONS = ("scenario", "dmpc", "model", "channel")

    def trained_on(self) -> dict[str, Any] | None:
        """``{"path", "hash", "config"}`` of the dataset this run trains on, as the command resolved it
        (``--data.dataset`` included), saved in every checkpoint: a closed-loop evaluation checks its
        scenarios against it (``config``: the manifest's scenario, dmpc, model and channel sections)."""
        datamodule = getattr(self._trainer, "datamodule", None) if self._trainer is not None else None
        manifest = getattr(datamodule, "manifest", None)
        if not isinstance(manifest, dict):
            return None
        config = manifest.get("config") or {}
        return {"path": str(Path(datamodule.dataset).resolve()), "hash": str(manifest.get("config_hash", "")),
                "config": {section: config.get(section, {}) for section in self.DATASET_SECTIONS}}

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self._check_predictor_class(checkpoint)
        self._has_weights = True

    def feature_needs(self) -> dict[str, int]:
        """Feature options the predictor's calibration needs in the validation batches, which the data
        module adds (``FeatureConfig`` fields): ``{"message_ages": A}`` when a message predictor in it
        calibrates a per-age message covariance (``message_ages = A``), else ``{}``."""
        ages = max((int(getattr(m, "message_ages", 0) or 0) for m in self.predictor.modules()
                    if isinstance(m, MessagePredictor)), default=0)
        return {"message_ages": ages} if ages > 0 else {}

    def on_fit_start(self) -> None:
        self._has_weights = True  # trained from here on

    def _refuse_untrained(self, stage: str) -> None:
        if not self._has_weights and not self.hparams.allow_untrained:
            raise CheckpointError(
                f"{stage}: {type(self.predictor).__name__} has trainable weights but none were loaded (no --ckpt_path, "
                "no model.init_from, not trained in this run): it would be evaluated with random weights; pass "
                "--ckpt_path, or set model.allow_untrained: true if that is what you want")

    def on_test_start(self) -> None:
        self._refuse_untrained("test")

    def on_validation_start(self) -> None:
        if not self.trainer.training and self.trainer.state.fn == "validate":
            self._refuse_untrained("validate")

    # --- forward and losses ------------------------------------------------------------------
    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        return self.predictor(batch)

    def _check_finite(self, td: TensorDictBase, stage: str, batch_idx: int) -> None:
        for key, value in td.items(include_nested=True, leaves_only=True):
            if torch.is_tensor(value) and value.is_floating_point() and not torch.isfinite(value).all():
                raise ValueError(f"{stage} step {self.global_step} (batch {batch_idx}): NaN/inf in input {key}; "
                                 "check the dataset (swarmcast simulate) and the feature builder")

    def _losses(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        out = self.predictor(batch)
        target = batch[keys.TARGET_PLAN]
        mean = out[keys.PRED_MEAN]
        terms = dict(self.predictor.loss_terms(out, batch))
        if "l2" not in terms:
            terms["l2"] = l2(mean, target)
        if not self._checked_weights:
            unknown = sorted(set(self.hparams.loss_weights or {}) - set(terms))
            if unknown:
                raise ValueError(f"model.loss_weights names {unknown}, which {type(self.predictor).__name__} does not "
                                 f"return; its loss terms are {sorted(terms)}")
            self._checked_weights = True
        weight = lambda name: float(self._weights.get(name, 1.0))  # noqa: E731
        loss = sum(weight(name) * value for name, value in terms.items() if name != "l2")
        if self.hparams.kkt_beta > 0:
            qp_plan, ok = self._kkt_plan(batch)
            terms["kkt"] = kkt_loss(mean, target, qp_plan, ok, self.hparams.kkt_alpha, self.hparams.kkt_beta)
            terms["qp_fail_rate"] = 1.0 - ok.double().mean()
            loss = loss + terms["kkt"]
        else:
            loss = loss + weight("l2") * terms["l2"]
        terms["loss"] = loss
        terms["_mean"] = mean.detach()
        terms["_outputs"] = out
        return terms

    def _kkt_plan(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        if ("kkt", "slots") not in batch.keys(include_nested=True):
            raise ValueError("kkt_beta > 0 needs batches with ('kkt', ...) entries: set data.kkt: true in the recipe")
        if self._kkt_layer is None:
            # The target's QP with the weights the dataset was simulated with (not the defaults).
            datamodule = getattr(self._trainer, "datamodule", None) if self._trainer is not None else None
            config = datamodule.dmpc_config() if hasattr(datamodule, "dmpc_config") else None
            self._kkt_layer = KKTLayer(backend=self.hparams.kkt_backend, config=config)
        slots = batch["kkt", "slots"]
        b, K = slots.batch_size
        predicted = self.predictor(slots.reshape(b * K))[keys.PRED_MEAN].reshape(b, K, -1, 3)
        is_ego = batch["kkt", "slot_is_ego"]
        ego = batch["kkt", "ego_plan"][:, None].expand_as(predicted)
        predicted = torch.where(is_ego[..., None, None], ego, predicted)  # i knows its own plan
        qp = batch["kkt", "qp"]
        inputs = DMPCInputs(**{name: qp[name] for name in qp.keys()}, neighbour_plans=predicted)
        return self._kkt_layer(inputs, predicted)

    # --- Lightning hooks -----------------------------------------------------------------------
    def training_step(self, batch: TensorDictBase, batch_idx: int) -> torch.Tensor:
        self._check_finite(batch, "training", batch_idx)
        terms = self._losses(batch)
        if not torch.isfinite(terms["loss"]):
            bad = [k for k, v in terms.items() if torch.is_tensor(v) and v.dim() == 0 and not torch.isfinite(v)]
            raise ValueError(f"training step {self.global_step}: the loss is NaN/inf (terms {bad}); lower the "
                             "learning rate or check the predictor's std head")
        size = batch.batch_size[0]
        for name, value in terms.items():
            if not name.startswith("_") and torch.is_tensor(value):
                self.log(f"train/{name}", value, batch_size=size, prog_bar=name == "loss")
        return terms["loss"]

    def _eval_step(self, batch: TensorDictBase, stage: str, batch_idx: int) -> None:
        self._check_finite(batch, stage, batch_idx)
        terms = self._losses(batch)
        size = batch.batch_size[0]
        loss, l2_term = terms["loss"].detach().double(), terms["l2"].detach().double()
        self._loss_sums[stage].append(torch.stack([loss * size, l2_term * size, torch.ones_like(loss) * size]).cpu())
        self._errors[stage].append((terms["_mean"] - batch[keys.TARGET_PLAN]).norm(dim=-1).cpu())
        if stage == "val":
            for name, value in self.predictor.calibration_residuals(terms["_outputs"], batch).items():
                self._residuals.setdefault(name, []).append(value.detach().cpu())

    def validation_step(self, batch: TensorDictBase, batch_idx: int) -> None:
        self._eval_step(batch, "val", batch_idx)

    def test_step(self, batch: TensorDictBase, batch_idx: int) -> None:
        self._eval_step(batch, "test", batch_idx)

    def predict_step(self, batch: TensorDictBase, batch_idx: int) -> TensorDict:
        out = self.predictor(batch)
        return out.select(keys.PRED_MEAN, keys.PRED_STD, keys.SAMPLE_INDEX, strict=False)

    def _gather_rows(self, x: torch.Tensor) -> torch.Tensor:
        """``x [n_rank, ...]`` of every rank concatenated (the rank's own rows with one process)."""
        world = self.trainer.world_size if self._trainer is not None else 1
        if world == 1:
            return x
        counts = self.all_gather(torch.tensor([x.shape[0]], device=self.device)).reshape(-1)
        pad = torch.zeros(int(counts.max()) - x.shape[0], *x.shape[1:], dtype=x.dtype, device=x.device)
        rows = self.all_gather(torch.cat([x, pad]).to(self.device))  # [world, max, ...]
        return torch.cat([rows[r, : int(counts[r])] for r in range(world)]).cpu()

    def _end_epoch(self, stage: str) -> None:
        """Epoch metrics over every sample of every rank (gathered, not averaged per rank), so a
        multi-rank run logs what one process would (the loaders shard without padding)."""
        local = torch.cat(self._errors[stage]) if self._errors[stage] else torch.zeros(0, 16)
        sums = (torch.stack(self._loss_sums[stage]).sum(0) if self._loss_sums[stage]
                else torch.zeros(3, dtype=torch.float64))
        self._errors[stage], self._loss_sums[stage] = [], []
        dist = self._gather_rows(local)  # [n, P]
        sums = self._gather_rows(sums[None]).sum(0)
        if dist.shape[0] == 0:
            return
        self.log(f"{stage}/loss", float(sums[0] / sums[2]), prog_bar=True)
        self.log(f"{stage}/l2", float(sums[1] / sums[2]))
        mean, rmse = horizon_errors(dist)
        for h in range(mean.shape[0]):
            self.log(f"{stage}/error_step_{h + 1}", mean[h])
            self.log(f"{stage}/rmse_step_{h + 1}", rmse[h])
        self.log(f"{stage}/ade", mean.mean(), prog_bar=True)
        self.log(f"{stage}/fde", mean[-1])
        if stage == "test":
            self._log_error_plot(mean, rmse)

    def on_validation_epoch_end(self) -> None:
        self._end_epoch("val")
        residuals = {k: self._gather_rows(torch.cat(v)) for k, v in sorted(self._residuals.items())}
        self._residuals = {}
        if not self.trainer.sanity_checking and residuals:
            self.calibrate(residuals)

    def calibrate(self, residuals: dict[str, torch.Tensor]) -> None:
        """Hand a validation epoch's residuals to the predictor's own calibration (saved with the checkpoint)."""
        self.predictor.calibrate({name: value.to(self.device) for name, value in residuals.items()})

    def on_test_epoch_end(self) -> None:
        self._end_epoch("test")

    def _log_error_plot(self, mean: torch.Tensor, rmse: torch.Tensor) -> None:
        use_agg()

        fig, ax = plt.subplots(figsize=(6, 3.5))
        steps = range(1, mean.shape[0] + 1)
        ax.plot(steps, mean.numpy(), "o-", label="mean Euclidean error")
        ax.plot(steps, rmse.numpy(), "s--", label="RMSE")
        ax.set_xlabel("horizon step")
        ax.set_ylabel("error [m]")
        ax.set_title(f"{type(self.predictor).__name__}: prediction error against horizon step")
        ax.legend()
        fig.tight_layout()

        logger = self.logger
        experiment = getattr(logger, "experiment", None)
        if experiment is not None and (hasattr(experiment, "log_figure") or hasattr(experiment, "config")):
            logger_figure(logger, fig, "plots/error_vs_horizon.png")
        elif logger is not None and getattr(logger, "log_dir", None):
            atomic_save_figure(fig, f"{logger.log_dir}/error_vs_horizon.png", dpi=120)
        plt.close(fig)

    def configure_optimizers(self) -> torch.optim.Optimizer | None:
        params = [p for p in self.predictor.parameters() if p.requires_grad]
        return torch.optim.Adam(params, lr=self.hparams.lr) if params else None
