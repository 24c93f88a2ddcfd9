"""Closed-loop evaluation: the oracle reproduces the simulator, stale messages and bad predictions are
handled, sweeps resume, tables are built from the MLflow runs, bad sweep input is refused."""

from pathlib import Path

import pytest
import torch

from swarmcast.core import keys
from swarmcast.core.contracts import Predictor

REPO = Path(__file__).resolve().parents[2]
STEPS = 30


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A folder with a real tiny dataset (1 train + 1 test scenario, 30 steps) and runs/."""
    from conftest import simulate_short_tiny

    return simulate_short_tiny(tmp_path_factory.mktemp("closed_loop"), STEPS, {"train": 1, "test": 2})


def _evaluate(workdir, **model_args):
    import lightning as L

    from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule

    module = ClosedLoopEval(output_dir=str(workdir / "eval" / model_args["row"]), **model_args)
    dm = ScenarioDataModule(str(workdir / "datasets/tiny"), scenarios_per_batch=2)
    trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False)
    trainer.test(module, datamodule=dm, verbose=False)
    return module


def test_oracle_closed_loop_equals_the_simulator(workdir):
    from swarmcast.data.shards import load_episodes
    from swarmcast.data.simulate_config import SimulateConfig
    from swarmcast.sim.metrics import MetricsConfig, episode_metrics, summarise

    module = _evaluate(workdir, row="DMPC", predictor={"class_path": "Oracle"})
    stored = load_episodes(workdir / "datasets/tiny", "test")
    expected = summarise(episode_metrics(stored, MetricsConfig.from_dmpc(SimulateConfig().dmpc)))
    for key, value in expected.items():
        assert module.summary[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    # The oracle's prediction of a neighbour is its one-step-old plan shifted: exact at step 1 only
    # up to the re-planning, and finite everywhere.
    assert 0 <= module.summary["pred/error_step_1"] < module.summary["pred/error_step_16"]
    assert module.summary["pred/fallbacks"] == 0
    # Plans are input references, which lead the drone: near an obstacle a reference sample may lie
    # inside it (counted by pred/through_obstacle) while the drones themselves keep clear.
    assert module.summary["distance/min_obstacle_distance_worst"] > 0.07


def test_finished_episodes_are_not_simulated_again(workdir, monkeypatch):
    from swarmcast.eval.task import ClosedLoopEval

    _evaluate(workdir, row="CV", predictor={"class_path": "ConstantVelocity"})

    def boom(self, seeds):
        raise AssertionError(f"re-simulated {seeds}")

    monkeypatch.setattr(ClosedLoopEval, "run_episodes", boom)
    again = _evaluate(workdir, row="CV", predictor={"class_path": "ConstantVelocity"})
    assert again.summary["episode/count"] == 2


def test_a_cell_of_other_code_is_simulated_again(workdir, monkeypatch):
    from swarmcast.eval import task
    from swarmcast.eval.task import ClosedLoopEval

    cv = {"class_path": "ConstantVelocity"}
    first = _evaluate(workdir, row="CV other code", predictor=cv)
    simulated = []
    original = ClosedLoopEval.run_episodes

    def counting(self, seeds):
        simulated.append(list(seeds))
        return original(self, seeds)

    monkeypatch.setattr(ClosedLoopEval, "run_episodes", counting)
    # As if the sources had changed: the cell hash reads the fingerprint the eval task imported.
    monkeypatch.setattr(task, "code_fingerprint", lambda *plugins: "0" * 16)
    again = _evaluate(workdir, row="CV other code", predictor=cv)
    assert again.cell_hash() != first.cell_hash()
    assert simulated, "the episodes of other code were reused"
    assert again.summary["episode/count"] == 2
    moved = list((workdir / "eval" / "CV other code").glob("episodes.bak-*"))
    assert len(moved) == 1 and len(list(moved[0].glob("*.pt"))) == 2  # the old episodes kept, not deleted


class _NaNPredictor(Predictor):
    """Test-only predictor that fails: NaN for every second sample (exercises our containment path)."""

    in_keys = [keys.TARGET_POS_HIST, keys.FRAME_ORIGIN]
    out_keys = [keys.PRED_MEAN, keys.PRED_STD]

    def forward(self, td):
        B = td.batch_size[0]
        mean = td[keys.FRAME_ORIGIN][:, None].expand(B, 16, 3).clone()
        mean[::2] = float("nan")
        td.set(keys.PRED_MEAN, mean)
        td.set(keys.PRED_STD, torch.zeros_like(mean))
        return td


def test_nan_predictions_are_contained_and_counted():
    from swarmcast.data.features import FeatureConfig
    from swarmcast.predictors.closed_loop_predictor import PRED_FALLBACK, ClosedLoopPredictor
    from swarmcast.testing import TINY_AGENTS, tiny_env

    env = tiny_env()
    wrapper = ClosedLoopPredictor(_NaNPredictor(), FeatureConfig(max_swarm=TINY_AGENTS - 1))
    out = wrapper(env.reset())
    valid = out[keys.AGENT_NEIGHBOURS] >= 0
    assert torch.isfinite(out[keys.PRED_MEAN][valid]).all()
    assert out[PRED_FALLBACK][valid].sum() == (valid.sum() + 1) // 2


def _fusion_and_prior():
    from swarmcast_plugins.predictors.fusion import BayesFusion

    torch.manual_seed(0)
    fusion = BayesFusion(message_source="received").eval()
    return fusion, fusion.prior


def test_stale_messages_are_not_fused_and_fresh_ones_are():
    from swarmcast.data.features import FeatureConfig
    from swarmcast.predictors.closed_loop_predictor import ClosedLoopPredictor
    from swarmcast.testing import TINY_AGENTS, tiny_env

    features = FeatureConfig(max_swarm=TINY_AGENTS - 1)
    obs = tiny_env().reset()
    fusion, prior = _fusion_and_prior()
    with torch.no_grad():
        prior_only = ClosedLoopPredictor(prior, features)(obs.clone())[keys.PRED_MEAN]
        stale = obs.clone()
        stale.set(keys.MSG_AGE, torch.full_like(stale[keys.MSG_AGE], 2))
        fused_stale = ClosedLoopPredictor(fusion, features, fresh_age=1)(stale)[keys.PRED_MEAN]
        fused_fresh = ClosedLoopPredictor(fusion, features, fresh_age=1)(obs.clone())[keys.PRED_MEAN]
    valid = obs[keys.AGENT_NEIGHBOURS] >= 0
    assert torch.equal(fused_stale[valid], prior_only[valid])
    assert not torch.allclose(fused_fresh[valid], prior_only[valid])


def test_vae_decoder_realigns_a_stale_message_by_its_age():
    from tensordict import TensorDict

    from swarmcast.sim.bezier import shift_plan
    from swarmcast_plugins.predictors.vae import VAE

    torch.manual_seed(0)
    vae = VAE(latent_dim=6).eval()
    z, origin = torch.randn(5, 6), torch.randn(5, 3)
    fresh = vae.decode(TensorDict({keys.MSG_Z: z, keys.MSG_ORIGIN: origin}, [5]))[keys.PRED_MEAN]
    age = torch.tensor([0, 1, 2, 3, 20])
    aged = vae.decode(TensorDict({keys.MSG_Z: z, keys.MSG_ORIGIN: origin, keys.MSG_AGE: age}, [5]))[keys.PRED_MEAN]
    assert torch.equal(aged, shift_plan(fresh, age))
    assert torch.equal(aged[0], fresh[0]) and not torch.equal(aged[2], fresh[2])


def test_message_only_predictor_falls_back_without_a_message():
    from swarmcast.data.features import FeatureConfig
    from swarmcast.predictors.closed_loop_predictor import PRED_FALLBACK, ClosedLoopPredictor
    from swarmcast.testing import TINY_AGENTS, tiny_env
    from swarmcast_plugins.predictors.constant_velocity import ConstantVelocity
    from swarmcast_plugins.predictors.vae import VAE

    features = FeatureConfig(max_swarm=TINY_AGENTS - 1)
    obs = tiny_env().reset()
    obs.set(keys.MSG_VALID, torch.zeros_like(obs[keys.MSG_VALID]))
    with torch.no_grad():
        vae = ClosedLoopPredictor(VAE(message_source="received").eval(), features)(obs.clone())
        cv = ClosedLoopPredictor(ConstantVelocity(), features)(obs.clone())
    valid = obs[keys.AGENT_NEIGHBOURS] >= 0
    assert torch.allclose(vae[keys.PRED_MEAN][valid], cv[keys.PRED_MEAN][valid])
    assert vae[PRED_FALLBACK][valid].all()


def _sweep_yaml(workdir, cells, name="table1"):
    import yaml

    path = workdir / f"{name}.yaml"
    path.write_text(yaml.safe_dump({
        "sweep": name, "preset": "test", "dataset": str(workdir / "datasets/tiny"), "scenarios_per_batch": 2,
        "output_dir": str(workdir / "sweeps"), "runs_dir": str(workdir / "runs"), "cells": cells}))
    return path


def test_sweep_logs_parent_and_children_resumes_and_tables_are_rebuilt(workdir):
    import mlflow

    from swarmcast.experiments.sweeps import load_sweep, run_sweep
    from swarmcast.experiments.tables import build_tables

    cells = [{"label": "DMPC", "reference": True, "predictor": {"class_path": "Oracle"}},
             {"label": "CV", "predictor": {"class_path": "ConstantVelocity"},
              "channels": [{"class_path": "Lossy", "init_args": {"p_loss": 0.25}}]}]
    cfg = load_sweep(_sweep_yaml(workdir, cells))
    first = run_sweep(cfg, show_progress=False)
    assert [r["skipped"] for r in first] == [False, False]
    second = run_sweep(cfg, show_progress=False)
    assert [r["skipped"] for r in second] == [True, True]
    assert second[1]["metrics"] == first[1]["metrics"]

    client = mlflow.tracking.MlflowClient(f"sqlite:///{workdir / 'runs' / 'mlflow.db'}")
    exp = client.get_experiment_by_name("swarmcast-eval")
    parents = client.search_runs([exp.experiment_id], "tags.job = 'sweep'")
    assert len(parents) == 2
    children = client.search_runs([exp.experiment_id], f"tags.mlflow.parentRunId = '{parents[0].info.run_id}'")
    tags = {c.data.tags["cell"]: c.data.tags for c in children}
    assert set(tags) == {"DMPC", "CV"}
    # A channel's tags come from its own class_path and init_args (no p_loss/period guessed elsewhere).
    assert tags["CV"]["channel.p_loss"] == "0.25" and tags["CV"]["channel"] == "Lossy(p_loss=0.25)"
    assert "channel.p_loss" not in tags["DMPC"] and "period" not in tags["DMPC"]
    assert tags["CV"]["predictor"] == "ConstantVelocity" and tags["DMPC"]["reference"] == "true"
    assert tags["DMPC"]["dataset_hash"] and tags["DMPC"]["git_sha"]

    markdown = build_tables(workdir / "runs", "test", workdir / "report")
    oracle_row = next(line for line in markdown.splitlines() if line.startswith("| DMPC |"))
    assert "| 1.00 |" in oracle_row  # the oracle's ratio to itself
    assert "| CV |" in markdown and (workdir / "report" / "tables.tex").read_text().count("\\begin{tabular}") == 4
    assert (workdir / "sweeps" / "table1" / "report" / "distance_comparison.png").is_file()
    assert list((workdir / "sweeps" / "table1" / "report").glob("*.gif"))


def test_sweep_with_an_unknown_channel_argument_is_refused(workdir):
    from swarmcast.core.config import ConfigError
    from swarmcast.experiments.sweeps import load_sweep, run_sweep

    cells = [{"label": "bad", "predictor": {"class_path": "Oracle"},
              "channels": [{"class_path": "Lossy", "init_args": {"p_los": 0.5}}]}]
    with pytest.raises(ConfigError, match=r"p_los.*did you mean 'p_loss'"):
        run_sweep(load_sweep(_sweep_yaml(workdir, cells, "bad")), show_progress=False)


def test_checkpoint_of_another_predictor_is_refused(tmp_path):
    from swarmcast.core.config import ConfigError
    from swarmcast.predictors.weights import trained_predictor
    from swarmcast.train.task import PREDICTOR_TAG

    ckpt = tmp_path / "vae.ckpt"
    torch.save({PREDICTOR_TAG: "VAE", "state_dict": {}}, ckpt)
    with pytest.raises(ConfigError, match=r"holds a VAE predictor but EvolveGCN is built"):
        trained_predictor(REPO / "recipes/tiny/eg.yaml", checkpoint=ckpt)


@pytest.mark.parametrize("change", ["range", "draw"])
def test_evaluation_on_a_dataset_of_other_scenarios_is_refused(workdir, tmp_path, change):
    """Weights trained on other scenarios (another size range) are refused; a test set that draws the
    same sizes in turn (``n_agents_draw: stratified``, the benchmark's) is flown."""
    import yaml

    from swarmcast.data.manifest import DatasetError, read_manifest, write_manifest

    other = tmp_path / "datasets" / "other"
    other.mkdir(parents=True)
    manifest = read_manifest(workdir / "datasets/tiny")
    if change == "range":
        manifest["config"]["scenario"]["n_agents_range"] = [10, 14]
    else:
        manifest["config"]["scenario"]["n_agents_draw"] = "stratified"
    from swarmcast.core.config import config_hash
    from swarmcast.data.manifest import CONFIG_SECTIONS

    manifest["config_hash"] = config_hash({k: manifest["config"][k] for k in CONFIG_SECTIONS})  # a consistent one
    write_manifest(other, manifest)
    recipe = tmp_path / "eg.yaml"
    recipe.write_text(yaml.safe_dump({"__base__": str(REPO / "recipes/tiny/eg.yaml"),
                                      "data": {"dataset": str(other)}}))
    from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule
    from swarmcast.predictors.weights import PREDICTOR_TAG, build_predictor

    # A checkpoint from before checkpoints recorded their dataset: the recipe's data.dataset is checked.
    eg = build_predictor({"class_path": "EvolveGCN", "init_args": {"hidden": 32}})
    old = tmp_path / "old.ckpt"
    torch.save({"state_dict": {f"predictor.{k}": v for k, v in eg.state_dict().items()}, PREDICTOR_TAG: "EvolveGCN"},
               old)
    module = ClosedLoopEval(row="EG", recipe=str(recipe), checkpoint=str(old))
    dm = ScenarioDataModule(str(workdir / "datasets/tiny"))
    if change == "draw":
        module.prepare(dm)
        return
    with pytest.raises(DatasetError, match="scenario settings differ"):
        module.prepare(dm)


SWEEP_RECIPES = sorted((REPO / "recipes").glob("*/sweeps/*.yaml"))


@pytest.mark.parametrize("path", SWEEP_RECIPES, ids=[f"{p.parts[-3]}/{p.stem}" for p in SWEEP_RECIPES])
def test_sweep_recipe_parses_and_names_existing_recipes_and_channel_arguments(path):
    from swarmcast.core.recipes import load_recipe
    from swarmcast.core.registry import check_init_args, resolve_class_path
    from swarmcast.eval.task import ClosedLoopEval
    from swarmcast.experiments.paper import SWEEPS
    from swarmcast.experiments.reproduce import sweep_order
    from swarmcast.experiments.sweeps import cell_args, load_sweep
    from swarmcast.sim.comm import MessageChannel

    cfg = load_sweep(path)
    assert cfg.preset == path.parts[-3]
    assert cfg.sweep in (SWEEPS if cfg.preset != "benchmark" else (*sweep_order("benchmark"), "radio"))
    for cell in cfg.cells:
        args = cell_args(cfg, cell)
        ClosedLoopEval(**args)  # the arguments exist and exactly one predictor source is given
        if args.get("recipe"):
            assert (REPO / args["recipe"]).is_file(), args["recipe"]
            assert load_recipe(REPO / args["recipe"])["model"]["predictor"]["class_path"]
        for n, spec in enumerate(args.get("channels") or []):
            cls = resolve_class_path("channels", spec["class_path"])
            assert issubclass(cls, MessageChannel)
            check_init_args(cls, spec.get("init_args") or {}, f"channels[{n}]")


@pytest.mark.slow
def test_two_ddp_ranks_give_the_single_process_result(workdir):
    """`swarmcast test` on a closed-loop recipe, scenarios sharded over 2 ddp ranks (Lightning's
    distributed sampler), rank 0 aggregating: the same summary as one process."""
    import json
    import os
    import subprocess
    import sys

    import yaml

    single = _evaluate(workdir, row="DMPC", predictor={"class_path": "Oracle"}).summary
    recipe = workdir / "oracle_eval.yaml"
    recipe.write_text(yaml.safe_dump({
        "__task__": "closed_loop", "trainer": {"accelerator": "cpu", "devices": 2, "strategy": "ddp", "logger": False},
        "model": {"row": "DMPC", "predictor": {"class_path": "Oracle"}, "output_dir": str(workdir / "eval_ddp")},
        "data": {"dataset": str(workdir / "datasets/tiny"), "scenarios_per_batch": 1}}))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "swarmcast.cli.main", "test", "--config", str(recipe)], cwd=workdir,
                          env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    ddp = json.loads((workdir / "eval_ddp" / "summary.json").read_text())["metrics"]
    assert sorted(p.name for p in (workdir / "eval_ddp" / "episodes").glob("*.pt")) == sorted(
        p.name for p in (workdir / "eval" / "DMPC" / "episodes").glob("*.pt"))
    for key, value in single.items():
        assert ddp[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def test_predictions_through_an_obstacle_are_counted():
    from swarmcast.predictors.closed_loop_predictor import PredictionErrorProbe
    from swarmcast.testing import tiny_observation

    td = tiny_observation()
    td.set(keys.AGENT_PLAN, td[keys.AGENT_PREV_PLAN])
    valid = (td[keys.AGENT_NEIGHBOURS] >= 0) & td[keys.AGENT_MASK][..., None]
    probe = PredictionErrorProbe()
    probe(td.clone())
    assert probe.summary()["inside"].sum() == 0  # hovering drones' plans are clear of the funnel
    through = td.clone()
    centre = td[keys.OBSTACLE_CENTER][:, 0]  # [S,3]: every prediction passes the first obstacle's centre
    mean = through[keys.PRED_MEAN].clone()
    mean[..., 8, :] = centre[:, None, None, :].expand_as(mean[..., 8, :])
    through.set(keys.PRED_MEAN, mean)
    probe = PredictionErrorProbe()
    probe(through)
    assert probe.summary()["inside"].sum() == valid.sum()
