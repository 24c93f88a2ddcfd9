"""``BayesFusion`` predictor ("VAE + EG", predictors.md §2.5): EG prior fused with the decoded message.

Prior ``U ~ N(μ_p, diag σ_p²)`` from a sensing-only predictor (default :class:`EvolveGCN`),
observation ``Ũ_obs | U ~ N(U, diag σ_o²)`` from a message decoder (default :class:`VAE` (L=24),
``σ_o² = Σ_VAE``). The posterior is diagonal Gaussian, so the MAP is the posterior mean, element-wise:

    μ = (σ_o² μ_p + σ_p² Ũ_obs) / (σ_p² + σ_o²),   σ² = σ_p² σ_o² / (σ_p² + σ_o²)

Samples without a fresh message keep the prior: when ``("message","z")`` is absent, where
``("message","valid")`` is False, or (with ``max_age``) where ``("message","age") > max_age``::

    reads   the prior's in_keys, ("message","z") [*B,L], ("message","origin") [*B,3] m,
            ("message","valid") [*B] bool (absent = all valid), ("message","age") [*B] (max_age only)
    writes  the prior's and the decoder's keys (("eg",·), ("vae",·)),
            ("pred","mean") [*B,P,3] m world, ("pred","std") [*B,P,3] m

With ``message_source="encode"`` (VAE+EG+KKT training) the messages are instead encoded from
``("sender","plan")`` in the same forward and all treated as fresh.

The fusion itself has no parameters (EG + VAE(24): 587,958 with the EG default use_goal=True,
587,574 with use_goal=False as in §2.5).

Example:
    >>> from swarmcast_plugins.predictors.fusion import BayesFusion
    >>> fusion = BayesFusion(prior={"class_path": "EvolveGCN", "init_args": {"use_goal": False}})
    >>> sum(p.numel() for p in fusion.parameters())
    587574
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.core.keys import NestedKey
from swarmcast.core.registry import resolve_class_path


def _build(spec: Predictor | dict[str, Any] | None, default: type[Predictor]) -> Predictor:
    """A sub-predictor from an instance, a ``{"class_path", "init_args"}`` dict (YAML), or the default."""
    if spec is None:
        return default()
    if isinstance(spec, Predictor):
        return spec
    if isinstance(spec, dict):
        unknown = set(spec) - {"class_path", "init_args"}
        if "class_path" not in spec or unknown:
            raise ValueError(
                f"a predictor dict needs 'class_path' (and optional 'init_args'), got keys {sorted(spec)}"
            )
        cls = resolve_class_path("predictors", spec["class_path"], base=Predictor)
        return cls(**(spec.get("init_args") or {}))
    raise TypeError(f"expected a Predictor, a class_path dict or None, got {type(spec).__name__}")


def _unique(seq: list[NestedKey]) -> list[NestedKey]:
    return list(dict.fromkeys(seq))


def fuse_gaussians(
    mean_p: torch.Tensor, std_p: torch.Tensor, mean_o: torch.Tensor, std_o: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Element-wise posterior ``(mean, std)`` of a Gaussian prior and a Gaussian observation (same shapes, m).

    Where both variances are 0 the two means are averaged (the closed form is 0/0 there).
    """
    var_p, var_o = std_p.square(), std_o.square()
    total = var_p + var_o
    ok = total > 0
    safe = torch.where(ok, total, torch.ones_like(total))
    w_obs = torch.where(ok, var_p / safe, torch.full_like(total, 0.5))  # Kalman gain
    mean = mean_p + w_obs * (mean_o - mean_p)
    var = torch.where(ok, var_p * var_o / safe, torch.zeros_like(total))
    # sqrt'(0) is inf; clamp so a zero-variance element does not poison the backward pass.
    return mean, var.clamp_min(1e-12).sqrt()


