"""The arm backend's profile parameters (``backend: {name: arm, params: …}``): every fact about
the robot (URDF, frames, moving joints, pen mount, limits, board, start posture), checked
against the URDF when a profile is loaded, each error reported against its field."""
from __future__ import annotations

from typing import Any, ClassVar, Literal, Optional

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from ergoframe.interfaces import PluginRef

from .kinematics import Chain, ChainError, chain, check_frame, resolve_urdf, urdf_limits

__all__ = ["ArmParams", "BaxterParams", "baxter_arm", "baxter_chain", "BoardParams", "PenMount", "TransportRef", "Vec3", "Vec7", "BAXTER_JOINTS"]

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


class PenMount(BaseModel):
    model_config = ConfigDict(extra="forbid")
    offset: Vec3 = Field((0.0, 0.0, 0.12), description="pen tip in the tip (flange) frame, m")
    axis: Vec3 = Field((0.0, 0.0, 1.0), description="pen axis in the tip frame, from the flange toward the tip")

    @field_validator("axis")
    @classmethod
    def _unit(cls, v):
        n = float(np.linalg.norm(v))
        if not np.isfinite(n) or n < 1e-9:
            raise ValueError(f"the pen axis must be a non-zero vector, got {v}")
        return tuple(float(x) / n for x in v)


def _n(info: ValidationInfo) -> list[str] | None:
    """The moving joints, when their chain validated (None: the URDF, a frame or the joints
    already failed, and that error is the one to report)."""
    d = info.data
    return d.get("joints") if all(k in d for k in ("urdf", "base_frame", "tip_frame", "joints")) else None


