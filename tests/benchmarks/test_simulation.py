"""Simulation throughput: one env step with DMPC for 10 scenarios, and the tiny simulate end to end.

Run with ``make bench``. Numbers are reported per backend with the ratio to PIQP measured in the
same session (see the table printed at the end).
"""

import importlib.util

import pytest

from swarmcast.qp.solve import BACKENDS

RESULTS: dict[str, float] = {}
STEP_BACKENDS = [b for b in ("piqp", "clarabel", "condensed") if b in BACKENDS and (
    b != "condensed" or importlib.util.find_spec("swarmcast.qp.condensed.solver") is not None)]


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if "piqp" in RESULTS:
        print("\nenv step (10 scenarios, DMPC), seconds per step and ratio to piqp:")
        for name, t in RESULTS.items():
            print(f"  {name:10s} {t * 1e3:9.1f} ms   x{RESULTS['piqp'] / t:5.2f} vs piqp")


@pytest.mark.bench
@pytest.mark.parametrize("backend", STEP_BACKENDS)
def test_env_step_with_dmpc_10_scenarios(benchmark, backend):
    from swarmcast.sim.rollout import make_env, make_policy
    from swarmcast.sim.scenario import ScenarioConfig, sample_scenarios
    from swarmcast_plugins.channels.ideal import Ideal
    from swarmcast_plugins.channels.measurement_noise import MeasurementNoise
    from swarmcast_plugins.controllers.dmpc import DMPC
    from swarmcast_plugins.predictors.oracle import Oracle

    env = make_env(sample_scenarios(list(range(10)), ScenarioConfig()), [MeasurementNoise(), Ideal()],
                   max_steps=1000)
    policy = make_policy(Oracle(), DMPC(backend=backend))
    state = {"td": env.reset()}

    def one_step():
        td = policy(state["td"])
        _, state["td"] = env.step_and_maybe_reset(td)

    for _ in range(3):  # leave the hover start: real mid-flight QPs
        one_step()
    benchmark.pedantic(one_step, rounds=5, iterations=1)
    RESULTS[backend] = benchmark.stats.stats.mean
    benchmark.extra_info["qps_per_step"] = int(env.base_env.scenarios["agents", "mask"].sum())


@pytest.mark.bench
def test_tiny_simulate_end_to_end(benchmark, tmp_path):
    from swarmcast.data.simulate import run_simulate
    from swarmcast.data.simulate_config import load_simulate_config

    def run():
        out = tmp_path / f"ds{len(list(tmp_path.iterdir()))}"
        cfg = load_simulate_config("recipes/tiny/simulate.yaml", out=str(out))
        cfg.tracking.runs_dir = str(tmp_path / "runs")
        run_simulate(cfg, show_progress=False)

    benchmark.pedantic(run, rounds=1, iterations=1)
