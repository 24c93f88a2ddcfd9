"""``VAE`` predictor (docs/predictors.md §2.4): j compresses its plan to an L-dim message, i reconstructs it.

The encoder φ_e runs on the *sender* j (:meth:`VAE.encode`), the decoder φ_d on the *receiver* i
(:meth:`VAE.decode`); :meth:`VAE.forward` chains them when no message is present, so training runs
end to end through the reparameterisation ``z = μ_z + σ_z ε``::

    encode  reads   ("sender","plan") [*B,P,3] (U_j^k - p_j(k)) / S_P
            writes  ("message","z") [*B,L], ("vae","mu_z") [*B,L], ("vae","logvar_z") [*B,L]
    decode  reads   ("message","z") [*B,L], ("message","origin") [*B,3] m world,
                    optional ("message","age") [*B] (closed loop: shift the plan by its age)
            writes  ("vae","mean") [*B,P,3] m world, ("vae","std") [*B,P,3] m = sqrt(Σ_VAE),
                    ("pred","mean"), ("pred","std") (copies)

``Σ_VAE`` is the buffer ``sigma2`` ``[P,3]`` (m², no gradient): a constant until
:meth:`VAE.estimate_sigma` sets it from held-out residuals (docs/predictors.md §2.5, second moment, floor 1e-6 m²).
The per-age covariance ``Σ_a`` is the buffer ``sigma2_age`` ``[A,P,3]`` (m², ``A = message_ages``; row
``a − 1`` = the second moment of ``decode(encode(U_j^{k−a}), p̂_j(k−a), age a) − U_j^k`` on held-out
data, :meth:`VAE.estimate_age_sigma`; an all-zero row = not calibrated). Validation batches carry the
aged plans (``FeatureConfig.message_ages``) because the VAE declares ``message_ages`` (the training
task asks the data module for them). Only a fusion reads ``Σ_a``; :meth:`decode` always writes sqrt(Σ_VAE).
A checkpoint from before ``sigma2_age`` loads with every row uncalibrated.
The message is sampled in training *and* deployment by default (the paper's; Σ_VAE is estimated
with sampled messages too); ``deterministic_message=True`` sends ``z = μ_z`` instead.

Parameters (total): L=6 47,932; L=18 52,564; L=24 54,880; L=30 57,196; L=42 61,828.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from swarmcast.core import keys
    >>> from swarmcast_plugins.predictors.vae import VAE
    >>> vae = VAE(latent_dim=24)
    >>> sum(p.numel() for p in vae.parameters())
    54880
    >>> td = TensorDict({keys.SENDER_PLAN: torch.zeros(5, 16, 3), keys.MSG_ORIGIN: torch.zeros(5, 3)}, [5])
    >>> tuple(vae(td)[keys.PRED_MEAN].shape), tuple(td[keys.MSG_Z].shape)
    ((5, 16, 3), (5, 24))
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from swarmcast.core import keys
from swarmcast.core.contracts import MessagePredictor, MessageSource
from swarmcast.core.keys import NestedKey
from swarmcast.data.features import SENDER_AGED_VALID, SENDER_ORIGIN_AGED, SENDER_PLAN_AGED
from swarmcast.nn.blocks import flat, unflat
from swarmcast.nn.losses import l2, vae_kl
from swarmcast.sim.bezier import shift_plan

# The VAE's own keys (world frame, m; latents in units of the scaled target frame).
VAE_MEAN: NestedKey = ("vae", "mean")  # [*B, P, 3] m, the decoded plan
VAE_STD: NestedKey = ("vae", "std")  # [*B, P, 3] m, sqrt(Sigma_VAE) from validation residuals
VAE_MU_Z: NestedKey = ("vae", "mu_z")  # [*B, L] encoder mean
VAE_LOGVAR_Z: NestedKey = ("vae", "logvar_z")  # [*B, L] encoder log variance


class VAE(MessagePredictor):
    """Joint 48-d trajectory VAE: FC encoder (sender) and FC decoder (receiver), hidden 128, ReLU.

    Args:
        latent_dim: L, the message length (paper: 6, 18, 24, 30, 42; nominal 24).
        hidden: width of the two hidden FC layers on each side (128).
        horizon: P plan samples (16).
        deterministic_message: send ``z = μ_z`` instead of a sample (docs/predictors.md §8 item 7).
        sigma_init: initial ``sqrt(Σ_VAE)`` per element, metres (until :meth:`calibrate`).
        message_source: what :meth:`forward` decodes. ``"auto"``: ``("message","z")`` if the
            tensordict has it, else encode ``("sender","plan")`` first. ``"encode"``: always
            encode (training; safe with a reused tensordict). ``"received"``: always decode the
            received message (closed-loop receiver; never reads the sender's plan).
        message_ages: A, the message ages ``1 … A`` with a calibrated covariance ``Σ_a`` (0 = none).

    Loss terms: ``l2`` (reconstruction against the true plan) and ``kl`` (weight 1e-3, when the
    encoder ran). Calibration: ``Σ_VAE`` = second moment of the validation reconstruction residuals,
    ``Σ_a`` that of the aged messages' residuals (when the batch carries them).
    """

    in_keys = (keys.SENDER_PLAN, keys.MSG_ORIGIN)
    out_keys = (keys.PRED_MEAN, keys.PRED_STD, VAE_MEAN, VAE_STD, keys.MSG_Z, VAE_MU_Z, VAE_LOGVAR_Z)
    decoder_out_keys: tuple[NestedKey, ...] = (keys.PRED_MEAN, keys.PRED_STD, VAE_MEAN, VAE_STD)
    loss_weights = {"kl": 1e-3}

    sigma2: torch.Tensor
    sigma2_age: torch.Tensor

    def __init__(
        self,
        latent_dim: int = 24,
        hidden: int = 128,
        horizon: int = 16,
        deterministic_message: bool = False,
        sigma_init: float = 0.05,
        message_source: MessageSource = "auto",
        message_ages: int = 8,
    ) -> None:
        super().__init__()
        if latent_dim < 1:
            raise ValueError(f"VAE.latent_dim must be >= 1 numbers per message, got {latent_dim}")
        if message_ages < 0:
            raise ValueError(f"VAE.message_ages must be >= 0 steps, got {message_ages}")
        self.message_ages = int(message_ages)
        self.latent_dim, self.horizon = latent_dim, horizon
        self.deterministic_message = deterministic_message
        self.set_message_source(message_source)
        d = 3 * horizon
        self.encoder = nn.Sequential(nn.Linear(d, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.mu_head = nn.Linear(hidden, latent_dim)
        self.logvar_head = nn.Linear(hidden, latent_dim)
        self.decoder = nn.Sequential(
            nn.Linear(latent_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, d),
        )
        self.register_buffer("sigma2", torch.full((horizon, 3), float(sigma_init) ** 2))
        self.register_buffer("sigma2_age", torch.zeros(self.message_ages, horizon, 3))  # 0 = not calibrated

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # A checkpoint saved before the per-age covariance existed: every age uncalibrated.
        if prefix + "sigma2" in state_dict and prefix + "sigma2_age" not in state_dict:
            state_dict[prefix + "sigma2_age"] = torch.zeros_like(self.sigma2_age)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # --- sender ---------------------------------------------------------------------------------

    def encode(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Sender side: ``("sender","plan")`` → ``("message","z")``, ``("vae","mu_z"|"logvar_z")``."""
        plan = tensordict.get(keys.SENDER_PLAN)
        batch_shape = plan.shape[:-2]
        h = self.encoder(flat(tensordict, keys.SENDER_PLAN, batch_shape).flatten(1))
        mu, logvar = self.mu_head(h), self.logvar_head(h)
        if self.deterministic_message:
            z = mu
        else:
            # Clamped only inside the sample: the raw logvar still goes to the KL term.
            z = mu + torch.exp(0.5 * logvar.clamp(-30.0, 20.0)) * torch.randn_like(mu)
        tensordict.set(VAE_MU_Z, unflat(mu, batch_shape))
        tensordict.set(VAE_LOGVAR_Z, unflat(logvar, batch_shape))
        tensordict.set(keys.MSG_Z, unflat(z, batch_shape))
        return tensordict

    # --- receiver -------------------------------------------------------------------------------

    def decode(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Receiver side: ``("message","z")`` + ``("message","origin")`` → world-frame reconstruction.

        If the tensordict carries ``("message","age")`` (closed loop: the plan was made ``age`` steps
        ago), the reconstruction is re-aligned to now with :func:`swarmcast.sim.bezier.shift_plan`.
        """
        origin = tensordict.get(keys.MSG_ORIGIN)
        batch_shape = origin.shape[:-1]
        offset = self.decoder(flat(tensordict, keys.MSG_Z, batch_shape)).reshape(-1, self.horizon, 3)
        mean = origin[..., None, :] + keys.S_P * unflat(offset, batch_shape)
        age = tensordict.get(keys.MSG_AGE, None)
        if age is not None:
            mean = shift_plan(mean, age.clamp_min(0))
        std = self.sigma2.sqrt().to(mean.dtype).expand(*batch_shape, self.horizon, 3)
        tensordict.set(VAE_MEAN, mean)
        tensordict.set(VAE_STD, std)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, std)
        return tensordict

    # --- training and calibration ---------------------------------------------------------------

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        terms = {"l2": l2(outputs.get(VAE_MEAN), batch.get(keys.TARGET_PLAN))}
        if VAE_MU_Z in outputs.keys(include_nested=True):
            terms["kl"] = vae_kl(outputs.get(VAE_MU_Z), outputs.get(VAE_LOGVAR_Z))
        return terms

    def calibration_residuals(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        out = {"reconstruction": (outputs.get(VAE_MEAN) - batch.get(keys.TARGET_PLAN)).detach()}
        if self.message_ages and SENDER_PLAN_AGED in batch.keys(include_nested=True):
            out["reconstruction_age"] = self.aged_residuals(batch)
        return out

    @torch.no_grad()
    def aged_residuals(self, batch: TensorDictBase) -> torch.Tensor:
        """``[b, A', P, 3]`` m: ``decode(encode(U_j^{k−a}), p̂_j(k−a), age a) − U_j^k`` for the batch's
        aged plans ``a = 1 … A'`` (``A' = min(A, the batch's ages)``); NaN where there was no message.

        The message is sampled as the closed loop's would be, under a forked RNG, so the calibration
        leaves the training's random stream as it was.
        """
        plan = batch.get(SENDER_PLAN_AGED)[:, : self.message_ages]  # [b,A',P,3]
        b, A = plan.shape[:2]
        origin = batch.get(SENDER_ORIGIN_AGED)[:, :A]
        age = torch.arange(1, A + 1, device=plan.device).expand(b, A)
        sub = TensorDict({keys.SENDER_PLAN: plan.reshape(b * A, self.horizon, 3),
                          keys.MSG_ORIGIN: origin.reshape(b * A, 3), keys.MSG_AGE: age.reshape(b * A)},
                         batch_size=[b * A], device=plan.device)
        devices = [plan.device] if plan.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            mean = self.decode(self.encode(sub)).get(VAE_MEAN).reshape(b, A, self.horizon, 3)
        residual = mean - batch.get(keys.TARGET_PLAN)[:, None].to(mean.dtype)
        valid = batch.get(SENDER_AGED_VALID)[:, :A, None, None]
        return torch.where(valid, residual, torch.full_like(residual, float("nan")))

    def calibrate(self, residuals: dict[str, torch.Tensor]) -> None:
        if "reconstruction" in residuals:
            self.estimate_sigma(residuals["reconstruction"].to(self.sigma2.device))
        if "reconstruction_age" in residuals and self.message_ages:
            self.estimate_age_sigma(residuals["reconstruction_age"].to(self.sigma2.device))

    @torch.no_grad()
    def estimate_sigma(self, residuals: torch.Tensor, floor: float = 1e-6) -> torch.Tensor:
        """Set ``Σ_VAE`` from validation residuals ``Ũ_VAE − U`` ``[n, P, 3]`` (m); returns it ``[P, 3]`` m².

        Second moment per element (bias included), floored at ``floor`` m² (docs/predictors.md §2.5).
        """
        if residuals.shape[-2:] != self.sigma2.shape:
            raise ValueError(f"residuals must be [n, {self.horizon}, 3], got {tuple(residuals.shape)}")
        second = residuals.reshape(-1, self.horizon, 3).to(self.sigma2.dtype).pow(2).mean(0)
        self.sigma2.copy_(second.clamp_min(floor))
        return self.sigma2.clone()

    @torch.no_grad()
    def estimate_age_sigma(self, residuals: torch.Tensor, floor: float = 1e-6) -> torch.Tensor:
        """Set ``Σ_a`` from held-out aged residuals ``[n, A', P, 3]`` (m; NaN = no message of that age);
        returns ``sigma2_age`` ``[A, P, 3]`` m².

        Row ``a − 1`` (``a ≤ min(A, A')``) = the second moment over the samples with an age-``a``
        message, floored at ``floor`` m²; a row without any such sample stays as it was.
        """
        if residuals.dim() != 4 or residuals.shape[-2:] != self.sigma2.shape:
            raise ValueError(f"aged residuals must be [n, A, {self.horizon}, 3], got {tuple(residuals.shape)}")
        for a in range(min(self.message_ages, residuals.shape[1])):
            rows = residuals[:, a].to(self.sigma2_age.dtype)
            ok = torch.isfinite(rows).all(-1).all(-1)
            if bool(ok.any()):
                self.sigma2_age[a].copy_(rows[ok].pow(2).mean(0).clamp_min(floor))
        return self.sigma2_age.clone()
