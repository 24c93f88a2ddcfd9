"""The example plugin package (``examples/swarmcast-example-plugins``) installs for real and swarmcast
finds it through its entry points: ``swarmcast plugins list``, the registry, the contract checks, a
training recipe naming it by short ``class_path``, every Python snippet of ``docs/plugins.md``, and,
end to end, its message predictor fused with its prior: trained by ``swarmcast fit`` and flown by
``swarmcast sweep`` cells over its random channel, under the dataset's DMPC and under its own controller.

The package is built from a copy of its folder (a setuptools build writes ``build/`` and
``*.egg-info`` next to the sources) and installed with ``pip --target`` into a temporary folder;
the checks run in subprocesses with that folder on ``PYTHONPATH``, so the project venv is untouched.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "swarmcast-example-plugins"
DOCS = REPO / "docs" / "plugins.md"
DIST = "swarmcast-example-plugins"
PLUGINS = {"DampedVelocity": ("predictors", "damped_velocity"), "LinearCodec": ("predictors", "linear_codec"),
           "RangeLimited": ("channels", "range_limited"), "DistanceLoss": ("channels", "distance_loss"),
           "WideDMPC": ("controllers", "wide_dmpc")}
FUSION_CELL = "fusion over DistanceLoss"
WIDE_CELL = "fusion over DistanceLoss, WideDMPC"
WIDE_ORACLE = "DMPC, WideDMPC"


def _install(source: Path, target: Path) -> None:
    """``pip install --no-deps --no-build-isolation --target``: a real install, outside the project venv
    (setuptools, the example's build backend, is a dev dependency of swarmcast)."""
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
           "--disable-pip-version-check", "--no-cache-dir", "--quiet", "--target", str(target), str(source)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"pip install of the example failed:\n{done.stdout}\n{done.stderr}"


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("example_plugins")
    source = root / "source"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "dist", "*.egg-info", "__pycache__"))
    target = root / "site"
    _install(source, target)
    assert (target / "swarmcast_example_plugins").is_dir()
    assert any(target.glob("swarmcast_example_plugins-*.dist-info/entry_points.txt"))
    return target


def _run(site: Path, args: list[str], cwd: Path, timeout: int = 300) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")])),
               OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{' '.join(args[:4])} ... failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"
    return done.stdout


def _swarmcast() -> list[str]:
    script = Path(sys.executable).with_name("swarmcast")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "swarmcast.cli.main"]


def test_plugins_list_shows_the_example(site: Path, tmp_path: Path) -> None:
    table = _run(site, [*_swarmcast(), "plugins", "list"], cwd=tmp_path)
    rows = {line.split()[0]: line.split() for line in table.splitlines()[2:] if line.strip()}
    for name, (kind, _) in PLUGINS.items():
        assert name in rows, f"{name} missing from `swarmcast plugins list`:\n{table}"
        assert rows[name][1:5] == [kind, DIST, "0.1.0", "ok"], rows[name]
    assert rows["Oracle"][2] == "swarmcast"  # the first-party plugins are still there


def test_registry_resolves_and_contract_checks_pass(site: Path, tmp_path: Path) -> None:
    script = textwrap.dedent(f"""
        from swarmcast.core.registry import registry, resolve_class_path
        from swarmcast.testing import check_channel, check_controller, check_predictor

        for name, (kind, module) in {PLUGINS!r}.items():
            cls = registry(kind).get(name)
            assert cls.__module__ == f"swarmcast_example_plugins.{{module}}", cls.__module__
            assert resolve_class_path(kind, name) is cls
            record = next(r for r in registry(kind).records() if r.name == name)
            assert (record.distribution, record.version, record.status) == ({DIST!r}, "0.1.0", "ok"), record
        check_predictor(registry("predictors").get("DampedVelocity"))
        check_predictor(registry("predictors").get("DampedVelocity"), {{"learn_tau": False}})
        check_predictor(registry("predictors").get("LinearCodec"))
        check_predictor(registry("predictors").get("BayesFusion"),
                        {{"prior": {{"class_path": "DampedVelocity"}}, "observation": {{"class_path": "LinearCodec"}}}})
        check_channel(registry("channels").get("RangeLimited"))
        check_channel(registry("channels").get("DistanceLoss"))
        check_controller(registry("controllers").get("WideDMPC"))
        print("contract ok")
    """)
    assert "contract ok" in _run(site, [sys.executable, "-c", script], cwd=tmp_path)


def test_training_recipe_resolves_the_short_class_path(site: Path, tmp_path: Path) -> None:
    recipe = EXAMPLE / "recipes" / "damped_velocity.yaml"
    printed = _run(site, [*_swarmcast(), "fit", "--config", str(recipe), "--print_config"], cwd=tmp_path)
    config = yaml.safe_load(printed)
    predictor = config["model"]["predictor"]
    assert predictor["class_path"].startswith("swarmcast_example_plugins.")
    assert predictor["class_path"].endswith("DampedVelocity")
    assert predictor["init_args"]["tau"] == 2.0


