"""The arm's motion solved a piece at a time, for a drawing that is replanned while it is drawn.

With camera feedback the controller hands over the plan one replan period at a time, so the
whole motion cannot be solved before anything moves, as :func:`~..arm.planning.plan_motion`
does. :class:`ChunkPlanner` solves each new piece of the plan the same way (the same IK,
warm-started from where the arm is, the same jump and clearance checks, the same hops between
strokes, the same time law) and ends every piece at rest where its last sample is: on the
board with the pen down, or ``pen_lift`` in front of it when the next stroke starts in a later
piece (the pen then travels there along the plan's pen-up path and comes straight down). The
next piece starts from that rest. The last piece (``final``) lifts the pen and returns to the
start posture. Every piece is solved completely before any of it moves.
"""
from __future__ import annotations

import numpy as np

from ergoframe.errors import PlanningError

from ..arm.board import Board
from ..arm.kinematics import IKFailure
from ..arm.pipeline import ArmPipeline
from ..arm.planning import (Motion, _check_clearance, _check_jumps, _explain_ikfailure, _joint_move, _line,
                               _motion_info, pen_runs, smooth_runs, solve_hop, time_pieces)
from ..arm.timing import Segment

__all__ = ["ChunkPlanner"]

GRID = 7  # canvas points per side checked for reach before the first piece moves


