"""The full arm motion, solved before anything moves: approach, pen down, drawing, pen up, return.

IK along the drawing and the pen's straight moves to and from the board, joint-space moves
from and back to the start posture, the reachability checks that name what to change, and
each segment timed by :func:`~.timing.parametrize`. A plan that lifts the pen (``pen_down``)
is drawn stroke by stroke: between two strokes the pen makes one hop (:func:`hop_path`),
straight off the board, across to the next stroke ``pen_lift`` in front of it, and straight
down, its corners rounded so the arm stops only on the board.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ergoframe.errors import PlanningError

from .board import Board
from .kinematics import ArmModel, IKFailure
from .timing import Limits, Segment, parametrize

__all__ = ["PHASES", "Hop", "Motion", "hop_path", "plan_motion", "pen_lift_segment", "pen_runs", "smooth_path",
           "smooth_runs", "time_pieces"]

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


def hop_path(a, b, lift: float, step: float) -> tuple[np.ndarray, np.ndarray, int, int]:
    """A pen lift from canvas point ``a`` to ``b``: straight up, across ``lift`` in front of the
    board, straight down, the corners quarter circles of radius r = min(lift, |ab|/2), sampled
    every ``step`` m or less of its length. The pen leaves and meets the board along its
    normal (at height z the arc has moved z²/2r sideways: 0.1 mm at 1.5 mm off a 1 cm lift).
    Returns the canvas points, their heights, and the last sample of the way up and the first
    of the way down (the ends of the straight part across)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = float(np.hypot(*(b - a)))
    u = (b - a) / d if d > 1e-12 else np.array([1.0, 0.0])
    r = min(lift, 0.5 * d)
    rise, arc = lift - r, 0.5 * np.pi * r  # the straight part up, a corner
    half = rise + arc + 0.5 * (d - 2 * r)
    n = max(3, int(np.ceil(2 * half / step)) + 1)
    sigma = np.linspace(0.0, 2 * half, n)

    def up(x):  # sideways and height at arc length x ≤ half along the way up
        th = np.clip((x - rise) / max(r, 1e-12), 0.0, 0.5 * np.pi)
        side = np.where(x <= rise, 0.0, np.where(x <= rise + arc, r * (1 - np.cos(th)), r + (x - rise - arc)))
        z = np.where(x <= rise, x, np.where(x <= rise + arc, rise + r * np.sin(th), lift))
        return side, z

    first = sigma <= half
    side, z = np.empty(n), np.empty(n)
    side[first], z[first] = up(sigma[first])
    s2, z2 = up(2 * half - sigma[~first])
    side[~first], z[~first] = d - s2, z2
    k_up = int(np.searchsorted(sigma, rise + arc + 1e-12)) - 1
    k_down = int(np.searchsorted(sigma, 2 * half - rise - arc - 1e-12))
    return a + side[:, None] * u, z, max(k_up, 0), min(max(k_down, k_up), n - 1)


@dataclass
class Hop:
    """A pen lift's joint path (samples every ``h`` of path parameter), timed as one motion:
    ``rate`` caps ds/dt per sample (slower near the board), ``k_up``/``k_down`` end
    the way up and start the way down; the plan times at the stroke ends."""

    Q: np.ndarray
    h: float
    rate: np.ndarray
    k_up: int
    k_down: int
    t_up: float
    t_down: float

    def timed(self, limits: Limits, dt: float) -> list[Segment]:
        """Its pen_up, travel and pen_down phases, sharing their ends: at rest only at the
        hop's two ends, on the board."""
        whole = parametrize(self.Q, self.h, limits, dt, "travel", max_rate=self.rate)
        s1, s2 = self.k_up * self.h, self.k_down * self.h
        last = len(whole) - 1
        k1 = min(int(np.searchsorted(whole.s, s1 - 1e-9)), last)
        k2 = min(max(int(np.searchsorted(whole.s, s2 - 1e-9)), k1), last)
        out = []
        for phase, i, j in (("pen_up", 0, k1), ("travel", k1, k2), ("pen_down", k2, last)):
            s = whole.s[i : j + 1]
            if phase == "travel":  # plan time runs on across, from one stroke's end to the next's start
                s = self.t_up + (self.t_down - self.t_up) * np.clip((s - s1) / max(s2 - s1, 1e-12), 0.0, 1.0)
            else:
                s = np.full(len(s), self.t_up if phase == "pen_up" else self.t_down)
            out.append(Segment(phase, whole.q[i : j + 1], whole.qd[i : j + 1], whole.qdd[i : j + 1], s,
                               sigma_min=whole.sigma_min, law=whole.law))
        return out


