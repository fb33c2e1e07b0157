"""The pen as a single or double integrator of the control (docs/design.md, dynamics models)."""
from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.interfaces import Dynamics


class _Integrators(Dynamics):
    """p^(order) = u, |u| bounded by the Params field named by ``bound``: a chain of
    integrators, state (p, ṗ, …) with p first."""

    bound: ClassVar[str] = ""

    @property
    def u_max(self) -> float:
        return getattr(self.params, self.bound)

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


class SingleIntegrator(_Integrators):
    """ṗ = u, |u| ≤ pen_speed. State (x, y)."""

    name = "single_integrator"
    state_names = ("x", "y")
    integrator_order = 1
    bound = "pen_speed"
    renamed_params: ClassVar[dict[str, str]] = {"max_speed": "pen_speed"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        pen_speed: float = Field(0.1, gt=0, description="bound on |u|: the speed the pen draws at, m/s")

    def step(self, x, u, dt):
        return np.asarray(x, dtype=float) + dt * np.asarray(u, dtype=float)


class DoubleIntegrator(_Integrators):
    """p̈ = u, |u| ≤ max_acceleration. State (x, y, vx, vy)."""

    name = "double_integrator"
    state_names = ("x", "y", "vx", "vy")
    pen_velocity_index = (2, 3)
    integrator_order = 2
    bound = "max_acceleration"
    renamed_params: ClassVar[dict[str, str]] = {"max_accel": "max_acceleration"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        max_acceleration: float = Field(1.0, gt=0, description="bound on |u|, m/s²")

    def step(self, x, u, dt):
        # Exact for u held constant over the step.
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        p, v = x[:2], x[2:]
        return np.concatenate([p + v * dt + 0.5 * u * dt * dt, v + u * dt])
