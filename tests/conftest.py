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
