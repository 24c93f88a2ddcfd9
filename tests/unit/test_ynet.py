"""YNet3D (docs/predictors.md §2.2): voxel rendering, heatmaps, soft-argmax, teacher forcing, the BCE loss, training.

The model tests use a small grid (4×8×8 voxels) and narrow channels so they run in seconds on the
shared 2-core box; the code path is the default one. Samples come from a tiny real rollout
(:func:`swarmcast.testing.tiny_samples`).
"""

from __future__ import annotations

import io

import pytest
import torch

from swarmcast.core import keys
from swarmcast.nn.losses import ynet_bce
from swarmcast.nn.unet import UNetDecoder3d, UNetEncoder3d, soft_argmax3d
from swarmcast.testing import tiny_samples
from swarmcast.train.task import PredictionTask
from swarmcast_plugins.predictors.ynet import YNET_GOAL_LOGITS, YNET_TARGET_HEATMAP, YNET_TRAJ_LOGITS, YNet3D

P = 16
SMALL = {"grid": (4, 8, 8), "voxel": 0.8, "encoder_channels": (8, 16), "decoder_channels": (16, 8)}
YNET_KEYS = (YNET_GOAL_LOGITS, YNET_TRAJ_LOGITS, YNET_TARGET_HEATMAP)


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def samples():
    return tiny_samples(8)


def small(seed: int = 0, **kw) -> YNet3D:
    torch.manual_seed(seed)
    return YNet3D(**{**SMALL, **kw})


def inputs(model: YNet3D, td, with_plan: bool):
    extra = (keys.TARGET_PLAN,) if with_plan else ()
    return td.select(*model.in_keys, *extra).clone()


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# --- architecture ---------------------------------------------------------------------------------


def test_parameter_count_matches_the_spec():
    assert n_params(YNet3D()) == 3_285_802  # §2.2 / §6: 21 input channels, [16,32,32,64], [64,32,32,16]
    wide = (32, 32, 64, 64, 64)
    assert n_params(UNetEncoder3d(21, wide)) + n_params(UNetDecoder3d(wide, (64, 64, 64, 32, 32))) + n_params(
        UNetDecoder3d(wide, (64, 64, 64, 32, 32), extra_channels=2)) == 4_961_066  # paper widths in 3-D


def test_unet_keeps_the_grid_for_coarse_and_odd_grids():
    for grid in ((16, 32, 32), (8, 16, 16), (3, 6, 5)):
        enc = UNetEncoder3d(2, (4, 4, 4, 8))
        dec = UNetDecoder3d((4, 4, 4, 8), (8, 4, 4, 4), out_channels=3)
        out = dec(enc(torch.zeros(1, 2, *grid)))
        assert out.shape == (1, 3, *grid)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError):
        YNet3D(grid=(8, 16))
    with pytest.raises(ValueError):
        YNet3D(waypoints=(16,))
    with pytest.raises(ValueError):
        YNet3D(box_offset=(1.0, 0.0))
    with pytest.raises(ValueError):
        YNet3D(eval_chunk=0)
    with pytest.raises(ValueError):
        UNetDecoder3d((8, 16), (16, 8, 4))


# --- rendering, heatmaps, soft-argmax ---------------------------------------------------------------


def test_box_is_centred_on_the_target_with_the_spec_extent():
    model = YNet3D()
    xs, ys, zs = (c * keys.S_P for c in model.centres)  # metres
    assert (len(zs), len(ys), len(xs)) == (16, 32, 32)
    torch.testing.assert_close(xs[0], torch.tensor(-3.1))
    torch.testing.assert_close(xs[-1], torch.tensor(3.1))
    torch.testing.assert_close(zs[0], torch.tensor(-1.5))
    torch.testing.assert_close(zs.mean(), torch.tensor(0.0))
    shifted = YNet3D(grid=(8, 16, 16), voxel=0.6, box_offset=(1.2, 0.0, 0.0))  # the small recipe's box
    xs, ys, zs = (c * keys.S_P for c in shifted.centres)
    torch.testing.assert_close(torch.stack([xs[0], xs[-1], ys[0], zs[-1]]), torch.tensor([-3.3, 5.7, -4.5, 2.1]))


def voxel_of(model: YNet3D, point_m: torch.Tensor) -> tuple[int, int, int]:
    """(d, h, w) index of the voxel containing a point in metres (target frame)."""
    D, H, W = model.grid
    half = torch.tensor([W, H, D]) * model.voxel / 2
    ix, iy, iz = ((point_m + half) / model.voxel).floor().long().tolist()
    return iz, iy, ix


