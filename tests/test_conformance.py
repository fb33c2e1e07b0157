"""The public conformance suite, run over every plugin ergoframe registers (built-in or not)."""
import pytest

from ergoframe import registry
from ergoframe.conformance import checks
from ergoframe.profile import profile_paths

ALL = []
for kind in ("controller", "dynamics", "backend"):
    for name, spec in registry.specs(kind).items():
        if not spec.broken:
            ALL += checks(kind, name)
ALL += [c for robot in profile_paths() for c in checks("robot", robot)
        if robot in ("canvas",)]  # other profiles are checked through their backend


@pytest.mark.parametrize("check", ALL, ids=[c.id for c in ALL])
def test_conformance(check):
    check()


def test_a_broken_check_fails_loudly():
    """The suite can fail: a dynamics model with a wrong Jacobian is caught."""
    import numpy as np

    from ergoframe.conformance import _dynamics_checks  # noqa: PLC2701 - the machinery itself

    cls = registry.load("dynamics", "double_integrator")

    class Wrong(cls):
        name = "wrong"

        def dfdx(self, x, u):
            return np.zeros((4, 4))

    orig = registry.load
    try:
        registry.load = lambda kind, name: Wrong if name == "wrong" else orig(kind, name)
        jac = next(c for c in _dynamics_checks("wrong") if c.name == "jacobians_match_fd")
        with pytest.raises(AssertionError, match="df/dx differs from finite differences"):
            jac()
    finally:
        registry.load = orig
