"""``EvolveGCN`` predictor ("EG", the paper's core prior; docs/predictors.md §2.3): sensing-only, probabilistic.

Four parts: (i) query LSTM over i's previous prediction of j (constant-velocity extrapolation of
j's sensed history when there is none), (ii) EvolveGCN-O interaction module on j's dynamic comm
graph over the last H steps, (iii) FC obstacle (+ goal) encoder, (iv) LSTM decoder with parallel
mean and std heads. Everything runs in the target frame (origin p̂_j(k), /S_P) and is mapped back
to the world frame at the end::

    reads   ("frame","origin") [*B,3] m world, ("target","pos_hist") [*B,H+1,3] target frame,
            ("prev_pred","mean") [*B,P,3] target frame, ("prev_pred","valid") [*B] bool,
            ("graph","pos"|"vel") [*B,H,5,3] (/S_P, /S_V), ("graph","mask") [*B,H,5] bool,
            ("graph","adj") [*B,H,5,5], ("obstacles","params") [*B,2,6] (/S_P),
            ("context","goal") [*B,3] (/S_P; only with use_goal=True)
    writes  ("eg","mean") [*B,P,3] m world, ("eg","std") [*B,P,3] m,
            ("pred","mean"), ("pred","std") (copies of the EG pair)

Parameters at the defaults: 533,078 (use_goal=True, docs/predictors.md §8 item 6); 532,694 with use_goal=False
(the §2.3 count); 516,310 with readout="last" and use_goal=False.

Example:
    >>> from swarmcast_plugins.predictors.evolvegcn import EvolveGCN
    >>> sum(p.numel() for p in EvolveGCN(use_goal=False).parameters())
    532694
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.core.keys import NestedKey
from swarmcast.nn.blocks import SeqDecoder, constant_velocity_offsets, flat, unflat
from swarmcast.nn.egcn import EGCNOInteraction, Readout
from swarmcast.nn.losses import gaussian_nll, l2

# EG's own outputs (world frame, m): they survive inside a fusion, whose ("pred", ...) is the posterior.
EG_MEAN: NestedKey = ("eg", "mean")  # [*B, P, 3] m, prior mean
EG_STD: NestedKey = ("eg", "std")  # [*B, P, 3] m, prior std (the std head)

_BASE_IN_KEYS: tuple[NestedKey, ...] = (
    keys.FRAME_ORIGIN,
    keys.TARGET_POS_HIST,
    keys.PREV_PRED_MEAN,
    keys.PREV_PRED_VALID,
    keys.GRAPH_POS,
    keys.GRAPH_VEL,
    keys.GRAPH_MASK,
    keys.GRAPH_ADJ,
    keys.OBSTACLE_PARAMS,
)


class EvolveGCN(Predictor):
    """EG predictor: query LSTM + EGCN-O interaction + obstacle FC → LSTM decoder (mean, std).

    Args:
        hidden: width of every layer (128, paper).
        history: H graph steps expected in ``("graph",·)`` (20).
        horizon: P output steps (16).
        n_nodes: graph slots per step (5 = j + 4 neighbours).
        node_features: per-node input width (3 position + 3 velocity).
        n_obstacles: M obstacles in ``("obstacles","params")`` (2).
        obstacle_features: numbers per obstacle (3 centre + 3 semi-axes).
        use_goal: also feed ``("context","goal")`` to the obstacle/context encoder (§8 item 6);
            False is the strict paper reproduction (and the 532,694-parameter count).
        readout: ``"last_mean"`` (default, §8 item 1) or ``"last"`` (ablation).
        std_floor: minimum predicted std, metres (§2.3: ``1e-3/s_p`` in scaled units).
        query_noise_std: metres of Gaussian noise added to valid query inputs in training mode,
            to imitate closed-loop previous predictions (§2.3: ≈0.2–0.3 m); 0 disables it.
        query_noise_prob: fraction of samples that get that noise (0.5).

    Loss terms: ``l2`` of the mean and ``nll`` (weight 1), the Gaussian NLL of the std head with the
    mean detached, so the mean is trained by L2 alone and the std is calibrated for the fusion.
    """

    probabilistic = True
    loss_weights = {"nll": 1.0}
    in_keys = (*_BASE_IN_KEYS, keys.CONTEXT_GOAL)
    out_keys = (keys.PRED_MEAN, keys.PRED_STD, EG_MEAN, EG_STD)

    def __init__(
        self,
        hidden: int = 128,
        history: int = 20,
        horizon: int = 16,
        n_nodes: int = 5,
        node_features: int = 6,
        n_obstacles: int = 2,
        obstacle_features: int = 6,
        use_goal: bool = True,
        readout: Readout = "last_mean",
        std_floor: float = 1e-3,
        query_noise_std: float = 0.0,
        query_noise_prob: float = 0.5,
    ) -> None:
        super().__init__()
        self.hidden, self.history, self.horizon, self.n_nodes = hidden, history, horizon, n_nodes
        self.use_goal = use_goal
        self.query_noise_std, self.query_noise_prob = query_noise_std, query_noise_prob
        self.in_keys = [*_BASE_IN_KEYS, keys.CONTEXT_GOAL] if use_goal else list(_BASE_IN_KEYS)
        # (i) query
        self.query_lstm = nn.LSTM(3, hidden, batch_first=True)
        self.query_fc = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU())
        # (ii) interaction
        self.interaction = EGCNOInteraction(node_features, hidden, hidden, readout=readout)
        # (iii) obstacles (+ goal)
        ctx_dim = n_obstacles * obstacle_features + (3 if use_goal else 0)
        self.obstacle_fc = nn.Sequential(nn.Linear(ctx_dim, hidden), nn.ReLU())
        # (iv) decoder; the floor is given in metres and applied in the scaled frame
        self.decoder = SeqDecoder(
            3 * hidden, hidden, horizon, 3, gaussian=True, std_floor=std_floor / keys.S_P
        )

    def _query_input(self, prev: torch.Tensor, valid: torch.Tensor, hist: torch.Tensor) -> torch.Tensor:
        if self.training and self.query_noise_std > 0:
            noisy = torch.rand(prev.shape[0], device=prev.device) < self.query_noise_prob
            noise = torch.randn_like(prev) * (self.query_noise_std / keys.S_P)
            prev = prev + noise * noisy[:, None, None].to(prev.dtype)
        cold = constant_velocity_offsets(hist, self.horizon)
        return torch.where(valid[:, None, None], prev, cold)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        origin = tensordict.get(keys.FRAME_ORIGIN)
        batch_shape = origin.shape[:-1]
        n = batch_shape.numel()
        hist = flat(tensordict, keys.TARGET_POS_HIST, batch_shape)
        prev = flat(tensordict, keys.PREV_PRED_MEAN, batch_shape)
        valid = flat(tensordict, keys.PREV_PRED_VALID, batch_shape).bool()

        _, (h_q, _) = self.query_lstm(self._query_input(prev, valid, hist))
        y = self.query_fc(h_q[-1])

        x = torch.cat(
            [flat(tensordict, keys.GRAPH_POS, batch_shape), flat(tensordict, keys.GRAPH_VEL, batch_shape)],
            dim=-1,
        )
        if tuple(x.shape[1:3]) != (self.history, self.n_nodes):
            raise ValueError(
                f"graph inputs must be [*B, {self.history}, {self.n_nodes}, 3], "
                f"got {tuple(x.shape[1:3])} (steps, nodes)"
            )
        g = self.interaction(
            x,
            flat(tensordict, keys.GRAPH_MASK, batch_shape).bool(),
            flat(tensordict, keys.GRAPH_ADJ, batch_shape),
        )

        ctx = [flat(tensordict, keys.OBSTACLE_PARAMS, batch_shape).reshape(n, -1)]
        if self.use_goal:
            ctx.append(flat(tensordict, keys.CONTEXT_GOAL, batch_shape))
        o = self.obstacle_fc(torch.cat(ctx, dim=-1))

        offset, sigma = self.decoder(torch.cat([y, g, o], dim=-1))
        assert sigma is not None  # gaussian decoder
        mean = origin[..., None, :] + keys.S_P * unflat(offset, batch_shape)
        std = keys.S_P * unflat(sigma, batch_shape)
        tensordict.set(EG_MEAN, mean)
        tensordict.set(EG_STD, std)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, std)
        return tensordict

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        target = batch.get(keys.TARGET_PLAN)
        mean, std = outputs.get(EG_MEAN), outputs.get(EG_STD)
        return {"l2": l2(mean, target), "nll": gaussian_nll(mean, std, target)}