def test_heatmap_target_peaks_at_the_true_voxel():
    model = YNet3D()
    points = torch.tensor([[0.05, -0.05, 0.02], [1.23, -2.07, 0.51], [-3.0, 3.05, -1.45], [0.31, 0.29, -0.09]])
    maps = model.heatmaps(points / keys.S_P)  # [4, D, H, W]
    assert maps.shape == (4, 16, 32, 32)
    for point, vol in zip(points, maps, strict=True):
        flat_idx = int(vol.argmax())
        d, rest = divmod(flat_idx, 32 * 32)
        h, w = divmod(rest, 32)
        assert (d, h, w) == voxel_of(model, point), point
        assert vol.max().item() == pytest.approx(1.0)  # peak 1
        assert vol.min().item() >= 0.0


def test_points_outside_the_box_are_clamped_to_its_border():
    model = YNet3D()
    far = torch.tensor([[10.0, -10.0, 5.0]]) / keys.S_P
    vol = model.heatmaps(far)[0]
    d, rest = divmod(int(vol.argmax()), 32 * 32)
    h, w = divmod(rest, 32)
    assert (d, h, w) == (15, 0, 31)
    clamped = model.clamp_to_box(far) * keys.S_P
    torch.testing.assert_close(clamped, torch.tensor([[3.1, -3.1, 1.5]]))


@pytest.mark.parametrize("grid_voxel", [((16, 32, 32), 0.2), ((8, 16, 16), 0.4)])
def test_soft_argmax_of_a_heatmap_recovers_its_point(grid_voxel):
    grid, voxel = grid_voxel
    model = YNet3D(grid=grid, voxel=voxel, encoder_channels=(4,), decoder_channels=(4,))
    g = torch.Generator().manual_seed(0)
    D, H, W = grid
    inner = (torch.tensor([W, H, D]) * voxel / 2 - 2 * voxel)  # away from the border
    points = (torch.rand(50, 3, generator=g) * 2 - 1) * inner  # metres
    maps = model.heatmaps(points / keys.S_P)
    recovered = soft_argmax3d(maps.clamp_min(1e-30).log(), model.centres) * keys.S_P
    err = (recovered - points).abs().amax().item()
    assert err < voxel / 2, err  # half a voxel (in fact ≈1e-3 voxel for σ = 1 voxel)


def test_obstacle_channel_is_minus_one_inside_zero_on_the_surface_one_far_away():
    model = YNet3D(grid=(1, 1, 3), voxel=0.4, encoder_channels=(4,), decoder_channels=(4,))
    # Voxel centres x = -0.4, 0, 0.4 m (y = z = 0). One ellipsoid at the origin with x semi-axis 0.4 m
    # (surface at x = ±0.4), a second one far away.
    obstacles = torch.tensor([[[0.0, 0.0, 0.0, 0.4, 1.0, 1.0], [50.0, 50.0, 50.0, 0.1, 0.1, 0.1]]]) / keys.S_P
    hist = torch.zeros(1, 21, 3)
    x = model.render_inputs(hist, obstacles)
    assert x.shape == (1, 21, 1, 1, 3)
    torch.testing.assert_close(x[0, 0, 0, 0], torch.tensor([0.0, -1.0, 0.0]), rtol=0, atol=1e-6)
    far = torch.tensor([[[10.0, 0.0, 0.0, 0.1, 0.1, 0.1]] * 2]) / keys.S_P
    torch.testing.assert_close(model.render_inputs(hist, far)[0, 0].flatten(), torch.ones(3))
    # History channels: distance to each of the last 20 positions, /S_P.
    hist[:, -1] = torch.tensor([0.2, 0.0, 0.0]) / keys.S_P  # target frame
    dist = model.render_inputs(hist, obstacles)[0, -1, 0, 0]
    torch.testing.assert_close(dist, torch.tensor([0.6, 0.2, 0.2]) / keys.S_P, rtol=0, atol=1e-6)
    assert model.render_inputs(hist, obstacles)[0, 1:-1].abs().max().item() == pytest.approx(0.2, abs=1e-6)


# --- forward: shapes, keys, frame, teacher forcing ----------------------------------------------------


