"""A profile's duration that follows the target's tones (draw.max_duration)."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from ergoframe import gallery
from ergoframe.basis import Basis
from ergoframe.compare import compare
from ergoframe.draw import draw, fitted_settings
from ergoframe.ink import Pen
from ergoframe.interfaces import Problem
from ergoframe.profile import build, load_profile
from ergoframe.run import Run
from conftest import ROOT

ARMS = ("baxter_sim", "panda_sim", "ur5_sim", "xarm7_sim", "so101_sim")


@pytest.fixture
def fitting(tmp_path):
    """The canvas with a short duration that may grow to 10 s, at a small K."""
    text = (ROOT / "robots" / "canvas.yaml").read_text()
    text = text.replace("  duration: 120\n", "  duration: 4\n  max_duration: 10\n").replace("coefficients: 50", "coefficients: 10")
    text = text.replace("dt: 0.002", "dt: 0.01")
    path = tmp_path / "fitting.yaml"
    path.write_text(text)
    return path


def _recorded(out):
    s = json.loads((out / "summary.json").read_text())
    t = Run.open(out).trajectory().t
    return s, float(t[-1] - t[0])


def test_a_dark_image_gets_more_time_up_to_the_cap_a_light_one_the_profiles(fitting, tmp_path, check_run):
    seen = {}
    for name in ("hubble_deep_field", "horse_outline"):
        out = tmp_path / name
        draw(fitting, image=gallery.path(name), out=out)
        s, span = _recorded(out)
        lo, hi = s["duration_range"]
        assert (lo, hi) == (4, 10)
        assert s["duration"] == (lo if s["duration_needed"] <= lo else hi)
        assert span == pytest.approx(s["duration"])
        assert check_run(out)["metric_recomputed"] == pytest.approx(s["metric_final"], rel=0.03)
        seen[name] = s
    assert seen["hubble_deep_field"]["duration_needed"] > 10 and seen["hubble_deep_field"]["duration"] == 10
    assert 4 < seen["horse_outline"]["duration_needed"] and seen["horse_outline"]["duration"] == 10
    dot = np.full((200, 180), 255, np.uint8)
    dot[95:105, 85:95] = 0
    cv2.imwrite(str(tmp_path / "dot.png"), dot)
    out = tmp_path / "dot"
    draw(fitting, image=tmp_path / "dot.png", out=out)  # it needs less than the profile's duration: that stays
    s, _ = _recorded(out)
    assert s["duration_needed"] < 4 and s["duration"] == 4


def test_a_duration_the_user_gives_is_exact(fitting, tmp_path):
    draw(fitting, image=gallery.path("hubble_deep_field"), duration=5, out=tmp_path / "r")
    s, span = _recorded(tmp_path / "r")
    assert s["duration"] == 5 and span == pytest.approx(5)
    assert s["duration_range"] is None and s["duration_needed"] is None


def test_a_controller_that_does_not_say_keeps_the_profiles_duration(fitting, tmp_path):
    draw(fitting, image=gallery.path("hubble_deep_field"), controller="eisac", out=tmp_path / "r")
    s, _ = _recorded(tmp_path / "r")
    assert s["duration"] == 4 and s["duration_range"] is None and s["duration_needed"] is None


def test_compare_gives_every_planner_the_same_fitted_time(fitting, tmp_path):
    res = compare(gallery.path("horse_outline"), fitting, ["cfec", "classic"], out=tmp_path / "c")
    fitted = fitted_settings(fitting, image=gallery.path("horse_outline"))
    assert fitted.duration == 10 and 4 < fitted.duration_needed
    for row in res.rows:
        s = json.loads((tmp_path / "c" / row["planner"] / "summary.json").read_text())
        assert s["duration"] == fitted.duration, row["planner"]
    assert f"{fitted.duration:g} s each" in (tmp_path / "c" / "compare.md").read_text()


def _need(profile, density, **params):
    prof = load_profile(profile)
    dyn = build("dynamics", prof.draw.dynamics, prof)
    ctl = build("controller", "cfec", prof, params)
    basis = Basis(10, prof.size)
    problem = Problem(basis=basis, phik=basis.phi_k(density), duration=prof.draw.duration, dt=prof.draw.dt,
                      x0=dyn.initial_state(np.multiply(prof.size, 0.5)), target=density)
    problem.ink = Pen.of(prof)
    return ctl, problem, dyn


def test_cfecs_need_grows_with_the_tone_and_falls_with_the_budget():
    dark = np.zeros((200, 180))
    dark[50:150, 40:140] = 1.0
    ctl, problem, dyn = _need("canvas", dark)
    need = ctl.time_needed(problem, dyn)
    ctl_half, *_ = _need("canvas", dark, ink_budget=0.5)
    assert ctl_half.time_needed(problem, dyn) == pytest.approx(2 * need, rel=1e-9)
    problem.target = 0.5 * dark
    assert 0.2 * need < ctl.time_needed(problem, dyn) < 0.7 * need
    problem.ink = None  # the paper's point pen: no ink to budget
    assert ctl.time_needed(problem, dyn) is None


def test_a_wider_pen_needs_less_time_for_the_same_tone():
    dark = np.zeros((200, 180))
    dark[50:150, 40:140] = 1.0
    ctl, problem, dyn = _need("canvas", dark)
    need = ctl.time_needed(problem, dyn)
    problem.ink = Pen(width=2 * problem.ink.width, lift_length=problem.ink.lift_length)
    assert ctl.time_needed(problem, dyn) == pytest.approx(need / 2, rel=0.05)


@pytest.mark.parametrize("arm", ARMS)
def test_on_the_arms_the_default_portrait_keeps_its_time_and_the_deep_field_gets_more(arm):
    portrait = fitted_settings(arm)
    prof = load_profile(arm)
    assert portrait.duration == prof.draw.duration and portrait.duration_needed < prof.draw.duration
    sky = fitted_settings(arm, image=gallery.path("hubble_deep_field"))
    assert sky.duration_needed > prof.draw.duration and sky.duration == prof.draw.max_duration
