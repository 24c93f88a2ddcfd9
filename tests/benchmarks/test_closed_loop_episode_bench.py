"""Whole closed-loop episodes (the pipeline of Table I's DMPC row): oracle drone-steps per second over
``simulate_shard`` of 10 and 64 paper-funnel test scenarios (SimulateConfig defaults, 150 steps), every
QP solved cold against each drone's previous solution carried into its next QP (docs/dmpc.md §8.2),
in the same run; plus the warm-accepted fraction, the interior-point iterations per QP, and the
episodes' mean total cost and collisions of both (they must agree).

Run with ``make bench``. Unlike ``test_warm_start_bench.py`` (steps 4-10, the hover start), this
times whole flights, where the active sets change less from step to step.
"""

import time

import pytest

RESULTS: dict[int, dict[str, float]] = {}


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if RESULTS:
        print("\nwhole closed-loop episodes (oracle, paper-funnel scenarios, 150 steps), cold vs warm start:")
        for scenarios, r in RESULTS.items():
            print(f"  {scenarios:3d} scenarios: cold {r['cold']:8.1f} drone-steps/s"
                  f"  warm {r['warm']:8.1f} drone-steps/s"
                  f" ({r['warm_iterations']:.2f} it/QP, {100 * r['accepted']:.1f} % warm-accepted)"
                  f"  warm / cold x{r['warm'] / r['cold']:.2f}; total cost {r['cold_cost']:.6f} / {r['warm_cost']:.6f},"
                  f" collisions {r['cold_collisions']:.0f} / {r['warm_collisions']:.0f}")


@pytest.mark.bench
@pytest.mark.parametrize("scenarios", [10, 64])
def test_whole_episode_drone_steps_per_second_cold_vs_warm(benchmark, scenarios):
    import torch

    from swarmcast.core import keys
    from swarmcast.core.registry import ComponentSpec
    from swarmcast.data.simulate import oracle_rollout
    from swarmcast.data.simulate_config import SimulateConfig, split_seeds
    from swarmcast.sim.metrics import MetricsConfig, episode_metrics
    from swarmcast.sim.rollout import run_episodes, to_episodes
    from swarmcast.sim.scenario import sample_scenarios

    torch.set_num_threads(1)
    r: dict[str, float] = {}
    for mode in ("cold", "warm"):
        cfg = SimulateConfig()
        cfg.simulation.splits = {"test": scenarios}
        cfg.controller = ComponentSpec("DMPC", {"warm_start": mode == "warm"})
        # simulate_shard's body, with the controller at hand for its warm-start counts.
        scenarios_td = sample_scenarios(split_seeds(cfg)["test"], cfg.scenario)
        start = time.perf_counter()
        env, policy = oracle_rollout(cfg, scenarios_td, cfg.simulation.steps)
        controller = next(m for m in policy.modules() if hasattr(m, "warm_start"))
        rollout = run_episodes(env, policy, cfg.simulation.steps)
        wall = time.perf_counter() - start
        episodes = to_episodes(rollout, scenarios_td, MetricsConfig.from_dmpc(cfg.dmpc))
        drone_steps = int(episodes[keys.AGENT_MASK].sum()) * cfg.simulation.steps
        metrics = episode_metrics(episodes, MetricsConfig.from_dmpc(cfg.dmpc))
        r[mode] = drone_steps / wall
        r[f"{mode}_cost"] = float(metrics["total"].mean())
        r[f"{mode}_collisions"] = float(metrics["collisions"].sum())
        if mode == "warm":
            r["accepted"] = getattr(controller, "warm_solves", 0) / drone_steps
            iterations = rollout.get(keys.QP_ITERATIONS, None)
            r["warm_iterations"] = float("nan") if iterations is None else float(iterations.sum()) / drone_steps
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    RESULTS[scenarios] = r
    benchmark.extra_info.update(r)
    assert abs(r["warm_cost"] - r["cold_cost"]) <= 1e-6 * abs(r["cold_cost"])
    assert r["warm_collisions"] == r["cold_collisions"]
