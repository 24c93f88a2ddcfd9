"""Learned predictors inside the env: per-step features from a rolling history window (closed loop).

Learned predictors are trained on per-sample features ``[B]`` (docs/predictors.md §1) built from
stored episodes by :func:`swarmcast.data.features.build_features`. :class:`ClosedLoopPredictor` keeps
the last ``H + 1`` steps of what every drone senses of every drone, per observer, in the episode
layout with the observer folded into the batch (a window ``[S·N, H+1, N, ...]``, row ``s·N + i`` =
observer ``i`` of scenario ``s``), builds the features of every (ego ``i``, neighbour slot) pair of
the current step with that same builder from ``i``'s own view, runs the wrapped predictor, and
scatters its predictions back to the env's neighbour slots. What it adds for the closed loop
(docs/predictors.md §3):

- ``("prev_pred", ·)`` is ``i``'s own previous final prediction of ``j`` (shifted one step), not the
  ground truth the dataset features use; a pair seen for the first time gets the constant-velocity
  fallback, as in training.
- Messages, sender side: every step each real drone's broadcast of the end of the previous step
  (``("agents","prev_plan")`` at step ``k`` is ``U^{k-1}``, which the channel delivers with age 1)
  is encoded ONCE by the predictor's codec (:func:`swarmcast.core.contracts.message_codec`: the bits
  on the radio are the latent ``z``), relative to the sender's own self-estimate at sending
  (``("agents","pos_measured")`` of step ``k-1``), quantized to ``bits`` bits per number
  (:func:`swarmcast.sim.quantize.quantize` over ``[-z_limit, z_limit]``; ``None`` = float32) and
  kept in a ring of the last ``max(16, max_message_age)`` sending steps. A stale message is thus one
  fixed ``z``, the same for every receiver and at every age.
- Messages, receiver side: slot ``(i, j)`` whose channel message (``("message","age"|"valid")``) has
  age ``a`` gets the ``z`` ``j`` sent at step ``k-a``, with ``i``'s observation of ``j`` at that step
  as origin (``("agents","pos_observed")[s, i, j]``; without that key every observer uses
  ``pos_measured``), as ``("message","z"|"origin"|"age"|"valid")``; the decoder re-aligns the plan
  by its age. An age beyond the ring is no usable message. Which ages are usable:
  a :class:`~swarmcast.core.contracts.FusedPredictor` gets ``age <= fresh_age`` (the hard cutoff)
  unless it declares ``age_aware = True`` (it weighs a stale message by its age), then
  ``age <= max_message_age``, as a :class:`~swarmcast.core.contracts.MessagePredictor` alone
  (constant velocity where there is none).
- ``message_policy="hold"`` (the no-learning control row of a message predictor): the learned model
  is bypassed; the latest message on each link is decoded by the codec, re-aligned by its age, at
  any age the ring holds; constant velocity only where there is no message.
- The wrapped predictor's :meth:`~swarmcast.core.contracts.Predictor.reset` runs at every episode start.
- The ground truth keys (``("target","plan")``, ``("sender","plan")``) are removed before the
  predictor runs, so no predictor can read what it must predict.

Keys::

    reads   ("agents","pos_measured") [S,N,3] m, optional ("agents","pos_observed") [S,N(observer),N,3] m,
            ("agents","mask") [S,N], ("agents","neighbours") [S,N,K], ("agents","prev_plan") [S,N,P,3] m
            (with a codec), ("message","age") [S,N,K], ("message","valid") [S,N,K],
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
    >>> wrapped = ClosedLoopPredictor(role_class("oracle")())
    >>> wrapped.features.history, wrapped.message_numbers, wrapped.message_policy
    (20, None, 'predictor')
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import FusedPredictor, MessagePredictor, Predictor, message_codec
from swarmcast.data.features import FeatureConfig, build_features
from swarmcast.nn.blocks import constant_velocity_offsets
from swarmcast.sim.bezier import shift_plan
from swarmcast.sim.quantize import check_bits, quantize

PRED_FALLBACK = ("pred", "fallback")  # [S,N,K] bool, closed loop only
PRED_PREV_INPUT = ("pred", "prev_input")  # [S,N,K,P,3] m world: the previous prediction fed for each slot
PRED_PREV_VALID = ("pred", "prev_input_valid")  # [S,N,K] bool: a real previous prediction (else constant velocity)
#: What a message predictor's closed loop decodes: ``"predictor"`` runs the learned model (fusion
#: and all); ``"hold"`` decodes the latest message with the codec alone (the control row).
MessagePolicy = Literal["predictor", "hold"]
#: How the sender side makes ``z``: ``"once"`` per broadcast (default, a real radio); ``"per_step"``
#: re-encodes the received plan for every receiver at every step, a fresh sample each time, with the
#: sender's own estimate as the decoder's origin (the earlier behaviour, a deviation).
MessageEncoding = Literal["once", "per_step"]
#: Sending steps of ``z`` the receiver can still look up (the ring holds ``max(SENT_STEPS,
#: max_message_age)``); an older message is no usable message.
SENT_STEPS = 16


class SentMessages:
    """The last ``depth`` broadcasts of every drone as the radio carried them (the sender side).

    Per sending step (a ring; age ``a`` sits at ``(head - a + 1) % depth``): ``z [S, depth, N, L]``
    (encoded once, quantized), ``origin [S, depth, N(observer), N(sender), 3]`` m (what each observer
    sensed of the sender then: the decoder's origin) and ``sent [S, depth, N]`` bool (a real drone's
    entry). :meth:`push` runs once per step, with that step's sensing; the broadcast it encodes is
    the previous step's, relative to the sender's self-estimate of the previous step.

    Example:
        >>> import torch
        >>> from swarmcast_plugins.predictors.vae import VAE
        >>> ring = SentMessages(VAE(latent_dim=6).eval(), depth=4)
        >>> pos, mask = torch.zeros(1, 2, 3), torch.ones(1, 2, dtype=torch.bool)
        >>> ring.restart(pos, pos[:, None].expand(1, 2, 2, 3))
        >>> ring.push(torch.zeros(1, 2, 16, 3), mask, pos, pos[:, None].expand(1, 2, 2, 3))
        >>> z, origin, found = ring.lookup(*torch.tensor([[0, 0, 1, 1], [0, 1, 0, 2]]).T)
        >>> z.shape, found.tolist()
        (torch.Size([2, 6]), [True, False])
    """

    def __init__(self, codec: MessagePredictor, depth: int = SENT_STEPS, bits: int | None = None,
                 z_limit: float = 4.0) -> None:
        self.codec, self.depth, self.bits, self.z_limit = codec, int(depth), bits, float(z_limit)
        self.head = -1
        self._pending: tuple[torch.Tensor, torch.Tensor] | None = None

    def restart(self, own: torch.Tensor, seen: torch.Tensor) -> None:
        """A new episode: nothing sent yet; ``own [S,N,3]``, ``seen [S,N,N,3]`` are step 0's sensing (the
        initial hover plan, sent before step 0, counts as sent from there)."""
        S, N = own.shape[:2]
        L, device = int(self.codec.latent_dim), own.device
        self.z = torch.zeros(S, self.depth, N, L, device=device)
        self.origin = torch.zeros(S, self.depth, N, N, 3, device=device)
        self.sent = torch.zeros(S, self.depth, N, dtype=torch.bool, device=device)
        self.head = -1
        self._pending = (own, seen)

    def push(self, plan: torch.Tensor, mask: torch.Tensor, own: torch.Tensor, seen: torch.Tensor) -> None:
        """Send ``plan [S,N,P,3]`` (m world, the broadcast the channel delivers next with age 1) of the real
        drones ``mask [S,N]``; ``own``/``seen`` are this step's sensing (the origin of the next push)."""
        sent_own, sent_seen = self._pending
        self.head = (self.head + 1) % self.depth
        s, n = mask.nonzero(as_tuple=True)
        self.z[:, self.head] = 0.0
        if s.numel():
            offsets = (plan[s, n].to(torch.float32) - sent_own[s, n][:, None]) / keys.S_P
            message = TensorDict({keys.SENDER_PLAN: offsets}, batch_size=[s.numel()])
            self.codec.encode(message)
            z = quantize(message.get(keys.MSG_Z).detach().to(torch.float32), self.bits, self.z_limit)
            self.z[s, self.head, n] = z
        self.origin[:, self.head] = sent_seen
        self.sent[:, self.head] = mask
        self._pending = (own, seen)

    def lookup(self, s: torch.Tensor, i: torch.Tensor, j: torch.Tensor, age: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """For receivers ``i [B]`` of senders ``j [B]`` in scenarios ``s [B]``, messages of ``age [B]``:
        ``z [B,L]``, ``origin [B,3]`` m (i's observation of j at sending) and ``found [B]`` bool (the
        ring holds it: ``1 <= age <= depth`` and sent by a real drone)."""
        back = (age - 1).clamp(0, self.depth - 1)
        at = (self.head - back) % self.depth
        found = (age >= 1) & (age <= self.depth) & self.sent[s, at, j]
        return self.z[s, at, j], self.origin[s, at, i, j], found


def _observed(td: TensorDictBase, pos: torch.Tensor) -> torch.Tensor:
    """``[S, N(observer), N, 3]`` m: what each drone senses of every drone (``pos_measured`` for all
    observers when the sensing wrote no ``("agents","pos_observed")``)."""
    seen = td.get(keys.AGENT_POS_OBSERVED, None)
    if seen is None:
        S, N = pos.shape[:2]
        return pos[:, None].expand(S, N, N, 3)
    return seen.to(torch.float32)


class ClosedLoopPredictor(Predictor):
    """Wrap a per-sample predictor so the env can run it (see the module docstring).

    Args:
        predictor: a predictor reading per-sample keys (docs/predictors.md §1).
        features: the feature builder's settings (must match training: history, max_swarm, goal).
        fresh_age: messages at most this old are fused by a predictor with a prior (1 = sent at
            the end of the previous step, the freshest a synchronous DMPC can have), unless it is
            ``age_aware`` (then ``max_message_age``).
        max_message_age: a message-only (or age-aware fused) predictor ignores older messages.
        bits: bits per latent number on the radio (``None`` = float32, no rounding); acts on a
            codec's ``z`` only (a predictor without a codec sends nothing).
        z_limit: the quantizer's range ``[-z_limit, z_limit]`` per latent number.
        message_policy: ``"predictor"`` (the learned model) or ``"hold"`` (decode the latest message
            with the codec alone, re-aligned by its age; constant velocity without one).
        message_encoding: ``"once"`` (one fixed ``z`` per broadcast) or ``"per_step"`` (deviation:
            the received plan re-encoded every step for every receiver, see :data:`MessageEncoding`).
    """

    probabilistic = True
    in_keys = [keys.AGENT_POS_MEASURED, keys.AGENT_MASK, keys.AGENT_NEIGHBOURS, keys.AGENT_PREV_PLAN,
               keys.MSG_AGE, keys.MSG_VALID, keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.SCENARIO_GOAL,
               keys.STEP_COUNT]
    out_keys = [keys.PRED_MEAN, keys.PRED_STD, PRED_FALLBACK, PRED_PREV_INPUT, PRED_PREV_VALID]

    def __init__(self, predictor: Predictor, features: FeatureConfig | None = None, fresh_age: int = 1,
                 max_message_age: int = 8, bits: int | None = None, z_limit: float = 4.0,
                 message_policy: MessagePolicy = "predictor", message_encoding: MessageEncoding = "once") -> None:
        super().__init__()
        if fresh_age < 0 or max_message_age < 0:
            raise ValueError(f"fresh_age and max_message_age must be >= 0, got {fresh_age}, {max_message_age}")
        check_bits(bits, "bits")
        if not z_limit > 0:
            raise ValueError(f"z_limit must be > 0 (the quantizer's range per latent number), got {z_limit}")
        if message_policy not in ("predictor", "hold"):
            raise ValueError(f"message_policy must be 'predictor' or 'hold', got {message_policy!r}")
        if message_encoding not in ("once", "per_step"):
            raise ValueError(f"message_encoding must be 'once' or 'per_step', got {message_encoding!r}")
        codec = message_codec(predictor)  # sender side of the messages, if any
        if message_policy == "hold" and codec is None:
            raise ValueError(f"message_policy='hold' decodes the messages, but {type(predictor).__name__} has no "
                             "message codec (a MessagePredictor, or a FusedPredictor's observation)")
        self.predictor = predictor
        self.features = features or FeatureConfig()
        self.fresh_age, self.max_message_age = fresh_age, max_message_age
        self.bits, self.z_limit, self.message_policy = bits, float(z_limit), message_policy
        self.message_encoding = message_encoding
        self._codec = codec
        self._has_prior = isinstance(predictor, FusedPredictor)  # falls back on its sensing prior
        self._sent = None if codec is None else SentMessages(codec, max(SENT_STEPS, max_message_age), bits, z_limit)
        self._window: TensorDict | None = None
        self._shape: tuple[int, int] | None = None
        self._prev: torch.Tensor | None = None  # [S,N,N,P,3] i's last prediction of j (world)
        self._prev_valid: torch.Tensor | None = None  # [S,N,N] bool, made at the previous step

    @property
    def message_numbers(self) -> int | None:
        """Numbers per message on the radio: the codec's ``latent_dim`` (``None`` without a codec)."""
        return None if self._codec is None else int(self._codec.latent_dim)

    def message_age_limit(self) -> int:
        """The oldest usable message age under this policy and predictor (see the module docstring)."""
        if self.message_policy == "hold":
            return self._sent.depth
        if self._has_prior and not getattr(self.predictor, "age_aware", False):
            return self.fresh_age
        return self.max_message_age

    # --- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode (the next step restarts the window and the wrapped predictor)."""
        self._window = None

    def _update_window(self, td: TensorDictBase) -> TensorDict:
        pos, nbr = td[keys.AGENT_POS_MEASURED].to(torch.float32), td[keys.AGENT_NEIGHBOURS]
        seen = _observed(td, pos)
        S, N, K = nbr.shape
        H, P = self.features.history, self.features.horizon
        rows_pos = seen.reshape(S * N, N, 3)  # row s·N + i: what observer i senses
        rows_nbr = nbr[:, None].expand(S, N, N, K).reshape(S * N, N, K)
        reset = self._window is None or self._shape != (S, N) or bool((td[keys.STEP_COUNT] == 0).all())
        if reset:
            self._shape = (S, N)
            self._window = TensorDict({
                keys.AGENT_POS_MEASURED: rows_pos[:, None].expand(S * N, H + 1, N, 3).clone(),
                keys.AGENT_NEIGHBOURS: rows_nbr[:, None].expand(S * N, H + 1, N, K).clone(),
                # never read (the ground truth keys are dropped): zeros without memory
                keys.AGENT_PLAN: torch.zeros((), device=pos.device).expand(S * N, H + 1, N, P, 3),
            }, batch_size=[S * N])
            self._prev = torch.zeros(S, N, N, P, 3, device=pos.device)
            self._prev_valid = torch.zeros(S, N, N, dtype=torch.bool, device=pos.device)
            self.predictor.reset()
            if self._sent is not None:
                self._sent.restart(pos, seen)
        else:
            for key, now in ((keys.AGENT_POS_MEASURED, rows_pos), (keys.AGENT_NEIGHBOURS, rows_nbr)):
                old = self._window.get(key)
                self._window.set(key, torch.cat([old[:, 1:], now[:, None]], dim=1))
        if self._sent is not None:
            if keys.AGENT_PREV_PLAN not in td.keys(include_nested=True):
                raise KeyError("ClosedLoopPredictor: a message predictor needs ('agents','prev_plan'), each drone's "
                               "broadcast, to encode the messages on the sender side")
            self._sent.push(td[keys.AGENT_PREV_PLAN], td[keys.AGENT_MASK], pos, seen)
        window = self._window
        for key in (keys.AGENT_MASK, keys.OBSTACLE_CENTER, keys.OBSTACLE_AXES, keys.SCENARIO_GOAL):
            window.set(key, td[key].repeat_interleave(N, dim=0))
        return window

    # --- messages --------------------------------------------------------------------------------
    def _add_messages(self, samples: TensorDict, td: TensorDictBase, rows: tuple[torch.Tensor, ...]) -> None:
        """``("message","z"|"origin"|"age"|"valid")`` of the samples (the ``z`` each sender sent)."""
        s, i, slot, j = rows
        age = td[keys.MSG_AGE][s, i, slot]
        if self.message_encoding == "per_step":
            z, origin, found = self._encode_received(td, rows, age)
        else:
            z, origin, found = self._sent.lookup(s, i, j, age)
        valid = td[keys.MSG_VALID][s, i, slot] & found & (age <= self.message_age_limit())
        samples.set(keys.MSG_Z, z)
        samples.set(keys.MSG_ORIGIN, origin)
        samples.set(keys.MSG_AGE, age)
        samples.set(keys.MSG_VALID, valid)

    def _encode_received(self, td: TensorDictBase, rows: tuple[torch.Tensor, ...], age: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``message_encoding="per_step"``: the delivered plan encoded now for this receiver, relative to the
        sender's own estimate at the window row ``k - age`` (clamped to the window)."""
        s, _i, slot, j = rows
        H, N = self.features.history, td[keys.AGENT_MASK].shape[1]
        plan = td[keys.MSG_RECEIVED][s, _i, slot].to(torch.float32)  # U_j^{k-age}, world
        origin = self._window.get(keys.AGENT_POS_MEASURED)[s * N + j, (H - age).clamp(0, H), j]
        message = TensorDict({keys.SENDER_PLAN: (plan - origin[:, None]) / keys.S_P}, batch_size=[s.numel()])
        self._codec.encode(message)
        z = quantize(message.get(keys.MSG_Z).to(torch.float32), self.bits, self.z_limit)
        return z, origin, torch.ones_like(s, dtype=torch.bool)

    # --- forward ---------------------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        window = self._update_window(tensordict)
        nbr = tensordict[keys.AGENT_NEIGHBOURS]
        S, N, K = nbr.shape
        P, H = self.features.horizon, self.features.history
        ok = (nbr >= 0) & tensordict[keys.AGENT_MASK][..., None]
        s, i, slot = ok.nonzero(as_tuple=True)
        j = nbr[s, i, slot]
        step = torch.full_like(s, H)
        mean_out = torch.zeros(S, N, K, P, 3, device=nbr.device)
        std_out = torch.zeros_like(mean_out)
        fallback = torch.zeros(S, N, K, dtype=torch.bool, device=nbr.device)
        prev_out = torch.zeros_like(mean_out)
        prev_valid_out = torch.zeros(S, N, K, dtype=torch.bool, device=nbr.device)
        if s.numel():
            samples = build_features(window, torch.stack([s * N + i, step, i, j], dim=-1), self.features)
            samples.set(keys.SAMPLE_INDEX, torch.stack([s, step, i, j], dim=-1))
            for key in (keys.TARGET_PLAN, keys.SENDER_PLAN):
                samples.del_(key)
            origin = samples.get(keys.FRAME_ORIGIN)  # i's sensing of j now
            cv = origin[:, None] + keys.S_P * constant_velocity_offsets(samples.get(keys.TARGET_POS_HIST), P)
            prev_valid = self._prev_valid[s, i, j]
            prev = shift_plan(self._prev[s, i, j], 1)
            prev_mean = torch.where(prev_valid[:, None, None], prev, cv)
            samples.set(keys.PREV_PRED_MEAN, (prev_mean - origin[:, None]) / keys.S_P)
            samples.set(keys.PREV_PRED_VALID, prev_valid)
            prev_out[s, i, slot] = prev_mean.to(prev_out.dtype)
            prev_valid_out[s, i, slot] = prev_valid
            if self._codec is not None:
                self._add_messages(samples, tensordict, (s, i, slot, j))
            hold = self.message_policy == "hold"
            out = self._codec.decode(samples) if hold else self.predictor(samples)
            mean, std = out.get(keys.PRED_MEAN), out.get(keys.PRED_STD)
            bad = ~torch.isfinite(mean).all(-1).all(-1) | ~torch.isfinite(std).all(-1).all(-1)
            if self._codec is not None and (hold or not self._has_prior):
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
