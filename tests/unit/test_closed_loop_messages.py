"""The closed loop's messages (issue 19): one fixed ``z`` per broadcast, encoded on the sender side;
receivers decode with their own observation of the sender; the quantized latent; the age policy of
fused predictors; the "hold" control row; and the per-observer sensing window of the features."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.core.config import ConfigError
from swarmcast.data.features import FeatureConfig
from swarmcast.predictors.closed_loop_predictor import PRED_FALLBACK, ClosedLoopPredictor
from swarmcast.sim.bezier import shift_plan
from swarmcast.testing import TINY_AGENTS, tiny_env
from swarmcast_plugins.predictors.fusion import BayesFusion
from swarmcast_plugins.predictors.vae import VAE

pytestmark = pytest.mark.usefixtures("one_thread")

FEATURES = FeatureConfig(max_swarm=TINY_AGENTS - 1)


class Spy:
    """Records what a module's ``forward``/``decode`` is called with (clones of the message keys)."""

    KEYS = (keys.SAMPLE_INDEX, keys.MSG_Z, keys.MSG_ORIGIN, keys.MSG_AGE, keys.MSG_VALID, keys.FRAME_ORIGIN,
            keys.TARGET_POS_HIST)

    def __init__(self, module, method: str = "decode") -> None:
        self.calls: list[TensorDict] = []
        original = getattr(module, method)

        def spy(td):
            self.calls.append(td.select(*self.KEYS, strict=False).clone())
            return original(td)

        setattr(module, method, spy)


def _steps(obs: TensorDict, ages: list[int], seed: int = 0):
    """The reset observation ``obs`` replayed as later steps where nothing new arrives: step ``k`` has
    every valid message at age ``ages[k]``, and every drone broadcasts a new (random) plan each step."""
    g = torch.Generator().manual_seed(seed)
    valid = obs[keys.AGENT_NEIGHBOURS] >= 0
    for k, age in enumerate(ages):
        td = obs.clone()
        td.set(keys.STEP_COUNT, torch.full_like(td[keys.STEP_COUNT], k))
        td.set(keys.MSG_AGE, torch.where(valid, age, 0))
        if k:
            plan = td[keys.AGENT_PREV_PLAN]
            td.set(keys.AGENT_PREV_PLAN, plan + torch.randn(plan.shape, generator=g))
        yield td


def _by_pair(call: TensorDict) -> dict[tuple[int, int, int], int]:
    index = call[keys.SAMPLE_INDEX]
    return {(int(s), int(i), int(j)): n for n, (s, _k, i, j) in enumerate(index.tolist())}


def test_a_stale_message_decodes_to_the_same_plan_at_every_age():
    torch.manual_seed(0)
    vae = VAE(latent_dim=6, message_source="received").eval()  # sampled messages: z ~ q(z | plan)
    spy = Spy(vae)
    wrapper = ClosedLoopPredictor(vae, FEATURES, max_message_age=8)
    obs = tiny_env().reset()
    with torch.no_grad():
        outs = [wrapper(td)[keys.PRED_MEAN].clone() for td in _steps(obs, [1, 2, 3, 4])]
        unaligned = [vae.decode(TensorDict({keys.MSG_Z: c[keys.MSG_Z], keys.MSG_ORIGIN: c[keys.MSG_ORIGIN]},
                                           c.batch_size))[keys.PRED_MEAN] for c in spy.calls[:4]]
    first = _by_pair(spy.calls[0])
    for call, plan in zip(spy.calls[1:4], unaligned[1:], strict=True):
        rows = _by_pair(call)
        assert rows.keys() == first.keys()
        order = torch.tensor([rows[p] for p in first])
        assert call[keys.MSG_VALID].all()
        assert torch.equal(call[keys.MSG_Z][order], spy.calls[0][keys.MSG_Z])  # the z that was sent
        assert torch.equal(plan[order], unaligned[0])  # the same plan before re-alignment
    # ... and what the predictor returns is that plan re-aligned by its age.
    valid = obs[keys.AGENT_NEIGHBOURS] >= 0
    s, i, slot = valid.nonzero(as_tuple=True)
    assert torch.allclose(outs[3][s, i, slot], shift_plan(unaligned[3], torch.full_like(s, 4)), atol=1e-6)


