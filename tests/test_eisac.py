"""E-iSAC: the plan contract, its limits, determinism, descent of ε, any dynamics model."""
from __future__ import annotations

import numpy as np
import pytest

from ergoframe import registry
from ergoframe.basis import Basis
from ergoframe.errors import PlanningError, ProfileError
from ergoframe.interfaces import Problem
from ergoframe.kernels import BasisArrays, Border
from ergoframe.target import Target, render_text
from ergoframe_plugins.controllers import _eisac_kernels as kern
from ergoframe_plugins.controllers.eisac import EISAC
from ergoframe_plugins.dynamics.integrators import DoubleIntegrator

from dynamics_models import Unicycle

SIZE = (0.18, 0.20)


class PoisonedUnicycle(Unicycle):
    """Returns NaN once the pen has travelled past x = 0.11 m: a model that blows up."""

    def f(self, x, u):
        out = super().f(x, u)
        return out * np.nan if x[0] > 0.11 else out


class ForwardUnicycle(Unicycle):
    """Drives forward only: limits that are not a ball, through Dynamics.saturate."""

    def saturate(self, u):
        u = np.array(u, dtype=float)
        u[0] = max(u[0], 0.0)
        n = np.linalg.norm(u)
        return u if n <= 1.0 else u / n


class SlowDoubleIntegrator(DoubleIntegrator):
    """The double integrator without its linear model: forces the Python path."""

    def linear_model(self):
        return None


class BrokenLinear(DoubleIntegrator):
    def linear_model(self):
        A, B = super().linear_model()
        return A * np.nan, B


@pytest.fixture(scope="module")
def phik_N():
    target = Target.from_grey(render_text("N", aspect=SIZE[0] / SIZE[1]), SIZE, "text:N")
    return target


def problem(target, dyn, K=8, duration=4.0, dt=0.002, seed=0):
    basis = Basis(K, SIZE)
    return Problem(basis=basis, phik=target.phi_k(basis), duration=duration, dt=dt,
                   x0=dyn.initial_state(np.array(SIZE) / 2), seed=seed)


def builtin(name, **params):
    return registry.load("dynamics", name)(**params)


DYNAMICS = [("single_integrator", {"pen_speed": 0.75}), ("double_integrator", {"max_acceleration": 200.0}),
            ("damped_spring", {"max_acceleration": 200.0})]


def eisac():
    return EISAC(pen_speed=0.75)  # soft speed limit 1.2 × 0.75 m/s


def assert_valid(plan, pr, dyn):
    N = pr.steps
    assert plan.t.shape == (N + 1,) and np.allclose(plan.t, pr.times)
    assert plan.x.shape == (N + 1, dyn.n)
    assert plan.u.shape == (N + 1, dyn.m)
    assert plan.pen.shape == (N + 1, 2)
    for a in (plan.x, plan.u, plan.pen):
        assert np.isfinite(a).all()
    assert np.allclose(plan.pen, dyn.pen(plan.x))
    assert (plan.pen >= 0).all() and (plan.pen[:, 0] <= SIZE[0]).all() and (plan.pen[:, 1] <= SIZE[1]).all()
    assert np.linalg.norm(plan.u, axis=1).max() <= dyn.u_max * (1 + 1e-9)
    assert np.array_equal(plan.u[-1], plan.u[-2])


def eps_at(plan, pr, t):
    return pr.basis.running_metric(plan.pen, pr.phik, [int(round(t / pr.dt))])[0]


@pytest.mark.parametrize("name,params", DYNAMICS, ids=[d[0] for d in DYNAMICS])
def test_plan_contract_limits_and_descent(phik_N, name, params):
    dyn = builtin(name, **params)
    pr = problem(phik_N, dyn, duration=6.0)
    plan = eisac().plan(pr, dyn)
    assert_valid(plan, pr, dyn)
    assert plan.info["path"].startswith("compiled")
    early, end = eps_at(plan, pr, 0.5), eps_at(plan, pr, pr.duration)
    assert end < 0.2 * early, (early, end)
    # The pen moves through the whole letter, not just where it started.
    assert np.ptp(plan.pen[:, 0]) > 0.5 * SIZE[0] and np.ptp(plan.pen[:, 1]) > 0.5 * SIZE[1]


