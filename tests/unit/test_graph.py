"""Neighbour selection on the communication graph."""

import torch

from swarmcast.sim.neighbours import gather_agents, nearest_neighbours


def test_nearest_ignores_padded_drones_and_sorts_by_distance():
    pos = torch.tensor([[[0.0, 0, 0], [2.0, 0, 0], [1.0, 0, 0], [0.5, 0, 0]]])
    mask = torch.tensor([[True, True, True, False]])
    ids = nearest_neighbours(pos, mask, k=3)
    assert ids[0, 0].tolist() == [2, 1, -1]
    assert ids[0, 3].tolist() == [-1, -1, -1]


def test_comm_range_limits_neighbours():
    pos = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0]]])
    ids = nearest_neighbours(pos, torch.ones(1, 3, dtype=torch.bool), k=2, comm_range=2.0)
    assert ids[0, 0].tolist() == [1, -1]


def test_closest_approach_picks_a_fast_closing_drone_before_a_near_static_one():
    # drone 1 is near and static; drone 2 is farther but heading straight at drone 0
    pos = torch.tensor([[[0.0, 0, 0], [0.8, 0, 0], [0.0, 1.5, 0]]])
    vel = torch.tensor([[[0.0, 0, 0], [0.0, 0, 0], [0.0, -1.5, 0]]])
    mask = torch.ones(1, 3, dtype=torch.bool)
    assert nearest_neighbours(pos, mask, k=1)[0, 0].tolist() == [1]
    assert nearest_neighbours(pos, mask, k=1, vel=vel, lookahead=1.6)[0, 0].tolist() == [2]
    # a drone moving away is ranked by its current distance
    vel_away = torch.tensor([[[0.0, 0, 0], [0.0, 0, 0], [0.0, 1.5, 0]]])
    assert nearest_neighbours(pos, mask, k=1, vel=vel_away, lookahead=1.6)[0, 0].tolist() == [1]


def test_gather_agents():
    values = torch.arange(6.0).reshape(1, 3, 2)
    ids = torch.tensor([[[1, -1], [0, 2], [2, 1]]])
    out = gather_agents(values, ids)
    assert out[0, 1].tolist() == [[0.0, 1.0], [4.0, 5.0]]
