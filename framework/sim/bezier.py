"""Bézier input-reference plans: Bernstein bases, sample matrices, derivatives and continuity rows.

A plan is ``l = 3`` segments of degree ``d = 5`` (6 control points each), each lasting
``T_s = 1.0`` s, sampled at ``P = 16`` input times ``t_h = 0.2 h`` (paper Sec. II; docs/dmpc.md §2).
Control points are flattened xyz-interleaved: index ``3 * (6 * segment + point) + axis``, so every
3-D matrix is a per-axis matrix ``M`` expanded as ``kron(M, I3)``.

Matrices (float64, per axis unless the name ends in ``_3d``):

- ``sample_matrix(r)`` ``Γ⁽ʳ⁾`` ``[16, 18]``: r-th real-time derivative of the reference at each sample;
- ``equality_matrix()`` ``[9, 18]``: initial pos/vel/acc rows and C⁰..C² junction rows.

Example:
    >>> from swarmcast.sim.bezier import PlanLayout
    >>> layout = PlanLayout()
    >>> tuple(layout.sample_matrix_3d(0).shape), layout.n_control
    ((48, 54), 54)
"""

from __future__ import annotations

import dataclasses
import functools
import math

import torch


def bernstein(degree: int, sigma: torch.Tensor) -> torch.Tensor:
    """``[len(sigma), degree+1]`` Bernstein basis ``b_{m,d}(σ) = C(d,m) σ^m (1-σ)^(d-m)``."""
    m = torch.arange(degree + 1, dtype=torch.float64)
    binom = torch.tensor([math.comb(degree, int(i)) for i in m], dtype=torch.float64)
    s = sigma.to(torch.float64).unsqueeze(-1)
    return binom * s**m * (1 - s) ** (degree - m)


def derivative_matrix(degree: int, order: int, duration: float) -> torch.Tensor:
    """``[degree+1-order, degree+1]`` map from control points to those of the ``order``-th derivative.

    Derivatives are with respect to real time, so each order carries ``(d - j) / T_s``.
    """
    D = torch.eye(degree + 1, dtype=torch.float64)
    for j in range(order):
        d = degree - j
        step = torch.zeros(d, d + 1, dtype=torch.float64)
        idx = torch.arange(d)
        step[idx, idx] = -1.0
        step[idx, idx + 1] = 1.0
        D = (d / duration) * step @ D
    return D


@dataclasses.dataclass(frozen=True)
class PlanLayout:
    """Geometry of a plan: segments, degree, durations and the input sample times.

    Attributes: ``n_segments`` (l), ``degree`` (d), ``segment_duration`` (T_s, s), ``dt`` (ΔT, s),
    ``horizon`` (P samples).
    """

    n_segments: int = 3
    degree: int = 5
    segment_duration: float = 1.0
    dt: float = 0.2
    horizon: int = 16

    @property
    def n_points(self) -> int:
        return self.degree + 1

    @property
    def n_control_axis(self) -> int:
        return self.n_segments * self.n_points

    @property
    def n_control(self) -> int:
        return 3 * self.n_control_axis

    def sample_segments(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(segment [P] int64, sigma [P] float64)`` of each input sample ``t_h = h ΔT``."""
        t = torch.arange(self.horizon, dtype=torch.float64) * self.dt
        # Round before flooring: 5 * 0.2 must land in segment 1, not 0.999... in segment 0.
        ratio = torch.round(t / self.segment_duration * 1e9) / 1e9
        seg = torch.clamp(torch.floor(ratio), max=self.n_segments - 1).to(torch.int64)
        return seg, ratio - seg.to(torch.float64)

    @functools.cache  # noqa: B019 - frozen dataclass, a handful of instances
    def sample_matrix(self, order: int) -> torch.Tensor:
        """``Γ⁽ʳ⁾`` ``[P, l(d+1)]``: the order-r derivative of the reference at each sample."""
        seg, sigma = self.sample_segments()
        D = derivative_matrix(self.degree, order, self.segment_duration)
        rows = bernstein(self.degree - order, sigma) @ D  # [P, d+1]
        out = torch.zeros(self.horizon, self.n_control_axis, dtype=torch.float64)
        for h in range(self.horizon):
            s = int(seg[h])
            out[h, s * self.n_points : (s + 1) * self.n_points] = rows[h]
        return out

    def sample_matrix_3d(self, order: int) -> torch.Tensor:
        """``kron(Γ⁽ʳ⁾, I3)`` ``[3P, 3 l(d+1)]`` acting on flattened control points."""
        return torch.kron(self.sample_matrix(order), torch.eye(3, dtype=torch.float64))

    @functools.cache  # noqa: B019
    def equality_matrix(self) -> torch.Tensor:
        """``[3 + 3(l-1), l(d+1)]`` per axis: rows 0..2 initial pos/vel/acc, then C⁰,C¹,C² per junction."""
        n_rows = 3 + 3 * (self.n_segments - 1)
        out = torch.zeros(n_rows, self.n_control_axis, dtype=torch.float64)
        p = self.n_points
        for r in range(3):
            D = derivative_matrix(self.degree, r, self.segment_duration)
            out[r, :p] = D[0]
            for s in range(self.n_segments - 1):
                row = 3 + 3 * s + r
                # C^r at the junction: end of segment s equals start of segment s+1.
                out[row, s * p : (s + 1) * p] = D[-1]
                out[row, (s + 1) * p : (s + 2) * p] = -D[0]
        return out

    def equality_matrix_3d(self) -> torch.Tensor:
        """``kron(A_eq, I3)`` ``[27, 54]``; row ``3 r + axis``."""
        return torch.kron(self.equality_matrix(), torch.eye(3, dtype=torch.float64))


def evaluate(control_points: torch.Tensor, layout: PlanLayout, t: torch.Tensor, order: int = 0) -> torch.Tensor:
    """Bernstein-form reference evaluation: ``[..., 54]`` control points at times ``t [T]`` -> ``[..., T, 3]``.

    Used for tests and plotting (the QP uses the sample matrices).
    """
    cp = control_points.reshape(*control_points.shape[:-1], layout.n_segments, layout.n_points, 3)
    t = t.to(torch.float64)
    seg = torch.clamp(torch.floor(t / layout.segment_duration + 1e-9), 0, layout.n_segments - 1).long()
    sigma = t / layout.segment_duration - seg
    D = derivative_matrix(layout.degree, order, layout.segment_duration)
    basis = bernstein(layout.degree - order, sigma) @ D  # [T, d+1]
    pts = cp[..., seg, :, :]  # [..., T, d+1, 3]
    return torch.einsum("tm,...tma->...ta", basis, pts.to(torch.float64))


def shift_plan(plan: torch.Tensor, steps: int | torch.Tensor = 1) -> torch.Tensor:
    """``[..., P, 3]`` plan advanced by ``steps`` samples, holding the last sample (``shift(U)``).

    ``steps`` may be a tensor broadcastable to ``plan.shape[:-2]`` (per-slot message ages).
    """
    P = plan.shape[-2]
    idx = torch.arange(P, device=plan.device)
    if isinstance(steps, int):
        src = (idx + steps).clamp(max=P - 1)
        return plan[..., src, :]
    src = (idx + steps.unsqueeze(-1)).clamp(0, P - 1)  # [..., P]
    return torch.gather(plan, -2, src.unsqueeze(-1).expand(*src.shape, 3))
