"""Channel plugins (Periodic, Lossy, GilbertElliott, Delay): timing, ages, loss statistics, seeding."""

import math

import pytest
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.sim.comm import channel_generator
from swarmcast.sim.scenario import noise_generator
from swarmcast_plugins.channels.delay import Delay
from swarmcast_plugins.channels.gilbert_elliott import GilbertElliott
from swarmcast_plugins.channels.ideal import Ideal
from swarmcast_plugins.channels.lossy import Lossy
from swarmcast_plugins.channels.periodic import Periodic

P = 4


def obs(seeds, N=6, n_real=None, step=0):
    """A hand-made observation ``[S]``: drones on a line, hovering; prev_plan = 1000·step + sender id."""
    S = len(seeds)
    n_real = [N] * S if n_real is None else n_real
    mask = torch.arange(N)[None, :] < torch.tensor(n_real)[:, None]
    pos = torch.zeros(S, N, 3)
    pos[..., 0] = torch.arange(N, dtype=torch.float32)
    plan = (1000.0 * step + torch.arange(N, dtype=torch.float32))[None, :, None, None].expand(S, N, P, 3)
    return TensorDict({
        keys.AGENT_POS_MEASURED: pos, keys.AGENT_VEL: torch.zeros(S, N, 3), keys.AGENT_MASK: mask,
        keys.AGENT_PREV_PLAN: plan.clone(), keys.SCENARIO_SEED: torch.tensor(seeds, dtype=torch.int64),
    }, batch_size=[S])


def links(td):
    """Per-link ``(age, seen_at, valid)`` ``[S, N(receiver), N(sender)]`` from the per-slot outputs.

    ``seen_at`` is the step whose observation carried the received plan as ``prev_plan`` (so the plan
    was broadcast at the end of step ``seen_at - 1``; 0 = the initial hover plan).
    """
    ids = td[keys.AGENT_NEIGHBOURS]
    S, N, _ = ids.shape
    valid = ids >= 0
    safe = ids.clamp_min(0)
    age = torch.full((S, N, N), -1, dtype=torch.int64)
    sent = torch.full((S, N, N), -1.0)
    seen = torch.zeros(S, N, N, dtype=torch.bool)
    value = td[keys.MSG_RECEIVED][..., 0, 0]
    age.scatter_(-1, safe, torch.where(valid, td[keys.MSG_AGE], -1))
    sent.scatter_(-1, safe, torch.where(valid, torch.floor(value / 1000.0), -1.0))
    seen.scatter_(-1, safe, valid)
    # the received value encodes the sender: check the slot -> sender mapping once here
    assert bool((value.remainder(1000.0) == safe.float())[valid].all())
    return age, sent.long(), seen


def run(channel, seeds, steps, **kw):
    """Reset then ``steps`` steps of ``channel`` on :func:`obs`; per-step link views (index = step k)."""
    N = kw.get("N", 6)
    channel.n_neighbours = N - 1
    out = [links(channel._reset(None, obs(seeds, step=0, **kw)))]
    for k in range(1, steps + 1):
        out.append(links(channel._call(obs(seeds, step=k, **kw))))
    return out


def delivery_pattern(channel, seeds, steps, **kw):
    """``[T, S, N, N]`` bool of :meth:`delivered` after a reset (no neighbour selection involved)."""
    td = obs(seeds, **kw)
    channel.reset_state(td)
    mask = td[keys.AGENT_MASK]
    real = mask[:, None, :] & mask[:, :, None]
    return torch.stack([channel.delivered(td, k) & real for k in range(1, steps + 1)])


def loss_runs(lost):
    """Lengths of the runs of consecutive losses along time of ``lost [T, ...]`` (every link)."""
    series = lost.flatten(1).T.tolist()
    runs = []
    for row in series:
        n = 0
        for x in [*row, False]:
            if x:
                n += 1
            elif n:
                runs.append(n)
                n = 0
    return torch.tensor(runs, dtype=torch.float64)


# ------------------------------------------------------------------ Ideal / hooks keep the old behaviour


def test_ideal_delivers_last_broadcast_with_age_one():
    for k, (age, sent, seen) in enumerate(run(Ideal(), [0, 1], 4)):
        assert bool(seen.sum(-1).eq(5).all())
        assert bool((age[seen] == 1).all())
        assert bool((sent[seen] == k).all())  # this step's prev_plan: broadcast at the end of step k-1


def test_delay_zero_is_ideal():
    a, b = run(Ideal(), [3], 5), run(Delay(steps=0), [3], 5)
    for (age_a, sent_a, _), (age_b, sent_b, _) in zip(a, b, strict=True):
        assert torch.equal(age_a, age_b) and torch.equal(sent_a, sent_b)


# ------------------------------------------------------------------ Periodic