def test_lagging_pen_defaults_and_overrides_per_dynamics():
    spring, di, si = builtin("damped_spring"), builtin("double_integrator"), builtin("single_integrator")
    assert [EISAC.relative_degree(d) for d in (si, di, spring)] == [1, 2, 3]
    assert EISAC.relative_degree(Unicycle()) is None
    auto = EISAC(pen_speed=0.75).settings_for(spring)
    assert (auto.horizon, auto.prediction_step, auto.pen_speed) == (0.1, 0.01, 0.75)
    assert EISAC(horizon=0.3).settings_for(spring).horizon == 0.3  # set explicitly: kept
    assert EISAC().settings_for(di).horizon == EISAC.Params().horizon
    ctl = EISAC(for_dynamics={"double_integrator": {"horizon": 0.05}})
    assert ctl.settings_for(di).horizon == 0.05 and ctl.settings_for(si).horizon == EISAC.Params().horizon


def test_soft_speed_limit_is_a_margin_over_the_pen_speed():
    limit = EISAC.soft_speed_limit
    assert limit(EISAC(pen_speed=0.5).params, SIZE) == 1.2 * 0.5
    assert limit(EISAC(pen_speed=0.5, speed_margin=2.0).params, SIZE) == 1.0
    # the deprecated absolute form is used as given (a margin would round it differently)
    assert limit(EISAC(pen_speed=0.75, speed_limit=0.9).params, SIZE) == 0.9
    assert limit(EISAC().params, SIZE) == 3.3 * np.hypot(*SIZE)  # no pen speed: canvas diagonals


def test_deterministic_for_a_seed(phik_N):
    dyn = builtin("double_integrator", max_acceleration=200.0)
    a = eisac().plan(problem(phik_N, dyn, duration=1.0, seed=3), dyn)
    b = eisac().plan(problem(phik_N, dyn, duration=1.0, seed=3), dyn)
    c = eisac().plan(problem(phik_N, dyn, duration=1.0, seed=4), dyn)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert not np.allclose(a.x, c.x)


def test_nonlinear_unicycle(phik_N):
    dyn = Unicycle()
    pr = problem(phik_N, dyn, duration=5.0, dt=0.01)
    plan = EISAC(sampling_period=0.02, horizon=0.1, action_duration=0.03).plan(pr, dyn)
    assert_valid(plan, pr, dyn)
    assert plan.info["path"].startswith("python")
    early, end = eps_at(plan, pr, 0.5), eps_at(plan, pr, pr.duration)
    assert end < 0.3 * early, (early, end)
    assert np.ptp(plan.x[:, 2]) > np.pi  # it steers, not just drives straight


def test_limits_of_the_model_own_saturate(phik_N):
    dyn = ForwardUnicycle()
    pr = problem(phik_N, dyn, duration=3.0, dt=0.01)
    plan = EISAC(sampling_period=0.02, horizon=0.1, action_duration=0.03).plan(pr, dyn)
    assert_valid(plan, pr, dyn)
    assert (plan.u[:, 0] >= 0).all() and (plan.u[:, 0] > 0.5).any()
    assert np.allclose([dyn.saturate(u) for u in plan.u], plan.u)
    # Descends, if slowly: a cart at rest whose short horizon sees only "forward is worse"
    # can stall there (a known limit of one-action SAC with a zero nominal).
    assert eps_at(plan, pr, 3.0) < 0.8 * eps_at(plan, pr, 0.5)


