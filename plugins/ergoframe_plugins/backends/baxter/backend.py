"""The ``baxter`` backend: a planned canvas path → a solved, timed, jerk-limited joint stream.

:class:`BaxterPipeline` is everything up to the wire and knows no transport, so a
simulator backend can reuse it unchanged: ``solve`` (IK, reachability, timing of the full
motion), ``stream`` (Ruckig at the control rate, safe stop) and ``evaluate`` (forward
kinematics of what was streamed against the plan).
"""
from __future__ import annotations

import signal
from typing import Any, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ergoframe import registry
from ergoframe.errors import ErgoframeError, PlanningError
from ergoframe.interfaces import Backend, Execution

from .kinematics import JOINTS, ArmModel, urdf_limits
from .board import Board
from .planning import PHASES, Motion, pen_lift_segment, plan_motion, smooth_path
from .stream import StopRequest, Streamer, StreamResult, stop_on_signals
from .timing import Limits

__all__ = ["BaxterBackend", "BaxterPipeline", "BaxterParams", "StreamStopped"]

Vec3 = tuple[float, float, float]
Vec7 = tuple[float, float, float, float, float, float, float]
PATH_SEARCH_SECONDS = 0.1  # tracking error: the tip is matched to the plan within ± this of its time
MIN_PATH_SEARCH = 5  # … and at least this many plan samples either side


class StreamStopped(ErgoframeError):
    """The stream was stopped safely (signal or transport failure); no run is written."""

    def __init__(self, msg: str, reason: str, result: StreamResult | None = None):
        super().__init__(msg)
        self.reason, self.result = reason, result
        # Shell convention for a process ended by a signal: 128 + its number.
        sig = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}.get(reason)
        self.exit_code = 128 + int(sig) if sig is not None else 1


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


