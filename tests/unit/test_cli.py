"""The command line: light --help, plugin listing."""

import subprocess
import sys


def test_help_does_not_import_lightning_or_mlflow():
    code = ("import sys; from swarmcast.cli.main import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('lightning', 'mlflow', 'torchrl') if m in sys.modules]\n"
            "print('HEAVY', heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "simulate" in out.stdout
    assert "HEAVY []" in out.stdout, out.stdout


def test_plugins_list_shows_every_first_party_plugin(capsys):
    from swarmcast.cli.main import main

    assert main(["plugins", "list"]) == 0
    table = capsys.readouterr().out
    for name in ("DMPC", "Oracle", "ConstantVelocity", "Ideal", "MeasurementNoise"):
        line = next(row for row in table.splitlines() if row.split() and row.split()[0] == name)
        assert "ok" in line.split() and "swarmcast" in line


def test_a_tracker_that_is_not_installed_names_the_install_line(monkeypatch):
    import importlib.util

    import pytest

    from swarmcast.core.config import ConfigError
    from swarmcast.core.tracking import tracker_backend

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    with pytest.raises(ConfigError, match=r"pip install 'swarmcast\[wandb\]'"):
        tracker_backend("wandb")
    with pytest.raises(ConfigError, match="choose one of mlflow, wandb"):
        tracker_backend("tensorboard")


def test_an_error_raised_while_a_ctrl_c_unwinds_ends_as_the_stop_in_one_line(monkeypatch, capsys):
    """A cleanup failing during Ctrl-C / SIGTERM (a store still locked) ends the command as that stop
    (one line, 130 / 143); an error of its own still propagates."""
    import importlib

    import pytest

    from swarmcast.core.signals import Terminated

    cli = importlib.import_module("swarmcast.cli.main")  # the package's `main` names the function

    def failing_cleanup(stop: BaseException):
        def run(argv):
            try:
                raise stop
            except BaseException:
                raise RuntimeError("database is locked")  # noqa: B904 -- its __context__ is the stop
        return run

    for stop, code, why in [(KeyboardInterrupt(), 130, "interrupted"),
                            (Terminated("terminated by SIGTERM"), 143, "terminated by SIGTERM")]:
        monkeypatch.setattr(cli, "_main", failing_cleanup(stop))
        assert cli.main(["sweep"]) == code
        assert capsys.readouterr().err.splitlines() == [f"swarmcast sweep: {why}; rerun the same command to resume"]
    monkeypatch.setattr(cli, "_main", lambda argv: (_ for _ in ()).throw(RuntimeError("a failure")))
    with pytest.raises(RuntimeError, match="a failure"):
        cli.main(["sweep"])


def test_the_cli_gives_torch_huge_pages_unless_told_otherwise():
    """``swarmcast`` sets ``THP_MEM_ALLOC_ENABLE=1`` before torch's first allocation (a child process
    sees it) and keeps a value the user set."""
    import os

    code = ("import os, sys; from swarmcast.cli.main import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "sys.stderr.write('THP=' + os.environ.get('THP_MEM_ALLOC_ENABLE', '<unset>'))")
    env = {k: v for k, v in os.environ.items() if k != "THP_MEM_ALLOC_ENABLE"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.stderr.strip().endswith("THP=1"), out.stderr[-2000:]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**env, "THP_MEM_ALLOC_ENABLE": "0"}, timeout=120)
    assert out.stderr.strip().endswith("THP=0"), out.stderr[-2000:]
