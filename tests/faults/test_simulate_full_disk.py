"""A full disk during ``simulate`` is one line naming the dataset folder and the full disk, exit 2, the
finished shards kept and the dataset resumable (it was a bare "Bus error", 135: the shard's memory map
written on a full tmpfs); the temporary shard folders of a dead run are removed by the next run, and
nothing else is. A real small tmpfs where a mount namespace is allowed, else an injected ENOSPC."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

RECIPE = ("simulation: {steps: 20, splits: {train: 4}, shard_size: 1}\ntracking: {enabled: false}\n"
          "scenario: {n_agents_range: [6, 6]}\n")
SIMULATE = f"{sys.executable} -m swarmcast.cli simulate --config sim.yaml --out out/ds --no-progress"
INJECT = textwrap.dedent("""
    import errno, os, sys
    real, calls = os.posix_fallocate, []
    def full(fd, offset, length):  # the disk fills after the first shard
        calls.append(length)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, offset, length)
    os.posix_fallocate = full
    from swarmcast.cli.main import main
    sys.exit(main(sys.argv[1:]))
""")


def _tmpfs_works(folder: Path) -> bool:
    if not shutil.which("unshare"):
        return False
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=1m tmpfs {folder}"],
                           capture_output=True, timeout=60)
    return probe.returncode == 0


def test_a_full_disk_during_simulate_is_one_line_and_the_dataset_resumes(tmp_path: Path):
    (tmp_path / "sim.yaml").write_text(RECIPE)
    (tmp_path / "out").mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if _tmpfs_works(tmp_path / "out"):  # fill a 400 KiB tmpfs, then give it room and resume in the same mount
        script = (f"mount -t tmpfs -o size=400k tmpfs out && {{ {SIMULATE} 2>err.txt; echo rc=$? >rc.txt; "
                  "cp out/ds/manifest.json manifest.txt; ls -a out/ds/shards/train >left.txt; "
                  f"mount -o remount,size=16m out && {SIMULATE}; }}")
        done = subprocess.run(["unshare", "-rm", "sh", "-c", script], cwd=tmp_path, capture_output=True, text=True,
                              timeout=600, env=env)
    else:
        (tmp_path / "inject.py").write_text(INJECT)
        args = SIMULATE.split()[3:]
        first = subprocess.run([sys.executable, "inject.py", *args], cwd=tmp_path, capture_output=True, text=True,
                               timeout=600, env=env)
        (tmp_path / "err.txt").write_text(first.stderr)
        (tmp_path / "rc.txt").write_text(f"rc={first.returncode}\n")
        shutil.copy(tmp_path / "out/ds/manifest.json", tmp_path / "manifest.txt")
        (tmp_path / "left.txt").write_text("\n".join(os.listdir(tmp_path / "out/ds/shards/train")))
        done = subprocess.run(SIMULATE.split(), cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
    err = (tmp_path / "err.txt").read_text()
    lines = [line for line in err.splitlines() if line.strip()]
    assert (tmp_path / "rc.txt").read_text().strip() == "rc=2", err[-3000:]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("swarmcast simulate: dataset out/ds: the disk is full"), lines[0]
    assert "rerun the same command" in lines[0]
    assert json.loads((tmp_path / "manifest.txt").read_text())["status"] == "in_progress"
    left = (tmp_path / "left.txt").read_text().split()
    assert "00000" in left and not [name for name in left if name.startswith(".tmp-")], left  # no half shard
    assert done.returncode == 0, done.stderr[-3000:]  # with room again, the same command finishes it


def test_the_next_run_removes_a_dead_runs_temporary_shard_folders_and_nothing_else(tmp_path: Path):
    from swarmcast.data.shards import clean_leftovers

    train = tmp_path / "shards" / "train"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    leftover, live = train / f".tmp-00001-{dead_pid}", train / f".tmp-00002-{os.getppid()}"
    mine = [train / ".tmp-notes", train / "00000", train / ".tmp-00003-12x"]
    for folder in (leftover, live, *mine):
        folder.mkdir(parents=True)
        (folder / "data.memmap").write_bytes(b"x")
    (train / ".tmp-00004-1.txt").write_text("a user's file")
    assert clean_leftovers(tmp_path) == [leftover]
    assert not leftover.exists() and live.exists() and all(p.exists() for p in mine)
    assert (train / ".tmp-00004-1.txt").read_text() == "a user's file"
