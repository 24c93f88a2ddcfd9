"""``LinearCodec`` message predictor: a linear autoencoder of the sender's plan, ``L`` numbers on the radio.

The encoder runs on the *sender* j (:meth:`LinearCodec.encode`), the decoder on the *receiver* i
(:meth:`LinearCodec.decode`); :meth:`~swarmcast.core.contracts.MessagePredictor.forward` chains them
(``message_source``), so training runs end to end. Both halves are one ``nn.Linear`` each and the
message is deterministic (``z`` is the encoder's output, no sampling)::

    encode  reads   ("sender","plan") [*B,P,3] (U_j − p̂_j) / S_P
            writes  ("message","z") [*B,L]
    decode  reads   ("message","z") [*B,L], ("message","origin") [*B,3] m world,
                    optional ("message","age") [*B] (a plan made age steps ago: shifted to now)
            writes  ("linear_codec","mean"|"std") [*B,P,3] m (its own keys),
                    ("pred","mean"), ("pred","std") (copies)

The std is the buffer ``rmse`` ``[P,3]`` (m, no gradient): ``std_init`` until
:meth:`LinearCodec.calibrate` sets it to the per-step, per-axis RMSE of its own reconstruction on
the validation set, which is what a fusion weighs the message by.

Parameters: ``48 L + L + 48 L + 48`` (L = 12: 1,212).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from swarmcast.core import keys
    >>> from swarmcast_example_plugins import LinearCodec
    >>> codec = LinearCodec(latent_dim=12)
    >>> sum(p.numel() for p in codec.parameters())
    1212
    >>> td = TensorDict({keys.SENDER_PLAN: torch.zeros(5, 16, 3), keys.MSG_ORIGIN: torch.zeros(5, 3)}, [5])
    >>> tuple(codec(td)[keys.PRED_MEAN].shape), tuple(td[keys.MSG_Z].shape)
    ((5, 16, 3), (5, 12))
"""

from __future__ import annotations

import torch
from swarmcast.core import keys
from swarmcast.core.contracts import MessagePredictor, MessageSource
from swarmcast.core.keys import NestedKey
from swarmcast.sim.bezier import shift_plan
from tensordict import TensorDictBase
from torch import nn

# LinearCodec's own keys (m, world frame).
LC_MEAN: NestedKey = ("linear_codec", "mean")  # [*B, P, 3] the decoded (re-aligned) plan
LC_STD: NestedKey = ("linear_codec", "std")  # [*B, P, 3] the calibrated RMSE per step and axis


class LinearCodec(MessagePredictor):
    """Linear encoder ``48 → L`` on the sender, linear decoder ``L → 48`` (+ origin) on the receiver.

    Args:
        latent_dim: ``L``, numbers per message (≥ 1).
        horizon: P plan samples (16).
        std_init: the std (m, every step and axis) until :meth:`calibrate` (> 0).
        message_source: what ``forward`` decodes: ``"auto"`` (``("message","z")`` if present, else
            encode first), ``"encode"`` (always encode: training), ``"received"`` (decode only).

    Loss terms: ``l2`` of its own reconstruction against the true plan. Calibration: ``rmse`` =
    per-step, per-axis RMSE of the validation residuals ``("linear_codec","mean") − U``.
    """

    in_keys = (keys.SENDER_PLAN, keys.MSG_ORIGIN)
    out_keys = (keys.PRED_MEAN, keys.PRED_STD, LC_MEAN, LC_STD, keys.MSG_Z)
    decoder_out_keys = (keys.PRED_MEAN, keys.PRED_STD, LC_MEAN, LC_STD)

    rmse: torch.Tensor

    def __init__(self, latent_dim: int = 12, horizon: int = 16, std_init: float = 0.1,
                 message_source: MessageSource = "auto") -> None:
        super().__init__()
        if int(latent_dim) != latent_dim or latent_dim < 1:
            raise ValueError(f"LinearCodec.latent_dim must be an integer >= 1, got {latent_dim}")
        if not std_init > 0:
            raise ValueError(f"LinearCodec.std_init must be > 0 metres, got {std_init}")
        self.latent_dim, self.horizon = int(latent_dim), horizon
        self.set_message_source(message_source)
        self.encoder = nn.Linear(3 * horizon, self.latent_dim)
        self.decoder = nn.Linear(self.latent_dim, 3 * horizon)
        self.register_buffer("rmse", torch.full((horizon, 3), float(std_init)))

    # --- sender -----------------------------------------------------------------------------------

    def encode(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Sender side: ``("sender","plan")`` ``[*B,P,3]`` → ``("message","z")`` ``[*B,L]``."""
        plan = tensordict.get(keys.SENDER_PLAN)
        tensordict.set(keys.MSG_Z, self.encoder(plan.flatten(-2).to(self.encoder.weight.dtype)))
        return tensordict

    # --- receiver ---------------------------------------------------------------------------------

    def decode(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Receiver side: ``("message","z")`` + ``("message","origin")`` → the plan in metres, world frame,
        shifted by ``("message","age")`` samples when present."""
        z = tensordict.get(keys.MSG_Z)
        origin = tensordict.get(keys.MSG_ORIGIN)
        offset = self.decoder(z.to(self.decoder.weight.dtype)).unflatten(-1, (self.horizon, 3))
        mean = origin[..., None, :].to(offset.dtype) + keys.S_P * offset
        age = tensordict.get(keys.MSG_AGE, None)
        if age is not None:
            mean = shift_plan(mean, age.long().clamp_min(0))
        std = self.rmse.to(mean.dtype).expand_as(mean)
        tensordict.set(LC_MEAN, mean)
        tensordict.set(LC_STD, std)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, std)
        return tensordict

    # --- training and calibration -----------------------------------------------------------------

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        mean = outputs.get(LC_MEAN)
        return {"l2": (mean - batch.get(keys.TARGET_PLAN).to(mean.dtype)).square().mean()}

    def calibration_residuals(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        mean = outputs.get(LC_MEAN)
        return {"reconstruction": (mean - batch.get(keys.TARGET_PLAN).to(mean.dtype)).detach()}

    @torch.no_grad()
    def calibrate(self, residuals: dict[str, torch.Tensor], floor: float = 1e-3) -> None:
        """``rmse`` ← ``sqrt(mean(residual²))`` per step and axis over the validation epoch, ≥ ``floor`` m."""
        res = residuals.get("reconstruction")
        if res is None or res.numel() == 0:
            return
        rms = res.reshape(-1, *self.rmse.shape).to(self.rmse).square().mean(0).sqrt()
        self.rmse.copy_(rms.clamp_min(floor))
