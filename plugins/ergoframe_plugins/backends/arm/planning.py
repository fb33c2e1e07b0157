"""The full arm motion, solved before anything moves: approach, pen down, drawing, pen up, return.

IK along the drawing and the pen's straight moves to and from the board, joint-space moves
from and back to the start posture, the reachability checks that name what to change, and
each segment timed by :func:`~.timing.parametrize`. A plan that lifts the pen (``pen_down``)
is drawn stroke by stroke: after each stroke the pen goes straight off the board by
``pen_lift``, travels at that height along the plan's own pen-up path, and comes straight
down onto the next stroke.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ergoframe.errors import PlanningError

from .board import Board
from .kinematics import ArmModel, IKFailure
from .timing import Limits, Segment, parametrize

__all__ = ["PHASES", "Motion", "plan_motion", "pen_lift_segment", "pen_runs", "smooth_path", "smooth_runs"]

# Indices are what joints.csv and the transports carry: new phases go at the end.
PHASES = ("approach", "pen_down", "draw", "pen_up", "return", "stop", "lift", "travel")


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


def pen_runs(pen_down, n: int) -> list[tuple[int, int]]:
    """The strokes of a plan: index ranges [a, b) of its pen-down runs (all n samples when
    ``pen_down`` is None)."""
    if pen_down is None:
        return [(0, n)]
    down = np.asarray(pen_down, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], down.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def smooth_runs(xy: np.ndarray, pen_down, h: float, sigma: float) -> np.ndarray:
    """:func:`smooth_path` of each run of constant pen state on its own, so a stroke's ends
    stay where they are and travel does not bend strokes."""
    if pen_down is None:
        return smooth_path(xy, h, sigma)
    down = np.asarray(pen_down, bool).astype(np.int8)
    cuts = np.r_[0, np.flatnonzero(np.diff(down)) + 1, len(xy)]
    return np.concatenate([smooth_path(xy[a:b], h, sigma) for a, b in zip(cuts[:-1], cuts[1:])])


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
                max_joint_step: float, pen_down: np.ndarray | None = None) -> Motion:
    """Solve and time the whole motion for the pen path ``xy`` (canvas, at times ``t``; the
    pen on the board where ``pen_down``, everywhere when it is None).

    Raises PlanningError, naming where on the canvas and which joint, before anything moves.
    """
    t = np.asarray(t, float)
    xy = np.asarray(xy, float)
    h = float(np.median(np.diff(t))) if len(t) > 1 else dt
    start = np.asarray(start, float)
    names = arm.joint_names
    runs = pen_runs(pen_down, len(t))
    if not runs:
        raise PlanningError("the plan never puts the pen down; there is nothing to draw")

    def draw_ik(a: int, b: int, q0: np.ndarray, first: bool) -> np.ndarray:
        try:
            if first:  # the drawing's first posture is settled; it decides whether the board is reachable
                Q = arm.solve_path(board.points(xy[a:b]), board.axis, start, seeds=[start])
            else:
                Q = arm.solve_path(board.points(xy[a:b]), board.axis, q0, continue_from=True)
        except IKFailure as exc:
            i = a + exc.index
            raise _explain_ikfailure(exc, f"canvas point ({xy[i, 0]:.3f}, {xy[i, 1]:.3f}) m (t = {t[i]:.2f} s)",
                                     board) from None
        if not first:
            Q[0] = q0
        _check_jumps(Q, xy[a:b], t[a:b], names, max_joint_step, "the drawing")
        return Q

    def line(at: int, h0: float, h1: float, q0, what: str) -> tuple[np.ndarray, float]:
        Q, step = _line(arm, board, xy[at], h0, h1, q0, approach_speed, h, what)
        Q[0] = q0
        _check_jumps(Q, None, None, names, max_joint_step, what)
        return Q, step

    # (phase, joint path, its path-parameter step, plan time of its samples or None)
    pieces: list[tuple[str, np.ndarray, float, np.ndarray | float | None]] = []
    a, b = runs[0]
    Q_draw = draw_ik(a, b, start, first=True)
    # The first pen-down move is solved upward from the drawing's first posture and reversed,
    # so segments meet exactly.
    Q_down, h_down = line(a, 0.0, pen_lift, Q_draw[0], "approach")
    Q_down = Q_down[::-1].copy()
    Q_app, h_app = _joint_move(start, Q_down[0], limits, h)
    _check_clearance(arm, board, Q_app, "approach from the start posture", pen_lift)
    pieces += [("approach", Q_app, h_app, None), ("pen_down", Q_down, h_down, t[a]), ("draw", Q_draw, h, t[a])]
    for (a0, b0), (a1, b1) in zip(runs, runs[1:]):
        Q_up, h_up = line(b0 - 1, 0.0, pen_lift, pieces[-1][1][-1], "pen lift")
        # The travel follows the plan's pen-up path, pen_lift in front of the board.
        try:
            Q_tr = arm.solve_path(board.points(xy[b0 - 1 : a1 + 1], pen_lift), board.axis, Q_up[-1],
                                  continue_from=True)
        except IKFailure as exc:
            i = b0 - 1 + exc.index
            raise _explain_ikfailure(exc, f"the pen-up travel at canvas ({xy[i, 0]:.3f}, {xy[i, 1]:.3f}) m "
                                          f"(t = {t[i]:.2f} s), {pen_lift * 1e3:.0f} mm off the board", board) from None
        Q_tr[0] = Q_up[-1]
        _check_jumps(Q_tr, xy[b0 - 1 : a1 + 1], t[b0 - 1 : a1 + 1], names, max_joint_step, "the pen-up travel")
        Q_dn, h_dn = line(a1, pen_lift, 0.0, Q_tr[-1], "pen-down move")
        pieces += [("pen_up", Q_up, h_up, t[b0 - 1]), ("travel", Q_tr, h, t[b0 - 1]),
                   ("pen_down", Q_dn, h_dn, t[a1]), ("draw", draw_ik(a1, b1, Q_dn[-1], first=False), h, t[a1])]
    b = runs[-1][1]
    Q_up, h_up = line(b - 1, 0.0, pen_lift, pieces[-1][1][-1], "pen lift")
    Q_ret, h_ret = _joint_move(Q_up[-1], start, limits, h)
    _check_clearance(arm, board, Q_ret, "return to the start posture", pen_lift)
    pieces += [("pen_up", Q_up, h_up, t[b - 1]), ("return", Q_ret, h_ret, None)]

    segs = []
    for phase, Q, step, at in pieces:
        seg = parametrize(Q, step, limits, dt, phase)
        if phase in ("draw", "travel"):  # s is plan time along the path
            seg.s = seg.s + at
        elif at is not None:  # a straight move on or off the board happens at one plan time
            seg.s = np.full(len(seg), float(at))
        seg.pen_down = phase == "draw"
        segs.append(seg)
    return Motion(segs, dt, board, limits, _motion_info(segs, t, runs, dt, limits, names))


def _motion_info(segs: list[Segment], t: np.ndarray, runs, dt: float, limits: Limits, names) -> dict:
    """What the timing did to the drawing (time_scale: the arm's time from the first stroke's
    start to the last one's end over the plan's; slowed_fraction), the joints' margins to
    their limits over the whole motion, each phase's seconds, the strokes."""
    draws = [s for s in segs if s.phase == "draw"]
    first = next(i for i, s in enumerate(segs) if s.phase == "draw")
    last = max(i for i, s in enumerate(segs) if s.phase == "draw")
    span_ticks = sum(len(s) - 1 for s in segs[first : last + 1])
    plan_span = t[runs[-1][1] - 1] - t[runs[0][0]]
    all_q = np.concatenate([s.q for s in segs])
    margins = np.minimum(all_q - limits.lower, limits.upper - all_q).min(axis=0)
    rates = np.concatenate([np.gradient(s.s, dt)[1:-1] for s in draws if len(s) > 2] or [np.zeros(0)])
    phase_seconds: dict[str, float] = {}
    for s in segs:
        phase_seconds[s.phase] = phase_seconds.get(s.phase, 0.0) + (len(s) - 1) * dt
    return {
        "time_scale": span_ticks * dt / max(plan_span, 1e-12),
        "slowest_rate": min(s.sigma_min for s in draws),
        "slowed_fraction": float(np.mean(rates < 0.99)) if len(rates) else 0.0,
        "joint_margin_rad": dict(zip(names, margins.round(4).tolist())),
        "min_joint_margin_rad": float(margins.min()),
        "min_joint_margin_joint": names[int(np.argmin(margins))],
        "phase_seconds": phase_seconds,
        "strokes": len(runs),
        "pen_lifts": len(runs) - 1,
    }


def pen_lift_segment(arm: ArmModel, board: Board, limits: Limits, q: np.ndarray, lift: float, speed: float,
                     dt: float) -> Segment:
    """From a standstill posture, the pen straight off the board to ``lift`` above it."""
    p, _ = arm.fk(q)
    xy, height = board.canvas(p)
    h0 = float(height[0])
    if h0 >= lift - 1e-4:  # already off the board (stopped during the approach or return)
        z = np.zeros((2, len(q)))
        return Segment("lift", np.stack([q, q]), z, z.copy(), np.zeros(2))
    h1 = lift
    n = max(2, int(np.ceil((h1 - h0) / (speed * dt))) + 1)
    P = board.points(np.repeat(xy, n, axis=0), np.linspace(h0, h1, n))
    Q = arm.solve_path(P, board.axis, q, continue_from=True)
    Q[0] = q
    return parametrize(Q, max((h1 - h0) / (n - 1), 1e-9) / speed, limits, dt, "lift")
