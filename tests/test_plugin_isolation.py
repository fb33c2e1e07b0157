"""Broken third-party plugins, installed for real, do not break ergoframe."""
import textwrap

import pytest
from conftest import ergoframe_in, pip_install_target

PACKAGES = {
    "ef-explodes": ("ef_explodes", """
        [project.entry-points."ergoframe.controllers"]
        explodes = "ef_explodes:Controller"
        """, "raise RuntimeError('this plugin needs a GPU driver')\n"),
    "ef-oldapi": ("ef_oldapi", """
        [project.entry-points."ergoframe.dynamics"]
        oldapi = "ef_oldapi:Old"
        """, textwrap.dedent("""
        from ergoframe.interfaces import Dynamics

        class Old(Dynamics):
            api_version = 99
            name = "oldapi"
            state_names = ("x", "y")
            def f(self, x, u): return u
            def dfdx(self, x, u): return 0 * x
            def dfdu(self, x, u): return 1
            def initial_state(self, p): return p
        """)),
    # A dynamics model registered as a controller, and a controller under another name.
    "ef-contract": ("ef_contract", """
        [project.entry-points."ergoframe.controllers"]
        spring_ctl = "ef_contract:Spring"
        alias = "ef_contract:Named"
        """, textwrap.dedent("""
        from ergoframe.interfaces import Controller, Dynamics

        class Spring(Dynamics):
            name = "spring_ctl"
            state_names = ("x", "y")
            def f(self, x, u): return u
            def dfdx(self, x, u): return 0 * x
            def dfdu(self, x, u): return 1
            def initial_state(self, p): return p

        class Named(Controller):
            name = "named"
            def plan(self, problem, dynamics, progress=None): return None
        """)),
}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("isolation")
    site = root / "site"
    for dist, (module, eps, src) in PACKAGES.items():
        pkg = root / dist
        pkg.mkdir()
        (pkg / "pyproject.toml").write_text(textwrap.dedent(f"""
            [build-system]
            requires = ["setuptools>=64"]
            build-backend = "setuptools.build_meta"
            [project]
            name = "{dist}"
            version = "1.0"
            [tool.setuptools]
            py-modules = ["{module}"]
            """) + textwrap.dedent(eps))
        (pkg / f"{module}.py").write_text(src)
        pip_install_target(pkg, site, root)
    return site


_ergoframe = ergoframe_in


def test_list_marks_broken_installed_plugins(site, tmp_path):
    r = _ergoframe(site, "list", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    boom = next(ln for ln in lines if ln.strip().startswith("explodes"))
    old = next(ln for ln in lines if ln.strip().startswith("oldapi"))
    assert "ef-explodes 1.0" in boom and "BROKEN" in boom and "needs a GPU driver" in boom
    assert "ef-oldapi 1.0" in old and "BROKEN" in old and "plugin API version 99" in old
    kind = next(ln for ln in lines if ln.strip().startswith("spring_ctl"))
    assert "ef-contract 1.0  BROKEN: Spring is a dynamics plugin, not a Controller" in kind
    alias = next(ln for ln in lines if ln.strip().startswith("alias"))
    assert "BROKEN: Named.name is 'named' but its entry point is named 'alias'" in alias
    assert any(ln.strip().startswith("cfec") and "BROKEN" not in ln for ln in lines)


def test_healthy_plugins_still_draw(site, tmp_path):
    r = _ergoframe(site, "draw", "--text", "N", "--duration", "2", "--out", tmp_path / "run", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "run" / "summary.json").exists()


def test_a_plugin_of_the_wrong_kind_is_refused_when_chosen(site, tmp_path):
    r = _ergoframe(site, "draw", "--controller", "spring_ctl", "--duration", "2", "--out", tmp_path / "run",
                   cwd=tmp_path)
    assert r.returncode == 1 and not (tmp_path / "run").exists()
    assert r.stderr.strip().splitlines() == [
        "ergoframe: error: controller 'spring_ctl' (from ef-contract) is broken: Spring is a dynamics plugin, "
        "not a Controller: a controller plugin must subclass ergoframe.interfaces.Controller"]


def test_selecting_a_broken_plugin_fails_cleanly(site, tmp_path):
    r = _ergoframe(site, "draw", "--controller", "explodes", "--duration", "2", "--out", tmp_path / "run",
                   cwd=tmp_path)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        "ergoframe: error: controller 'explodes' (from ef-explodes) is broken: "
        "import failed: RuntimeError: this plugin needs a GPU driver"]
    assert not (tmp_path / "run").exists()
