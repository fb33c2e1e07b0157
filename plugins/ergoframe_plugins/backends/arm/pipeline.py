"""Everything up to the wire, knowing no transport, so a simulator backend reuses it unchanged.

:class:`ArmPipeline`: ``solve`` (IK, reachability, timing of the full motion), ``stream``
(Ruckig at the control rate, safe stop) and ``evaluate`` (forward kinematics of what was
streamed against the plan); :func:`motion_summary`, what every run driven by it reports.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ergoframe.errors import PlanningError

from .board import Board
from .kinematics import ArmModel, base_placement
from .params import ArmParams
from .planning import Motion, pen_lift_segment, plan_motion, smooth_runs
from .stream import StopRequest, Streamer, StreamResult
from .timing import Limits

__all__ = ["ArmPipeline", "BaxterPipeline", "motion_summary", "drawing_span"]

PATH_SEARCH_SECONDS = 0.1  # tracking error: the tip is matched to the plan within ± this of its time
MIN_PATH_SEARCH = 5  # … and at least this many plan samples either side


class ArmPipeline:
    """Plan → joint motion → stream → evaluation, independent of where the commands go.

    Everything here is in the URDF's root frame; the profile's board (and a simulation's
    camera) are given in ``base_frame`` and mapped by :meth:`to_root`.
    """

    def __init__(self, params: ArmParams):
        self.p = params
        lo, hi, vel, acc, jerk = params.limits_arrays()
        self.limits = Limits(lo, hi, vel, acc, jerk)
        ch = params.chain()
        self.arm = ArmModel(ch, params.pen_mount.offset, params.pen_mount.axis, lo, hi)
        self.base = base_placement(ch)
        self.dt = 1.0 / params.control_rate
        self._start: np.ndarray | None = None

    def to_root(self, p, direction: bool = False) -> np.ndarray:
        """A base-frame point (or, ``direction``, a vector) in the root frame."""
        v = np.asarray(p, float)
        return self.base[:3, :3] @ v + (0.0 if direction else self.base[:3, 3])

    @property
    def start(self) -> np.ndarray:
        """The start (and end) posture: the profile's, or found by IK with the pen
        ``start_distance`` in front of the board centre, pointing at it."""
        if self._start is None:
            if self.p.start_posture is not None:
                self._start = np.array(self.p.start_posture, float)
            else:
                b = self.p.board
                n = self.to_root(b.normal, True)
                n = n / np.linalg.norm(n)
                target = self.to_root(b.center) + self.p.start_distance * n
                s = self.arm.solve(target, -n, self.arm.mid, 300, settle=250)
                if not s.ok:
                    raise PlanningError(
                        f"the board centre is out of reach of the arm: no posture puts the pen "
                        f"{self.p.start_distance * 100:.0f} cm in front of it (the IK ends {s.pos_err * 1e3:.0f} mm "
                        "away); move backend.params.board.center (ergoframe place --robot … suggests one) or give "
                        "backend.params.start_posture")
                self._start = s.q.copy()
        return self._start

    @property
    def joint_names(self) -> list[str]:
        return list(self.arm.joint_names)

    def board(self, size: tuple[float, float]) -> Board:
        b = self.p.board
        return Board.from_center(self.to_root(b.center), self.to_root(b.normal, True), self.to_root(b.up, True), size)

    def solve(self, t: np.ndarray, xy: np.ndarray, size: tuple[float, float],
              pen_down: np.ndarray | None = None) -> Motion:
        """The whole motion, every point solved and timed; PlanningError if any is not.
        ``pen_down`` (per sample, optional): the plan's strokes, with pen lifts between."""
        t = np.asarray(t, float)
        xy = np.asarray(xy, float)
        if len(t) < 2:
            raise PlanningError("the plan has fewer than two samples; nothing to draw")
        if pen_down is not None and np.asarray(pen_down, bool).all():
            pen_down = None  # one stroke
        h = float(np.median(np.diff(t)))
        smooth = smooth_runs(xy, pen_down, h, self.p.smoothing)
        board = self.board(size)
        motion = plan_motion(self.arm, board, self.limits, t, smooth, start=self.start,
                             dt=self.dt, pen_lift=self.p.pen_lift, approach_speed=self.p.approach_speed,
                             max_joint_step=self.p.max_joint_step, pen_down=pen_down)
        motion.info["smoothing_max_mm"] = float(np.linalg.norm(smooth - xy, axis=1).max() * 1e3)
        return motion

    def stream(self, motion: Motion, send=None, stop: StopRequest | None = None,
               realtime: bool = False) -> StreamResult:
        """Stream through Ruckig; ``send(tick, t, q, qd, qdd, phase)`` puts a command on the wire."""
        streamer = Streamer(self.limits, self.dt, self.p.lookahead)

        def lift(q):
            return pen_lift_segment(self.arm, motion.board, self.limits, q, self.p.pen_lift, self.p.approach_speed,
                                    self.dt)

        return streamer.run(motion.stacked(), send=send, stop=stop, lift=lift, realtime=realtime)

    def evaluate(self, res: StreamResult, motion: Motion, t: np.ndarray, xy: np.ndarray) -> dict[str, Any]:
        """Forward kinematics of the streamed joints against the planned (unsmoothed) path.

        ``t``, ``xy``, ``height``, ``s`` and ``pen`` (on the board: the draw phase) cover the
        ticks from the first stroke's start to the last one's end, pen lifts and travel
        included; the tracking errors are those of the drawing alone."""
        span = drawing_span(res)
        P, _ = self.arm.fk_many(res.q[span])
        cxy, height = motion.board.canvas(P)
        pen = res.phase_mask("draw")[span]
        s = res.s[span]
        e_path, e_time = _tracking_errors(P[pen], s[pen], motion.board, t, xy)
        lim = self.limits
        margins = np.minimum(res.q - lim.lower, lim.upper - res.q).min(axis=0)
        return {
            "t": res.t[span], "xy": cxy, "height": height, "s": s, "pen": pen,
            **_rms_max_mm("tracking", e_path),
            **_rms_max_mm("timing", e_time),
            "pen_height_max_mm": float(np.abs(height[pen]).max() * 1e3) if pen.any() else 0.0,
            "limit_usage": _limit_usage(res, lim),
            "min_joint_margin_rad": float(margins.min()),
            "min_joint_margin_joint": self.joint_names[int(np.argmin(margins))],
        }


