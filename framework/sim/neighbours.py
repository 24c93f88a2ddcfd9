"""The dynamic communication graph (each drone's up to K nearest neighbours by sensed position) and
the sensed set: the drones within reach that are not among them (:func:`sensed_neighbours`).

Positions are either one estimate per drone, ``pos [S, N, 3]`` (every observer sees the same), or
one view per observer, ``pos [S, N(observer), N, 3]`` (``("agents","pos_observed")``: what observer
``i`` senses of drone ``j``, diagonal = its own self-estimate): then drone ``i`` ranks the others by
its own observations, ``‖pos[s, i, j] - pos[s, i, i]‖``. :func:`observed_positions` gives the
per-observer view of an env step either way.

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
from tensordict import TensorDictBase

from swarmcast.core import keys


def observed_positions(td: TensorDictBase) -> torch.Tensor:
    """``[S, N(observer), N, 3]`` what each drone senses of every drone: ``("agents","pos_observed")``
    if a sensing model wrote it, else ``("agents","pos_measured")`` seen alike by every observer.

    >>> from tensordict import TensorDict
    >>> td = TensorDict({("agents", "pos_measured"): torch.zeros(1, 2, 3)}, batch_size=[1])
    >>> observed_positions(td).shape
    torch.Size([1, 2, 2, 3])
    """
    if keys.AGENT_POS_OBSERVED in td.keys(include_nested=True):
        return td[keys.AGENT_POS_OBSERVED]
    pos = td[keys.AGENT_POS_MEASURED]
    S, N, _ = pos.shape
    return pos[:, None].expand(S, N, N, 3)


def _relative(pos: torch.Tensor) -> torch.Tensor:
    """``[S, N, N, 3]`` float64 ``p_i - p_j`` as observer ``i`` sees it (``pos [S,N,3]`` or ``[S,N,N,3]``)."""
    p64 = pos.to(torch.float64)
    if p64.dim() == 3:
        return p64[:, :, None, :] - p64[:, None, :, :]
    own = torch.diagonal(p64, dim1=1, dim2=2).transpose(1, 2)  # [S,N,3] each observer's self-estimate
    return own[:, :, None, :] - p64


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

    ``pos [S, N, 3]`` sensed positions (or ``[S, N, N, 3]`` per-observer views, module docstring),
    ``mask [S, N]`` real drones. Padded drones get all ``-1``.
    With ``vel [S, N, 3]`` and ``lookahead > 0`` (s) drones are ranked by their closest approach
    within the lookahead under constant velocity, ``min_{t∈[0,T]} ‖Δp + Δv t‖``, so that a fast
    closing drone is a neighbour before it is among the nearest (the range test stays on distance).
    Ties break by the lower id (``torch.topk`` on distance plus a tiny id-proportional term).
    ``exclude [S, N, N]`` bool (optional) marks pairs that are never picked.
    """
    S, N = pos.shape[:2]
    dp = _relative(pos)
    d = dp.norm(dim=-1)
    rank = d
    if vel is not None and lookahead > 0:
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
    ``exclude [S, N, K]`` (its communication neighbours, ``-1`` padded), ``-1`` padded. ``pos`` is
    ``[S, N, 3]`` or per-observer ``[S, N, N, 3]`` (as in :func:`nearest_neighbours`).

    Ranked by the constant-velocity closest approach within ``lookahead`` (s) from the sensed
    ``pos``/``vel [S, N, 3]``, like the ``closest_approach`` rule; the range test is on the current
    distance. The sensed set is for collision avoidance only (no message is exchanged with it).

    >>> pos = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [9.0, 0, 0]]])
    >>> exclude = torch.tensor([[[1], [0], [1], [2]]])
    >>> sensed_neighbours(pos, torch.zeros_like(pos), torch.ones(1, 4, dtype=torch.bool), exclude, 2,
    ...                   reach=3.0, lookahead=3.2).tolist()
    [[[2, -1], [2, -1], [0, -1], [-1, -1]]]
    """
    S, N = pos.shape[:2]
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


def gather_observed(observed: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
    """Observer ``i``'s view of its slots: ``observed [S, N, N, ...]`` at ``ids [S, N, K]`` -> ``[S, N, K, ...]``.

    Slots with id ``-1`` get the observer's view of drone 0; mask them with ``ids >= 0``.

    >>> obs = torch.arange(8.0).reshape(1, 2, 2, 2)
    >>> gather_observed(obs, torch.tensor([[[1], [0]]])).tolist()
    [[[[2.0, 3.0]], [[4.0, 5.0]]]]
    """
    S, N, K = ids.shape
    flat = observed.reshape(S, N, N, -1)
    out = torch.gather(flat, 2, ids.clamp_min(0)[..., None].expand(S, N, K, flat.shape[-1]))
    return out.reshape(S, N, K, *observed.shape[3:])
