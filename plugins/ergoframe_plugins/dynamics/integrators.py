"""The pen as a single or double integrator of the control (DESIGN.md §3)."""
from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.interfaces import Dynamics


class SingleIntegrator(Dynamics):
    """ṗ = u, |u| ≤ max_speed. State (x, y)."""

    name = "single_integrator"
    state_names = ("x", "y")
    integrator_order = 1

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        max_speed: float = Field(0.1, gt=0, description="bound on |u|, m/s")

    @property
    def u_max(self) -> float:
        return self.params.max_speed

    def f(self, x, u):
        return np.asarray(u, dtype=float).copy()

    def dfdx(self, x, u):
        return np.zeros((2, 2))

    def dfdu(self, x, u):
        return np.eye(2)

    def initial_state(self, pen_xy):
        return np.asarray(pen_xy, dtype=float).copy()

    def linear_model(self):
        return self.dfdx(None, None), self.dfdu(None, None)

    def step(self, x, u, dt):
        return np.asarray(x, dtype=float) + dt * np.asarray(u, dtype=float)


class DoubleIntegrator(Dynamics):
    """p̈ = u, |u| ≤ max_accel. State (x, y, vx, vy)."""

    name = "double_integrator"
    state_names = ("x", "y", "vx", "vy")
    pen_velocity_index = (2, 3)
    integrator_order = 2

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        max_accel: float = Field(1.0, gt=0, description="bound on |u|, m/s²")

    @property
    def u_max(self) -> float:
        return self.params.max_accel

    def f(self, x, u):
        x = np.asarray(x, dtype=float)
        return np.concatenate([x[2:4], np.asarray(u, dtype=float)])

    def dfdx(self, x, u):
        A = np.zeros((4, 4))
        A[0, 2] = A[1, 3] = 1.0
        return A

    def dfdu(self, x, u):
        B = np.zeros((4, 2))
        B[2, 0] = B[3, 1] = 1.0
        return B

    def initial_state(self, pen_xy):
        return np.concatenate([np.asarray(pen_xy, dtype=float), np.zeros(2)])

    def linear_model(self):
        return self.dfdx(None, None), self.dfdu(None, None)

    def step(self, x, u, dt):
        # Exact for u held constant over the step.
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        p, v = x[:2], x[2:]
        return np.concatenate([p + v * dt + 0.5 * u * dt * dt, v + u * dt])
