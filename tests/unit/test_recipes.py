"""The one recipe resolver: ``__base__`` chains and lists, deep merge, class_path changes, cycles."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swarmcast.core.config import ConfigError
from swarmcast.core.recipes import deep_merge, load_recipe, resolve_recipe


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def test_chain_and_list_bases_merge_in_order(tmp_path: Path):
    write(tmp_path / "root.yaml", {"model": {"lr": 1.0, "kkt_beta": 0.0}, "data": {"batch_size": 8}})
    write(tmp_path / "extra.yaml", {"data": {"batch_size": 16, "seed": 3}})
    (tmp_path / "sub").mkdir()
    write(tmp_path / "sub" / "mid.yaml", {"__base__": ["../root.yaml", "../extra.yaml"], "model": {"lr": 2.0}})
    write(tmp_path / "leaf.yaml", {"__base__": "sub/mid.yaml", "__task__": "closed_loop", "model": {"kkt_beta": 0.1}})
    merged, task = resolve_recipe(tmp_path / "leaf.yaml")
    assert merged == {"model": {"lr": 2.0, "kkt_beta": 0.1}, "data": {"batch_size": 16, "seed": 3}}
    assert task == "closed_loop"  # directives never reach the config
    assert "__base__" not in merged and "__task__" not in merged


def test_a_changed_class_path_drops_the_base_init_args():
    base = {"predictor": {"class_path": "EvolveGCN", "init_args": {"hidden": 64, "use_goal": False}}}
    same = deep_merge(base, {"predictor": {"class_path": "EvolveGCN", "init_args": {"hidden": 32}}})
    assert same["predictor"]["init_args"] == {"hidden": 32, "use_goal": False}
    other = deep_merge(base, {"predictor": {"class_path": "VAE", "init_args": {"latent_dim": 6}}})
    assert other["predictor"] == {"class_path": "VAE", "init_args": {"latent_dim": 6}}
    bare = deep_merge(base, {"predictor": {"class_path": "LIA"}})
    assert bare["predictor"] == {"class_path": "LIA"}


def test_a_cycle_names_the_chain(tmp_path: Path):
    write(tmp_path / "a.yaml", {"__base__": "b.yaml", "x": 1})
    write(tmp_path / "b.yaml", {"__base__": ["c.yaml"]})
    write(tmp_path / "c.yaml", {"__base__": "a.yaml"})
    with pytest.raises(ConfigError, match=r"cycle: .*a\.yaml -> .*b\.yaml -> .*c\.yaml -> .*a\.yaml"):
        load_recipe(tmp_path / "a.yaml")


def test_bad_bases_are_named(tmp_path: Path):
    write(tmp_path / "a.yaml", {"__base__": "missing.yaml"})
    with pytest.raises(ConfigError, match=r"missing\.yaml does not exist \(named as __base__ by .*a\.yaml\)"):
        load_recipe(tmp_path / "a.yaml")
    write(tmp_path / "n.yaml", {"__base__": 3})
    with pytest.raises(ConfigError, match="__base__ must be a path"):
        load_recipe(tmp_path / "n.yaml")
    (tmp_path / "broken.yaml").write_text("model: [unclosed\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml"):
        load_recipe(tmp_path / "broken.yaml")


@pytest.mark.slow
def test_fit_print_config_on_a_cycle_fails_fast_with_one_line(tmp_path: Path):
    """The CLI used to spin forever on a __base__ cycle; now it names the chain and exits 2."""
    write(tmp_path / "a.yaml", {"__base__": "b.yaml"})
    write(tmp_path / "b.yaml", {"__base__": "a.yaml"})
    script = Path(sys.executable).with_name("swarmcast")
    done = subprocess.run([str(script), "fit", "--config", str(tmp_path / "a.yaml"), "--print_config"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert "cycle" in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