def test_docs_python_snippets_run(site: Path, tmp_path: Path) -> None:
    blocks = re.findall(r"```python\n(.*?)```", DOCS.read_text(), flags=re.S)
    assert len(blocks) >= 5, "docs/plugins.md lost its Python examples"
    # One namespace, in order, like a reader pasting them into a session.
    script = textwrap.dedent("""
        import sys
        namespace = {"__name__": "docs_plugins"}
        for i, code in enumerate(sys.argv[1:]):
            exec(compile(code, f"docs/plugins.md python block {i + 1}", "exec"), namespace)
        print("docs ok")
    """)
    assert "docs ok" in _run(site, [sys.executable, "-c", script, *blocks], cwd=tmp_path)


def _mlflow_tags(runs: Path, cell: str) -> dict[str, str]:
    """Tags of the sweep's latest child run of ``cell`` in ``runs/mlflow.db``."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{runs.resolve() / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("swarmcast-eval")
    assert experiment is not None, f"no MLflow experiment swarmcast-eval in {runs}"
    found = client.search_runs([experiment.experiment_id], filter_string=f"tags.cell = '{cell}'",
                               order_by=["attributes.start_time DESC"], max_results=1)
    assert found, f"no MLflow run tagged cell = {cell!r}"
    return dict(found[0].data.tags)


def test_external_message_predictor_fits_and_runs_in_a_sweep_cell(site: Path, tmp_path: Path) -> None:
    """An external message predictor (LinearCodec) fused with an external prior (DampedVelocity) by
    swarmcast's BayesFusion is trained by ``swarmcast fit`` and flown in a ``swarmcast sweep`` cell over an
    external random channel (DistanceLoss), next to the DMPC reference, once under the dataset's DMPC
    and once under an external controller (WideDMPC, twice the safety radius): the recipes name all
    four by their entry-point names and nothing in swarmcast knows them."""
    work = tmp_path / "work"
    work.mkdir()
    _run(site, [*_swarmcast(), "simulate", "--config", str(REPO / "recipes" / "tiny" / "simulate.yaml"),
                "--out", "datasets/tiny", "--steps", "50"], cwd=work, timeout=600)  # 10 s episodes: enough to fly
    shutil.copytree(EXAMPLE / "recipes", work / "recipes")

    _run(site, [*_swarmcast(), "fit", "--config", "recipes/fusion_linear.yaml"], cwd=work)
    assert (work / "runs" / "checkpoints" / "fusion_linear" / "best.ckpt").is_file()

    _run(site, [*_swarmcast(), "sweep", "--config", "recipes/sweep_distance_loss.yaml"], cwd=work, timeout=600)
    summaries = {}
    for path in sorted((work / "runs" / "eval" / "example" / "cells").glob("*/summary.json")):
        summary = json.loads(path.read_text())
        summaries[summary["tags"]["cell"]] = summary
    assert set(summaries) == {"DMPC", FUSION_CELL, WIDE_ORACLE, WIDE_CELL}, sorted(summaries)
    for cell, summary in summaries.items():
        metrics = summary["metrics"]
        bad = {k: v for k, v in metrics.items() if not math.isfinite(v)}
        assert metrics and not bad, f"{cell}: non-finite metrics {bad}"
        assert metrics["episode/count"] == 1, (cell, metrics["episode/count"])

    tags = {**_mlflow_tags(work / "runs", FUSION_CELL), **summaries[FUSION_CELL]["tags"]}
    assert tags["predictor"] == "BayesFusion", tags
    assert tags["latent_dim"] == "12", tags
    assert "DistanceLoss" in tags["channel"], tags
    assert tags["loss"] == "l2", tags  # trained by the recipe (the KKT loss would say kkt)
    assert _mlflow_tags(work / "runs", "DMPC")["predictor"] == "Oracle"

    # The controller plugin flew: tagged by class and version; on the oracle's exact plans its drones
    # keep wider apart than under the dataset's DMPC (r_min 0.15 m, WideDMPC's 0.30 m), and beside
    # the example predictor and channel it flies another closed loop (another cost).
    pin = f"{DIST}==0.1.0"
    wide = {**_mlflow_tags(work / "runs", WIDE_CELL), **summaries[WIDE_CELL]["tags"]}
    assert wide["controller"] == "WideDMPC" and tags["controller"] == "DMPC", (wide, tags)
    mlflow_wide = _mlflow_tags(work / "runs", WIDE_CELL)
    for name in ("WideDMPC", "DistanceLoss", "DampedVelocity", "LinearCodec"):
        assert mlflow_wide[f"plugin.{name}"] == pin, (name, mlflow_wide)
    assert mlflow_wide["plugin.BayesFusion"].startswith("swarmcast==")
    assert "plugin.WideDMPC" not in _mlflow_tags(work / "runs", FUSION_CELL)
    assert wide["cell_hash"] != tags["cell_hash"]
    assert summaries[WIDE_CELL]["metrics"]["cost/total"] != summaries[FUSION_CELL]["metrics"]["cost/total"]
    closest = {c: summaries[c]["metrics"]["distance/min_distance"] for c in ("DMPC", WIDE_ORACLE)}
    assert closest[WIDE_ORACLE] > max(0.25, 1.5 * closest["DMPC"]), closest
    assert _mlflow_tags(work / "runs", WIDE_ORACLE)["controller"] == "WideDMPC"
    table = _run(site, [*_swarmcast(), "tables", "--sweep", "distance_loss", "--preset", "example"], cwd=work)
    assert f"Controllers: DMPC in DMPC, {FUSION_CELL}; WideDMPC in {WIDE_ORACLE}, {WIDE_CELL}" in table, table
