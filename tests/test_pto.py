"""The pto controller: numerics (gradient, Riccati), invariants of its plans, errors."""
from __future__ import annotations

import json

import numpy as np
import pytest

from ergoframe import registry
from ergoframe.basis import Basis
from ergoframe.errors import PlanningError, ProfileError
from ergoframe.interfaces import Problem
from ergoframe.linalg import discretise
from ergoframe.target import Target, render_text
from ergoframe_plugins.controllers import _pto_kernels as kn
from ergoframe_plugins.controllers.pto import PTO
from ergoframe_plugins.dynamics.damped_spring import DampedSpring
from ergoframe_plugins.dynamics.integrators import DoubleIntegrator, SingleIntegrator

from dynamics_models import Unicycle

SIZE = (0.18, 0.20)


class PoisonedIntegrator(SingleIntegrator):
    """ṗ = u, except that the model breaks (NaN) right of x = 0.12 m; nonlinear path."""

    name = "poisoned"

    def linear_model(self):
        return None

    def step(self, x, u, dt):
        nxt = np.asarray(x, float) + dt * np.asarray(u, float)
        return np.full_like(nxt, np.nan) if nxt[0] > 0.12 else nxt


@pytest.fixture(scope="module")
def letter():
    return Target.from_grey(render_text("N", aspect=SIZE[0] / SIZE[1]), SIZE, "text:N", "auto")


def problem(letter, dyn, K=10, duration=6.0, dt=0.01, seed=0, start=(0.09, 0.10)):
    basis = Basis(K, SIZE)
    return Problem(basis=basis, phik=letter.phi_k(basis), duration=duration, dt=dt,
                   x0=dyn.initial_state(np.asarray(start, float)), seed=seed)


FAST = dict(iterations=25, pen_speed=0.3)


# -- numerics ---------------------------------------------------------------------------------
@pytest.mark.parametrize("midpoints", [False, True])
def test_ergodic_term_matches_basis_and_finite_differences(letter, midpoints):
    basis = Basis(12, SIZE)
    phik = letter.phi_k(basis)
    pen = np.random.default_rng(1).uniform(0.01, 0.17, size=(200, 2))
    term = kn.ErgodicTerm(basis, phik, midpoints=midpoints)
    eps, g = term.value_grad(pen)
    pts = np.concatenate([pen, 0.5 * (pen[1:] + pen[:-1])]) if midpoints else pen
    assert eps == pytest.approx(basis.metric(basis.c_k(pts), phik), rel=1e-10)
    h = 1e-7
    for i, axis in [(0, 0), (57, 1), (199, 0)]:
        p = pen.copy()
        p[i, axis] += h
        e1, _ = term.value(p)
        p[i, axis] -= 2 * h
        e0, _ = term.value(p)
        assert g[i, axis] == pytest.approx((e1 - e0) / (2 * h), rel=1e-5, abs=1e-12)