def test_each_receiver_decodes_with_its_own_observation_of_the_sender():
    torch.manual_seed(0)
    vae = VAE(latent_dim=6, message_source="received").eval()
    spy = Spy(vae)
    obs = tiny_env().reset()
    S, N = obs[keys.AGENT_MASK].shape
    offset = 0.01 * torch.arange(N, dtype=torch.float32)[None, :, None, None].expand(S, N, N, 3).clone()
    offset[:, torch.arange(N), torch.arange(N)] = 0.0  # the diagonal is the drone's own estimate
    observed = obs[keys.AGENT_POS_MEASURED].to(torch.float32)[:, None] + offset
    obs.set(keys.AGENT_POS_OBSERVED, observed)
    with torch.no_grad():
        ClosedLoopPredictor(vae, FEATURES)(obs)
    call = spy.calls[0]
    s, _k, i, j = call[keys.SAMPLE_INDEX].unbind(-1)
    assert torch.equal(call[keys.MSG_ORIGIN], observed[s, i, j])  # observer i's sensing of j at sending
    assert torch.equal(call[keys.FRAME_ORIGIN], observed[s, i, j])  # the features are i's own view too
    # Two receivers of one sender: different origins, the same z.
    rows = _by_pair(call)
    pairs = [(a, b) for a in rows for b in rows if a[0] == b[0] and a[2] == b[2] and a[1] != b[1]]
    assert pairs
    for a, b in pairs:
        assert not torch.equal(call[keys.MSG_ORIGIN][rows[a]], call[keys.MSG_ORIGIN][rows[b]])
        assert torch.equal(call[keys.MSG_Z][rows[a]], call[keys.MSG_Z][rows[b]])


def test_the_features_use_the_observers_history():
    obs = tiny_env().reset()
    S, N = obs[keys.AGENT_MASK].shape
    pos = obs[keys.AGENT_POS_MEASURED].to(torch.float32)
    spy_target = VAE(latent_dim=6, message_source="received").eval()
    spy = Spy(spy_target)
    wrapper = ClosedLoopPredictor(spy_target, FEATURES)
    with torch.no_grad():
        for k, td in enumerate(_steps(obs, [1, 2, 3])):
            # observer i sees every other drone shifted by (k * i) cm along x
            seen = pos[:, None].expand(S, N, N, 3).clone()
            seen[..., 0] += 0.01 * k * torch.arange(N, dtype=torch.float32)[None, :, None]
            eye = torch.arange(N)
            seen[:, eye, eye] = pos
            td.set(keys.AGENT_POS_OBSERVED, seen)
            wrapper(td)
    call = spy.calls[-1]
    _s, _k, i, j = call[keys.SAMPLE_INDEX].unbind(-1)
    hist = call[keys.TARGET_POS_HIST] * keys.S_P  # [B,H+1,3] relative to i's sensing of j now
    step_x = (hist[:, -1, 0] - hist[:, -2, 0])  # the last step's motion as i saw it
    expected = torch.where(i == j, 0.0, 0.01 * i.to(torch.float32))
    assert torch.allclose(step_x, expected, atol=1e-6)


def test_the_latent_is_quantized_to_cell_centres():
    torch.manual_seed(0)
    vae = VAE(latent_dim=6, message_source="received").eval()
    spy = Spy(vae)
    bits, limit = 3, 2.0
    wrapper = ClosedLoopPredictor(vae, FEATURES, bits=bits, z_limit=limit)
    assert wrapper.message_numbers == 6 and ClosedLoopPredictor(VAE(), FEATURES).message_numbers == 24
    with torch.no_grad():
        wrapper(tiny_env().reset())
        ClosedLoopPredictor(vae, FEATURES)(tiny_env().reset())  # float32: off the grid
    step = 2 * limit / 2**bits
    cell = (spy.calls[0][keys.MSG_Z] + limit) / step - 0.5
    assert torch.allclose(cell, cell.round(), atol=1e-5) and cell.min() >= 0 and cell.max() <= 2**bits - 1
    raw = (spy.calls[1][keys.MSG_Z] + limit) / step - 0.5
    assert not torch.allclose(raw, raw.round(), atol=1e-3)
    with pytest.raises(ValueError, match="bits"):
        ClosedLoopPredictor(vae, FEATURES, bits=0)
    with pytest.raises(ValueError, match="z_limit"):
        ClosedLoopPredictor(vae, FEATURES, z_limit=0.0)


