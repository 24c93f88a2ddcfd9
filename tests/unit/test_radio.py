"""The radio model (issue 19 item 1): graph delivery, per-observer sensing noise, quantized plans, the
Oracle's constant-velocity fallback and the dataset's recorded delivery."""

import pytest
import torch
from tensordict import TensorDict

from swarmcast.core import keys
from swarmcast.data.manifest import DatasetError, check_delivery, write_manifest
from swarmcast.sim.comm import MessageChannel, gather_neighbour_states, recorded_regime
from swarmcast.sim.neighbours import nearest_neighbours, observed_positions
from swarmcast_plugins.channels.delay import Delay
from swarmcast_plugins.channels.measurement_noise import MeasurementNoise
from swarmcast_plugins.channels.periodic import Periodic
from swarmcast_plugins.predictors.oracle import Oracle

P = 4


def state(x, step, plan=None):
    """One scenario, drones at ``x`` (m, on the x axis); prev_plan = 1000·step + sender id (the plan
    seen at step k was broadcast at the end of step k-1; step 0's is the hover plan)."""
    N = len(x)
    pos = torch.zeros(1, N, 3)
    pos[0, :, 0] = torch.tensor(x, dtype=torch.float32)
    if plan is None:
        plan = (1000.0 * step + torch.arange(N, dtype=torch.float32))[None, :, None, None].expand(1, N, P, 3)
    return TensorDict({
        keys.AGENT_POS_MEASURED: pos, keys.AGENT_VEL: torch.zeros(1, N, 3),
        keys.AGENT_MASK: torch.ones(1, N, dtype=torch.bool), keys.AGENT_PREV_PLAN: plan.clone(),
        keys.SCENARIO_SEED: torch.tensor([3]),
    }, batch_size=[1])


def slot(td, receiver, sender):
    """``(valid, age, plan value)`` of ``receiver``'s slot holding ``sender`` (``None`` if not a neighbour)."""
    ids = td[keys.AGENT_NEIGHBOURS][0, receiver].tolist()
    if sender not in ids:
        return None
    k = ids.index(sender)
    return (bool(td[keys.MSG_VALID][0, receiver, k]), int(td[keys.MSG_AGE][0, receiver, k]),
            float(td[keys.MSG_RECEIVED][0, receiver, k, 0, 0]))


# Drone 0 at the origin; 1..4 its nearest four; 5 in range but 5th; 6 out of range (5 m).
START = [0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 9.0]


def run(channel, positions):
    out = [channel._exchange(state(positions[0], 0), reset=True).clone()]
    for k, x in enumerate(positions[1:], start=1):
        out.append(channel._exchange(state(x, k), reset=False).clone())
    return out


def test_graph_delivers_only_on_links_and_new_neighbours_start_empty():
    # step 1: drone 4 leaves (far), so 5 becomes drone 0's neighbour; step 2: 6 comes in range, 5 leaves.
    moves = [START, [0.0, 1.0, 1.5, 2.0, 30.0, 3.0, 9.0], [0.0, 1.0, 1.5, 2.0, 30.0, 40.0, 3.5],
             [0.0, 1.0, 1.5, 2.0, 30.0, 40.0, 3.5]]
    graph = run(MessageChannel(), moves)
    assert slot(graph[0], 0, 1) == (True, 1, 1.0)  # the hover plan, from an initial neighbour
    assert slot(graph[1], 0, 1) == (True, 1, 1001.0)  # 1's broadcast at the end of step 0
    assert slot(graph[1], 0, 5)[0] is False  # new neighbour (was 5th): nothing has arrived
    assert slot(graph[2], 0, 6)[0] is False  # was out of range: nothing arrived
    assert slot(graph[3], 0, 6) == (True, 1, 3006.0)  # sent at the end of step 2, on the link
    assert slot(graph[2], 0, 5) is None
    # The same flight, everyone hearing everyone: the new neighbours come with a message.
    broadcast = run(MessageChannel(delivery="broadcast"), moves)
    assert slot(broadcast[1], 0, 5) == (True, 1, 1005.0)
    assert slot(broadcast[2], 0, 6) == (True, 1, 2006.0)
    assert torch.equal(graph[1][keys.AGENT_NEIGHBOURS], broadcast[1][keys.AGENT_NEIGHBOURS])


