"""The full arm motion, solved before anything moves: approach, pen down, drawing, pen up, return.

Every segment is a joint path sampled along a path parameter ``s`` (for the drawing: canvas
time) and time-parametrised under the joint limits with one routine, :func:`parametrize`
(time-optimal TOPP-RA, then a sliding average that makes it jerk-limited): the drawing
keeps its canvas timing (ds/dt = 1) wherever the limits allow and is slowed locally where
they do not; every segment starts and ends at rest with an S-curve. The timing does not
depend on the control rate; sampled at that rate it is the reference Ruckig follows.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ergoframe.errors import PlanningError

from .kinematics import ArmModel, IKFailure

__all__ = ["Board", "Limits", "Segment", "Motion", "TimeLaw", "parametrize", "plan_motion", "pen_lift_segment", "smooth_path"]

PHASES = ("approach", "pen_down", "draw", "pen_up", "return", "stop", "lift")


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
    law: "TimeLaw | None" = field(default=None, repr=False)  # the rate-independent timing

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
# Shares of the limits. The time-optimal profile (TOPP-RA) uses V_SHARE / A_SHARE of the
# velocity and acceleration limits and J_SHARE of the jerk limit for the path's own jerk
# (d³q/ds³ ṡ³); the smoothed reference must stay within CHECK_SHARE of every limit, which
# leaves Ruckig room to track it without touching a limit.
V_SHARE, A_SHARE, J_SHARE = 0.9, 0.7, 0.5
CHECK_SHARE = (0.95, 0.9, 0.85)  # velocity, acceleration, jerk
CHECK_STEP = 1e-3  # s: the reference is checked on this grid, whatever the control rate
CHECK_CHUNK = 65536  # check samples evaluated at a time (bounded memory)
MAX_REPAIRS = 15
# s: TOPP-RA's gridpoints are at least this far apart along s (every knot of a coarser path).
# Well inside the smoothing window (~0.075 s with the default limits), so the timing hardly
# changes, and the check above catches what happens between gridpoints; long drawings solve
# several times faster.
GRID_STEP = 0.02


def _toppra():
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
    except ImportError as exc:
        raise PlanningError(f"the baxter backend needs toppra (pip install toppra): {exc}") from None
    return toppra


class TimeLaw:
    """A joint path q(s) (C² cubic spline through the knots) and its timing s(t).

    s(t) is the time-optimal TOPP-RA profile under the velocity/acceleration limits and a
    per-knot speed cap, then averaged over a sliding window of ``width`` seconds: that
    turns its piecewise-constant s̈ into a continuous one (bounded jerk) and starts and ends
    every segment with an S-curve from rest. Everything is analytic in t, so the
    reference does not depend on the rate it is sampled at.
    """

    def __init__(self, Q: np.ndarray, h: float, limits: Limits, max_rate: float = 1.0,
                 grid_step: float = GRID_STEP):
        self.tp = _toppra()
        self.Q = Q
        knots = np.arange(len(Q)) * h
        self.limits = limits
        self.path = self.tp.SplineInterpolator(knots, Q)
        spl = self.path.cspl
        # d³q/ds³ is constant per spline interval: take the larger side at each knot.
        j3 = np.abs(6.0 * spl.c[0])
        j3k = np.maximum(np.vstack([j3[:1], j3]), np.vstack([j3, j3[-1:]]))
        with np.errstate(divide="ignore"):
            sd_j = np.min(np.cbrt(J_SHARE * limits.jerk / j3k), axis=1)
        cap = np.minimum(max_rate, sd_j) ** 2  # bound on x = ṡ² per knot
        # TOPP-RA's grid: every m-th knot and the last; each gridpoint takes the tightest cap
        # of the knots in its two neighbouring grid intervals.
        m = max(1, int(round(grid_step / h)))
        idx = np.unique(np.r_[np.arange(0, len(Q), m), len(Q) - 1])
        self.s_grid = knots[idx]
        span = np.minimum.reduceat(cap, idx)  # knots idx[j] … idx[j+1]-1
        span = np.minimum(span[:-1], cap[idx[1:]]) if len(idx) > 1 else span  # … and idx[j+1]
        self.cap = np.minimum(np.r_[span[:1], span], np.r_[span, span[-1:]]) if len(idx) > 1 else cap[idx]
        # Window: the jerk the averaging adds, q' Δs̈ / width, stays within half the limit.
        self.width = float(np.max(2.0 * A_SHARE * limits.acceleration / (0.5 * limits.jerk)))
        self._solve()

    def _solve(self) -> None:
        tp, lim = self.tp, self.limits
        cap = self.cap

        class _Cap(tp.constraint.JointVelocityConstraint):
            def compute_constraint_params(self, path, gridpoints):
                out = list(super().compute_constraint_params(path, gridpoints))
                out[-1][:, 1] = np.minimum(out[-1][:, 1], cap)
                return tuple(out)

        cons = [_Cap(V_SHARE * lim.velocity), tp.constraint.JointAccelerationConstraint(A_SHARE * lim.acceleration)]
        algo = tp.algorithm.TOPPRA(cons, self.path, gridpoints=self.s_grid, parametrizer="ParametrizeConstAccel")
        _, sd, _ = algo.compute_parameterization(0.0, 0.0)
        if sd is None or not np.all(np.isfinite(sd)):
            raise PlanningError("no timing within the joint limits exists for this path")
        sd = np.maximum(sd, 0.0)
        sd[0] = sd[-1] = 0.0
        ds = np.diff(self.s_grid)
        dtau = 2.0 * ds / np.maximum(sd[:-1] + sd[1:], 1e-12)
        self.sd = sd
        self.u = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)  # s̈, constant per interval
        self.tau = np.concatenate([[0.0], np.cumsum(dtau)])
        # ∫ s dt at the knots, for the window average.
        seg = self.s_grid[:-1] * dtau + sd[:-1] * dtau ** 2 / 2 + self.u * dtau ** 3 / 6
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.duration = float(self.tau[-1] + self.width)

    def _raw(self, t: np.ndarray):
        """TOPP-RA's s, ṡ, s̈ and ∫s at times t (at rest before 0 and after the end)."""
        tau, n = self.tau, len(self.tau)
        tc = np.clip(t, 0.0, tau[-1])
        i = np.clip(np.searchsorted(tau, tc, side="right") - 1, 0, n - 2)
        d = tc - tau[i]
        s0, v0, a = self.s_grid[i], self.sd[i], self.u[i]
        s = s0 + v0 * d + 0.5 * a * d ** 2
        v = v0 + a * d
        integ = self.cum[i] + s0 * d + v0 * d ** 2 / 2 + a * d ** 3 / 6 + self.s_grid[-1] * np.maximum(t - tau[-1], 0.0)
        inside = (t > 0.0) & (t < tau[-1])
        return s, np.where(inside, v, 0.0), np.where(inside, a, 0.0), integ

    def state(self, t: np.ndarray):
        """The smoothed timing at times t ∈ [0, duration]: s, ṡ, s̈, s⃛."""
        w = self.width
        t = np.asarray(t, float) - 0.5 * w
        sa, va, aa, ia = self._raw(t + 0.5 * w)
        sb, vb, ab, ib = self._raw(t - 0.5 * w)
        return (ia - ib) / w, (sa - sb) / w, (va - vb) / w, (aa - ab) / w

    def joints(self, t: np.ndarray):
        """s, q, q̇, q̈ and the jerk at times t."""
        s, sd, sdd, sddd = self.state(t)
        s = np.clip(s, 0.0, self.s_grid[-1])
        spl = self.path.cspl
        q, d1, d2, d3 = spl(s), spl(s, 1), spl(s, 2), spl(s, 3)
        qd = d1 * sd[:, None]
        qdd = d2 * sd[:, None] ** 2 + d1 * sdd[:, None]
        jerk = d3 * sd[:, None] ** 3 + 3 * d2 * (sd * sdd)[:, None] + d1 * sddd[:, None]
        return s, q, qd, qdd, jerk

    def check(self):
        """Check-grid times and each sample's largest use of CHECK_SHARE of a limit."""
        tc = np.append(np.arange(0.0, self.duration, CHECK_STEP), self.duration)
        lim = self.limits
        r = np.empty(len(tc))
        for a in range(0, len(tc), CHECK_CHUNK):  # a long drawing has millions of check samples
            _, _, qd, qdd, jerk = self.joints(tc[a:a + CHECK_CHUNK])
            r[a:a + CHECK_CHUNK] = np.max(np.maximum.reduce([np.abs(qd) / (CHECK_SHARE[0] * lim.velocity),
                                                             np.abs(qdd) / (CHECK_SHARE[1] * lim.acceleration),
                                                             np.abs(jerk) / (CHECK_SHARE[2] * lim.jerk)]), axis=1)
        return tc, r

    def repair(self, tc: np.ndarray, r: np.ndarray) -> None:
        """Lower the speed cap around every stretch of check samples above 1, then re-solve."""
        bad = r > 1.0
        edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(np.int8), 0]))
        w = self.width
        for a, b in zip(edges[::2], edges[1::2]):
            worst = float(r[a:b].max())
            lo, hi = self.state(np.array([tc[a] - w, tc[b - 1] + w]))[0]
            i0, i1 = np.searchsorted(self.s_grid, [lo, hi])
            i0, i1 = max(i0 - 1, 0), min(i1 + 1, len(self.s_grid))
            f = float(np.clip(0.97 / np.sqrt(worst), 0.5, 0.95))
            self.cap[i0:i1] = np.minimum(self.cap[i0:i1], (f * self.sd[i0:i1]) ** 2)
        self._solve()


