"""Training losses of the predictors (docs/predictors.md §2): L2, Gaussian NLL for the std head (mean
detached), a variational encoder's KL term, the paper's KKT loss α‖Ũ−U‖² + β‖Ũ−U*‖², and Y-Net's heatmap BCE.

All but the heatmap BCE take world-frame metres; means are over every element (samples × 16 × 3).

Example:
    >>> import torch
    >>> from swarmcast.train.losses import l2
    >>> float(l2(torch.zeros(2, 16, 3), torch.ones(2, 16, 3)))
    1.0
"""

from __future__ import annotations

import torch


def l2(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error over ``[B, P, 3]``; ``mask [B]`` selects samples."""
    err = (pred - target) ** 2
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype).view(-1, *([1] * (err.dim() - 1)))
    return (err * m).sum() / (m.sum() * err[0].numel()).clamp_min(1)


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
    return alpha * l2(pred, target) + beta * l2(pred, qp_plan.to(pred.dtype), ok)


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


def horizon_errors(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per horizon step ``(mean Euclidean error [P], RMSE [P])`` in metres over ``[B, P, 3]``."""
    dist = (pred - target).norm(dim=-1)
    return dist.mean(0), dist.pow(2).mean(0).sqrt()
