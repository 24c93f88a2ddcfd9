"""Learned predictors inside the env: per-step features from a rolling history window (closed loop).

Learned predictors are trained on per-sample features ``[B]`` (docs/predictors.md §1) built from
stored episodes by :func:`swarmcast.data.features.build_features`. :class:`ClosedLoopPredictor` keeps
the last ``H + 1`` steps of what every drone senses in the same episode layout (a window
``[S, H+1, N, ...]``), builds the features of every (ego ``i``, neighbour slot) pair of the current
step with that same builder, runs the wrapped predictor, and scatters its predictions back to the
env's neighbour slots. What it adds for the closed loop (docs/predictors.md §3):

- ``("prev_pred", ·)`` is ``i``'s own previous final prediction of ``j`` (shifted one step), not the
  ground truth the dataset features use; a pair seen for the first time gets the constant-velocity
  fallback, as in training.
- Messages: what the channel delivered (``("message","received"|"age"|"valid")``, a plan sent
  ``age`` steps ago) is what the sender's encoder would have compressed; it is encoded here on
  the sender's behalf by the predictor's codec (:func:`swarmcast.core.contracts.message_codec`: the
  bits on the radio are the latent ``z``, the receiver never sees the plan), with the sender's sensed
  position at sending time as origin, and given to the predictor as
  ``("message","z"|"origin"|"age"|"valid")``; the decoder re-aligns the plan by its age.
  A :class:`~swarmcast.core.contracts.FusedPredictor` fuses only messages with ``age <= fresh_age``
  and otherwise keeps its sensing prior; a :class:`~swarmcast.core.contracts.MessagePredictor`
  alone uses messages up to ``max_message_age`` old and falls back to constant velocity where there
  is none.
- The wrapped predictor's :meth:`~swarmcast.core.contracts.Predictor.reset` runs at every episode start.
- The ground truth keys (``("target","plan")``, ``("sender","plan")``) are removed before the
  predictor runs, so no predictor can read what it must predict.

Keys::

    reads   ("agents","pos_measured") [S,N,3] m, ("agents","mask") [S,N], ("agents","neighbours") [S,N,K],
            ("message","received") [S,N,K,P,3] m, ("message","age") [S,N,K], ("message","valid") [S,N,K],
            ("scenario","obstacle_center"|"obstacle_axes") [S,M,3] m, ("scenario","goal") [S,3] m,
            ("step_count",) [S,1] (0 = reset: the window restarts)
    writes  ("pred","mean") [S,N,K,P,3] m world, ("pred","std") [S,N,K,P,3] m (zeros on empty slots),
            ("pred","fallback") [S,N,K] bool (a non-finite prediction was replaced by constant velocity),
            ("pred","prev_input") [S,N,K,P,3] m world and ("pred","prev_input_valid") [S,N,K] bool: the
            previous-prediction input fed to the predictor (training replays the same, see
            :mod:`swarmcast.predictors.replay`)

Example:
    >>> from swarmcast.core.registry import role_class
    >>> from swarmcast.predictors.closed_loop_predictor import ClosedLoopPredictor
    >>> ClosedLoopPredictor(role_class("oracle")()).features.history
    20
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import FusedPredictor, Predictor, message_codec
from swarmcast.data.features import FeatureConfig, build_features
from swarmcast.nn.blocks import constant_velocity_offsets
from swarmcast.sim.bezier import shift_plan

PRED_FALLBACK = ("pred", "fallback")  # [S,N,K] bool, closed loop only
PRED_PREV_INPUT = ("pred", "prev_input")  # [S,N,K,P,3] m world: the previous prediction fed for each slot
PRED_PREV_VALID = ("pred", "prev_input_valid")  # [S,N,K] bool: a real previous prediction (else constant velocity)


class ClosedLoopPredictor(Predictor):
    """Wrap a per-sample predictor so the env can run it (see the module docstring).

    Args:
        predictor: a predictor reading per-sample keys (docs/predictors.md §1).
        features: the feature builder's settings (must match training: history, max_swarm, goal).
        fresh_age: messages at most this old are fused by a predictor with a prior (1 = sent at
            the end of the previous step, the freshest a synchronous DMPC can have).
        max_message_age: a message-only predictor ignores older messages (constant velocity then).
    """

    probabilistic = True
    in_keys = [keys.AGENT_POS_MEASURED, keys.AGENT_MASK, keys.AGENT_NEIGHBOURS, keys.MSG_RECEIVED,
               keys.MSG_AGE, keys.MSG_VALID, keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.SCENARIO_GOAL,
               keys.STEP_COUNT]
    out_keys = [keys.PRED_MEAN, keys.PRED_STD, PRED_FALLBACK, PRED_PREV_INPUT, PRED_PREV_VALID]

    def __init__(self, predictor: Predictor, features: FeatureConfig | None = None, fresh_age: int = 1,
                 max_message_age: int = 8) -> None:
        super().__init__()
        if fresh_age < 0 or max_message_age < 0:
            raise ValueError(f"fresh_age and max_message_age must be >= 0, got {fresh_age}, {max_message_age}")
        self.predictor = predictor
        self.features = features or FeatureConfig()
        self.fresh_age = fresh_age
        self.max_message_age = max_message_age
        self._encoder = message_codec(predictor)  # sender side of the messages, if any
        self._has_prior = isinstance(predictor, FusedPredictor)  # falls back on its sensing prior
        self._window: TensorDict | None = None
        self._prev: torch.Tensor | None = None  # [S,N,N,P,3] i's last prediction of j (world)
        self._prev_valid: torch.Tensor | None = None  # [S,N,N] bool, made at the previous step

    # --- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode (the next step restarts the window and the wrapped predictor)."""
        self._window = None

    def _update_window(self, td: TensorDictBase) -> TensorDict:
        pos, nbr = td[keys.AGENT_POS_MEASURED].to(torch.float32), td[keys.AGENT_NEIGHBOURS]
        S, N = pos.shape[:2]
        H, P = self.features.history, self.features.horizon
        reset = self._window is None or self._window.batch_size[0] != S or bool(
            (td[keys.STEP_COUNT] == 0).all())
        if reset:
            self._window = TensorDict({
                keys.AGENT_POS_MEASURED: pos[:, None].expand(S, H + 1, N, 3).clone(),
                keys.AGENT_NEIGHBOURS: nbr[:, None].expand(S, H + 1, *nbr.shape[1:]).clone(),
                keys.AGENT_PLAN: torch.zeros(S, H + 1, N, P, 3, device=pos.device),
            }, batch_size=[S])
            self._prev = torch.zeros(S, N, N, P, 3, device=pos.device)
            self._prev_valid = torch.zeros(S, N, N, dtype=torch.bool, device=pos.device)
            self.predictor.reset()
        else:
            for key, now in ((keys.AGENT_POS_MEASURED, pos), (keys.AGENT_NEIGHBOURS, nbr)):
                old = self._window.get(key)
                self._window.set(key, torch.cat([old[:, 1:], now[:, None]], dim=1))
        window = self._window
        for key in (keys.AGENT_MASK, keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.SCENARIO_GOAL):
            window.set(key, td[key])
        return window

    # --- messages --------------------------------------------------------------------------------
    def _add_messages(self, samples: TensorDict, td: TensorDictBase, rows: tuple[torch.Tensor, ...],
                      window: TensorDict) -> None:
        if self._encoder is None:
            return
        s, i, slot = rows
        H = self.features.history
        age = td[keys.MSG_AGE][s, i, slot]
        plan = td[keys.MSG_RECEIVED][s, i, slot].to(torch.float32)  # U_j^{k-age}, world
        j = td[keys.AGENT_NEIGHBOURS][s, i, slot]
        sent_at = (H - age).clamp(0, H)  # window row of step k - age
        origin = window.get(keys.AGENT_POS_MEASURED)[s, sent_at, j]  # p̂_j when it planned that
        limit = self.fresh_age if self._has_prior else self.max_message_age
        valid = td[keys.MSG_VALID][s, i, slot] & (age <= limit)
        message = TensorDict({keys.SENDER_PLAN: (plan - origin[:, None]) / keys.S_P}, batch_size=samples.batch_size)
        self._encoder.encode(message)
        samples.set(keys.MSG_Z, message.get(keys.MSG_Z))
        samples.set(keys.MSG_ORIGIN, origin)
        samples.set(keys.MSG_AGE, age)
        samples.set(keys.MSG_VALID, valid)

    # --- forward ---------------------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        window = self._update_window(tensordict)
        nbr = tensordict[keys.AGENT_NEIGHBOURS]
        S, N, K = nbr.shape
        P, H = self.features.horizon, self.features.history
        ok = (nbr >= 0) & tensordict[keys.AGENT_MASK][..., None]
        s, i, slot = ok.nonzero(as_tuple=True)
        j = nbr[s, i, slot]
        index = torch.stack([s, torch.full_like(s, H), i, j], dim=-1)
        mean_out = torch.zeros(S, N, K, P, 3, device=nbr.device)
        std_out = torch.zeros_like(mean_out)
        fallback = torch.zeros(S, N, K, dtype=torch.bool, device=nbr.device)
        prev_out = torch.zeros_like(mean_out)
        prev_valid_out = torch.zeros(S, N, K, dtype=torch.bool, device=nbr.device)
        if index.shape[0]:
            samples = build_features(window, index, self.features)
            for key in (keys.TARGET_PLAN, keys.SENDER_PLAN):
                samples.del_(key)
            origin = samples.get(keys.FRAME_ORIGIN)
            cv = origin[:, None] + keys.S_P * constant_velocity_offsets(samples.get(keys.TARGET_POS_HIST), P)
            prev_valid = self._prev_valid[s, i, j]
            prev = shift_plan(self._prev[s, i, j], 1)
            prev_mean = torch.where(prev_valid[:, None, None], prev, cv)
            samples.set(keys.PREV_PRED_MEAN, (prev_mean - origin[:, None]) / keys.S_P)
            samples.set(keys.PREV_PRED_VALID, prev_valid)
            prev_out[s, i, slot] = prev_mean.to(prev_out.dtype)
            prev_valid_out[s, i, slot] = prev_valid
            self._add_messages(samples, tensordict, (s, i, slot), window)
            out = self.predictor(samples)
            mean, std = out.get(keys.PRED_MEAN), out.get(keys.PRED_STD)
            bad = ~torch.isfinite(mean).all(-1).all(-1) | ~torch.isfinite(std).all(-1).all(-1)
            if self._encoder is not None and not self._has_prior:
                bad = bad | ~samples.get(keys.MSG_VALID)  # no usable message: constant velocity
            mean = torch.where(bad[:, None, None], cv, mean)
            std = torch.where(bad[:, None, None], torch.zeros_like(std), std)
            mean_out[s, i, slot] = mean.to(mean_out.dtype)
            std_out[s, i, slot] = std.to(std_out.dtype)
            fallback[s, i, slot] = bad
            self._prev.zero_()
            self._prev_valid.zero_()
            self._prev[s, i, j] = mean.detach().to(self._prev.dtype)
            self._prev_valid[s, i, j] = True
        tensordict.set(keys.PRED_MEAN, mean_out)
        tensordict.set(keys.PRED_STD, std_out)
        tensordict.set(PRED_FALLBACK, fallback)
        tensordict.set(PRED_PREV_INPUT, prev_out)
        tensordict.set(PRED_PREV_VALID, prev_valid_out)
        return tensordict


