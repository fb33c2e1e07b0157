"""The classic and salient planners: registered controllers that time their strokes inside the
same budget as the ergodic controllers, lift the pen exactly as they report, pass the
controller conformance checks, and draw a portrait one can recognise."""
from __future__ import annotations

import re

import numpy as np
import pygcode  # test-only (GPL): the package never imports it
import pytest

from ergoframe import registry
from ergoframe import score as S
from ergoframe.basis import Basis
from ergoframe.draw import draw
from ergoframe.errors import PlanningError
from ergoframe.interfaces import Problem
from ergoframe.target import Target, load_sample
from ergoframe_plugins.dynamics.integrators import DoubleIntegrator, SingleIntegrator

SIZE = (0.18, 0.20)
PLANNERS = ("classic", "salient")


def _problem(grey, duration=60.0, dt=0.002, K=50, speed=0.75, with_target=True, start=(0.09, 0.1)):
    tgt = Target.from_grey(grey, SIZE, "test")
    b = Basis(K, SIZE)
    dyn = SingleIntegrator(pen_speed=speed)
    pb = Problem(basis=b, phik=tgt.phi_k(b), duration=duration, dt=dt, x0=dyn.initial_state(np.array(start)),
                 target=tgt.density if with_target else None)
    return pb, dyn


@pytest.fixture(scope="module")
def portrait_plans():
    pb, dyn = _problem(load_sample("portrait"), duration=120.0)
    return {name: (registry.load("controller", name)().plan(pb, dyn), pb, dyn) for name in PLANNERS}


def test_registered_and_refuse_a_pen_with_inertia():
    for name in PLANNERS:
        cls = registry.load("controller", name)
        assert cls.unsupported_reason(SingleIntegrator()) is None
        why = cls.unsupported_reason(DoubleIntegrator())
        assert why and "first-order" in why


@pytest.mark.parametrize("name", PLANNERS)
def test_plan_keeps_the_budget_and_reports_its_strokes(portrait_plans, name):
    plan, pb, dyn = portrait_plans[name]
    assert np.allclose(plan.t, pb.times) and plan.pen.shape == (pb.steps + 1, 2)
    assert np.linalg.norm(plan.u, axis=1).max() <= dyn.u_max * (1 + 1e-6)  # pen-up travel too
    assert np.allclose(np.diff(plan.pen, axis=0) / pb.dt, plan.u[:-1])
    assert (plan.pen >= 0).all() and (plan.pen <= np.array(SIZE)).all()
    assert np.allclose(plan.pen[0], pb.x0) and not plan.pen_down[0]
    runs = int(np.count_nonzero(np.diff(np.r_[0, plan.pen_down.astype(int)]) == 1))
    info = plan.info
    assert info["strokes"] == runs and info["pen_lifts"] == runs - 1
    assert info["independent_processes"] == len(info["processes"]) >= 5
    assert info["parameters"] == registry.load("controller", name)().get_params()
    assert info["target_source"] == "Problem.target"
    drawn = S.Drawing.from_path(plan.t, plan.pen, plan.pen_down, SIZE, 0.00025).lengths()
    assert drawn["pen_down_length_m"] == pytest.approx(info["pen_down_length_m"], rel=1e-6)


def test_a_short_budget_cuts_the_drawing_not_the_time():
    pb, dyn = _problem(load_sample("portrait"), duration=5.0)
    for name in PLANNERS:
        plan = registry.load("controller", name)().plan(pb, dyn)
        assert plan.pen.shape == (pb.steps + 1, 2)
        assert np.linalg.norm(plan.u, axis=1).max() <= dyn.u_max * (1 + 1e-6)
        assert plan.info["busy_fraction"] > 0.9


@pytest.mark.parametrize("name", PLANNERS)
def test_recognisable_portrait(portrait_plans, name):
    """Looked at (the drawings are in the gallery benchmark); here: closer to the portrait than
    to other images on tone and structure, and well correlated with it."""
    plan, _, _ = portrait_plans[name]
    d = S.Drawing.from_path(plan.t, plan.pen, plan.pen_down, SIZE, 0.00025)
    own = S.scorecard(d, load_sample("portrait"))
    assert own["tone_correlation_64"] > 0.8 and own["structure_256"] > 0.45
    for other in ("landscape", "letter"):
        c = S.scorecard(d, load_sample(other))
        assert own["structure_256"] > c["structure_256"] + 0.2 and own["tone_correlation_64"] > c["tone_correlation_64"]


@pytest.mark.parametrize("name", PLANNERS)
def test_without_a_target_image_it_draws_the_reconstruction_and_says_so(name):
    pb, dyn = _problem(load_sample("letter"), duration=20.0, dt=0.005, K=20, with_target=False)
    plan = registry.load("controller", name)().plan(pb, dyn)
    assert "reconstructed from φ_k" in plan.info["target_source"]
    assert plan.info["strokes"] > 0


@pytest.mark.parametrize("name", PLANNERS)
def test_non_finite_problem_stops_naming_the_step(name):
    pb, dyn = _problem(load_sample("letter"), duration=2.0, dt=0.01, K=10)
    pb.phik = pb.phik.copy()
    pb.phik[1, 1] = np.nan
    with pytest.raises(PlanningError, match="step"):
        registry.load("controller", name)().plan(pb, dyn)


@pytest.mark.parametrize("name", PLANNERS)
def test_conformance_checks_pass(name):
    from ergoframe.conformance import run_checks

    failed = [(c.id, why) for c, why in run_checks("controller", name) if why is not None]
    assert not failed, failed


def test_classic_gcode_has_exactly_the_pen_lifts_it_reports(tmp_path):
    run = draw("plotter", sample="portrait", controller="classic", dynamics="single_integrator",
                           duration=60, out=tmp_path / "r")
    info = run.summary["plan_info"]
    downs = ups = 0
    for text in (run.out / "drawing.gcode").read_text().splitlines():
        names = {type(g).__name__ for g in pygcode.Line(text).block.gcodes}
        downs += "GCodeStartSpindleCW" in names
        ups += "GCodeStopSpindle" in names
    assert downs == info["strokes"] == run.summary["strokes"]
    assert downs - 1 == info["pen_lifts"] == run.summary["pen_lifts"]
    assert ups == downs + 1  # one lift before the first travel, one after every stroke
    g = S.read_gcode(run.out / "drawing.gcode", profile="plotter")
    assert len(g.strokes) == info["strokes"]
