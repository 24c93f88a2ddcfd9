"""Plugin registry: discovery from real (fake) distributions on disk, broken plugins, the table."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import textwrap
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarmcast.cli.plugins import COLUMNS, format_plugin_table, list_plugins
from swarmcast.core import registry as registry_module
from swarmcast.core.registry import (
    KINDS,
    PluginError,
    PluginLoadWarning,
    PluginRecord,
    Registry,
    clear_cache,
    plugin_versions,
    registry,
    resolve_class_path,
)

TEST_GROUP = "swarmcast_test.predictors"  # a group nothing installed declares


def make_dist(
    root: Path,
    dist: str,
    version: str,
    entry_points: dict[str, dict[str, str]],
    modules: dict[str, str],
) -> None:
    """Write ``<dist>-<version>.dist-info`` (METADATA, entry_points.txt) and module files into ``root``."""
    info = root / f"{dist}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    sections = [
        f"[{group}]\n" + "".join(f"{name} = {value}\n" for name, value in eps.items())
        for group, eps in entry_points.items()
    ]
    (info / "entry_points.txt").write_text("\n".join(sections))
    for module, source in modules.items():
        (root / f"{module}.py").write_text(textwrap.dedent(source))


@pytest.fixture
def site(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A fresh directory on sys.path for fake distributions; forgets their modules afterwards."""
    monkeypatch.syspath_prepend(str(tmp_path))
    clear_cache()
    before = set(sys.modules)
    yield tmp_path
    for name in set(sys.modules) - before:
        if getattr(sys.modules[name], "__file__", "") and str(tmp_path) in sys.modules[name].__file__:
            del sys.modules[name]
    clear_cache()


GOOD = "class GoodPredictor:\n    pass\n"
BROKEN = "raise ImportError('needs a missing extra: frobnicate')\n"


def test_good_third_party_plugin_is_found_and_loads(site: Path) -> None:
    make_dist(
        site,
        "thirdparty",
        "1.2.3",
        {TEST_GROUP: {"GoodPredictor": "tp_good:GoodPredictor"}},
        {"tp_good": GOOD},
    )
    reg = Registry("predictors", group=TEST_GROUP)

    assert reg.names() == ["GoodPredictor"]
    (record,) = reg.records()
    assert (record.distribution, record.version, record.value) == (
        "thirdparty",
        "1.2.3",
        "tp_good:GoodPredictor",
    )
    assert record.status == "not loaded"  # discovery reads metadata only
    assert "tp_good" not in sys.modules

    cls = reg.get("GoodPredictor")
    assert cls.__name__ == "GoodPredictor" and cls.__module__ == "tp_good"
    assert record.status == "ok" and record.cls is cls


def test_discovery_is_lazy(site: Path) -> None:
    reg = Registry("predictors", group=TEST_GROUP)
    # Installed after the registry is built but before first use: still seen.
    make_dist(
        site, "late", "0.1", {TEST_GROUP: {"GoodPredictor": "late_mod:GoodPredictor"}}, {"late_mod": GOOD}
    )
    clear_cache()
    assert reg.names() == ["GoodPredictor"]


def test_broken_plugin_is_reported_and_others_still_load(site: Path) -> None:
    make_dist(
        site, "gooddist", "1.0", {TEST_GROUP: {"GoodPredictor": "gd_mod:GoodPredictor"}}, {"gd_mod": GOOD}
    )
    make_dist(site, "brokendist", "2.0", {TEST_GROUP: {"Broken": "bd_mod:Broken"}}, {"bd_mod": BROKEN})
    reg = Registry("predictors", group=TEST_GROUP)

    with pytest.warns(PluginLoadWarning, match="Broken = bd_mod:Broken") as caught:
        records = {r.name: r for r in reg.load_all()}
    assert len([w for w in caught if issubclass(w.category, PluginLoadWarning)]) == 1
    assert records["GoodPredictor"].status == "ok"
    assert records["Broken"].status == "error"
    assert records["Broken"].error == "ImportError: needs a missing extra: frobnicate"
    assert reg.get("GoodPredictor").__name__ == "GoodPredictor"

    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginLoadWarning)  # warned once already: must not warn again
        with pytest.raises(PluginError) as info:
            reg.get("Broken")
    message = str(info.value)
    assert "Broken = bd_mod:Broken" in message
    assert "brokendist 2.0" in message
    assert "needs a missing extra: frobnicate" in message
    assert isinstance(info.value.__cause__, ImportError)
    assert not message.startswith(("'", '"'))  # not a KeyError-style quoted repr
    assert isinstance(info.value, LookupError) and not isinstance(info.value, KeyError)


