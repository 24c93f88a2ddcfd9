"""``BayesFusion`` predictor ("VAE + EG", docs/predictors.md §2.5): EG prior fused with the decoded message.

Prior ``U ~ N(μ_p, diag σ_p²)`` from a sensing-only predictor (default :class:`EvolveGCN`),
observation ``Ũ_obs | U ~ N(U, diag σ_o²)`` from a message decoder (default :class:`VAE` (L=24),
``σ_o² = Σ_VAE``). The posterior is diagonal Gaussian, so the MAP is the posterior mean, element-wise:

    μ = (σ_o² μ_p + σ_p² Ũ_obs) / (σ_p² + σ_o²),   σ² = σ_p² σ_o² / (σ_p² + σ_o²)

Samples without a usable message keep the prior: when ``("message","z")`` is absent, where
``("message","valid")`` is False, or (with ``max_age``) where ``("message","age") > max_age``.

The age policy (beyond the paper, which does not say what fusion does with an old message):

- ``"covariance"`` (default): a message of age ``a`` (steps since it was sent, ``1 … max_message_age``)
  is fused with the observation's calibrated per-age covariance ``Σ_a`` (the VAE's ``sigma2_age``,
  second moment of the held-out error of an age-``a`` message against the current plan) in place of
  ``Σ_VAE``, so the gain ``σ_p² / (σ_p² + Σ_a)`` falls as the message ages. Age 0 (or no age key:
  offline training and evaluation, where each message encodes the current plan) keeps ``Σ_VAE``.
  Older than ``max_message_age``: dropped (the prior alone; ``Σ_a`` is only known up to the
  observation's ``message_ages``). An uncalibrated ``Σ_a`` (a checkpoint from before the per-age
  calibration) is never trusted: age 1 then uses ``Σ_VAE`` and ages ≥ 2 are dropped — exactly the
  cutoff — with one warning. ``age_aware = True``: the closed loop passes it stale messages.
- ``"cutoff"`` (the behaviour before the per-age covariance): every message it is given is fused
  with ``Σ_VAE``; ``age_aware = False``, so the closed loop passes only fresh ones (age ≤ 1)::

    reads   the prior's in_keys, ("message","z") [*B,L], ("message","origin") [*B,3] m,
            ("message","valid") [*B] bool (absent = all valid), ("message","age") [*B] int
            ("covariance", or with max_age)
    writes  the prior's and the decoder's own keys (("eg",·), ("vae",·)), the prior's and the
            observation's predictions ("prior","mean"|"std"), ("observation","mean"|"std") [*B,P,3] m
            (the std the fusion used: sqrt Σ_a or sqrt Σ_VAE), ("pred","mean") [*B,P,3] m world,
            ("pred","std") [*B,P,3] m

With ``message_source="encode"`` (VAE+EG+KKT training) the messages are instead encoded from
``("sender","plan")`` in the same forward and all treated as fresh.

Loss terms: the fused ``l2``, the prior's own terms as ``prior.<name>`` (its L2 weighted by
``prior_weight``: through the fusion the prior's mean only gets a gradient scaled by 1 − gain, and
without its own L2 it drifts — small preset: prior ADE 0.28 → 0.99 m — which stale or lost
messages then expose), and the observation's terms but its L2 as ``observation.<name>``.
Calibration forwards to both children, each on its own prediction; ``Σ_a`` is the observation's
(calibrated by the VAE from the aged validation messages, ``FeatureConfig.message_ages``), so a
VAE + EG fusion assembled from separately trained checkpoints (``init_from``) carries it too.

The fusion itself has no parameters (EG + VAE(24): 587,958 with the EG default use_goal=True,
587,574 with use_goal=False as in §2.5).

Example:
    >>> from swarmcast_plugins.predictors.fusion import BayesFusion
    >>> fusion = BayesFusion(prior={"class_path": "EvolveGCN", "init_args": {"use_goal": False}})
    >>> sum(p.numel() for p in fusion.parameters())
    587574
"""

from __future__ import annotations

import warnings
from typing import Any, Literal

