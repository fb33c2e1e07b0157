"""The full arm motion, solved before anything moves: approach, pen down, drawing, pen up, return.

Every segment is a joint path sampled along a path parameter ``s`` (for the drawing: canvas
time) and time-parametrised under the joint limits with one routine, :func:`parametrize`:
the drawing keeps its canvas timing (ds/dt = 1) wherever the limits allow and is slowed
locally where they do not; every segment starts and ends at rest. The result is a
reference at the control rate that the Ruckig stream follows.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ergoframe.errors import PlanningError

from .kinematics import ArmModel, IKFailure

__all__ = ["Board", "Limits", "Segment", "Motion", "parametrize", "plan_motion", "pen_lift_segment", "smooth_path"]

PHASES = ("approach", "pen_down", "draw", "pen_up", "return", "stop", "lift")
# Share of the limits the reference may use: the rest is Ruckig's room to absorb the
# reference's jerk without reaching a limit.
REF_MARGIN = 0.8
SMOOTH_S = 0.1  # seconds of path parameter over which the speed profile is smoothed
MAX_REPAIRS = 12
JERK_ALLOWANCE = 1.0


@dataclass(frozen=True)
class Board:
    """The drawing board in the robot's base frame.

    ``T`` maps canvas coordinates (x, y, height) to the base frame: its columns are the
    canvas x axis (right, seen from the robot), y axis (up), the board normal (toward the
    robot) and the canvas origin (the bottom-left corner of the drawing area).
    """

    T: np.ndarray
    size: tuple[float, float]

    @classmethod
    def from_center(cls, center, normal, up, size) -> "Board":
        n = np.asarray(normal, float)
        n = n / np.linalg.norm(n)
        u = np.asarray(up, float)
        u = u - n * (u @ n)
        u = u / np.linalg.norm(u)
        r = np.cross(u, n)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = r, u, n
        T[:3, 3] = np.asarray(center, float) - 0.5 * size[0] * r - 0.5 * size[1] * u
        return cls(T, (float(size[0]), float(size[1])))

    @property
    def normal(self) -> np.ndarray:
        return self.T[:3, 2]

    @property
    def axis(self) -> np.ndarray:
        """The pen axis: into the board."""
        return -self.T[:3, 2]

    def points(self, xy: np.ndarray, height: float | np.ndarray = 0.0) -> np.ndarray:
        xy = np.atleast_2d(np.asarray(xy, float))
        h = np.broadcast_to(np.asarray(height, float), (len(xy),))
        return self.T[:3, 3] + xy[:, :1] * self.T[:3, 0] + xy[:, 1:2] * self.T[:3, 1] + h[:, None] * self.T[:3, 2]

    def canvas(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Canvas (x, y) and height above the board of base-frame points."""
        d = np.atleast_2d(P) - self.T[:3, 3]
        return d @ self.T[:3, :2], d @ self.T[:3, 2]


@dataclass(frozen=True)
class Limits:
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


@dataclass
class Segment:
    """One phase of the motion at the control rate: joint state per tick, at rest at both ends.

    ``s`` is the path parameter per tick (canvas time for the drawing), ``sigma_min`` the
    smallest ds/dt the limits imposed (1 = never slowed).
    """

    phase: str
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    s: np.ndarray
    sigma_min: float = 1.0
    pen_down: bool = False

    def __len__(self) -> int:
        return len(self.q)


@dataclass
class Motion:
    segments: list[Segment]
    dt: float
    board: Board
    limits: Limits
    info: dict = field(default_factory=dict)

    def stacked(self) -> dict[str, np.ndarray]:
        """The whole reference: t, q, qd, qdd, phase index, s. Segments meet at rest; the
        shared sample is kept once."""
        parts = {k: [] for k in ("q", "qd", "qdd", "phase", "s")}
        for j, seg in enumerate(self.segments):
            sl = slice(0 if j == 0 else 1, None)
            parts["q"].append(seg.q[sl])
            parts["qd"].append(seg.qd[sl])
            parts["qdd"].append(seg.qdd[sl])
            parts["phase"].append(np.full(len(seg.q[sl]), PHASES.index(seg.phase)))
            parts["s"].append(seg.s[sl])
        out = {k: np.concatenate(v) for k, v in parts.items()}
        out["t"] = np.arange(len(out["q"])) * self.dt
        return out


# -- time parametrisation -----------------------------------------------------------------
def _moving(a: np.ndarray, w: int, how: str) -> np.ndarray:
    if w <= 1:
        return a
    pad = np.pad(a, (w // 2, w - 1 - w // 2), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, w)
    return win.min(axis=1) if how == "min" else win.mean(axis=1)


def _rest_to_rest(bound: np.ndarray, h: float, acc: float) -> np.ndarray:
    """Largest ds/dt ≤ bound with |d²s/dt²| ≤ acc, zero at both ends (forward-backward)."""
    v = np.minimum(bound, np.inf)
    v[0] = v[-1] = 0.0
    for i in range(1, len(v)):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2.0 * acc * h))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2.0 * acc * h))
    return v


