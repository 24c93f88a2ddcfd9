"""Training throughput of every learned predictor, with and without the KKT term (``make bench``).

One measured round is one optimizer step of :class:`~swarmcast.train.task.PredictionTask`
(``training_step`` + backward + Adam) on a fixed batch of 64 samples. The batch comes from a real
tiny dataset simulated once per module into a temporary folder (``recipes/tiny/simulate.yaml``, 25
steps, like the integration tests) and carries the ``("kkt", ...)`` entries of
``PredictionDataModule(kkt=True)``. With ``kkt_beta > 0`` the step also predicts the K = 4
neighbours of every target and solves and differentiates the target's DMPC QP (``condensed``
backend), so the interesting number is the slowdown ratio, measured in the same session.

Predictors are built as in ``recipes/paper`` (hidden 128, L = 24; the fusion with
``message_source="encode"`` as in ``vae_eg_kkt``); ``YNet3D`` (its defaults) is measured when it is
registered, with one round (:data:`SLOW`).
``ConstantVelocity`` has no parameters and is not trained. Each test stores ``samples_per_s``
(fastest round: other jobs share the machine and only ever add time) and, for the KKT row, the
``kkt_slowdown`` in ``benchmark.extra_info``; a table prints at the end of the module.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
BATCH = 64
ROUNDS = 5
# YNet3D's 3D U-Nets take ~20 s a step here (~100 s with KKT): one round, and no warm-up, whose
# first-call overhead is lost in that.
SLOW = {"YNet3D": 1}
KKT_BETA = 1.0


def _evolvegcn():
    from swarmcast_plugins.predictors.evolvegcn import EvolveGCN

    return EvolveGCN(hidden=128)


def _vae():
    from swarmcast_plugins.predictors.vae import VAE

    return VAE(latent_dim=24, hidden=128)


def _fusion():
    from swarmcast_plugins.predictors.fusion import BayesFusion

    return BayesFusion(prior=_evolvegcn(), observation=_vae(), message_source="encode")


def _lia():
    from swarmcast_plugins.predictors.lia import LIA

    return LIA(hidden=128)


def _ynet():
    from swarmcast_plugins.predictors.ynet import YNet3D

    return YNet3D()


BUILDERS: dict[str, Callable[[], torch.nn.Module]] = {
    "EvolveGCN": _evolvegcn, "VAE": _vae, "BayesFusion(EG+VAE)": _fusion, "LIA": _lia, "YNet3D": _ynet,
}
CASES = [(name, kkt) for name in BUILDERS for kkt in (False, True)]  # no-KKT first: the ratio needs it


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory):
    """64 training samples with KKT entries from a real tiny dataset (2 train scenarios, 25 steps)."""
    from swarmcast.data.datamodule import PredictionDataModule
    from swarmcast.data.simulate import run_simulate
    from swarmcast.data.simulate_config import load_simulate_config

    folder = tmp_path_factory.mktemp("training_speed") / "datasets" / "tiny"
    cfg = load_simulate_config(REPO / "recipes/tiny/simulate.yaml", out=str(folder), steps=25)
    cfg.tracking.enabled = False
    run_simulate(cfg, show_progress=False)
    dm = PredictionDataModule(str(folder), batch_size=BATCH, kkt=True, successful_only=False, val_fraction=0.0)
    dm.setup("fit")
    samples = dm.dataset_for("train")
    # Spread over the split (several steps and drones), fixed by the seed.
    rows = torch.randperm(len(samples), generator=torch.Generator().manual_seed(0))[:BATCH].sort().values
    return samples.__getitems__(rows.tolist())


@pytest.fixture(scope="module")
def results(request: pytest.FixtureRequest) -> Iterator[dict[tuple[str, bool], dict[str, float]]]:
    table: dict[tuple[str, bool], dict[str, float]] = {}
    yield table
    slow = ", ".join(f"{name}: {rounds}" for name, rounds in SLOW.items())
    lines = [f"training step, batch {BATCH}, fastest of {ROUNDS} rounds ({slow}), torch threads "
             f"{torch.get_num_threads()}:",
             f"{'predictor':>20} {'samples/s':>10} {'+KKT':>9} {'KKT slowdown':>13} {'QP fail':>8}"]
    for name in BUILDERS:
        plain, kkt = table.get((name, False)), table.get((name, True))
        if plain is None and kkt is None:
            continue
        ratio = f"{kkt['kkt_slowdown']:.2f}x" if kkt and "kkt_slowdown" in kkt else "-"
        fail = f"{kkt['qp_fail_rate']:.0%}" if kkt else "-"
        lines.append(f"{name:>20} {_rate(plain):>10} {_rate(kkt):>9} {ratio:>13} {fail:>8}")
    capture = request.config.pluginmanager.getplugin("capturemanager")
    with capture.global_and_fixture_disabled():
        print("\n" + "\n".join(lines))


def _rate(row: dict[str, float] | None) -> str:
    return f"{row['samples_per_s']:.1f}" if row else "-"


@pytest.mark.bench
@pytest.mark.parametrize(("name", "kkt"), CASES, ids=[f"{n}-{'kkt' if k else 'l2'}" for n, k in CASES])
def test_training_step_speed(benchmark, name: str, kkt: bool, batch, results) -> None:
    from swarmcast.train.task import PredictionTask

    torch.manual_seed(0)
    task = PredictionTask(BUILDERS[name](), kkt_beta=KKT_BETA if kkt else 0.0, kkt_backend="condensed")
    task.train()
    optimizer = task.configure_optimizers()
    logged: dict[str, float] = {}

    def record(name: str, value, **_) -> None:
        logged[name] = float(torch.as_tensor(value).detach())

    task.log = record  # no Trainer is attached: keep what training_step logs instead of a warning per call

    def step() -> float:
        optimizer.zero_grad(set_to_none=True)
        loss = task.training_step(batch.clone(), 0)
        loss.backward()
        optimizer.step()
        return float(loss.detach())

    rounds = SLOW.get(name, ROUNDS)
    warmup = 0 if name in SLOW else 1
    start = time.perf_counter()
    loss = benchmark.pedantic(step, rounds=rounds, iterations=1, warmup_rounds=warmup)
    wall = (time.perf_counter() - start) / (rounds + warmup)
    seconds = benchmark.stats.stats.min if benchmark.stats is not None else wall
    row = {"samples_per_s": BATCH / seconds, "ms_per_step": 1e3 * seconds, "rounds": rounds}
    if kkt:
        row["qp_fail_rate"] = logged["train/qp_fail_rate"]  # of the last step; failed QPs drop out of the term
        plain = results.get((name, False))
        if plain is not None:
            row["kkt_slowdown"] = plain["samples_per_s"] / row["samples_per_s"]
    benchmark.extra_info.update(row, predictor=name, kkt=kkt, kkt_beta=KKT_BETA if kkt else 0.0, batch=BATCH,
                                parameters=sum(p.numel() for p in task.predictor.parameters()),
                                threads=torch.get_num_threads(), load_average=os.getloadavg())
    results[(name, kkt)] = row
    assert torch.isfinite(torch.tensor(loss))
