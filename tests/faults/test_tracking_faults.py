"""The MLflow store under concurrent processes and killed runs: no lost run, no RUNNING forever,
a resumed fit continuing its own run. Real processes, real signals, a real sqlite store."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from swarmcast.core.files import atomic_write_text

REPO = Path(__file__).resolve().parents[2]
OPEN_RUN = textwrap.dedent("""
    import sys, time
    from swarmcast.core.signals import terminate_as_exception
    from swarmcast.core.tracking import tracked_run
    terminate_as_exception()
    name, seconds = sys.argv[1], float(sys.argv[2])
    with tracked_run("runs", "faults", name, {"name": name}) as run:
        run.log_metrics({"x": 1.0})
        print("open", run.run_id, flush=True)
        time.sleep(seconds)
""")


def client(root: Path):
    import mlflow

    return mlflow.MlflowClient(tracking_uri=f"sqlite:///{root / 'runs' / 'mlflow.db'}")


def runs_by_name(root: Path, experiment: str = "faults") -> dict[str, object]:
    store = client(root)
    exp = store.get_experiment_by_name(experiment)
    return {r.info.run_name: r for r in store.search_runs([exp.experiment_id])}


def start(root: Path, name: str, seconds: float) -> subprocess.Popen:
    # Written once, atomically: rewriting it for every process let an interpreter that was just
    # starting read the file truncated by the next start, run an empty script and exit 0 (a lost run
    # in CI that was never opened).
    script = root / "open_run.py"
    if not script.is_file():
        atomic_write_text(script, OPEN_RUN)
    return subprocess.Popen([sys.executable, str(script), name, str(seconds)], cwd=root, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def wait_open(proc: subprocess.Popen) -> str:
    line = proc.stdout.readline()
    assert line.startswith("open"), (line, proc.stderr.read())
    return line.split()[1]


def test_first_runs_of_concurrent_processes_on_a_fresh_store_all_land(tmp_path):
    """Four processes opening the first runs of a new store at once: MLflow's schema migrations
    used to collide (alembic "0 found", "duplicate column") and every process crashed."""
    procs = [start(tmp_path, f"run{i}", 0) for i in range(4)]
    outputs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0, 0], [err[-500:] for _, err in outputs]
    assert all(out.startswith("open ") for out, _ in outputs), outputs  # each one ran and opened its run
    runs = runs_by_name(tmp_path)
    assert sorted(runs) == ["run0", "run1", "run2", "run3"]
    assert {r.info.status for r in runs.values()} == {"FINISHED"}


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT])
def test_a_run_stopped_by_a_signal_is_marked_killed(tmp_path, stop):
    proc = start(tmp_path, "stopped", 120)
    wait_open(proc)
    proc.send_signal(stop)
    proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert runs_by_name(tmp_path)["stopped"].info.status == "KILLED"


def test_a_sigkilled_run_is_marked_killed_by_the_next_run_and_a_live_one_is_left_alone(tmp_path):
    alive = start(tmp_path, "alive", 120)
    wait_open(alive)
    doomed = start(tmp_path, "doomed", 120)
    wait_open(doomed)
    doomed.kill()
    doomed.wait()
    assert runs_by_name(tmp_path)["doomed"].info.status == "RUNNING"  # it could not say anything
    later = start(tmp_path, "later", 0)
    later.communicate(timeout=120)
    runs = runs_by_name(tmp_path)
    assert runs["doomed"].info.status == "KILLED"
    assert runs["alive"].info.status == "RUNNING"  # its process still exists
    alive.send_signal(signal.SIGTERM)
    alive.communicate(timeout=60)


@pytest.mark.slow
def test_a_fit_stopped_by_ctrl_c_and_resumed_from_its_last_checkpoint_continues_its_own_run(tmp_path_factory):
    """Ctrl-C mid-fit: exit 130 with one line, the run closed (not RUNNING); ``--ckpt_path last.ckpt``
    then continues that same run to FINISHED (it used to open a second run)."""
    from conftest import simulate_short_tiny

    root = simulate_short_tiny(tmp_path_factory.mktemp("resume"))
    recipe = REPO / "recipes/tiny/vae.yaml"
    base = [sys.executable, "-m", "swarmcast.cli.main", "fit", "--config", str(recipe)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([*base, "--trainer.max_epochs", "50"], cwd=root, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    last = root / "runs/checkpoints/tiny/vae/last.ckpt"
    deadline = time.time() + 600
    while not last.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    time.sleep(0.5)  # let the file finish
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert last.is_file(), "no checkpoint was written before the stop"
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "interrupted; rerun the same command to resume" in err
    (stopped,) = runs_by_name(root, "swarmcast-train").values()
    assert stopped.info.status in ("FAILED", "KILLED")
    from swarmcast.predictors.weights import load_checkpoint

    # How far the fit got before the signal depends on the machine: resume to three epochs past both
    # the checkpoint and the last epoch the stopped run logged, so the new epochs are unambiguous.
    logged = [m.value for m in client(root).get_metric_history(stopped.info.run_id, "epoch")]
    until = max(int(load_checkpoint(last)["epoch"]), int(max(logged, default=0))) + 3
    res = subprocess.run([*base, "--ckpt_path", str(last), "--trainer.max_epochs", str(until)], cwd=root,
                         capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    (resumed,) = runs_by_name(root, "swarmcast-train").values()
    assert resumed.info.run_id == stopped.info.run_id
    assert resumed.info.status == "FINISHED"
    epochs = [m.value for m in client(root).get_metric_history(resumed.info.run_id, "epoch")]
    assert max(epochs) == until - 1


@pytest.mark.slow
def test_two_fits_a_sweep_and_tables_started_together_on_a_fresh_store_all_land(tmp_path_factory):
    """The real commands at once on one new ``runs/``: two ``fit``s, a ``sweep`` and a ``tables`` reading
    while the sweep runs. Every process succeeds and every run is in the store, FINISHED."""
    from conftest import simulate_short_tiny

    root = simulate_short_tiny(tmp_path_factory.mktemp("together"))
    assert not (root / "runs" / "mlflow.db").exists()
    sweep = {"sweep": "together", "preset": "mine", "dataset": "datasets/tiny", "scenarios_per_batch": 1,
             "output_dir": "runs/eval/mine", "defaults": {"steps": 10},
             "cells": [{"label": "oracle", "reference": True, "predictor": {"class_path": "Oracle"}},
                       {"label": "cv", "predictor": {"class_path": "ConstantVelocity"}}]}
    (root / "together.yaml").write_text(yaml.safe_dump(sweep))
    cli = [sys.executable, "-m", "swarmcast.cli.main"]
    short = ["--trainer.max_epochs", "1", "--trainer.limit_train_batches", "2", "--trainer.limit_val_batches", "1"]
    commands = {"fit vae": [*cli, "fit", "--config", str(REPO / "recipes/tiny/vae.yaml"), *short],
                "fit eg": [*cli, "fit", "--config", str(REPO / "recipes/tiny/eg.yaml"), *short],
                "sweep": [*cli, "sweep", "--config", "together.yaml"],
                "tables": [*cli, "tables", "--sweep", "together"]}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = {name: subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for name, cmd in commands.items()}
    outputs = {name: p.communicate(timeout=600) for name, p in procs.items()}
    failed = {name: outputs[name][1][-1500:] for name, p in procs.items() if p.returncode != 0}
    assert not failed, failed
    store = client(root)
    runs = [r for e in store.search_experiments() for r in store.search_runs([e.experiment_id])]
    assert {r.info.status for r in runs} == {"FINISHED"}, [(r.info.run_name, r.info.status) for r in runs]
    names = sorted(r.info.run_name for r in runs)
    assert sum(name in ("tiny/vae", "tiny/eg") for name in names) == 2, names
    assert {"together/oracle", "together/cv"} <= set(names), names
    table = subprocess.run([*cli, "tables", "--sweep", "together"], cwd=root, capture_output=True, text=True, env=env)
    assert "| cv | 1 |" in table.stdout, table.stdout + table.stderr