def test_graph_drops_a_message_when_its_link_breaks():
    # 5 is a neighbour at step 0, leaves at step 1 (4 comes back), and returns at step 2 with no message.
    a = [0.0, 1.0, 1.5, 2.0, 30.0, 3.0, 9.0]
    b = [0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 9.0]
    graph = run(Periodic(period=4), [a, b, a])  # nothing arrives at steps 1-2 either way
    assert slot(graph[0], 0, 5)[:2] == (True, 1)
    assert slot(graph[2], 0, 5)[0] is False
    kept = run(Periodic(period=4, delivery="broadcast"), [a, b, a])
    assert slot(kept[2], 0, 5) == (True, 3, 5.0)  # the hover plan, kept and aged


def test_delay_arrives_on_the_graph_it_was_sent_on_with_its_age():
    moves = [START, START, [0.0, 1.0, 1.5, 2.0, 30.0, 3.0, 9.0], [0.0, 1.0, 1.5, 2.0, 30.0, 3.0, 9.0],
             [0.0, 1.0, 1.5, 2.0, 30.0, 3.0, 9.0]]
    out = run(Delay(steps=1), moves)
    assert slot(out[2], 0, 1) == (True, 2, 1001.0)  # sent at the end of step 0, two steps old
    assert slot(out[2], 0, 5)[0] is False  # new neighbour at step 2
    assert slot(out[3], 0, 5)[0] is False  # its step-1 broadcast went out before the link existed
    assert slot(out[4], 0, 5) == (True, 2, 3005.0)  # sent at the end of step 2 on the new link


def test_random_streams_advance_whatever_the_graph():
    """A lossy link's draws do not depend on which links exist (a scenario's losses are its own)."""
    from swarmcast_plugins.channels.lossy import Lossy

    far = [[0.0, 1.0, 20.0, 40.0]] * 6
    near = [[0.0, 1.0, 2.0, 3.0]] * 6
    a, b = run(Lossy(p_loss=0.5), far), run(Lossy(p_loss=0.5), near)
    for ta, tb in zip(a, b, strict=True):  # the 0 <-> 1 link sees the same losses in both flights
        assert slot(ta, 0, 1) == slot(tb, 0, 1)


def noisy(seeds, n_real, N, per_observer=True, sigma=0.01):
    pos = torch.arange(N, dtype=torch.float32)[None, :, None].expand(len(seeds), N, 3).clone()
    mask = torch.arange(N)[None, :] < torch.tensor(n_real)[:, None]
    td = TensorDict({keys.AGENT_POS: pos, keys.AGENT_MASK: mask,
                     keys.SCENARIO_SEED: torch.tensor(seeds, dtype=torch.int64)}, batch_size=[len(seeds)])
    noise = MeasurementNoise(sigma, per_observer=per_observer)
    first = noise._reset(td, td.clone()).clone()
    return first, noise._call(td.clone())


def test_per_observer_noise_differs_between_receivers_and_keeps_the_diagonal():
    td, _ = noisy([5], [4], 4)
    seen = td[keys.AGENT_POS_OBSERVED][0]
    assert not torch.allclose(seen[1, 0], seen[2, 0])  # two receivers, one sender: different noise
    assert torch.equal(torch.diagonal(seen, dim1=0, dim2=1).T, td[keys.AGENT_POS_MEASURED][0])
    assert (seen[1, 0] - td[keys.AGENT_POS][0, 0]).abs().max() > 0  # noisy at all
    common, _ = noisy([5], [4], 4, per_observer=False)
    same = observed_positions(common)[0]
    assert torch.equal(same, common[keys.AGENT_POS_MEASURED][0][None].expand(4, 4, 3))
    # Observers rank and see their neighbours through their own views.
    common.set(keys.AGENT_VEL, torch.zeros(1, 4, 3))
    td.set(keys.AGENT_VEL, torch.zeros(1, 4, 3))
    for t in (td, common):
        t.set(keys.AGENT_NEIGHBOURS, nearest_neighbours(observed_positions(t), t[keys.AGENT_MASK], 2))
    pos, _ = gather_neighbour_states(td)
    ids = td[keys.AGENT_NEIGHBOURS][0]
    assert torch.equal(pos[0, 1, 0], seen[1, ids[1, 0]])


def test_per_observer_noise_is_batch_independent():
    alone, alone_next = noisy([5], [3], 3)
    batch, batch_next = noisy([9, 5], [5, 3], 5)  # second in the batch, padded to 5
    for a, b in ((alone, batch), (alone_next, batch_next)):
        assert torch.equal(a[keys.AGENT_POS_MEASURED][0], b[keys.AGENT_POS_MEASURED][1, :3])
        assert torch.equal(a[keys.AGENT_POS_OBSERVED][0], b[keys.AGENT_POS_OBSERVED][1, :3, :3])
    assert not torch.equal(alone[keys.AGENT_POS_OBSERVED], alone_next[keys.AGENT_POS_OBSERVED])


