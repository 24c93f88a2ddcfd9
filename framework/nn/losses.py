"""Training losses of the predictors (docs/predictors.md §2): L2, Gaussian NLL for the std head (mean
detached), a variational encoder's KL term, the paper's KKT loss α‖Ũ−U‖² + β‖Ũ−U*‖², Y-Net's heatmap
BCE, and the per-horizon-step errors that training logs.

Plugins import their losses from here (``swarmcast.nn.losses``), never from ``swarmcast.train``.
:func:`l2` is the one in :mod:`swarmcast.core.contracts` (the default loss term of every
predictor), re-exported. All but the heatmap BCE take world-frame metres; means are over every
element (samples × 16 × 3).

Example:
    >>> import torch
    >>> from swarmcast.nn.losses import l2
    >>> float(l2(torch.zeros(2, 16, 3), torch.ones(2, 16, 3)))
    1.0
"""

from __future__ import annotations

import torch

from swarmcast.core.contracts import l2

__all__ = ["gaussian_nll", "horizon_errors", "kkt_loss", "l2", "vae_kl", "ynet_bce"]


def gaussian_nll(mean: torch.Tensor, std: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``mean[½ (U − sg(μ))² / σ² + log σ]``: calibrates the std head without moving the mean."""
    return (0.5 * (target - mean.detach()) ** 2 / std**2 + torch.log(std)).mean()


def vae_kl(mu_z: torch.Tensor, logvar_z: torch.Tensor) -> torch.Tensor:
    """``KL(q(z|U) ‖ N(0, I)) / L`` averaged over samples."""
    return (-0.5 * (1 + logvar_z - mu_z**2 - logvar_z.exp())).mean()


def kkt_loss(
    pred: torch.Tensor, target: torch.Tensor, qp_plan: torch.Tensor, ok: torch.Tensor, alpha: float, beta: float
) -> torch.Tensor:
    """``α mean‖Ũ−U‖² + β mean‖Ũ−U*_QP‖²`` with QP-failed samples (``ok`` False) masked out of the β term."""
    return alpha * l2(pred, target) + beta * l2(pred, qp_plan, ok)


def ynet_bce(
    goal_logits: torch.Tensor, traj_logits: torch.Tensor, target: torch.Tensor, loss_scale: float = 1000.0
) -> torch.Tensor:
    """Y-Net's loss (§2.2): ``loss_scale · (BCEWithLogits(goal, target) + BCEWithLogits(traj, target))``.

    All three are voxel volumes ``[*B, P, D, H, W]``; ``target`` holds the Gaussian heatmaps of the
    ground-truth plan (peak 1). Each BCE is the mean over every voxel, as the reference's
    ``nn.BCEWithLogitsLoss()``; ``loss_scale`` is its ``loss_scale`` (1000).
    """
    target = target.to(goal_logits.dtype)
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    return loss_scale * (bce(goal_logits, target) + bce(traj_logits, target))


def horizon_errors(distance: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per horizon step ``(mean Euclidean error [P], RMSE [P])`` in metres of the Euclidean errors
    ``distance [B, P]`` (``‖Ũ − U‖`` per sample and step: ``(pred - target).norm(dim=-1)``).

    >>> mean, rmse = horizon_errors(torch.tensor([[3.0, 0.0], [4.0, 0.0]]))
    >>> mean.tolist(), rmse.tolist()
    ([3.5, 0.0], [3.535533905029297, 0.0])
    """
    return distance.mean(0), distance.pow(2).mean(0).sqrt()
