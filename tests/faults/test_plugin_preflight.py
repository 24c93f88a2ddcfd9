"""Plugin problems fail before any work (issue 22, items 9, 11, 12): broken plugins make ``plugins list`` exit
1 on both entry paths; a message predictor without ``decode`` stops ``swarmcast fit`` in one line, exit 2,
with no tracked run; a channel drawing from the global torch RNG stops a sweep before it flies; and the
preflight's checks are cached per plugin class.

The plugins are a throwaway distribution (a ``dist-info`` folder and its modules) on ``PYTHONPATH`` of
real ``swarmcast`` subprocesses; the preflight cache goes to a temporary ``SWARMCAST_CACHE_DIR``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from conftest import scenario_dataset

REPO = Path(__file__).resolve().parents[2]

NO_DECODE = '''
from swarmcast.core import keys
from swarmcast.core.contracts import MessagePredictor


class NoDecode(MessagePredictor):
    """A codec whose author forgot the receiver side."""

    latent_dim = 4
    in_keys = [keys.SENDER_PLAN, keys.MSG_ORIGIN]

    def encode(self, tensordict):
        return tensordict
'''
GLOBAL_RNG = '''
import torch

from swarmcast.core import keys
from swarmcast.sim.comm import MessageChannel


class GlobalCoin(MessageChannel):
    """Drops half the messages, drawing from the global torch RNG (the contract says: never)."""

    def delivered(self, td, step_index):
        S, N = td[keys.AGENT_MASK].shape
        return torch.rand(S, N, N) < 0.5
'''


def make_site(root: Path, entry_points: dict[str, dict[str, str]], modules: dict[str, str]) -> Path:
    """``root/site``: a ``probe-plugins 0.1`` dist-info declaring ``entry_points``, and its modules."""
    site = root / "site"
    info = site / "probe_plugins-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: probe-plugins\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("\n".join(
        f"[{group}]\n" + "".join(f"{name} = {value}\n" for name, value in eps.items())
        for group, eps in entry_points.items()))
    for module, source in modules.items():
        (site / f"{module}.py").write_text(textwrap.dedent(source))
    return site


def run(site: Path, cwd: Path, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]), OMP_NUM_THREADS="1",
               MPLBACKEND="Agg", SWARMCAST_CACHE_DIR=str(cwd / "cache"))
    env.pop("SWARMCAST_TRACEBACK", None)
    return subprocess.run(list(args), cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def swarmcast() -> list[str]:
    script = Path(sys.executable).with_name("swarmcast")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "swarmcast.cli.main"]


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{err}"
    return lines[0]


def test_plugins_list_exits_1_on_both_entry_paths_with_a_broken_plugin(tmp_path: Path):
    site = make_site(tmp_path, {"swarmcast.predictors": {"Missing": "probe_missing:Missing", "NoDecode":
                                                         "probe_nodecode:NoDecode"}},
                     {"probe_missing": "import a_module_nobody_installed\n", "probe_nodecode": NO_DECODE})
    for command in ([*swarmcast(), "plugins", "list"], [sys.executable, "-m", "swarmcast.cli.plugins"]):
        done = run(site, tmp_path, *command)
        assert done.returncode == 1, f"{command}: {done.returncode}\n{done.stdout}\n{done.stderr}"
        rows = {line.split()[0]: line for line in done.stdout.splitlines()[2:]}
        assert rows["Missing"].split()[4] == "error" and "a_module_nobody_installed" in rows["Missing"]
        assert rows["NoDecode"].split()[4] == "error" and "does not implement decode()" in rows["NoDecode"]
        assert rows["Oracle"].split()[4] == "ok"
    help_text = run(site, tmp_path, *swarmcast(), "plugins", "list", "--help").stdout
    assert "Exit status 1 if any listed plugin is broken" in " ".join(help_text.split())


def fit_recipe(tmp_path: Path, class_path: str) -> Path:
    recipe = tmp_path / "nodecode.yaml"
    recipe.write_text(yaml.safe_dump({
        "__base__": str(REPO / "recipes" / "tiny" / "train_base.yaml"),
        "data": {"dataset": str(tmp_path / "datasets" / "none")},
        "trainer": {"default_root_dir": str(tmp_path / "runs" / "lightning")},
        "model": {"predictor": {"class_path": class_path}}}))
    return recipe


@pytest.mark.parametrize("class_path", ["NoDecode", "probe_nodecode.NoDecode"], ids=["registered", "dotted"])
def test_fit_of_a_message_predictor_without_decode_is_one_line_and_no_run(tmp_path: Path, class_path: str):
    site = make_site(tmp_path, {"swarmcast.predictors": {"NoDecode": "probe_nodecode:NoDecode"}},
                     {"probe_nodecode": NO_DECODE})
    start = time.monotonic()
    done = run(site, tmp_path, *swarmcast(), "fit", "--config", str(fit_recipe(tmp_path, class_path)))
    took = time.monotonic() - start
    line = one_line(done.stderr)
    assert done.returncode == 2, done.stderr
    assert "NoDecode" in line and "does not implement decode()" in line and "def decode(self, tensordict)" in line
    assert took < 120, f"the refusal took {took:.0f} s"  # the data are never set up (a loaded box: generous)
    assert not (tmp_path / "runs" / "mlflow.db").exists(), "a run was opened for a refused plugin"
    assert not list(tmp_path.rglob("mlflow.db"))


def test_a_sweep_over_a_channel_drawing_from_the_global_rng_is_refused_before_flying(tmp_path: Path):
    site = make_site(tmp_path, {"swarmcast.channels": {"GlobalCoin": "probe_coin:GlobalCoin"}},
                     {"probe_coin": GLOBAL_RNG})
    folder = scenario_dataset(tmp_path)
    recipe = tmp_path / "coin.yaml"
    recipe.write_text(yaml.safe_dump({
        "sweep": "coin", "dataset": str(folder), "output_dir": str(tmp_path / "eval"), "defaults": {"steps": 3},
        "cells": [{"label": "oracle over a coin", "predictor": {"class_path": "Oracle"},
                   "channels": [{"class_path": "GlobalCoin"}]}]}))
    done = run(site, tmp_path, *swarmcast(), "sweep", "--config", str(recipe), "--runs", str(tmp_path / "runs"))
    line = one_line(done.stderr)
    assert done.returncode == 2, done.stderr
    assert "GlobalCoin" in line and "global" in line and "channel_generator" in line
    assert not (tmp_path / "runs" / "mlflow.db").exists() and not (tmp_path / "eval").exists()


def test_the_checks_run_once_per_plugin_and_a_corrupt_cache_is_rewritten(tmp_path: Path):
    from swarmcast.core.preflight import cache_key, preflight

    calls = tmp_path / "calls.txt"

    def counted(cls: type, init_args: dict) -> None:
        with open(calls, "a") as handle:
            handle.write(f"{cls.__name__} {init_args}\n")

    recipe = {"channel": {"class_path": "swarmcast.sim.comm.MessageChannel", "init_args": {"comm_range": 5.0}}}
    cache = tmp_path / "cache" / "preflight.json"
    for _ in range(2):
        preflight(recipe, where="r.yaml", built_checks={"channels": counted}, cache=cache)
    assert calls.read_text().splitlines() == ["MessageChannel {'comm_range': 5.0}"]
    from swarmcast.sim.comm import MessageChannel

    passed = json.loads(cache.read_text())["passed"]
    assert cache_key(MessageChannel) in passed and cache_key(MessageChannel, {"comm_range": 5.0}) in passed
    preflight({"channel": {**recipe["channel"], "init_args": {"comm_range": 3.0}}}, built_checks={"channels": counted},
              cache=cache)  # other arguments: built and checked again
    assert len(calls.read_text().splitlines()) == 2
    cache.write_text('{"format": 1, "passed": {"trunc')  # a torn or hand-edited file
    preflight(recipe, built_checks={"channels": counted}, cache=cache)
    assert len(calls.read_text().splitlines()) == 3
    assert cache_key(MessageChannel, {"comm_range": 5.0}) in json.loads(cache.read_text())["passed"]
    assert [p.name for p in cache.parent.iterdir()] == ["preflight.json"]  # written atomically: no temporary left


def test_a_failure_is_not_cached_and_names_the_field(tmp_path: Path):
    from swarmcast.core.preflight import preflight
    from swarmcast.core.registry import PluginError

    def refuses(cls: type, init_args: dict) -> None:
        raise AssertionError("draws from the global RNG; use swarmcast.sim.comm.channel_generator")

    cache = tmp_path / "preflight.json"
    recipe = {"cells": [{"channels": [{"class_path": "swarmcast.sim.comm.MessageChannel"}]}]}
    for _ in range(2):
        with pytest.raises(PluginError, match=r"s\.yaml: cells\[0\]\.channels\[0\]: channel plugin MessageChannel "
                                              r"\(.*\) breaks its contract: draws from the global RNG"):
            preflight(recipe, where="s.yaml", built_checks={"channels": refuses}, cache=cache)
    assert all("|" not in key or key.count("|") == 2 for key in json.loads(cache.read_text())["passed"])