import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import FusedPredictor, MessagePredictor, Predictor, check_fusion_inputs
from swarmcast.core.keys import NestedKey
from swarmcast.core.registry import instantiate
from swarmcast.nn.losses import l2

PRIOR_MEAN: NestedKey = ("prior", "mean")  # [*B, P, 3] m, the prior's prediction
PRIOR_STD: NestedKey = ("prior", "std")
OBSERVATION_MEAN: NestedKey = ("observation", "mean")  # [*B, P, 3] m, the decoded message (fused samples)
OBSERVATION_STD: NestedKey = ("observation", "std")
AgePolicy = Literal["covariance", "cutoff"]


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


def _view(outputs: TensorDictBase, mean_key: NestedKey, std_key: NestedKey) -> TensorDictBase:
    """``outputs`` with ``("pred",·)`` replaced by a child's own prediction (shallow; for its hooks)."""
    view = outputs.copy()
    if mean_key in outputs.keys(include_nested=True):
        view.set(keys.PRED_MEAN, outputs.get(mean_key))
        view.set(keys.PRED_STD, outputs.get(std_key))
    return view


class BayesFusion(FusedPredictor):
    """MAP fusion of a prior predictor and a message decoder (docs/predictors.md §2.5); no parameters.

    Args:
        prior: the sensing-only predictor (instance, ``{"class_path": "EvolveGCN", "init_args":
            {...}}``, or None = ``EvolveGCN()``); probabilistic (a deterministic prior is refused).
        observation: the message predictor (instance, class_path dict, or None = ``VAE(24)``).
        max_age: fuse only messages with ``("message","age") <= max_age``; None = every valid
            message the age policy accepts (the closed loop passes a ``"cutoff"`` fusion fresh ones only).
        detach_prior_std: stop gradients into the prior's std through the fusion weights
            (docs/predictors.md §2.6 option for VAE+EG+KKT fine-tuning).
        message_source: ``"received"`` (default, closed loop): fuse ``("message","z")`` as the
            channel delivered it. ``"encode"`` (VAE+EG(+KKT) training): encode ``("sender","plan")``
            with the observation's encoder first and treat every message as fresh, so the loss reaches
            the encoder through the reparameterisation.
        prior_weight: weight of the prior's own L2 term (``prior.l2``).
        age_policy: ``"covariance"`` (fuse a message of age ``a`` with its own ``Σ_a``) or
            ``"cutoff"`` (fresh messages only, with ``Σ_VAE``); see the module docstring.
        max_message_age: ``"covariance"``: the oldest message fused, lowered to the observation's
            ``message_ages`` (the ages it calibrates; a codec with none makes the policy the cutoff);
            older ones leave the prior alone. Ignored by ``"cutoff"``.
    """

    in_keys = (keys.MSG_Z, keys.MSG_ORIGIN, keys.MSG_VALID)
    out_keys = (keys.PRED_MEAN, keys.PRED_STD)

    def __init__(
        self,
        prior: Predictor | dict[str, Any] | None = None,
        observation: Predictor | dict[str, Any] | None = None,
        max_age: int | None = None,
        detach_prior_std: bool = False,
        message_source: Literal["received", "encode"] = "received",
        prior_weight: float = 1.0,
        age_policy: AgePolicy = "covariance",
        max_message_age: int = 8,
    ) -> None:
        super().__init__()
        self.prior = instantiate(prior or {"class_path": "EvolveGCN"}, "predictors", where="BayesFusion.prior")
        observation = instantiate(observation or {"class_path": "VAE"}, "predictors",
                                  where="BayesFusion.observation")
        check_fusion_inputs(self.prior, observation, "BayesFusion")
        self.observation: MessagePredictor = observation
        self.max_age = max_age
        self.detach_prior_std = detach_prior_std
        if not prior_weight >= 0:
            raise ValueError(f"BayesFusion.prior_weight must be >= 0, got {prior_weight}")
        self.prior_weight = float(prior_weight)
        self._set_age_policy(age_policy, max_message_age)
        self.set_message_source(message_source)
        self.loss_weights = {
            "l2": 1.0,
            **{f"prior.{k}": w for k, w in self.prior.loss_weights.items()},
            "prior.l2": self.prior_weight,
            **{f"observation.{k}": w for k, w in self.observation.loss_weights.items() if k != "l2"},
        }

    def _set_age_policy(self, policy: AgePolicy, max_message_age: int) -> None:
        if policy not in ("covariance", "cutoff"):
            raise ValueError(f"BayesFusion.age_policy must be 'covariance' or 'cutoff', got {policy!r}")
        if max_message_age < 1:
            raise ValueError(f"BayesFusion.max_message_age must be >= 1 step, got {max_message_age}")
        has_table = isinstance(getattr(self.observation, "sigma2_age", None), torch.Tensor)
        calibrated = int(getattr(self.observation, "message_ages", 0) or 0) if has_table else 0
        # An observation that calibrates fewer ages (a plugin codec without a per-age table: none)
        # weighs only those; with none at all the covariance policy is the cutoff (fresh messages only).
        self.age_policy: AgePolicy = policy
        self.max_message_age = int(min(max_message_age, calibrated)) if policy == "covariance" else int(max_message_age)
        self.age_aware = policy == "covariance" and self.max_message_age >= 1  # the closed loop passes stale ones
        self._warned_uncalibrated = False

    def set_message_source(self, source: Literal["received", "encode"]) -> None:
        super().set_message_source(source)
        obs = self.observation
        # Only the receiver half of the observation runs here (the sender's encoder runs on j),
        # unless the messages are encoded in this forward for training.
        if source == "encode":
            obs_in = [k for k in obs.in_keys if k != keys.MSG_Z]
            self.in_keys = _unique([*self.prior.in_keys, *obs.encoder_in_keys, *obs_in])
            self._obs_in_keys = obs_in
        else:
            self._obs_in_keys = list(obs.decoder_in_keys)
            reads_age = self.max_age is not None or self.age_aware
            message_keys = [keys.MSG_Z, keys.MSG_VALID] + ([keys.MSG_AGE] if reads_age else [])
            self.in_keys = _unique([*self.prior.in_keys, *self._obs_in_keys, *message_keys])
        obs_out = obs.out_keys if source == "encode" else obs.decoder_out_keys
        self.out_keys = _unique([*self.prior.out_keys, *obs_out, PRIOR_MEAN, PRIOR_STD, OBSERVATION_MEAN,
                                 OBSERVATION_STD, keys.PRED_MEAN, keys.PRED_STD])

    def _valid(self, tensordict: TensorDictBase, batch_shape: torch.Size, device: torch.device) -> torch.Tensor:
        present = tensordict.keys(include_nested=True)
        valid = (tensordict.get(keys.MSG_VALID).bool() if keys.MSG_VALID in present
                 else torch.ones(batch_shape, dtype=torch.bool, device=device))
        if self.max_age is not None:
            valid = valid & (tensordict.get(keys.MSG_AGE) <= self.max_age)
        return valid

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.prior(tensordict)
        mean_p, std_p = tensordict.get(keys.PRED_MEAN), tensordict.get(keys.PRED_STD)
        tensordict.set(PRIOR_MEAN, mean_p)
        tensordict.set(PRIOR_STD, std_p)
        if self.message_source == "encode":
            self.observation.encode(tensordict)
            decoded = self.observation.decode(tensordict)
            valid = torch.ones(mean_p.shape[:-2], dtype=torch.bool, device=mean_p.device)
        else:
            if keys.MSG_Z not in tensordict.keys(include_nested=True):
                return tensordict  # no message at all: the prior is the prediction
            valid = self._valid(tensordict, mean_p.shape[:-2], mean_p.device)
            decoded = self._decode_valid(tensordict, valid)
        mean_o, std_o = decoded.get(keys.PRED_MEAN), decoded.get(keys.PRED_STD)
        age = tensordict.get(keys.MSG_AGE, None) if self.message_source == "received" else None
        if self.age_aware and age is not None:
            usable, std_o = self._age_std(age, std_o)
            valid = valid & usable
        tensordict.set(OBSERVATION_MEAN, mean_o)
        tensordict.set(OBSERVATION_STD, std_o)
        mean_f, std_f = fuse_gaussians(mean_p, std_p.detach() if self.detach_prior_std else std_p, mean_o, std_o)
        keep = valid[..., None, None]
        tensordict.set(keys.PRED_MEAN, torch.where(keep, mean_f, mean_p))
        tensordict.set(keys.PRED_STD, torch.where(keep, std_f, std_p))
        return tensordict

    def _age_std(self, age: torch.Tensor, std_fresh: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(usable [*B] bool, std [*B,P,3] m)`` of messages of age ``age [*B]`` under ``"covariance"``:
        sqrt Σ_a for a calibrated age ``1 … max_message_age``, ``std_fresh`` (sqrt Σ_VAE) for age 0 and
        for an uncalibrated age 1; uncalibrated ages ≥ 2 and ages over ``max_message_age`` are unusable."""
        table = self.observation.sigma2_age.to(std_fresh.dtype)  # [A,P,3] m², an all-zero row = not calibrated
        calibrated = (table > 0).all(-1).all(-1)  # [A]
        row = (age.long() - 1).clamp(0, table.shape[0] - 1)
        known = (age >= 1) & (age <= self.max_message_age) & calibrated[row]
        fresh = (age <= 1) & ~known
        stale_unknown = (age >= 2) & (age <= self.max_message_age) & ~calibrated[row]
        if bool(stale_unknown.any()) and not self._warned_uncalibrated:
            warnings.warn("BayesFusion(age_policy='covariance'): the per-age message covariance is not calibrated "
                          "(a checkpoint from before it, or no validation epoch yet); messages older than 1 step are "
                          "dropped, as with age_policy='cutoff'", stacklevel=2)
            self._warned_uncalibrated = True
        std_age = table[row].clamp_min(1e-12).sqrt()
        std = torch.where(known[..., None, None], std_age, std_fresh)
        return known | fresh, std

    def _decode_valid(self, tensordict: TensorDictBase, valid: torch.Tensor) -> TensorDictBase:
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
        sub = self.observation.decode(sub)
        # Copy the decoder's own outputs (e.g. ("vae",·)), never its (sanitised) inputs or the final pair.
        skip = {keys.PRED_MEAN, keys.PRED_STD, *self._obs_in_keys, keys.MSG_AGE}
        for key in sub.keys(include_nested=True, leaves_only=True):
            if key not in skip:
                tensordict.set(key, sub.get(key))
        return sub

    # --- training and calibration ---------------------------------------------------------------

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        terms = {"l2": l2(outputs.get(keys.PRED_MEAN), batch.get(keys.TARGET_PLAN))}
        prior = self.prior.loss_terms(_view(outputs, PRIOR_MEAN, PRIOR_STD), batch)
        terms.update({f"prior.{k}": v for k, v in prior.items()})
        if OBSERVATION_MEAN in outputs.keys(include_nested=True):
            obs = self.observation.loss_terms(_view(outputs, OBSERVATION_MEAN, OBSERVATION_STD), batch)
            terms.update({f"observation.{k}": v for k, v in obs.items() if k != "l2"})
        return terms

    def calibration_residuals(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        out = {f"prior.{k}": v for k, v in
               self.prior.calibration_residuals(_view(outputs, PRIOR_MEAN, PRIOR_STD), batch).items()}
        if OBSERVATION_MEAN in outputs.keys(include_nested=True):
            obs = self.observation.calibration_residuals(_view(outputs, OBSERVATION_MEAN, OBSERVATION_STD), batch)
            out.update({f"observation.{k}": v for k, v in obs.items()})
        return out

    def calibrate(self, residuals: dict[str, torch.Tensor]) -> None:
        for prefix, child in (("prior.", self.prior), ("observation.", self.observation)):
            mine = {k.removeprefix(prefix): v for k, v in residuals.items() if k.startswith(prefix)}
            if mine:
                child.calibrate(mine)
