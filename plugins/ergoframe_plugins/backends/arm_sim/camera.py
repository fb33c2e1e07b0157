"""Camera feedback: the drawing carried out a replan period at a time, and seen by a camera.

:class:`CameraObserver` (``--feedback camera``) keeps one simulation for the whole run. Each
``observe(plan, upto)`` solves and streams the plan samples since the last call
(:class:`~.chunks.ChunkPlanner`: the same IK, checks, pen lifts, time law and Ruckig stream
as an open-loop run, each piece ending at rest), then takes a picture and turns it into the
canvas's darkness with :class:`BoardRectifier`. ``finish`` draws the rest on the same
simulation and writes the run, so what the camera saw is what the run reports.

:class:`BoardRectifier` knows no simulator: it needs a grey image, a mask of where the board
is seen and the drawing area's four corners in the image. Here the corners are the area's
corners projected with the simulated camera's matrices; a real camera would find them from
markers at the corners (OpenCV's ArUco module) or from a calibration of its pose, and the
mask from the arm's model drawn at its measured joints.
"""
from __future__ import annotations

import time
import weakref

import cv2
import numpy as np

from ergoframe.errors import PlanningError
from ergoframe.interfaces import Observer

from ..arm.planning import Motion
from ..arm.stream import StopRequest, StreamResult, StreamStopped, stop_on_signals
from .chunks import ChunkPlanner
from .ink import INK_RGB, InkGrid
from .simulation import Simulation
from .view import camera_view
from .world import SimWorld, project

__all__ = ["BoardRectifier", "CameraObserver"]

ROI_MARGIN_PX = 3  # pixels read out around the drawing area's corners
EDGE_PX = 1  # rectified pixels next to what hides the board are not trusted either


