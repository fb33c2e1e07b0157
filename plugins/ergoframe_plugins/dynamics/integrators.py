"""The pen as a single or double integrator of the control (docs/design.md, dynamics models)."""
from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model

from ergoframe.interfaces import Dynamics


def _bound(field: str, default: float, description: str) -> type[BaseModel]:
    """Params with one field: the bound on |u| (its glossary name depends on what u drives)."""
    return create_model(f"Params_{field}", __config__=ConfigDict(extra="forbid"),
                        **{field: (float, Field(default, gt=0, description=description))})


class _Integrators(Dynamics):
    """p^(order) = u with |u| bounded by the only Params field: state (p, ṗ, …), p first."""

    @property
    def u_max(self) -> float:
        (bound,) = self.params.model_dump().values()
        return bound

    def f(self, x, u):
        x = np.asarray(x, dtype=float)
        return np.concatenate([x[2:self.n], np.asarray(u, dtype=float)])

    def dfdx(self, x, u):
        return np.eye(self.n, k=2)

    def dfdu(self, x, u):
        return np.eye(self.n, 2, k=2 - self.n)

    def initial_state(self, pen_xy):
        return np.concatenate([np.asarray(pen_xy, dtype=float), np.zeros(self.n - 2)])

    def linear_model(self):
        return self.dfdx(None, None), self.dfdu(None, None)

    def step(self, x, u, dt):
        # Exact for u held constant over the step.
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if self.integrator_order == 1:
            return x + dt * u
        p, v = x[:2], x[2:]
        return np.concatenate([p + v * dt + 0.5 * u * dt * dt, v + u * dt])


class SingleIntegrator(_Integrators):
    """ṗ = u, |u| ≤ pen_speed. State (x, y)."""

    name = "single_integrator"
    state_names = ("x", "y")
    integrator_order = 1
    Params = _bound("pen_speed", 0.1, "bound on |u|: the speed the pen draws at, m/s")
    renamed_params: ClassVar[dict[str, str]] = {"max_speed": "pen_speed"}


class DoubleIntegrator(_Integrators):
    """p̈ = u, |u| ≤ max_acceleration. State (x, y, vx, vy)."""

    name = "double_integrator"
    state_names = ("x", "y", "vx", "vy")
    pen_velocity_index = (2, 3)
    integrator_order = 2
    Params = _bound("max_acceleration", 1.0, "bound on |u|, m/s²")
    renamed_params: ClassVar[dict[str, str]] = {"max_accel": "max_acceleration"}
