"""Built-in dynamics: analytic Jacobians against finite differences, pen map, stepping."""
import numpy as np
import pytest

from ergoframe import registry

NAMES = ["single_integrator", "double_integrator", "damped_spring"]


def _fd(fun, z, h=1e-6):
    cols = []
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = h
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * h))
    return np.stack(cols, 1)


@pytest.mark.parametrize("name", NAMES)
def test_jacobians_match_finite_differences(name):
    dyn = registry.load("dynamics", name)()
    rng = np.random.default_rng(3)
    x = rng.normal(size=dyn.n)
    u = rng.normal(size=dyn.m)
    assert dyn.f(x, u).shape == (dyn.n,)
    assert np.allclose(dyn.dfdx(x, u), _fd(lambda z: dyn.f(z, u), x), atol=1e-6)
    assert np.allclose(dyn.dfdu(x, u), _fd(lambda z: dyn.f(x, z), u), atol=1e-6)
    assert np.allclose(dyn.pen_jacobian(x), _fd(dyn.pen, x), atol=1e-6)
    A, B = dyn.linear_model()
    assert np.allclose(A @ x + B @ u, dyn.f(x, u))


@pytest.mark.parametrize("name", NAMES)
def test_initial_state_puts_the_pen_there_at_rest(name):
    dyn = registry.load("dynamics", name)()
    x0 = dyn.initial_state(np.array([0.1, 0.2]))
    assert np.allclose(dyn.pen(x0), [0.1, 0.2])
    assert np.allclose(dyn.f(x0, np.zeros(2)), 0)


@pytest.mark.parametrize("name", NAMES)
def test_step_agrees_with_fine_integration(name):
    dyn = registry.load("dynamics", name)()
    x = dyn.initial_state(np.array([0.5, 0.5]))
    u = np.array([0.3, -0.2])
    coarse = dyn.step(x, u, 0.05)
    fine = x
    for _ in range(500):
        fine = fine + 1e-4 * dyn.f(fine, u)
    assert np.allclose(coarse, fine, atol=1e-4)


def test_parameters_come_from_the_profile_and_are_validated():
    from ergoframe.errors import ProfileError

    cls = registry.load("dynamics", "single_integrator")
    assert cls(pen_speed=0.3).u_max == 0.3
    with pytest.raises(ProfileError, match=r"'dynamics.single_integrator.pen_speed' Input should be greater than 0"):
        cls(_where="dynamics.single_integrator", pen_speed=-1)
    with pytest.raises(ProfileError, match="is not a known field"):
        cls(max_sped=1)


def test_reflection_mirrors_position_and_velocity():
    dyn = registry.load("dynamics", "double_integrator")()
    x = dyn.reflect(np.array([-0.01, 1.03, -0.5, 0.2]), (1.0, 1.0))
    assert np.allclose(x, [0.01, 0.97, 0.5, -0.2])


def test_renamed_params_name_fields_of_the_plugin():
    """Each plugin's renamed_params maps an old key to one of its Params fields (old → new)."""
    declared = {("dynamics", "single_integrator"): {"max_speed": "pen_speed"},
                ("dynamics", "double_integrator"): {"max_accel": "max_acceleration"},
                ("dynamics", "damped_spring"): {"max_accel": "max_acceleration"},
                ("controller", "cfec"): {"cruise_speed": "pen_speed", "damping": "velocity_gain"},
                ("controller", "pto"): {"q": "metric_weight", "R": "control_weight", "init_speed": "pen_speed"},
                ("controller", "eisac"): {"Q": "metric_weight", "R": "control_weight"}}
    for (kind, name), renames in declared.items():
        cls = registry.load(kind, name)
        assert cls.renamed_params == renames
        for old, new in renames.items():
            assert new in cls.Params.model_fields and old not in cls.Params.model_fields


def test_reflection_is_the_mirror_loop_for_ordinary_values_and_always_ends():
    """Bit for bit the mirror-by-mirror loop for pens a few widths out; a pen far outside (a
    diverging model, 1e308) folds in one step instead of spinning for ever."""
    from ergoframe.kernels import mirror

    L = 0.18
    ordinary = np.concatenate([np.random.default_rng(0).uniform(-3 * L, 4 * L, 2000),
                               [0.0, L, -0.0, -L, 2 * L, 3 * L, -1e-300, L + 1e-17]])
    for p in ordinary:
        q, flips = float(p), 0
        while q < 0.0 or q > L:
            q = -q if q < 0.0 else 2 * L - q
            flips += 1
        assert mirror(float(p), 0.0, L) == (q, flips % 2 == 1)
    for p in (1e308, -1e308, 1e20, -7.5e15, 123.456):
        assert 0.0 <= mirror(p, 0.0, L)[0] <= L
    assert np.isnan(mirror(np.nan, 0.0, L)[0]) and mirror(np.inf, 0.0, L)[0] == np.inf
    x = registry.load("dynamics", "double_integrator")().reflect(np.array([1e308, 0.5, 1.0, 0.0]), (1.0, 1.0))
    assert 0.0 <= x[0] <= 1.0 and x[1] == 0.5
