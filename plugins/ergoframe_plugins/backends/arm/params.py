"""The baxter backend's profile parameters (``backend: {name: baxter, params: …}``), checked
against the URDF's limits when a profile is loaded."""
from __future__ import annotations

from typing import ClassVar, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from ergoframe.interfaces import PluginRef

from .kinematics import JOINTS, urdf_limits

__all__ = ["BaxterParams", "BoardParams", "TransportRef", "Vec3", "Vec7"]

Vec3 = tuple[float, float, float]
Vec7 = tuple[float, float, float, float, float, float, float]

# Physically sensible per-joint limits (Baxter's own: ≈ 2–4 rad/s, a few rad/s², no published
# jerk). Beyond them the timing is no longer a drawing: an acceleration far above the jerk
# limit asks for a smoothing window of days (and gigabytes of samples), one far below for hours.
LIMIT_RANGES = {"max_velocity": (0.01, 10.0), "max_acceleration": (0.01, 100.0), "max_jerk": (1.0, 10_000.0)}


class BoardParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    center: Vec3 = Field((0.82, -0.70, 0.25), description="centre of the drawing area, base frame, m")
    normal: Vec3 = Field((-1.0, 0.0, 0.0), description="board normal pointing out of the board, toward the robot")
    up: Vec3 = Field((0.0, 0.0, 1.0), description="the canvas's up direction, perpendicular to the normal")

    @model_validator(mode="after")
    def _frame(self):
        n, u = np.array(self.normal), np.array(self.up)
        if np.linalg.norm(n) < 1e-9 or np.linalg.norm(u) < 1e-9:
            raise ValueError(f"board normal and up must be non-zero vectors; got normal {self.normal}, up {self.up}")
        c = abs(n @ u) / (np.linalg.norm(n) * np.linalg.norm(u))
        if c > np.sin(np.radians(1.0)):
            raise ValueError(f"board up must be perpendicular to the normal (they are "
                             f"{np.degrees(np.arccos(min(c, 1.0))):.1f}° apart, not 90°)")
        return self


class TransportRef(PluginRef):
    """The transport choice: checked against that transport's Params when the profile loads."""

    kind: ClassVar[str] = "transport"
    name: str = "file"


class BaxterParams(BaseModel):
    """The baxter backend's profile parameters (``backend: {name: baxter, params: …}``)."""

    model_config = ConfigDict(extra="forbid")
    arm: Literal["right", "left"] = "right"
    board: BoardParams = Field(default_factory=BoardParams)
    pen_length: float = Field(0.12, gt=0, le=0.5, description="pen tip past <arm>_gripper along its z, m")
    pen_lift: float = Field(0.03, gt=0, le=0.3, description="pen-up height above the board, m")
    # Not `pen_speed`: that is the drawing speed (docs/glossary.md); this is the pen's straight
    # moves to and off the board.
    approach_speed: float = Field(0.05, gt=0, le=0.5, description="speed of the pen's approaches (pen-down) "
                                  "and lifts, normal to the board, m/s")
    position_limits: Optional[list[tuple[float, float]]] = Field(
        None, description="7 × [lower, upper] rad, narrowing the URDF's (s0 … w2)")
    max_velocity: Optional[list[float]] = Field(None, description="7 rad/s, narrowing the URDF's")
    max_acceleration: list[float] = Field([4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0], description="7 rad/s²")
    max_jerk: list[float] = Field([150.0, 150.0, 150.0, 150.0, 300.0, 300.0, 300.0], description="7 rad/s³")
    control_rate: float = Field(100.0, ge=5.0, le=1000.0, description="command rate, Hz (Baxter needs > 5)")
    lookahead: float = Field(0.02, ge=0.0, le=1.0, description="how far ahead Ruckig's target lies, s")
    smoothing: float = Field(0.01, ge=0.0, le=0.2, description="σ of the Gaussian that removes chatter, s")
    max_joint_step: float = Field(0.2, gt=0, description="largest joint change between path samples, rad")
    start_posture: Vec7 = Field((-1.01, -0.69, 0.56, 2.13, -1.50, -1.13, -0.17),
                                description="joint angles s0 … w2 at start and end, rad")
    transport: TransportRef = Field(default_factory=TransportRef)

    @field_validator("max_acceleration", "max_jerk", "max_velocity")
    @classmethod
    def _seven_positive(cls, v, info: ValidationInfo):
        if v is None:
            return v
        if len(v) != 7:
            raise ValueError(f"needs 7 values (one per joint {', '.join(JOINTS)}), got {len(v)}")
        lo, hi = LIMIT_RANGES[info.field_name]
        bad = [f"{JOINTS[i]} = {x:g}" for i, x in enumerate(v) if not (np.isfinite(x) and lo <= x <= hi)]
        if bad:
            raise ValueError(f"every value must be a number from {lo:g} to {hi:g}; got {', '.join(bad)}")
        return v

    @model_validator(mode="after")
    def _against_urdf(self):
        lim = urdf_limits(self.arm)
        lo, hi, vel = lim["lower"], lim["upper"], lim["velocity"]
        if self.position_limits is not None:
            if len(self.position_limits) != 7:
                raise ValueError(f"position_limits needs 7 [lower, upper] pairs, got {len(self.position_limits)}")
            for i, (a, b) in enumerate(self.position_limits):
                if not (lo[i] - 1e-9 <= a < b <= hi[i] + 1e-9):
                    raise ValueError(f"position_limits for {self.arm}_{JOINTS[i]} must satisfy "
                                     f"{lo[i]:.3f} ≤ lower < upper ≤ {hi[i]:.3f} (the URDF's); got [{a:g}, {b:g}]")
        if self.max_velocity is not None:
            for i, v in enumerate(self.max_velocity):
                if v > vel[i] + 1e-9:
                    raise ValueError(f"max_velocity for {self.arm}_{JOINTS[i]} may only narrow the URDF's "
                                     f"{vel[i]:g} rad/s; got {v:g}")
        plo, phi = self.limits_arrays()[:2]
        for i, q in enumerate(self.start_posture):
            if not plo[i] <= q <= phi[i]:
                raise ValueError(f"start_posture {self.arm}_{JOINTS[i]} = {q:g} rad is outside its limits "
                                 f"[{plo[i]:.3f}, {phi[i]:.3f}]")
        return self

    def limits_arrays(self):
        lim = urdf_limits(self.arm)
        lo, hi = lim["lower"].copy(), lim["upper"].copy()
        if self.position_limits is not None:
            lo, hi = np.array([p[0] for p in self.position_limits]), np.array([p[1] for p in self.position_limits])
        vel = np.array(self.max_velocity) if self.max_velocity is not None else lim["velocity"].copy()
        return lo, hi, vel, np.array(self.max_acceleration, float), np.array(self.max_jerk, float)
