"""Robot profiles: every plugin section validated at load, the profile-level quantities
(pen.speed, pen.width), renamed parameters, and building a plugin from a profile. The
mechanism is tested with small plugins installed as real (temporary) distributions."""
import os
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import pytest
import yaml
from test_registry import _fake_dist

from ergoframe import registry
from ergoframe.errors import ErgoframeDeprecationWarning, ProfileError, one_line_warnings
from ergoframe.profile import build, load_profile, profile_paths

ROOT = Path(__file__).resolve().parents[1]

PLUGINS = '''
from typing import ClassVar, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.interfaces import Backend, Controller, Execution, Plan, PluginRef, Transport


class Hold(Controller):
    """Keeps the pen where it starts."""

    name = "ef_hold"
    renamed_params = {"q": "metric_weight", "cruise": "pen_speed"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        metric_weight: float = Field(1.0, gt=0)
        pen_speed: float = Field(0.1, gt=0, le=2.0)
        pen_width: Optional[float] = None
        gain: float = 1.0

    def plan(self, problem, dynamics, progress=None):
        n = problem.steps + 1
        x = np.tile(problem.x0, (n, 1))
        return Plan(t=problem.times, x=x, u=np.zeros((n, dynamics.m)), pen=x[:, list(dynamics.pen_index)])


class Wire(Transport):
    name = "ef_wire"
    renamed_params = {"socket": "port"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        port: int = Field(1, ge=1)
        pen_width: float = 0.0

    def send(self, message):
        pass


class WireRef(PluginRef):
    kind: ClassVar[str] = "transport"
    name: str = "ef_wire"


class Robot(Backend):
    """A backend that sends through a transport it is given, like the baxter backend."""

    name = "ef_robot"
    renamed_params = {"pen_speed": "approach_speed"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        approach_speed: float = Field(0.05, gt=0)
        wire: WireRef = Field(default_factory=WireRef)

    def __init__(self, _where="", **params):
        super().__init__(_where, **params)
        self.wire = self.params.wire.build(f"{_where}.wire" if _where else "wire")

    def execute(self, plan, job, run_dir):
        return Execution(t=plan.t, xy=plan.pen)
'''

ENTRY_POINTS = """
    [ergoframe.controllers]
    ef_hold = ef_prof:Hold
    ef_boom = ef_prof_boom:Boom

    [ergoframe.backends]
    ef_robot = ef_prof:Robot

    [ergoframe.transports]
    ef_wire = ef_prof:Wire
    """


@pytest.fixture
def site(tmp_path, monkeypatch):
    root = tmp_path / "site"
    root.mkdir()
    _fake_dist(root, "ef_prof", ENTRY_POINTS, {"ef_prof": PLUGINS,
                                               "ef_prof_boom": "raise ImportError('needs libfoo 3')\n"})
    monkeypatch.syspath_prepend(str(root))
    registry.clear_cache()
    yield root
    registry.clear_cache()


BASE = {
    "name": "t", "backend": {"name": "ef_robot"}, "canvas": {"width": 0.2, "height": 0.2},
    "pen": {"width": 0.001, "speed": 0.5},
    "draw": {"controller": "ef_hold", "dynamics": "single_integrator", "duration": 1, "dt": 0.1},
}


def write(tmp_path, name="p.yaml", **changes):
    data = yaml.safe_load(yaml.safe_dump(BASE))
    for path, value in changes.items():
        *head, last = path.split("__")
        d = data
        for part in head:
            d = d.setdefault(part, {})
        if value is None:
            d.pop(last, None)
        else:
            d[last] = value
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def error(path) -> str:
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


# -- validation at load -----------------------------------------------------------------
def test_a_typo_in_a_plugin_section_fails_at_load_with_file_path_and_nearest_name(site, tmp_path):
    p = write(tmp_path, "bad.yaml", controllers={"ef_hold": {"metric_wieght": 1}})
    assert error(p) == (f"{p}: 'controllers.ef_hold.metric_wieght' is not a known field; got 1. "
                        "Did you mean 'metric_weight'?")


