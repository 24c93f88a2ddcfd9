"""The dynamic communication graph (each drone's up to K nearest neighbours by sensed position) and
the sensed set: the drones within reach that are not among them (:func:`sensed_neighbours`).

Example:
    >>> import torch
    >>> from swarmcast.sim.neighbours import nearest_neighbours
    >>> pos = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]]])
    >>> nearest_neighbours(pos, torch.ones(1, 3, dtype=torch.bool), k=1).tolist()
    [[[1], [0], [1]]]
"""

from __future__ import annotations

import math

import torch


def nearest_neighbours(
    pos: torch.Tensor,
    mask: torch.Tensor,
    k: int = 4,
    comm_range: float = math.inf,
    vel: torch.Tensor | None = None,
    lookahead: float = 0.0,
    exclude: torch.Tensor | None = None,
) -> torch.Tensor:
    """``[S, N, k]`` int64 ids of each drone's nearest real drones (ascending distance), ``-1`` padded.

    ``pos [S, N, 3]`` sensed positions, ``mask [S, N]`` real drones. Padded drones get all ``-1``.
    With ``vel [S, N, 3]`` and ``lookahead > 0`` (s) drones are ranked by their closest approach
    within the lookahead under constant velocity, ``min_{t∈[0,T]} ‖Δp + Δv t‖``, so that a fast
    closing drone is a neighbour before it is among the nearest (the range test stays on distance).
    Ties break by the lower id (``torch.topk`` on distance plus a tiny id-proportional term).
    ``exclude [S, N, N]`` bool (optional) marks pairs that are never picked.
    """
    S, N, _ = pos.shape
    p64 = pos.to(torch.float64)
    d = torch.cdist(p64, p64)
    rank = d
    if vel is not None and lookahead > 0:
        dp = p64[:, :, None, :] - p64[:, None, :, :]
        dv = vel.to(torch.float64)[:, :, None, :] - vel.to(torch.float64)[:, None, :, :]
        t_star = (-(dp * dv).sum(-1) / (dv * dv).sum(-1).clamp_min(1e-12)).clamp(0.0, lookahead)
        rank = (dp + dv * t_star[..., None]).norm(dim=-1)
    eye = torch.eye(N, dtype=torch.bool, device=pos.device)
    invalid = eye | ~mask[:, None, :] | ~mask[:, :, None] | (d > comm_range)
    if exclude is not None:
        invalid = invalid | exclude
    rank = torch.where(invalid, math.inf, rank + torch.arange(N, device=pos.device) * 1e-12)
    kk = min(k, max(N - 1, 0))
    dist, idx = torch.topk(rank, kk, dim=-1, largest=False)
    idx = torch.where(torch.isfinite(dist), idx, -1)
    if kk < k:
        idx = torch.cat([idx, idx.new_full((S, N, k - kk), -1)], dim=-1)
    return idx


def sensed_neighbours(
    pos: torch.Tensor,
    vel: torch.Tensor,
    mask: torch.Tensor,
    exclude: torch.Tensor,
    k: int,
    reach: float,
    lookahead: float,
) -> torch.Tensor:
    """``[S, N, k]`` int64 ids of the drones each drone senses within ``reach`` (m) that are not in
    ``exclude [S, N, K]`` (its communication neighbours, ``-1`` padded), ``-1`` padded.

    Ranked by the constant-velocity closest approach within ``lookahead`` (s) from the sensed
    ``pos``/``vel [S, N, 3]``, like the ``closest_approach`` rule; the range test is on the current
    distance. The sensed set is for collision avoidance only (no message is exchanged with it).

    >>> pos = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [9.0, 0, 0]]])
    >>> exclude = torch.tensor([[[1], [0], [1], [2]]])
    >>> sensed_neighbours(pos, torch.zeros_like(pos), torch.ones(1, 4, dtype=torch.bool), exclude, 2,
    ...                   reach=3.0, lookahead=3.2).tolist()
    [[[2, -1], [2, -1], [0, -1], [-1, -1]]]
    """
    S, N, _ = pos.shape
    taken = torch.zeros(S, N, N + 1, dtype=torch.bool, device=pos.device)
    taken.scatter_(2, torch.where(exclude >= 0, exclude, N), True)
    return nearest_neighbours(pos, mask, k, reach, vel=vel, lookahead=lookahead,
                              exclude=taken[..., :N])


def gather_agents(values: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
    """Gather per-drone ``values [S, N, ...]`` at neighbour ``ids [S, N, K]`` -> ``[S, N, K, ...]``.

    Slots with id ``-1`` get drone 0's values; mask them with ``ids >= 0``.
    """
    S, N, K = ids.shape
    safe = ids.clamp_min(0)
    flat = values.reshape(S, N, -1)
    out = torch.gather(flat[:, None].expand(S, N, N, flat.shape[-1]), 2,
                       safe[..., None].expand(S, N, K, flat.shape[-1]))
    return out.reshape(S, N, K, *values.shape[2:])