def test_output_shapes_and_keys(samples):
    model = small().eval()
    td = samples[:6].reshape(2, 3)
    out = model(inputs(model, td, with_plan=False))
    for key in (keys.PRED_MEAN, keys.PRED_STD):
        assert out[key].shape == (2, 3, P, 3)
        assert bool(torch.isfinite(out[key]).all())
    for key in YNET_KEYS:  # closed loop: no ground truth, no loss volumes
        assert key not in out.keys(include_nested=True)
    with_plan = model(inputs(model, td, with_plan=True))
    for key in YNET_KEYS:
        assert with_plan[key].shape == (2, 3, P, 4, 8, 8)
    flat_out = model(inputs(model, td.reshape(-1), with_plan=False))
    torch.testing.assert_close(flat_out[keys.PRED_MEAN], out[keys.PRED_MEAN].reshape(6, P, 3))
    # Predictions stay inside the box around p̂_j(k).
    offset = (out[keys.PRED_MEAN] - td[keys.FRAME_ORIGIN][..., None, :]).abs()
    assert bool((offset <= torch.tensor([3.2, 3.2, 1.6]) + 1e-5).all())


def test_chunked_evaluation_matches_one_pass(samples):
    model = small().eval()
    chunked = small(eval_chunk=3).eval()
    with torch.no_grad():
        a = model(inputs(model, samples, with_plan=True))
        b = chunked(inputs(model, samples, with_plan=True))
    for key in (keys.PRED_MEAN, *YNET_KEYS):
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-5)


def test_world_frame_offset(samples):
    model = small().eval()
    td = inputs(model, samples, with_plan=True)
    moved = td.clone()
    shift = torch.tensor([10.0, -4.0, 2.5])
    moved.set(keys.FRAME_ORIGIN, td[keys.FRAME_ORIGIN] + shift)
    moved.set(keys.TARGET_PLAN, td[keys.TARGET_PLAN] + shift)
    a, b = model(td.clone()), model(moved)
    torch.testing.assert_close(b[keys.PRED_MEAN], a[keys.PRED_MEAN] + shift, rtol=0, atol=1e-4)
    torch.testing.assert_close(b[YNET_TARGET_HEATMAP], a[YNET_TARGET_HEATMAP], rtol=0, atol=1e-5)


def test_teacher_forcing_only_in_training_mode(samples):
    model = small()
    td = inputs(model, samples, with_plan=True)
    other_plan = td.clone()
    other_plan.set(keys.TARGET_PLAN, td[keys.TARGET_PLAN] + torch.tensor([0.8, -0.8, 0.4]))

    model.train()
    a, b = model(td.clone()), model(other_plan.clone())
    # Training: the trajectory decoder is fed the ground-truth waypoints ...
    assert not torch.allclose(a[keys.PRED_MEAN], b[keys.PRED_MEAN])
    # ... so the goal decoder does not influence the prediction.
    with torch.no_grad():
        for p in model.goal_decoder.parameters():
            p.add_(torch.randn_like(p))
    torch.testing.assert_close(model(td.clone())[keys.PRED_MEAN], a[keys.PRED_MEAN], rtol=0, atol=0)

    model.eval()
    c, d = model(td.clone()), model(other_plan.clone())
    # Evaluation: waypoints come from the goal decoder; the plan only changes the loss targets.
    torch.testing.assert_close(c[keys.PRED_MEAN], d[keys.PRED_MEAN], rtol=0, atol=0)
    assert not torch.allclose(c[YNET_TARGET_HEATMAP], d[YNET_TARGET_HEATMAP])
    no_plan = model(inputs(model, samples, with_plan=False))
    torch.testing.assert_close(no_plan[keys.PRED_MEAN], c[keys.PRED_MEAN], rtol=0, atol=0)
    assert not torch.allclose(c[keys.PRED_MEAN], a[keys.PRED_MEAN])


# --- gradients, loss, training ------------------------------------------------------------------------


def test_gradients_reach_every_parameter(samples):
    # Training batch: the BCE on both decoders trains the encoder and both decoders.
    model = small().train()
    out = model(inputs(model, samples, with_plan=True))
    ynet_bce(out[YNET_GOAL_LOGITS], out[YNET_TRAJ_LOGITS], out[YNET_TARGET_HEATMAP]).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name
    # No ground truth: the prediction reaches the goal decoder through the soft-argmax waypoints.
    model = small().train()
    out = model(inputs(model, samples, with_plan=False))
    out[keys.PRED_MEAN].sum().backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name