@pytest.mark.parametrize("bits", [3, 8])
def test_quantized_plan_round_trip_within_half_a_cell(bits):
    limit = 2.0
    x = [0.0, 1.0, 1.5, 2.0, 2.5]
    channel = MessageChannel(bits=bits, plan_limit=limit)
    channel._exchange(state(x, 0), reset=True)
    anchor = state(x, 0)[keys.AGENT_POS_MEASURED]  # where each sender was when it planned
    offsets = (torch.rand(1, 5, P, 3, generator=torch.Generator().manual_seed(1)) * 2 - 1) * limit
    plan = anchor[:, :, None, :] + offsets
    td = channel._exchange(state(x, 1, plan=plan), reset=False)
    ids, got = td[keys.AGENT_NEIGHBOURS], td[keys.MSG_RECEIVED]
    sent = plan[0][ids[0]]  # [N,K,P,3] what each slot's sender planned
    err = (got[0] - sent).abs()
    assert float(err.max()) <= limit / 2 ** bits + 1e-5
    assert float(err.max()) > 0.1 * limit / 2 ** bits  # it was rounded
    exact = MessageChannel()
    exact._exchange(state(x, 0), reset=True)
    assert torch.equal(exact._exchange(state(x, 1, plan=plan), reset=False)[keys.MSG_RECEIVED][0], sent)


def test_bandwidth_of_a_link():
    assert MessageChannel().message_bits(16) == 48 * 32
    assert MessageChannel(bits=4).message_bits(16) == 48 * 4 + 96
    assert MessageChannel(bits=4).message_numbers(16) == 48
    assert Periodic(period=4).transmissions_per_step == 0.25
    assert Periodic(period=4, bits=8).link_bits_per_second(16, 0.2) == (48 * 8 + 96) * 0.25 / 0.2
    with pytest.raises(ValueError, match="bits"):
        MessageChannel(bits=0)
    with pytest.raises(ValueError, match="delivery"):
        MessageChannel(delivery="everyone")


def test_oracle_predicts_constant_velocity_where_no_message_arrived():
    S, N, K = 1, 3, 2
    td = TensorDict({
        keys.MSG_RECEIVED: torch.arange(S * N * K * P * 3, dtype=torch.float32).reshape(S, N, K, P, 3),
        keys.MSG_AGE: torch.ones(S, N, K, dtype=torch.int64),
        keys.MSG_VALID: torch.tensor([[[True, False], [True, True], [True, True]]]),
        keys.AGENT_NEIGHBOURS: torch.tensor([[[1, 2], [0, 2], [0, 1]]]),
        keys.AGENT_POS_MEASURED: torch.tensor([[[0.0, 0, 0], [1, 0, 0], [5, 5, 0]]]),
        keys.AGENT_VEL: torch.tensor([[[0.0, 0, 0], [0, 0, 0], [1, -2, 0]]]),
    }, batch_size=[S])
    mean = Oracle(dt=0.5)(td)[keys.PRED_MEAN]
    h = torch.arange(P, dtype=torch.float32)[:, None] * 0.5
    assert torch.allclose(mean[0, 0, 1], torch.tensor([5.0, 5, 0]) + h * torch.tensor([1.0, -2, 0]))
    received = td[keys.MSG_RECEIVED][0, 0, 0]
    assert torch.equal(mean[0, 0, 0], torch.cat([received[1:], received[-1:]]))  # shifted by age 1


def test_dataset_records_delivery_and_an_old_one_is_refused(tmp_path):
    from swarmcast.data.simulate import prepare_dataset_dir
    from swarmcast.data.simulate_config import SimulateConfig

    cfg = SimulateConfig(output_dir=str(tmp_path / "d"))
    root, manifest, _ = prepare_dataset_dir(cfg)
    assert manifest["regime"]["delivery"] == "graph"
    assert recorded_regime(MessageChannel(delivery="broadcast"))["delivery"] == "broadcast"
    write_manifest(root, {k: v for k, v in manifest.items() if k != "regime"})  # built before graph delivery
    with pytest.raises(DatasetError, match=r"records no channel delivery.*delivery: broadcast"):
        prepare_dataset_dir(cfg)
    check_delivery({}, root, "Lossy", "broadcast")  # the named deviation is fine on it
