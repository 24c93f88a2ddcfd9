"""The shared sqlite store under stops and locks, sweeps stopped by Ctrl-C, checkpoints on a full disk.
Real processes, real signals, a real store and (where a mount namespace is allowed) a real full tmpfs."""

import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from swarmcast.core.files import atomic_write_text

WRITER = textwrap.dedent("""
    import sys, time
    from swarmcast.core.signals import Terminated, terminate_as_exception
    from swarmcast.core.store import process_tags
    from swarmcast.core.tracking import StoreMLFlowLogger, default_tracking_uri, prepare_logger_store, tracked_run
    terminate_as_exception()
    name, seconds, mode = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    try:
        with tracked_run("runs", "stress", name, {"name": name}) as run:
            args = {"experiment_name": "stress", "tracking_uri": default_tracking_uri("runs"),
                    "run_name": name + "/logger", "tags": process_tags()}  # as fit and sweep cells tag theirs
            prepare_logger_store(args)
            logger = StoreMLFlowLogger(**args)
            logger.log_hyperparams({"name": name})
            try:  # "open" is said inside: a stop that lands just after it still finalises the logger
                print("open", run.run_id, flush=True)
                end, step = time.time() + seconds, 0
                while time.time() < end:
                    if mode == "idle":
                        time.sleep(0.05)
                        continue
                    run.log_metrics({"x": float(step)}, step)
                    run.set_tags({"step": step})
                    logger.log_metrics({"y": float(step)}, step)
                    step += 1
            except BaseException:
                logger.finalize("failed")  # what Lightning does for a stop or an error
                raise
            logger.finalize("success")
    except KeyboardInterrupt:  # the command's one line (swarmcast.cli.main)
        print(f"{name}: interrupted", file=sys.stderr)
        sys.exit(130)
    except Terminated as stop:
        print(f"{name}: {stop}", file=sys.stderr)
        sys.exit(143)
""")


def _writer(root: Path, name: str, seconds: float, mode: str = "write", **env: str) -> subprocess.Popen:
    script = root / "writer.py"
    if not script.is_file():
        atomic_write_text(script, WRITER)
    return subprocess.Popen([sys.executable, str(script), name, str(seconds), mode], cwd=root, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1",
                                 "MLFLOW_LOGGING_LEVEL": "WARNING", **env})


def _wait_open(proc: subprocess.Popen) -> None:
    line = proc.stdout.readline()
    assert line.startswith("open"), (line, proc.stderr.read())


def _runs(root: Path, experiment: str) -> dict[str, str]:
    import mlflow

    from swarmcast.core.store import store_lock

    uri = f"sqlite:///{root / 'runs' / 'mlflow.db'}"
    with store_lock(uri):  # opening a store still being created would migrate it beside its creator
        store = mlflow.MlflowClient(tracking_uri=uri)
        exp = store.get_experiment_by_name(experiment)
    return {r.info.run_name: r.info.status for r in store.search_runs([exp.experiment_id], max_results=1000)}


@pytest.mark.slow
def test_three_processes_writing_one_store_while_one_is_stopped_all_end_terminal_without_a_traceback(tmp_path):
    """Repeated: three processes write runs, tags and metrics into one store as fast as they can;
    one is stopped mid-write (SIGINT, then SIGTERM, then SIGINT). Every run ends FINISHED or KILLED
    (none RUNNING, none FAILED), the stopped one says one line with 130 / 143, no stderr holds a
    traceback or a "database is locked"."""
    expected: dict[str, str] = {}
    for round_, stop in enumerate([signal.SIGINT, signal.SIGTERM, signal.SIGINT]):
        names = [f"r{round_}-w{i}" for i in range(3)]
        procs = [_writer(tmp_path, name, 60 if i == 0 else 8) for i, name in enumerate(names)]
        for proc in procs:
            _wait_open(proc)
        time.sleep(0.5 + 0.5 * round_)
        procs[0].send_signal(stop)
        outputs = [p.communicate(timeout=300) for p in procs]
        code = 130 if stop == signal.SIGINT else 143
        assert [p.returncode for p in procs] == [code, 0, 0], [err[-6000:] for _, err in outputs]
        for _, err in outputs:
            assert "Traceback" not in err and "locked" not in err, err[-3000:]
        assert len(outputs[0][1].strip().splitlines()) == 1, outputs[0][1]
        expected |= {names[0]: "KILLED", f"{names[0]}/logger": "KILLED"}
        expected |= {n: "FINISHED" for n in names[1:]} | {f"{n}/logger": "FINISHED" for n in names[1:]}
        assert _runs(tmp_path, "stress") == expected


