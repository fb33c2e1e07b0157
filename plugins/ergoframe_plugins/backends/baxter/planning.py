"""The full arm motion, solved before anything moves: approach, pen down, drawing, pen up, return.

IK along the drawing and the pen's straight moves to and from the board, joint-space moves
from and back to the start posture, the reachability checks that name what to change, and
each segment timed by :func:`~.timing.parametrize`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ergoframe.errors import PlanningError

from .board import Board
from .kinematics import ArmModel, IKFailure
from .timing import Limits, Segment, parametrize

__all__ = ["PHASES", "Motion", "plan_motion", "pen_lift_segment", "smooth_path"]

PHASES = ("approach", "pen_down", "draw", "pen_up", "return", "stop", "lift")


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
                start: np.ndarray, dt: float, pen_lift: float, approach_speed: float,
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
    Q_down, h_down = _line(arm, board, xy[0], 0.0, pen_lift, Q_draw[0], approach_speed, h, "approach")
    Q_down[0] = Q_draw[0]
    Q_down = Q_down[::-1].copy()
    Q_up, h_up = _line(arm, board, xy[-1], 0.0, pen_lift, Q_draw[-1], approach_speed, h, "pen lift")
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
    return Motion(segs, dt, board, limits, _motion_info(segs, t, dt, limits, names))


def _motion_info(segs: list[Segment], t: np.ndarray, dt: float, limits: Limits, names) -> dict:
    """What the timing did to the drawing (time_scale, slowed_fraction), the joints' margins to
    their limits over the whole motion, each phase's seconds."""
    draw = segs[2]
    all_q = np.concatenate([s.q for s in segs])
    margins = np.minimum(all_q - limits.lower, limits.upper - all_q).min(axis=0)
    return {
        "time_scale": (len(draw) - 1) * dt / max(t[-1] - t[0], 1e-12),
        "slowest_rate": draw.sigma_min,
        "slowed_fraction": float(np.mean(np.gradient(draw.s, dt)[1:-1] < 0.99)) if len(draw) > 2 else 0.0,
        "joint_margin_rad": dict(zip(names, margins.round(4).tolist())),
        "min_joint_margin_rad": float(margins.min()),
        "min_joint_margin_joint": names[int(np.argmin(margins))],
        "phase_seconds": {s.phase: (len(s) - 1) * dt for s in segs},
    }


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
