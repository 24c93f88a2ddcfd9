"""``YNet3D`` predictor: Y-Net (Mangalam et al., ICCV 2021) extended to 3-D voxels (docs/predictors.md §2.2).

Single-agent and sensing-only (other UAVs are not rendered). A voxel box centred on j's current
sensed position p̂_j(k) (world axes; default 16×32×32 voxels of 0.2 m: x, y ∈ [−3.2, 3.2) m,
z ∈ [−1.6, 1.6) m; ``box_offset`` shifts it, see the recipes) holds ``1 + history`` input channels:
an analytic obstacle channel ``clamp(min_m ‖diag(1/r_m)(c − C_m)‖ − 1, −1, 1)`` (replaces Y-Net's
segmentation) and one distance map ``‖c − p̂_j(k−history+1+t)‖ / S_P`` per history step. A 3-D
U-Net encoder feeds

* the goal/waypoint decoder: one logit volume per future step (P = 16);
* the trajectory decoder, which also gets the heatmaps of the waypoints (default steps 8 and 16,
  indices 7 and 15) average-pooled to every encoder scale: the **ground-truth** heatmaps in
  training mode when ``("target","plan")`` is present (teacher forcing, as the reference), otherwise
  heatmaps rendered at the soft-argmax of the goal decoder's waypoint volumes (deterministic K = 1;
  TTST/CWS serve best-of-K and are dropped, docs/predictors.md §8 item 13).

The prediction is the per-step soft-argmax of the trajectory decoder's volumes (always inside the
box of voxel centres). Both decoders are trained with ``BCEWithLogits × loss_scale`` against
Gaussian heatmaps of the ground-truth plan (σ = 1 voxel, peak 1, points outside the box clamped
to its border): the predictor renders them whenever ``("target","plan")`` is in its input (training
and evaluation batches; never in closed loop, where the ground truth is removed) and writes them
with both decoders' logits; its loss terms are ``l2`` and ``bce``
(:func:`swarmcast.nn.losses.ynet_bce`, × ``loss_scale``). The std is a per-step, per-axis
validation RMSE buffer (``rmse``, set by :meth:`YNet3D.calibrate`, as LIA)::

    reads   ("frame","origin") [*B,3] m world, ("target","pos_hist") [*B,H+1,3] target frame (/S_P),
            ("obstacles","params") [*B,2,6] (/S_P); optional ("target","plan") [*B,P,3] m world
            (loss targets and teacher forcing; not declared: closed loop never has it)
    writes  ("ynet","mean") [*B,P,3] m world, ("pred","mean") (a copy), ("pred","std") [*B,P,3] m (buffer);
            with ("target","plan") also ("ynet","goal_logits"|"traj_logits"|"target_heatmap")
            [*B,P,D,H,W] (D = z, H = y, W = x)

Parameters at the defaults (21 input channels, encoder [16,32,32,64], decoders [64,32,32,16]):
3,285,802 (the docs/predictors.md §2.2/§6 count; counted with torch; the grid, voxel and box offset change no count).
Training cost [measured on this shared 2-core box, 1 intra-op thread, batches of 8–24 real samples,
forward + BCE + backward + Adam step]: ≈0.39–0.44 s per sample at the defaults (16×32×32), ≈0.035–0.05 s
per sample on the small recipe's 8×16×16 grid (same channels; halving the channels saves almost
nothing there); evaluation without backward costs ≈0.1–0.15 s (defaults) and ≈0.018 s (8×16×16)
per sample.

Example:
    >>> from swarmcast_plugins.predictors.ynet import YNet3D
    >>> sum(p.numel() for p in YNet3D().parameters())
    3285802
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.core.keys import NestedKey
from swarmcast.nn.blocks import flat, set_rmse_buffer, unflat
from swarmcast.nn.losses import l2, ynet_bce
from swarmcast.nn.unet import UNetDecoder3d, UNetEncoder3d, pool_to, soft_argmax3d

# Y-Net's own keys; D, H, W = voxels along z, y, x of the box around p̂_j(k).
YNET_MEAN: NestedKey = ("ynet", "mean")  # [*B, P, 3] m world, the soft-argmax plan
YNET_GOAL_LOGITS: NestedKey = ("ynet", "goal_logits")  # [*B, P, D, H, W] goal/waypoint decoder logits
YNET_TRAJ_LOGITS: NestedKey = ("ynet", "traj_logits")  # [*B, P, D, H, W] trajectory decoder logits
YNET_TARGET_HEATMAP: NestedKey = ("ynet", "target_heatmap")  # [*B, P, D, H, W] Gaussian of the plan, peak 1

_IN_KEYS: tuple[NestedKey, ...] = (keys.FRAME_ORIGIN, keys.TARGET_POS_HIST, keys.OBSTACLE_PARAMS)


class YNet3D(Predictor):
    """Y-Net in a target-centred voxel box: U-Net encoder, goal decoder, waypoint-conditioned trajectory decoder.

    Args:
        grid: ``(D, H, W)`` voxels along ``(z, y, x)`` (16, 32, 32).
        voxel: voxel edge, metres (0.2); the box is ``grid × voxel`` centred on p̂_j(k) + ``box_offset``.
        box_offset: ``(x, y, z)`` shift of the box centre from p̂_j(k), metres, world axes ((0, 0, 0) =
            the spec's centred box). The simulated swarms fly up to ≈1.5 m/s, mostly along +x, so
            their 16-step plans reach ≈5.3 m ahead and ≈3 m behind; the recipes shift and enlarge the box.
        history: history steps rendered as distance maps (20: ``k−19 … k``; the history holds 21).
        horizon: P future steps (16), one logit volume each.
        encoder_channels: encoder stage widths ([16, 32, 32, 64]; one pool between stages + a final one).
        decoder_channels: widths of both decoders' levels, coarsest first ([64, 32, 32, 16]).
        waypoints: 0-based plan indices whose heatmaps condition the trajectory decoder ((7, 15) =
            steps 8 and 16).
        heatmap_sigma: std of the Gaussian heatmaps, voxels (1).
        loss_scale: factor on the BCE loss term (1000, the reference's ``loss_scale``).
        std_init: initial std buffer value, metres, until :meth:`estimate_std` is called.
        eval_chunk: without gradients (closed loop, evaluation) larger batches run in chunks of this
            many samples, to bound the activation memory (≈13 MB per sample at the defaults; training
            needs ≈34 MB per sample).
    """

    probabilistic = True  # calibrated (validation RMSE) constant std, as LIA
    loss_weights = {"l2": 0.0}  # heatmap BCE only, as the reference trains it (bce weighs 1)
    in_keys = _IN_KEYS
    out_keys = (keys.PRED_MEAN, keys.PRED_STD, YNET_MEAN)

    rmse: torch.Tensor
    xs: torch.Tensor
    ys: torch.Tensor
    zs: torch.Tensor

    def __init__(
        self,
        grid: Sequence[int] = (16, 32, 32),
        voxel: float = 0.2,
        box_offset: Sequence[float] = (0.0, 0.0, 0.0),
        history: int = 20,
        horizon: int = 16,
        encoder_channels: Sequence[int] = (16, 32, 32, 64),
        decoder_channels: Sequence[int] = (64, 32, 32, 16),
        waypoints: Sequence[int] = (7, 15),
        heatmap_sigma: float = 1.0,
        loss_scale: float = 1000.0,
        std_init: float = 0.5,
        eval_chunk: int = 256,
    ) -> None:
        super().__init__()
        grid = tuple(int(g) for g in grid)
        if len(grid) != 3 or min(grid) < 1:
            raise ValueError(f"grid must be three positive voxel counts (D, H, W), got {grid}")
        waypoints = tuple(int(w) for w in waypoints)
        if not waypoints or not all(0 <= w < horizon for w in waypoints):
            raise ValueError(f"waypoints must be plan indices in [0, {horizon}), got {waypoints}")
        box_offset = tuple(float(o) for o in box_offset)
        if len(box_offset) != 3:
            raise ValueError(f"box_offset must be (x, y, z) metres, got {box_offset}")
        if voxel <= 0 or heatmap_sigma <= 0:
            raise ValueError(f"voxel and heatmap_sigma must be > 0, got {voxel}, {heatmap_sigma}")
        self.grid, self.voxel, self.history, self.horizon = grid, float(voxel), history, horizon
        self.box_offset = box_offset
        if eval_chunk < 1:
            raise ValueError(f"eval_chunk must be >= 1, got {eval_chunk}")
        self.eval_chunk = int(eval_chunk)
        self.waypoints, self.heatmap_sigma, self.loss_scale = waypoints, float(heatmap_sigma), float(loss_scale)
        D, H, W = grid
        # Voxel centres along each axis in the target frame (/S_P), the box centred on p̂_j(k) + box_offset.
        for name, n, shift in (("xs", W, box_offset[0]), ("ys", H, box_offset[1]), ("zs", D, box_offset[2])):
            centres = (((torch.arange(n, dtype=torch.float32) + 0.5) - n / 2) * self.voxel + shift) / keys.S_P
            self.register_buffer(name, centres, persistent=False)
        self.encoder = UNetEncoder3d(1 + history, encoder_channels)
        self.goal_decoder = UNetDecoder3d(encoder_channels, decoder_channels, horizon)
        self.traj_decoder = UNetDecoder3d(encoder_channels, decoder_channels, horizon, extra_channels=len(waypoints))
        self.register_buffer("rmse", torch.full((horizon, 3), float(std_init)))

    # --- rendering (all in the target frame, /S_P) -----------------------------------------------
    @property
    def centres(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Voxel-centre coordinates ``(x [W], y [H], z [D])`` in the target frame (/S_P)."""
        return self.xs, self.ys, self.zs

    def clamp_to_box(self, points: torch.Tensor) -> torch.Tensor:
        """Points ``[..., 3]`` (target frame, /S_P) clamped to the box of voxel centres."""
        lo = torch.stack([c[0] for c in self.centres]).to(points.dtype)
        hi = torch.stack([c[-1] for c in self.centres]).to(points.dtype)
        return torch.maximum(torch.minimum(points, hi), lo)

    def heatmaps(self, points: torch.Tensor) -> torch.Tensor:
        """Gaussian volumes ``[..., D, H, W]`` (σ = ``heatmap_sigma`` voxels, peak 1) at ``points [..., 3]``
        (target frame, /S_P; clamped to the box). Differentiable in ``points``."""
        p = self.clamp_to_box(points)
        inv = 1.0 / (2.0 * (self.heatmap_sigma * self.voxel / keys.S_P) ** 2)
        gx, gy, gz = (
            torch.exp(-inv * (c.to(p.dtype) - p[..., a, None]) ** 2) for a, c in enumerate(self.centres)
        )
        # Separable: the peak of the product is the product of the 1-D peaks.
        gx, gy, gz = (g / g.amax(dim=-1, keepdim=True) for g in (gx, gy, gz))
        return gz[..., :, None, None] * gy[..., None, :, None] * gx[..., None, None, :]

    def render_inputs(self, hist: torch.Tensor, obstacles: torch.Tensor) -> torch.Tensor:
        """Encoder input ``[n, 1 + history, D, H, W]`` from ``hist [n, ≥history, 3]`` and ``obstacles [n, M, 6]``."""
        if hist.shape[1] < self.history:
            raise ValueError(f"('target', 'pos_hist') must hold at least {self.history} positions, "
                             f"got {hist.shape[1]}")
        pts = hist[:, -self.history :]  # [n, T, 3]
        xs, ys, zs = (c.to(hist.dtype) for c in self.centres)
        dx, dy, dz = ((c - pts[..., a, None]) ** 2 for a, c in enumerate((xs, ys, zs)))
        dist = (dz[..., :, None, None] + dy[..., None, :, None] + dx[..., None, None, :]).sqrt()
        centre, axes = obstacles[..., :3], obstacles[..., 3:].clamp_min(1e-6)
        ox, oy, oz = (((c - centre[..., a, None]) / axes[..., a, None]) ** 2 for a, c in enumerate((xs, ys, zs)))
        level = (oz[..., :, None, None] + oy[..., None, :, None] + ox[..., None, None, :]).sqrt()  # [n, M, D, H, W]
        obstacle = (level.amin(dim=1, keepdim=True) - 1.0).clamp(-1.0, 1.0)
        return torch.cat([obstacle, dist], dim=1)

    # --- forward ---------------------------------------------------------------------------------
    def _run(
        self, hist: torch.Tensor, obstacles: torch.Tensor, plan: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Flat ``[n]`` inputs (target frame; ``plan`` relative to p̂_j(k), /S_P, or None) →
        ``(offset [n,P,3], goal_logits, traj_logits, target heatmaps or None)``."""
        features = self.encoder(self.render_inputs(hist, obstacles))
        goal_logits = self.goal_decoder(features)  # [n, P, D, H, W]
        target = None if plan is None else self.heatmaps(plan)  # [n, P, D, H, W]
        if self.training and target is not None:
            waypoint_maps = target[:, list(self.waypoints)]  # teacher forcing
        else:
            waypoint_maps = self.heatmaps(soft_argmax3d(goal_logits[:, list(self.waypoints)], self.centres))
        traj_logits = self.traj_decoder(pool_to(features, waypoint_maps))
        return soft_argmax3d(traj_logits, self.centres), goal_logits, traj_logits, target

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        origin = tensordict.get(keys.FRAME_ORIGIN)
        batch_shape = origin.shape[:-1]
        hist = flat(tensordict, keys.TARGET_POS_HIST, batch_shape)
        obstacles = flat(tensordict, keys.OBSTACLE_PARAMS, batch_shape)
        plan = None
        if keys.TARGET_PLAN in tensordict.keys(include_nested=True):
            plan = (flat(tensordict, keys.TARGET_PLAN, batch_shape) - origin.reshape(-1, 1, 3)) / keys.S_P
        n = hist.shape[0]
        if torch.is_grad_enabled() or n <= self.eval_chunk:
            parts = [self._run(hist, obstacles, plan)]
        else:  # closed loop / evaluation: bound the activation memory
            parts = [
                self._run(hist[i : i + self.eval_chunk], obstacles[i : i + self.eval_chunk],
                          None if plan is None else plan[i : i + self.eval_chunk])
                for i in range(0, n, self.eval_chunk)
            ]
        offset, goal_logits, traj_logits, target = (
            None if parts[0][t] is None else torch.cat([p[t] for p in parts]) for t in range(4)
        )
        mean = origin[..., None, :] + keys.S_P * unflat(offset, batch_shape)  # target frame → world
        tensordict.set(YNET_MEAN, mean)
        tensordict.set(keys.PRED_MEAN, mean)
        tensordict.set(keys.PRED_STD, self.rmse.to(mean.dtype).expand(*batch_shape, self.horizon, 3))
        if target is not None:
            tensordict.set(YNET_GOAL_LOGITS, unflat(goal_logits, batch_shape))
            tensordict.set(YNET_TRAJ_LOGITS, unflat(traj_logits, batch_shape))
            tensordict.set(YNET_TARGET_HEATMAP, unflat(target, batch_shape))
        return tensordict

    def estimate_std(self, residuals: torch.Tensor, floor: float = 1e-3) -> torch.Tensor:
        """Set the std buffer to the per-step, per-axis RMSE of residuals ``[n, P, 3]`` (m); returns it."""
        return set_rmse_buffer(self.rmse, residuals, floor)

    def loss_terms(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        terms = {"l2": l2(outputs.get(YNET_MEAN), batch.get(keys.TARGET_PLAN))}
        if YNET_GOAL_LOGITS in outputs.keys(include_nested=True):
            terms["bce"] = ynet_bce(outputs.get(YNET_GOAL_LOGITS), outputs.get(YNET_TRAJ_LOGITS),
                                    outputs.get(YNET_TARGET_HEATMAP), self.loss_scale)
        return terms

    def calibration_residuals(self, outputs: TensorDictBase, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return {"prediction": (outputs.get(YNET_MEAN) - batch.get(keys.TARGET_PLAN)).detach()}

    def calibrate(self, residuals: dict[str, torch.Tensor]) -> None:
        if "prediction" in residuals:
            self.estimate_std(residuals["prediction"].to(self.rmse.device))