CLOSED_CURSOR = textwrap.dedent("""
    import sqlite3, sys, sqlalchemy
    from swarmcast.core.store import configure_sqlite
    if sys.argv[1] == "configured":
        configure_sqlite()
    engine = sqlalchemy.create_engine("sqlite:///store.db")
    with engine.connect() as connection:
        cursor = connection.connection.dbapi_connection.cursor()
        connection.connection.dbapi_connection.close()  # what a stop does under a cursor
        connection._safe_close_cursor(cursor)  # SQLAlchemy logs "Error closing cursor" with a traceback
        class Other:  # an unrelated cursor failure: still reported
            def close(self):
                raise sqlite3.ProgrammingError("something else")
        connection._safe_close_cursor(Other())
""")


@pytest.mark.parametrize("mode", ["plain", "configured"])
def test_a_connection_a_stop_closed_leaves_no_pool_traceback_other_cursor_errors_still_do(tmp_path, mode):
    """The store-stop flake: a writer stopped mid-query printed SQLAlchemy's "Error closing cursor"
    traceback (``Cannot operate on a closed database``), and returning that connection to the pool
    another one. The store silences exactly those; without it (``plain``) they show, so the check can
    fail."""
    atomic_write_text(tmp_path / "cursor.py", CLOSED_CURSOR)
    done = subprocess.run([sys.executable, "cursor.py", mode], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "something else" in done.stderr, done.stderr[-3000:]
    assert ("closed database" in done.stderr) == (mode == "plain"), done.stderr[-3000:]


@pytest.mark.parametrize("hold", ["briefly", pytest.param("throughout", marks=pytest.mark.slow)])
def test_ctrl_c_while_another_process_holds_the_store_locked_is_one_line_and_exit_130(tmp_path, hold):
    """Item 13: Lightning's ``logger.finalize("failed")`` met ``database is locked`` and a Ctrl-C
    became a traceback with exit 1. A lock held a few seconds is waited for (the runs end KILLED);
    a lock held past every retry leaves the runs for the next process, which marks them KILLED."""
    proc = _writer(tmp_path, "stopped", 300, "idle", SWARMCAST_STORE_RETRY_S="1")
    _wait_open(proc)
    holder = sqlite3.connect(tmp_path / "runs" / "mlflow.db", timeout=60, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # another process writing, as long as it likes
    try:
        proc.send_signal(signal.SIGINT)
        if hold == "briefly":
            time.sleep(4)
            holder.execute("COMMIT")
        _, err = proc.communicate(timeout=300)
    finally:
        if holder.in_transaction:
            holder.execute("COMMIT")
        holder.close()
    assert proc.returncode == 130, err[-3000:]
    assert err.strip().splitlines() == ["stopped: interrupted"], err[-3000:]
    if hold == "throughout":  # the store refused every write: the next run opened reaps them
        later = _writer(tmp_path, "later", 0)
        later.communicate(timeout=300)
        assert later.returncode == 0
    runs = _runs(tmp_path, "stress")
    assert runs["stopped"] == runs["stopped/logger"] == "KILLED", runs


@pytest.mark.slow
def test_ctrl_c_of_a_sweep_says_one_line_exits_130_and_marks_its_runs_killed(tmp_path):
    """It exited 1 with no message and left its runs FAILED (Lightning's own Ctrl-C handling)."""
    from conftest import scenario_dataset

    scenario_dataset(tmp_path, test_seeds=tuple(range(100000, 100016)))
    sweep = {"sweep": "stopped", "preset": "mine", "dataset": "datasets/scenarios", "scenarios_per_batch": 1,
             "output_dir": "runs/eval/mine", "defaults": {"steps": 400},
             "cells": [{"label": "cv", "predictor": {"class_path": "ConstantVelocity"}}]}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(sweep))
    proc = subprocess.Popen([sys.executable, "-m", "swarmcast.cli.main", "sweep", "--config", "sweep.yaml"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:  # until the cell's own run is open
        if (tmp_path / "runs" / "mlflow.db").is_file():
            try:
                if _runs(tmp_path, "swarmcast-eval").get("stopped/cv") == "RUNNING":
                    break
            except Exception:  # the store is still being created
                pass
        time.sleep(0.5)
    time.sleep(1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err and "swarmcast sweep: interrupted; rerun the same command to resume" in err, err
    runs = _runs(tmp_path, "swarmcast-eval")
    assert runs == {"mine/stopped": "KILLED", "stopped/cv": "KILLED"}, runs


FULL_DISK = textwrap.dedent("""
    import errno, sys, torch
    from pathlib import Path
    import swarmcast.core.files as files
    from swarmcast.train.checkpoint_io import AtomicCheckpointIO
    folder, inject = Path(sys.argv[1]), sys.argv[2] == "inject"
    io = AtomicCheckpointIO()
    target = folder / "best.ckpt"
    io.save_checkpoint({"w": torch.arange(256 * 1024, dtype=torch.float32)}, target)  # 1 MiB, the good one
    if inject:  # no tmpfs here: the disk fills after 512 KiB of the new file
        real_open = open

        class Full:
            def __init__(self, handle):
                self.handle, self.left = handle, 512 * 1024
            def write(self, data):
                if len(data) > self.left:
                    self.handle.write(bytes(data)[:self.left])
                    raise OSError(errno.ENOSPC, "No space left on device")
                self.left -= len(data)
                return self.handle.write(data)
            def __getattr__(self, name):
                return getattr(self.handle, name)
            def __enter__(self):
                return self
            def __exit__(self, *exc):
                self.handle.close()

        def full_open(path, mode="r", *args, **kwargs):
            handle = real_open(path, mode, *args, **kwargs)
            return Full(handle) if "w" in mode else handle

        files.open = full_open
    try:
        io.save_checkpoint({"w": torch.ones(3 * 256 * 1024)}, target)  # 3 MiB on a 2 MiB file system
        print("saved")
    except OSError as err:
        print("refused", err.errno)
    print(",".join(sorted(p.name for p in folder.iterdir())))
    try:
        same = torch.equal(torch.load(target, weights_only=True)["w"], torch.arange(256 * 1024, dtype=torch.float32))
    except Exception as err:
        same = False
    print("intact" if same else "damaged")
""")


def _full_disk_command(folder: Path, script: Path) -> tuple[list[str], bool]:
    """Run ``script`` on a real 2 MiB tmpfs at ``folder`` (a private mount namespace), else injected."""
    if shutil.which("unshare"):
        probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=2m tmpfs {folder}"],
                               capture_output=True, timeout=60)
        if probe.returncode == 0:
            return ["unshare", "-rm", "sh", "-c",
                    f"mount -t tmpfs -o size=2m tmpfs {folder} && exec {sys.executable} {script} {folder} tmpfs"], False
    return [sys.executable, str(script), str(folder), "inject"], True


def test_a_checkpoint_rewrite_on_a_full_disk_leaves_the_old_best_ckpt_whole(tmp_path):
    """Item 14's data loss: with $TMPDIR on another file system, Lightning wrote the new checkpoint
    there and ``shutil.move`` copied it over the old one; on a full disk that truncated best.ckpt."""
    folder, elsewhere = tmp_path / "checkpoints", tmp_path / "tmpdir"
    folder.mkdir()
    elsewhere.mkdir()
    script = tmp_path / "full_disk.py"
    script.write_text(FULL_DISK)
    command, injected = _full_disk_command(folder, script)
    res = subprocess.run(command, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "TMPDIR": str(elsewhere), "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    # refused with ENOSPC, no temporary left behind, the old checkpoint loads with its own weights
    assert res.stdout.split() == ["refused", "28", "best.ckpt", "intact"], (injected, res.stdout, res.stderr[-2000:])


def test_fit_trainers_write_checkpoints_through_the_atomic_io():
    import lightning as L
    from lightning.pytorch.plugins.io import TorchCheckpointIO

    from swarmcast.train.checkpoint_io import AtomicCheckpointIO, use_atomic_checkpoints

    trainer = use_atomic_checkpoints(L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False))
    assert isinstance(trainer.strategy.checkpoint_io, AtomicCheckpointIO)
    own = type("Own", (TorchCheckpointIO,), {})()
    kept = use_atomic_checkpoints(L.Trainer(accelerator="cpu", logger=False, plugins=[own]))
    assert kept.strategy.checkpoint_io is own  # a recipe's own checkpoint plugin is left alone


def test_a_locked_write_while_a_stop_unwinds_gives_up_after_the_stop_budget_not_the_full_one(monkeypatch):
    """A Ctrl-C while another process holds the store must not wait the full retry budget (minutes):
    the runs are left for the next process to reap."""
    from swarmcast.core import store

    monkeypatch.setenv(store.RETRY_ENV, "180")
    monkeypatch.setattr(store, "STOP_RETRY_S", 0.5)
    started = time.monotonic()
    calls: list[float] = []

    def always_locked() -> None:
        calls.append(time.monotonic() - started)
        if calls[-1] > 20:  # the full budget would run on: fail the test instead of waiting 180 s
            raise RuntimeError("still retrying after 20 s")
        raise sqlite3.OperationalError("database is locked")

    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt:
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            store.retry_locked(always_locked)
    assert len(calls) > 1 and calls[-1] < 5, calls
    calls.clear()
    started = time.monotonic()
    with pytest.raises(sqlite3.OperationalError, match="locked"):  # no stop: the budget asked for
        store.retry_locked(always_locked, budget_s=1.5)
    assert calls[-1] >= 0.5, calls
