"""Shared fixtures: small deterministic oracle episodes (real env, real QPs), computed once."""

import os
import signal
import tempfile

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# The plugin preflight caches its passes; the suite keeps its cache out of the user's ~/.cache.
os.environ.setdefault("SWARMCAST_CACHE_DIR", tempfile.mkdtemp(prefix="swarmcast-test-cache-"))
# The fault tests stop child processes with SIGINT. A shell that starts the suite in the background
# (`make test &`, many CI runners) ignores SIGINT, and an ignored signal is inherited through exec, so
# the children would never see their Ctrl-C. A handler (unlike SIG_IGN) is reset to the default at
# exec, so the children get Python's usual KeyboardInterrupt.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def oracle_config():
    from swarmcast.data.simulate_config import SimulateConfig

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

    from swarmcast.data.simulate import run_simulate
    from swarmcast.data.simulate_config import load_simulate_config

    repo = Path(__file__).resolve().parents[1]
    cfg = load_simulate_config(repo / "recipes/tiny/simulate.yaml", out=str(Path(root) / "datasets/tiny"), steps=steps)
    if splits is not None:
        cfg.simulation.splits = splits
    cfg.tracking.enabled = False
    run_simulate(cfg, show_progress=False)
    return Path(root)


def scenario_dataset(root, test_seeds: tuple[int, ...] = (100000,), max_agents: int = 8, min_agents: int = 6,
                     channel=None, name: str = "scenarios"):
    """``root/datasets/<name>``: a complete dataset manifest with no shards (no simulation: instant),
    enough for closed-loop evaluation, which simulates its episodes from the test seeds and the config
    (``channel``: the simulate recipe's channel spec, default the config's)."""
    import json
    from pathlib import Path

    from swarmcast.core.config import to_mapping
    from swarmcast.data.manifest import FORMAT_NAME, FORMAT_VERSION
    from swarmcast.data.simulate import channel_regime
    from swarmcast.data.simulate_config import SimulateConfig
    from swarmcast.sim.scenario import ScenarioConfig

    cfg = SimulateConfig()
    cfg.scenario = ScenarioConfig(n_agents_range=(min_agents, max_agents), max_agents=max_agents)
    if channel is not None:
        cfg.channel = channel
    folder = Path(root) / "datasets" / name
    folder.mkdir(parents=True, exist_ok=True)
    manifest = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "status": "complete",
                "config": to_mapping(cfg), "config_hash": cfg.dataset_hash(),
                "seeds": {"train": [], "test": list(test_seeds)}, "shards": {"train": 0, "test": 0},
                "regime": channel_regime(cfg)}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def run_cli(capsys, cwd, *args: object) -> tuple[int, str]:
    """``swarmcast ARGS`` in this process from ``cwd``: ``(exit status, stderr)``."""
    from pathlib import Path

    from swarmcast.cli.main import main

    before = Path.cwd()
    os.chdir(cwd)
    try:
        capsys.readouterr()
        rc = main([str(a) for a in args])
    finally:
        os.chdir(before)
    return rc, capsys.readouterr().err
