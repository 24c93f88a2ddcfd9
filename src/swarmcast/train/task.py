"""``PredictionTask``: a predictor plugin trained with the paper's losses (Lightning).

Loss = ``l2_weight·L2(Ũ, U) + nll_weight·NLL(σ_EG) + kl_weight·KL(VAE) + bce_weight·BCE(Y-Net)``
(+ ``prior_weight·L2(μ_EG, U)`` for a fused predictor: its prior keeps its own loss) and, when
``kkt_beta > 0``, the KKT loss ``kkt_alpha·‖Ũ−U‖² + kkt_beta·‖Ũ−U*_QP‖²`` where ``U*_QP`` solves
the target's DMPC QP rebuilt with the *predicted* plans of the target's neighbours (the batch must
then carry the ``("kkt", ...)`` entries built by ``PredictionDataModule(kkt=True)``)::

    reads   the predictor's in_keys [b], ("target","plan") [b,16,3] (m, world)
            optionally ("kkt","slots") TensorDict [b,K] of the neighbours' predictor inputs,
            ("kkt","slot_valid"|"slot_is_ego") [b,K], ("kkt","ego_plan") [b,16,3], ("kkt","qp",·) [b,...]
    logs    train/loss, train/l2, train/nll, train/kl, train/bce, train/prior_l2, train/kkt, train/qp_fail_rate,
            val/loss, val/error_step_{1..16} (mean Euclidean error, m), val/rmse_step_{h}, val/ade,
            and the same under test/; a plot of error against horizon step at test time

Example:
    >>> from swarmcast.train.task import PredictionTask
    >>> from swarmcast_plugins.predictors.constant_velocity import ConstantVelocity
    >>> PredictionTask(ConstantVelocity()).hparams.lr
    0.0001
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.train.losses import gaussian_nll, kkt_loss, l2, vae_kl, ynet_bce
from swarmcast.qp.solve import Backend

PREDICTOR_TAG = "swarmcast_predictor"
RUN_ID_TAG = "swarmcast_mlflow_run_id"  # resuming continues the same MLflow run


class PredictionTask(L.LightningModule):
    """Train/evaluate one predictor. ``init_from`` warm-starts from a checkpoint (KKT fine-tuning)."""

    def __init__(
        self,
        predictor: Predictor,
        lr: float = 1e-4,
        l2_weight: float = 1.0,
        nll_weight: float = 1.0,
        kl_weight: float = 1e-3,
        bce_weight: float = 1.0,
        kkt_alpha: float = 1.0,
        kkt_beta: float = 0.0,
        kkt_backend: Backend = "condensed",
        prior_weight: float = 1.0,
        init_from: str | dict[str, str] | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["predictor"])
        self.predictor = predictor
        self._kkt_layer = None
        self._errors: dict[str, list[torch.Tensor]] = {"val": [], "test": []}
        self._residuals: dict[tuple[str, ...], list[torch.Tensor]] = {}
        if isinstance(init_from, str):
            self.load_predictor_weights(init_from)
        elif init_from:
            for name, path in init_from.items():
                self.load_predictor_weights(path, submodule=name)

    # --- checkpoints -------------------------------------------------------------------------
    def load_predictor_weights(self, path: str, submodule: str | None = None) -> None:
        """Load a checkpoint's predictor weights into the predictor (or into one of its sub-predictors,
        e.g. ``prior``/``observation`` of ``BayesFusion``, trained separately as the paper does)."""
        if not Path(path).is_file():
            raise FileNotFoundError(f"model.init_from: checkpoint {path!r} does not exist; train that row first")
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        target = self.predictor if submodule is None else getattr(self.predictor, submodule, None)
        if target is None:
            raise ValueError(f"model.init_from: {type(self.predictor).__name__} has no sub-predictor {submodule!r}")
        saved = ckpt.get(PREDICTOR_TAG)
        if saved is not None and saved != type(target).__name__:
            raise ValueError(f"checkpoint {path} holds a {saved} predictor but {submodule or 'the recipe'} builds "
                             f"{type(target).__name__}; point init_from to a {type(target).__name__} checkpoint")
        state = {k.removeprefix("predictor."): v for k, v in ckpt["state_dict"].items() if k.startswith("predictor.")}
        target.load_state_dict(state)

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

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self._check_predictor_class(checkpoint)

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
        terms = {"l2": l2(mean, target)}
        names = set(out.keys(include_nested=True))
        if keys.EG_STD in names and self.hparams.nll_weight > 0:
            terms["nll"] = gaussian_nll(out[keys.EG_MEAN], out[keys.EG_STD], target)
        if keys.VAE_MU_Z in names and self.hparams.kl_weight > 0:
            terms["kl"] = vae_kl(out[keys.VAE_MU_Z], out[keys.VAE_LOGVAR_Z])
        if keys.YNET_GOAL_LOGITS in names and self.hparams.bce_weight > 0:
            # Y-Net's heatmap BCE on both decoders, × the predictor's loss_scale (predictors.md §2.2).
            terms["bce"] = ynet_bce(out[keys.YNET_GOAL_LOGITS], out[keys.YNET_TRAJ_LOGITS],
                                    out[keys.YNET_TARGET_HEATMAP], getattr(self.predictor, "loss_scale", 1.0))
        fused = getattr(self.predictor, "prior", None) is not None
        if keys.EG_MEAN in names and fused and self.hparams.prior_weight > 0:
            # A fused predictor keeps its prior's own L2: through the fusion the prior's mean gets a
            # gradient scaled by (1 - Kalman gain) ≈ 0.03, which Adam renormalises to full-size steps
            # in the direction of the *observation's* residual — the prior drifts (small: ADE 0.28 -> 0.99)
            # and stale or lost messages, which leave the prior alone, then fail.
            terms["prior_l2"] = l2(out[keys.EG_MEAN], target)
        loss = self.hparams.l2_weight * terms["l2"] + self.hparams.nll_weight * terms.get("nll", 0.0) + \
            self.hparams.kl_weight * terms.get("kl", 0.0) + self.hparams.bce_weight * terms.get("bce", 0.0) + \
            self.hparams.prior_weight * terms.get("prior_l2", 0.0)
        if self.hparams.kkt_beta > 0:
            qp_plan, ok = self._kkt_plan(batch)
            terms["kkt"] = kkt_loss(mean, target, qp_plan, ok, self.hparams.kkt_alpha, self.hparams.kkt_beta)
            terms["qp_fail_rate"] = 1.0 - ok.double().mean()
            loss = loss - self.hparams.l2_weight * terms["l2"] + terms["kkt"]
        terms["loss"] = loss
        terms["_mean"] = mean.detach()
        terms["_outputs"] = {k: out[k].detach() for k in (keys.PRED_MEAN, keys.VAE_MEAN) if k in names}
        return terms

    def _kkt_plan(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        from swarmcast.dmpc.kkt import KKTLayer
        from swarmcast.dmpc.problem import DMPCInputs

        if ("kkt", "slots") not in batch.keys(include_nested=True):
            raise ValueError("kkt_beta > 0 needs batches with ('kkt', ...) entries: set data.kkt: true in the recipe")
        if self._kkt_layer is None:
            self._kkt_layer = KKTLayer(backend=self.hparams.kkt_backend)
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
            if not name.startswith("_"):
                self.log(f"train/{name}", value, batch_size=size, prog_bar=name == "loss")
        return terms["loss"]

    def _eval_step(self, batch: TensorDictBase, stage: str, batch_idx: int) -> None:
        self._check_finite(batch, stage, batch_idx)
        terms = self._losses(batch)
        size = batch.batch_size[0]
        self.log(f"{stage}/loss", terms["loss"], batch_size=size, prog_bar=True)
        self.log(f"{stage}/l2", terms["l2"], batch_size=size)
        self._errors[stage].append((terms["_mean"] - batch[keys.TARGET_PLAN]).norm(dim=-1).cpu())
        if stage == "val":
            for key, value in terms["_outputs"].items():
                self._residuals.setdefault(key, []).append((value - batch[keys.TARGET_PLAN]).cpu())

    def validation_step(self, batch: TensorDictBase, batch_idx: int) -> None:
        self._eval_step(batch, "val", batch_idx)

    def test_step(self, batch: TensorDictBase, batch_idx: int) -> None:
        self._eval_step(batch, "test", batch_idx)

    def predict_step(self, batch: TensorDictBase, batch_idx: int) -> TensorDict:
        out = self.predictor(batch)
        return out.select(keys.PRED_MEAN, keys.PRED_STD, keys.SAMPLE_INDEX, strict=False)

    def _end_epoch(self, stage: str) -> None:
        if not self._errors[stage]:
            return
        dist = torch.cat(self._errors[stage])  # [n, P]
        self._errors[stage] = []
        mean, rmse = dist.mean(0), dist.pow(2).mean(0).sqrt()
        for h in range(mean.shape[0]):
            self.log(f"{stage}/error_step_{h + 1}", mean[h])
            self.log(f"{stage}/rmse_step_{h + 1}", rmse[h])
        self.log(f"{stage}/ade", mean.mean(), prog_bar=True)
        self.log(f"{stage}/fde", mean[-1])
        if stage == "test":
            self._log_error_plot(mean, rmse)

    def on_validation_epoch_end(self) -> None:
        self._end_epoch("val")
        residuals = {k: torch.cat(v) for k, v in self._residuals.items()}
        self._residuals = {}
        if not self.trainer.sanity_checking and residuals:
            self.calibrate(residuals)

    def calibrate(self, residuals: dict[tuple[str, ...], torch.Tensor]) -> None:
        """Set the empirical std buffers from validation residuals ``[n,16,3]``: Σ_VAE (VAE, also inside a
        fusion) and LIA's per-step RMSE (predictors.md §2.1, §2.5). They are saved with the checkpoint."""
        vae = residuals.get(keys.VAE_MEAN, residuals.get(keys.PRED_MEAN))
        for module in (self.predictor, getattr(self.predictor, "observation", None)):
            if module is not None and hasattr(module, "estimate_sigma") and vae is not None:
                module.estimate_sigma(vae.to(self.device))
        if hasattr(self.predictor, "estimate_std") and keys.PRED_MEAN in residuals:
            self.predictor.estimate_std(residuals[keys.PRED_MEAN].to(self.device))

    def on_test_epoch_end(self) -> None:
        self._end_epoch("test")

    def _log_error_plot(self, mean: torch.Tensor, rmse: torch.Tensor) -> None:
        from swarmcast.sim.plotting import use_agg

        use_agg()
        import matplotlib.pyplot as plt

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
        if experiment is not None and hasattr(experiment, "log_figure") and getattr(logger, "run_id", None):
            experiment.log_figure(logger.run_id, fig, "plots/error_vs_horizon.png")
        elif logger is not None and getattr(logger, "log_dir", None):
            fig.savefig(f"{logger.log_dir}/error_vs_horizon.png", dpi=120)
        plt.close(fig)

    def configure_optimizers(self) -> torch.optim.Optimizer | None:
        params = [p for p in self.predictor.parameters() if p.requires_grad]
        return torch.optim.Adam(params, lr=self.hparams.lr) if params else None
