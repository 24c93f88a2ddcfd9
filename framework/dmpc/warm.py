"""Carry a drone's DMPC solution into its next closed-loop QP as a warm start (docs/dmpc.md §8.2).

The DMPC QP's soft rows are ``[saf (K,P) | coh (K,P) | obs (M…)]`` and each has a slack, so a
neighbour slot's rows and slacks follow the neighbour: when the nearest-K list reorders, gains or loses
drones, the previous rows of that neighbour id are moved to its new slot; a slot whose neighbour is new
(or empty) starts with its soft row inactive, its slack 0 and ``s ≥ 0`` active. The hard (dynamic)
rows and the obstacle rows keep their index. Along the horizon the rows keep their index too
(``time_shift=0``): on recorded closed loops the unshifted guess matched the next active set more
often than the one shifted by one step (59 % against 57 %, small preset), since the plan's sampled
rows move by less than a row's width per step.

Example:
    >>> import torch
    >>> from swarmcast.dmpc.warm import carry_warm_start
    >>> from swarmcast.qp.condensed.warm import WarmStart
    >>> K, P, n, mh = 2, 3, 4, 1
    >>> ms = 2 * K * P
    >>> lam = torch.zeros(1, mh + 2 * ms, dtype=torch.float64); lam[0, mh + 1] = 1.0  # saf row (slot 0, τ=1)
    >>> ws = WarmStart(torch.zeros(1, n + ms, dtype=torch.float64), lam, lam > 0, torch.ones(1, dtype=torch.bool))
    >>> moved = carry_warm_start(ws, torch.tensor([[7, 9]]), torch.tensor([[9, 7]]), n_plan=n, n_hard=mh,
    ...                          horizon=P)
    >>> torch.nonzero(moved.active[0]).flatten().tolist()  # now slot 1 (row 1 + P + 1)
    [5]
"""

from __future__ import annotations

import torch

from swarmcast.qp.condensed.warm import WarmStart

Tensor = torch.Tensor


def soft_row_source(prev_ids: Tensor, ids: Tensor, n_soft: int, horizon: int, time_shift: int = 0
                    ) -> tuple[Tensor, Tensor]:
    """``(source [B, ms], matched [B, ms])``: the previous soft row each new soft row continues.

    ``prev_ids, ids [B, K]`` are the neighbour ids (``-1`` empty) of the previous and the new QP; rows
    of a neighbour not in the previous list are unmatched. ``time_shift`` moves rows along the horizon
    (row ``τ`` continues row ``τ + time_shift``, the last ones repeat).
    """
    B, K = ids.shape
    P = horizon
    same = (ids[:, :, None] == prev_ids[:, None, :]) & (ids[:, :, None] >= 0)  # [B, K new, K prev]
    has = same.any(-1)
    slot = same.to(torch.int8).argmax(-1)  # [B, K]
    tau = (torch.arange(P, device=ids.device) + time_shift).clamp(0, P - 1)
    pair = slot[:, :, None] * P + tau  # [B, K, P] row within a (K, P) block
    blocks = [pair.flatten(1) + b * K * P for b in range(2)]
    n_other = n_soft - 2 * K * P
    other = torch.arange(2 * K * P, n_soft, device=ids.device).expand(B, n_other)
    source = torch.cat([*blocks, other], -1)
    matched = torch.cat([has[:, :, None].expand(B, K, P).flatten(1)] * 2
                        + [torch.ones(B, n_other, dtype=torch.bool, device=ids.device)], -1)
    return source, matched


def carry_warm_start(prev: WarmStart, prev_ids: Tensor, ids: Tensor, n_plan: int, n_hard: int, horizon: int,
                     time_shift: int = 0) -> WarmStart:
    """The warm start ``prev`` (the previous QP's solution of each drone) on the new QP's rows.

    Shapes: ``prev`` of ``B`` drones with ``n_plan`` plan variables and ``n_hard`` hard rows;
    ``prev_ids, ids [B, K]``. Batched gathers only (no loop over drones or neighbours).
    """
    ms = prev.x.shape[-1] - n_plan
    mh = n_hard
    src, matched = soft_row_source(prev_ids.to(prev.x.device), ids.to(prev.x.device), ms, horizon, time_shift)

    def take(v: Tensor, default: float | bool) -> Tensor:
        return torch.where(matched, v.gather(1, src), torch.as_tensor(default, dtype=v.dtype, device=v.device))

    x = torch.cat([prev.x[:, :n_plan], take(prev.x[:, n_plan:], 0.0)], -1)
    lam, act = prev.ineq_dual, prev.active
    soft, bound = slice(mh, mh + ms), slice(mh + ms, mh + 2 * ms)
    ineq = torch.cat([lam[:, :mh], take(lam[:, soft], 0.0), take(lam[:, bound], 0.0)], -1)
    active = torch.cat([act[:, :mh], take(act[:, soft], False), take(act[:, bound], True)], -1)
    return WarmStart(x=x, ineq_dual=ineq, active=active, usable=prev.usable)
