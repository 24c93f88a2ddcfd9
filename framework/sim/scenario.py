"""Funnel scenarios of the paper's Sec. IV-B: two ellipsoid obstacles with a 0.6–1.2 m gap and a swarm start.

``sample_scenarios(seeds, config)`` draws one scenario per seed (docs/dmpc.md §6) and returns a TensorDict
of batch size ``[S]``. Each scenario depends on its own seed only, through three independent random
streams derived from it: geometry (obstacles and gap filter), starts (swarm size and positions) and noise
(handed out by ``noise_generator`` to the measurement-noise channel), so a noise sweep reuses identical
geometry and starts. Rows of drones beyond a scenario's swarm size are padding (``AGENT_MASK`` False),
parked far below the scene so that they never interact with anything (see ``ScenarioConfig``).

Example:
    >>> from swarmcast.core import keys
    >>> from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios
    >>> td = sample_scenarios([0, 1], ScenarioConfig())
    >>> td.batch_size, tuple(td[keys.AGENT_POS].shape), tuple(td[keys.OBSTACLE_AXES].shape)
    (torch.Size([2]), (2, 14, 3), (2, 2, 3))
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Literal, NamedTuple

import numpy as np
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.sim.geometry import ellipsoid_closest_point, ellipsoid_distance

__all__ = ["InitMode", "ScenarioConfig", "noise_generator", "sample_one", "sample_scenarios"]

Vec3 = tuple[float, float, float]
Box = tuple[Vec3, Vec3]  # (low corner, high corner)
InitMode = Literal["bridson_compact", "dart"]
INIT_MODES: tuple[InitMode, ...] = ("bridson_compact", "dart")

# Stream numbers under each scenario seed; SeedSequence(seed, spawn_key=(k,)) equals
# SeedSequence(seed).spawn(3)[k].
GEOMETRY_STREAM, STARTS_STREAM, NOISE_STREAM = 0, 1, 2
N_OBSTACLES = 2
# Candidate obstacle pairs scored per batched distance call (about 1/3 pass, so one call nearly always does).
_GAP_CHUNK = 16
# Dart candidates scored per batch of the obstacle test.
_DART_CHUNK = 64
# Accepted points keep this much more than min_spacing so that their float32 copies still honour it.
_SPACING_MARGIN = 1e-5


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """Ranges the scenario sampler draws from (defaults: paper Sec. IV-B, docs/dmpc.md §6).

    Attributes:
        obstacle_center_boxes: ``(low, high)`` box of each obstacle centre ``C_m``, m.
        obstacle_axes_box: ``(low, high)`` box of every obstacle's semi-axes ``r_m``, m (semi-axes, not
            full lengths: with full lengths the gap filter could never pass).
        gap_range: accepted ellipsoid–ellipsoid distance ``[low, high]``, m; overlap (0) is always rejected.
        max_gap_tries: obstacle pairs drawn before giving up on ``gap_range``.
        n_agents_range: swarm size ``n ~ U{low..high}``.
        n_agents_draw: ``uniform`` (default: each scenario draws its size from its own stream) or
            ``stratified`` (the benchmark's test sets: scenario ``i`` of a split, ``i = seed mod 100000``,
            gets size ``low + i mod (high - low + 1)``, so every size is equally represented and the
            first ``k (high - low + 1)`` scenarios hold ``k`` of each).
        max_agents: padded drone count ``N`` of every scenario (``>= n_agents_range[1]``).
        start_box: ``(low, high)`` box of the initial positions, m.
        min_spacing: Poisson-disk spacing of the initial positions, m.
        obstacle_inflation: starts keep at least this signed distance from every obstacle, m.
        goal: migration point ``p_mig``, m.
        goal_spread: each drone's own migration point is ``goal + goal_spread · (p_i(0) - centroid)``,
            its start offset from the swarm's start centroid scaled (written as ``AGENT_GOAL_OFFSET``),
            shrunk towards ``goal`` where the point would come within ``obstacle_inflation +
            min_spacing`` of an obstacle; 0 (default, the paper) gives every drone the one point
            ``goal``. An extension for large swarms, which otherwise collapse onto one point
            (docs/dmpc.md §6.1).
        init: ``dart`` (default, the paper's "Poisson disk sampling within the start space": dart
            throwing, spread over the whole box) or ``bridson_compact`` (Bridson's algorithm grown from
            one uniform seed point, first ``n`` points kept: a compact cluster inside r_coh, the
            "compact" regime variant; docs/dmpc.md §6).
        bridson_candidates: candidates per active point in Bridson's algorithm (his ``k``).
        max_dart_tries: candidate budget of dart throwing and of the Bridson seed point.
        padding_depth, padding_spacing: padded drone ``j`` sits at ``(0, padding_spacing * j,
            -padding_depth)``, m: distinct points 100 m apart and 1 km below the scene.
    """

    obstacle_center_boxes: tuple[Box, Box] = (
        ((10.0, 3.5, -2.0), (14.0, 4.5, 2.0)),
        ((10.0, -4.5, -2.0), (14.0, -3.5, 2.0)),
    )
    obstacle_axes_box: Box = ((4.0, 3.0, 4.0), (8.0, 4.0, 8.0))
    gap_range: tuple[float, float] = (0.6, 1.2)
    max_gap_tries: int = 200
    n_agents_range: tuple[int, int] = (6, 14)
    n_agents_draw: Literal["uniform", "stratified"] = "uniform"
    max_agents: int = 14
    start_box: Box = ((0.0, -4.0, -1.0), (3.0, 4.0, 1.0))
    min_spacing: float = 0.7
    obstacle_inflation: float = 0.3
    goal: Vec3 = (18.0, 0.0, 0.0)
    goal_spread: float = 0.0
    init: InitMode = "dart"
    bridson_candidates: int = 30
    max_dart_tries: int = 20000
    padding_depth: float = 1000.0
    padding_spacing: float = 100.0

    def validate(self) -> ScenarioConfig:
        """Raise ``ValueError`` naming the field and the fix if no scenario could be drawn; return self."""
        if self.n_agents_draw not in ("uniform", "stratified"):
            _fail("n_agents_draw", f"must be uniform or stratified, got {self.n_agents_draw!r}",
                  "use n_agents_draw: uniform (each scenario draws its size) or stratified (sizes in turn)")
        if len(self.obstacle_center_boxes) != N_OBSTACLES:
            _fail(
                "obstacle_center_boxes",
                f"needs {N_OBSTACLES} boxes, got {len(self.obstacle_center_boxes)}",
                "give one (low, high) box per obstacle",
            )
        for m, box in enumerate(self.obstacle_center_boxes):
            _check_box(f"obstacle_center_boxes[{m}]", box)
        _check_box("obstacle_axes_box", self.obstacle_axes_box)
        if min(self.obstacle_axes_box[0]) <= 0:
            _fail(
                "obstacle_axes_box",
                f"semi-axes must be positive, low corner is {self.obstacle_axes_box[0]}",
                "use a low corner > 0",
            )
        _check_box("start_box", self.start_box)
        if len(self.goal) != 3:
            _fail("goal", f"needs 3 coordinates, got {self.goal}", "give (x, y, z)")
        if not self.goal_spread >= 0:
            _fail("goal_spread", f"must be >= 0, got {self.goal_spread}",
                  "use 0 (one migration point, the paper) or a positive scale of the start formation")

        low, high = self.gap_range
        if not 0 <= low <= high or high <= 0:
            _fail(
                "gap_range",
                f"needs 0 <= low <= high and high > 0, got {self.gap_range}",
                "give an ordered, non-negative (low, high) pair (a gap of 0 is an overlap, always rejected)",
            )
        least, most = self.possible_gap_bounds()
        if low > most:
            _fail(
                "gap_range",
                f"low {low} m exceeds the largest gap the obstacle boxes allow ({most:.3f} m)",
                "lower gap_range or move obstacle_center_boxes apart / shrink obstacle_axes_box",
            )
        if high < least:
            _fail(
                "gap_range",
                f"high {high} m is below the smallest gap the obstacle boxes allow ({least:.3f} m)",
                "raise gap_range or move obstacle_center_boxes together / grow obstacle_axes_box",
            )
        if self.max_gap_tries < 1:
            _fail("max_gap_tries", f"must be >= 1, got {self.max_gap_tries}", "use e.g. 200")

        n_low, n_high = self.n_agents_range
        if not 1 <= n_low <= n_high:
            _fail(
                "n_agents_range",
                f"needs 1 <= low <= high, got {self.n_agents_range}",
                "give an ordered pair >= 1",
            )
        if n_high > self.max_agents:
            _fail(
                "max_agents",
                f"{self.max_agents} is below n_agents_range high {n_high}",
                "raise max_agents (the padding N) or lower n_agents_range",
            )
        if self.min_spacing <= 0:
            _fail("min_spacing", f"must be > 0, got {self.min_spacing}", "use e.g. 0.7")
        fit = self.packing_bound()
        if n_high > fit:
            _fail(
                "min_spacing",
                f"at most {fit} drones {self.min_spacing} m apart fit in start_box, "
                f"but n_agents_range goes up to {n_high}",
                "lower min_spacing or n_agents_range, or enlarge start_box",
            )
        if self.obstacle_inflation < 0:
            _fail("obstacle_inflation", f"must be >= 0, got {self.obstacle_inflation}", "use e.g. 0.3")
        if self.init not in INIT_MODES:
            _fail("init", f"unknown mode {self.init!r}", f"use one of {INIT_MODES}")
        if self.bridson_candidates < 1:
            _fail("bridson_candidates", f"must be >= 1, got {self.bridson_candidates}", "use e.g. 30")
        if self.max_dart_tries < 1:
            _fail("max_dart_tries", f"must be >= 1, got {self.max_dart_tries}", "use e.g. 20000")
        if self.padding_depth <= 0 or self.padding_spacing <= 0:
            _fail(
                "padding_depth",
                f"padding_depth {self.padding_depth} and padding_spacing {self.padding_spacing} must be > 0",
                "use e.g. 1000 and 100",
            )
        return self

    def possible_gap_bounds(self) -> tuple[float, float]:
        """``(least, most)`` bounds, m, on any obstacle gap the boxes allow (valid, not tight).

        ``most``: the centres are points of their ellipsoids and each ellipsoid holds the ball of its
        smallest semi-axis, so the gap is at most ``max ‖C2 − C1‖ − 2 min r``. ``least``: each ellipsoid
        lies in the ball of its largest semi-axis, so the gap is at least ``min ‖C2 − C1‖ − 2 max r``.
        """
        (lo1, hi1), (lo2, hi2) = (np.asarray(b, dtype=np.float64) for b in self.obstacle_center_boxes)
        diff_lo, diff_hi = lo2 - hi1, hi2 - lo1  # the box of C2 − C1
        farthest = np.maximum(np.abs(diff_lo), np.abs(diff_hi))
        nearest = np.where(diff_lo > 0, diff_lo, np.where(diff_hi < 0, -diff_hi, 0.0))
        axes_lo, axes_hi = self.obstacle_axes_box
        most = float(np.linalg.norm(farthest)) - 2.0 * min(axes_lo)
        least = max(float(np.linalg.norm(nearest)) - 2.0 * max(axes_hi), 0.0)
        return least, most

    def packing_bound(self) -> int:
        """Most points ``min_spacing`` apart in ``start_box``: disjoint balls of radius ``min_spacing/2``
        inside the box grown by that radius (a valid upper bound; samplers reach fewer)."""
        r = 0.5 * self.min_spacing
        sides = np.asarray(self.start_box[1], dtype=np.float64) - np.asarray(self.start_box[0]) + 2 * r
        return int(np.prod(sides) / (4.0 / 3.0 * math.pi * r**3))


def noise_generator(seed: int, device: torch.device | str = "cpu") -> torch.Generator:
    """The third (noise) stream of scenario ``seed`` as a ``torch.Generator`` on ``device``."""
    state = np.random.SeedSequence(_check_seed(seed), spawn_key=(NOISE_STREAM,)).generate_state(1, np.uint64)
    generator = torch.Generator(device=device)
    generator.manual_seed(int(state[0]))
    return generator


def sample_scenarios(seeds: Sequence[int], config: ScenarioConfig) -> TensorDict:
    """Draw one scenario per seed; ``S = len(seeds)``, ``N = config.max_agents``, ``M = 2``.

    Returns a TensorDict with batch size ``[S]`` (CPU) holding ``SCENARIO_SEED [S]`` and
    ``SCENARIO_N_AGENTS [S]`` int64, ``SCENARIO_GOAL [S, 3]``, ``OBSTACLE_CENTER [S, M, 3]``,
    ``OBSTACLE_AXES [S, M, 3]``, ``OBSTACLE_GAP [S]``, ``AGENT_POS [S, N, 3]`` float32 (initial
    positions; padded rows parked as described in ``ScenarioConfig``) and ``AGENT_MASK [S, N]`` bool;
    with ``goal_spread > 0`` also ``AGENT_GOAL_OFFSET [S, N, 3]`` float32 (0 on padded rows).

    Raises ``ValueError`` for an impossible ``config`` (see ``ScenarioConfig.validate``), a negative
    seed, or when a draw fails (``gap_range`` never met in ``max_gap_tries`` draws; ``min_spacing``
    too large to place ``n`` drones).
    """
    config.validate()
    draws = [_sample_arrays(seed, config) for seed in seeds]
    n_scen = len(draws)

    def stack(field: str, dtype: torch.dtype, shape: tuple[int, ...]) -> torch.Tensor:
        if not draws:
            return torch.zeros((0, *shape), dtype=dtype)
        return torch.as_tensor(np.stack([getattr(d, field) for d in draws]), dtype=dtype)

    n_max = config.max_agents
    td = TensorDict({}, batch_size=[n_scen])
    td.set(keys.SCENARIO_SEED, torch.tensor([int(s) for s in seeds], dtype=torch.int64))
    td.set(keys.SCENARIO_N_AGENTS, torch.tensor([d.n_agents for d in draws], dtype=torch.int64))
    td.set(keys.SCENARIO_GOAL, torch.tensor(config.goal, dtype=torch.float32).expand(n_scen, 3).clone())
    td.set(keys.OBSTACLE_CENTER, stack("centers", torch.float32, (N_OBSTACLES, 3)))
    td.set(keys.OBSTACLE_AXES, stack("axes", torch.float32, (N_OBSTACLES, 3)))
    td.set(keys.OBSTACLE_GAP, stack("gap", torch.float32, ()))
    td.set(keys.AGENT_MASK, stack("mask", torch.bool, (n_max,)))
    td.set(keys.AGENT_POS, stack("positions", torch.float32, (n_max, 3)))
    if config.goal_spread > 0:
        td.set(keys.AGENT_GOAL_OFFSET, goal_offsets(
            td[keys.AGENT_POS], td[keys.AGENT_MASK], config.goal_spread, td[keys.SCENARIO_GOAL],
            td[keys.OBSTACLE_CENTER], td[keys.OBSTACLE_AXES], config.obstacle_inflation + config.min_spacing))
    return td


def goal_offsets(start: torch.Tensor, mask: torch.Tensor, spread: float, goal: torch.Tensor | None = None,
                 centers: torch.Tensor | None = None, axes: torch.Tensor | None = None,
                 clearance: float = 0.0) -> torch.Tensor:
    """``[S, N, 3]`` float32: ``spread · (p_i(0) - centroid)`` of the real drones' start positions
    ``start [S, N, 3]`` (``mask [S, N]``), 0 on padded rows. With the scenarios' ``goal [S, 3]`` and
    obstacles (``centers``, ``axes [S, M, 3]``), an offset whose point ``goal + offset`` would lie within
    ``clearance`` of an obstacle is shrunk (by tenths) until it does not (to 0: the goal itself).

    >>> import torch
    >>> start = torch.tensor([[[0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 50.0, 0.0]]])
    >>> goal_offsets(start, torch.tensor([[True, True, False]]), 0.5)[0, :, 1].tolist()
    [-0.5, 0.5, 0.0]
    """
    m = mask[..., None].to(start.dtype)
    centroid = (start * m).sum(1, keepdim=True) / m.sum(1, keepdim=True).clamp_min(1.0)
    offset = (spread * (start - centroid) * m).to(torch.float64)
    if goal is None or centers is None or axes is None or centers.shape[1] == 0:
        return offset.to(torch.float32)
    scale = torch.zeros(offset.shape[:2], dtype=torch.float64)
    pending = mask.clone()
    for t in torch.arange(10, 0, -1, dtype=torch.float64) / 10:
        point = goal.to(torch.float64)[:, None, :] + t * offset  # [S, N, 3]
        _, sd, _ = ellipsoid_closest_point(point[:, :, None, :], centers.to(torch.float64)[:, None],
                                           axes.to(torch.float64)[:, None])
        clear = (sd >= clearance).all(-1) & pending
        scale = torch.where(clear, t, scale)
        pending = pending & ~clear
    return (scale[..., None] * offset).to(torch.float32)


def sample_one(seed: int, config: ScenarioConfig) -> TensorDict:
    """The scenario of one seed: ``sample_scenarios([seed], config)[0]`` (batch size ``[]``)."""
    return sample_scenarios([seed], config)[0]


# --- internals ---------------------------------------------------------------------------------


class _Obstacles(NamedTuple):
    centers: np.ndarray  # [M, 3]
    axes: np.ndarray  # [M, 3]
    gap: float
    draws: int  # obstacle pairs drawn until one passed the gap filter


class _Scenario(NamedTuple):
    n_agents: int
    centers: np.ndarray  # [M, 3]
    axes: np.ndarray  # [M, 3]
    gap: float
    mask: np.ndarray  # [N] bool
    positions: np.ndarray  # [N, 3]


def _fail(field: str, problem: str, fix: str) -> None:
    raise ValueError(f"ScenarioConfig.{field}: {problem}; {fix}")


def _check_box(field: str, box: Box) -> None:
    if len(box) != 2 or any(len(corner) != 3 for corner in box):
        _fail(field, f"needs a (low, high) pair of 3-vectors, got {box}", "give ((x, y, z), (x, y, z))")
    low, high = box
    if any(lo > hi for lo, hi in zip(low, high, strict=True)):
        _fail(field, f"low corner {low} exceeds high corner {high}", "order each axis as low <= high")


def _check_seed(seed: int) -> int:
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"scenario seeds must be non-negative integers, got {seed}")
    return seed


def _stream(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(_check_seed(seed), spawn_key=(stream,)))


def _sample_arrays(seed: int, config: ScenarioConfig) -> _Scenario:
    obstacles = _sample_obstacles(_stream(seed, GEOMETRY_STREAM), config)
    starts = _stream(seed, STARTS_STREAM)
    low, high = config.n_agents_range
    n_agents = int(starts.integers(low, high + 1))  # drawn in both modes: the starts stream stays aligned
    if config.n_agents_draw == "stratified":
        n_agents = low + (seed % 100_000) % (high - low + 1)
    sampler = _bridson_compact if config.init == "bridson_compact" else _dart
    real = sampler(starts, n_agents, obstacles, config)
    n_pad = config.max_agents - n_agents
    padded = np.zeros((n_pad, 3))
    padded[:, 1] = config.padding_spacing * np.arange(n_agents, config.max_agents)
    padded[:, 2] = -config.padding_depth
    mask = np.arange(config.max_agents) < n_agents
    return _Scenario(
        n_agents, obstacles.centers, obstacles.axes, obstacles.gap, mask, np.concatenate([real, padded])
    )


def _sample_obstacles(rng: np.random.Generator, config: ScenarioConfig) -> _Obstacles:
    """Draw (C1, C2, r1, r2) until ``gap_range`` holds; candidates are scored a chunk at a time, but each
    consumes the stream in the same order, so the accepted pair does not depend on the chunk size."""
    (c1_lo, c1_hi), (c2_lo, c2_hi) = config.obstacle_center_boxes
    a_lo, a_hi = config.obstacle_axes_box
    low = np.array([c1_lo, c2_lo, a_lo, a_lo], dtype=np.float64)  # [4, 3]
    high = np.array([c1_hi, c2_hi, a_hi, a_hi], dtype=np.float64)
    gap_lo, gap_hi = config.gap_range
    drawn = 0
    while drawn < config.max_gap_tries:
        chunk = min(_GAP_CHUNK, config.max_gap_tries - drawn)
        cand = low + (high - low) * rng.random((chunk, 4, 3))
        t = torch.as_tensor(cand)
        gap = ellipsoid_distance(t[:, 0], t[:, 2], t[:, 1], t[:, 3]).numpy()
        ok = np.flatnonzero((gap > 0) & (gap >= gap_lo) & (gap <= gap_hi))
        if ok.size:
            k = int(ok[0])
            return _Obstacles(cand[k, :2].copy(), cand[k, 2:].copy(), float(gap[k]), drawn + k + 1)
        drawn += chunk
    raise ValueError(
        f"ScenarioConfig.gap_range: no obstacle pair out of max_gap_tries={config.max_gap_tries} draws had a "
        f"gap in {config.gap_range} m; widen gap_range (typical gaps of these boxes lie near 0-2 m), adjust "
        "obstacle_center_boxes / obstacle_axes_box, or raise max_gap_tries"
    )


def _clear_of_obstacles(points: np.ndarray, obstacles: _Obstacles, inflation: float) -> np.ndarray:
    """``[k]`` True where a point ``[k, 3]`` keeps signed distance >= ``inflation`` from every obstacle."""
    clear = np.ones(len(points), dtype=bool)
    for center, axes in zip(obstacles.centers, obstacles.axes, strict=True):
        # Distance to the bounding box is a lower bound on the distance to the ellipsoid: it settles
        # most candidates without the iterative closest-point routine.
        outside_box = np.linalg.norm(np.maximum(np.abs(points - center) - axes, 0.0), axis=-1)
        unsure = clear & (outside_box < inflation)
        if unsure.any():
            _, sd, _ = ellipsoid_closest_point(
                torch.as_tensor(points[unsure]), torch.as_tensor(center), torch.as_tensor(axes)
            )
            clear[unsure] = sd.numpy() >= inflation
    return clear


def _spaced(candidates: np.ndarray, accepted: np.ndarray, spacing: float) -> np.ndarray:
    """``[k]`` True where a candidate is at least ``spacing`` from every accepted point."""
    if len(accepted) == 0:
        return np.ones(len(candidates), dtype=bool)
    d = np.linalg.norm(candidates[:, None, :] - accepted[None, :, :], axis=-1)
    return d.min(axis=1) >= spacing + _SPACING_MARGIN


def _in_box(points: np.ndarray, box: Box) -> np.ndarray:
    return np.all((points >= np.asarray(box[0])) & (points <= np.asarray(box[1])), axis=-1)


def _spacing_error(placed: int, n_agents: int, config: ScenarioConfig, how: str) -> ValueError:
    return ValueError(
        f"ScenarioConfig.min_spacing: {how} placed only {placed} of n_agents={n_agents} drones "
        f"{config.min_spacing} m apart in start_box {config.start_box} clear of the obstacles; lower "
        "min_spacing or n_agents_range, or enlarge start_box"
    )


def _uniform_clear_point(
    rng: np.random.Generator, obstacles: _Obstacles, config: ScenarioConfig
) -> np.ndarray:
    low, high = (np.asarray(c, dtype=np.float64) for c in config.start_box)
    for _ in range(max(1, config.max_dart_tries // _DART_CHUNK)):
        cand = low + (high - low) * rng.random((_DART_CHUNK, 3))
        ok = np.flatnonzero(_clear_of_obstacles(cand, obstacles, config.obstacle_inflation))
        if ok.size:
            return cand[ok[0]]
    raise _no_clear_point(config)


def _no_clear_point(config: ScenarioConfig) -> ValueError:
    return ValueError(
        f"ScenarioConfig.start_box: no point of {config.start_box} out of "
        f"max_dart_tries={config.max_dart_tries} draws kept obstacle_inflation={config.obstacle_inflation} m "
        "from the obstacles; move start_box away from obstacle_center_boxes or lower obstacle_inflation"
    )


def _bridson_compact(
    rng: np.random.Generator, n_agents: int, obstacles: _Obstacles, config: ScenarioConfig
) -> np.ndarray:
    """``[n, 3]`` Bridson's Poisson-disk algorithm grown from one uniform point, stopped at ``n`` points."""
    r, k = config.min_spacing, config.bridson_candidates
    points = [_uniform_clear_point(rng, obstacles, config)]
    active = [0]
    while len(points) < n_agents and active:
        slot = int(rng.integers(len(active)))
        origin = points[active[slot]]
        direction = rng.normal(size=(k, 3))
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        # Uniform in the volume of the shell r <= |d| <= 2r.
        radius = r * (1.0 + 7.0 * rng.random((k, 1))) ** (1.0 / 3.0)
        cand = origin + radius * direction
        ok = _in_box(cand, config.start_box) & _spaced(cand, np.asarray(points), r)
        if ok.any():
            ok[ok] = _clear_of_obstacles(cand[ok], obstacles, config.obstacle_inflation)
        hit = np.flatnonzero(ok)
        if hit.size:
            points.append(cand[hit[0]])
            active.append(len(points) - 1)
        else:
            active.pop(slot)
    if len(points) < n_agents:
        raise _spacing_error(len(points), n_agents, config, "Bridson's algorithm")
    return np.asarray(points)


def _dart(
    rng: np.random.Generator, n_agents: int, obstacles: _Obstacles, config: ScenarioConfig
) -> np.ndarray:
    """``[n, 3]`` dart throwing: uniform candidates in the box, kept when spaced and clear, in order."""
    low, high = (np.asarray(c, dtype=np.float64) for c in config.start_box)
    points = np.zeros((0, 3))
    tried = 0
    while len(points) < n_agents and tried < config.max_dart_tries:
        chunk = min(_DART_CHUNK, config.max_dart_tries - tried)
        cand = low + (high - low) * rng.random((chunk, 3))
        clear = _clear_of_obstacles(cand, obstacles, config.obstacle_inflation)
        for c in cand[clear]:
            if _spaced(c[None], points, config.min_spacing)[0]:
                points = np.concatenate([points, c[None]])
                if len(points) == n_agents:
                    break
        tried += chunk
    if len(points) == 0:
        raise _no_clear_point(config)
    if len(points) < n_agents:
        raise _spacing_error(len(points), n_agents, config, "dart throwing")
    return points