class ChunkPlanner:
    """The motion of a drawing handed over in pieces (plan samples [done, upto) each time)."""

    def __init__(self, pipe: ArmPipeline, board: Board):
        self.pipe, self.board = pipe, board
        self.arm, self.limits, self.p = pipe.arm, pipe.limits, pipe.p
        self.start = np.asarray(pipe.start, float)
        self.done = 0  # plan samples carried out (or skipped before the first stroke)
        self.started = False  # the pen has come down onto the first stroke
        self.down = False  # at rest with the pen on the board (else pen_lift in front of it)
        self.q = self.start.copy()  # the posture the last piece ends in
        self.cur = -1  # the plan sample the arm rests at
        self.segments: list[Segment] = []
        self.xy_done: np.ndarray | None = None  # the smoothed path as carried out
        self.h: float | None = None

    def check_canvas(self, size: tuple[float, float]) -> None:
        """Every point of a GRID × GRID grid over the canvas, on the board and at pen_lift,
        must be reachable with the pen normal to the board: later pieces of the plan are not
        known yet, and the controllers keep the pen inside the canvas."""
        gx, gy = np.meshgrid(np.linspace(0.0, size[0], GRID), np.linspace(0.0, size[1], GRID))
        xy = np.c_[gx.ravel(), gy.ravel()]
        for height in (0.0, self.p.pen_lift):
            for x, y in xy:
                s = self.arm.solve(self.board.points([[x, y]], height)[0], self.board.axis, self.start, 300)
                if not s.ok:
                    raise PlanningError(
                        f"canvas point ({x:.3f}, {y:.3f}) m, {height * 1e3:.0f} mm off the board, is out of reach of "
                        f"the arm (the pen tip misses it by {s.pos_err * 1e3:.1f} mm); camera feedback replans "
                        "anywhere on the canvas: move the board (backend.params.board.center) closer to the "
                        "shoulder or shrink the canvas")

    def piece(self, t: np.ndarray, xy: np.ndarray, pen_down: np.ndarray | None, upto: int,
              final: bool = False) -> Motion | None:
        """The motion that carries out plan samples [done, upto), at rest at both ends (None:
        nothing to move). PlanningError, naming the canvas point, if it cannot be solved."""
        n = len(t)
        upto = min(int(upto), n)
        down = np.ones(n, bool) if pen_down is None else np.asarray(pen_down, bool)
        if self.xy_done is None:
            self.xy_done = np.full((n, 2), np.nan)
        elif len(self.xy_done) < n:
            self.xy_done = np.vstack([self.xy_done, np.full((n - len(self.xy_done), 2), np.nan)])
        if self.h is None:  # the plan's sample period (the same for every piece)
            self.h = float(np.median(np.diff(t))) if n > 1 else self.pipe.dt
        pieces: list[tuple[str, np.ndarray, float, float | None]] = []
        i = self.done
        if not self.started and i < upto:
            first = i + int(np.argmax(down[i:upto])) if down[i:upto].any() else upto
            if first < upto:
                pieces += self._first_stroke(t, xy, down, first, upto)
                i = self.cur + 1
            else:
                i = upto  # pen-up samples before the first stroke: the arm waits at the start
        if self.started:
            xs = self._smoothed(xy, down, self.cur, upto)
            while i < upto:
                if self.down and down[i]:
                    e = _run_end(down, i, upto)
                    Q = self._ik(xs, self.cur, e, t, self.q, "the drawing")
                    pieces.append(("draw", Q, self.h, t[self.cur]))
                    self._rest(Q[-1], e - 1, True)
                    i = e
                elif self.down:
                    e = _run_end(~down, i, upto)
                    if e < upto:  # the next stroke starts in this piece: one hop onto it
                        hop = solve_hop(self.arm, self.board, t, xs, self.cur, e, self.q, lift=self.p.pen_lift,
                                        approach_speed=self.p.approach_speed, h=self.h,
                                        max_joint_step=self.p.max_joint_step)
                        pieces.append(hop)
                        self._rest(hop.Q[-1], e, True)
                        i = e
                    else:  # in a later piece: the pen lifts and waits there
                        Q, step = self._line_at(xs, self.cur, 0.0, self.p.pen_lift, "pen lift")
                        pieces.append(("pen_up", Q, step, t[self.cur]))
                        self._rest(Q[-1], self.cur, False)
                else:  # travelling pen_lift in front of the board, along the plan's pen-up path
                    e = _run_end(~down, i, upto)
                    stop = min(e + 1, upto)  # through the next stroke's first sample, if it is here
                    if e == upto and final:  # nothing is drawn after this: no travel
                        i = upto
                        break
                    Q = self._ik(xs, self.cur, stop, t, self.q, "the pen-up travel", self.p.pen_lift)
                    pieces.append(("travel", Q, self.h, t[self.cur]))
                    self._rest(Q[-1], stop - 1, False)
                    if e < upto:
                        Q, step = self._line_at(xs, e, self.p.pen_lift, 0.0, "pen-down move")
                        pieces.append(("pen_down", Q, step, t[e]))
                        self._rest(Q[-1], e, True)
                    i = stop
        self.done = max(self.done, upto)
        if final and self.started:
            if self.down:
                Q, step = self._line_at(self.xy_done, self.cur, 0.0, self.p.pen_lift, "pen lift")
                pieces.append(("pen_up", Q, step, t[self.cur]))
                self._rest(Q[-1], self.cur, False)
            Q_ret, h_ret = _joint_move(self.q, self.start, self.limits, self.h)
            _check_clearance(self.arm, self.board, Q_ret, "return to the start posture", self.p.pen_lift)
            pieces.append(("return", Q_ret, h_ret, None))
            self._rest(self.start, self.cur, False)
        if not pieces:
            return None
        segs = time_pieces(pieces, self.limits, self.pipe.dt)
        _hold(segs[-1], max(3, int(round(self.p.lookahead / self.pipe.dt)) + 2))
        self.segments += segs
        return Motion(segs, self.pipe.dt, self.board, self.limits, {})

    def motion(self, t: np.ndarray, pen_down: np.ndarray | None, xy: np.ndarray) -> Motion:
        """Every piece carried out, as one Motion with the figures plan_motion reports."""
        segs = self.segments
        if not any(s.phase == "draw" for s in segs):
            raise PlanningError("the plan never puts the pen down; there is nothing to draw")
        runs = pen_runs(pen_down, len(t))
        info = _motion_info(segs, np.asarray(t, float), runs, self.pipe.dt, self.limits, self.arm.joint_names)
        done = np.isfinite(self.xy_done[:, 0])
        info["smoothing_max_mm"] = float(np.linalg.norm(self.xy_done[done] - xy[done], axis=1).max() * 1e3) \
            if done.any() else 0.0
        return Motion(list(segs), self.pipe.dt, self.board, self.limits, info)

    # -- the pieces ------------------------------------------------------------------------
    def _first_stroke(self, t, xy, down, a: int, upto: int):
        """Approach from the start posture and the first stroke's samples up to ``upto``, as
        plan_motion solves them (the first posture settled from the start posture)."""
        e = _run_end(down, a, upto)
        xs = self._smoothed(xy, down, a, upto)
        try:
            Q = self.arm.solve_path(self.board.points(xs[a:e]), self.board.axis, self.start, seeds=[self.start])
        except IKFailure as exc:
            i = a + exc.index
            raise _explain_ikfailure(exc, f"canvas point ({xy[i, 0]:.3f}, {xy[i, 1]:.3f}) m (t = {t[i]:.2f} s)",
                                     self.board) from None
        _check_jumps(Q, xs[a:e], t[a:e], self.arm.joint_names, self.p.max_joint_step, "the drawing")
        Q_down, h_down = self._line_at(xs, a, 0.0, self.p.pen_lift, "approach", q0=Q[0])
        Q_down = Q_down[::-1].copy()
        Q_app, h_app = _joint_move(self.start, Q_down[0], self.limits, self.h)
        _check_clearance(self.arm, self.board, Q_app, "approach from the start posture", self.p.pen_lift)
        self.started = True
        self._rest(Q[-1], e - 1, True)
        return [("approach", Q_app, h_app, None), ("pen_down", Q_down, h_down, t[a]), ("draw", Q, self.h, t[a])]

    def _smoothed(self, xy, down, a: int, b: int) -> np.ndarray:
        """The plan's path with the chatter smoothed out (as ArmPipeline.solve), from the
        sample the arm rests at (kept where it is) to ``b``; full-length, NaN elsewhere."""
        out = self.xy_done
        if b - a >= 1:
            s = smooth_runs(np.asarray(xy[a:b], float), None if down is None else down[a:b], self.h,
                            self.p.smoothing)
            keep = np.isfinite(out[a, 0])
            prev = out[a].copy()
            out[a:b] = s
            if keep:  # the sample already carried out stays as it was
                out[a] = prev
        return out

    def _ik(self, xs, a: int, b: int, t, q0, what: str, height: float = 0.0) -> np.ndarray:
        """IK along samples [a, b) (a: where the arm rests, in posture q0), warm-started."""
        try:
            Q = self.arm.solve_path(self.board.points(xs[a:b], height), self.board.axis, q0, continue_from=True)
        except IKFailure as exc:
            i = a + exc.index
            off = f", {height * 1e3:.0f} mm off the board" if height else ""
            raise _explain_ikfailure(exc, f"{what} at canvas ({xs[i, 0]:.3f}, {xs[i, 1]:.3f}) m (t = {t[i]:.2f} s)"
                                          f"{off}", self.board) from None
        Q[0] = q0
        _check_jumps(Q, xs[a:b], t[a:b], self.arm.joint_names, self.p.max_joint_step, what)
        return Q

    def _line_at(self, xs, at: int, h0: float, h1: float, what: str, q0=None):
        q0 = self.q if q0 is None else q0
        Q, step = _line(self.arm, self.board, xs[at], h0, h1, q0, self.p.approach_speed, self.h, what)
        Q[0] = q0
        _check_jumps(Q, None, None, self.arm.joint_names, self.p.max_joint_step, what)
        return Q, step

    def _rest(self, q, at: int, down: bool) -> None:
        self.q, self.cur, self.down = np.asarray(q, float).copy(), int(at), bool(down)


def _hold(seg: Segment, ticks: int) -> None:
    """A few ticks at rest on the piece's end. Ruckig's last re-plans aim at the final state
    with a minimum duration that shrinks to one tick; a short reference (a pen lift and
    return, 1.5 s) can end a few µrad away with a residual speed, where Ruckig then fails
    (seen at ~1 in 10 pieces' ends). Held, it arrives. Every piece ends so; an open-loop
    run has one such end."""
    seg.q = np.vstack([seg.q, np.repeat(seg.q[-1:], ticks, axis=0)])
    seg.qd = np.vstack([seg.qd, np.zeros((ticks, seg.qd.shape[1]))])
    seg.qdd = np.vstack([seg.qdd, np.zeros((ticks, seg.qdd.shape[1]))])
    seg.s = np.r_[seg.s, np.full(ticks, seg.s[-1])]


def _run_end(mask: np.ndarray, i: int, upto: int) -> int:
    """The end (exclusive, at most ``upto``) of the run of True in ``mask`` starting at ``i``."""
    rest = ~mask[i:upto]
    return upto if not rest.any() else i + int(np.argmax(rest))
