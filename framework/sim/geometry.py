"""Axis-aligned ellipsoid geometry: closest point, signed distance, outward normal, ellipsoid distance.

An obstacle is ``O = {C + diag(a) y : ‖y‖ ≤ 1}`` with centre ``C`` and semi-axes ``a`` (docs/dmpc.md §3.6).
Everything is batched over any leading dimensions (broadcast at the boundary), runs a fixed number of
iterations (no host synchronisation, so it is safe inside compiled or GPU loops) and is float64-friendly:
it computes in the promoted dtype of its inputs. Distances are Euclidean.

Example:
    >>> import torch
    >>> from swarmcast.sim.geometry import ellipsoid_closest_point, ellipsoid_distance
    >>> c, a = torch.zeros(3, dtype=torch.float64), torch.tensor([4.0, 3.0, 5.0], dtype=torch.float64)
    >>> q, sd, n = ellipsoid_closest_point(torch.tensor([0.0, 5.0, 0.0], dtype=torch.float64), c, a)
    >>> q.tolist(), round(sd.item(), 6), n.tolist()
    ([0.0, 3.0, 0.0], 2.0, [0.0, 1.0, 0.0])
    >>> round(ellipsoid_distance(c, a, c + torch.tensor([0.0, 7.0, 0.0], dtype=torch.float64), a).item(), 6)
    1.0
"""

from __future__ import annotations

import torch

__all__ = ["ellipsoid_closest_point", "ellipsoid_distance", "ellipsoid_support_gap"]

# Line-search step lengths for the Newton ascent of ellipsoid_distance: 1, 1/2, ..., 2^-19. Trying all
# of them at once keeps the loop free of data-dependent control flow.
_LINE_SEARCH_STEPS = 20
# The closest-point Newton loop checks for convergence of the whole batch every so many steps.
_CONVERGENCE_CHECK = 4
# Grid directions that seed that ascent (about 16 degrees apart).
_START_DIRECTIONS = 128


