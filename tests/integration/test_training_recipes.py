"""Every training recipe parses (``--print_config``); the tiny ones train end to end with MLflow."""

import contextlib
import io
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
TRAIN_RECIPES = sorted(p for p in (REPO / "recipes").glob("*/*.yaml")
                       if p.stem not in ("simulate", "train_base") and p.parent.name != "base")
TINY = [p for p in TRAIN_RECIPES if p.parent.name == "tiny"]


def run(argv):
    from swarmcast.cli.main import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as stop:
            code = stop.code or 0
    return code, out.getvalue()


@pytest.mark.parametrize("recipe", TRAIN_RECIPES, ids=[f"{p.parent.name}/{p.stem}" for p in TRAIN_RECIPES])
def test_recipe_parses_with_print_config(recipe, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, printed = run(["fit", "--config", str(recipe), "--print_config"])
    assert code == 0
    config = yaml.safe_load(printed)
    assert config["model"]["predictor"]["class_path"].endswith(
        yaml.safe_load(recipe.read_text())["model"]["predictor"]["class_path"])
    assert config["data"]["dataset"].startswith("datasets/")


@pytest.fixture(scope="module")
def tiny_workdir(tmp_path_factory):
    """A folder with datasets/tiny (short real episodes) for the tiny recipes."""
    from conftest import simulate_short_tiny

    return simulate_short_tiny(tmp_path_factory.mktemp("tiny"))


@pytest.mark.slow
@pytest.mark.parametrize("recipe", TINY, ids=[p.stem for p in TINY])
def test_tiny_recipe_trains_and_tests(recipe, tiny_workdir, monkeypatch):
    import mlflow

    monkeypatch.chdir(tiny_workdir)
    common = ["--trainer.enable_progress_bar", "false"]
    trains = yaml.safe_load(recipe.read_text()).get("trainer", {}).get("max_epochs", 1) != 0
    ckpt_args = []
    if trains:
        code, _ = run(["fit", "--config", str(recipe), *common])
        assert code == 0
        ckpt = tiny_workdir / "runs" / "checkpoints" / "tiny" / recipe.stem / "last.ckpt"
        assert ckpt.is_file()
        ckpt_args = ["--ckpt_path", str(ckpt)]
    code, _ = run(["test", "--config", str(recipe), *ckpt_args, *common])
    assert code == 0
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tiny_workdir / 'runs' / 'mlflow.db'}")
    exp = client.get_experiment_by_name("swarmcast-train")
    runs = client.search_runs([exp.experiment_id], order_by=["start_time DESC"], max_results=1)
    metrics = runs[0].data.metrics
    assert "test/ade" in metrics and "test/error_step_16" in metrics
    assert {a.path for a in client.list_artifacts(runs[0].info.run_id)} >= {"config.yaml"}
    if trains:  # the test is a run of its own, linked to the run that trained the checkpoint
        from swarmcast.predictors.weights import RUN_ID_TAG, TRAINED_IN_TAG, load_checkpoint

        trained_in = load_checkpoint(ckpt)[RUN_ID_TAG]
        assert runs[0].info.run_id != trained_in and runs[0].data.tags.get(TRAINED_IN_TAG) == trained_in
        assert client.get_run(trained_in).info.status == "FINISHED"
