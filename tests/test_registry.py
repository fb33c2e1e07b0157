"""Entry-point discovery with real (temporary) distributions on sys.path."""
import textwrap

import pytest

from ergoframe import registry
from ergoframe.errors import PluginError, UnknownPluginError


def _fake_dist(root, name, entry_points, modules):
    """A real installed distribution: NAME.dist-info with METADATA and entry_points.txt."""
    info = root / f"{name}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for mod, src in modules.items():
        (root / f"{mod}.py").write_text(textwrap.dedent(src))


@pytest.fixture
def broken_and_good(tmp_path, monkeypatch):
    _fake_dist(tmp_path, "ef_fake", """
        [ergoframe.controllers]
        exploding = ef_fake_boom:Boom
        oldapi = ef_fake_old:Old
        """, {
        "ef_fake_boom": "raise ImportError('needs libfoo 3')\n",
        "ef_fake_old": """
            from ergoframe.interfaces import Controller
            class Old(Controller):
                api_version = 0
                name = "oldapi"
                def plan(self, problem, dynamics, progress=None):
                    return None
            """,
    })
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.clear_cache()
    yield
    registry.clear_cache()


def test_builtins_are_found_through_entry_points():
    assert {"cfec"} <= set(registry.names("controller"))
    assert {"single_integrator", "double_integrator", "damped_spring"} <= set(registry.names("dynamics"))
    assert "canvas" in registry.names("backend")
    s = registry.spec("controller", "cfec")
    assert s.package == "ergoframe" and s.value.startswith("ergoframe_plugins.")


def test_listing_imports_nothing(broken_and_good):
    specs = registry.specs("controller")
    assert "exploding" in specs and specs["exploding"]._obj is None and not specs["exploding"].broken


def test_broken_plugin_is_isolated(broken_and_good):
    with pytest.raises(PluginError, match=r"controller 'exploding' \(from ef_fake\) is broken: import failed: "
                                          r"ImportError: needs libfoo 3"):
        registry.load("controller", "exploding")
    with pytest.raises(PluginError, match="plugin API version 0"):
        registry.load("controller", "oldapi")
    # the healthy ones still load
    assert registry.load("controller", "cfec").name == "cfec"
    table = registry.check_all()
    assert table["controller"]["exploding"].broken and not table["controller"]["cfec"].broken


def test_list_command_shows_broken_plugins(broken_and_good, run_cli):
    code, out, err = run_cli("list")
    assert code == 0
    line = next(ln for ln in out.splitlines() if "exploding" in ln)
    assert "ef_fake" in line and "BROKEN" in line and "needs libfoo 3" in line
    assert any("cfec" in ln and "BROKEN" not in ln for ln in out.splitlines())


def test_unknown_name_suggests():
    with pytest.raises(UnknownPluginError, match=r"Valid controller names: .*cfec.*Did you mean 'cfec'"):
        registry.spec("controller", "cfek")