def test_a_bad_value_keeps_the_message_shape(site, tmp_path):
    p = write(tmp_path, "bad.yaml", controllers={"ef_hold": {"metric_weight": -2}})
    assert error(p) == f"{p}: 'controllers.ef_hold.metric_weight' Input should be greater than 0; got -2"


def test_a_builtin_section_is_checked_before_any_plugin_is_used(tmp_path, run_cli):
    prof = yaml.safe_load((ROOT / "robots" / "canvas.yaml").read_text())
    prof.setdefault("controllers", {})["ptoo"] = {}
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(prof))
    code, out, err = run_cli("draw", "--robot", p, "--duration", "1", "--out", tmp_path / "run")
    assert code == 1 and not (tmp_path / "run").exists()
    assert err.strip() == (f"ergoframe: error: {p}: 'controllers.ptoo' names no installed controller 'ptoo'. "
                           "Valid controller names: cfec, classic, eisac, pto, salient. Did you mean 'pto'? See 'ergoframe list'.")


def test_an_unknown_plugin_as_a_section_key(site, tmp_path):
    msg = error(write(tmp_path, controllers={"ef_hodl": {}}))
    assert "'controllers.ef_hodl' names no installed controller 'ef_hodl'" in msg and "Did you mean 'ef_hold'?" in msg
    msg = error(write(tmp_path, dynamics={"zzz_model": {}}))
    assert "'dynamics.zzz_model' names no installed dynamics 'zzz_model'. Valid dynamics names: " in msg
    assert "Did you mean" not in msg
    msg = error(write(tmp_path, backend={"name": "ef_robto"}))
    assert "'backend.name' names no installed backend 'ef_robto'" in msg and "Did you mean 'ef_robot'?" in msg
    msg = error(write(tmp_path, draw__controller="ef_hodl"))
    assert "'draw.controller' names no installed controller 'ef_hodl'" in msg and "Did you mean 'ef_hold'?" in msg


def test_a_broken_plugin_named_in_a_section_is_one_clear_line(site, tmp_path):
    p = write(tmp_path, controllers={"ef_boom": {"x": 1}})
    assert error(p) == (f"{p}: 'controllers.ef_boom' needs controller 'ef_boom' (from ef_prof) is broken: "
                        "import failed: ImportError: needs libfoo 3")


def test_a_plugin_not_named_in_the_profile_is_not_imported(site, tmp_path):
    load_profile(write(tmp_path, controllers={"ef_hold": {}}))
    table = registry.specs("controller")
    assert table["ef_hold"]._obj is not None
    for name in ("ef_boom", "pto", "eisac"):
        assert table[name]._obj is None and not table[name].broken


def test_nested_plugin_choices_are_validated_at_load(site, tmp_path):
    msg = error(write(tmp_path, "n.yaml", backend={"name": "ef_robot", "params": {"wire": {"params": {"prot": 2}}}}))
    assert msg == (f"{tmp_path / 'n.yaml'}: 'backend.params.wire.params.prot' is not a known field; got 2. "
                   "Did you mean 'port'?")
    msg = error(write(tmp_path, backend={"name": "ef_robot", "params": {"wire": {"name": "ef_wier"}}}))
    assert "'backend.params.wire.name' names no installed transport 'ef_wier'" in msg
    assert "Did you mean 'ef_wire'?" in msg


def test_the_baxter_transport_is_validated_at_load(tmp_path):
    prof = yaml.safe_load((ROOT / "robots" / "baxter.yaml").read_text())
    prof["backend"]["params"]["transport"] = {"name": "udp", "params": {"prot": 5005}}
    p = tmp_path / "b.yaml"
    p.write_text(yaml.safe_dump(prof))
    assert error(p) == (f"{p}: 'backend.params.transport.params.prot' is not a known field; got 5005. "
                        "Did you mean 'port'?")