class ArmParams(BaseModel):
    """The arm backend's profile parameters (``backend: {name: arm, params: …}``): docs/arms.md."""

    model_config = ConfigDict(extra="forbid")
    urdf: str = Field(description="example-robot-data robot name (the URDF file stem: panda, ur5_robot, xarm7, "
                      "so100, baxter, …) or a path to a URDF file")
    base_frame: Optional[str] = Field(None, description="link the board pose and camera are given in "
                                      "(default: the URDF's root link)")
    tip_frame: str = Field(description="link the pen is mounted on (the flange)")
    joints: list[str] = Field(description="the 5 to 7 moving joints, base to tip; every other joint is held "
                              "at its neutral position")
    pen_mount: PenMount = Field(default_factory=PenMount)
    board: BoardParams = Field(description="the board pose in the base frame (ergoframe place suggests one)")
    pen_lift: float = Field(0.03, gt=0, le=0.3, description="pen-up height above the board, m")
    # Not `pen_speed`: that is the drawing speed (docs/glossary.md); this is the pen's straight
    # moves to and off the board.
    approach_speed: float = Field(0.05, gt=0, le=0.5, description="speed of the pen's approaches (pen-down) "
                                  "and lifts, normal to the board, m/s")
    position_limits: Optional[list[tuple[float, float]]] = Field(
        None, description="one [lower, upper] per joint, rad (m), narrowing the URDF's")
    max_velocity: Optional[list[float]] = Field(None, description="per joint, narrowing the URDF's "
                                                "(needed where the URDF gives none)")
    max_acceleration: list[float] = Field(description="per joint, rad/s² (URDFs carry none)")
    max_jerk: list[float] = Field(description="per joint, rad/s³")
    control_rate: float = Field(100.0, ge=5.0, le=1000.0, description="command rate, Hz")
    lookahead: float = Field(0.02, ge=0.0, le=1.0, description="how far ahead Ruckig's target lies, s")
    smoothing: float = Field(0.01, ge=0.0, le=0.2, description="σ of the Gaussian that removes chatter, s")
    max_joint_step: float = Field(0.2, gt=0, description="largest joint change between path samples, rad")
    start_posture: Optional[list[float]] = Field(
        None, description="joint angles at start and end, rad; null: found by IK with the pen "
        "start_distance in front of the board centre, pointing at it")
    start_distance: float = Field(0.15, gt=0.0, le=1.0, description="pen tip to board centre in the "
                                  "start posture found when start_posture is null, m")
    transport: TransportRef = Field(default_factory=TransportRef)

    @field_validator("urdf")
    @classmethod
    def _urdf(cls, v):
        resolve_urdf(v)  # ChainError (a ValueError) names what is wrong
        return v

    @field_validator("base_frame")
    @classmethod
    def _base(cls, v, info: ValidationInfo):
        if v is not None and "urdf" in info.data:
            check_frame(info.data["urdf"], v, "base_frame")
        return v

    @field_validator("tip_frame")
    @classmethod
    def _tip(cls, v, info: ValidationInfo):
        if "urdf" in info.data:
            check_frame(info.data["urdf"], v, "tip_frame")
        return v

    @field_validator("joints")
    @classmethod
    def _joints(cls, v, info: ValidationInfo):
        d = info.data
        if "urdf" in d and "tip_frame" in d and "base_frame" in d:
            chain(d["urdf"], d["base_frame"], d["tip_frame"], tuple(v))
        return v

    @field_validator("max_acceleration", "max_jerk", "max_velocity")
    @classmethod
    def _per_joint(cls, v, info: ValidationInfo):
        names = _n(info)
        if v is None or names is None:
            return v
        if len(v) != len(names):
            raise ValueError(f"needs {len(names)} values (one per joint {', '.join(names)}), got {len(v)}")
        lo, hi = LIMIT_RANGES[info.field_name]
        bad = [f"{names[i]} = {x:g}" for i, x in enumerate(v) if not (np.isfinite(x) and lo <= x <= hi)]
        if bad:
            raise ValueError(f"every value must be a number from {lo:g} to {hi:g}; got {', '.join(bad)}")
        if info.field_name == "max_velocity":
            vel = urdf_limits(cls._chain_of(info.data))["velocity"]
            for i, x in enumerate(v):
                if vel[i] > 0 and x > vel[i] + 1e-9:
                    raise ValueError(f"{names[i]}: may only narrow the URDF's {vel[i]:g} rad/s; got {x:g}")
        return v

    @field_validator("position_limits")
    @classmethod
    def _positions(cls, v, info: ValidationInfo):
        names = _n(info)
        if v is None or names is None:
            return v
        if len(v) != len(names):
            raise ValueError(f"needs {len(names)} [lower, upper] pairs (one per joint), got {len(v)}")
        lim = urdf_limits(cls._chain_of(info.data))
        lo, hi = lim["lower"], lim["upper"]
        for i, (a, b) in enumerate(v):
            if not (lo[i] - 1e-9 <= a < b <= hi[i] + 1e-9):
                raise ValueError(f"{names[i]} must satisfy {lo[i]:.3f} ≤ lower < upper ≤ {hi[i]:.3f} "
                                 f"(the URDF's); got [{a:g}, {b:g}]")
        return v

    @field_validator("start_posture")
    @classmethod
    def _start(cls, v, info: ValidationInfo):
        names = _n(info)
        if v is None or names is None:
            return v
        if len(v) != len(names):
            raise ValueError(f"needs {len(names)} values (one per joint {', '.join(names)}), got {len(v)}")
        lim = urdf_limits(cls._chain_of(info.data))
        lo, hi = lim["lower"], lim["upper"]
        if info.data.get("position_limits") is not None:
            lo, hi = np.array(info.data["position_limits"]).T
        for i, q in enumerate(v):
            if not lo[i] <= q <= hi[i]:
                raise ValueError(f"{names[i]} = {q:g} rad is outside its limits [{lo[i]:.3f}, {hi[i]:.3f}]")
        return v

    @staticmethod
    def _chain_of(d: dict[str, Any]) -> Chain:
        return chain(d["urdf"], d["base_frame"], d["tip_frame"], tuple(d["joints"]))

    @model_validator(mode="after")
    def _against_urdf(self):
        ch = self.chain()
        lim = urdf_limits(ch)
        if self.max_velocity is None and (lim["velocity"] <= 0).any():
            none = [j for j, v in zip(ch.joints, lim["velocity"]) if v <= 0]
            raise ValueError(f"max_velocity is needed: the URDF gives no velocity limit for {', '.join(none)}")
        return self

    def chain(self) -> Chain:
        return chain(self.urdf, self.base_frame, self.tip_frame, tuple(self.joints))

    @property
    def robot_label(self) -> str:
        return Path(self.urdf).stem

    def limits_arrays(self):
        lim = urdf_limits(self.chain())
        lo, hi = lim["lower"].copy(), lim["upper"].copy()
        if self.position_limits is not None:
            lo, hi = np.array([p[0] for p in self.position_limits]), np.array([p[1] for p in self.position_limits])
        vel = np.array(self.max_velocity) if self.max_velocity is not None else lim["velocity"].copy()
        return lo, hi, vel, np.array(self.max_acceleration, float), np.array(self.max_jerk, float)