def solve_hop(arm: ArmModel, board: Board, t: np.ndarray, xy: np.ndarray, a: int, b: int, q0, *, lift: float,
              approach_speed: float, h: float, max_joint_step: float) -> Hop:
    """IK along the hop from the stroke ending at plan sample ``a`` (the arm there in posture
    ``q0``) to the one starting at ``b``: at the plan's own pace between them, and at
    ``approach_speed`` (or slower) within half the lift of the board."""
    pace = float(np.hypot(*np.diff(xy[a : b + 1], axis=0).T).sum() / max(t[b] - t[a], 1e-12)) if b > a else 0.0
    speed = max(pace, approach_speed)
    path, z, k_up, k_down = hop_path(xy[a], xy[b], lift, speed * h)
    try:
        Q = arm.solve_path(board.points(path, z), board.axis, q0, continue_from=True)
    except IKFailure as exc:
        i = exc.index
        raise _explain_ikfailure(exc, f"the pen lift at canvas ({path[i, 0]:.3f}, {path[i, 1]:.3f}) m, "
                                      f"{z[i] * 1e3:.0f} mm off the board", board) from None
    Q[0] = q0
    _check_jumps(Q, None, None, arm.joint_names, max_joint_step, "the pen lift")
    rate = np.where(z < 0.5 * lift, approach_speed / speed, 1.0)  # approach_speed near the board
    return Hop(Q, h, rate, k_up, k_down, float(t[a]), float(t[b]))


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

    # (phase, joint path, its path-parameter step, plan time of its samples or None), or a Hop
    pieces: list = []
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
        hop = solve_hop(arm, board, t, xy, b0 - 1, a1, pieces[-1][1][-1], lift=pen_lift,
                        approach_speed=approach_speed, h=h, max_joint_step=max_joint_step)
        pieces += [hop, ("draw", draw_ik(a1, b1, hop.Q[-1], first=False), h, t[a1])]
    b = runs[-1][1]
    Q_up, h_up = line(b - 1, 0.0, pen_lift, pieces[-1][1][-1], "pen lift")
    Q_ret, h_ret = _joint_move(Q_up[-1], start, limits, h)
    _check_clearance(arm, board, Q_ret, "return to the start posture", pen_lift)
    pieces += [("pen_up", Q_up, h_up, t[b - 1]), ("return", Q_ret, h_ret, None)]

    segs = time_pieces(pieces, limits, dt)
    return Motion(segs, dt, board, limits, _motion_info(segs, t, runs, dt, limits, names))


def time_pieces(pieces, limits: Limits, dt: float) -> list[Segment]:
    """Each piece timed at rest at both ends: a (phase, joint path, path step, plan time)
    tuple as one segment (s is plan time along a draw or travel), a :class:`Hop` as its three."""
    segs: list[Segment] = []
    for piece in pieces:
        if isinstance(piece, Hop):
            segs += piece.timed(limits, dt)
            continue
        phase, Q, step, at = piece
        seg = parametrize(Q, step, limits, dt, phase)
        if phase in ("draw", "travel"):
            seg.s = seg.s + at
        elif at is not None:  # a straight move on or off the board happens at one plan time
            seg.s = np.full(len(seg), float(at))
        segs.append(seg)
    for seg in segs:
        seg.pen_down = seg.phase == "draw"
    return segs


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