def test_riccati_sweep_solves_the_lq_problem_exactly():
    """Against a dense KKT solve of the same discrete LQ problem (time-varying A, B)."""
    rng = np.random.default_rng(3)
    N, n, m = 12, 3, 2
    A = np.eye(n) + 0.1 * rng.normal(size=(N, n, n))
    B = 0.1 * rng.normal(size=(N, n, m))
    Q = np.diag([1.0, 2.0, 0.5])
    R = np.diag([0.3, 0.7])
    a = rng.normal(size=(N + 1, n))
    b = rng.normal(size=(N, m))
    Kg, kf = np.zeros((N, m, n)), np.zeros((N, m))
    assert kn.riccati(A, B, Q, R, a, b, Kg, kf) == -1
    z, v = np.empty((N + 1, n)), np.empty((N, m))
    dj = kn.descent(A, B, Kg, kf, a, b, z, v)

    # Unknowns y = (z_1..z_N, v_0..v_{N-1}); z_0 = 0. Cost gᵀy + ½ yᵀHy, constraints Cy = 0.
    nz, nv = N * n, N * m
    H = np.zeros((nz + nv, nz + nv))
    g = np.concatenate([a[1:].ravel(), b.ravel()])
    for i in range(N):
        H[i * n:(i + 1) * n, i * n:(i + 1) * n] = Q
        H[nz + i * m:nz + (i + 1) * m, nz + i * m:nz + (i + 1) * m] = R
    C = np.zeros((nz, nz + nv))
    for i in range(N):  # z_{i+1} − A_i z_i − B_i v_i = 0
        C[i * n:(i + 1) * n, i * n:(i + 1) * n] = np.eye(n)
        if i > 0:
            C[i * n:(i + 1) * n, (i - 1) * n:i * n] = -A[i]
        C[i * n:(i + 1) * n, nz + i * m:nz + (i + 1) * m] = -B[i]
    kkt = np.block([[H, C.T], [C, np.zeros((nz, nz))]])
    y = np.linalg.solve(kkt, np.concatenate([-g, np.zeros(nz)]))[: nz + nv]
    np.testing.assert_allclose(z[1:].ravel(), y[:nz], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(v.ravel(), y[nz:], rtol=1e-8, atol=1e-10)
    assert dj == pytest.approx(g @ y, rel=1e-9)
    assert dj < 0


def test_zoh_matches_the_integrators_exact_steps():
    dyn = DoubleIntegrator()
    Ad, Bd = discretise(*dyn.linear_model(), 0.01)
    x, u = np.array([0.05, 0.07, 0.3, -0.2]), np.array([2.0, -1.0])
    np.testing.assert_allclose(Ad @ x + Bd @ u, dyn.step(x, u, 0.01), rtol=1e-13, atol=1e-15)


# -- plans ------------------------------------------------------------------------------------
@pytest.mark.parametrize("dyn", [SingleIntegrator(), DoubleIntegrator(), DampedSpring(),
                                 Unicycle(v0=1.0, w0=1.0, heading=0.0)],
                         ids=lambda d: d.name)
def test_plan_invariants_on_every_model(letter, dyn):
    pb = problem(letter, dyn, duration=5.0, dt=0.02)
    plan = PTO(**FAST).plan(pb, dyn)
    N = pb.steps
    assert plan.t.shape == (N + 1,) and plan.x.shape == (N + 1, dyn.n)
    assert plan.u.shape == (N + 1, dyn.m) and plan.pen.shape == (N + 1, 2)
    np.testing.assert_array_equal(plan.u[-1], plan.u[-2])
    plan.check_finite()
    assert (plan.pen >= 0).all() and (plan.pen <= np.array(SIZE)).all()
    info = plan.info
    assert info["iterations"] >= 1 and len(info["cost"]) == info["iterations"] + 1
    # Armijo: every accepted step lowers J by at least α γ |DJ·ζ|.
    cost, step, dj = map(np.asarray, (info["cost"], info["step"], info["directional_derivative"]))
    assert (np.diff(cost) <= 0.1 * step * dj + 1e-15).all()
    assert (dj < 0).all()
    assert info["metric"][-1] < 0.5 * info["metric_initial"]
    # The controls reproduce the states: the plan is a trajectory of the model.
    x = plan.x[0]
    for i in range(0, N):
        x = dyn.step(x, plan.u[i], pb.dt)
    # (linear models are planned with the exact zero-order hold; damped_spring.step is RK4)
    np.testing.assert_allclose(x, plan.x[-1], rtol=1e-4, atol=1e-7)
    json.dumps(info)  # it goes into summary.json as plan_info


def test_final_metric_well_below_the_initial_trajectory(letter):
    dyn = SingleIntegrator()
    pb = problem(letter, dyn, K=12, duration=20.0, dt=0.01)
    plan = PTO(iterations=60, pen_speed=0.4).plan(pb, dyn)
    eps = pb.basis.metric(pb.basis.c_k(plan.pen), pb.phik)
    assert eps < 0.1 * plan.info["metric_initial"]
    # Also along the drawn polyline, not only at the samples the optimiser saw.
    t, tf = pb.times, np.linspace(0, pb.duration, 8 * pb.steps + 1)
    fine = np.stack([np.interp(tf, t, plan.pen[:, 0]), np.interp(tf, t, plan.pen[:, 1])], 1)
    eps_fine = pb.basis.metric(pb.basis.c_k(fine), pb.phik)
    assert eps_fine < 0.1 * plan.info["metric_initial"]
    assert eps_fine == pytest.approx(plan.info["metric"][-1], rel=0.2)
    assert plan.info["model"].startswith("linear")


def test_lissajous_start_is_optimised_too(letter):
    dyn = DoubleIntegrator()
    pb = problem(letter, dyn, duration=10.0, dt=0.02)
    plan = PTO(init="lissajous", init_frequency=0.3, iterations=40).plan(pb, dyn)
    assert plan.info["initial"] == "lissajous"
    assert plan.info["metric"][-1] < 0.1 * plan.info["metric_initial"]
    assert (plan.pen >= 0).all() and (plan.pen <= np.array(SIZE)).all()


def test_deterministic_for_a_seed(letter):
    dyn = DoubleIntegrator()
    a = PTO(**FAST).plan(problem(letter, dyn, seed=4), dyn)
    b = PTO(**FAST).plan(problem(letter, dyn, seed=4), dyn)
    c = PTO(**FAST).plan(problem(letter, dyn, seed=5), dyn)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    assert a.info["cost"] == b.info["cost"]
    assert not np.allclose(a.pen, c.pen)


def test_stays_inside_from_a_corner_without_barrier(letter):
    """With no barrier the rejection of outside candidates alone keeps the pen in."""
    dyn = SingleIntegrator()
    pb = problem(letter, dyn, start=(0.001, 0.199))
    plan = PTO(barrier_weight=0.0, iterations=40, pen_speed=0.5, init_margin=0.0).plan(pb, dyn)
    assert (plan.pen >= 0).all() and (plan.pen <= np.array(SIZE)).all()
    assert plan.info["metric"][-1] < plan.info["metric_initial"]


def test_iterations_zero_returns_the_initial_trajectory(letter):
    dyn = SingleIntegrator()
    plan = PTO(iterations=0).plan(problem(letter, dyn), dyn)
    assert plan.info["iterations"] == 0 and plan.info["cost"] == plan.info["cost"][:1]


# -- errors -----------------------------------------------------------------------------------
def test_nan_in_the_dynamics_stops_with_the_step(letter):
    dyn = PoisonedIntegrator()
    with pytest.raises(PlanningError, match=r"^pto: the state became non-finite at step \d+ \(t = "):
        PTO(**FAST).plan(problem(letter, dyn), dyn)


def test_nan_start_state_names_step_zero(letter):
    dyn = DoubleIntegrator()
    pb = problem(letter, dyn)
    pb.x0 = np.array([0.09, np.nan, 0.0, 0.0])
    with pytest.raises(PlanningError, match=r"non-finite at step 0 "):
        PTO(**FAST).plan(pb, dyn)


@pytest.mark.parametrize("params, field", [({"iterations": -1}, "iterations"),
                                           ({"control_weight": "big"}, "control_weight"),
                                           ({"armijo_beta": 1.5}, "armijo_beta"),
                                           ({"init": "spiral"}, "init"), ({"Q": 1}, "Q")])
def test_bad_params_are_one_line_profile_errors(params, field):
    with pytest.raises(ProfileError, match=rf"^pto: 'controllers\.pto\.{field}' "):
        PTO(_where="controllers.pto", **params)


# -- through the pipeline ---------------------------------------------------------------------
def test_registered_and_run_from_the_cli(tmp_path, run_cli, check_run):
    assert registry.load("controller", "pto") is PTO
    out = tmp_path / "run"
    code, _, err = run_cli("draw", "--text", "N", "--controller", "pto", "--dynamics", "double_integrator",
                           "--duration", "4", "--dt", "0.002", "-K", "8", "--out", out, "-q")
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    info = s["plan_info"]
    assert s["controller"] == "pto" and info["iterations"] == len(info["cost"]) - 1 > 0
    assert s["controller_params"]["pen_speed"] == 0.75  # from robots/canvas.yaml
    chk = check_run(out)  # ≥ 2000 samples: it scores the samples themselves, as draw does
    assert chk["inside_canvas"]
    assert chk["metric_recomputed"] == pytest.approx(s["metric_final"], rel=0.03)