@pytest.mark.parametrize(("period", "phase"), [(1, 0), (2, 0), (4, 0), (4, 1), (3, 2)])
def test_periodic_arrivals_and_ages(period, phase):
    steps = 3 * period + 2
    views = run(Periodic(period=period, phase=phase), [0], steps)
    last_arrival = 0  # the initial plan counts as received at reset
    for k in range(1, steps + 1):
        age, sent, seen = views[k]
        arrives = (k - phase) % period == 0
        if arrives:
            last_arrival = k
        assert bool((age[seen] == k - last_arrival + 1).all()), (k, age[seen].unique())
        assert bool((sent[seen] == last_arrival).all()), k
        if k >= phase:  # after the first arrival the ages cycle 1..period
            assert 1 <= int(age[seen].max()) <= period


def test_periodic_in_closed_loop_rollout():
    from swarmcast.sim.rollout import make_policy
    from swarmcast.testing import tiny_env
    from swarmcast_plugins.channels.measurement_noise import MeasurementNoise
    from swarmcast_plugins.controllers.dmpc import DMPC
    from swarmcast_plugins.predictors.oracle import Oracle

    T = 8
    env = tiny_env([MeasurementNoise(0.004), Periodic(period=2)], max_steps=T)
    with torch.no_grad():
        roll = env.rollout(T, policy=make_policy(Oracle(), DMPC()), break_when_any_done=False)
    # observation at step k: k = 0 is the reset, k >= 1 the "next" of step k-1
    views = [roll[:, 0]] + [roll["next"][:, k - 1] for k in range(1, T + 1)]
    for k, td in enumerate(views):
        valid = td[keys.MSG_VALID]
        assert bool(valid.any())
        expected_age = 1 if k % 2 == 0 else 2
        assert bool((td[keys.MSG_AGE][valid] == expected_age).all()), k
        # the plan received from neighbour j is j's broadcast seen at the last even step
        src = views[k - k % 2]
        ids = td[keys.AGENT_NEIGHBOURS].clamp_min(0)
        S = ids.shape[0]
        sent = src[keys.AGENT_PREV_PLAN][torch.arange(S)[:, None, None], ids]  # [S,N,K,P,3]
        assert torch.equal(td[keys.MSG_RECEIVED][valid], sent[valid]), k
    # the plans do change between steps, so the check above can tell a stale copy from a fresh one
    assert not torch.equal(views[2][keys.AGENT_PREV_PLAN], views[3][keys.AGENT_PREV_PLAN])


# ------------------------------------------------------------------ Lossy