def ellipsoid_closest_point(
    p: torch.Tensor, center: torch.Tensor, axes: torch.Tensor, iterations: int = 24
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Closest surface point, signed distance and outward normal of ``p`` to an axis-aligned ellipsoid.

    Args:
        p: ``[..., 3]`` (or ``[3]``) query points.
        center: ``[..., 3]`` ellipsoid centres ``C``; broadcast against ``p``.
        axes: ``[..., 3]`` semi-axes ``a > 0``; broadcast against ``p``.
        iterations: fixed number of safeguarded Newton steps.

    Returns:
        ``closest [..., 3]`` the surface point ``q`` nearest to ``p``; ``signed_distance [...]``
        ``±‖p − q‖`` (negative inside); ``outward_normal [...,3]`` the unit vector ``(q − C)/a²``
        normalised (the gradient direction of ``Σ ((x − C)/a)²`` at ``q``).

    With ``y = p − C`` the closest point is ``q = C + a² y / (a² + λ)`` where ``λ`` solves
    ``g(λ) = Σ a² y² / (a² + λ)² = 1``; ``λ > 0`` outside and ``λ ∈ (−min a², 0]`` inside. We solve in
    ``s = λ + min a² > 0`` with Newton on ``g(s)^(-1/2) − 1``: that function is nearly linear both close
    to the pole ``s → 0`` and far away, so Newton is fast there, and a bracket that every step shrinks
    falls back to bisection whenever Newton would leave it. Signs are factored out (we solve for
    ``|y|``), so points on an axis or plane of symmetry are exact. The "hard case" of an inside point on
    the plane orthogonal to the shortest axis (the centre included), where ``g`` never reaches 1 on
    ``s > 0``, has ``λ = −min a²`` and the closest point sits on that axis's side; it is filled in
    explicitly (a tie picks the positive side of the first shortest axis).
    """
    p, center, axes = torch.broadcast_tensors(p, center, axes)
    dtype = p.dtype
    tiny = torch.finfo(dtype).tiny
    y = p - center
    y_abs = y.abs()
    sign = torch.where(y < 0, -1.0, 1.0).to(dtype)
    a2 = axes * axes
    a2_min = a2.amin(dim=-1, keepdim=True)
    shift = a2 - a2_min  # exactly 0 on the shortest axis (and on any axis tied with it)
    c = axes * y_abs  # g(s) = Σ c² / (shift + s)²
    c_norm = torch.linalg.vector_norm(c, dim=-1)
    level = ((y / axes) ** 2).sum(dim=-1)  # 1 on the surface; g at λ = 0
    outside = level > 1.0

    # Bracket: g(s) <= ‖c‖²/s² gives root <= ‖c‖; g(s) >= ‖c‖²/(max shift + s)² and g(s) >= each single
    # term c_i²/(shift_i + s)² give root >= ‖c‖ − max shift and root >= c_i − shift_i; the side of the
    # surface decides whether λ = s − min a² is positive.
    s_zero = a2_min.squeeze(-1)
    lo = torch.maximum(c_norm - shift.amax(dim=-1), (c - shift).amax(dim=-1)).clamp_min(0.0)
    hi = c_norm
    lo = torch.where(outside, torch.maximum(lo, s_zero), lo)
    hi = torch.where(outside, hi, torch.minimum(hi, s_zero))
    lo = torch.minimum(lo, hi)

    def secular(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        denom = (shift + s.unsqueeze(-1)).clamp_min(tiny)
        ratio = torch.where(c > 0, c / denom, 0.0)
        g = (ratio * ratio).sum(dim=-1)
        dg = -2.0 * (ratio * ratio / denom).sum(dim=-1)
        return g, dg

    # g^(-1/2) is concave in s (Moré–Sorensen's secular function), so Newton started left of the root
    # climbs to it monotonically; the lower bound is such a start even when the root hugs the pole at
    # s = 0 (near the hard case).
    s = lo
    eps = torch.finfo(dtype).eps
    for it in range(iterations):
        g, dg = secular(s)
        r = g.clamp_min(tiny).rsqrt()
        value = r - 1.0  # < 0 left of the root (g > 1), > 0 right of it
        lo = torch.where(value <= 0, s, lo)
        hi = torch.where(value >= 0, s, hi)
        slope = -0.5 * dg * r**3
        newton = s - value / slope
        keep = torch.isfinite(newton) & (newton >= lo) & (newton <= hi)
        s = torch.where(keep, newton, 0.5 * (lo + hi))
        # Every few steps: stop once every point sits at its root to rounding or in a collapsed bracket
        # (Newton converges in ~6 steps from the lower bound; one host check per _CONVERGENCE_CHECK steps).
        if it % _CONVERGENCE_CHECK == _CONVERGENCE_CHECK - 1 and it + 1 < iterations:
            if bool(((value.abs() <= 4 * eps) | (hi - lo <= 4 * eps * hi)).all()):
                break

    denom = shift + s.unsqueeze(-1)
    q_abs = torch.where(y_abs > 0, a2 * y_abs / denom.clamp_min(tiny), 0.0)

    # Hard case: c vanishes on every shortest axis and the other axes alone keep g(0) <= 1.
    on_min_axis = shift == 0
    off_ratio = torch.where(on_min_axis, 0.0, c / shift.clamp_min(tiny))
    hard = (torch.where(on_min_axis, c, 0.0).amax(dim=-1) == 0) & ((off_ratio**2).sum(dim=-1) <= 1.0)
    q_off = torch.where(on_min_axis, 0.0, a2 * y_abs / shift.clamp_min(tiny))
    first_min = torch.arange(3, device=p.device) == a2.argmin(dim=-1, keepdim=True)
    fill = (1.0 - ((q_off / axes) ** 2).sum(dim=-1, keepdim=True)).clamp_min(0.0).sqrt() * axes
    q_hard = torch.where(first_min, fill, q_off)
    q_abs = torch.where(hard.unsqueeze(-1), q_hard, q_abs)

    q_local = sign * q_abs
    closest = center + q_local
    distance = torch.linalg.vector_norm(y - q_local, dim=-1)
    signed_distance = torch.where(outside, distance, -distance)
    gradient = q_local / a2
    normal = gradient / torch.linalg.vector_norm(gradient, dim=-1, keepdim=True).clamp_min(tiny)
    return closest, signed_distance, normal


def ellipsoid_support_gap(
    direction: torch.Tensor,
    center1: torch.Tensor,
    axes1: torch.Tensor,
    center2: torch.Tensor,
    axes2: torch.Tensor,
) -> torch.Tensor:
    """``[...]`` separation ``φ(u) = u·(C2 − C1) − ‖a1 ⊙ u‖ − ‖a2 ⊙ u‖`` along unit ``direction [..., 3]``.

    ``φ(u)`` is the width of the slab between the two ellipsoids' supporting planes orthogonal to ``u``
    (``‖a ⊙ u‖`` is an ellipsoid's support function), so it is a lower bound on their distance for every
    unit ``u``, positive only if ``u`` separates them, and equal to the distance at the best ``u``.
    """
    return (
        (direction * (center2 - center1)).sum(dim=-1)
        - torch.linalg.vector_norm(axes1 * direction, dim=-1)
        - torch.linalg.vector_norm(axes2 * direction, dim=-1)
    )


def ellipsoid_distance(
    center1: torch.Tensor,
    axes1: torch.Tensor,
    center2: torch.Tensor,
    axes2: torch.Tensor,
    iterations: int = 16,
) -> torch.Tensor:
    """``[...]`` Euclidean distance between two axis-aligned ellipsoids, 0 when they overlap or touch.

    Args:
        center1, axes1: ``[..., 3]`` centre and semi-axes of the first ellipsoid.
        center2, axes2: ``[..., 3]`` centre and semi-axes of the second; all four broadcast.
        iterations: fixed number of damped Newton steps on the unit sphere.

    The distance is the largest separation ``φ(û)`` (see ``ellipsoid_support_gap``) over unit directions
    ``û``, or 0 if none is positive (the duality of convex sets: two compact convex sets are as far apart
    as their widest separating slab). We take the best of a fixed grid of directions (plus the centre
    line) as a start, then run Riemannian Newton on the sphere with a vectorised line search.
    ``φ`` is concave and 1-homogeneous, so where ``φ > 0`` its only local maximum on the sphere is the
    global one and Newton converges quadratically (8 steps reach 1e-15 m on random pairs).
    Alternating projections between the surfaces would converge only linearly, at a rate near
    ``(R/(R+d))²`` for curvature radii ``R`` (up to 21 m for the scenario semi-axes) and gap ``d``
    (about 1 m), i.e. hundreds of projections for 1e-6 m. The result ``max(φ(û), 0)`` is a certified
    lower bound at every step, exact at convergence, and exactly 0 for overlapping ellipsoids since then
    no direction separates them.
    """
    center1, axes1, center2, axes2 = torch.broadcast_tensors(center1, axes1, center2, axes2)
    dtype, device = center1.dtype, center1.device
    tiny = torch.finfo(dtype).tiny
    between = center2 - center1
    a1_sq, a2_sq = axes1 * axes1, axes2 * axes2
    eye = torch.eye(3, dtype=dtype, device=device)

    def gap_of(u: torch.Tensor) -> torch.Tensor:
        return ellipsoid_support_gap(
            u, center1.unsqueeze(-2), axes1.unsqueeze(-2), center2.unsqueeze(-2), axes2.unsqueeze(-2)
        )

    # A coarse grid start: ascent from a direction with φ < 0 could in principle end on a negative local
    # maximum far from the separating directions; the best grid direction is already close to them.
    grid = _fibonacci_sphere(_START_DIRECTIONS, dtype, device)
    distance = torch.linalg.vector_norm(between, dim=-1, keepdim=True)
    centre_line = torch.where(distance > 0, between / distance.clamp_min(tiny), grid[0])
    starts = torch.cat([grid.expand(*between.shape[:-1], -1, -1), centre_line.unsqueeze(-2)], dim=-2)
    best = gap_of(starts).argmax(dim=-1, keepdim=True)
    u = torch.take_along_dim(starts, best.unsqueeze(-1), dim=-2).squeeze(-2)

    steps = 0.5 ** torch.arange(_LINE_SEARCH_STEPS, dtype=dtype, device=device)
    steps = torch.cat([steps, steps.new_zeros(1)])  # step 0 keeps u when nothing improves
    for _ in range(iterations):
        n1 = torch.linalg.vector_norm(axes1 * u, dim=-1, keepdim=True).clamp_min(tiny)
        n2 = torch.linalg.vector_norm(axes2 * u, dim=-1, keepdim=True).clamp_min(tiny)
        w1, w2 = a1_sq * u / n1, a2_sq * u / n2  # support points relative to the centres
        grad = between - w1 - w2
        phi = (u * grad).sum(dim=-1, keepdim=True)  # Euler: u·∇φ(u) = φ(u)
        tangent_grad = grad - phi * u
        # −∇²φ: PSD with null space u, so positive definite on the tangent plane.
        curvature = (
            torch.diag_embed(a1_sq / n1 + a2_sq / n2)
            - w1.unsqueeze(-1) * w1.unsqueeze(-2) / n1.unsqueeze(-1)
            - w2.unsqueeze(-1) * w2.unsqueeze(-2) / n2.unsqueeze(-1)
        )
        projector = eye - u.unsqueeze(-1) * u.unsqueeze(-2)
        # Minus the Riemannian Hessian is P(−∇²φ)P + φP; φ < 0 would make it indefinite, so it is
        # clipped there (a Newton-like ascent until a separating direction is found). The u uᵀ term
        # makes the tangent-plane system an invertible 3x3 one without changing the tangent solution.
        system = (
            projector @ curvature @ projector
            + phi.clamp_min(0.0).unsqueeze(-1) * projector
            + u.unsqueeze(-1) * u.unsqueeze(-2)
        )
        delta = _solve_3x3(system, tangent_grad)
        trial = _normalise(u.unsqueeze(-2) + steps.unsqueeze(-1) * delta.unsqueeze(-2), tiny)
        values = gap_of(trial)
        values = torch.where(torch.isfinite(values), values, -torch.inf)
        best = values.argmax(dim=-1, keepdim=True)
        u = torch.take_along_dim(trial, best.unsqueeze(-1), dim=-2).squeeze(-2)

    return ellipsoid_support_gap(u, center1, axes1, center2, axes2).clamp_min(0.0)


def _solve_3x3(matrix: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``[..., 3]`` solution of ``matrix [..., 3, 3] @ x = rhs [..., 3]`` by Cramer's rule.

    Closed form because batched LAPACK calls cost milliseconds each on small CPU batches (and check
    for errors on GPU); our systems are symmetric positive definite and well conditioned.
    """
    c0, c1, c2 = matrix[..., 0], matrix[..., 1], matrix[..., 2]  # columns
    c1_x_c2 = torch.linalg.cross(c1, c2)
    det = (c0 * c1_x_c2).sum(dim=-1, keepdim=True)
    x = torch.stack(
        [
            (rhs * c1_x_c2).sum(dim=-1),
            (c0 * torch.linalg.cross(rhs, c2)).sum(dim=-1),
            (c0 * torch.linalg.cross(c1, rhs)).sum(dim=-1),
        ],
        dim=-1,
    )
    return x / det


def _normalise(v: torch.Tensor, tiny: float) -> torch.Tensor:
    return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(tiny)


def _fibonacci_sphere(n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``[n, 3]`` nearly uniform unit directions (golden-angle spiral)."""
    k = torch.arange(n, dtype=dtype, device=device) + 0.5
    z = 1.0 - 2.0 * k / n
    radius = (1.0 - z * z).sqrt()
    angle = k * (torch.pi * (3.0 - 5.0**0.5))
    return torch.stack([radius * angle.cos(), radius * angle.sin(), z], dim=-1)