def parametrize(Q: np.ndarray, h: float, limits: Limits, dt: float, phase: str,
                max_rate: float = 1.0) -> Segment:
    """Time-parametrise the joint path Q (samples every ``h`` of path parameter s) and sample
    it at the control period ``dt``: ds/dt ≤ ``max_rate``, as fast as the limits allow
    (time-optimal, then smoothed), at rest at both ends. The timing itself does not depend
    on ``dt``."""
    Q = np.asarray(Q, float)
    if len(Q) < 2:
        Q = np.vstack([Q, Q])
    n = len(Q)
    if np.abs(Q - Q[0]).max() < 1e-12:  # nothing moves: one tick at rest
        z = np.zeros((2, Q.shape[1]))
        return Segment(phase, Q[[0, -1]].copy(), z, z.copy(), np.array([0.0, (n - 1) * h]))
    law = TimeLaw(Q, h, limits, max_rate)
    for _ in range(MAX_REPAIRS):
        tc, r = law.check()
        if r.max() <= 1.0:
            break
        law.repair(tc, r)
    else:
        tc, r = law.check()
        if r.max() > 1.0:
            j = int(np.argmax(r))
            raise PlanningError(f"cannot time the {phase} motion within the joint limits (at {tc[j]:.2f} s of it); "
                                "lower the drawing speed or raise the acceleration limits")
    ticks = int(np.ceil(law.duration / dt - 1e-9))
    tt = np.arange(ticks + 1) * dt
    s, q, qd, qdd, _ = law.joints(tt)
    q[-1], s[-1] = Q[-1], law.s_grid[-1]
    for a in (qd, qdd):
        a[0] = a[-1] = 0.0
    inner = (tc > law.width) & (tc < law.duration - law.width)
    sigma = float(law.state(tc[inner])[1].min()) if inner.any() else 1.0
    return Segment(phase, q, qd, qdd, s, sigma_min=min(sigma, 1.0), law=law)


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
        Q = arm.solve_path(P, board.axis, q0, continue_from=True)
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
    Q = arm.solve_path(P, board.axis, q, continue_from=True)
    Q[0] = q
    return parametrize(Q, max((h1 - h0) / (n - 1), 1e-9) / speed, limits, dt, "lift")
