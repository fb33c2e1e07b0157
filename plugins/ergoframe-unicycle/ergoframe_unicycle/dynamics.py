"""A forward-only unicycle pen carrier: ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω.

State (x, y, θ); control u = (v, ω) with 0 ≤ v ≤ pen_speed and |ω| ≤ max_turn_rate. The pen
sits on the wheel axle, so the pen position is (x, y) and the forward speed limit is the pen
speed: a profile states it once, as ``pen.speed``. The model is nonlinear (the heading
enters through cos and sin), which CFEC cannot handle; E-iSAC and PTO can.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.interfaces import Dynamics


class Unicycle(Dynamics):
    name = "unicycle"
    state_names = ("x", "y", "theta")
    input_names = ("v", "omega")
    renamed_params: ClassVar[dict[str, str]] = {"max_speed": "pen_speed"}  # until the next release

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        pen_speed: float = Field(0.3, gt=0, description="forward speed limit, the pen's speed, m/s "
                                 "(a profile's pen.speed)")
        max_turn_rate: float = Field(12.0, gt=0, description="turn rate limit, rad/s")
        heading: float = Field(0.0, description="initial heading θ0, rad (0 = +x)")

    @property
    def u_max(self) -> float:
        # The Euclidean bound that contains the box; saturate() applies the real limits.
        return float(np.hypot(self.params.pen_speed, self.params.max_turn_rate))

    def saturate(self, u):
        u = np.asarray(u, dtype=float)
        return np.array([np.clip(u[0], 0.0, self.params.pen_speed),
                         np.clip(u[1], -self.params.max_turn_rate, self.params.max_turn_rate)])

    def f(self, x, u):
        th = x[2]
        return np.array([u[0] * np.cos(th), u[0] * np.sin(th), u[1]])

    def dfdx(self, x, u):
        th = x[2]
        return np.array([[0.0, 0.0, -u[0] * np.sin(th)],
                         [0.0, 0.0, u[0] * np.cos(th)],
                         [0.0, 0.0, 0.0]])

    def dfdu(self, x, u):
        th = x[2]
        return np.array([[np.cos(th), 0.0], [np.sin(th), 0.0], [0.0, 1.0]])

    def initial_state(self, pen_xy):
        return np.array([pen_xy[0], pen_xy[1], self.params.heading], dtype=float)

    def reflect(self, x, size):
        # Mirror the position and the heading: the cart bounces off the paper's edge.
        x = np.array(x, dtype=float)
        for axis in (0, 1):
            L = size[axis]
            while x[axis] < 0.0 or x[axis] > L:
                x[axis] = -x[axis] if x[axis] < 0.0 else 2 * L - x[axis]
                x[2] = np.pi - x[2] if axis == 0 else -x[2]
        return x