class BayesFusion(Predictor):
    """MAP fusion of a prior predictor and a message decoder (§2.5); no parameters of its own.

    Args:
        prior: the sensing-only predictor (instance, ``{"class_path": "EvolveGCN", "init_args":
            {...}}``, or None = ``EvolveGCN()``); its ``("pred","mean"|"std")`` are the prior.
        observation: the message decoder (instance, class_path dict, or None = ``VAE(24)``). Its
            ``decode(td)`` is used if it has one (receiver side only), else its ``forward``.
        max_age: fuse only messages with ``("message","age") <= max_age``; None = every valid
            message (the channel decides freshness; §3 default "fuse only fresh messages").
        detach_prior_std: stop gradients into the prior's std through the fusion weights
            (§2.6 option for VAE+EG+KKT fine-tuning).
        message_source: ``"received"`` (default, closed loop): fuse ``("message","z")`` as the
            channel delivered it. ``"encode"`` (VAE+EG+KKT training, §2.6/§4.1): encode
            ``("sender","plan")`` with the observation's encoder first and treat every message
            as fresh, so the loss reaches the encoder through the reparameterisation and the
            ``("vae","mu_z"|"logvar_z")`` needed by the KL term are written.
    """

    probabilistic = True
    in_keys = (keys.MSG_Z, keys.MSG_ORIGIN, keys.MSG_VALID)
    out_keys = (keys.PRED_MEAN, keys.PRED_STD)

    def __init__(
        self,
        prior: Predictor | dict[str, Any] | None = None,
        observation: Predictor | dict[str, Any] | None = None,
        max_age: int | None = None,
        detach_prior_std: bool = False,
        message_source: Literal["received", "encode"] = "received",
    ) -> None:
        super().__init__()
        from swarmcast_plugins.predictors.evolvegcn import EvolveGCN
        from swarmcast_plugins.predictors.vae import VAE

        self.prior = _build(prior, EvolveGCN)
        self.observation = _build(observation, VAE)
        self.max_age = max_age
        self.detach_prior_std = detach_prior_std
        if message_source not in ("received", "encode"):
            raise ValueError(f"message_source must be 'received' or 'encode', got {message_source!r}")
        encode = getattr(self.observation, "encode", None)
        if message_source == "encode" and not callable(encode):
            raise ValueError(
                f"message_source='encode' needs an observation with encode(), got {self.observation!r}"
            )
        self.message_source = message_source
        self._obs_in_keys: list[NestedKey] = list(
            getattr(self.observation, "decoder_in_keys", None) or self.observation.in_keys
        )
        # Only the receiver half of the observation runs here (the sender's encoder runs on j),
        # unless the messages are encoded in this forward for training.
        self._obs_out_keys: list[NestedKey] = list(
            getattr(self.observation, "decoder_out_keys", None) or self.observation.out_keys
        )
        if message_source == "encode":
            encoder_keys = list(getattr(self.observation, "encoder_in_keys", (keys.SENDER_PLAN,)))
            self._obs_in_keys = [k for k in self._obs_in_keys if k != keys.MSG_Z]
            self.in_keys = _unique([*self.prior.in_keys, *encoder_keys, *self._obs_in_keys])
            self._obs_out_keys = list(self.observation.out_keys)
        else:
            message_keys = [keys.MSG_Z, keys.MSG_VALID] + ([keys.MSG_AGE] if max_age is not None else [])
            self.in_keys = _unique([*self.prior.in_keys, *self._obs_in_keys, *message_keys])
        self.out_keys = _unique([*self.prior.out_keys, *self._obs_out_keys, keys.PRED_MEAN, keys.PRED_STD])

    def _valid(
        self, tensordict: TensorDictBase, batch_shape: torch.Size, device: torch.device
    ) -> torch.Tensor:
        present = tensordict.keys(include_nested=True)
        valid = (
            tensordict.get(keys.MSG_VALID).bool()
            if keys.MSG_VALID in present
            else torch.ones(batch_shape, dtype=torch.bool, device=device)
        )
        if self.max_age is not None:
            valid = valid & (tensordict.get(keys.MSG_AGE) <= self.max_age)
        return valid

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.prior(tensordict)
        mean_p, std_p = tensordict.get(keys.PRED_MEAN), tensordict.get(keys.PRED_STD)
        if self.message_source == "encode":
            return self._fuse_encoded(tensordict, mean_p, std_p)
        if keys.MSG_Z not in tensordict.keys(include_nested=True):
            return tensordict  # no message at all: the prior is the prediction
        batch_shape = mean_p.shape[:-2]
        valid = self._valid(tensordict, batch_shape, mean_p.device)
        # Decode on a copy whose invalid slots are zeroed: they may hold garbage or NaN, and a NaN
        # would reach the decoder's weight gradients even though torch.where drops its output.
        sub = TensorDict({}, batch_size=tensordict.batch_size, device=tensordict.device)
        if keys.MSG_AGE in tensordict.keys(include_nested=True):
            sub.set(keys.MSG_AGE, tensordict.get(keys.MSG_AGE))  # the decoder re-aligns stale plans
        for key in self._obs_in_keys:
            x = tensordict.get(key)
            if x.is_floating_point():
                mask = valid.reshape(*valid.shape, *([1] * (x.ndim - valid.ndim)))
                x = torch.where(mask, x, torch.zeros((), dtype=x.dtype, device=x.device))
            sub.set(key, x)
        decode = getattr(self.observation, "decode", None)
        sub = decode(sub) if callable(decode) else self.observation(sub)
        mean_o, std_o = sub.get(keys.PRED_MEAN), sub.get(keys.PRED_STD)
        # Copy the decoder's own outputs (("vae",·)), never its (sanitised) inputs or the final pair.
        skip = {keys.PRED_MEAN, keys.PRED_STD, *self._obs_in_keys}
        for key in self._obs_out_keys:
            if key not in skip and key in sub.keys(include_nested=True):
                tensordict.set(key, sub.get(key))
        mean_f, std_f = fuse_gaussians(
            mean_p, std_p.detach() if self.detach_prior_std else std_p, mean_o, std_o
        )
        keep = valid[..., None, None]
        tensordict.set(keys.PRED_MEAN, torch.where(keep, mean_f, mean_p))
        tensordict.set(keys.PRED_STD, torch.where(keep, std_f, std_p))
        return tensordict

    def _fuse_encoded(
        self, tensordict: TensorDictBase, mean_p: torch.Tensor, std_p: torch.Tensor
    ) -> TensorDictBase:
        # Training path: every sample gets a fresh message, straight from the sender's plan.
        encode = getattr(self.observation, "encode", None)
        assert callable(encode)  # checked in __init__
        encode(tensordict)
        decode = getattr(self.observation, "decode", None)
        out = decode(tensordict) if callable(decode) else self.observation(tensordict)
        mean_o, std_o = out.get(keys.PRED_MEAN), out.get(keys.PRED_STD)
        mean_f, std_f = fuse_gaussians(
            mean_p, std_p.detach() if self.detach_prior_std else std_p, mean_o, std_o
        )
        tensordict.set(keys.PRED_MEAN, mean_f)
        tensordict.set(keys.PRED_STD, std_f)
        return tensordict