def grey(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


class BoardRectifier:
    """Camera pixels → the canvas's darkness, H × W, row 0 at the top of the canvas.

    ``corners_px``: the drawing area's corners in the image, canvas top-left, top-right,
    bottom-right, bottom-left (pixel coordinates with (0, 0) at the image's top-left edge).
    A homography maps them to the rectangle; its width is the longer of the area's top and
    bottom edges in the image, so the camera's detail is kept and nothing is invented.
    """

    def __init__(self, corners_px: np.ndarray, size: tuple[float, float], black: float):
        c = np.asarray(corners_px, np.float64)
        self.W = max(8, int(round(max(np.linalg.norm(c[1] - c[0]), np.linalg.norm(c[2] - c[3])))))
        self.H = max(8, int(round(self.W * size[1] / size[0])))
        # OpenCV's pixel (i, j) is centred at (j, i): edges sit half a pixel out.
        dst = np.float32([[0, 0], [self.W, 0], [self.W, self.H], [0, self.H]]) - 0.5
        self.M = cv2.getPerspectiveTransform(np.float32(c - 0.5), dst)
        self.black = float(black)
        self.white: np.ndarray | None = None

    def warp(self, img: np.ndarray) -> np.ndarray:
        return cv2.warpPerspective(img, self.M, (self.W, self.H), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)

    def seen(self, visible: np.ndarray) -> np.ndarray:
        """Rectified pixels that show only board: the mask warped, then shrunk by EDGE_PX."""
        v = self.warp(visible.astype(np.float32)) > 0.999
        if EDGE_PX:
            v = cv2.erode(v.astype(np.uint8), np.ones((2 * EDGE_PX + 1,) * 2, np.uint8)).astype(bool)
        return v

    def calibrate(self, grey_blank: np.ndarray, visible: np.ndarray) -> None:
        """The paper's white, per rectified pixel, from a picture of the blank board (it holds
        the lighting's gradient); where something hid the board, the median white."""
        w = self.warp(grey_blank)
        v = self.seen(visible)
        fill = float(np.median(w[v])) if v.any() else float(np.median(w))
        self.white = np.where(v, w, fill).astype(np.float32)
        if not (self.white > self.black + 1.0).all():
            raise PlanningError(f"the camera's paper white ({float(self.white.min()):.0f}) is not brighter than the "
                                f"ink ({self.black:.0f}): check the camera and the lighting")

    def darkness(self, grey_now: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(darkness in [0, 1]: 0 at the paper's white, 1 at solid ink; the rectified pixels
        where the board is seen — elsewhere the darkness means nothing)."""
        assert self.white is not None, "calibrate first"
        d = np.clip((self.white - self.warp(grey_now)) / (self.white - self.black), 0.0, 1.0)
        return d.astype(np.float32), self.seen(visible)


def _coverage(d: np.ndarray) -> np.ndarray:
    return -np.log1p(-np.minimum(d, 0.999))


class CameraObserver(Observer):
    """The simulated arm drawing a replan period at a time, seen by the simulated camera."""

    def __init__(self, backend, job):
        self.backend, self.job = backend, job
        self.p = backend.params
        self.pipe = backend.pipeline()
        self.world: SimWorld | None = None
        self.sim: Simulation | None = None
        self.results: list[StreamResult] = []
        self.observe_ms: list[float] = []  # camera render + rectification, per observation
        self.sim_wall = 0.0
        self.load_seconds = 0.0
        self.frames: list[np.ndarray] = []
        self.hidden_share: list[float] = []  # of the drawing area hidden from the camera, per observation
        self._finalizer = None

    @property
    def started(self) -> bool:
        return self.sim is not None

    # -- Observer ----------------------------------------------------------------------------
    def observe(self, plan, upto: int) -> np.ndarray:
        if self.sim is None:
            self._start()
        t, xy = np.asarray(plan.t, float), np.asarray(plan.pen, float)
        pen_down = None if plan.pen_down is None else np.asarray(plan.pen_down, bool)
        upto = min(int(upto), len(t))
        self._check_unchanged(xy, pen_down, upto)
        motion = self.chunks.piece(t, xy, pen_down, upto)
        if motion is not None:
            self._stream(motion)
        self._record(xy, pen_down)
        t0 = time.perf_counter()
        d, seen = self.look()
        out = self._belief(d, seen, pen_down)
        self.observe_ms.append(1e3 * (time.perf_counter() - t0))
        if self.p.frames:
            self.frames.append(self.last_picture)  # animation.gif: what the camera read, each observation
        return out

    def look(self) -> tuple[np.ndarray, np.ndarray]:
        """One picture of the drawing area, rectified: (darkness, where the board is seen)."""
        rgb, visible, _ = self.sim.camera_shot(self.p.camera.width, self.p.camera.height, self.box)
        self.last_picture = rgb
        return self.rect.darkness(grey(rgb), visible)

    def _belief(self, d: np.ndarray, seen: np.ndarray, pen_down) -> np.ndarray:
        """What the camera sees where it sees the board. Where the arm hides it (the pen's
        latest ink is right under it): what was seen there last plus the ink the motion since
        then was commanded to leave, by the line model of the profile's pen (added as
        coverage, so it saturates like ink)."""
        pred = self._predict(pen_down)
        self.last_seen = np.where(seen, d, self.last_seen)
        self.pred_at_seen = np.where(seen, pred, self.pred_at_seen)
        added = np.maximum(_coverage(pred) - _coverage(self.pred_at_seen), 0.0)
        hidden = -np.expm1(-(_coverage(self.last_seen) + added))
        self.hidden_share.append(float(1.0 - seen.mean()))
        return np.where(seen, d, hidden).astype(np.float32)

    def _predict(self, pen_down) -> np.ndarray:
        """The commanded path's ink so far at the rectified resolution (the profile's pen)."""
        xs, g = self.chunks.xy_done, self.predicted
        for i in range(self._predicted_upto, self.chunks.done):
            if np.isfinite(xs[i, 0]):
                g.add(xs[i], True if pen_down is None else bool(pen_down[i]))
        self._predicted_upto = self.chunks.done
        return 1.0 - g.flush().astype(np.float32) / 255.0

    # -- the run -----------------------------------------------------------------------------
    def finish(self, plan, run_dir):
        """Draw the samples not observed yet on the same simulation, lift, return; write the run."""
        try:
            t, xy = np.asarray(plan.t, float), np.asarray(plan.pen, float)
            pen_down = None if plan.pen_down is None else np.asarray(plan.pen_down, bool)
            self._check_unchanged(xy, pen_down, self.chunks.done)
            motion = self.chunks.piece(t, xy, pen_down, len(t), final=True)
            if motion is not None:
                self._stream(motion)
            sim = self.sim
            sim.motion = self.chunks.motion(t, pen_down, xy)
            if self.p.frames:
                keep = np.unique(np.linspace(0, len(self.frames) - 1, min(self.p.frames, len(self.frames)))
                                 .round().astype(int))
                sim.frames = [self.frames[i] for i in keep]
            camera = sim.camera_image(self.p.camera.width, self.p.camera.height)
            ex = sim.finish(_concatenate(self.results, self.pipe.dt), t, xy, run_dir, camera, self.load_seconds,
                            self.sim_wall)
            ms = np.asarray(self.observe_ms)
            ex.summary["camera_feedback"] = {
                "observations": len(ms),
                "pieces": len(self.results),
                "observe_ms_median": float(np.median(ms)) if len(ms) else None,
                "observe_ms_max": float(ms.max()) if len(ms) else None,
                "rectified_px": [self.rect.W, self.rect.H],
                "hidden_share_median": float(np.median(self.hidden_share)) if self.hidden_share else None,
                "note": "each observation: the camera rendered, rectified into canvas coordinates and "
                        "converted to darkness; the arm rests at the end of each piece",
            }
            return ex
        finally:
            self.close()

    def close(self) -> None:
        if self._finalizer is not None:
            self._finalizer()
        self.world = None

    # -- inside ------------------------------------------------------------------------------
    def _start(self) -> None:
        """The world, with the arm at the start posture; reach over the whole canvas checked
        before anything moves; the blank board photographed for the paper's white."""
        job = self.job
        self.chunks = ChunkPlanner(self.pipe, self.pipe.board(job.size))
        self.chunks.check_canvas(job.size)
        wall0 = time.perf_counter()
        world = SimWorld(self.backend.world_config(job.pen_width), self.chunks.board)
        world.__enter__()
        self.world = world
        self._finalizer = weakref.finalize(self, world.close)
        self.load_seconds = time.perf_counter() - wall0
        try:
            self._calibrate(world)
        except BaseException:
            self.close()
            raise

    def _calibrate(self, world: SimWorld) -> None:
        job = self.job
        c = self.p.camera
        eye, target, up = camera_view(self.pipe, c, self.chunks.board, world)
        self.sim = Simulation(world, self.pipe, self.p, job, Motion([], self.pipe.dt, self.chunks.board,
                                                                    self.pipe.limits), (eye, target, up))
        self._xy = None
        view, proj = world.matrices(eye, target, up, c.fov, c.width, c.height)
        world.hide_unseen_base(c.width, c.height, view, proj)
        # Only the pixels around the drawing area are read out (a region of interest).
        corners = project(self.sim.area_corners(), view, proj, c.width, c.height)
        if not ((corners >= 0).all() and (corners[:, 0] <= c.width).all() and (corners[:, 1] <= c.height).all()):
            raise PlanningError(f"the drawing area is not wholly in the camera's picture (backend.params.camera: "
                                f"eye {np.round(eye, 3).tolist()}, target {np.round(target, 3).tolist()}, fov {c.fov:g}); camera feedback "
                                "needs to see all of it")
        u0, v0 = np.maximum(np.floor(corners.min(0)).astype(int) - ROI_MARGIN_PX, 0)
        u1, v1 = np.minimum(np.ceil(corners.max(0)).astype(int) + ROI_MARGIN_PX, (c.width, c.height))
        self.box = (int(u0), int(v0), int(u1), int(v1))
        rgb, visible, corners = self.sim.camera_shot(c.width, c.height, self.box)
        self.rect = BoardRectifier(corners, job.size, float(grey(np.uint8([[INK_RGB]]))[0, 0]))
        self.rect.calibrate(grey(rgb), visible)
        zero = np.zeros((self.rect.H, self.rect.W), np.float32)
        self.last_seen, self.pred_at_seen = zero, zero.copy()
        self.predicted = InkGrid(job.size, job.pen_width, width_px=self.rect.W)
        self._predicted_upto = 0

    def _stream(self, motion) -> None:
        wall0 = time.perf_counter()
        stop = StopRequest()
        with stop_on_signals(stop):
            res = self.pipe.stream(motion, send=self.sim.send, stop=stop, realtime=self.p.gui)
        self.sim_wall += time.perf_counter() - wall0
        if res.stopped:
            self.close()
            raise StreamStopped(f"stopped by {res.stopped} during camera feedback; no run directory written",
                                res.stopped, res)
        self.results.append(res)

    def _record(self, xy, pen_down) -> None:
        n = self.chunks.done
        self._xy = xy[:n].copy()
        self._down = None if pen_down is None else pen_down[:n].copy()

    def _check_unchanged(self, xy, pen_down, n: int) -> None:
        """A later plan must keep the samples already drawn: they cannot be undrawn."""
        if self._xy is None or not len(self._xy):
            return
        m = len(self._xy)
        if len(xy) < m or not np.array_equal(xy[:m], self._xy) or (
                (pen_down is None) != (self._down is None)
                or (pen_down is not None and not np.array_equal(pen_down[:m], self._down))):
            raise PlanningError(f"the plan changed samples the camera observer had already drawn (the first "
                                f"{m} of {len(xy)}); a controller with camera feedback may only replan what "
                                "is not drawn yet")

def _concatenate(results: list[StreamResult], dt: float) -> StreamResult:
    """The pieces' commands as one stream. Every piece starts with a tick at rest where the
    last ended; it was sent to the simulation, so it stays (one tick's hold)."""
    if not results:
        raise PlanningError("the plan never puts the pen down; there is nothing to draw")
    cat = {k: np.concatenate([getattr(r, k) for r in results]) for k in ("q", "qd", "qdd", "phase", "s")}
    jerk = np.zeros_like(cat["qdd"])
    jerk[1:] = np.diff(cat["qdd"], axis=0) / dt
    return StreamResult(t=np.arange(len(cat["q"])) * dt, jerk=jerk, **cat,
                        late_replans=sum(r.late_replans for r in results))
