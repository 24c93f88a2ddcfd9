"""Crazyflie closed-loop position model (per axis ``p̈ = ω²(u - p) - 2ζω ṗ``) and its prediction maps.

State ``x = (p, v)`` ``[6]`` (m, m/s), input ``u`` ``[3]`` = desired position (m). Discretised at
``ΔT = 0.2`` s by forward Euler (Luis et al.; docs/dmpc.md §1) or exact zero-order hold. Prediction
matrices stack ``P`` steps xyz-interleaved: ``positions [3P] = A0 @ x + Lam @ U`` with
``U = [u(k); ...; u(k+P-1)]``.

Example:
    >>> from swarmcast.sim.dynamics import ModelConfig, discrete_model
    >>> A, B = discrete_model(ModelConfig())
    >>> round(float(A[3, 0]), 5), round(float(B[5, 2]), 5)
    (-1.37417, 2.22222)
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import torch


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Closed-loop parameters (ζ, τ per axis group) and the discretisation.

    ``tau_*`` are time constants in s (ω = 1/τ); ``dt`` is ΔT in s.
    """

    zeta_xy: float = 0.6502
    tau_xy: float = 0.3815
    zeta_z: float = 0.9103
    tau_z: float = 0.3
    dt: float = 0.2
    discretisation: Literal["euler", "zoh"] = "euler"

    def validate(self) -> None:
        for name in ("zeta_xy", "tau_xy", "zeta_z", "tau_z", "dt"):
            if getattr(self, name) <= 0:
                raise ValueError(f"model.{name} must be > 0, got {getattr(self, name)}")
        if self.discretisation not in ("euler", "zoh"):
            raise ValueError(f"model.discretisation must be 'euler' or 'zoh', got {self.discretisation!r}")


def continuous_model(config: ModelConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """``(Ac [6,6], Bc [6,3])`` of ``ẋ = Ac x + Bc u``."""
    omega = torch.tensor([1 / config.tau_xy, 1 / config.tau_xy, 1 / config.tau_z], dtype=torch.float64)
    zeta = torch.tensor([config.zeta_xy, config.zeta_xy, config.zeta_z], dtype=torch.float64)
    Ac = torch.zeros(6, 6, dtype=torch.float64)
    Ac[:3, 3:] = torch.eye(3, dtype=torch.float64)
    Ac[3:, :3] = -torch.diag(omega**2)
    Ac[3:, 3:] = -torch.diag(2 * zeta * omega)
    Bc = torch.zeros(6, 3, dtype=torch.float64)
    Bc[3:, :] = torch.diag(omega**2)
    return Ac, Bc


def discrete_model(config: ModelConfig, dt: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(A [6,6], B [6,3])`` of ``x(k+1) = A x(k) + B u(k)`` at step ``dt`` (default ``config.dt``)."""
    h = config.dt if dt is None else dt
    Ac, Bc = continuous_model(config)
    if config.discretisation == "euler":
        return torch.eye(6, dtype=torch.float64) + h * Ac, h * Bc
    # Exact ZOH through the augmented matrix exponential.
    aug = torch.zeros(9, 9, dtype=torch.float64)
    aug[:6, :6] = Ac * h
    aug[:6, 6:] = Bc * h
    E = torch.linalg.matrix_exp(aug)
    return E[:6, :6], E[:6, 6:]


def prediction_matrices(
    A: torch.Tensor, B: torch.Tensor, horizon: int, output: Literal["position", "velocity"] = "position"
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(A0 [3P, 6], Lam [3P, 3P])`` so that outputs ``y(k+1..k+P) = A0 x(k) + Lam U``.

    ``Lam`` block ``(τ, j)`` is ``C A^(τ-1-j) B`` for ``j < τ`` (τ = 1..P), zero otherwise.
    """
    C = torch.zeros(3, 6, dtype=torch.float64)
    C[:, :3] = torch.eye(3, dtype=torch.float64) if output == "position" else 0
    if output == "velocity":
        C[:, 3:] = torch.eye(3, dtype=torch.float64)
    powers = [torch.eye(6, dtype=torch.float64)]
    for _ in range(horizon):
        powers.append(A @ powers[-1])
    A0 = torch.cat([C @ powers[tau] for tau in range(1, horizon + 1)], dim=0)
    Lam = torch.zeros(3 * horizon, 3 * horizon, dtype=torch.float64)
    for tau in range(1, horizon + 1):
        for j in range(tau):
            Lam[3 * (tau - 1) : 3 * tau, 3 * j : 3 * (j + 1)] = C @ powers[tau - 1 - j] @ B
    return A0, Lam


def step(A: torch.Tensor, B: torch.Tensor, pos: torch.Tensor, vel: torch.Tensor, u: torch.Tensor):
    """One model step for ``[..., 3]`` pos/vel/input; returns ``(pos, vel)`` in the input dtype."""
    x = torch.cat([pos, vel], dim=-1).to(torch.float64)
    nxt = x @ A.T + u.to(torch.float64) @ B.T
    return nxt[..., :3].to(pos.dtype), nxt[..., 3:].to(vel.dtype)