def test_python_path_on_a_linear_model(phik_N):
    dyn = SlowDoubleIntegrator(max_acceleration=200.0)
    pr = problem(phik_N, dyn, duration=2.0, dt=0.004)
    plan = EISAC(pen_speed=0.75, prediction_step=0.008, sampling_period=0.008,
                 horizon=0.04).plan(pr, dyn)
    assert_valid(plan, pr, dyn)
    assert eps_at(plan, pr, 2.0) < 0.3 * eps_at(plan, pr, 0.3)


def test_nan_in_the_state_names_the_step(phik_N):
    dyn = PoisonedUnicycle()
    pr = problem(phik_N, dyn, duration=3.0, dt=0.01)
    with pytest.raises(PlanningError, match=r"eisac: the state became non-finite at step \d+ \(t = "):
        EISAC(sampling_period=0.02, horizon=0.1).plan(pr, dyn)


def test_nan_in_a_linear_model_names_the_step(phik_N):
    dyn = BrokenLinear(max_acceleration=1.0)
    with pytest.raises(PlanningError, match=r"non-finite at step 1 \(t = 0.002 s\)"):
        EISAC().plan(problem(phik_N, dyn, duration=0.1), dyn)


def test_nan_in_the_target_names_the_step(phik_N):
    for dyn in (builtin("double_integrator"), Unicycle()):
        pr = problem(phik_N, dyn, duration=0.5, dt=0.01)
        pr.phik = pr.phik.copy()
        pr.phik[1, 1] = np.nan
        with pytest.raises(PlanningError, match=r"eisac: the predicted cost became non-finite at step 0 "):
            EISAC().plan(pr, dyn)


def test_nan_initial_state(phik_N):
    dyn = builtin("single_integrator")
    pr = problem(phik_N, dyn, duration=0.1)
    pr.x0 = np.array([np.nan, 0.1])
    with pytest.raises(PlanningError, match="non-finite at step 0"):
        EISAC().plan(pr, dyn)


@pytest.mark.parametrize("params,match", [
    ({"gamma": 1.0}, r"eisac: 'controllers.eisac.gamma' Input should be less than 0; got 1.0"),
    ({"horizn": 0.1}, r"'controllers.eisac.horizn' is not a known field"),
    ({"for_dynamics": {"damped_spring": {"horizn": 1}}}, r"for_dynamics.damped_spring.horizn is not a known field"),
    ({"for_dynamics": {"damped_spring": {"horizon": -1}}}, r"for_dynamics.damped_spring.horizon Input should be greater than 0"),
])
def test_bad_parameters_are_one_line_profile_errors(params, match):
    with pytest.raises(ProfileError, match=match) as info:
        EISAC(_where="controllers.eisac", **params)
    assert "\n" not in str(info.value)


def _cost_terms(basis, phik, iv, vref=0.3, wv=1.0):
    """The cost data of the kernels' tests: Q 1000, barrier 0.004 m at weight 1."""
    return kern.Cost(BasisArrays.of(basis), phik, 1000.0, Border(*SIZE, 0.004, 0.004), 1.0,
                     np.asarray(iv, dtype=np.int64), vref, wv)


