"""Per-sample predictor features (docs/predictors.md §1) built from stored episodes, fully vectorised.

A sample is ``(scenario s, step k, ego i, target j)`` with ``j`` one of ``i``'s comm neighbours at
``k`` (``("agents","neighbours")``), over real drones only: every directed neighbour pair at every
step. :func:`sample_index` enumerates them as ``[B, 4]`` int64 rows; :func:`build_features` turns
any set of rows into the §1 TensorDict ``[B]`` with gathers over the flattened ``[S, T, N]`` axes
(Python loops only over the ``H + 1`` history offsets). The paper-scale dataset has ≈1.8 M samples
of ≈8.7 kB each, so callers that cannot hold them all build per chunk (:func:`iter_sample_chunks`)
or per batch from the index (``swarmcast.data.datamodule``).

Frames (``keys`` "target frame"): world axes, origin ``o = p̂_j(k)`` (sensed), positions
``(p − o) / S_P``, velocities ``/ S_V``.

The previous-prediction input ``("prev_pred", ·)`` is, by default, ``j``'s true previous plan
re-aligned with the one shift rule of the framework (:func:`swarmcast.sim.bezier.shift_plan`, which
holds the last sample, as the closed loop does). When the episodes carry the predictor's *own*
previous predictions (``("replay","prev_mean"|"prev_valid")`` per ego and neighbour slot, written by
:func:`swarmcast.predictors.replay.replay_previous_predictions`), those are used instead: the input the
closed loop feeds at the same episode and step. The sender's message-encoder input ``("sender","plan")`` uses the same
sensed origin (j's DMPC plans from its sensed position too, so that is what j knows of itself),
and ``("message","origin") = o`` is the origin the receiver adds back for a fresh message.

With ``message_ages = A > 0`` (switched on for validation when a predictor calibrates a per-age
message covariance, docs/predictors.md §2.5) each sample also carries the messages j sent ``a = 1 … A``
steps ago: ``("sender","plan_aged")`` ``[B, A, P, 3]`` = ``(U_j^{k−a} − p̂_j(k−a)) / S_P`` (the
sender frame of step ``k−a``), ``("sender","origin_aged")`` ``[B, A, 3]`` m = ``p̂_j(k−a)`` and
``("sender","aged_valid")`` ``[B, A]`` bool (False where ``k − a < 0``; those rows are zero).

Example:
    >>> from swarmcast.data.features import FeatureConfig
    >>> cfg = FeatureConfig()
    >>> cfg.history, cfg.horizon, cfg.graph_nodes
    (20, 16, 5)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.keys import S_P, S_V, NestedKey
from swarmcast.nn.blocks import constant_velocity_offsets
from swarmcast.sim.bezier import shift_plan

#: The predictor's own previous predictions replayed over the episodes (world frame, m), per
#: (scenario, step k, ego i, neighbour slot): what i fed its predictor for that slot's j at k.
REPLAY_PREV_MEAN: NestedKey = ("replay", "prev_mean")  # [S, T, N, K, P, 3]
REPLAY_PREV_VALID: NestedKey = ("replay", "prev_valid")  # [S, T, N, K] bool
#: j's messages of ``a = 1 … A`` steps ago (``FeatureConfig.message_ages = A``), row ``a − 1``.
SENDER_PLAN_AGED: NestedKey = ("sender", "plan_aged")  # [B, A, P, 3] (U_j^{k-a} - p̂_j(k-a)) / S_P
SENDER_ORIGIN_AGED: NestedKey = ("sender", "origin_aged")  # [B, A, 3] m world, p̂_j(k-a)
SENDER_AGED_VALID: NestedKey = ("sender", "aged_valid")  # [B, A] bool, k - a >= 0
#: Episode keys the builder reads (select them to drop the rest of a dataset from memory).
EPISODE_KEYS: tuple[NestedKey, ...] = (
    keys.AGENT_MASK, keys.AGENT_POS_MEASURED, keys.AGENT_PLAN, keys.AGENT_NEIGHBOURS,
    keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.SCENARIO_GOAL,
)


@dataclasses.dataclass
class FeatureConfig:
    """What the feature builder produces.

    Attributes:
        history: H, past steps; buffers hold H + 1 positions ``k−H … k``, the graph H steps.
        horizon: P, plan samples (must match the dataset's plans).
        n_neighbours: graph neighbours of the target (nodes = ``n_neighbours + 1``); must equal the
            dataset's neighbour slots K.
        max_swarm: the other-drone slots of swarm-level predictors (``N − 1`` padded up to this).
        dt: ΔT in seconds (velocities are ``Δp̂ / ΔT``); must match the dataset's ``model.dt``.
        include_goal: write ``("context","goal")``; ``False`` drops the key (strict paper inputs).
        prev_pred_noise: std (m) of the Gaussian noise added to the ground-truth previous plan when a
            generator is given (training augmentation imitating closed-loop prediction errors).
        prev_pred_noise_fraction: share of the valid samples that get that noise.
        seed: seed for the augmentation generator of the data module.
        message_ages: A; ``> 0`` adds j's plans of the ``A`` previous steps (the module docstring's
            ``("sender","plan_aged"|"origin_aged"|"aged_valid")``) for a per-age calibration; 0 = none.
    """

    history: int = 20
    horizon: int = 16
    n_neighbours: int = 4
    max_swarm: int = 13
    dt: float = 0.2
    include_goal: bool = True
    prev_pred_noise: float = 0.25
    prev_pred_noise_fraction: float = 0.5
    seed: int = 0
    message_ages: int = 0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.history < 1:
            raise ValueError(f"features.history must be >= 1 step, got {self.history}")
        if self.horizon < 2:
            raise ValueError(f"features.horizon must be >= 2 (re-alignment extrapolates), got {self.horizon}")
        if self.n_neighbours < 1:
            raise ValueError(f"features.n_neighbours must be >= 1, got {self.n_neighbours}")
        if self.max_swarm < 1:
            raise ValueError(f"features.max_swarm must be >= 1, got {self.max_swarm}")
        if not self.dt > 0:
            raise ValueError(f"features.dt must be > 0 seconds, got {self.dt}")
        if not self.prev_pred_noise >= 0:
            raise ValueError(f"features.prev_pred_noise must be >= 0 metres, got {self.prev_pred_noise}")
        if not 0.0 <= self.prev_pred_noise_fraction <= 1.0:
            raise ValueError("features.prev_pred_noise_fraction must be in [0, 1], got "
                             f"{self.prev_pred_noise_fraction}")
        if self.message_ages < 0:
            raise ValueError(f"features.message_ages must be >= 0 steps, got {self.message_ages}")

    @property
    def graph_nodes(self) -> int:
        """Nodes per graph step: the target plus its ``n_neighbours``."""
        return self.n_neighbours + 1


def check_episodes(episodes: TensorDictBase, config: FeatureConfig) -> None:
    """``ValueError`` naming both values and the fix if ``episodes`` cannot give ``config``'s features."""
    plan = episodes.get(keys.AGENT_PLAN)
    P, K, N = plan.shape[-2], episodes.get(keys.AGENT_NEIGHBOURS).shape[-1], plan.shape[2]
    if P != config.horizon:
        raise ValueError(f"the episodes' plans have horizon P = {P} but features.horizon = {config.horizon}; "
                         "set features.horizon to the dataset's P or simulate with that horizon")
    if K != config.n_neighbours:
        raise ValueError(f"the episodes have K = {K} neighbour slots but features.n_neighbours = "
                         f"{config.n_neighbours}; set features.n_neighbours = {K} or simulate with "
                         f"dmpc.n_neighbours = {config.n_neighbours}")
    if N - 1 > config.max_swarm:
        raise ValueError(f"the episodes have N = {N} drone slots (N − 1 = {N - 1} others) but "
                         f"features.max_swarm = {config.max_swarm}; raise features.max_swarm to {N - 1}")


