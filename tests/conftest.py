"""Shared fixtures: small deterministic oracle episodes (real env, real QPs), computed once."""

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def oracle_config():
    from swarmcast.data.simulate import SimulateConfig

    cfg = SimulateConfig()
    cfg.scenario = type(cfg.scenario)(n_agents_range=(6, 8))
    cfg.simulation.steps = 150
    cfg.tracking.enabled = False
    return cfg


@pytest.fixture(scope="session")
def oracle_episodes(oracle_config):
    """Two full 30 s oracle episodes through the funnel (seeds 11 and 12)."""
    from swarmcast.data.simulate import simulate_shard

    return simulate_shard(oracle_config, [11, 12])


@pytest.fixture(scope="module")
def one_thread():
    """One intra-op thread: the box's 2 cores are shared, and two threads on small LSTMs/convs
    oversubscribe them (~30x slower than one)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def simulate_short_tiny(root, steps: int = 25, splits: dict | None = None):
    """``root/datasets/tiny``: the tiny recipe's scenarios with ``steps``-step episodes, untracked."""
    from pathlib import Path

    from swarmcast.data.simulate import load_simulate_config
    from swarmcast.data.simulate_job import run_simulate

    repo = Path(__file__).resolve().parents[1]
    cfg = load_simulate_config(repo / "recipes/tiny/simulate.yaml", out=str(Path(root) / "datasets/tiny"), steps=steps)
    if splits is not None:
        cfg.simulation.splits = splits
    cfg.tracking.enabled = False
    run_simulate(cfg, show_progress=False)
    return Path(root)