def drawing_span(res: StreamResult) -> np.ndarray:
    """The ticks from the first draw tick to the last (a boolean mask; every draw tick when
    the plan is one stroke)."""
    d = res.phase_mask("draw")
    span = np.zeros(len(d), bool)
    if d.any():
        i = np.flatnonzero(d)
        span[i[0] : i[-1] + 1] = True
    return span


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
        "ruckig_late_replans": res.late_replans,
        "strokes": motion.info["strokes"],
        "pen_lifts": motion.info["pen_lifts"],
    }


# -- evaluation ---------------------------------------------------------------------------
def _tracking_errors(P: np.ndarray, s: np.ndarray, board: Board, t: np.ndarray,
                     xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per streamed tip ``P`` (at plan time ``s``): its distance to the planned path (the
    tracking error) and to the planned point at the same plan time (the timing error)."""
    plan3 = board.points(xy)
    at = board.points(np.c_[np.interp(s, t, xy[:, 0]), np.interp(s, t, xy[:, 1])])
    e_time = np.linalg.norm(P - at, axis=1)
    # The tip is searched for within ±PATH_SEARCH_SECONDS of plan around where the timing
    # puts it (the timing error is a few ms; a wider window can find a crossing stroke).
    h = float(np.median(np.diff(t))) if len(t) > 1 else PATH_SEARCH_SECONDS
    window = max(MIN_PATH_SEARCH, int(np.ceil(PATH_SEARCH_SECONDS / max(h, 1e-6))))
    e_path = _distance_to_path(P, plan3, np.searchsorted(t, s), window)
    return e_path, e_time


def _rms_max_mm(name: str, e: np.ndarray) -> dict[str, float]:
    """``<name>_rms_mm`` and ``<name>_max_mm`` of distances in metres (0 when there are none)."""
    return {f"{name}_rms_mm": float(np.sqrt(np.mean(e ** 2)) * 1e3) if len(e) else 0.0,
            f"{name}_max_mm": float(e.max() * 1e3) if len(e) else 0.0}


def _limit_usage(res: StreamResult, lim: Limits) -> dict[str, float]:
    """The largest share of each limit any streamed command used (1 = at the limit)."""
    return {name: float(np.max(np.abs(arr) / bound)) if len(arr) else 0.0 for name, arr, bound in
            (("velocity", res.qd, lim.velocity), ("acceleration", res.qdd, lim.acceleration),
             ("jerk", res.jerk, lim.jerk))}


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


BaxterPipeline = ArmPipeline  # the name before the arm backend was generalised (tests, benchmarks)
