"""The arm_sim backend's profile parameters: the arm backend's (same robot, board, limits,
stream) plus the simulation's and the camera's."""
from __future__ import annotations

import numpy as np
from typing import Optional

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..arm.params import ArmParams, Vec3, baxter_params

__all__ = ["ArmSimParams", "BaxterSimParams", "CameraParams", "MIN_PHYSICS_RATE"]

MIN_PHYSICS_RATE = 240.0  # Hz: below this PyBullet's contacts and servos get coarse


class CameraParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    eye: Optional[Vec3] = Field(None, description="camera position, base frame, m (null: in front of the "
                                "board, on the side that sees most of it past the arm; view.py)")
    target: Optional[Vec3] = Field(None, description="point the camera looks at, base frame, m (null: the board centre)")
    up: Vec3 = Field((0.0, 0.0, 1.0), description="camera up direction")
    fov: float = Field(38.0, gt=5.0, lt=150.0, description="vertical field of view, degrees")
    width: int = Field(640, ge=64, le=2048, description="camera.png width, px")
    height: int = Field(480, ge=48, le=2048, description="camera.png height, px")
    frame_width: int = Field(320, ge=64, le=1280, description="animation frame width, px (height keeps the aspect)")


class ArmSimParams(ArmParams):
    """The arm backend's parameters (same robot, board, limits, stream) plus the simulation's.

    There is no transport: the simulation is where the commands go.
    """

    transport: None = Field(None, description="not used: the simulation receives the commands")
    gui: bool = Field(False, description="open PyBullet's window (needs a display) and stream in real time")
    realtime: bool = Field(False, description="pace the simulation at the control rate, as a robot would, also "
                           "without the window (to watch it live, or to stop it mid-stream)")
    physics_substeps: int = Field(3, ge=1, le=50, description="physics steps per control tick; "
                                  "physics rate = control_rate × substeps, at least 240 Hz")
    solver_iterations: int = Field(10, ge=1, le=500,
                                   description="PyBullet's constraint-solver iterations per physics step (its "
                                   "default 50 gives the same tracking, contact and ink here at ~1.3× the cost)")
    position_gain: float = Field(1.0, gt=0.0, le=1.0, description="PyBullet positionGain (1 tracks to ~0.1 mm)")
    velocity_gain: float = Field(1.0, ge=0.0, le=1.0, description="PyBullet velocityGain")
    gravity: bool = Field(True, description="simulate gravity (the servos hold the arm against it)")
    ink_reach: float = Field(0.001, gt=0.0, le=0.01, description="the tip inks within this distance of the board, m")
    press_depth: float = Field(0.0005, ge=-0.05, le=0.005,
                               description="the simulated board surface lies this far in front of the planned "
                               "plane, m (negative: behind it, a board measured too close)")
    ink_width: Optional[float] = Field(None, gt=0.0, le=0.02,
                                       description="width of the line the simulated pen leaves, m (None: the "
                                       "profile's pen.width); another value simulates a pen the profile "
                                       "describes wrongly, which only feedback from the drawing can notice")
    tip_stiffness: float = Field(4000.0, gt=0.0, description="contact stiffness of the felt tip, N/m")
    tip_damping: float = Field(90.0, ge=0.0, description="contact damping of the felt tip, N·s/m")
    board_margin: float = Field(0.05, ge=0.0, le=1.0, description="board beyond the drawing area on each side, m")
    board_thickness: float = Field(0.02, gt=0.0, le=0.2, description="m")
    max_contact_force: float = Field(10.0, gt=0.0, description="pen force above this is reported, N")
    max_off_board: float = Field(0.03, ge=0.0, le=1.0,
                                 description="share of the drawing time the pen may be off the board before a warning")
    frames: int = Field(0, ge=0, le=2000, description="animation.gif frames over the whole motion (0: none)")
    camera: CameraParams = Field(default_factory=CameraParams)

    @model_validator(mode="after")
    def _physics_rate(self):
        rate = self.control_rate * self.physics_substeps
        if rate < MIN_PHYSICS_RATE - 1e-9:
            need = int(np.ceil(MIN_PHYSICS_RATE / self.control_rate))
            raise ValueError(f"physics rate control_rate × physics_substeps = {rate:g} Hz is below "
                             f"{MIN_PHYSICS_RATE:g} Hz; use physics_substeps ≥ {need}")
        return self


BAXTER_CAMERA = {"eye": (0.05, -1.15, 0.62), "target": (0.74, -0.66, 0.25), "fov": 38.0}  # beside the right arm


class BaxterSimParams(ArmSimParams):
    """The deprecated ``baxter_sim`` backend's parameters: ``arm`` and ``pen_length`` stand for
    Baxter's URDF facts (as for ``baxter``), and the camera defaults to the one beside the right arm."""

    @model_validator(mode="before")
    @classmethod
    def _baxter(cls, data):
        d = baxter_params(data)
        if isinstance(d, dict):
            d["camera"] = {**BAXTER_CAMERA, **dict(d.get("camera") or {})}
        return d
