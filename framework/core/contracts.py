"""The written contracts between the framework and its plugins (``docs/plugins.md``).

Every plugin kind derives from one base class here; the framework (simulator, closed loop,
training, sweeps, contract checks) talks to plugins only through what these classes declare,
never through a plugin's name or its private attributes.

- :class:`Predictor` (a ``TensorDictModuleBase``): reads its declared ``in_keys`` and writes
  ``("pred","mean")`` and ``("pred","std")`` ``[*B, P, 3]`` (m, world frame). It owns its loss
  terms (:meth:`Predictor.loss_terms`), its calibration (:meth:`Predictor.calibration_residuals`,
  :meth:`Predictor.calibrate`) and its per-episode state (:meth:`Predictor.reset`).
- :class:`MessagePredictor`: a predictor that talks over the radio. Its codec's encoder runs on
  the sender ``j`` (:meth:`MessagePredictor.encode`: plan → latent ``("message","z")`` of
  ``latent_dim`` numbers) and its decoder on the receiver ``i`` (:meth:`MessagePredictor.decode`:
  latent → plan, re-aligned by the message's age).
- :class:`FusedPredictor`: a sensing-only ``prior`` (probabilistic, std > 0) fused with the decoded
  messages of a message predictor ``observation``.
- :class:`Controller`: the policy; reads the observation and ``("pred","mean")``, writes
  :data:`CONTROLLER_OUT_KEYS`. Built with the parts of :func:`controller_context` it accepts.
- :class:`Channel` (a TorchRL ``Transform``): sensing and communication models applied to the env's
  outputs. Random channels draw from per-scenario streams (never the global torch RNG), so a
  scenario's deliveries depend only on its seed, not on which scenarios share its batch.

Roles: the framework needs a few reference components it must not name (a controller, a sensing
model, a perfect channel, an oracle predictor for contract checks and library defaults). A
distribution declares which of its plugins fills a role under the entry-point group
``swarmcast.roles`` (:data:`ROLES`); :func:`swarmcast.core.registry.role_class` resolves them.

Example:
    >>> from swarmcast.core.contracts import FusedPredictor, MessagePredictor, Predictor
    >>> issubclass(MessagePredictor, Predictor) and issubclass(FusedPredictor, Predictor)
    True
    >>> Predictor().loss_weights
    {}
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.transforms import Transform

from swarmcast.core import keys
from swarmcast.core.keys import NestedKey

CONTROLLER_OUT_KEYS = [
    keys.AGENT_PLAN,
    keys.AGENT_NEXT_REFERENCE,
    keys.AGENT_CONTROL_POINTS,
    keys.AGENT_QP_STATUS,
    keys.AGENT_FAIL_STREAK,
]

MessageSource = Literal["auto", "encode", "received"]
Role = Literal["controller", "sensing", "channel", "oracle"]
#: role -> the plugin kind that fills it (entry-point group ``swarmcast.roles``, name = role).
ROLES: dict[str, str] = {"controller": "controllers", "sensing": "channels", "channel": "channels",
                         "oracle": "predictors"}


class ContractError(TypeError):
    """A plugin breaks a written contract (the message names the rule)."""


def l2(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The paper's L2 ``mean‖Ũ − U‖²`` over every element of ``[B, P, 3]`` (``target`` taken in
    ``pred``'s dtype); ``mask [B]`` selects samples. Plugins import it as ``swarmcast.nn.losses.l2``.

    >>> float(l2(torch.zeros(2, 16, 3), torch.ones(2, 16, 3), mask=torch.tensor([True, False])))
    1.0
    """
    err = (pred - target.to(pred.dtype)) ** 2
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype).view(-1, *([1] * (err.dim() - 1)))
    return (err * m).sum() / (m.sum() * err[0].numel()).clamp_min(1)


