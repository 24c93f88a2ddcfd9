"""Learned predictors (EvolveGCN, VAE, BayesFusion, LIA) on synthetic per-sample feature TensorDicts.

No dataset or feature builder is involved: :func:`make_td` draws inputs with the §1 shapes
(docs/predictors.md) and a smooth ground-truth plan, so the tests check the modules' contracts —
batch dims, world frame, gradients, masking, fusion algebra, trainability, serialisation.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable

import pytest
import torch
from tensordict import TensorDict, TensorDictBase

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor
from swarmcast.core.registry import resolve_class_path
from swarmcast.nn.egcn import EGCNOInteraction, normalized_adjacency
from swarmcast_plugins.predictors.evolvegcn import EG_MEAN, EG_STD, EvolveGCN
from swarmcast_plugins.predictors.fusion import BayesFusion, fuse_gaussians
from swarmcast_plugins.predictors.lia import LIA
from swarmcast_plugins.predictors.vae import VAE, VAE_LOGVAR_Z, VAE_MEAN, VAE_MU_Z, VAE_STD
from swarmcast_plugins.predictors.ynet import YNet3D

H, P, NODES, OTHERS, L = 20, 16, 5, 13, 24
DT = 0.2


pytestmark = pytest.mark.usefixtures("one_thread")


def make_td(batch: tuple[int, ...], seed: int = 0, latent: int = L) -> TensorDict:
    """Every §1 key with its shape; positions scaled as the contract says, plan = smooth curve."""
    g = torch.Generator().manual_seed(seed)
    n = math.prod(batch)

    def rnd(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=g)

    origin = 3.0 * rnd(n, 3)
    vel = 0.5 * rnd(n, 3) * DT / keys.S_P  # scaled position change per step
    acc = 0.05 * rnd(n, 3) * DT**2 / keys.S_P
    t_hist = torch.arange(-H, 1, dtype=torch.float32)[None, :, None]
    hist = t_hist * vel[:, None] + 0.002 * rnd(n, H + 1, 3)
    hist[:, -1] = 0.0  # the target frame's origin is p_hat_j(k)
    h = torch.arange(P, dtype=torch.float32)[None, :, None]
    offset = h * vel[:, None] + 0.5 * h**2 * acc[:, None]  # target frame
    plan = origin[:, None] + keys.S_P * offset

    swarm = hist[:, :, None] + 0.8 * rnd(n, 1, OTHERS, 3) + 0.01 * rnd(n, H + 1, OTHERS, 3)
    swarm_mask = torch.rand(n, OTHERS, generator=g) < 0.5
    swarm_mask[:, 0] = True
    graph_pos = torch.cat([hist[:, 1:, None], swarm[:, 1:, : NODES - 1]], dim=2)
    graph_vel = torch.cat(
        [hist[:, 1:, None] - hist[:, :-1, None], swarm[:, 1:, : NODES - 1] - swarm[:, :-1, : NODES - 1]],
        dim=2,
    ) * (keys.S_P / (DT * keys.S_V))
    graph_mask = torch.rand(n, H, NODES, generator=g) < 0.7
    graph_mask[..., 0] = True
    adj = (torch.rand(n, H, NODES, NODES, generator=g) < 0.6).float()
    adj = torch.maximum(adj, adj.transpose(-1, -2))
    pair = graph_mask[..., :, None] & graph_mask[..., None, :]
    adj = adj * pair

    obstacles = torch.cat([rnd(n, 2, 3), 0.3 + torch.rand(n, 2, 3, generator=g)], dim=-1)
    data = {
        keys.FRAME_ORIGIN: origin,
        keys.TARGET_POS_HIST: hist,
        keys.SWARM_POS_HIST: swarm,
        keys.SWARM_MASK: swarm_mask,
        keys.GRAPH_POS: graph_pos,
        keys.GRAPH_VEL: graph_vel,
        keys.GRAPH_MASK: graph_mask,
        keys.GRAPH_ADJ: adj,
        keys.OBSTACLE_PARAMS: obstacles,
        keys.CONTEXT_GOAL: rnd(n, 3),
        keys.PREV_PRED_MEAN: offset + 0.02 * rnd(n, P, 3),
        keys.PREV_PRED_VALID: torch.rand(n, generator=g) < 0.7,
        keys.MSG_Z: rnd(n, latent),
        keys.MSG_ORIGIN: origin.clone(),
        keys.MSG_VALID: torch.rand(n, generator=g) < 0.7,
        keys.MSG_AGE: torch.randint(0, 3, (n,), generator=g),
        keys.SENDER_PLAN: offset.clone(),
        keys.TARGET_PLAN: plan,
    }
    td = TensorDict({}, batch_size=[n])
    for key, value in data.items():
        td.set(key, value)
    return td.reshape(*batch)


def build(name: str, seed: int = 0, hidden: int = 128) -> Predictor:
    torch.manual_seed(seed)
    if name == "EvolveGCN":
        return EvolveGCN(hidden=hidden)
    if name == "VAE":
        return VAE(latent_dim=L, hidden=hidden)
    if name == "BayesFusion":
        return BayesFusion(prior=EvolveGCN(hidden=hidden), observation=VAE(latent_dim=L, hidden=hidden))
    if name == "LIA":
        return LIA(hidden=hidden)
    if name == "YNet3D":
        # A 4×8×8 grid of 1.6 m voxels (the box covers make_td's plans) and narrow channels keep it
        # to seconds; the code path is the default one (full-size checks: tests/unit/test_ynet.py).
        return YNet3D(grid=(4, 8, 8), voxel=1.6, encoder_channels=(8, 16), decoder_channels=(16, 8))
    raise ValueError(name)


NAMES = ["EvolveGCN", "VAE", "BayesFusion", "LIA", "YNet3D"]


def run(model: Predictor, td: TensorDictBase, seed: int = 0) -> TensorDictBase:
    """Forward on exactly the declared in_keys (the contract), with a fixed sampling seed."""
    torch.manual_seed(seed)
    return model(td.select(*model.in_keys).clone())


def inputs_for(name: str, td: TensorDictBase, model: Predictor) -> TensorDictBase:
    """Training-path inputs: the VAE encodes the sender plan (no message yet); the fusion gets a
    message encoded by its own VAE, valid everywhere, so gradients reach both halves."""
    if name == "BayesFusion":
        assert isinstance(model, BayesFusion) and isinstance(model.observation, VAE)
        sub = td.select(*model.in_keys, keys.SENDER_PLAN).clone()
        sub.set(keys.MSG_VALID, torch.ones_like(sub.get(keys.MSG_VALID)))
        return model.observation.encode(sub)
    return td.select(*model.in_keys).clone()


# --- parameter counts (docs/predictors.md §2, §6) ----------------------------------------------------


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_parameter_counts_match_the_spec():
    assert n_params(EvolveGCN(use_goal=False)) == 532_694
    assert n_params(EvolveGCN(use_goal=False, readout="last")) == 516_310
    assert n_params(EvolveGCN()) == 532_694 + 3 * 128  # + goal input to the context encoder
    assert n_params(LIA()) == 353_155
    vae_counts = {6: 47_932, 18: 52_564, 24: 54_880, 30: 57_196, 42: 61_828}
    for latent, count in vae_counts.items():
        assert n_params(VAE(latent_dim=latent)) == count
    encoder = VAE(latent_dim=24)
    assert sum(n_params(m) for m in (encoder.encoder, encoder.mu_head, encoder.logvar_head)) == 28_976
    assert n_params(encoder.decoder) == 25_904
    fusion = BayesFusion(prior=EvolveGCN(use_goal=False))
    assert n_params(fusion) == 587_574


def test_registered_under_their_class_names():
    for name in NAMES:
        cls = resolve_class_path("predictors", name)
        assert cls.__name__ == name and issubclass(cls, Predictor)


# --- shapes, batch dims, world frame --------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_shapes_for_flat_and_closed_loop_batches(name):
    model = build(name).eval()
    td = make_td((2, 3, 4), seed=1)
    out = run(model, td)
    flat_out = run(model, td.reshape(-1))
    for key in (keys.PRED_MEAN, keys.PRED_STD):
        assert out.get(key).shape == (2, 3, 4, P, 3)
        assert flat_out.get(key).shape == (24, P, 3)
        torch.testing.assert_close(out.get(key).reshape(24, P, 3), flat_out.get(key), rtol=1e-5, atol=1e-5)
        assert bool(torch.isfinite(out.get(key)).all())
    assert bool((out.get(keys.PRED_STD) > 0).all())
    for key in model.out_keys:
        assert key in out.keys(include_nested=True), key


@pytest.mark.parametrize("name", NAMES)
def test_world_frame_offset(name):
    model = build(name).eval()
    td = make_td((6,), seed=2)
    shift = torch.tensor([10.0, -4.0, 2.5])
    moved = td.clone()
    moved.set(keys.FRAME_ORIGIN, td.get(keys.FRAME_ORIGIN) + shift)
    moved.set(keys.MSG_ORIGIN, td.get(keys.MSG_ORIGIN) + shift)
    a, b = run(model, td), run(model, moved)
    torch.testing.assert_close(b.get(keys.PRED_MEAN), a.get(keys.PRED_MEAN) + shift, rtol=0, atol=1e-4)
    torch.testing.assert_close(b.get(keys.PRED_STD), a.get(keys.PRED_STD), rtol=0, atol=1e-6)


def test_predictions_start_near_the_origin_in_metres():
    # The offset is scaled by S_P: a zero network output must land exactly on the origin.
    model = LIA().eval()
    for p in model.decoder.mean_head.parameters():
        torch.nn.init.zeros_(p)
    td = make_td((3,), seed=3)
    mean = run(model, td).get(keys.PRED_MEAN)
    torch.testing.assert_close(mean, td.get(keys.FRAME_ORIGIN)[:, None].expand(3, P, 3))


# --- gradients ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_gradients_reach_every_parameter(name):
    model = build(name).train()
    td = make_td((16,), seed=4)
    torch.manual_seed(0)
    out = model(inputs_for(name, td, model))
    (out.get(keys.PRED_MEAN).sum() + out.get(keys.PRED_STD).sum()).backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None, f"{name}.{pname} got no gradient"
        assert bool(p.grad.abs().sum() > 0), f"{name}.{pname} got an all-zero gradient"


def test_vae_gradient_goes_through_the_reparameterisation():
    model = VAE().train()
    td = make_td((8,), seed=5)
    out = model(td.select(*model.in_keys).clone())
    out.get(keys.PRED_MEAN).sum().backward()
    # The log-variance head only influences the mean through the sampled z.
    assert bool(model.logvar_head.weight.grad.abs().sum() > 0)
    z, mu = out.get(keys.MSG_Z), out.get(VAE_MU_Z)
    assert not torch.allclose(z, mu)


# --- EvolveGCN-O ----------------------------------------------------------------------------------


def test_evolved_weights_differ_across_time_steps():
    torch.manual_seed(0)
    net = EGCNOInteraction()
    for layer in net.layers:
        w = layer.evolve(H)
        assert w.shape == (H, layer.d_in, layer.d_out)
        step_change = (w[1:] - w[:-1]).abs().amax(dim=(1, 2))
        # Every step moves W; at init the LSTM map is contractive, so the moves shrink towards a
        # fixed point (≈5e-2 → ≈5e-5 over 20 steps) — hence a small per-step threshold.
        assert bool((step_change > 1e-6).all()), step_change
        assert (w[-1] - w[0]).abs().max().item() > 1e-2


def test_node_zero_readout_equals_the_full_graph_propagation():
    """The last layer propagates only node 0's row; the readout must equal that of every node's
    embeddings computed by the layers as written (Z_t = ReLU(Â_t Z_{t-1} W_t)), gradients included."""
    torch.manual_seed(3)
    net = EGCNOInteraction(hidden=16, out_dim=8)
    x = torch.randn(6, H, 5, 6, requires_grad=True)
    mask = torch.rand(6, H, 5) > 0.3
    mask[:, :, 0] = True
    adj = (torch.rand(6, H, 5, 5) > 0.5).float()
    ours = net(x, mask, adj)
    a_hat = normalized_adjacency(adj, mask)
    z = torch.where(mask[..., None], x, torch.zeros(()))
    for layer in net.layers:
        z = torch.relu(torch.einsum("ntab,ntbi,tio->ntao", a_hat, z, layer.evolve(H)))
    assert z.shape[2] == 5  # every node propagated through both layers
    e = z[:, :, 0]
    w = mask[:, :, 0].float()[..., None]
    reference = torch.relu(net.fc(torch.cat([e[:, -1], (e * w).sum(1) / w.sum(1)], dim=-1)))
    torch.testing.assert_close(ours, reference, rtol=1e-5, atol=1e-6)
    g_ours, = torch.autograd.grad(ours.square().sum(), x)
    g_ref, = torch.autograd.grad(reference.square().sum(), x)
    torch.testing.assert_close(g_ours, g_ref, rtol=1e-5, atol=1e-6)


def test_normalized_adjacency_closed_form_and_masking():
    adj = torch.tensor([[0.0, 1, 1], [1, 0, 0], [1, 0, 0]])
    mask = torch.tensor([True, True, False])
    a_hat = normalized_adjacency(adj, mask)
    # Valid nodes 0,1 with an edge: A + I = [[1,1],[1,1]], degrees 2 → every entry 1/2.
    expected = torch.tensor([[0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.0, 0.0, 0.0]])
    torch.testing.assert_close(a_hat, expected)


def test_masked_graph_nodes_do_not_influence_the_output():
    model = build("EvolveGCN").eval()
    td = make_td((8,), seed=6)
    mask = td.get(keys.GRAPH_MASK)
    assert bool((~mask).any())
    poked = td.clone()
    hidden = ~mask[..., None]
    poked.set(
        keys.GRAPH_POS,
        torch.where(hidden, torch.full_like(td.get(keys.GRAPH_POS), float("nan")), td.get(keys.GRAPH_POS)),
    )
    poked.set(
        keys.GRAPH_VEL,
        torch.where(hidden, 100.0 * torch.randn_like(td.get(keys.GRAPH_VEL)), td.get(keys.GRAPH_VEL)),
    )
    # Edges to or from masked nodes must be ignored as well (valid-valid edges stay as they were).
    both = mask[..., :, None] & mask[..., None, :]
    poked.set(keys.GRAPH_ADJ, torch.where(both, td.get(keys.GRAPH_ADJ), 1.0))
    a, b = run(model, td), run(model, poked)
    torch.testing.assert_close(a.get(keys.PRED_MEAN), b.get(keys.PRED_MEAN), rtol=0, atol=0)
    torch.testing.assert_close(a.get(keys.PRED_STD), b.get(keys.PRED_STD), rtol=0, atol=0)


def test_graph_edges_between_valid_nodes_matter():
    model = build("EvolveGCN").eval()
    td = make_td((8,), seed=6)
    poked = td.clone()
    poked.set(keys.GRAPH_ADJ, torch.zeros_like(td.get(keys.GRAPH_ADJ)))
    assert not torch.allclose(run(model, td).get(keys.PRED_MEAN), run(model, poked).get(keys.PRED_MEAN))


def test_invalid_previous_prediction_uses_constant_velocity():
    model = build("EvolveGCN").eval()
    td = make_td((8,), seed=7)
    td.set(keys.PREV_PRED_VALID, torch.zeros(8, dtype=torch.bool))
    poked = td.clone()
    poked.set(keys.PREV_PRED_MEAN, torch.full((8, P, 3), float("nan")))
    a, b = run(model, td), run(model, poked)
    torch.testing.assert_close(a.get(keys.PRED_MEAN), b.get(keys.PRED_MEAN), rtol=0, atol=0)
    # ... and the history now matters through that extrapolation.
    moved = td.clone()
    moved.set(keys.TARGET_POS_HIST, td.get(keys.TARGET_POS_HIST) * 3.0)
    assert not torch.allclose(a.get(keys.PRED_MEAN), run(model, moved).get(keys.PRED_MEAN))


def test_masked_swarm_members_do_not_influence_lia():
    model = build("LIA").eval()
    td = make_td((8,), seed=8)
    hidden = ~td.get(keys.SWARM_MASK)[:, None, :, None]
    poked = td.clone()
    poked.set(keys.SWARM_POS_HIST, torch.where(hidden, float("nan"), td.get(keys.SWARM_POS_HIST)))
    torch.testing.assert_close(
        run(model, td).get(keys.PRED_MEAN), run(model, poked).get(keys.PRED_MEAN), rtol=0, atol=0
    )


def test_lia_prediction_of_a_sample_does_not_depend_on_its_batch():
    """Only real swarm members go through LIA's LSTM, packed across the batch: each sample's
    prediction must equal the one it gets alone (a packing error would mix samples' members)."""
    model = build("LIA").eval()
    td = make_td((6,), seed=11)
    mask = td.get(keys.SWARM_MASK)
    assert len({int(m) for m in mask.sum(-1)}) > 1  # samples with different member counts
    together = run(model, td).get(keys.PRED_MEAN)
    for b in range(6):
        alone = run(model, td[b : b + 1]).get(keys.PRED_MEAN)
        torch.testing.assert_close(alone[0], together[b], rtol=1e-5, atol=1e-6)


def test_lia_without_any_swarm_member_predicts_and_trains():
    model = build("LIA")
    td = make_td((4,), seed=12)
    td.set(keys.SWARM_MASK, torch.zeros_like(td.get(keys.SWARM_MASK)))
    mean = run(model, td).get(keys.PRED_MEAN)
    assert torch.isfinite(mean).all()
    mean.square().sum().backward()
    assert model.decoder.mean_head.weight.grad is not None
    assert all(p.grad is None for p in model.other_lstm.parameters())  # nothing to encode


# --- VAE ------------------------------------------------------------------------------------------


def test_vae_encode_then_decode_equals_forward_and_reads_a_received_message():
    model = VAE(deterministic_message=True).eval()
    td = make_td((5,), seed=9)
    full = model(td.select(keys.SENDER_PLAN, keys.MSG_ORIGIN).clone())
    sender = model.encode(td.select(*model.encoder_in_keys).clone())
    torch.testing.assert_close(sender.get(keys.MSG_Z), sender.get(VAE_MU_Z))
    receiver = td.select(keys.MSG_ORIGIN).clone().set(keys.MSG_Z, sender.get(keys.MSG_Z))
    decoded = model.decode(receiver)
    torch.testing.assert_close(decoded.get(keys.PRED_MEAN), full.get(keys.PRED_MEAN))
    # In closed loop ("received") the sender's plan is never read.
    received = VAE(message_source="received")
    received.load_state_dict(model.state_dict())
    assert keys.SENDER_PLAN not in received.in_keys
    out = received(receiver.clone())
    torch.testing.assert_close(out.get(VAE_MEAN), full.get(VAE_MEAN))


def test_vae_std_is_sqrt_of_sigma2_and_estimate_sigma_floors():
    model = VAE()
    out = run(model, make_td((3,), seed=10))
    torch.testing.assert_close(out.get(keys.PRED_STD), torch.full((3, P, 3), 0.05))
    residuals = torch.zeros(100, P, 3)
    residuals[:, 0, 0] = 0.3
    sigma2 = model.estimate_sigma(residuals)
    assert sigma2[0, 0].item() == pytest.approx(0.09)
    assert sigma2[1, 1].item() == pytest.approx(1e-6)
    assert model.sigma2.requires_grad is False
    with pytest.raises(ValueError):
        model.estimate_sigma(torch.zeros(4, 8, 3))


def test_lia_estimate_std_sets_the_rmse_buffer():
    model = LIA()
    residuals = torch.full((10, P, 3), 0.2)
    residuals[::2] = -0.2
    model.estimate_std(residuals)
    out = run(model.eval(), make_td((4,), seed=11))
    torch.testing.assert_close(out.get(keys.PRED_STD), torch.full((4, P, 3), 0.2))


# --- Bayesian fusion ------------------------------------------------------------------------------


def test_fusion_matches_the_closed_form_and_keeps_the_prior_without_a_message():
    """``age_policy="cutoff"`` (the fusion before the per-age covariance): every valid message it is
    given, whatever its age, is fused with Σ_VAE (tests/unit/test_age_fusion.py: the covariance policy)."""
    torch.manual_seed(0)
    fusion = BayesFusion(prior=EvolveGCN(), observation=VAE(latent_dim=L), age_policy="cutoff").eval()
    assert not fusion.age_aware and keys.MSG_AGE not in fusion.in_keys
    fusion.observation.estimate_sigma(
        0.1 * torch.randn(200, P, 3, generator=torch.Generator().manual_seed(0))
    )
    td = make_td((12,), seed=12)
    valid = td.get(keys.MSG_VALID)
    assert bool(valid.any()) and bool((~valid).any())
    out = run(fusion, td)
    mu_p, s_p = out.get(EG_MEAN), out.get(EG_STD)
    mu_o, s_o = out.get(VAE_MEAN), out.get(VAE_STD)
    var_p, var_o = s_p**2, s_o**2
    mean = (var_o * mu_p + var_p * mu_o) / (var_p + var_o)
    std = (var_p * var_o / (var_p + var_o)).sqrt()
    v = valid[:, None, None]
    torch.testing.assert_close(out.get(keys.PRED_MEAN), torch.where(v, mean, mu_p))
    torch.testing.assert_close(out.get(keys.PRED_STD), torch.where(v, std, s_p))
    assert bool((out.get(keys.PRED_STD)[valid] < s_p[valid]).all())  # a message always sharpens

    # Same weights, no message at all → exactly the prior predictor's output.
    no_msg = td.exclude(keys.MSG_Z, keys.MSG_VALID).select(*fusion.prior.in_keys).clone()
    alone = fusion.prior(no_msg.clone())
    fused = fusion(no_msg.clone())
    torch.testing.assert_close(fused.get(keys.PRED_MEAN), alone.get(keys.PRED_MEAN), rtol=0, atol=0)
    torch.testing.assert_close(fused.get(keys.PRED_STD), alone.get(keys.PRED_STD), rtol=0, atol=0)


def test_fusion_ignores_garbage_in_invalid_messages():
    fusion = build("BayesFusion").train()
    td = make_td((10,), seed=13)
    valid = td.get(keys.MSG_VALID)
    td.set(keys.MSG_Z, torch.where(valid[:, None], td.get(keys.MSG_Z), float("nan")))
    td.set(keys.MSG_ORIGIN, torch.where(valid[:, None], td.get(keys.MSG_ORIGIN), float("nan")))
    out = run(fusion, td)
    assert bool(torch.isfinite(out.get(keys.PRED_MEAN)).all())
    out.get(keys.PRED_MEAN).sum().backward()
    assert all(bool(torch.isfinite(p.grad).all()) for p in fusion.parameters() if p.grad is not None)
    assert td.get(keys.MSG_Z).isnan().any()  # inputs are left untouched


def test_fusion_max_age_and_config_dicts():
    fusion = BayesFusion(
        prior={"class_path": "EvolveGCN", "init_args": {"use_goal": False}},
        observation={"class_path": "swarmcast_plugins.predictors.vae.VAE", "init_args": {"latent_dim": 18}},
        max_age=0,
    ).eval()
    assert isinstance(fusion.prior, EvolveGCN) and not fusion.prior.use_goal
    assert isinstance(fusion.observation, VAE) and fusion.observation.latent_dim == 18
    assert keys.MSG_AGE in fusion.in_keys
    td = make_td((12,), seed=14, latent=18)
    out = run(fusion, td)
    fresh = td.get(keys.MSG_VALID) & (td.get(keys.MSG_AGE) == 0)
    stale = ~fresh
    torch.testing.assert_close(out.get(keys.PRED_MEAN)[stale], out.get(EG_MEAN)[stale], rtol=0, atol=0)
    assert not torch.allclose(out.get(keys.PRED_MEAN)[fresh], out.get(EG_MEAN)[fresh])
    with pytest.raises(ValueError):
        BayesFusion(prior={"init_args": {}})


def test_fusion_encode_mode_trains_both_halves_end_to_end():
    torch.manual_seed(0)
    fusion = BayesFusion(message_source="encode").train()
    assert keys.SENDER_PLAN in fusion.in_keys and keys.MSG_Z not in fusion.in_keys
    td = make_td((8,), seed=18)
    out = fusion(td.select(*fusion.in_keys).clone())
    for key in (VAE_MU_Z, VAE_LOGVAR_Z, keys.MSG_Z, EG_MEAN, VAE_MEAN):
        assert key in out.keys(include_nested=True)
    mean, std = fuse_gaussians(
        out.get(EG_MEAN), out.get(EG_STD), out.get(VAE_MEAN), out.get(VAE_STD)
    )
    torch.testing.assert_close(out.get(keys.PRED_MEAN), mean)
    torch.testing.assert_close(out.get(keys.PRED_STD), std)
    (out.get(keys.PRED_MEAN).sum() + out.get(keys.PRED_STD).sum()).backward()
    assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in fusion.parameters())