def sample_index(
    episodes: TensorDictBase,
    steps: slice | None = None,
    scenarios: Sequence[int] | torch.Tensor | None = None,
) -> torch.Tensor:
    """``[B, 4]`` int64 rows ``(s, k, i, j)``: every real ego ``i`` and neighbour ``j`` at every step.

    ``s`` is the row in ``episodes``; ``steps`` restricts ``k`` (a slice of ``range(T)``),
    ``scenarios`` restricts ``s``. Rows are ordered by ``s, k, i`` and then neighbour slot (nearest
    first), so a chunk of consecutive rows touches few scenarios.
    """
    nbr = episodes.get(keys.AGENT_NEIGHBOURS)  # [S,T,N,K]
    S, T = nbr.shape[:2]
    valid = (nbr >= 0) & episodes.get(keys.AGENT_MASK)[:, None, :, None]
    if steps is not None:
        keep = torch.zeros(T, dtype=torch.bool)
        keep[torch.arange(T)[steps]] = True
        valid = valid & keep[None, :, None, None]
    if scenarios is not None:
        keep = torch.zeros(S, dtype=torch.bool)
        keep[torch.as_tensor(scenarios, dtype=torch.int64)] = True
        valid = valid & keep[:, None, None, None]
    s, k, i, slot = valid.nonzero(as_tuple=True)
    return torch.stack([s, k, i, nbr[s, k, i, slot]], dim=-1)


