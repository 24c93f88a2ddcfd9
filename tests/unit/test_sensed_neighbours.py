"""Collision constraints against sensed drones (``DMPCConfig.collision_neighbours: sensed``, the large
family's extension, docs/dmpc.md §6.1): rows appear for a drone within reach that is not a
communication neighbour, are padded (inactive) otherwise, and the default config builds exactly the
QP it built before the option existed."""

import dataclasses

import pytest
import torch

from swarmcast.dmpc.problem import (
    DMPCConfig,
    DMPCMatrices,
    build_dmpc_qp,
    example_inputs,
    midflight_inputs,
    planned_terms,
)
from swarmcast.sim.neighbours import nearest_neighbours, sensed_neighbours

P = 16
SENSED = DMPCConfig(collision_neighbours="sensed", n_sensed=3, sensing_range=3.0)

# Sums and sums of squares of the default QP's data, recorded from the builder before the option
# existed (commit 320711a): the paper/small presets must build the same QP.
GOLDEN = {
    "example": {"q": (-1574.22188921599, 61110.46050800231), "F": (12.15792471809754, 114.68120551464578),
                "g": (585.4168827145554, 1088.8301279730954), "b": (0.07280772574565775, 0.9344641740210753)},
    "midflight": {"q": (568.982390716088, 104768.08153924643), "F": (-72.38046626184955, 365.8808113487309),
                  "g": (2440.386365561249, 4999.08514628002), "b": (-7.827310317657563, 42.02262112546305)},
}


@pytest.mark.parametrize("name", ["example", "midflight"])
def test_the_default_config_builds_the_same_qp_as_before(name):
    inputs = example_inputs(batch=4) if name == "example" else midflight_inputs(16)
    qp, _ = build_dmpc_qp(inputs, DMPCMatrices.from_config(DMPCConfig()))
    assert tuple(qp.F.shape[1:]) == (130, 54) and DMPCConfig().sensed_slots == 0
    for field, (total, squares) in GOLDEN[name].items():
        t = getattr(qp, field)
        assert float(t.sum()) == pytest.approx(total, rel=1e-12, abs=1e-12), field
        assert float(t.square().sum()) == pytest.approx(squares, rel=1e-12), field


def test_sensed_rows_are_appended_and_padded_when_no_drone_is_sensed():
    inputs = example_inputs(batch=3)
    base, _ = build_dmpc_qp(inputs, DMPCMatrices.from_config(DMPCConfig()))
    mats = DMPCMatrices.from_config(SENSED)
    qp, _ = build_dmpc_qp(inputs, mats)  # no sensed_* inputs: every sensed slot is empty
    n = base.F.shape[1]
    assert qp.F.shape[1] == n + 3 * P == mats.n_soft
    assert torch.equal(qp.F[:, :n], base.F) and torch.equal(qp.g[:, :n], base.g)
    assert torch.equal(qp.F[:, n:], torch.zeros_like(qp.F[:, n:])) and bool((qp.g[:, n:] == 1).all())
    assert bool((qp.slack_linear[:, n:] == SENSED.l_saf).all())
    assert bool((qp.slack_quadratic[:, n:] == 2 * SENSED.q_saf).all())


def test_a_drone_sensed_within_reach_gets_active_safety_rows_at_constant_velocity():
    inputs = example_inputs(batch=2)
    hover = torch.zeros_like(inputs.vel)  # the drone hovers at its position, its plan holds it there
    inputs = dataclasses.replace(inputs, vel=hover, own_plan=inputs.pos[:, None].expand(2, P, 3).clone(),
                                 reference=torch.stack([inputs.pos, hover, hover], 1))
    sensed_pos = (inputs.pos + torch.tensor([0.4, 0.0, 0.0], dtype=torch.float64))[:, None].repeat(1, 2, 1)
    sensed_pos[:, 1] += 50.0  # the second slot holds a far drone but is marked empty
    sensed_vel = torch.zeros_like(sensed_pos)
    sensed_vel[:, 0, 0] = -0.1  # drifting in: 0.38 m away at τ = 1, 0.08 m at τ = 16
    valid = torch.tensor([[True, False], [True, False]])
    cfg = dataclasses.replace(SENSED, n_sensed=2)
    mats = DMPCMatrices.from_config(cfg)
    qp, info = build_dmpc_qp(dataclasses.replace(inputs, sensed_pos=sensed_pos, sensed_vel=sensed_vel,
                                                 sensed_valid=valid), mats)
    rows_F, rows_g = qp.F[:, -2 * P:].unflatten(1, (2, P)), qp.g[:, -2 * P:].unflatten(1, (2, P))
    assert bool((rows_F[:, 1] == 0).all()) and bool((rows_g[:, 1] == 1).all())  # empty slot: inactive
    assert bool((rows_F[:, 0].abs().sum(-1)[:, 1:] > 0).all())  # present on w from τ = 2 on
    # Staying put (w' = 0) meets the row while the drone is far and violates it by r_min - 0.08 m at
    # τ = 16: the row is the E-ball's tangent plane at the constant-velocity prediction.
    violation = -rows_g[:, 0]  # F w' - g at w' = 0
    assert bool((violation[:, 0] < 0).all())
    assert torch.allclose(violation[:, -1], torch.full((2,), cfg.r_min - 0.08, dtype=torch.float64))
    # its slack is priced as safe-agent in planned_terms
    z = torch.zeros(2, 54 + qp.F.shape[1], dtype=torch.float64)
    z[:, -1] = 0.5
    terms = planned_terms(z, info, mats)
    assert torch.allclose(terms[:, 2], torch.full((2,), cfg.l_saf * 0.5 + cfg.q_saf * 0.25, dtype=torch.float64))
    assert bool((terms[:, 3] == 0).all())


def test_sensed_neighbours_are_within_reach_and_never_comm_neighbours():
    gen = torch.Generator().manual_seed(0)
    pos = torch.rand(2, 40, 3, generator=gen) * torch.tensor([4.0, 4.0, 2.0])
    vel = torch.randn(2, 40, 3, generator=gen) * 0.5
    mask = torch.ones(2, 40, dtype=torch.bool)
    mask[1, 30:] = False
    comm = nearest_neighbours(pos, mask, 4, 5.0)
    sensed = sensed_neighbours(pos, vel, mask, comm, 6, reach=1.5, lookahead=3.2)
    assert sensed.shape == (2, 40, 6)
    for s in range(2):
        for i in range(40):
            got = [j for j in sensed[s, i].tolist() if j >= 0]
            if not mask[s, i]:
                assert not got
                continue
            assert not set(got) & set(comm[s, i].tolist()) and i not in got
            assert all(mask[s, j] and float((pos[s, i] - pos[s, j]).norm()) <= 1.5 for j in got)
            in_reach = [j for j in range(40) if j != i and mask[s, j] and j not in comm[s, i].tolist()
                        and float((pos[s, i] - pos[s, j]).norm()) <= 1.5]
            assert len(got) == min(6, len(in_reach))  # every slot used while drones remain in reach


def test_a_sensed_config_needs_slots_and_a_range():
    with pytest.raises(ValueError, match="n_sensed"):
        DMPCConfig(collision_neighbours="sensed", n_sensed=0).validate()
    with pytest.raises(ValueError, match="collision_neighbours"):
        DMPCConfig(collision_neighbours="all").validate()  # type: ignore[arg-type]