def test_get_of_broken_plugin_warns_and_raises(site: Path) -> None:
    make_dist(site, "brokendist", "2.0", {TEST_GROUP: {"Broken": "bd_mod2:Broken"}}, {"bd_mod2": BROKEN})
    reg = Registry("predictors", group=TEST_GROUP)
    assert reg.records()[0].status == "not loaded"  # listing does not fail
    with pytest.warns(PluginLoadWarning), pytest.raises(PluginError, match="bd_mod2:Broken"):
        reg.get("Broken")


def test_entry_point_name_must_equal_class_name(site: Path) -> None:
    make_dist(
        site,
        "misnamed",
        "1.0",
        {TEST_GROUP: {"Alias": "mn_mod:RealName"}},
        {"mn_mod": "class RealName:\n    pass\n"},
    )
    reg = Registry("predictors", group=TEST_GROUP)
    with pytest.warns(PluginLoadWarning), pytest.raises(PluginError) as info:
        reg.get("Alias")
    assert "'Alias' does not match the class name 'RealName'" in str(info.value)
    assert reg.records()[0].status == "error"


def test_non_class_entry_point_is_an_error(site: Path) -> None:
    make_dist(
        site, "funcdist", "1.0", {TEST_GROUP: {"make": "fn_mod:make"}}, {"fn_mod": "def make():\n    pass\n"}
    )
    reg = Registry("predictors", group=TEST_GROUP)
    with pytest.warns(PluginLoadWarning), pytest.raises(PluginError, match="not a class"):
        reg.get("make")


def test_base_class_check(site: Path) -> None:
    make_dist(
        site,
        "based",
        "1.0",
        {TEST_GROUP: {"Child": "bc_plugins:Child", "Stranger": "bc_plugins:Stranger"}},
        {
            "bc_base": "class Base:\n    pass\n",
            "bc_plugins": "from bc_base import Base\n"
            "class Child(Base):\n    pass\n"
            "class Stranger:\n    pass\n",
        },
    )
    import bc_base  # type: ignore[import-not-found]

    reg = Registry("predictors", base=bc_base.Base, group=TEST_GROUP)
    assert reg.get("Child").__name__ == "Child"
    with (
        pytest.warns(PluginLoadWarning),
        pytest.raises(PluginError, match=r"not a subclass of .*bc_base\.Base"),
    ):
        reg.get("Stranger")


def test_duplicate_name_from_two_distributions(site: Path) -> None:
    make_dist(site, "alpha", "1.0", {TEST_GROUP: {"GoodPredictor": "dup_a:GoodPredictor"}}, {"dup_a": GOOD})
    make_dist(site, "beta", "2.0", {TEST_GROUP: {"GoodPredictor": "dup_b:GoodPredictor"}}, {"dup_b": GOOD})
    reg = Registry("predictors", group=TEST_GROUP)

    records = reg.records()
    assert [(r.distribution, r.status) for r in records] == [("alpha", "error"), ("beta", "error")]
    assert all("alpha 1.0" in (r.error or "") and "beta 2.0" in (r.error or "") for r in records)
    with pytest.warns(PluginLoadWarning), pytest.raises(PluginError) as info:
        reg.get("GoodPredictor")
    assert "alpha 1.0 (dup_a:GoodPredictor)" in str(info.value)
    assert "beta 2.0 (dup_b:GoodPredictor)" in str(info.value)
    assert "dup_a" not in sys.modules  # ambiguous: neither is imported