def test_a_fused_predictor_keeps_its_priors_own_l2():
    """A fusion's loss has the prior's own L2(μ_EG, U) (``prior.l2``): the prior's mean head gets the
    prior's own error, not only the (1 − gain)-scaled share of the fused error; prior_weight = 0 removes it."""
    from swarmcast.train.task import PredictionTask

    torch.manual_seed(0)
    td = make_td((8,), seed=19)
    td.set(keys.TARGET_PLAN, td[keys.FRAME_ORIGIN][:, None] + torch.randn(8, 16, 3))
    grads = {}
    for weight in (0.0, 1.0):
        torch.manual_seed(0)
        task = PredictionTask(BayesFusion(message_source="encode", prior_weight=weight))
        terms = task._losses(td.clone())
        assert {"l2", "prior.l2", "prior.nll", "observation.kl"} <= set(terms)
        terms["loss"].backward()
        grads[weight] = torch.cat([p.grad.flatten() for p in task.predictor.prior.parameters() if p.grad is not None])
        if weight:
            expected = ((task.predictor.prior(td.clone())[EG_MEAN] - td[keys.TARGET_PLAN]) ** 2).mean()
            torch.testing.assert_close(terms["prior.l2"], expected)
    assert (grads[1.0] - grads[0.0]).abs().max() > 1e-3 * grads[0.0].abs().max()
    plain = PredictionTask(EvolveGCN())._losses(td.clone())
    assert not any(k.startswith("prior.") for k in plain)  # a single EG trains on its own L2 already


