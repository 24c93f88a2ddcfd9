"""Closed-loop warm starts: oracle drone-steps per second at 10 and 64 scenarios, every QP solved cold
(today's code) against each drone's previous solution carried into its next QP (docs/dmpc.md §8.2), in
the same run; plus the warm-accepted fraction and the interior-point iterations per QP.

Run with ``make bench``. The cold and the warm swarm fly the same scenarios side by side; their steps
are timed alternately (the machine's load hits both alike) and each number is the fastest of
``ROUNDS`` steps. A warm-accepted QP counts 0 iterations.
"""

import time

import pytest

ROUNDS = 6
RESULTS: dict[int, dict[str, float]] = {}


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if RESULTS:
        print("\nclosed-loop oracle (paper-funnel scenarios, SimulateConfig defaults; DMPC condensed),"
              " cold vs warm start:")
        for scenarios, r in RESULTS.items():
            print(f"  {scenarios:3d} scenarios: cold {r['cold']:8.1f} drone-steps/s ({r['cold_iterations']:.2f} it/QP)"
                  f"  warm {r['warm']:8.1f} drone-steps/s ({r['warm_iterations']:.2f} it/QP, "
                  f"{100 * r['accepted']:.1f} % warm-accepted)  warm / cold x{r['warm'] / r['cold']:.2f}")


@pytest.mark.bench
@pytest.mark.parametrize("scenarios", [10, 64])
def test_closed_loop_drone_steps_per_second_cold_vs_warm(benchmark, scenarios):
    import torch

    from swarmcast.core import keys
    from swarmcast.data.simulate_config import SimulateConfig, split_seeds
    from swarmcast.experiments.bench import oracle_step

    torch.set_num_threads(1)
    cfg = SimulateConfig()
    cfg.simulation.splits = {"test": scenarios}
    seeds = split_seeds(cfg)["test"]
    steps = {mode: oracle_step(cfg, seeds, warm_start=(mode == "warm")) for mode in ("cold", "warm")}
    best = {"cold": float("inf"), "warm": float("inf")}
    for _ in range(ROUNDS):
        for mode, step in steps.items():
            start = time.perf_counter()
            step()
            best[mode] = min(best[mode], time.perf_counter() - start)
    stats = {mode: step.stats() for mode, step in steps.items()}
    benchmark.pedantic(steps["warm"], rounds=1, iterations=1)
    from swarmcast.sim.scenario import sample_scenarios

    drones = int(sample_scenarios(seeds, cfg.scenario)[keys.AGENT_MASK].sum())
    r = {"cold": drones / best["cold"], "warm": drones / best["warm"], "accepted": stats["warm"][0],
         "cold_iterations": stats["cold"][1], "warm_iterations": stats["warm"][1]}
    RESULTS[scenarios] = r
    benchmark.extra_info.update(r)
    assert stats["cold"][0] == 0.0 and stats["warm"][0] > 0.0