def test_same_distribution_seen_twice_is_not_a_duplicate(
    site: Path, tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    # An editable install plus a stale copy of the same dist-info on another sys.path entry.
    eps = {TEST_GROUP: {"GoodPredictor": "twice_mod:GoodPredictor"}}
    make_dist(site, "twice", "1.0", eps, {"twice_mod": GOOD})
    other = tmp_path_factory.mktemp("other_site")
    make_dist(other, "twice", "1.0", eps, {})
    monkeypatch.syspath_prepend(str(other))
    clear_cache()
    reg = Registry("predictors", group=TEST_GROUP)
    assert len(reg.records()) == 1
    assert reg.get("GoodPredictor").__name__ == "GoodPredictor"


def test_repeated_entry_point_of_one_distribution_is_deduplicated(
    site: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # importlib.metadata may already collapse same-named dists; the registry must not rely on it.
    make_dist(
        site, "Twice_Dist", "1.0", {TEST_GROUP: {"GoodPredictor": "rep_mod:GoodPredictor"}}, {"rep_mod": GOOD}
    )
    (ep,) = importlib.metadata.entry_points(group=TEST_GROUP)
    monkeypatch.setattr(registry_module.metadata, "entry_points", lambda group: [ep, ep])
    reg = Registry("predictors", group=TEST_GROUP)
    assert [r.status for r in reg.records()] == ["not loaded"]
    assert reg.get("GoodPredictor").__name__ == "GoodPredictor"


def test_unknown_name_lists_known_names_and_suggests(site: Path) -> None:
    make_dist(
        site,
        "many",
        "1.0",
        {TEST_GROUP: {"GoodPredictor": "mny:GoodPredictor", "Zeta": "mny:Zeta", "Alpha": "mny:Alpha"}},
        {"mny": GOOD + "class Zeta:\n    pass\nclass Alpha:\n    pass\n"},
    )
    reg = Registry("predictors", group=TEST_GROUP)

    with pytest.raises(PluginError) as info:
        reg.get("GoodPredicter")
    message = str(info.value)
    assert "did you mean 'GoodPredictor'?" in message
    assert "Alpha, GoodPredictor, Zeta" in message  # sorted

    with pytest.raises(PluginError, match="did you mean 'Zeta'"):
        reg.get("zeta")  # case slip
    with pytest.raises(PluginError) as info:
        reg.get("Completely")
    assert "did you mean" not in str(info.value)


def test_unknown_name_in_empty_group(site: Path) -> None:
    with pytest.raises(PluginError, match=r"\(none installed\)"):
        Registry("predictors", group=TEST_GROUP).get("Anything")


def test_invalid_kind_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown plugin kind"):
        Registry("predictor")  # type: ignore[arg-type]


def test_resolve_class_path_short_and_dotted(site: Path) -> None:
    # Declared in the real group so that the short name goes through the shared registry.
    make_dist(
        site,
        "resolvedist",
        "1.0",
        {"swarmcast.predictors": {"ResolveMe": "rs_pkg_mod:ResolveMe"}},
        {"rs_pkg_mod": "class ResolveMe:\n    class Inner:\n        pass\n"},
    )
    clear_cache()

    short = resolve_class_path("predictors", "ResolveMe")
    assert short.__name__ == "ResolveMe"
    assert resolve_class_path("predictors", "rs_pkg_mod.ResolveMe") is short
    assert resolve_class_path("predictors", "rs_pkg_mod:ResolveMe") is short
    assert resolve_class_path("predictors", "rs_pkg_mod.ResolveMe.Inner") is short.Inner
    assert resolve_class_path("predictors", "collections.OrderedDict").__name__ == "OrderedDict"
    assert resolve_class_path("predictors", "ResolveMe", base=object) is short

    with pytest.raises(PluginError, match="cannot import"):
        resolve_class_path("predictors", "no_such_module_xyz.Thing")
    with pytest.raises(PluginError, match="cannot import"):
        resolve_class_path("predictors", "rs_pkg_mod.Missing")
    with pytest.raises(PluginError, match="not a class"):
        resolve_class_path("predictors", "os.path.join")
    with pytest.raises(PluginError, match="not a subclass"):
        resolve_class_path("predictors", "rs_pkg_mod.ResolveMe", base=int)
    with pytest.raises(PluginError, match="did you mean 'ResolveMe'"):
        resolve_class_path("predictors", "ResolveMee")


def test_dotted_path_keeps_missing_dependency_errors(site: Path) -> None:
    # A module that exists but imports something missing must report that, not "no module".
    (site / "needs_dep.py").write_text("import definitely_not_installed_dep\nclass C:\n    pass\n")
    with pytest.raises(PluginError, match="definitely_not_installed_dep"):
        resolve_class_path("predictors", "needs_dep.C")


def test_registry_is_cached_per_kind() -> None:
    assert registry("predictors") is registry("predictors")
    assert registry("predictors") is not registry("channels")
    first = registry("controllers")
    clear_cache()
    assert registry("controllers") is not first


def test_plugin_versions(site: Path) -> None:
    make_dist(site, "versioned", "3.1", {"swarmcast.channels": {"VerChan": "vc_mod:VerChan"}}, {"vc_mod": ""})
    clear_cache()
    versions = plugin_versions()
    assert versions["VerChan"] == "versioned==3.1"
    assert "vc_mod" not in sys.modules  # metadata only
    assert plugin_versions(["predictors"]).get("VerChan") is None


@pytest.mark.parametrize("kind", KINDS)
def test_default_groups_do_not_crash(kind: str) -> None:
    clear_cache()
    reg = registry(kind)  # type: ignore[arg-type]
    assert reg.group == f"swarmcast.{kind}"
    assert isinstance(reg.records(), list)
    with warnings.catch_warnings():
        # The bundled plugins may not be written yet; then they are errors, which is fine here.
        warnings.simplefilter("ignore", PluginLoadWarning)
        loaded = reg.load_all()
    assert all(isinstance(r, PluginRecord) and r.kind == kind for r in loaded)
    assert all(r.status in ("ok", "error") for r in loaded)
    assert all(r.distribution == "swarmcast" for r in loaded if r.value.startswith("swarmcast_plugins."))


def test_format_plugin_table_aligns_columns() -> None:
    records = [
        PluginRecord("Oracle", "predictors", "m:Oracle", "swarmcast", "0.1.0", status="ok"),
        PluginRecord(
            "Broken", "channels", "b:Broken", "somedist", "10.2", status="error", error="ImportError: boom"
        ),
        PluginRecord("Orphan", "controllers", "o:Orphan", None, None),
    ]
    lines = format_plugin_table(records).splitlines()
    assert lines[0].split() == list(COLUMNS)
    assert set(lines[1].replace(" ", "")) == {"-"}
    # Every column starts at the same offset on every line.
    starts = [lines[0].index(col) for col in COLUMNS]
    for line in lines[2:]:
        for start in starts[1:5]:
            assert line[start - 2 : start] == "  " and line[start] != " "
    assert lines[2].split() == ["Oracle", "predictors", "swarmcast", "0.1.0", "ok"]
    assert lines[3][starts[4] :].split(maxsplit=1) == ["error", "ImportError: boom"]
    assert lines[3].index("ImportError") == starts[5]
    assert lines[4].split() == ["Orphan", "controllers", "-", "-", "not", "loaded"]
    assert all(line == line.rstrip() for line in lines)


def test_list_plugins_shows_columns_and_statuses(site: Path) -> None:
    make_dist(
        site,
        "listdist",
        "4.5",
        {
            "swarmcast.predictors": {
                "ListedGood": "lp_good:ListedGood",
                "ListedBroken": "lp_broken:ListedBroken",
            }
        },
        {"lp_good": "class ListedGood:\n    pass\n", "lp_broken": BROKEN},
    )
    clear_cache()
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginLoadWarning)  # the table reports errors; no warnings
        table = list_plugins(["predictors"])
    header, _, *rows = table.splitlines()
    assert header.split() == list(COLUMNS)
    good = next(r for r in rows if r.startswith("ListedGood "))
    broken = next(r for r in rows if r.startswith("ListedBroken "))
    assert good.split() == ["ListedGood", "predictors", "listdist", "4.5", "ok"]
    assert broken.split()[:5] == ["ListedBroken", "predictors", "listdist", "4.5", "error"]
    assert "needs a missing extra: frobnicate" in broken
    assert all(" channels " not in r for r in rows)

    full = list_plugins()
    assert "ListedGood" in full


def test_cli_modules_import_no_heavy_dependencies() -> None:
    code = (
        "import sys, swarmcast.cli.plugins, swarmcast.core.registry;"
        "heavy = [m for m in ('lightning', 'mlflow', 'torchrl') if m in sys.modules];"
        "print(heavy); sys.exit(1 if heavy else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stdout + result.stderr


def test_module_does_not_discover_at_import() -> None:
    clear_cache()
    reg = registry("predictors")
    assert reg._records is None  # built, but nothing read yet
    assert registry_module.group_name("channels") == "swarmcast.channels"
