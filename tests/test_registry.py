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


# -- the contract checked at import ---------------------------------------------------------
CONTRACT = """
    from ergoframe.interfaces import Controller, Dynamics, Transport

    class Spring(Dynamics):
        name = "wrongkind"
        state_names = ("x", "y")
        def f(self, x, u): return u
        def dfdx(self, x, u): return 0 * x
        def dfdu(self, x, u): return 1
        def initial_state(self, p): return p

    class Renamed(Controller):
        name = "something_else"
        def plan(self, problem, dynamics, progress=None): return None

    class Unnamed(Controller):
        def plan(self, problem, dynamics, progress=None): return None

    class Good(Controller):
        name = "good"
        def plan(self, problem, dynamics, progress=None): return None

    class Half(Controller):
        name = "half"

    class NotAPlugin:
        api_version = 1
        name = "plain"

    class Wire(Transport):
        name = "wire"
        def send(self, message): pass

    instance = Good()
    """


@pytest.fixture
def contract(tmp_path, monkeypatch):
    _fake_dist(tmp_path, "ef_contract", """
        [ergoframe.controllers]
        wrongkind = ef_contract:Spring
        mismatch = ef_contract:Renamed
        unnamed = ef_contract:Unnamed
        good = ef_contract:Good
        half = ef_contract:Half
        plain = ef_contract:NotAPlugin
        instance = ef_contract:instance
        cfec = ef_contract:Good

        [ergoframe.transports]
        wire = ef_contract:Wire
        notawire = ef_contract:Good
        """, {"ef_contract": CONTRACT})
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.clear_cache()
    yield
    registry.clear_cache()


@pytest.mark.parametrize("name, reason", [
    ("wrongkind", "Spring is a dynamics plugin, not a Controller: a controller plugin must subclass "
                  "ergoframe.interfaces.Controller"),
    ("plain", "NotAPlugin is no ergoframe plugin class, not a Controller: a controller plugin must subclass "
              "ergoframe.interfaces.Controller"),
    ("instance", "the entry point names a Good, not a class (a controller plugin is a Controller subclass)"),
    ("half", "Half does not implement plan"),
    ("mismatch", "Renamed.name is 'something_else' but its entry point is named 'mismatch'; the two must be equal"),
    ("unnamed", "Unnamed.name is '' but its entry point is named 'unnamed'; the two must be equal"),
])
def test_a_plugin_that_breaks_the_contract_is_broken_with_its_reason(contract, name, reason):
    with pytest.raises(PluginError) as exc:
        registry.load("controller", name)
    assert str(exc.value) == f"controller '{name}' (from ef_contract) is broken: {reason}"
    assert registry.spec("controller", name).error == reason


def test_a_plugin_that_keeps_the_contract_loads(contract):
    assert registry.load("controller", "good").name == "good"
    assert registry.load("transport", "wire").name == "wire"
    with pytest.raises(PluginError, match="Good is a controller plugin, not a Transport"):
        registry.load("transport", "notawire")


def test_a_name_taken_by_another_package_is_listed_as_name_at_package(contract):
    # The first distribution found keeps the name (here the fake one, first on sys.path).
    table = registry.specs("controller")
    first = table["cfec"].package
    second = next(p for p in ("ergoframe", "ef_contract") if p != first)
    clash = table[f"cfec@{second}"]
    assert clash.entry_point == "cfec" and clash.error == f"name 'cfec' is already taken by {first}"
    with pytest.raises(PluginError, match=f"^controller 'cfec@{second}' .* is broken: name 'cfec' is already taken"):
        registry.load("controller", f"cfec@{second}")


def test_list_shows_each_contract_breach_on_its_line(contract, run_cli):
    code, out, err = run_cli("list")
    assert code == 0
    lines = out.splitlines()
    for name, part in (("wrongkind", "is a dynamics plugin, not a Controller"), ("mismatch", "must be equal"),
                       ("notawire", "not a Transport")):
        line = next(ln for ln in lines if ln.strip().startswith(name + " "))
        assert "ef_contract 1.0  BROKEN: " in line and part in line
    assert any(ln.strip().startswith("good ") and "BROKEN" not in ln for ln in lines)


def test_every_builtin_plugin_keeps_the_contract():
    from ergoframe.interfaces import KIND_BASES

    for kind, base in KIND_BASES.items():
        for name, s in registry.specs(kind).items():
            if s.package != "ergoframe":
                continue
            cls = s.load()
            assert issubclass(cls, base) and cls.name == name
