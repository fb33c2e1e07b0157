"""Dynamics models the controller tests share (the installable one is plugins/ergoframe-unicycle)."""
from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict

from ergoframe.interfaces import Dynamics


class Unicycle(Dynamics):
    """A nonlinear pen carrier: x = (px, py, θ), u = (forward, turn), ẋ = v0 u₀ cos θ,
    ẏ = v0 u₀ sin θ, θ̇ = w0 u₁; |u| ≤ 1. No linear_model()."""

    name = "unicycle"
    state_names = ("x", "y", "theta")
    input_names = ("v", "omega")

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        v0: float = 0.5  # m/s at |u| = 1
        w0: float = 15.0  # rad/s at |u| = 1
        heading: float = 0.3  # initial θ, rad

    @property
    def u_max(self):
        return 1.0

    def f(self, x, u):
        v0, w0 = self.params.v0, self.params.w0
        return np.array([v0 * u[0] * np.cos(x[2]), v0 * u[0] * np.sin(x[2]), w0 * u[1]])

    def dfdx(self, x, u):
        A = np.zeros((3, 3))
        A[0, 2] = -self.params.v0 * u[0] * np.sin(x[2])
        A[1, 2] = self.params.v0 * u[0] * np.cos(x[2])
        return A

    def dfdu(self, x, u):
        v0 = self.params.v0
        return np.array([[v0 * np.cos(x[2]), 0.0], [v0 * np.sin(x[2]), 0.0], [0.0, self.params.w0]])

    def initial_state(self, pen_xy):
        return np.array([pen_xy[0], pen_xy[1], self.params.heading])