def _fusion() -> BayesFusion:
    torch.manual_seed(0)
    return BayesFusion(message_source="received").eval()


@pytest.mark.parametrize("age_aware", [False, True])
def test_an_age_aware_fusion_gets_messages_older_than_fresh_age(age_aware):
    fusion = _fusion()
    fusion.age_aware = age_aware  # BayesFusion's default policy (covariance) is age-aware; cutoff is not
    spy = Spy(fusion, "forward")
    wrapper = ClosedLoopPredictor(fusion, FEATURES, fresh_age=1, max_message_age=8)
    with torch.no_grad():
        for td in _steps(tiny_env().reset(), [1, 2, 3]):
            wrapper(td)
    assert wrapper.message_age_limit() == (8 if age_aware else 1)
    assert spy.calls[0][keys.MSG_VALID].all()
    for call in spy.calls[1:]:
        assert bool((call[keys.MSG_AGE] > 1).all())
        assert bool(call[keys.MSG_VALID].all()) is age_aware


def test_hold_decodes_a_stale_message_instead_of_the_model_or_constant_velocity():
    fusion = _fusion()
    vae = fusion.observation
    spy = Spy(vae)
    hold = ClosedLoopPredictor(fusion, FEATURES, message_policy="hold")
    model = ClosedLoopPredictor(fusion, FEATURES)  # fresh_age 1: the age-5 message is not fused
    with torch.no_grad():
        for td in _steps(tiny_env().reset(), [1, 2, 3, 4, 5]):
            held = hold(td.clone())
        call = spy.calls[-1]
        for td in _steps(tiny_env().reset(), [1, 2, 3, 4, 5]):
            modelled = model(td.clone())
    assert call[keys.MSG_VALID].all() and (call[keys.MSG_AGE] == 5).all()
    decoded = vae.decode(call.clone())[keys.PRED_MEAN]  # the codec alone, re-aligned by age 5
    valid = td[keys.AGENT_NEIGHBOURS] >= 0
    s, i, slot = valid.nonzero(as_tuple=True)
    assert torch.allclose(held[keys.PRED_MEAN][s, i, slot], decoded, atol=1e-6)
    assert not held[PRED_FALLBACK][valid].any()
    assert not torch.allclose(held[keys.PRED_MEAN][valid], modelled[keys.PRED_MEAN][valid])
    # Without a message: constant velocity, flagged.
    cv = ClosedLoopPredictor(role_free_cv(), FEATURES)
    none = td.clone()
    none.set(keys.MSG_VALID, torch.zeros_like(none[keys.MSG_VALID]))
    with torch.no_grad():
        held_none = ClosedLoopPredictor(fusion, FEATURES, message_policy="hold")(none.clone())
        cv_out = cv(none.clone())
    assert torch.allclose(held_none[keys.PRED_MEAN][valid], cv_out[keys.PRED_MEAN][valid])
    assert held_none[PRED_FALLBACK][valid].all()


def role_free_cv():
    from swarmcast_plugins.predictors.constant_velocity import ConstantVelocity

    return ConstantVelocity()


def test_hold_needs_a_codec_and_ages_beyond_the_ring_are_no_message():
    with pytest.raises(ValueError, match="no message codec"):
        ClosedLoopPredictor(role_free_cv(), FEATURES, message_policy="hold")
    with pytest.raises(ValueError, match="message_policy"):
        ClosedLoopPredictor(VAE(), FEATURES, message_policy="last")
    vae = VAE(latent_dim=6, message_source="received").eval()
    spy = Spy(vae)
    wrapper = ClosedLoopPredictor(vae, FEATURES, message_policy="hold")
    ages = list(range(1, 19))  # the ring holds 16 sending steps
    with torch.no_grad():
        for td in _steps(tiny_env().reset(), ages):
            wrapper(td)
    assert [bool(c[keys.MSG_VALID].all()) for c in spy.calls] == [a <= 16 for a in ages]
    assert not any(bool(c[keys.MSG_VALID].any()) for c in spy.calls[16:])


