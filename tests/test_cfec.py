"""CFEC: the closed-form controller on single and double integrators."""
import numpy as np
import pytest

from ergoframe import registry
from ergoframe.basis import Basis
from ergoframe.interfaces import Problem
from ergoframe.target import Target, render_text

SIZE = (0.18, 0.20)


@pytest.fixture(scope="module")
def letter_N():
    return Target.from_grey(render_text("N", aspect=SIZE[0] / SIZE[1]), SIZE, "text:N")


def _plan(target, dyn_name, duration=30.0, dt=0.002, K=20, seed=0, **dyn_params):
    dyn = registry.load("dynamics", dyn_name)(**dyn_params)
    basis = Basis(K, SIZE)
    prob = Problem(basis=basis, phik=target.phi_k(basis), duration=duration, dt=dt,
                   x0=dyn.initial_state(np.array([0.09, 0.1])), seed=seed)
    ctl = registry.load("controller", "cfec")(pen_speed=0.75)
    return ctl.plan(prob, dyn), prob, dyn


@pytest.mark.parametrize("dyn_name,params", [("single_integrator", {"pen_speed": 0.75}),
                                             ("double_integrator", {"max_acceleration": 200.0})])
def test_plan_shapes_limits_and_canvas(letter_N, dyn_name, params):
    plan, prob, dyn = _plan(letter_N, dyn_name, **params)
    N = prob.steps
    assert plan.t.shape == (N + 1,) and plan.x.shape == (N + 1, dyn.n)
    assert plan.u.shape == (N + 1, 2) and plan.pen.shape == (N + 1, 2)
    assert np.all(plan.pen >= 0) and np.all(plan.pen <= np.array(SIZE))
    speed_or_acc = np.linalg.norm(plan.u, axis=1)
    assert np.allclose(speed_or_acc, dyn.u_max)  # bang-bang: always at the bound
    if dyn_name == "single_integrator":  # the state follows the control exactly (up to reflections)
        step = np.linalg.norm(np.diff(plan.pen, axis=0), axis=1)
        assert np.all(step <= dyn.u_max * prob.dt + 1e-12)


@pytest.mark.parametrize("dyn_name,params", [("single_integrator", {"pen_speed": 0.75}),
                                             ("double_integrator", {"max_acceleration": 200.0})])
def test_metric_falls_far_below_its_early_value(letter_N, dyn_name, params):
    plan, prob, _ = _plan(letter_N, dyn_name, duration=60.0, **params)
    b = prob.basis
    i1 = int(round(1.0 / prob.dt))
    e1, e_end = b.running_metric(plan.pen, prob.phik, [i1, len(plan.pen) - 1])
    assert e_end < 0.05 * e1


def test_deterministic_for_a_seed_and_seed_matters(letter_N):
    a, _, _ = _plan(letter_N, "single_integrator", duration=5.0, seed=4)
    b, _, _ = _plan(letter_N, "single_integrator", duration=5.0, seed=4)
    c, _, _ = _plan(letter_N, "single_integrator", duration=5.0, seed=5)
    assert np.array_equal(a.pen, b.pen)
    assert not np.array_equal(a.pen, c.pen)


def test_pen_stays_inside_without_dwelling_on_the_border(letter_N):
    # Started on the corner: a pen clamped to the border would slide along it for good
    # (the cosine basis has no normal gradient there); a reflected one leaves.
    dyn = registry.load("dynamics", "single_integrator")(pen_speed=0.75)
    basis = Basis(20, SIZE)
    prob = Problem(basis=basis, phik=letter_N.phi_k(basis), duration=20.0, dt=0.002,
                   x0=dyn.initial_state(np.array([0.0, 0.0])), seed=1)
    plan = registry.load("controller", "cfec")().plan(prob, dyn)
    p = plan.pen
    assert np.all(p >= 0) and np.all(p <= np.array(SIZE))
    near = (p < 1e-4) | (p > np.array(SIZE) - 1e-4)
    assert near.any(axis=1).mean() < 0.01


def test_a_target_on_the_border_is_covered():
    g = np.ones((200, 180))
    g[:, :6] = 0.0  # all the density in a thin strip along the left border
    tgt = Target.from_grey(g, SIZE, "strip", contrast="none")
    plan, prob, _ = _plan(tgt, "single_integrator", duration=10.0, pen_speed=0.75)
    assert np.mean(plan.pen[:, 0] < 0.03) > 0.5


def test_unsupported_dynamics_are_refused_with_the_reason():
    cls = registry.load("controller", "cfec")
    spring = registry.load("dynamics", "damped_spring")()
    assert "first- or second-order" in cls.unsupported_reason(spring)
    assert cls.unsupported_reason(registry.load("dynamics", "single_integrator")()) is None


def test_an_absurd_pen_speed_ends_inside_the_canvas(letter_N):
    """Each step overshoots the canvas by ~1e300 widths; the reflection folds it back in one go
    (mirror by mirror it never ended)."""
    plan, _, _ = _plan(letter_N, "single_integrator", duration=0.05, pen_speed=1e300)
    assert np.all(plan.pen >= 0) and np.all(plan.pen <= np.array(SIZE))


def test_the_plan_does_not_depend_on_how_it_is_chunked(monkeypatch):
    """Large plans return to Python more often (Ctrl-C within a second); the path must not change."""
    import ergoframe_plugins.controllers.cfec as cfec_module

    tgt = Target.from_grey(render_text("N", aspect=0.9), (0.18, 0.20), "text:N")
    dyn = registry.load("dynamics", "double_integrator")(max_acceleration=200.0)
    basis = Basis(20, (0.18, 0.20))
    pb = Problem(basis=basis, phik=tgt.phi_k(basis), duration=10.0, dt=0.002,
                 x0=dyn.initial_state(np.array([0.09, 0.1])), seed=0)
    ctl = registry.load("controller", "cfec")(pen_speed=0.75)
    coarse = ctl.plan(pb, dyn).x
    monkeypatch.setattr(cfec_module, "CHUNK_WORK", 1e4)  # ~25 steps a call instead of ~100
    assert np.array_equal(ctl.plan(pb, dyn).x, coarse)
