"""Scenario sampler: the gap filter, swarm sizes, Poisson-disk starts, padding, determinism, init modes
and every bad-parameter error path."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.sim.geometry import ellipsoid_closest_point, ellipsoid_distance
from swarmcast.sim.scenario import ScenarioConfig, noise_generator, sample_one, sample_scenarios

SEEDS = list(range(50))


@pytest.fixture(scope="module")
def compact() -> TensorDict:
    return sample_scenarios(SEEDS, ScenarioConfig(init="bridson_compact"))


@pytest.fixture(scope="module")
def spread() -> TensorDict:
    return sample_scenarios(SEEDS, ScenarioConfig())  # the default: the paper's spread start


def real_positions(td: TensorDict, s: int) -> np.ndarray:
    n = int(td[keys.SCENARIO_N_AGENTS][s])
    return td[keys.AGENT_POS][s, :n].double().numpy()


def pairwise(p: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d


def mean_fourth_neighbour(td: TensorDict) -> float:
    return float(np.mean([np.sort(pairwise(real_positions(td, s)), axis=1)[:, 3].mean() for s in SEEDS]))


def test_keys_shapes_and_dtypes(compact: TensorDict) -> None:
    s, n, m = len(SEEDS), ScenarioConfig().max_agents, 2
    expected = {
        keys.SCENARIO_SEED: ((s,), torch.int64),
        keys.SCENARIO_N_AGENTS: ((s,), torch.int64),
        keys.SCENARIO_GOAL: ((s, 3), torch.float32),
        keys.OBSTACLE_CENTER: ((s, m, 3), torch.float32),
        keys.OBSTACLE_AXES: ((s, m, 3), torch.float32),
        keys.OBSTACLE_GAP: ((s,), torch.float32),
        keys.AGENT_MASK: ((s, n), torch.bool),
        keys.AGENT_POS: ((s, n, 3), torch.float32),
    }
    assert compact.batch_size == torch.Size([s])
    for key, (shape, dtype) in expected.items():
        assert compact[key].shape == shape and compact[key].dtype == dtype, key
    assert compact[keys.SCENARIO_SEED].tolist() == SEEDS
    assert torch.equal(compact[keys.SCENARIO_GOAL], torch.tensor([[18.0, 0.0, 0.0]]).expand(s, 3))


def test_obstacles_and_gap_filter(compact: TensorDict) -> None:
    gap = compact[keys.OBSTACLE_GAP]
    assert bool(((gap >= 0.6) & (gap <= 1.2)).all())
    center, axes = compact[keys.OBSTACLE_CENTER].double(), compact[keys.OBSTACLE_AXES].double()
    recomputed = ellipsoid_distance(center[:, 0], axes[:, 0], center[:, 1], axes[:, 1])
    assert torch.allclose(recomputed, gap.double(), atol=1e-5)  # the stored float32 geometry agrees
    lo = torch.tensor([[10.0, 3.5, -2.0], [10.0, -4.5, -2.0]], dtype=torch.float64)
    hi = torch.tensor([[14.0, 4.5, 2.0], [14.0, -3.5, 2.0]], dtype=torch.float64)
    assert bool(((center >= lo) & (center <= hi)).all())
    a_lo = torch.tensor([4.0, 3.0, 4.0], dtype=torch.float64)
    a_hi = torch.tensor([8.0, 4.0, 8.0], dtype=torch.float64)
    assert bool(((axes >= a_lo) & (axes <= a_hi)).all())


@pytest.mark.parametrize("mode", ["compact", "spread"])
def test_starts_are_spaced_boxed_clear_and_padded(mode: str, request: pytest.FixtureRequest) -> None:
    td: TensorDict = request.getfixturevalue(mode)
    n_agents = td[keys.SCENARIO_N_AGENTS]
    assert bool(((n_agents >= 6) & (n_agents <= 14)).all())
    assert len(set(n_agents.tolist())) > 3  # the size really is drawn
    mask = td[keys.AGENT_MASK]
    assert torch.equal(mask, torch.arange(14) < n_agents.unsqueeze(-1))
    center, axes = td[keys.OBSTACLE_CENTER].double(), td[keys.OBSTACLE_AXES].double()
    for s in SEEDS:
        p = real_positions(td, s)
        assert pairwise(p).min() >= 0.7
        assert bool(((p >= [0.0, -4.0, -1.0]) & (p <= [3.0, 4.0, 1.0])).all())
        _, sd, _ = ellipsoid_closest_point(torch.as_tensor(p).unsqueeze(1), center[s], axes[s])
        assert sd.min() >= 0.3 - 1e-5  # float32 storage may round by ~1e-7
        padded = td[keys.AGENT_POS][s, int(n_agents[s]) :].double()
        assert bool((padded[:, 2] <= -999.0).all())
        if len(padded) > 1:
            assert torch.pdist(padded).min() >= 100.0 - 1e-3


def test_dart_spreads_more_than_bridson_compact(compact: TensorDict, spread: TensorDict) -> None:
    assert mean_fourth_neighbour(spread) > 1.3 * mean_fourth_neighbour(compact)
    # The init mode only changes the starts stream's use: geometry and swarm sizes are identical.
    for key in (keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.OBSTACLE_GAP, keys.SCENARIO_N_AGENTS):
        assert torch.equal(compact[key], spread[key])


def test_same_seed_same_bits_and_independent_of_batch() -> None:
    config = ScenarioConfig()
    first = sample_scenarios([7, 3], config)
    again = sample_scenarios([7, 3], config)
    other_batch = sample_scenarios([11, 3, 5], config)
    alone = sample_one(3, config)
    assert alone.batch_size == torch.Size([])
    for key in first.keys(include_nested=True, leaves_only=True):
        assert torch.equal(first[key], again[key]), key
        assert torch.equal(first[key][1], other_batch[key][1]), key
        assert torch.equal(first[key][1], alone[key]), key
    assert not torch.equal(first[keys.OBSTACLE_CENTER][0], first[keys.OBSTACLE_CENTER][1])


def test_noise_generator_is_a_deterministic_per_seed_stream() -> None:
    a = torch.randn(5, generator=noise_generator(4))
    b = torch.randn(5, generator=noise_generator(4))
    c = torch.randn(5, generator=noise_generator(5))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_empty_batch_and_bad_seed() -> None:
    td = sample_scenarios([], ScenarioConfig())
    assert td.batch_size == torch.Size([0]) and td[keys.AGENT_POS].shape == (0, 14, 3)
    with pytest.raises(ValueError, match="non-negative"):
        sample_scenarios([-1], ScenarioConfig())


LOWER_BOX = ((10.0, -4.5, -2.0), (14.0, -3.5, 2.0))  # the default C2 box
BAD_CONFIGS = {
    "negative semi-axes": ({"obstacle_axes_box": ((-1.0, 3.0, 4.0), (8.0, 4.0, 8.0))}, "obstacle_axes_box"),
    "start box low > high": ({"start_box": ((3.0, -4.0, -1.0), (0.0, 4.0, 1.0))}, "start_box"),
    "centre box low > high": (
        {
            "obstacle_center_boxes": (
                ((14.0, 3.5, -2.0), (10.0, 4.5, 2.0)),
                ((10.0, -4.5, -2.0), (14.0, -3.5, 2.0)),
            )
        },
        "obstacle_center_boxes[0]",
    ),
    "gap low > high": ({"gap_range": (1.2, 0.6)}, "gap_range"),
    "negative gap": ({"gap_range": (-0.5, -0.1)}, "gap_range"),
    "gap above the largest possible": ({"gap_range": (5.0, 6.0)}, "gap_range"),
    "gap below the smallest possible": (
        {
            "obstacle_center_boxes": (
                ((10.0, 30.0, -2.0), (14.0, 31.0, 2.0)),
                ((10.0, -4.5, -2.0), (14.0, -3.5, 2.0)),
            )
        },
        "gap_range",
    ),
    "no gap tries": ({"max_gap_tries": 0}, "max_gap_tries"),
    "n_agents low > high": ({"n_agents_range": (10, 6)}, "n_agents_range"),
    "n_agents above padding": ({"n_agents_range": (6, 20)}, "max_agents"),
    "zero spacing": ({"min_spacing": 0.0}, "min_spacing"),
    "spacing cannot pack": ({"min_spacing": 5.0}, "min_spacing"),
    "negative inflation": ({"obstacle_inflation": -0.1}, "obstacle_inflation"),
    "unknown init": ({"init": "grid"}, "init"),
}


@pytest.mark.parametrize("case", list(BAD_CONFIGS), ids=list(BAD_CONFIGS))
def test_validate_names_the_field(case: str) -> None:
    overrides, field = BAD_CONFIGS[case]
    config = dataclasses.replace(ScenarioConfig(), **overrides)
    with pytest.raises(ValueError, match=rf"ScenarioConfig\.{_escape(field)}:") as err:
        config.validate()
    assert ";" in str(err.value)  # problem; fix
    with pytest.raises(ValueError, match=_escape(field)):
        sample_scenarios([0], config)


def test_default_config_is_valid() -> None:
    config = ScenarioConfig()
    assert config.validate() is config
    least, most = config.possible_gap_bounds()
    assert least == 0.0 and 1.2 < most


SAMPLING_FAILURES = {
    "gap never met": ({"gap_range": (4.0, 4.5), "max_gap_tries": 32}, "gap_range", "max_gap_tries"),
    "bridson cannot fit": ({"min_spacing": 2.5, "n_agents_range": (14, 14)}, "min_spacing", "n_agents"),
    "dart cannot fit": (
        {"min_spacing": 2.5, "n_agents_range": (14, 14), "init": "dart", "max_dart_tries": 2000},
        "min_spacing",
        "n_agents",
    ),
    "start box inside an obstacle": (
        {"start_box": ((11.0, 3.9, 0.0), (11.1, 4.0, 0.1)), "n_agents_range": (1, 1), "max_dart_tries": 256},
        "start_box",
        "obstacle_inflation",
    ),
}


@pytest.mark.parametrize("case", list(SAMPLING_FAILURES), ids=list(SAMPLING_FAILURES))
def test_sampling_failures_name_the_field(case: str) -> None:
    overrides, field, also = SAMPLING_FAILURES[case]
    config = dataclasses.replace(ScenarioConfig(), **overrides)
    config.validate()  # passes: only drawing reveals these
    with pytest.raises(ValueError, match=rf"ScenarioConfig\.{field}:") as err:
        sample_scenarios([0], config)
    assert also in str(err.value)


def _escape(field: str) -> str:
    return field.replace("[", r"\[").replace("]", r"\]")


def test_goal_spread_gives_each_drone_its_start_offset_scaled_and_zero_keeps_the_paper():
    """``goal_spread`` writes ``spread · (p_i(0) - centroid)`` for the real drones (0 on padding),
    shrunk by tenths only where its point would come within ``obstacle_inflation + min_spacing`` of an
    obstacle; the default writes nothing (every drone flies to the one migration point)."""
    import dataclasses

    from swarmcast.sim.geometry import ellipsoid_closest_point
    from swarmcast.sim.scenario import ScenarioConfig

    config = dataclasses.replace(ScenarioConfig(), goal_spread=0.5)
    clearance = config.obstacle_inflation + config.min_spacing
    plain = sample_scenarios([3, 4, 5, 6], ScenarioConfig())
    assert keys.AGENT_GOAL_OFFSET not in plain.keys(include_nested=True)
    spread = sample_scenarios([3, 4, 5, 6], config)
    offset, pos, mask = spread[keys.AGENT_GOAL_OFFSET], spread[keys.AGENT_POS], spread[keys.AGENT_MASK]
    assert torch.equal(pos, plain[keys.AGENT_POS])  # the starts do not move

    def clearance_of(points: torch.Tensor, s: int) -> torch.Tensor:
        _, sd, _ = ellipsoid_closest_point(points[:, None].double(), spread[keys.OBSTACLE_CENTER][s].double(),
                                           spread[keys.OBSTACLE_AXES][s].double())
        return sd.amin(-1)

    kept = shrunk = 0
    for s in range(4):
        real = pos[s][mask[s]].double()
        full = 0.5 * (real - real.mean(0))
        got = offset[s][mask[s]].double()
        goal = spread[keys.SCENARIO_GOAL][s].double()
        scale = (got * full).sum(-1) / (full * full).sum(-1).clamp_min(1e-12)
        assert torch.allclose(got, scale[:, None] * full, atol=1e-5)  # along its own offset
        assert torch.allclose(scale * 10, (scale * 10).round(), atol=1e-4) and bool((scale <= 1 + 1e-6).all())
        full_clear = clearance_of(goal + full, s) >= clearance
        assert bool((scale[full_clear] > 1 - 1e-5).all())  # a clear point is never shrunk
        moved = scale > 1e-6
        assert bool((clearance_of(goal + got, s)[moved] >= clearance - 1e-6).all())
        kept, shrunk = kept + int(full_clear.sum()), shrunk + int((~full_clear).sum())
        assert bool((offset[s][~mask[s]] == 0).all())
    assert kept > 0 and shrunk > 0  # both cases occur on these scenarios
    with pytest.raises(ValueError, match="goal_spread"):
        dataclasses.replace(ScenarioConfig(), goal_spread=-1.0).validate()