def test_adjoint_is_the_exact_gradient(phik_N):
    """V[j] = ∂J/∂u_j / dt by finite differences, including a reflection at the border."""
    dyn = builtin("double_integrator")
    basis = Basis(8, SIZE)
    phik = phik_N.phi_k(basis)
    dt, H, n, K = 0.002, 40, 4, basis.K
    Ad, Bd = dyn.discrete_model(dt)
    rng = np.random.default_rng(1)
    x0 = np.array([0.003, 0.06, -0.5, -0.2])  # heading into the left border
    U = rng.normal(size=(H, 2)) * 20
    S_past = 500 * basis.F(np.array([[0.09, 0.1], [0.05, 0.06]])).sum(0)
    ip, iv = np.array([0, 1]), np.array([2, 3])
    step = kern.Step.build(Ad, Bd, ip, iv, SIZE)
    c = _cost_terms(basis, phik, iv)
    work = kern.Work.empty(H, K)
    G, GV, V, Fl = np.empty((H, 2)), np.empty((H, 2)), np.empty((H, 2)), np.empty((H, n))

    def cost(U, grad=False):
        X, P, Ureal = np.empty((H + 1, n)), np.empty((H, 2)), np.empty((H, 2))
        kern.predict_linear(step, x0, U, np.ones(H, dtype=np.int64), None, X, P, Fl, Ureal)
        J = kern.horizon_cost_grad(P, 1, S_past, 1000, c, work, G)
        qn = 1000.0 / (1000 + H)
        J += qn * kern.speed_cost(X, c, GV, True)
        if grad:
            kern.adjoint_linear(G, GV, qn, Fl, step, dt, V)
        return J

    cost(U, grad=True)
    assert (Fl == -1).any()  # the prediction did reflect
    for j in (0, 7, 20, 39):
        for i in (0, 1):
            e = np.zeros_like(U)
            e[j, i] = 1e-3
            fd = (cost(U + e) - cost(U - e)) / 2e-3 / dt
            assert fd == pytest.approx(V[j, i], rel=1e-4, abs=1e-6 * np.abs(V).max())


def test_registered_as_a_plugin():
    assert registry.load("controller", "eisac") is EISAC
    assert EISAC.saturates and EISAC.unsupported_reason(Unicycle()) is None


class BoxCart(Unicycle):
    """Inputs in their own units with box limits: v in [0, 0.3] m/s, ω in ±40 rad/s."""

    class Params(Unicycle.Params):
        v0: float = 1.0
        w0: float = 1.0

    @property
    def u_max(self):
        return None

    def saturate(self, u):
        return np.array([np.clip(u[0], 0.0, 0.3), np.clip(u[1], -40.0, 40.0)])


def test_action_curve_is_scaled_to_the_input_limits(phik_N):
    assert np.allclose(EISAC.input_scale(BoxCart()), [0.3, 40.0])
    assert np.allclose(EISAC.input_scale(builtin("single_integrator", pen_speed=0.75)), [0.75, 0.75])
    dyn = BoxCart()
    pr = problem(phik_N, dyn, duration=4.0, dt=0.01)
    plan = EISAC(default_control=[0.3, 0.0], sampling_period=0.05, horizon=0.2,
                 prediction_step=0.01, action_duration=0.05).plan(pr, dyn)
    # Unscaled, u* lay along hᵀρ whose v part is ~100× its ω part: the cart stopped more than
    # half the time and hardly turned. Scaled, it mostly rolls and turns hard when it turns.
    assert np.mean(plan.u[:, 0] < 0.03) < 0.3
    assert np.mean(np.abs(plan.u[:, 1]) > 39.0) > 0.03
    assert eps_at(plan, pr, 4.0) < 0.3 * eps_at(plan, pr, 0.5)


def test_descent_nominal_on_the_integrators(phik_N):
    """nominal 'descent' predicts and executes CFEC's law where no action is scheduled."""
    for name, params in DYNAMICS[:2]:
        dyn = builtin(name, **params)
        pr = problem(phik_N, dyn, duration=6.0)
        plan = EISAC(pen_speed=0.75, nominal="descent").plan(pr, dyn)
        assert_valid(plan, pr, dyn)
        early, end = eps_at(plan, pr, 0.5), eps_at(plan, pr, pr.duration)
        assert end < 0.2 * early, (name, early, end)
        # The feedback law drives at the limit: the pen is never left idling.
        assert np.median(np.linalg.norm(plan.u, axis=1)) > 0.9 * dyn.u_max
    a = EISAC(nominal="descent").plan(problem(phik_N, dyn, duration=1.0, seed=3), dyn)
    b = EISAC(nominal="descent").plan(problem(phik_N, dyn, duration=1.0, seed=4), dyn)
    assert not np.allclose(a.x, b.x)  # the seeded first push still counts