def _hermite(x: np.ndarray, xk: np.ndarray, yk: np.ndarray, dk: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of yk (slopes dk) at x; yk may be (n,) or (n, d)."""
    i = np.clip(np.searchsorted(xk, x, side="right") - 1, 0, len(xk) - 2)
    hseg = xk[i + 1] - xk[i]
    u = (x - xk[i]) / hseg
    h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
    h01, h11 = -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
    if yk.ndim == 2:
        h00, h10, h01, h11, hseg = (a[:, None] for a in (h00, h10, h01, h11, hseg))
    return h00 * yk[i] + h10 * hseg * dk[i] + h01 * yk[i + 1] + h11 * hseg * dk[i + 1]


def parametrize(Q: np.ndarray, h: float, limits: Limits, dt: float, phase: str,
                max_rate: float = 1.0) -> Segment:
    """Time-parametrise the joint path Q (samples every ``h`` of path parameter s) at the
    control period ``dt``: ds/dt ≤ ``max_rate``, slowed where a joint would exceed
    REF_MARGIN of its velocity, acceleration or jerk limit, at rest at both ends."""
    Q = np.asarray(Q, float)
    if len(Q) < 2:
        Q = np.vstack([Q, Q])
    n = len(Q)
    if np.abs(Q - Q[0]).max() < 1e-12:  # nothing moves: one tick at rest
        z = np.zeros((2, Q.shape[1]))
        return Segment(phase, Q[[0, -1]].copy(), z, z.copy(), np.array([0.0, (n - 1) * h]))
    s_k = np.arange(n) * h
    V = np.gradient(Q, h, axis=0)
    A = np.gradient(V, h, axis=0)
    Jk = np.gradient(A, h, axis=0)
    vl, al, jl = (REF_MARGIN * x for x in (limits.velocity, limits.acceleration, limits.jerk))
    # Slowing by ds/dt = σ scales q̇ by σ, q̈ by σ² and the jerk by σ³. Half the acceleration
    # budget is kept for the changes of σ itself (q' s̈).
    ratio = np.max(np.maximum.reduce([np.abs(V) / vl, np.sqrt(np.abs(A) / (0.5 * al)),
                                      np.cbrt(np.abs(Jk) / jl)]), axis=1)
    bound = np.minimum(max_rate, 1.0 / np.maximum(ratio, 1e-12))
    vmax = np.max(np.abs(V), axis=0)
    acc = float(np.min(0.5 * al / np.maximum(vmax, 1e-9)))  # s̈ bound from q' s̈ ≤ al / 2
    w = max(1, int(round(SMOOTH_S / h)) | 1)
    for _ in range(MAX_REPAIRS):
        # Erode then average: a smooth profile that stays below the bound everywhere.
        sd = _rest_to_rest(_moving(_moving(bound, w, "min"), w, "mean"), h, acc)
        sd = _rest_to_rest(_moving(sd, w, "mean"), h, acc)
        seg = _sample(Q, V, s_k, sd, dt, phase)
        seg.sigma_min = float(np.min(sd[1:-1])) if n > 2 else 1.0
        # Checked on the sampled reference: REF_MARGIN of the velocity and acceleration
        # limits, the jerk limit except at the ends, where each segment starts from rest
        # with a small step in acceleration that Ruckig rounds off.
        jerk = np.gradient(seg.qdd, dt, axis=0)
        jerk[:3] = jerk[-3:] = 0.0
        over = np.max(np.maximum.reduce([np.abs(seg.qd) / (REF_MARGIN * limits.velocity),
                                         np.abs(seg.qdd) / (REF_MARGIN * limits.acceleration),
                                         np.abs(jerk) / (JERK_ALLOWANCE * limits.jerk)]), axis=1)
        if over.max() <= 1.0:
            return seg
        # Slow down around the ticks that overshoot and try again.
        bad = np.searchsorted(s_k, seg.s[over > 1.0])
        mask = np.zeros(n, bool)
        mask[np.clip(bad, 0, n - 1)] = True
        bound = np.where(_moving(mask.astype(float), 2 * w + 1, "mean") > 0, 0.8 * bound, bound)
    j = int(np.argmax(over))
    raise PlanningError(f"cannot time the {phase} motion within the joint limits (tick {j}); "
                        "lower the drawing speed or raise the acceleration limits")


def _sample(Q, V, s_k, sd, dt, phase) -> Segment:
    # Stream time at each knot: trapezoid rule on dt/ds = 1/ṡ.
    dtau = 2.0 * np.diff(s_k) / np.maximum(sd[:-1] + sd[1:], 1e-12)
    tau = np.concatenate([[0.0], np.cumsum(dtau)])
    ticks = int(np.ceil(tau[-1] / dt - 1e-9))
    tt = np.minimum(np.arange(ticks + 1) * dt, tau[-1])
    s = _hermite(tt, tau, s_k, sd)
    s = np.clip(np.maximum.accumulate(s), s_k[0], s_k[-1])
    q = _hermite(s, s_k, Q, V)
    q[-1] = Q[-1]
    qd = np.gradient(q, dt, axis=0)
    qdd = np.gradient(qd, dt, axis=0)
    qd[0] = qd[-1] = 0.0
    qdd[0] = qdd[-1] = 0.0
    return Segment(phase, q, qd, qdd, s)


def smooth_path(xy: np.ndarray, h: float, sigma: float) -> np.ndarray:
    """Zero-phase Gaussian smoothing (σ in seconds) of a pen path sampled every ``h``.

    A first-order ergodic controller chatters (the pen reverses every step along a
    switching line); no arm follows that, and on the board it is ink within the pen
    width. Ends are mirrored so the first and last points stay where they are.
    """
    if sigma <= 0 or len(xy) < 3:
        return np.asarray(xy, float).copy()
    r = sigma / h
    n = int(min(np.ceil(4 * r), len(xy) - 1))
    k = np.exp(-0.5 * (np.arange(-n, n + 1) / r) ** 2)
    k /= k.sum()
    pad = np.pad(xy, ((n, n), (0, 0)), mode="reflect", reflect_type="odd")
    return np.stack([np.convolve(pad[:, j], k, mode="valid") for j in range(xy.shape[1])], 1)


# -- the whole motion ---------------------------------------------------------------------
def _explain_ikfailure(exc: IKFailure, where: str, board: Board) -> PlanningError:
    joint = f"; {exc.joint}" if exc.joint else ""
    return PlanningError(
        f"{where} is out of reach of the arm (the pen tip misses it by {exc.residual_m * 1e3:.1f} mm{joint}): "
        "move the board (backend.params.board.center) closer to the shoulder or shrink the canvas")


def _line(arm: ArmModel, board: Board, xy, h0: float, h1: float, q0, speed: float, h: float, what: str):
    """IK along a straight pen move normal to the board from height h0 to h1 above xy."""
    n = max(2, int(np.ceil(abs(h1 - h0) / (speed * h))) + 1)
    heights = np.linspace(h0, h1, n)
    P = board.points(np.repeat(np.atleast_2d(xy), n, axis=0), heights)
    try:
        Q = arm.solve_path(P, board.axis, q0)
    except IKFailure as exc:
        raise _explain_ikfailure(exc, f"the {what} at canvas ({xy[0]:.3f}, {xy[1]:.3f}) m, "
                                      f"{heights[exc.index] * 1e3:.0f} mm off the board", board) from None
    return Q, (abs(h1 - h0) / max(n - 1, 1)) / speed


def _joint_move(q0, q1, limits: Limits, h: float) -> tuple[np.ndarray, float]:
    """A straight line in joint space; its nominal pace is the velocity limit."""
    d = np.asarray(q1) - np.asarray(q0)
    dur = float(np.max(np.abs(d) / limits.velocity))
    n = max(2, int(np.ceil(dur / h)) + 1)
    return np.asarray(q0) + np.linspace(0.0, 1.0, n)[:, None] * d, max(dur / (n - 1), 1e-6)


def _check_clearance(arm: ArmModel, board: Board, Q: np.ndarray, what: str, lift: float) -> None:
    """A joint-space move must keep the pen tip in front of the board plane."""
    P, _ = arm.fk_many(Q[:: max(1, len(Q) // 200)])
    xy, height = board.canvas(P)
    inside = (xy[:, 0] > -0.1) & (xy[:, 0] < board.size[0] + 0.1) & (xy[:, 1] > -0.1) & (xy[:, 1] < board.size[1] + 0.1)
    low = inside & (height < 0.5 * lift)
    if low.any():
        i = int(np.argmax(low))
        raise PlanningError(f"the {what} would bring the pen tip to {height[i] * 1e3:.0f} mm from the board "
                            f"(canvas ({xy[i, 0]:.2f}, {xy[i, 1]:.2f}) m): choose a start_posture with the pen "
                            "further in front of the board")


def _check_jumps(Q: np.ndarray, xy: np.ndarray | None, t: np.ndarray | None, names, max_step: float, what: str):
    step = np.abs(np.diff(Q, axis=0))
    if len(step) and step.max() > max_step:
        i, j = np.unravel_index(int(np.argmax(step)), step.shape)
        where = f" at canvas ({xy[i + 1, 0]:.3f}, {xy[i + 1, 1]:.3f}) m, t = {t[i + 1]:.2f} s" if xy is not None else ""
        raise PlanningError(f"{what}: joint {names[j]} jumps {step[i, j]:.3f} rad between neighbouring samples{where} "
                            f"(max_joint_step is {max_step:g}): the arm flips posture there; move the board or "
                            "shrink the canvas so the drawing stays away from the edge of the workspace")


def plan_motion(arm: ArmModel, board: Board, limits: Limits, t: np.ndarray, xy: np.ndarray, *,
                start: np.ndarray, dt: float, pen_lift: float, pen_speed: float,
                max_joint_step: float) -> Motion:
    """Solve and time the whole motion for the pen path ``xy`` (canvas, at times ``t``).

    Raises PlanningError, naming where on the canvas and which joint, before anything moves.
    """
    t = np.asarray(t, float)
    xy = np.asarray(xy, float)
    h = float(np.median(np.diff(t))) if len(t) > 1 else dt
    start = np.asarray(start, float)
    names = arm.joint_names

    # The drawing first: it decides whether the board is reachable at all.
    P = board.points(xy)
    try:
        Q_draw = arm.solve_path(P, board.axis, start, seeds=[start])
    except IKFailure as exc:
        i = exc.index
        raise _explain_ikfailure(exc, f"canvas point ({xy[i, 0]:.3f}, {xy[i, 1]:.3f}) m (t = {t[i]:.2f} s)",
                                 board) from None
    _check_jumps(Q_draw, xy, t, names, max_joint_step, "the drawing")

    # The pen-down move is solved upward from the drawing's first posture and reversed, so
    # segments meet exactly.
    Q_down, h_down = _line(arm, board, xy[0], 0.0, pen_lift, Q_draw[0], pen_speed, h, "approach")
    Q_down[0] = Q_draw[0]
    Q_down = Q_down[::-1].copy()
    Q_up, h_up = _line(arm, board, xy[-1], 0.0, pen_lift, Q_draw[-1], pen_speed, h, "pen lift")
    Q_up[0] = Q_draw[-1]
    for Q, what in ((Q_down, "pen-down move"), (Q_up, "pen lift")):
        _check_jumps(Q, None, None, names, max_joint_step, what)

    Q_app, h_app = _joint_move(start, Q_down[0], limits, h)
    Q_ret, h_ret = _joint_move(Q_up[-1], start, limits, h)
    _check_clearance(arm, board, Q_app, "approach from the start posture", pen_lift)
    _check_clearance(arm, board, Q_ret, "return to the start posture", pen_lift)

    segs = [
        parametrize(Q_app, h_app, limits, dt, "approach"),
        parametrize(Q_down, h_down, limits, dt, "pen_down"),
        parametrize(Q_draw, h, limits, dt, "draw"),
        parametrize(Q_up, h_up, limits, dt, "pen_up"),
        parametrize(Q_ret, h_ret, limits, dt, "return"),
    ]
    segs[2].pen_down = True
    segs[2].s = segs[2].s + t[0]
    draw = segs[2]
    all_q = np.concatenate([s.q for s in segs])
    margins = np.minimum(all_q - limits.lower, limits.upper - all_q).min(axis=0)
    info = {
        "time_scale": (len(draw) - 1) * dt / max(t[-1] - t[0], 1e-12),
        "slowest_rate": draw.sigma_min,
        "slowed_fraction": float(np.mean(np.gradient(draw.s, dt)[1:-1] < 0.99)) if len(draw) > 2 else 0.0,
        "joint_margin_rad": dict(zip(names, margins.round(4).tolist())),
        "min_joint_margin_rad": float(margins.min()),
        "min_joint_margin_joint": names[int(np.argmin(margins))],
        "phase_seconds": {s.phase: (len(s) - 1) * dt for s in segs},
    }
    return Motion(segs, dt, board, limits, info)


def pen_lift_segment(arm: ArmModel, board: Board, limits: Limits, q: np.ndarray, lift: float, speed: float,
                     dt: float) -> Segment:
    """From a standstill posture, the pen straight off the board to ``lift`` above it."""
    p, _ = arm.fk(q)
    xy, height = board.canvas(p)
    h0 = float(height[0])
    if h0 >= lift - 1e-4:  # already off the board (stopped during the approach or return)
        z = np.zeros((2, 7))
        return Segment("lift", np.stack([q, q]), z, z.copy(), np.zeros(2))
    h1 = lift
    n = max(2, int(np.ceil((h1 - h0) / (speed * dt))) + 1)
    P = board.points(np.repeat(xy, n, axis=0), np.linspace(h0, h1, n))
    Q = arm.solve_path(P, board.axis, q)
    Q[0] = q
    return parametrize(Q, max((h1 - h0) / (n - 1), 1e-9) / speed, limits, dt, "lift")
