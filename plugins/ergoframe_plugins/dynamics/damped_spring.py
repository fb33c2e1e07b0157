"""A controlled mass dragging the drawing mass through a lightly damped spring (docs/design.md,
dynamics models).

q̈ = u,  p̈ = (k (q − p) + c (q̇ − ṗ)) / m.  State (qx, qy, qvx, qvy, px, py, pvx, pvy);
the pen is p.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.interfaces import Dynamics


class DampedSpring(Dynamics):
    name = "damped_spring"
    state_names = ("qx", "qy", "qvx", "qvy", "px", "py", "pvx", "pvy")
    pen_index = (4, 5)
    pen_velocity_index = (6, 7)
    renamed_params: ClassVar[dict[str, str]] = {"max_accel": "max_acceleration"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        mass: float = Field(1.0, gt=0, description="drawing mass m, kg")
        stiffness: float = Field(20.0, gt=0, description="spring constant k, N/m")
        damping: float = Field(1.0, ge=0, description="spring damping c, N·s/m")
        max_acceleration: float = Field(1.0, gt=0, description="bound on |u| (q̈), m/s²")

    @property
    def u_max(self) -> float:
        return self.params.max_acceleration

    def _A(self) -> np.ndarray:
        k, c, m = self.params.stiffness, self.params.damping, self.params.mass
        A = np.zeros((8, 8))
        A[0, 2] = A[1, 3] = 1.0
        A[4, 6] = A[5, 7] = 1.0
        for a in (0, 1):
            # p̈ = (k (q − p) + c (q̇ − ṗ)) / m
            A[6 + a, 0 + a] = k / m
            A[6 + a, 4 + a] = -k / m
            A[6 + a, 2 + a] = c / m
            A[6 + a, 6 + a] = -c / m
        return A

    def f(self, x, u):
        x = np.asarray(x, dtype=float)
        return self._A() @ x + self.dfdu(x, u) @ np.asarray(u, dtype=float)

    def dfdx(self, x, u):
        return self._A()

    def dfdu(self, x, u):
        B = np.zeros((8, 2))
        B[2, 0] = B[3, 1] = 1.0
        return B

    def linear_model(self):
        return self._A(), self.dfdu(None, None)

    def initial_state(self, pen_xy):
        p = np.asarray(pen_xy, dtype=float)
        return np.concatenate([p, np.zeros(2), p, np.zeros(2)])