def test_descent_nominal_rejects_a_lagging_or_nonlinear_pen(phik_N):
    for dyn in (builtin("damped_spring"), Unicycle()):
        with pytest.raises(ProfileError, match=r"eisac: nominal 'descent' needs a pen driven directly .*"
                                               rf"'{dyn.name}' is not"):
            EISAC(nominal="descent").plan(problem(phik_N, dyn, duration=0.1, dt=0.01), dyn)


class BouncingCart(Unicycle):
    """A cart whose reflection at the border mirrors its heading too (as the example package's)."""

    def reflect(self, x, size):
        x = np.array(x, dtype=float)
        for axis in (0, 1):
            while not 0.0 <= x[axis] <= size[axis]:
                x[axis] = -x[axis] if x[axis] < 0.0 else 2 * size[axis] - x[axis]
                x[2] = np.pi - x[2] if axis == 0 else -x[2]
        return x


def test_the_python_path_adjoint_carries_a_heading_mirror(phik_N):
    """Through a bounce that mirrors the heading, hᵀρ for the turn input matches finite
    differences (to the Euler linearisation's O(dt)); flipping only the pen, as a default
    reflection would, gets the turn gradient before the bounce wrong."""
    dyn = BouncingCart()
    basis = Basis(8, SIZE)
    phik = phik_N.phi_k(basis)
    dt, H, n, K = 0.002, 40, 3, basis.K
    x0 = np.array([0.006, 0.1, np.pi * 0.9])  # heading into the left border
    U = np.tile([0.8, 0.3], (H, 1))
    S_past = 500 * basis.F(np.array([[0.09, 0.1], [0.05, 0.06]])).sum(0)
    c = _cost_terms(basis, phik, [-1, -1])
    work = kern.Work.empty(H, K)
    G = np.empty((H, 2))

    def cost(U, flips=None):
        X, Fl = [x0], np.ones((H, n))
        for j in range(H):
            raw = dyn.step(X[j], U[j], dt)
            X.append(dyn.reflect(raw, SIZE))
            if not (0 <= raw[0] <= SIZE[0] and 0 <= raw[1] <= SIZE[1]):
                Fl[j] = EISAC.reflection_jacobian_diagonal(dyn, raw, SIZE) if flips is None else flips
        X = np.array(X)
        J = kern.horizon_cost_grad(np.ascontiguousarray(X[1:, :2]), 1, S_past, 1000, c, work, G)
        LX = np.zeros((H, n))
        LX[:, :2] = G
        A = np.array([dyn.dfdx(X[j], U[j]) for j in range(H)])
        B = np.array([dyn.dfdu(X[j], U[j]) for j in range(H)])
        V = np.empty((H, 2))
        kern.adjoint_tv(LX, A, B, Fl, dt, V)
        return J, V, Fl

    _, V, Fl = cost(U)
    bounce = int(np.flatnonzero((Fl != 1).any(axis=1))[0])
    assert list(Fl[bounce]) == [-1.0, 1.0, -1.0] and 5 < bounce < H - 5  # x and θ mirrored
    _, V_pen_only, _ = cost(U, flips=np.array([-1.0, 1.0, 1.0]))
    for j in (0, bounce // 2):
        e = np.zeros_like(U)
        e[j, 1] = 1e-4
        fd = (cost(U + e)[0] - cost(U - e)[0]) / 2e-4 / dt
        assert V[j, 1] == pytest.approx(fd, rel=0.05)
        assert V_pen_only[j, 1] != pytest.approx(fd, rel=0.05)
    # Just past the border (closer than the difference step) it is still the mirror's ±1.
    assert list(EISAC.reflection_jacobian_diagonal(dyn, np.array([-1e-9, 0.1, 2.8]), SIZE)) == [-1.0, 1.0, -1.0]
