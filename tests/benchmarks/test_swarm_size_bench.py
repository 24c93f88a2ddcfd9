"""Closed-loop cost per drone-step against swarm size: one scenario of the large family
(``recipes/large/simulate.yaml``) with 14, 56, 112 and 150 drones, the DMPC oracle, the default
``condensed`` solver, one env step (neighbour search, prediction, QP build, batched solve, dynamics).

Run with ``make bench``; the table printed at the end gives ms per drone-step and its ratio to the
14-drone swarm measured in the same session (1.0 everywhere would be exactly linear growth).
"""

import dataclasses
from pathlib import Path

import pytest

RESULTS: dict[int, float] = {}
SIZES = (14, 56, 112, 150)
LARGE = Path(__file__).resolve().parents[2] / "recipes/large/simulate.yaml"


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if SIZES[0] in RESULTS:
        base = RESULTS[SIZES[0]]
        print("\nclosed-loop env step (1 scenario, DMPC oracle, condensed), per drone-step:")
        for n, t in RESULTS.items():
            print(f"  {n:4d} drones {t * 1e3:8.3f} ms / drone-step   x{t / base:5.2f} vs {SIZES[0]} drones")


@pytest.mark.bench
@pytest.mark.parametrize("n_drones", SIZES)
def test_env_step_cost_per_drone(benchmark, n_drones):
    import torch

    from swarmcast.data.simulate_config import load_simulate_config, split_seeds
    from swarmcast.experiments.bench import oracle_step

    torch.set_num_threads(1)
    cfg = load_simulate_config(LARGE)
    cfg.scenario = dataclasses.replace(cfg.scenario, n_agents_range=(n_drones, n_drones), max_agents=n_drones)
    one_step = oracle_step(cfg, split_seeds(cfg)["test"][:1])
    benchmark.pedantic(one_step, rounds=5, iterations=1)
    RESULTS[n_drones] = benchmark.stats.stats.mean / n_drones
    benchmark.extra_info["ms_per_drone_step"] = RESULTS[n_drones] * 1e3