def binomial_ok(hits, n, p, sigmas=4.0):
    return abs(hits - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


@pytest.mark.parametrize("p", [1 / 16, 1 / 4, 1 / 2])
def test_lossy_delivery_rate_within_binomial_bounds(p):
    pattern = delivery_pattern(Lossy(p_loss=p), [0, 1, 2, 3], 60, N=12)
    n = pattern.numel()  # every link is real here
    assert binomial_ok(int(pattern.sum()), n, 1 - p), (int(pattern.sum()) / n, 1 - p)


def test_lossy_extremes_and_ageing():
    for k, (age, sent, seen) in enumerate(run(Lossy(p_loss=0.0), [5], 4)):
        assert bool((age[seen] == 1).all()) and bool((sent[seen] == k).all())
    for k, (age, sent, seen) in enumerate(run(Lossy(p_loss=1.0), [5], 6)):
        assert bool((age[seen] == k + 1).all()), k  # nothing ever arrives: the hover plan ages
        assert bool((sent[seen] == 0).all())


def test_lossy_ages_grow_by_one_on_a_loss_and_reset_to_one_on_arrival():
    views = run(Lossy(p_loss=0.5), [7, 8], 12)
    for k in range(1, len(views)):
        age, sent, seen = views[k]
        prev_age = views[k - 1][0]
        arrived = seen & (age == 1)
        assert bool((sent[arrived] == k).all())
        assert bool((age[seen & ~arrived] == prev_age[seen & ~arrived] + 1).all())
        assert bool(arrived.any()) and bool((seen & ~arrived).any())


def test_lossy_and_gilbert_elliott_per_scenario_independence():
    for make in (lambda: Lossy(p_loss=0.3), lambda: GilbertElliott(p_good_to_bad=0.2, p_bad_to_good=0.3)):
        both = delivery_pattern(make(), [11, 42], 20, N=8)
        alone = delivery_pattern(make(), [42], 20, N=8)
        assert torch.equal(both[:, 1], alone[:, 0])
        # nor on the padding: the same 6 real drones padded to 8 or to 10
        a = delivery_pattern(make(), [42], 20, N=8, n_real=[6])[:, 0, :6, :6]
        b = delivery_pattern(make(), [42], 20, N=10, n_real=[6])[:, 0, :6, :6]
        assert torch.equal(a, b)
        # different seeds, different losses; a reset replays the same ones
        assert not torch.equal(both[:, 0], both[:, 1])
        channel = make()
        assert torch.equal(delivery_pattern(channel, [42], 20, N=8), delivery_pattern(channel, [42], 20, N=8))


def test_channel_streams_differ_from_sensing_noise_and_each_other():
    draw = lambda g: torch.rand(8, generator=g)  # noqa: E731
    assert not torch.equal(draw(channel_generator(3, "lossy")), draw(noise_generator(3)))
    assert not torch.equal(draw(channel_generator(3, "lossy")), draw(channel_generator(3, "gilbert_elliott")))
    assert torch.equal(draw(channel_generator(3, "lossy")), draw(channel_generator(3, "lossy")))


def test_lossy_reads_the_scenario_seed():
    assert keys.SCENARIO_SEED in Lossy().in_keys and keys.SCENARIO_SEED in GilbertElliott().in_keys
    assert keys.SCENARIO_SEED not in Ideal().in_keys


# ------------------------------------------------------------------ Gilbert-Elliott


def test_gilbert_elliott_loss_rate_near_stationary_and_burstier_than_lossy():
    ge = GilbertElliott(p_good_to_bad=0.05, p_bad_to_good=0.5)
    rate = ge.stationary_loss
    assert rate == pytest.approx(0.05 / 0.55)
    T = 200
    lost = ~delivery_pattern(ge, [0, 1, 2, 3], T, N=12)
    n = lost.numel()
    # losses are correlated in time (lag-1 correlation rho = 1 - p_gb - p_bg): inflate the variance
    rho = 1 - 0.05 - 0.5
    sigma = math.sqrt(rate * (1 - rate) / n * (1 + rho) / (1 - rho))
    assert abs(float(lost.double().mean()) - rate) <= 4 * sigma
    ge_bursts = loss_runs(lost)
    iid_bursts = loss_runs(~delivery_pattern(Lossy(p_loss=rate), [0, 1, 2, 3], T, N=12))
    assert float(ge_bursts.mean()) > 1.5 * float(iid_bursts.mean())
    assert float(ge_bursts.mean()) == pytest.approx(1 / 0.5, rel=0.1)  # mean Bad spell
    assert float(iid_bursts.mean()) == pytest.approx(1 / (1 - rate), rel=0.1)


def test_gilbert_elliott_partial_losses_match_the_formula():
    ge = GilbertElliott(p_good_to_bad=0.2, p_bad_to_good=0.3, loss_good=0.1, loss_bad=0.8)
    assert ge.stationary_loss == pytest.approx(0.6 * 0.1 + 0.4 * 0.8)
    lost = ~delivery_pattern(ge, [5, 6], 200, N=12)
    assert float(lost.double().mean()) == pytest.approx(ge.stationary_loss, abs=0.02)


def test_gilbert_elliott_state_persists_across_steps():
    # (almost) frozen chain: each link keeps the state drawn at reset (half Bad), all lost or all delivered
    ge = GilbertElliott(p_good_to_bad=1e-12, p_bad_to_good=1e-12)
    pattern = delivery_pattern(ge, [0, 1], 30, N=10)
    assert bool((pattern == pattern[0]).all())
    assert 0.3 < float(pattern[0].double().mean()) < 0.7


# ------------------------------------------------------------------ Delay


@pytest.mark.parametrize("steps", [1, 2, 4])
def test_delay_age_on_arrival_and_delivered_plan(steps):
    views = run(Delay(steps=steps), [0, 9], steps + 6)
    for k, (age, sent, seen) in enumerate(views):
        if k <= steps:  # nothing has arrived yet: the hover plan, ageing
            assert bool((age[seen] == k + 1).all()) and bool((sent[seen] == 0).all()), k
        else:  # the prev_plan seen at step k - steps, i.e. broadcast at the end of step k - steps - 1
            assert bool((age[seen] == steps + 1).all()), k
            assert bool((sent[seen] == k - steps).all()), k


def test_delay_queue_restarts_at_reset():
    channel = Delay(steps=2)
    run(channel, [0], 5)
    views = run(channel, [0], 3)
    assert bool((views[2][0][views[2][2]] == 3).all()) and bool((views[3][0][views[3][2]] == 3).all())
    assert bool((views[2][1][views[2][2]] == 0).all()) and bool((views[3][1][views[3][2]] == 1).all())


# ------------------------------------------------------------------ arguments


@pytest.mark.parametrize(("build", "field"), [
    (lambda: Periodic(period=0), "period"),
    (lambda: Periodic(period=1.5), "period"),
    (lambda: Periodic(period=2, phase=2), "phase"),
    (lambda: Periodic(period=2, phase=-1), "phase"),
    (lambda: Lossy(p_loss=-0.1), "p_loss"),
    (lambda: Lossy(p_loss=1.5), "p_loss"),
    (lambda: Lossy(p_loss=float("nan")), "p_loss"),
    (lambda: GilbertElliott(p_good_to_bad=1.2), "p_good_to_bad"),
    (lambda: GilbertElliott(p_bad_to_good=-0.5), "p_bad_to_good"),
    (lambda: GilbertElliott(loss_good=2.0), "loss_good"),
    (lambda: GilbertElliott(loss_bad=-1.0), "loss_bad"),
    (lambda: GilbertElliott(p_good_to_bad=0.0, p_bad_to_good=0.0), "p_good_to_bad"),
    (lambda: Delay(steps=-1), "steps"),
    (lambda: Delay(steps=0.5), "steps"),
    (lambda: Lossy(n_neighbours=-1), "n_neighbours"),
])
def test_bad_arguments_name_the_field(build, field):
    with pytest.raises(ValueError, match=field):
        build()