def test_messages_follow_the_channels_delivery_in_a_rollout():
    """With a delay channel, the z decoded for a slot is the encoding of the plan the channel delivered,
    relative to the sender's sensed position when it made it (deterministic messages)."""
    from tensordict.nn import TensorDictSequential

    from swarmcast.core.registry import role_class
    from swarmcast.dmpc.problem import DMPCConfig
    from swarmcast.sim.dynamics import ModelConfig
    from swarmcast.sim.rollout import build_controller, build_transforms, run_episodes

    torch.manual_seed(0)
    vae = VAE(latent_dim=6, message_source="received", deterministic_message=True).eval()
    spy = Spy(vae)
    transforms = build_transforms(0.004, channels=[{"class_path": "Delay", "init_args": {"steps": 2}}])
    env = tiny_env(transforms, max_steps=6)
    policy = TensorDictSequential(ClosedLoopPredictor(vae, FEATURES), role_class("oracle")(),
                                  build_controller(None, DMPCConfig(), ModelConfig(), "condensed"))
    with torch.no_grad():
        rollout = run_episodes(env, policy, 6)
        for k, call in enumerate(spy.calls):
            s, _h, i, j = call[keys.SAMPLE_INDEX].unbind(-1)
            slot = (rollout[keys.AGENT_NEIGHBOURS][s, k, i] == j[:, None]).to(torch.int8).argmax(-1)
            age = rollout[keys.MSG_AGE][s, k, i, slot]
            assert torch.equal(call[keys.MSG_AGE], age)
            sent_at = (k - age).clamp_min(0)
            own = rollout[keys.AGENT_POS_MEASURED][s, sent_at, j].to(torch.float32)
            plan = rollout[keys.MSG_RECEIVED][s, k, i, slot].to(torch.float32)
            expected = vae.encode(TensorDict({keys.SENDER_PLAN: (plan - own[:, None]) / keys.S_P},
                                             [plan.shape[0]]))[keys.MSG_Z]
            assert torch.allclose(call[keys.MSG_Z], expected, atol=1e-5), k
    assert {int(a) for c in spy.calls for a in c[keys.MSG_AGE]} >= {1, 2, 3}


def test_closed_loop_eval_checks_and_tags_the_message_options():
    from swarmcast.eval.task import ClosedLoopEval

    vae = {"class_path": "VAE", "init_args": {"latent_dim": 6}}
    cell = ClosedLoopEval(row="VAE hold", predictor=vae, bits=4, z_limit=3, message_policy="hold")
    wrapped = cell.build_predictor()
    assert (wrapped.bits, wrapped.z_limit, wrapped.message_policy) == (4, 3.0, "hold")
    assert cell.message_tags() == {"message_policy": "hold", "message_encoding": "once", "bits": "4",
                                   "z_limit": "3.0", "message_numbers": "6"}
    for bad, match in (({"bits": 0}, "model.bits"), ({"bits": 2.5}, "model.bits"), ({"z_limit": -1}, "z_limit"),
                       ({"message_policy": "last"}, "message_policy")):
        with pytest.raises(ConfigError, match=match):
            ClosedLoopEval(row="x", predictor=vae, **bad)
    with pytest.raises(ConfigError, match="reads the env's messages"):
        ClosedLoopEval(row="x", predictor={"class_path": "Oracle"}, message_policy="hold").build_predictor()
    oracle = ClosedLoopEval(row="DMPC", predictor={"class_path": "Oracle"})
    assert oracle.message_tags()["message_numbers"] == "" and oracle.message_tags()["bits"] == "32"


def test_per_step_encoding_resamples_a_stale_message_as_before():
    """The earlier behaviour, kept as ``message_encoding="per_step"``: the delivered plan re-encoded at
    every step, a fresh sample of ``z`` each time, from the sender's own estimate."""
    torch.manual_seed(0)
    vae = VAE(latent_dim=6, message_source="received").eval()
    spy = Spy(vae)
    wrapper = ClosedLoopPredictor(vae, FEATURES, message_encoding="per_step")
    obs = tiny_env().reset()
    with torch.no_grad():
        for td in _steps(obs, [1, 2]):
            wrapper(td)
    first, second = spy.calls
    assert second[keys.MSG_VALID].all()
    assert torch.equal(first[keys.MSG_ORIGIN], second[keys.MSG_ORIGIN])
    assert not torch.allclose(first[keys.MSG_Z], second[keys.MSG_Z])
    with pytest.raises(ValueError, match="message_encoding"):
        ClosedLoopPredictor(vae, FEATURES, message_encoding="twice")