def test_typos_outside_plugin_sections_suggest_too(tmp_path):
    canvas = (ROOT / "robots" / "canvas.yaml").read_text()
    p = tmp_path / "c.yaml"
    p.write_text(canvas.replace("pen: {width:", "pen: {widht:"))
    assert error(p).startswith(f"{p}: 'pen.widht' is not a known field; got 0.00025 (+1 more). Did you mean 'width'?")
    p.write_text(canvas.replace("  controller: cfec", "  controler: cfec"))
    assert "'draw.controler' is not a known field" in error(p) and "Did you mean 'controller'?" in error(p)


def test_messages_quote_a_short_prefix_of_a_huge_value(site, tmp_path):
    # A YAML alias bomb: 9^8 strings if expanded. The message must not expand it.
    levels = ['&a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, cur in zip("abcdefg", "bcdefgh"):
        levels.append(f"&{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
    bomb = "[" + ", ".join(levels) + "]"
    for where, rest in (("canvas.width", f"canvas: {{width: {bomb}, height: 1}}\n"),
                        ("controllers.ef_hold.gain",
                         f"canvas: {{width: 1, height: 1}}\ncontrollers: {{ef_hold: {{gain: {bomb}}}}}\n")):
        p = tmp_path / "bomb.yaml"
        p.write_text("name: x\nbackend: {name: ef_robot}\npen: {width: 0.001}\ndraw: {controller: ef_hold}\n" + rest)
        t0 = time.perf_counter()
        msg = error(p)
        assert time.perf_counter() - t0 < 5
        assert where in msg and len(msg) < len(str(p)) + 200, msg


def test_every_installed_profile_loads():
    for name in profile_paths():
        assert load_profile(name).name == name


# -- profile-level quantities -------------------------------------------------------------
def test_pen_speed_and_width_reach_every_plugin_that_declares_them(site, tmp_path):
    prof = load_profile(write(tmp_path))
    assert prof.plugin_params("controller", "ef_hold") == {"pen_speed": 0.5, "pen_width": 0.001}
    ctl = build("controller", "ef_hold", prof)
    assert (ctl.params.pen_speed, ctl.params.pen_width, ctl.params.gain) == (0.5, 0.001, 1.0)
    # a nested choice gets them too; a field not named after a quantity does not
    be = build("backend", "ef_robot", prof)
    assert be.wire.params.pen_width == 0.001 and be.params.approach_speed == 0.05
    # the plugin's own section wins
    prof = load_profile(write(tmp_path, controllers={"ef_hold": {"pen_speed": 0.2}}))
    assert build("controller", "ef_hold", prof).params.pen_speed == 0.2
    # no pen.speed in the profile: the plugin's default
    prof = load_profile(write(tmp_path, pen={"width": 0.001}))
    assert build("controller", "ef_hold", prof).params.pen_speed == 0.1
    # built without a profile: its defaults
    assert build("controller", "ef_hold").params.pen_speed == 0.1


def test_a_pen_speed_a_plugin_cannot_take_is_refused_at_load_naming_pen_speed(site, tmp_path):
    p = write(tmp_path, pen={"width": 0.001, "speed": 5.0}, controllers={"ef_hold": {}})
    assert error(p) == (f"{p}: 'controllers.ef_hold.pen_speed' Input should be less than or equal to 2; got 5.0 "
                        "(the profile's 'pen.speed')")


def test_overrides_come_after_the_section_and_are_named_in_errors(site, tmp_path):
    prof = load_profile(write(tmp_path, controllers={"ef_hold": {"gain": 2.0}}))
    ctl = build("controller", "ef_hold", prof, {"gain": 3.0})
    assert (ctl.params.gain, ctl.params.pen_speed) == (3.0, 0.5)
    with pytest.raises(ProfileError, match=r"^backend_params: 'backend.params.approach_speed' Input should be greater"):
        build("backend", "ef_robot", prof, {"approach_speed": -1}, overrides_source="backend_params")


# -- renamed parameters -------------------------------------------------------------------
def test_an_old_key_is_accepted_with_one_deprecation_per_key(site, tmp_path):
    p = write(tmp_path, "old.yaml", controllers={"ef_hold": {"q": 3.0, "cruise": 0.3}},
              backend={"name": "ef_robot", "params": {"pen_speed": 0.04, "wire": {"params": {"socket": 7}}}})
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        prof = load_profile(p)
    msgs = sorted(str(w.message) for w in got if issubclass(w.category, ErgoframeDeprecationWarning))
    tail = "(the old name is accepted until the next release)"
    assert msgs == sorted([
        f"{p}: 'controllers.ef_hold.q' is deprecated: use 'metric_weight' {tail}",
        f"{p}: 'controllers.ef_hold.cruise' is deprecated: use 'pen_speed' {tail}",
        f"{p}: 'backend.params.pen_speed' is deprecated: use 'approach_speed' {tail}",
        f"{p}: 'backend.params.wire.params.socket' is deprecated: use 'port' {tail}",
    ])
    assert prof.controllers["ef_hold"] == {"metric_weight": 3.0, "pen_speed": 0.3}
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        ctl = build("controller", "ef_hold", prof)
        be = build("backend", "ef_robot", prof)
    assert not got  # rewritten once, at load
    assert (ctl.params.metric_weight, ctl.params.pen_speed) == (3.0, 0.3)
    assert be.params.approach_speed == 0.04 and be.wire.params.port == 7


def test_old_and_new_key_together_is_an_error(site, tmp_path):
    p = write(tmp_path, controllers={"ef_hold": {"q": 3.0, "metric_weight": 2.0}})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert error(p) == (f"{p}: 'controllers.ef_hold.q' is the old name of 'metric_weight', which is set too; "
                            "keep only 'metric_weight'")


def test_an_old_keyword_works_in_python_too(site):
    cls = registry.load("controller", "ef_hold")
    with pytest.warns(ErgoframeDeprecationWarning, match=r"^ef_hold: 'q' is deprecated: use 'metric_weight'"):
        assert cls(q=4.0).params.metric_weight == 4.0


def test_one_line_warnings_prints_one_line(capsys):
    from ergoframe.errors import deprecated

    saved = warnings.showwarning
    try:
        one_line_warnings()
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            deprecated("x.yaml: 'a.b' is deprecated: use 'c'")
    finally:
        warnings.showwarning = saved
    assert capsys.readouterr().err == "ergoframe: warning: x.yaml: 'a.b' is deprecated: use 'c'\n"


def test_the_cli_shows_each_deprecation_once_on_one_line(site, tmp_path):
    p = write(tmp_path, "old.yaml", backend={"name": "canvas"}, controllers={"ef_hold": {"q": 3.0}})
    r = subprocess.run([sys.executable, "-m", "ergoframe.cli", "draw", "--robot", str(p), "--text", "N", "--out",
                        str(tmp_path / "run"), "--quiet"], capture_output=True, text=True, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(site)})
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert f"{p}: 'controllers.ef_hold.q' is deprecated: use 'metric_weight'" in lines[0]
    assert (tmp_path / "run" / "summary.json").exists()


def test_the_deprecation_category_is_a_deprecation_warning():
    assert issubclass(ErgoframeDeprecationWarning, DeprecationWarning)


def test_plugin_base_documents_and_defaults_the_contract():
    from ergoframe.interfaces import PROFILE_QUANTITIES, Plugin

    assert Plugin.renamed_params == {} and "renamed_params" in textwrap.dedent(Plugin.__doc__)
    assert PROFILE_QUANTITIES == {"pen_speed": "pen.speed", "pen_width": "pen.width"}


def test_a_misspelt_word_of_a_compound_name_or_an_old_name_finds_the_new_name(site, tmp_path):
    p = write(tmp_path, controllers={"ef_hold": {"q_wieght": 1}})
    assert error(p).endswith("'controllers.ef_hold.q_wieght' is not a known field; got 1. "
                             "Did you mean 'metric_weight'?")
    p = write(tmp_path, controllers={"ef_hold": {"cruis": 1}})  # close to the old name 'cruise'
    assert error(p).endswith("Did you mean 'pen_speed'?")