# -- Baxter, the robot this backend was first written for ------------------------------------
BAXTER_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
BAXTER_DEFAULTS: dict[str, Any] = {
    "board": {"center": (0.82, -0.70, 0.25), "normal": (-1.0, 0.0, 0.0), "up": (0.0, 0.0, 1.0)},
    "max_acceleration": [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0],
    "max_jerk": [150.0, 150.0, 150.0, 150.0, 300.0, 300.0, 300.0],
    "start_posture": [-1.01, -0.69, 0.56, 2.13, -1.50, -1.13, -0.17],
}


def baxter_params(data: Any) -> Any:
    """The old ``baxter`` backend's parameters (``arm: right|left``, ``pen_length``) as the arm
    backend's: the URDF, frames, joints and pen mount of that Baxter arm, its limits."""
    if not isinstance(data, dict):
        return data
    d = dict(data)
    side = d.pop("arm", "right")
    if side not in ("right", "left"):
        raise ValueError(f"arm must be 'right' or 'left', got {side!r}")
    length = d.pop("pen_length", 0.12)
    if not (isinstance(length, (int, float)) and 0 < length <= 0.5):
        raise ValueError(f"pen_length must be a length from 0 to 0.5 m (past <arm>_gripper), got {length!r}")
    d.setdefault("urdf", "baxter")
    d.setdefault("base_frame", "base")
    d.setdefault("tip_frame", f"{side}_gripper")
    d.setdefault("joints", [f"{side}_{j}" for j in BAXTER_JOINTS])
    d.setdefault("pen_mount", {"offset": (0.0, 0.0, length), "axis": (0.0, 0.0, 1.0)})
    for k, v in BAXTER_DEFAULTS.items():
        d.setdefault(k, v)
    return d


class BaxterParams(ArmParams):
    """The deprecated ``baxter`` backend's parameters: ``arm`` (right or left) and
    ``pen_length`` (past ``<arm>_gripper`` along its z) stand for the URDF facts."""

    @model_validator(mode="before")
    @classmethod
    def _baxter(cls, data):
        return baxter_params(data)


def baxter_chain(side: str = "right") -> Chain:
    """One Baxter arm's chain (base to ``<side>_gripper``)."""
    return chain("baxter", "base", f"{side}_gripper", tuple(f"{side}_{j}" for j in BAXTER_JOINTS))


def baxter_arm(side: str = "right", pen_length: float = 0.1, lower=None, upper=None):
    """One Baxter arm with a pen ``pen_length`` past ``<side>_gripper`` along its z."""
    from .kinematics import ArmModel  # noqa: PLC0415

    return ArmModel(baxter_chain(side), (0.0, 0.0, pen_length), (0.0, 0.0, 1.0), lower, upper)