def test_fuse_gaussians_edge_cases():
    a, b = torch.tensor([1.0, 1.0, 1.0]), torch.tensor([3.0, 3.0, 3.0])
    std_p, std_o = torch.tensor([0.0, 1.0, 0.0]), torch.tensor([1.0, 0.0, 0.0])
    mean, std = fuse_gaussians(a, std_p, b, std_o)
    # A certain prior wins, a certain observation wins, two certain ones are averaged.
    torch.testing.assert_close(mean, torch.tensor([1.0, 3.0, 2.0]))
    assert bool((std < 1e-5).all())


# --- training, serialisation ----------------------------------------------------------------------


# Width 32 instead of 128 keeps the four runs within a few seconds on the shared 2-core box
# (at 128 one EG step takes ≈160 ms there); the architecture and the code path are the same.
OVERFIT_HIDDEN = 32
OVERFIT_STEPS = {"EvolveGCN": 150, "VAE": 300, "BayesFusion": 150, "LIA": 150, "YNet3D": 200}


def overfit(name: str, steps: int, hidden: int = OVERFIT_HIDDEN) -> tuple[float, float]:
    torch.manual_seed(0)
    model = build(name, hidden=hidden).train()
    if isinstance(model, VAE):
        model.message_source = "encode"  # re-encode every step on the reused batch
    td = make_td((32,), seed=15)
    plan = td.get(keys.TARGET_PLAN)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(steps):
        opt.zero_grad()
        out = model(inputs_for(name, td, model))
        loss = (out.get(keys.PRED_MEAN) - plan).pow(2).mean()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses[0], min(losses[-10:])