def test_ynet_bce_matches_torch_and_scales():
    g = torch.Generator().manual_seed(0)
    goal, traj = torch.randn(2, P, 2, 3, 3, generator=g), torch.randn(2, P, 2, 3, 3, generator=g)
    target = torch.rand(2, P, 2, 3, 3, generator=g)
    bce = torch.nn.BCEWithLogitsLoss()
    expected = 1000.0 * (bce(goal, target) + bce(traj, target))
    torch.testing.assert_close(ynet_bce(goal, traj, target), expected)
    torch.testing.assert_close(ynet_bce(goal, traj, target, loss_scale=1.0), expected / 1000.0)


def test_prediction_task_adds_the_bce_term_and_calibrates_the_std(samples):
    model = small(loss_scale=10.0)
    task = PredictionTask(model, loss_weights={"bce": 2.0})  # YNet3D weighs its own l2 term 0
    model.train()
    terms = task._losses(samples.clone())
    assert "bce" in terms and "nll" not in terms and "kl" not in terms
    torch.testing.assert_close(terms["loss"], 2.0 * terms["bce"])
    with pytest.raises(ValueError, match="bcee"):
        PredictionTask(small(), loss_weights={"bcee": 1.0})._losses(samples.clone())
    out = model(samples.clone())
    expected = ynet_bce(out[YNET_GOAL_LOGITS], out[YNET_TRAJ_LOGITS], out[YNET_TARGET_HEATMAP], 10.0)
    torch.testing.assert_close(terms["bce"], expected)
    # Other predictors own other terms, so they get no bce term.
    from swarmcast_plugins.predictors.lia import LIA

    assert "bce" not in PredictionTask(LIA(hidden=8))._losses(samples.clone())
    # Validation residuals of its own prediction set the std buffer (as LIA).
    out = model.eval()(samples.clone())
    assert set(model.calibration_residuals(out, samples)) == {"prediction"}
    residuals = torch.full((10, P, 3), 0.3)
    task.calibrate({"prediction": residuals})
    out = model.eval()(inputs(model, samples, with_plan=False))
    torch.testing.assert_close(out[keys.PRED_STD], torch.full((8, P, 3), 0.3))
    with pytest.raises(ValueError):
        model.estimate_std(torch.zeros(4, 8, 3))


def test_overfits_a_tiny_batch(samples):
    """200 Adam steps on 8 real samples: the BCE in excess of its floor (the targets' entropy: soft
    targets cannot be matched with zero BCE) falls ≥10×, and the closed-loop-mode error falls too."""
    model = small()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    plan = samples[keys.TARGET_PLAN]

    def eval_error() -> float:
        model.eval()
        with torch.no_grad():
            mean = model(inputs(model, samples, with_plan=False))[keys.PRED_MEAN]
        model.train()
        return (mean - plan).norm(dim=-1).mean().item()

    before = eval_error()
    losses = []
    for _ in range(200):
        out = model(inputs(model, samples, with_plan=True))
        loss = ynet_bce(out[YNET_GOAL_LOGITS], out[YNET_TRAJ_LOGITS], out[YNET_TARGET_HEATMAP])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    t = out[YNET_TARGET_HEATMAP]
    floor = 2 * model.loss_scale * (-(torch.xlogy(t, t) + torch.xlogy(1 - t, 1 - t))).mean().item()
    first, last = losses[0] - floor, min(losses[-10:]) - floor
    after = eval_error()
    print(f"overfit YNet3D: BCE {losses[0]:.1f} -> {min(losses[-10:]):.1f} (floor {floor:.1f}, excess "
          f"{first / last:.0f}x); eval error {before:.3f} -> {after:.3f} m")
    assert last <= first / 10, (first, last)
    assert after <= before / 1.3, (before, after)


def test_state_dict_round_trip(samples):
    model = small(seed=0).eval()
    model.estimate_std(torch.full((4, P, 3), 0.2))
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    buffer.seek(0)
    clone = small(seed=1).eval()
    td = inputs(model, samples, with_plan=False)
    assert not torch.allclose(model(td.clone())[keys.PRED_MEAN], clone(td.clone())[keys.PRED_MEAN])
    clone.load_state_dict(torch.load(buffer, weights_only=True))
    for key in (keys.PRED_MEAN, keys.PRED_STD):
        torch.testing.assert_close(model(td.clone())[key], clone(td.clone())[key], rtol=0, atol=0)
