"""Ellipsoid geometry: closest point, signed distance and normal against scipy; ellipsoid distance against
a convex primal solve (scipy SLSQP) and a dense surface-sampling bound."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from swarmcast.sim.geometry import ellipsoid_closest_point, ellipsoid_distance, ellipsoid_support_gap

F64 = torch.float64


def t64(x: np.ndarray | list[float]) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def level(x: np.ndarray, center: np.ndarray, axes: np.ndarray) -> np.ndarray:
    return (((x - center) / axes) ** 2).sum(-1)


def sphere_point(angles: np.ndarray) -> np.ndarray:
    theta, phi = angles
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def scipy_closest(p: np.ndarray, center: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, float]:
    """Nearest surface point by BFGS over the surface's spherical parametrisation, started from the
    best few points of a coarse angle grid (the problem is not convex for inside points)."""
    theta, phi = np.meshgrid(np.linspace(0.05, np.pi - 0.05, 16), np.linspace(-np.pi, np.pi, 32))
    grid = np.stack([theta.ravel(), phi.ravel()], axis=-1)
    coarse = [np.sum((center + axes * sphere_point(a) - p) ** 2) for a in grid]
    best = None
    for start in grid[np.argsort(coarse)[:3]]:
        res = minimize(
            lambda a: np.sum((center + axes * sphere_point(a) - p) ** 2),
            start,
            method="BFGS",
            options={"gtol": 1e-12},
        )
        if best is None or res.fun < best.fun:
            best = res
    return center + axes * sphere_point(best.x), float(np.sqrt(best.fun))


def random_points(rng: np.random.Generator, n: int, inside: bool) -> tuple[np.ndarray, ...]:
    axes = rng.uniform(0.5, 6.0, (n, 3))
    center = rng.uniform(-3.0, 3.0, (n, 3))
    y = rng.normal(size=(n, 3))
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    if inside:
        p = center + axes * y * rng.uniform(0.05, 0.95, (n, 1))
    else:
        p = center + axes * y + y * rng.uniform(0.05, 4.0, (n, 1))
    return p, center, axes


@pytest.mark.parametrize("inside", [False, True])
def test_closest_point_matches_scipy(inside: bool) -> None:
    rng = np.random.default_rng(11 + inside)
    p, center, axes = random_points(rng, 10, inside)
    q, sd, _ = ellipsoid_closest_point(t64(p), t64(center), t64(axes))
    for i in range(len(p)):
        q_ref, d_ref = scipy_closest(p[i], center[i], axes[i])
        assert abs(abs(sd[i].item()) - d_ref) < 1e-7
        assert np.linalg.norm(q[i].numpy() - q_ref) < 1e-4  # scipy's own point is only ~sqrt(eps) sharp
    assert np.allclose(level(q.numpy(), center, axes), 1.0, atol=1e-12)
    assert bool((sd < 0).all()) if inside else bool((sd > 0).all())


def test_normal_is_gradient_direction_and_orthogonal_to_surface() -> None:
    rng = np.random.default_rng(3)
    p, center, axes = random_points(rng, 64, inside=False)
    p_in, c_in, a_in = random_points(rng, 64, inside=True)
    p, center, axes = (np.concatenate(pair) for pair in ((p, p_in), (center, c_in), (axes, a_in)))
    q, sd, normal = ellipsoid_closest_point(t64(p), t64(center), t64(axes))

    # Independent gradient of the implicit function Σ((x − C)/a)² by autograd.
    x = q.clone().requires_grad_(True)
    (((x - t64(center)) / t64(axes)) ** 2).sum().backward()
    grad_dir = x.grad / x.grad.norm(dim=-1, keepdim=True)
    assert torch.allclose(normal, grad_dir, atol=1e-12)
    assert torch.allclose(normal.norm(dim=-1), torch.ones(len(p), dtype=F64), atol=1e-12)

    # p − q is along the normal (the first-order condition), pointing out for outside points.
    assert torch.allclose(t64(p) - q, sd.unsqueeze(-1) * normal, atol=1e-9)

    # Nearby surface points differ from q by a tangent vector: the normal component is second order.
    eps = 1e-4
    tangent = torch.as_tensor(rng.normal(size=(len(p), 3)))
    tangent = tangent - (tangent * normal).sum(-1, keepdim=True) * normal
    tangent = tangent / tangent.norm(dim=-1, keepdim=True)
    nearby, _, _ = ellipsoid_closest_point(q + eps * tangent, t64(center), t64(axes))
    assert ((nearby - q) * normal).sum(-1).abs().max() < 50 * eps**2


def test_signed_distance_sign_and_exact_special_points() -> None:
    rng = np.random.default_rng(5)
    axes = np.array([4.0, 3.0, 5.0])
    center = np.array([1.0, -2.0, 0.5])
    p = center + rng.uniform(-8.0, 8.0, (2000, 3))
    _, sd, _ = ellipsoid_closest_point(t64(p), t64(center), t64(axes))
    lv = level(p, center, axes)
    assert bool((sd[torch.as_tensor(lv > 1)] > 0).all())
    assert bool((sd[torch.as_tensor(lv < 1)] < 0).all())

    # On an axis, on a symmetry plane and at the centre (the hard case: nearest is the shortest axis).
    cases = {
        (0.0, 0.0, 0.0): ((0.0, 3.0, 0.0), -3.0),
        (0.0, 5.0, 0.0): ((0.0, 3.0, 0.0), 2.0),
        (0.0, -2.0, 0.0): ((0.0, -3.0, 0.0), -1.0),
        (0.0, 0.0, -9.0): ((0.0, 0.0, -5.0), 4.0),
        (6.0, 0.0, 0.0): ((4.0, 0.0, 0.0), 2.0),
        (0.5, 0.0, 0.0): ((8 / 7, 3 * np.sqrt(1 - (2 / 7) ** 2), 0.0), None),
    }
    for y, (q_expected, d_expected) in cases.items():
        q, sd, normal = ellipsoid_closest_point(t64(center + np.array(y)), t64(center), t64(axes))
        assert np.allclose(q.numpy() - center, q_expected, atol=1e-12), (y, q)
        if d_expected is not None:
            assert sd.item() == pytest.approx(d_expected, abs=1e-12)
        assert torch.isfinite(normal).all()
    # A sphere's centre is equidistant from every surface point.
    origin = torch.zeros(3, dtype=F64)
    _, sd, _ = ellipsoid_closest_point(origin, origin, t64([2.0, 2.0, 2.0]))
    assert sd.item() == pytest.approx(-2.0, abs=1e-12)


def test_broadcasting_and_float32() -> None:
    rng = np.random.default_rng(9)
    p = torch.as_tensor(rng.uniform(-9.0, 9.0, (5, 4, 3)), dtype=torch.float32)
    center = torch.tensor([0.5, -0.5, 1.0])
    axes = torch.tensor([4.0, 3.0, 6.0])
    q, sd, normal = ellipsoid_closest_point(p, center, axes)
    assert q.shape == (5, 4, 3) and sd.shape == (5, 4) and normal.shape == (5, 4, 3)
    assert q.dtype == torch.float32
    _, sd64, _ = ellipsoid_closest_point(p.double(), center.double(), axes.double())
    assert torch.allclose(sd.double(), sd64, atol=1e-4)


def slsqp_distance(c1: np.ndarray, a1: np.ndarray, c2: np.ndarray, a2: np.ndarray) -> float:
    """The convex primal min ‖x − y‖² over the two solid ellipsoids (unique optimum value)."""
    constraints = [
        {"type": "ineq", "fun": lambda z: 1.0 - level(z[:3], c1, a1)},
        {"type": "ineq", "fun": lambda z: 1.0 - level(z[3:], c2, a2)},
    ]
    res = minimize(
        lambda z: np.sum((z[:3] - z[3:]) ** 2),
        np.r_[c1, c2],
        constraints=constraints,
        method="SLSQP",
        options={"ftol": 1e-16, "maxiter": 500},
    )
    return float(np.sqrt(max(res.fun, 0.0)))


def scenario_pairs(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    c1 = rng.uniform([10, 3.5, -2], [14, 4.5, 2], (n, 3))
    c2 = rng.uniform([10, -4.5, -2], [14, -3.5, 2], (n, 3))
    a1 = rng.uniform([4, 3, 4], [8, 4, 8], (n, 3))
    a2 = rng.uniform([4, 3, 4], [8, 4, 8], (n, 3))
    return [c1, a1, c2, a2]


def test_ellipsoid_distance_matches_convex_primal() -> None:
    rng = np.random.default_rng(21)
    generic = [rng.uniform(-5, 5, (12, 3)), rng.uniform(0.3, 5, (12, 3))]
    generic += [rng.uniform(-5, 5, (12, 3)), rng.uniform(0.3, 5, (12, 3))]
    pairs = [np.concatenate(pair) for pair in zip(scenario_pairs(rng, 20), generic, strict=True)]
    d = ellipsoid_distance(*(t64(x) for x in pairs))
    n_separated = 0
    for i in range(len(d)):
        ref = slsqp_distance(*(x[i] for x in pairs))
        if ref > 1e-3:  # SLSQP leaves ~1e-5 on overlapping pairs; those are checked below
            n_separated += 1
            assert d[i].item() == pytest.approx(ref, abs=1e-6)
        else:
            assert d[i].item() < 1e-3
    assert n_separated > 20


def test_ellipsoid_distance_against_surface_sampling_and_support_bound() -> None:
    rng = np.random.default_rng(4)
    c1, a1, c2, a2 = scenario_pairs(rng, 4)
    d = ellipsoid_distance(t64(c1), t64(a1), t64(c2), t64(a2))
    # Dense surface samples: the minimum sampled pair distance bounds the distance from above.
    u = rng.normal(size=(6000, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    for i in range(4):
        sampled = cKDTree(c2[i] + a2[i] * u).query(c1[i] + a1[i] * u)[0].min()
        assert d[i].item() <= sampled + 1e-9
        assert sampled - d[i].item() < 0.05, sampled - d[i].item()
    # Every direction's support gap is a lower bound.
    directions = torch.nn.functional.normalize(torch.randn(4, 500, 3, dtype=F64), dim=-1)
    bounds = ellipsoid_support_gap(directions, *(t64(x).unsqueeze(1) for x in (c1, a1, c2, a2)))
    assert bool((bounds <= d.unsqueeze(-1) + 1e-12).all())


def test_ellipsoid_distance_exact_cases_and_overlap() -> None:
    # Spheres: ‖C2 − C1‖ − R1 − R2.
    c1, c2 = t64([0.0, 0.0, 0.0]), t64([3.0, 4.0, 0.0])
    assert ellipsoid_distance(c1, t64([1.0] * 3), c2, t64([1.5] * 3)).item() == pytest.approx(2.5, abs=1e-12)
    # Copies shifted along an axis, with gaps down to touching and overlapping.
    a = t64([5.0, 3.0, 7.0])
    for gap in [1.0, 1e-3, 1e-6]:
        shifted = t64([0.0, 6.0 + gap, 0.0])
        assert ellipsoid_distance(c1, a, shifted, a).item() == pytest.approx(gap, abs=1e-10)
    for shift in [6.0, 5.9, 0.0]:  # touching, overlapping, concentric
        assert ellipsoid_distance(c1, a, t64([0.0, shift, 0.0]), a).item() == 0.0
    # Crossing cigars: no centre lies in the other, yet they overlap near (5, 0, 0).
    cigar1 = (t64([0.0, 0.0, 0.0]), t64([10.0, 0.5, 0.5]))
    cigar2 = (t64([5.0, 5.0, 0.0]), t64([0.5, 10.0, 0.5]))
    assert ellipsoid_distance(*cigar1, *cigar2).item() == 0.0
    # Batched with broadcasting.
    out = ellipsoid_distance(torch.zeros(4, 2, 3, dtype=F64), a, t64([0.0, 7.0, 0.0]), a)
    assert out.shape == (4, 2) and torch.allclose(out, torch.ones(4, 2, dtype=F64), atol=1e-10)


def test_the_closest_point_loop_stops_early_only_at_convergence():
    """The batched Newton loop exits once every point is converged: the answers equal a run of many
    more steps (which cannot exit earlier than convergence either) to rounding, on random points
    inside, outside and on the planes of symmetry."""
    gen = torch.Generator().manual_seed(3)
    p = torch.randn(400, 2, 16, 3, generator=gen, dtype=torch.float64) * 3
    p[:40, :, :, 1] = 0.0  # on a plane of symmetry
    c = torch.randn(400, 2, 1, 3, generator=gen, dtype=torch.float64)
    a = 0.3 + 2 * torch.rand(400, 2, 1, 3, generator=gen, dtype=torch.float64)
    long = ellipsoid_closest_point(p, c, a, iterations=80)
    short = ellipsoid_closest_point(p, c, a)
    for x, y in zip(short, long, strict=True):
        assert (x - y).abs().max() <= 1e-12