def count_samples(episodes: TensorDictBase) -> int:
    """Number of samples :func:`sample_index` gives (Σ valid directed neighbour pairs)."""
    nbr = episodes.get(keys.AGENT_NEIGHBOURS)
    return int(((nbr >= 0) & episodes.get(keys.AGENT_MASK)[:, None, :, None]).sum())


def _flat(x: torch.Tensor) -> torch.Tensor:
    """``[S, T, N, *F] -> [S·T·N, *F]`` (a view for the stored contiguous tensors)."""
    return x.reshape(-1, *x.shape[3:])


def _take(flat: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """``flat[rows]`` for ``flat [R, *F]`` and any-shaped ``rows``; ``index_select`` is ≈3× faster
    than advanced indexing on CPU for the millions of rows of a swarm history."""
    return torch.index_select(flat, 0, rows.reshape(-1)).view(*rows.shape, *flat.shape[1:])


def graph_node_ids(episodes: TensorDictBase, index: torch.Tensor, config: FeatureConfig) -> torch.Tensor:
    """``[B, H, n_neighbours + 1]`` int64 drone ids of the graph nodes (−1 = empty node).

    Graph step ``g`` is time ``max(k − H + 1 + g, 0)``; node 0 is ``j``, nodes 1.. are ``j``'s
    stored comm neighbours at that time (its nearest by sensed position within comm range).
    """
    nbr = episodes.get(keys.AGENT_NEIGHBOURS)
    T, N = nbr.shape[1:3]
    s, k, j = index[:, 0:1], index[:, 1:2], index[:, 3:4]
    t = (k - config.history + 1 + torch.arange(config.history)).clamp_min(0)  # [B,H]
    ids = _take(_flat(nbr), (s * T + t) * N + j)  # [B,H,K]
    return torch.cat([j[:, :, None].expand(-1, config.history, 1), ids[..., : config.n_neighbours]], dim=-1)


def build_features(
    episodes: TensorDictBase,
    index: torch.Tensor,
    config: FeatureConfig,
    generator: torch.Generator | None = None,
) -> TensorDict:
    """§1 features of the samples ``index [B, 4]`` (rows ``(s, k, i, j)`` into ``episodes``).

    Returns a TensorDict ``[B]`` (float32 unless stated) with ``SAMPLE_INDEX [B,4]``,
    ``FRAME_ORIGIN``/``MSG_ORIGIN [B,3]`` = p̂_j(k), ``TARGET_POS_HIST [B,H+1,3]``,
    ``SWARM_POS_HIST [B,H+1,max_swarm,3]`` + ``SWARM_MASK``, ``GRAPH_POS``/``GRAPH_VEL [B,H,5,3]``,
    ``GRAPH_MASK [B,H,5]``, ``GRAPH_ADJ [B,H,5,5]``, ``OBSTACLE_PARAMS [B,M,6]``, ``CONTEXT_GOAL [B,3]``
    (if ``include_goal``), ``PREV_PRED_MEAN [B,P,3]`` + ``PREV_PRED_VALID [B]``, ``SENDER_PLAN [B,P,3]``
    and ``TARGET_PLAN [B,P,3]`` (world), and with ``message_ages`` the aged messages (module docstring).
    A ``generator`` adds the previous-plan noise augmentation.
    History times before 0 repeat step 0 (left padding, zero velocity).
    """
    check_episodes(episodes, config)
    at = _SampleRows.of(episodes, index.to(torch.int64), config)
    target_hist = at.to_frame(_take(at.pos, (at.base[:, None] + at.hist_t) * at.N + at.j[:, None]))
    swarm, swarm_mask = _swarm_history(episodes, at, config)
    graph = _graph_features(episodes, at, config)
    target_plan = _take(at.plan, at.row(at.j))  # [B,P,3] world
    prev_mean, prev_valid = _previous_prediction(episodes, at, config, target_hist)
    out = TensorDict({
        keys.SAMPLE_INDEX: at.index,
        keys.FRAME_ORIGIN: at.origin,
        keys.TARGET_POS_HIST: target_hist,
        keys.SWARM_POS_HIST: swarm,
        keys.SWARM_MASK: swarm_mask,
        **graph,
        keys.OBSTACLE_PARAMS: _obstacles(episodes, at),
        keys.PREV_PRED_MEAN: prev_mean,
        keys.PREV_PRED_VALID: prev_valid,
        keys.MSG_ORIGIN: at.origin.clone(),
        keys.SENDER_PLAN: at.to_frame(target_plan),
        keys.TARGET_PLAN: target_plan,
    }, batch_size=[at.B])
    if config.message_ages:
        out.update(_aged_messages(at, config.message_ages))
    if config.include_goal:
        out.set(keys.CONTEXT_GOAL, at.to_frame(episodes.get(keys.SCENARIO_GOAL).to(torch.float32)[at.s]))
    if generator is not None and REPLAY_PREV_MEAN not in episodes.keys(include_nested=True):
        add_prev_pred_noise(out, config, generator)
    return out


@dataclasses.dataclass(frozen=True)
class _SampleRows:
    """The samples' indices into the flattened ``[S*T*N, ...]`` episode tensors, and the target frame.

    ``s, k, i, j [B]`` unbind the sample index; ``base = s*T`` is the row offset of ``(s, 0)``;
    ``hist_t [B,H+1]`` the history times (left padding by clamping at 0); ``origin [B,3]`` = p̂_j(k).
    ``pos``/``plan``/``nbr`` are the measured positions, plans and neighbour lists, flattened.
    """

    index: torch.Tensor
    s: torch.Tensor
    k: torch.Tensor
    i: torch.Tensor
    j: torch.Tensor
    base: torch.Tensor
    hist_t: torch.Tensor
    origin: torch.Tensor
    pos: torch.Tensor
    plan: torch.Tensor
    nbr: torch.Tensor
    B: int
    T: int
    N: int

    @classmethod
    def of(cls, episodes: TensorDictBase, index: torch.Tensor, config: FeatureConfig) -> _SampleRows:
        nbr = episodes.get(keys.AGENT_NEIGHBOURS)
        T, N = nbr.shape[1:3]
        pos = _flat(episodes.get(keys.AGENT_POS_MEASURED).to(torch.float32))
        s, k, i, j = index.unbind(-1)
        base = s * T
        hist_t = (k[:, None] - config.history + torch.arange(config.history + 1)).clamp_min(0)
        origin = _take(pos, (base + k) * N + j)
        return cls(index, s, k, i, j, base, hist_t, origin, pos,
                   _flat(episodes.get(keys.AGENT_PLAN).to(torch.float32)), _flat(nbr), index.shape[0], T, N)

    def row(self, agent: torch.Tensor, step: torch.Tensor | None = None) -> torch.Tensor:
        """Flat row of ``agent [B]`` at ``step [B]`` (default: the sample's own step k)."""
        return (self.base + (self.k if step is None else step)) * self.N + agent

    def to_frame(self, p: torch.Tensor) -> torch.Tensor:
        """World ``[B,...,3]`` -> the target frame (origin p̂_j(k), scaled by 1/S_P)."""
        return (p - self.origin.view(self.B, *([1] * (p.dim() - 2)), 3)).mul_(1.0 / S_P)


def _swarm_history(episodes: TensorDictBase, at: _SampleRows, config: FeatureConfig
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """``SWARM_POS_HIST [B,H+1,max_swarm,3]`` and ``SWARM_MASK [B,max_swarm]``: real slots first in id
    order (padded slots may sit anywhere in N), j removed, padded slots zeroed."""
    agent_mask = episodes.get(keys.AGENT_MASK)
    B, N, H = at.B, at.N, config.history
    order = torch.sort((~agent_mask).to(torch.int8), dim=1, stable=True).indices  # [S,N]
    order_b = order[at.s]  # [B,N]
    not_j = order_b != at.j[:, None]
    pick = torch.sort((~not_j).to(torch.int8), dim=1, stable=True).indices[:, : N - 1]
    others = torch.gather(order_b, 1, pick)  # [B,N-1]
    swarm_mask = agent_mask[at.s[:, None], others]
    swarm = at.to_frame(_take(at.pos, (at.base[:, None, None] + at.hist_t[:, :, None]) * N + others[:, None, :]))
    swarm.mul_(swarm_mask[:, None, :, None])  # [B,H+1,N-1,3]; zero the padded slots (stored far away)
    pad = config.max_swarm - (N - 1)
    if pad:
        swarm = torch.cat([swarm, swarm.new_zeros(B, H + 1, pad, 3)], dim=2)
        swarm_mask = torch.cat([swarm_mask, swarm_mask.new_zeros(B, pad)], dim=1)
    return swarm, swarm_mask


def _graph_features(episodes: TensorDictBase, at: _SampleRows, config: FeatureConfig) -> dict:
    """The graph per history step k−H+1 … k: ``GRAPH_POS``/``GRAPH_VEL [B,H,5,3]``, ``GRAPH_MASK [B,H,5]``
    and ``GRAPH_ADJ [B,H,5,5]``, node ids from the stored comm neighbours at that step."""
    node = graph_node_ids(episodes, at.index, config)  # [B,H,5]
    node_ok = node >= 0
    safe = node.clamp_min(0)
    t_now, t_prev = at.hist_t[:, 1:, None], at.hist_t[:, :-1, None]  # [B,H,1]
    row_now = (at.base[:, None, None] + t_now) * at.N + safe
    p_now = _take(at.pos, row_now)
    # Id-tracked velocity: each node's own previous position, whatever slot it held then.
    p_prev = _take(at.pos, (at.base[:, None, None] + t_prev) * at.N + safe)
    graph_vel = (p_now - p_prev).mul_(node_ok[..., None] / (config.dt * S_V))
    graph_pos = at.to_frame(p_now).mul_(node_ok[..., None])
    node_nbrs = _take(at.nbr, row_now)[..., : config.n_neighbours]  # [B,H,5,K] comm neighbours of each node
    link = (node_nbrs[..., None, :, :] == node[..., :, None, None]).any(-1)  # [B,H,a,b]: b's list has a
    Kg = config.graph_nodes
    pair_ok = node_ok[..., :, None] & node_ok[..., None, :] & ~torch.eye(Kg, dtype=torch.bool)
    adj = ((link | link.transpose(-1, -2)) & pair_ok).to(torch.float32)
    return {keys.GRAPH_POS: graph_pos, keys.GRAPH_VEL: graph_vel, keys.GRAPH_MASK: node_ok, keys.GRAPH_ADJ: adj}


def _aged_messages(at: _SampleRows, ages: int) -> dict:
    """j's plans of steps ``k − a``, ``a = 1 … ages``, in the sender frame of their own step (what j
    encoded then), with the origin it planned from; rows before step 0 are zero and invalid."""
    t = at.k[:, None] - torch.arange(1, ages + 1)  # [B,A]
    valid = t >= 0
    rows = (at.base[:, None] + t.clamp_min(0)) * at.N + at.j[:, None]
    origin = _take(at.pos, rows) * valid[..., None]  # [B,A,3]
    plan = (_take(at.plan, rows) - origin[:, :, None]).mul_(valid[..., None, None] / S_P)  # [B,A,P,3]
    return {SENDER_PLAN_AGED: plan, SENDER_ORIGIN_AGED: origin, SENDER_AGED_VALID: valid}


def _obstacles(episodes: TensorDictBase, at: _SampleRows) -> torch.Tensor:
    """``OBSTACLE_PARAMS [B,M,6]`` (centre in the target frame, semi-axes / S_P) in a fixed order: larger
    centre y first (the y > 0 obstacle of the funnel)."""
    centre = episodes.get(keys.OBSTACLE_CENTER).to(torch.float32)
    axes = episodes.get(keys.OBSTACLE_AXES).to(torch.float32)
    o_order = torch.sort(-centre[..., 1], dim=1, stable=True).indices  # [S,M]
    centre = torch.gather(centre, 1, o_order[..., None].expand_as(centre))[at.s]
    axes = torch.gather(axes, 1, o_order[..., None].expand_as(axes))[at.s]
    return torch.cat([at.to_frame(centre), axes / S_P], dim=-1)


def _previous_prediction(episodes: TensorDictBase, at: _SampleRows, config: FeatureConfig,
                         target_hist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``PREV_PRED_MEAN [B,P,3]`` (target frame) and ``PREV_PRED_VALID [B]``: the closed loop's stored
    previous prediction (replay), else j's previous plan shifted to k where j was i's neighbour at k−1,
    else (cold start) the constant-velocity extrapolation the query module falls back to."""
    P = config.horizon
    cv = constant_velocity_offsets(target_hist, P)
    if REPLAY_PREV_MEAN in episodes.keys(include_nested=True):
        # The predictor's own previous prediction, as the closed loop fed it (slot of j among i's neighbours).
        K = episodes.get(keys.AGENT_NEIGHBOURS).shape[-1]
        now = _take(at.nbr, at.row(at.i))  # [B,K]
        match = now == at.j[:, None]
        slot = match.to(torch.int8).argmax(-1)
        rows = at.row(at.i) * K + slot
        replay_mean = episodes.get(REPLAY_PREV_MEAN).to(torch.float32).reshape(-1, P, 3)
        replay_valid = episodes.get(REPLAY_PREV_VALID).reshape(-1)
        prev_valid = match.any(-1) & torch.index_select(replay_valid, 0, rows)
        prev = torch.index_select(replay_mean, 0, rows)
    else:
        # Previous plan U_j^{k-1} shifted to k; i held a prediction of j only if j was its neighbour.
        km1 = (at.k - 1).clamp_min(0)
        prev = shift_plan(_take(at.plan, at.row(at.j, km1)), 1)
        prev_valid = (at.k > 0) & (_take(at.nbr, at.row(at.i, km1)) == at.j[:, None]).any(-1)
    return torch.where(prev_valid[:, None, None], at.to_frame(prev), cv), prev_valid


def add_prev_pred_noise(
    samples: TensorDictBase, config: FeatureConfig, generator: torch.Generator
) -> TensorDictBase:
    """Add N(0, prev_pred_noise²) (m, per element) to ``PREV_PRED_MEAN`` of a random
    ``prev_pred_noise_fraction`` of the valid samples, in place; returns ``samples``.

    Cold-start (invalid) entries are the deterministic constant-velocity fallback, which the closed
    loop computes exactly, so they stay clean.
    """
    if config.prev_pred_noise == 0 or config.prev_pred_noise_fraction == 0:
        return samples
    mean = samples.get(keys.PREV_PRED_MEAN)
    B = mean.shape[0]
    hit = torch.rand(B, generator=generator) < config.prev_pred_noise_fraction
    hit = hit & samples.get(keys.PREV_PRED_VALID)
    noise = torch.randn(mean.shape, generator=generator) * (config.prev_pred_noise / S_P)
    samples.set(keys.PREV_PRED_MEAN, mean + noise * hit[:, None, None])
    return samples


def build_samples(
    episodes: TensorDictBase,
    config: FeatureConfig,
    steps: slice | None = None,
    generator: torch.Generator | None = None,
) -> TensorDict:
    """Features of every sample of ``episodes`` (or of the steps ``steps``): TensorDict ``[B]``.

    Mind the memory (≈8.7 kB per sample with 14 drones): pass ``steps``, a scenario subset
    ``episodes[idx]``, or use :func:`iter_sample_chunks` for large datasets.
    """
    return build_features(episodes, sample_index(episodes, steps), config, generator)


def iter_sample_chunks(
    episodes: TensorDictBase,
    config: FeatureConfig,
    chunk_size: int = 65_536,
    steps: slice | None = None,
    generator: torch.Generator | None = None,
) -> Iterator[TensorDict]:
    """Yield :func:`build_samples`'s result in consecutive chunks of at most ``chunk_size`` samples."""
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    index = sample_index(episodes, steps)
    for start in range(0, index.shape[0], chunk_size):
        yield build_features(episodes, index[start : start + chunk_size], config, generator)


def sample_nbytes(episodes: TensorDictBase, config: FeatureConfig) -> int:
    """Bytes one built sample takes (to decide between pre-building and building per batch)."""
    index = sample_index(episodes)[:1]
    if index.shape[0] == 0:
        return 0
    return int(sum(v.numel() * v.element_size() for v in build_features(episodes, index, config)
                   .values(include_nested=True, leaves_only=True)))
