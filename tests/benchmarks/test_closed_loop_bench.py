"""Closed-loop throughput: env steps per second for 10 scenarios with DMPC and the VAE + EG
predictor (through ``ClosedLoopPredictor``), against the DMPC oracle in the same run.

Run with ``make bench``; each number is the fastest of 10 steps. The predictor's weights are the
untrained defaults (speed does not depend on them); the QPs are real mid-flight DMPC QPs (condensed
backend).
"""

import pytest

RESULTS: dict[str, float] = {}


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if "oracle" in RESULTS:
        print("\nclosed loop (10 scenarios, DMPC condensed): steps per second and ratio to the oracle:")
        for name, t in RESULTS.items():
            ratio = t / RESULTS["oracle"]
            print(f"  {name:10s} {1 / t:7.2f} steps/s  {t * 1e3:8.1f} ms/step   x{ratio:5.2f} the oracle's time")


def _predictor(name):
    from swarmcast.predictors.closed_loop_predictor import ClosedLoopPredictor
    from swarmcast_plugins.predictors.evolvegcn import EvolveGCN
    from swarmcast_plugins.predictors.fusion import BayesFusion
    from swarmcast_plugins.predictors.oracle import Oracle

    if name == "oracle":
        return Oracle()
    if name == "eg":
        return ClosedLoopPredictor(EvolveGCN().eval())
    return ClosedLoopPredictor(BayesFusion(message_source="received").eval())


@pytest.mark.bench
@pytest.mark.parametrize("name", ["oracle", "eg", "vae_eg"])
def test_closed_loop_steps_per_second_10_scenarios(benchmark, name):
    import torch

    from swarmcast.sim.rollout import make_env, make_policy
    from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios
    from swarmcast_plugins.channels.ideal import Ideal
    from swarmcast_plugins.channels.measurement_noise import MeasurementNoise
    from swarmcast_plugins.controllers.dmpc import DMPC

    torch.manual_seed(0)
    env = make_env(sample_scenarios(list(range(10)), ScenarioConfig()), [MeasurementNoise(), Ideal()],
                   max_steps=1000)
    policy = make_policy(_predictor(name), DMPC(backend="condensed"))
    state = {"td": env.reset()}

    def one_step():
        with torch.no_grad():
            td = policy(state["td"])
        _, state["td"] = env.step_and_maybe_reset(td)

    for _ in range(3):  # leave the hover start
        one_step()
    benchmark.pedantic(one_step, rounds=10, iterations=1)
    # The fastest round: other jobs on the machine only ever add time.
    RESULTS[name] = benchmark.stats.stats.min
    benchmark.extra_info["steps_per_second"] = 1 / benchmark.stats.stats.min