class PredictionErrorProbe(Predictor):
    """Accumulates the per-horizon-step error of the predictions against the plans the neighbours
    really computed at the same step (run it after the controller, in the same policy).

    reads ``("pred","mean")`` [S,N,K,P,3], ``("agents","plan")`` [S,N,P,3] (this step's, after the
    controller), ``("agents","neighbours")``, ``("agents","mask")``; writes nothing. Results:
    :meth:`summary` → per-scenario sums (``error`` Σ‖·‖, ``squared`` Σ‖·‖² ``[S,P]``, ``count``
    predictions, ``inside`` predictions entering an obstacle ``[S]``).
    """

    in_keys = [keys.PRED_MEAN, keys.AGENT_PLAN, keys.AGENT_NEIGHBOURS, keys.AGENT_MASK, keys.OBSTACLE_CENTER,
               keys.OBSTACLE_AXES]
    out_keys: list = []

    def __init__(self) -> None:
        super().__init__()
        self.reset()

    def reset(self) -> None:
        self.error: torch.Tensor | None = None
        self.squared: torch.Tensor | None = None
        self.count: torch.Tensor | None = None
        self.inside: torch.Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        nbr = tensordict[keys.AGENT_NEIGHBOURS]
        plan = tensordict[keys.AGENT_PLAN].to(torch.float32)
        S = nbr.shape[0]
        ok = (nbr >= 0) & tensordict[keys.AGENT_MASK][..., None]
        truth = plan[torch.arange(S, device=nbr.device)[:, None, None], nbr.clamp_min(0)]  # [S,N,K,P,3]
        dist = (tensordict[keys.PRED_MEAN].to(torch.float32) - truth).norm(dim=-1) * ok[..., None]
        if self.error is None:
            P = dist.shape[-1]
            self.error = torch.zeros(S, P, dtype=torch.float64)
            self.squared = torch.zeros(S, P, dtype=torch.float64)
            self.count = torch.zeros(S, dtype=torch.float64)
            self.inside = torch.zeros(S, dtype=torch.float64)
        # Predicted plans through an obstacle (inside an ellipsoid): counted, the DMPC still runs.
        centre, axes = tensordict[keys.OBSTACLE_CENTER], tensordict[keys.OBSTACLE_AXES]  # [S,M,3]
        pred = tensordict[keys.PRED_MEAN].to(centre.dtype)[..., None, :]  # [S,N,K,P,1,3]
        radius = ((pred - centre[:, None, None, None]) / axes[:, None, None, None]).norm(dim=-1)  # [S,N,K,P,M]
        inside = (radius < 1).any(-1).any(-1) & ok  # [S,N,K] a prediction entering an obstacle
        self.inside += inside.sum((1, 2)).double().cpu()
        self.error += dist.sum((1, 2)).double().cpu()
        self.squared += dist.square().sum((1, 2)).double().cpu()
        self.count += ok.sum((1, 2)).double().cpu()
        for key in (keys.PRED_MEAN, keys.PRED_STD, PRED_PREV_INPUT, PRED_PREV_VALID):
            if key in tensordict.keys(include_nested=True):
                tensordict.del_(key)  # not stored in the rollout: [S,N,K,P,3] per step adds up
        return tensordict

    def summary(self) -> dict[str, torch.Tensor]:
        if self.error is None:
            raise RuntimeError("PredictionErrorProbe saw no step")
        return {"error": self.error, "squared": self.squared, "count": self.count, "inside": self.inside}