@pytest.mark.parametrize("name", NAMES)
def test_each_predictor_overfits_a_tiny_batch(name):
    first, last = overfit(name, OVERFIT_STEPS[name])
    print(f"overfit {name}: initial L2 {first:.4g} m^2, final {last:.4g} m^2 ({first / last:.0f}x)")
    assert last <= first / 10, (first, last)


@pytest.mark.parametrize("name", NAMES)
def test_state_dict_round_trip(name: str):
    model = build(name, seed=0).eval()
    vae = model.observation if isinstance(model, BayesFusion) else model
    if isinstance(vae, VAE):
        vae.estimate_sigma(torch.full((4, P, 3), 0.07))
    if isinstance(model, LIA):
        model.estimate_std(torch.full((4, P, 3), 0.3))
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    buffer.seek(0)
    clone = build(name, seed=1).eval()
    td = make_td((6,), seed=16)
    assert not torch.allclose(run(model, td).get(keys.PRED_MEAN), run(clone, td).get(keys.PRED_MEAN))
    clone.load_state_dict(torch.load(buffer, weights_only=True))
    for key in (keys.PRED_MEAN, keys.PRED_STD):
        torch.testing.assert_close(run(model, td).get(key), run(clone, td).get(key), rtol=0, atol=0)


FACTORIES: dict[str, Callable[[], Predictor]] = {
    "EvolveGCN-no-goal": lambda: EvolveGCN(use_goal=False, readout="last"),
    "LIA-goal": lambda: LIA(use_goal=True),
    "VAE-received": lambda: VAE(message_source="received"),
}


@pytest.mark.parametrize("variant", list(FACTORIES))
def test_option_variants_run_on_their_declared_keys(variant):
    model = FACTORIES[variant]().eval()
    out = run(model, make_td((2, 3), seed=17))
    assert out.get(keys.PRED_MEAN).shape == (2, 3, P, 3)
    assert bool(torch.isfinite(out.get(keys.PRED_MEAN)).all())