class Predictor(TensorDictModuleBase):
    """Predicts neighbours' plans. Subclasses set ``in_keys`` and implement ``forward(td) -> td``.

    Writes ``("pred","mean")`` ``[*B, P, 3]`` (m, world frame) and ``("pred","std")`` (m).
    ``probabilistic`` says whether ``std`` is meaningful (deterministic ones write zeros); a fusion
    refuses a deterministic prior. Intermediate outputs go under the plugin's own key prefix
    (e.g. ``("eg", "mean")``), so that they survive inside a fusion.

    The batch ``[*B]`` is ``[B]`` samples in training; in the closed loop either per-sample
    features (through :class:`swarmcast.predictors.closed_loop_predictor.ClosedLoopPredictor`) or, when every
    ``in_key`` is an env key, the env's neighbour slots ``[S, N, K]``.
    """

    probabilistic: ClassVar[bool] = False
    out_keys = [keys.PRED_MEAN, keys.PRED_STD]
    #: default weight of each term :meth:`loss_terms` returns (a missing name weighs 1.0);
    #: ``PredictionTask(loss_weights=...)`` overrides them by name.
    loss_weights: ClassVar[Mapping[str, float]] = {}

    def reset(self) -> None:
        """Start a new episode: forget per-episode state. The closed loop calls it at every reset."""

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """Unweighted scalar loss terms of one training batch (this predictor's own keys only).

        ``outputs`` is what :meth:`forward` returned for ``batch`` (the same TensorDict in practice);
        ``batch`` holds the ground truth ``("target","plan")`` ``[b, P, 3]`` (m, world). The default
        is the paper's ``{"l2": mean‖Ũ − U‖²}``; the ``"l2"`` term is the one the KKT loss replaces.
        """
        return {"l2": l2(outputs.get(keys.PRED_MEAN), batch.get(keys.TARGET_PLAN))}

    def calibration_residuals(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """Named residual tensors ``[b, ...]`` of one validation batch that :meth:`calibrate` consumes
        (e.g. ``{"reconstruction": Ũ_VAE − U}``); empty (the default) means nothing to calibrate."""
        return {}

    def calibrate(self, residuals: dict[str, torch.Tensor]) -> None:
        """Set empirical std buffers from the concatenated :meth:`calibration_residuals` of a whole
        validation epoch (saved with the checkpoint)."""

    def for_closed_loop(self) -> Predictor:
        """This predictor as the closed loop runs it (message predictors read received messages)."""
        return self


class MessagePredictor(Predictor):
    """A predictor with a codec: ``encode`` on the sender ``j``, ``decode`` on the receiver ``i``.

    Contract (checked by :func:`swarmcast.testing.check_predictor`):

    - ``latent_dim``: ``L``, numbers per message;
    - :meth:`encode` reads ``encoder_in_keys`` (default ``("sender","plan")`` ``[*B, P, 3]`` =
      ``(U_j − p̂_j) / S_P``) and writes ``("message","z")`` ``[*B, L]``;
    - :meth:`decode` reads ``decoder_in_keys`` (default ``("message","z")``, ``("message","origin")``
      ``[*B, 3]`` m world) and, when present, ``("message","age")`` ``[*B]`` (steps since the plan was
      made: the decoder re-aligns the plan by that many samples), and writes ``decoder_out_keys``
      (at least ``("pred","mean"|"std")``);
    - ``message_source`` (``"auto"``, ``"encode"``, ``"received"``) says what :meth:`forward` decodes:
      training runs end to end (``"encode"``), the closed loop decodes what the channel delivered
      (``"received"``, set by :meth:`for_closed_loop`);
    - optional ``message_ages`` ``A`` (default 0): the predictor calibrates a per-age message covariance,
      the buffer ``sigma2_age`` ``[A, P, 3]`` m² (row ``a − 1`` for a message ``a`` steps old; an all-zero
      row = not calibrated), from validation batches that carry ``A`` aged messages (the training task
      asks the data module for ``FeatureConfig.message_ages = A``).
    """

    probabilistic = True
    latent_dim: int = 0
    message_ages: int = 0
    encoder_in_keys: ClassVar[tuple[NestedKey, ...]] = (keys.SENDER_PLAN,)
    decoder_in_keys: ClassVar[tuple[NestedKey, ...]] = (keys.MSG_Z, keys.MSG_ORIGIN)
    decoder_out_keys: ClassVar[tuple[NestedKey, ...]] = (keys.PRED_MEAN, keys.PRED_STD)
    message_source: MessageSource = "auto"

    def encode(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Sender side: ``encoder_in_keys`` → ``("message","z")`` ``[*B, L]``."""
        raise NotImplementedError(f"{type(self).__name__} must implement encode()")

    def decode(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Receiver side: ``decoder_in_keys`` (+ optional age) → ``("pred","mean"|"std")``."""
        raise NotImplementedError(f"{type(self).__name__} must implement decode()")

    def set_message_source(self, source: MessageSource) -> None:
        """Switch what :meth:`forward` decodes; ``"received"`` reads only ``decoder_in_keys``."""
        if source not in ("auto", "encode", "received"):
            raise ValueError(f"message_source must be 'auto', 'encode' or 'received', got {source!r}")
        if "_all_in_keys" not in self.__dict__:
            self._all_in_keys = list(self.in_keys)  # the class's keys: sender and receiver side
        self.message_source = source
        self.in_keys = list(self.decoder_in_keys) if source == "received" else list(self._all_in_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        source = self.message_source
        if source == "encode" or (source == "auto" and keys.MSG_Z not in tensordict.keys(include_nested=True)):
            self.encode(tensordict)
        return self.decode(tensordict)

    def for_closed_loop(self) -> MessagePredictor:
        self.set_message_source("received")
        return self


class FusedPredictor(Predictor):
    """A sensing ``prior`` (any probabilistic :class:`Predictor`) fused with the decoded messages of a
    :class:`MessagePredictor` ``observation``. Subclasses set both in ``__init__`` and implement
    ``forward``; samples without a usable message keep the prior.

    The closed loop passes only fresh messages (``age <= fresh_age``) unless ``age_aware`` is True
    (the fusion weighs a stale message by its own age's covariance, and drops what it cannot use);
    it falls back on the prior otherwise. Its sender side is ``observation.encode``.
    """

    probabilistic = True
    #: whether the fusion takes stale messages (age > 1) itself; read as ``getattr(p, "age_aware", False)``.
    age_aware: bool = False
    prior: Predictor
    observation: MessagePredictor
    message_source: MessageSource = "received"

    def set_message_source(self, source: MessageSource) -> None:
        if source not in ("received", "encode"):
            raise ValueError(f"a fusion's message_source must be 'received' or 'encode', got {source!r}")
        self.message_source = source

    def reset(self) -> None:
        self.prior.reset()
        self.observation.reset()

    def for_closed_loop(self) -> FusedPredictor:
        self.prior = self.prior.for_closed_loop()
        self.set_message_source("received")
        return self


def message_codec(predictor: Predictor) -> MessagePredictor | None:
    """The module whose ``encode`` makes the messages a predictor reads: itself, its fusion's
    ``observation``, or ``None`` for a sensing-only predictor."""
    if isinstance(predictor, MessagePredictor):
        return predictor
    if isinstance(predictor, FusedPredictor):
        return predictor.observation
    return None


def check_fusion_inputs(prior: Any, observation: Any, where: str = "fusion") -> None:
    """``ContractError`` unless ``prior`` is a probabilistic predictor and ``observation`` a message predictor."""
    if not isinstance(prior, Predictor):
        raise ContractError(f"{where}: the prior must be a swarmcast Predictor, got {type(prior).__name__}")
    if not prior.probabilistic:
        raise ContractError(
            f"{where}: the prior {type(prior).__name__} is deterministic (probabilistic = False): its std is 0, so "
            "the Bayesian fusion would ignore every message; use a probabilistic prior (a std head or a "
            "calibrated std buffer)")
    if not isinstance(observation, MessagePredictor):
        raise ContractError(f"{where}: the observation must be a MessagePredictor (encode/decode/latent_dim), got "
                            f"{type(observation).__name__}")


class Controller(TensorDictModuleBase):
    """Turns observations and predictions into the env's action (plans and pinned references).

    Construction contract: the framework builds a controller as ``cls(**init_args, **context)`` with
    those entries of :func:`controller_context` its constructor accepts — the DMPC problem ``config``
    (a :class:`swarmcast.dmpc.problem.DMPCConfig`), the drone ``model``, the QP ``backend`` and
    ``solver_options`` — so its recipe names only what is specific to it.
    """

    out_keys = list(CONTROLLER_OUT_KEYS)


def controller_context(config: Any, model: Any, backend: str, solver_options: Mapping[str, Any] | None) -> dict:
    """The keyword arguments every controller receives from the framework (see :class:`Controller`)."""
    return {"config": config, "model": model, "backend": backend, "solver_options": dict(solver_options or {})}


class Channel(Transform):
    """A communication or sensing model applied to the env's outputs (reset and step).

    Random channels must draw from per-scenario streams (``swarmcast.sim.comm.channel_generator``
    or ``swarmcast.sim.scenario.noise_generator``), never from the global torch RNG.
    A sensing model (role ``sensing``) is built as ``cls(sigma=σ)`` and writes
    ``("agents","pos_measured")``.
    """


def _not_keys(cls: type, attr: str) -> str | None:
    """A problem if the class attribute ``attr`` is not a list/tuple of keys (``str`` or tuple of ``str``)."""
    value = cls.__dict__.get(attr, getattr(cls, attr, None))
    if isinstance(value, property) or value is None:
        return None  # set per instance (in ``__init__``): only a built plugin can tell
    ok = isinstance(value, list | tuple) and all(
        isinstance(k, str) or (isinstance(k, tuple) and k and all(isinstance(p, str) for p in k)) for k in value)
    return None if ok else (f"{cls.__name__}.{attr} = {value!r} is not a list of keys; declare keys as strings or "
                            "tuples of strings, e.g. [('pred', 'mean')] (swarmcast.core.keys)")


def _lacks(cls: type, base: type, method: str) -> bool:
    return getattr(cls, method, None) is getattr(base, method, None)


def contract_problems(cls: type) -> list[str]:
    """What a plugin class breaks of its written contract, found without building it: missing methods
    (a :class:`MessagePredictor` without ``encode``/``decode``, a predictor or controller without
    ``forward``) and declared keys that are not keys, each with its fix. Classes that derive from none
    of the contract bases are not judged here (the registry's base check is the caller's).

    >>> class NoDecode(MessagePredictor):
    ...     latent_dim = 4
    ...     def encode(self, td):
    ...         return td
    >>> print(*contract_problems(NoDecode))  # doctest: +ELLIPSIS
    NoDecode is a MessagePredictor but does not implement decode(); add `def decode(self, tensordict)` ...
    >>> contract_problems(Predictor)
    []
    """
    if cls in (Predictor, MessagePredictor, FusedPredictor, Controller, Channel):
        return []
    problems: list[str] = []
    if issubclass(cls, MessagePredictor):
        for method, side in (("encode", "sender side: encoder_in_keys -> ('message', 'z')"),
                             ("decode", "receiver side: decoder_in_keys -> ('pred', 'mean'|'std')")):
            if _lacks(cls, MessagePredictor, method):
                problems.append(f"{cls.__name__} is a MessagePredictor but does not implement {method}(); add "
                                f"`def {method}(self, tensordict)` ({side}; docs/plugins.md)")
        attrs: tuple[str, ...] = ("in_keys", "out_keys", "encoder_in_keys", "decoder_in_keys", "decoder_out_keys")
        missing = [k for k in (keys.PRED_MEAN, keys.PRED_STD) if k not in tuple(cls.decoder_out_keys or ())]
        if not problems and not _not_keys(cls, "decoder_out_keys") and missing:
            problems.append(f"{cls.__name__}.decoder_out_keys lacks {missing}; decode() must write ('pred', 'mean') "
                            "and ('pred', 'std')")
    elif issubclass(cls, Predictor | Controller):
        attrs = ("in_keys", "out_keys")
        if _lacks(cls, TensorDictModuleBase, "forward"):
            problems.append(f"{cls.__name__} does not implement forward(); add `def forward(self, tensordict)` "
                            "that reads its in_keys and writes its out_keys")
    else:
        return []
    return problems + [p for p in (_not_keys(cls, attr) for attr in attrs) if p is not None]
