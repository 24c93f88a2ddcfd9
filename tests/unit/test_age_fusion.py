"""Age-aware fusion (docs/predictors.md §2.5): the per-age message covariance Σ_a of the VAE, calibrated
from held-out aged messages, and the ``BayesFusion`` age policies ``"covariance"`` and ``"cutoff"``.

The calibration is checked against a hand computation from the VAE's layers on a tiny synthetic set,
the fused mean against the hand Kalman gain ``var_p / (var_p + Σ_a)``.
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.data.features import SENDER_AGED_VALID, SENDER_ORIGIN_AGED, SENDER_PLAN_AGED
from swarmcast.predictors.weights import PREDICTOR_TAG, load_weights
from swarmcast.sim.bezier import shift_plan
from swarmcast.testing import tiny_samples
from swarmcast.train.task import PredictionTask
from swarmcast_plugins.predictors.evolvegcn import EG_MEAN, EG_STD, EvolveGCN
from swarmcast_plugins.predictors.fusion import BayesFusion
from swarmcast_plugins.predictors.vae import VAE

P, A = 16, 3

pytestmark = pytest.mark.usefixtures("one_thread")


def aged_batch(n: int = 7, ages: int = A, seed: int = 0) -> TensorDict:
    """A tiny synthetic validation set: the aged messages j sent ``1 … ages`` steps ago and the plan now;
    sample 0 has no message older than 1 step (k = 1), sample 1 none at all (k = 0)."""
    g = torch.Generator().manual_seed(seed)
    plan_aged = 0.3 * torch.randn(n, ages, P, 3, generator=g)
    origin_aged = torch.randn(n, ages, 3, generator=g)
    valid = torch.ones(n, ages, dtype=torch.bool)
    valid[0, 1:] = False
    valid[1] = False
    plan_aged[~valid], origin_aged[~valid] = 0.0, 0.0
    batch = tiny_samples(n)  # the other inputs (the prior's) from a tiny real rollout
    batch.update({SENDER_PLAN_AGED: plan_aged, SENDER_ORIGIN_AGED: origin_aged, SENDER_AGED_VALID: valid,
                  keys.TARGET_PLAN: batch[keys.FRAME_ORIGIN][:, None] + 0.5 * torch.randn(n, P, 3, generator=g)})
    return batch


def hand_sigma2_age(vae: VAE, batch: TensorDict) -> torch.Tensor:
    """Σ_a by hand: decode μ_z of the age-a plan from its own origin, shift by a, square, average."""
    out = []
    with torch.no_grad():
        for a in range(1, batch[SENDER_PLAN_AGED].shape[1] + 1):
            plan, origin = batch[SENDER_PLAN_AGED][:, a - 1], batch[SENDER_ORIGIN_AGED][:, a - 1]
            mu = vae.mu_head(vae.encoder(plan.flatten(1)))
            decoded = origin[:, None] + keys.S_P * vae.decoder(mu).reshape(-1, P, 3)
            err = shift_plan(decoded, a) - batch[keys.TARGET_PLAN]
            ok = batch[SENDER_AGED_VALID][:, a - 1]
            out.append((err[ok] ** 2).mean(0).clamp_min(1e-6))
    return torch.stack(out)


def calibrate_through_the_task(predictor, batch: TensorDict) -> None:
    """What ``swarmcast fit`` does after a validation epoch: residuals per batch, then calibrate."""
    task = PredictionTask(predictor)
    predictor.eval()
    with torch.no_grad():
        task._eval_step(batch.clone(), "val", 0)
    task.calibrate({k: torch.cat(v) for k, v in task._residuals.items()})


def test_sigma2_age_is_the_held_out_second_moment_per_age():
    torch.manual_seed(0)
    vae = VAE(latent_dim=6, hidden=16, deterministic_message=True, message_ages=A)
    assert PredictionTask(vae).feature_needs() == {"message_ages": A}
    assert not bool(vae.sigma2_age.any())  # all rows uncalibrated before
    batch = aged_batch()
    calibrate_through_the_task(vae, batch)
    expected = hand_sigma2_age(vae, batch)
    torch.testing.assert_close(vae.sigma2_age, expected)
    # Sample 0's missing ages (k − a < 0) take no part: dropping it changes only age 1.
    again = VAE(latent_dim=6, hidden=16, deterministic_message=True, message_ages=A)
    again.load_state_dict(vae.state_dict())
    again.estimate_age_sigma(again.aged_residuals(batch[2:]))
    torch.testing.assert_close(again.sigma2_age[1:], expected[1:])
    assert not torch.allclose(again.sigma2_age[0], expected[0])


def test_the_calibration_draws_no_random_number_from_the_training_stream():
    vae = VAE(latent_dim=6, hidden=16, message_ages=A).eval()  # a sampled message
    torch.manual_seed(5)
    vae.aged_residuals(aged_batch())
    after = torch.rand(3)
    torch.manual_seed(5)
    torch.testing.assert_close(after, torch.rand(3))


def make_fusion(policy: str = "covariance", **kw) -> BayesFusion:
    torch.manual_seed(0)
    return BayesFusion(prior=EvolveGCN(hidden=16), observation=VAE(latent_dim=6, hidden=16, message_ages=A,
                                                                   deterministic_message=True),
                       age_policy=policy, max_message_age=A, **kw).eval()


def received(fusion: BayesFusion, ages: list[int], valid: list[bool] | None = None) -> TensorDict:
    """Received messages of the given ages (the latents j's encoder made of its plan)."""
    n = len(ages)
    td = fusion.observation.encode(tiny_samples(n))
    td.set(keys.MSG_AGE, torch.tensor(ages))
    td.set(keys.MSG_VALID, torch.tensor(valid if valid is not None else [True] * n))
    return td.select(*fusion.in_keys).clone()


def test_the_fused_mean_of_an_age_a_message_uses_the_gain_of_its_own_covariance():
    # Calibrated through the fusion (VAE + EG + KKT fine-tuning validates the fusion itself).
    fusion = make_fusion(message_source="encode")
    batch = aged_batch()
    calibrate_through_the_task(fusion, batch)
    sigma2_age = hand_sigma2_age(fusion.observation, batch)
    torch.testing.assert_close(fusion.observation.sigma2_age, sigma2_age)
    assert fusion.age_aware and keys.MSG_AGE in fusion.for_closed_loop().in_keys

    ages = [0, 1, 2, 3, 4, 2]
    out = fusion(received(fusion, ages, valid=[True] * 5 + [False]))
    mu_p, var_p = out[EG_MEAN], out[EG_STD] ** 2
    mu_o = out[("vae", "mean")]  # decoded and re-aligned by the age
    for n, a in enumerate(ages):
        if a > A or n == 5:  # too old for Σ_a, or no message: the prior alone
            torch.testing.assert_close(out[keys.PRED_MEAN][n], mu_p[n], rtol=0, atol=0)
            continue
        var_o = fusion.observation.sigma2 if a == 0 else sigma2_age[a - 1]
        gain = var_p[n] / (var_p[n] + var_o)
        torch.testing.assert_close(out[keys.PRED_MEAN][n], mu_p[n] + gain * (mu_o[n] - mu_p[n]))
        torch.testing.assert_close(out[keys.PRED_STD][n], (var_p[n] * var_o / (var_p[n] + var_o)).sqrt())
    # Σ_a is not Σ_VAE, so the hand gain above could not be matched by today's weights by accident.
    assert not torch.allclose(sigma2_age[1], fusion.observation.sigma2, rtol=0.1)


def test_cutoff_and_an_uncalibrated_covariance_reproduce_the_fresh_only_fusion():
    cutoff = make_fusion("cutoff")
    covariance = make_fusion("covariance")
    assert not cutoff.age_aware and covariance.age_aware
    ages = [0, 1, 2, 3, 5]
    # Cutoff: what it is given is fused with Σ_VAE (the closed loop gives it fresh messages only).
    out = cutoff(received(cutoff, ages))
    var_p, var_o = out[EG_STD] ** 2, cutoff.observation.sigma2
    want = out[EG_MEAN] + var_p / (var_p + var_o) * (out[("vae", "mean")] - out[EG_MEAN])
    torch.testing.assert_close(out[keys.PRED_MEAN], want, rtol=0, atol=1e-6)
    # Covariance before calibration: fresh messages as the cutoff, stale ones never trusted (one warning).
    td = received(covariance, ages)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cov = covariance(td.clone())
        covariance(td.clone())
    assert len(caught) == 1 and "not calibrated" in str(caught[0].message)
    fresh_only = td.clone()
    fresh_only.set(keys.MSG_VALID, torch.tensor([True, True, False, False, False]))
    ref = cutoff(fresh_only.select(*cutoff.in_keys, keys.MSG_AGE))
    assert torch.equal(cov[keys.PRED_MEAN], ref[keys.PRED_MEAN])
    assert torch.equal(cov[keys.PRED_STD], ref[keys.PRED_STD])


def test_sigma2_age_survives_a_checkpoint_and_an_old_checkpoint_loads_uncalibrated(tmp_path):
    fusion = make_fusion()
    fusion.observation.estimate_age_sigma(0.1 * torch.randn(20, A, P, 3, generator=torch.Generator().manual_seed(1)))
    state = {"predictor." + k: v for k, v in fusion.state_dict().items()}
    path = tmp_path / "best.ckpt"
    torch.save({"state_dict": state, PREDICTOR_TAG: "BayesFusion"}, path)
    loaded = make_fusion()
    load_weights(loaded, path)
    torch.testing.assert_close(loaded.observation.sigma2_age, fusion.observation.sigma2_age, rtol=0, atol=0)
    assert bool((loaded.observation.sigma2_age > 0).all())
    # A checkpoint from before Σ_a (no sigma2_age): it loads, every age uncalibrated.
    old = tmp_path / "old.ckpt"
    torch.save({"state_dict": {k: v for k, v in state.items() if not k.endswith("sigma2_age")},
                PREDICTOR_TAG: "BayesFusion"}, old)
    legacy = make_fusion()
    legacy.observation.sigma2_age.fill_(1.0)
    load_weights(legacy, old)
    assert not bool(legacy.observation.sigma2_age.any())
    torch.testing.assert_close(legacy.observation.sigma2, fusion.observation.sigma2)


def test_bad_age_policies_are_refused_in_one_line():
    with pytest.raises(ValueError, match="age_policy must be"):
        make_fusion("newest")
    with pytest.raises(ValueError, match="max_message_age must be >= 1"):
        BayesFusion(max_message_age=0)
    # An observation that calibrates fewer ages is weighed at those only; none at all is the cutoff.
    shorter = BayesFusion(observation=VAE(message_ages=4), max_message_age=8)
    assert shorter.max_message_age == 4 and shorter.age_aware
    none = BayesFusion(observation=VAE(message_ages=0))
    assert none.age_policy == "covariance" and not none.age_aware
    assert BayesFusion(observation=VAE(message_ages=0), age_policy="cutoff").age_policy == "cutoff"
    with pytest.raises(ValueError, match="message_ages must be >= 0"):
        VAE(message_ages=-1)
    assert math.isclose(float(BayesFusion().observation.sigma2_age.sum()), 0.0)


@pytest.mark.slow
def test_swarmcast_fit_calibrates_sigma2_age_on_its_own(tmp_path, monkeypatch):
    """``swarmcast fit`` of the tiny VAE recipe: the checkpoint's Σ_a rows are calibrated (> 0) and,
    on these short episodes, grow from age 1 to age 8 on average (a stale plan is a worse message)."""
    import contextlib
    import io
    from pathlib import Path

    from conftest import simulate_short_tiny
    from swarmcast.cli.main import main
    from swarmcast.predictors.weights import load_checkpoint

    root = simulate_short_tiny(tmp_path)
    monkeypatch.chdir(root)
    recipe = Path(__file__).resolve().parents[2] / "recipes/tiny/vae.yaml"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
        main(["fit", "--config", str(recipe), "--trainer.max_epochs", "2", "--trainer.enable_progress_bar", "false"])
    state = load_checkpoint(root / "runs/checkpoints/tiny/vae/last.ckpt")["state_dict"]
    sigma2_age = state["predictor.sigma2_age"]
    assert sigma2_age.shape == (8, P, 3) and bool((sigma2_age > 0).all())
    assert float(sigma2_age[-1].mean()) > float(sigma2_age[0].mean())