class PluginRef(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = "file"
    params: dict[str, Any] = Field(default_factory=dict)


class BaxterParams(BaseModel):
    """The baxter backend's profile parameters (``backend: {name: baxter, params: …}``)."""

    model_config = ConfigDict(extra="forbid")
    arm: Literal["right", "left"] = "right"
    board: BoardParams = Field(default_factory=BoardParams)
    pen_length: float = Field(0.12, gt=0, le=0.5, description="pen tip past <arm>_gripper along its z, m")
    pen_lift: float = Field(0.03, gt=0, le=0.3, description="pen-up height above the board, m")
    pen_speed: float = Field(0.05, gt=0, le=0.5, description="speed of pen-down and lift moves, m/s")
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
    transport: PluginRef = Field(default_factory=PluginRef)

    @field_validator("max_acceleration", "max_jerk", "max_velocity")
    @classmethod
    def _seven_positive(cls, v):
        if v is None:
            return v
        if len(v) != 7:
            raise ValueError(f"needs 7 values (one per joint {', '.join(JOINTS)}), got {len(v)}")
        bad = [f"{JOINTS[i]} = {x:g}" for i, x in enumerate(v) if not (np.isfinite(x) and x > 0)]
        if bad:
            raise ValueError(f"every value must be a number > 0; got {', '.join(bad)}")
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


class BaxterPipeline:
    """Plan → joint motion → stream → evaluation, independent of where the commands go."""

    def __init__(self, params: BaxterParams):
        self.p = params
        lo, hi, vel, acc, jerk = params.limits_arrays()
        self.limits = Limits(lo, hi, vel, acc, jerk)
        self.arm = ArmModel(params.arm, params.pen_length, lo, hi)
        self.dt = 1.0 / params.control_rate

    @property
    def joint_names(self) -> list[str]:
        return list(self.arm.joint_names)

    def board(self, size: tuple[float, float]) -> Board:
        b = self.p.board
        return Board.from_center(b.center, b.normal, b.up, size)

    def solve(self, t: np.ndarray, xy: np.ndarray, size: tuple[float, float]) -> Motion:
        """The whole motion, every point solved and timed; PlanningError if any is not."""
        t = np.asarray(t, float)
        xy = np.asarray(xy, float)
        if len(t) < 2:
            raise PlanningError("the plan has fewer than two samples; nothing to draw")
        h = float(np.median(np.diff(t)))
        smooth = smooth_path(xy, h, self.p.smoothing)
        board = self.board(size)
        motion = plan_motion(self.arm, board, self.limits, t, smooth, start=np.array(self.p.start_posture),
                             dt=self.dt, pen_lift=self.p.pen_lift, pen_speed=self.p.pen_speed,
                             max_joint_step=self.p.max_joint_step)
        motion.info["smoothing_max_mm"] = float(np.linalg.norm(smooth - xy, axis=1).max() * 1e3)
        return motion

    def stream(self, motion: Motion, send=None, stop: StopRequest | None = None,
               realtime: bool = False) -> StreamResult:
        """Stream through Ruckig; ``send(tick, t, q, qd, qdd, phase)`` puts a command on the wire."""
        streamer = Streamer(self.limits, self.dt, self.p.lookahead)

        def lift(q):
            return pen_lift_segment(self.arm, motion.board, self.limits, q, self.p.pen_lift, self.p.pen_speed, self.dt)

        return streamer.run(motion.stacked(), send=send, stop=stop, lift=lift, realtime=realtime)

    def evaluate(self, res: StreamResult, motion: Motion, t: np.ndarray, xy: np.ndarray) -> dict[str, Any]:
        """Forward kinematics of the streamed joints against the planned (unsmoothed) path."""
        d = res.phase_mask("draw")
        P, _ = self.arm.fk_many(res.q[d])
        cxy, height = motion.board.canvas(P)
        s = res.s[d]
        plan3 = motion.board.points(xy)
        at = motion.board.points(np.c_[np.interp(s, t, xy[:, 0]), np.interp(s, t, xy[:, 1])])
        e_time = np.linalg.norm(P - at, axis=1)
        # The tip is searched for within ±PATH_SEARCH_SECONDS of plan around where the timing
        # puts it (the timing error is a few ms; a wider window can find a crossing stroke).
        h = float(np.median(np.diff(t))) if len(t) > 1 else PATH_SEARCH_SECONDS
        window = max(MIN_PATH_SEARCH, int(np.ceil(PATH_SEARCH_SECONDS / max(h, 1e-6))))
        e_path = _distance_to_path(P, plan3, np.searchsorted(t, s), window)
        lim = self.limits
        usage = {name: float(np.max(np.abs(arr) / bound)) if len(arr) else 0.0 for name, arr, bound in
                 (("velocity", res.qd, lim.velocity), ("acceleration", res.qdd, lim.acceleration),
                  ("jerk", res.jerk, lim.jerk))}
        margins = np.minimum(res.q - lim.lower, lim.upper - res.q).min(axis=0)
        return {
            "t": res.t[d], "xy": cxy, "height": height, "s": s,
            "tracking_rms_mm": float(np.sqrt(np.mean(e_path ** 2)) * 1e3) if len(e_path) else 0.0,
            "tracking_max_mm": float(e_path.max() * 1e3) if len(e_path) else 0.0,
            "timing_rms_mm": float(np.sqrt(np.mean(e_time ** 2)) * 1e3) if len(e_time) else 0.0,
            "timing_max_mm": float(e_time.max() * 1e3) if len(e_time) else 0.0,
            "pen_height_max_mm": float(np.abs(height).max() * 1e3) if len(height) else 0.0,
            "limit_usage": usage,
            "min_joint_margin_rad": float(margins.min()),
            "min_joint_margin_joint": self.joint_names[int(np.argmin(margins))],
        }


def motion_summary(motion: Motion, ev: dict[str, Any], res: StreamResult) -> dict[str, Any]:
    """What every run driven by this pipeline reports about its motion, real or simulated."""
    return {
        "smoothing_max_mm": motion.info["smoothing_max_mm"],
        "time_scale": motion.info["time_scale"],
        "slowed_fraction": motion.info["slowed_fraction"],
        "min_joint_margin_rad": ev["min_joint_margin_rad"],
        "min_joint_margin_joint": ev["min_joint_margin_joint"],
        "board_pose": motion.board.T.tolist(),
        "phase_seconds": motion.info["phase_seconds"],
        "stream_seconds": float(res.t[-1]),
    }


def _distance_to_path(P: np.ndarray, path: np.ndarray, idx: np.ndarray, window: int = 40,
                      chunk: int = 8192) -> np.ndarray:
    """Distance of each point to the polyline ``path`` near its planned index (± window),
    ``chunk`` points at a time so memory stays bounded on long drawings."""
    n = len(path)
    out = np.zeros(len(P))
    offs = np.arange(-window, window)
    for c0 in range(0, len(P), chunk):
        Pc = P[c0:c0 + chunk]
        i0 = np.clip(idx[c0:c0 + chunk, None] + offs[None, :], 0, n - 2)
        a, b = path[i0], path[i0 + 1]
        ab = b - a
        u = np.clip(np.einsum("kij,kij->ki", Pc[:, None, :] - a, ab)
                    / np.maximum(np.einsum("kij,kij->ki", ab, ab), 1e-18), 0.0, 1.0)
        out[c0:c0 + chunk] = np.linalg.norm(a + u[..., None] * ab - Pc[:, None, :], axis=2).min(axis=1)
    return out


class BaxterBackend(Backend):
    """Baxter drawing on a vertical board: see docs/baxter.md."""

    name = "baxter"
    Params = BaxterParams

    def __init__(self, _where: str = "", **params: Any):
        super().__init__(_where, **params)
        tp = self.params.transport
        cls = registry.load("transport", tp.name)
        self.transport = cls(_where=f"{_where}.transport.params" if _where else "transport.params", **tp.params)

    def pipeline(self) -> BaxterPipeline:
        return BaxterPipeline(self.params)

    def execute(self, plan, job, run_dir):
        if plan.pen_down is not None and not np.asarray(plan.pen_down, bool).all():
            raise PlanningError("the baxter backend draws one continuous stroke; this plan lifts the pen "
                                "(pen_down has False samples), which it does not support yet")
        pipe = self.pipeline()
        t, xy = np.asarray(plan.t, float), np.asarray(plan.pen, float)
        motion = pipe.solve(t, xy, job.size)  # everything is solved before anything moves

        tr = self.transport
        names = pipe.joint_names
        tr.open(names, self.params.control_rate, run_dir)
        stop = StopRequest()

        def send(k, tk, q, qd, qdd, phase):
            tr.send({"seq": k, "time": round(tk, 6), "mode": "position", "names": names,
                     "positions": q.tolist(), "velocities": qd.tolist(), "accelerations": qdd.tolist(),
                     "phase": PHASES[phase]})

        try:
            with stop_on_signals(stop):
                res = pipe.stream(motion, send=send, stop=stop, realtime=tr.paced)
        finally:
            tr.close()
        if res.stopped:
            raise StreamStopped(
                f"stopped by {res.stopped} at t = {res.t[res.stop_tick]:.2f} s of the stream: the arm decelerated "
                f"to standstill and lifted the pen; {len(res.t)} commands sent, no run directory written",
                res.stopped, res)

        ev = pipe.evaluate(res, motion, t, xy)
        cols = {"t": res.t}
        for j, n in enumerate(names):
            cols[n] = res.q[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_vel"] = res.qd[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_acc"] = res.qdd[:, j]
        cols["phase"] = res.phase.astype(float)
        run_dir.write_csv("joints.csv", cols)

        t_draw = ev["t"] - ev["t"][0]
        summary = {
            "arm": self.params.arm,
            "control_rate": self.params.control_rate,
            "tracking_rms_mm": ev["tracking_rms_mm"],
            "tracking_max_mm": ev["tracking_max_mm"],
            "timing_rms_mm": ev["timing_rms_mm"],
            "timing_max_mm": ev["timing_max_mm"],
            "pen_height_max_mm": ev["pen_height_max_mm"],
            "limit_usage": ev["limit_usage"],
            **motion_summary(motion, ev, res),
            "board_pose_note": "maps canvas (x, y, height above the board) to the base frame",
            "phases": list(PHASES),
            "transport": tr.summary(),
        }
        return Execution(t=t_draw, xy=ev["xy"], columns={"plan_t": ev["s"], "height": ev["height"]},
                         summary=summary)
