"""One simulated run: each streamed command stepped through the physics, and what it left.

:class:`Simulation` receives the stream's commands (``send``), steps the world
``physics_substeps`` times per control tick and logs, per physics step, the phase, the pen's
contact force, the tip's height and where it inked; ``finish`` turns that into the run's
figures, warnings, files and summary, one named step each.
"""
from __future__ import annotations

import dataclasses
import warnings
from array import array
from dataclasses import dataclass

import cv2
import numpy as np

from ergoframe.interfaces import Execution

from ..arm.pipeline import ArmPipeline, drawing_span, motion_summary
from ..arm.planning import PHASES
from ..arm.stream import StreamResult
from .ink import InkGrid, ink_likeness, overlay
from .params import ArmSimParams
from .world import SimWorld, crop_projection, project

__all__ = ["Simulation", "SimWarning"]


class SimWarning(UserWarning):
    """Something in the simulated drawing deserves a look (also listed in summary.json)."""


class Simulation:
    """The per-run state: what each streamed command does in the world, and what it left."""

    def __init__(self, world: SimWorld, pipe: ArmPipeline, p: ArmSimParams, job, motion, view):
        self.w, self.pipe, self.p, self.job, self.motion = world, pipe, p, job, motion
        self.view = view  # camera (eye, target, up), root frame
        self.size = job.size
        self.n = p.physics_substeps
        self.h = pipe.dt / self.n
        # The grid's resolution follows the profile's pen; the line is the pen's actual width.
        self.ink = InkGrid(job.size, job.pen_width, line_width=p.ink_width)
        T = motion.board.T  # the canvas frame in the base frame, as plain tuples for send()
        self.canvas_origin, self.canvas_x, self.canvas_y, self.canvas_normal = (
            tuple(float(v) for v in T[:3, c]) for c in (3, 0, 1, 2))
        q0 = pipe.start
        world.reset_arm(q0)
        self.q_sim = [world.joints()[0]]
        self.tip_sim = [world.tip()]
        # One entry per physics step (≈ 335 000 in the default run): compact typed arrays.
        # Whether the tip touched the board is self.ink.touched, in the same order.
        self.step_phase = array("b")
        self.step_force = array("d")
        self.step_height = array("d")
        self.other_links: set[str] = set()
        self.frames: list[np.ndarray] = []
        # A motion solved piece by piece (camera feedback) comes without segments: its
        # observer keeps one frame per observation instead.
        total = len(motion.stacked()["t"]) if motion.segments else 0
        self.frame_ticks = set(np.linspace(0, total - 1, p.frames).round().astype(int).tolist()) \
            if p.frames and total else set()

    # -- one control tick ------------------------------------------------------------------
    def send(self, k, tk, q, qd, qdd, phase) -> None:
        w, n = self.w, self.n
        tau = (np.arange(1, n + 1) * self.h)[:, None]
        targets = (q + qd * tau + 0.5 * qdd * tau * tau).tolist()
        rates = (qd + qdd * tau).tolist()
        (ox, oy, oz), (rx, ry, rz) = self.canvas_origin, self.canvas_x
        (ux, uy, uz), (nx, ny, nz) = self.canvas_y, self.canvas_normal
        Lx, Ly = self.size
        reach, m, depth = self.p.ink_reach, self.p.board_margin, self.p.press_depth
        # Plain floats and bound methods here: this runs at the physics rate, where numpy's and
        # attribute lookups' overhead shows.
        command, step, tip_and_axis, contacts, add = w.command, w.step, w.tip_and_axis, w.contacts, self.ink.add
        for i in range(n):
            command(targets[i], rates[i])
            step()
            at = tip_and_axis()
            tx, ty, tz = at[0]
            dx, dy, dz = tx - ox, ty - oy, tz - oz
            x, y = dx * rx + dy * ry + dz * rz, dx * ux + dy * uy + dz * uz
            # Height above the simulated surface (press_depth in front of the planned plane).
            above = dx * nx + dy * ny + dz * nz - depth
            # On the board body (the drawing area plus its margin); the grid keeps what falls
            # inside the drawing area.
            on = above <= reach and -m <= x <= Lx + m and -m <= y <= Ly + m
            add((x, y), on)
            force, others = contacts(at)
            if others:
                self.other_links.update(others)
            self.step_phase.append(phase)
            self.step_force.append(force)
            self.step_height.append(above)
        self.q_sim.append(w.joints()[0])
        self.tip_sim.append(np.array(at[0]))  # the last substep's tip: the state at this tick
        if k in self.frame_ticks:
            self.frames.append(self.camera_image(self.p.camera.frame_width,
                                                 max(2, round(self.p.camera.frame_width * self.p.camera.height
                                                              / self.p.camera.width))))

    def camera_image(self, width: int, height: int) -> np.ndarray:
        return self.camera_shot(width, height)[0]

    def camera_shot(self, width: int, height: int, box: tuple[int, int, int, int] | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The camera's RGB image with the ink on the board, where the board is seen (a bool
        mask: the arm in front of it hides it), and the drawing area's corners in the image
        (pixels; canvas top-left, top-right, bottom-right, bottom-left). ``box`` (u0, v0, u1,
        v1): only those pixels of the width × height image, the same as a crop of it."""
        c = self.p.camera
        w = self.w
        eye, target, up = self.view
        view, proj = w.matrices(eye, target, up, c.fov, width, height)
        if box is not None:
            proj = crop_projection(proj, width, height, box)
            width, height = box[2] - box[0], box[3] - box[1]
        rgb, seg = w.render(width, height, view, proj)
        corners_px = project(self.area_corners(), view, proj, width, height)
        return overlay(rgb, seg, w.board, self.ink.flush(), corners_px), seg == w.board, corners_px

    def area_corners(self) -> np.ndarray:
        """The drawing area's corners on the simulated surface, base frame: canvas top-left,
        top-right, bottom-right, bottom-left."""
        Lx, Ly = self.size
        return self.motion.board.points(np.array([[0.0, Ly], [Lx, Ly], [Lx, 0.0], [0.0, 0.0]]), self.p.press_depth)

    # -- after the stream ------------------------------------------------------------------
    def finish(self, res: StreamResult, t, xy, run_dir, camera: np.ndarray, load_seconds: float,
               sim_wall: float) -> Execution:
        """The run's figures, warnings, files and summary, from what the stream left."""
        track = self._tracking(res, t, xy)
        contact = self._contact()
        ink = self._ink()
        warns = self._warnings(contact, ink)
        for msg in warns:
            warnings.warn(msg, SimWarning, stacklevel=2)
        self._write_files(run_dir, res, camera, track, ink.image)
        summary = self._summary(res, track, contact, ink, warns, load_seconds, sim_wall)
        span = drawing_span(res)  # first stroke's start to last one's end, pen lifts included
        pen = res.phase_mask("draw")[span]
        t_draw = res.t[span] - res.t[span][0]
        tick_force = contact.per_tick(self.n, len(res.t))
        return Execution(t=t_draw, xy=track.cxy[span], summary=summary, seconds=float(res.t[-1]),
                         pen_down=None if pen.all() else pen,
                         columns={"plan_t": res.s[span], "height": track.above[span], "force": tick_force[span]})

    def _tracking(self, res: StreamResult, t, xy) -> _Tracking:
        """The simulated robot per control tick, against the plan and against the commands."""
        pipe = self.pipe
        M = len(res.t)
        q_sim = np.array(self.q_sim[:M])  # state i is the robot at res.t[i]
        tip_sim = np.array(self.tip_sim[:M])
        ev = pipe.evaluate(dataclasses.replace(res, q=q_sim), self.motion, t, xy)
        # The servo's own error: simulated tip against the commanded tip at the same instant.
        P_cmd, _ = pipe.arm.fk_many(res.q)
        e_servo = np.linalg.norm(tip_sim - P_cmd, axis=1)
        cxy, height = self.motion.board.canvas(tip_sim)
        return _Tracking(q_sim, ev, e_servo, cxy, height - self.p.press_depth)

    def _contact(self) -> _Contact:
        """The pen on the board per physics step: touching or not, the contact force."""
        ph = np.frombuffer(self.step_phase, np.int8)
        on = self.ink.touched
        force = np.frombuffer(self.step_force, float)
        drawing = ph == PHASES.index("draw")
        draw_steps = int(drawing.sum())
        return _Contact(
            phase=ph, force=force, drawing=drawing, draw_seconds=draw_steps * self.h,
            on_share=float(on[drawing].mean()) if draw_steps else 0.0,
            off_seconds=float((~on[drawing]).sum() * self.h),
            longest_gap=_longest_run(~on[drawing]) * self.h,
            max_force=float(force.max()) if len(force) else 0.0,
            i_force=int(np.argmax(force)) if len(force) else 0)

    def _ink(self) -> _Ink:
        """The ink on the board and how it compares with the target (None without ink)."""
        image = self.ink.flush()
        if not self.ink.has_ink():
            return _Ink(image, None, None)
        job = self.job
        return _Ink(image, self.ink.metric(job.problem.basis, job.problem.phik),
                    ink_likeness(self.ink.density, job.target.density))

    def _warnings(self, contact: _Contact, ink: _Ink) -> list[str]:
        p = self.p
        warns: list[str] = []
        if 1.0 - contact.on_share > p.max_off_board:
            highest = float(np.max(np.frombuffer(self.step_height, float)[contact.drawing]))
            warns.append(f"the pen was off the board for {100 * (1 - contact.on_share):.1f}% of the drawing "
                         f"({contact.off_seconds:.2f} s of {contact.draw_seconds:.2f} s, longest gap "
                         f"{contact.longest_gap:.2f} s; tip up to {highest * 1e3:.1f} mm above the board), more "
                         f"than max_off_board = {100 * p.max_off_board:g}%")
        if contact.max_force > p.max_contact_force:
            over = float(np.mean(contact.force > p.max_contact_force))
            warns.append(f"the largest pen contact force {contact.max_force:.1f} N (at t = "
                         f"{contact.i_force * self.h:.2f} s, {PHASES[self.step_phase[contact.i_force]]}) exceeds "
                         f"max_contact_force = {p.max_contact_force:g} N; "
                         f"{100 * over:.1f}% of the physics steps were above it")
        if self.other_links:
            names = ", ".join(sorted(self.other_links))
            warns.append(f"robot links other than the pen touched the board: {names}")
        if ink.metric is None:
            warns.append("the pen left no ink on the board")
        return warns

    def _write_files(self, run_dir, res: StreamResult, camera: np.ndarray, track: _Tracking,
                     ink_image: np.ndarray) -> None:
        """ink.png, camera.png, animation.gif (with frames) and joints.csv (commanded and
        simulated joints, tip height, servo error)."""
        run_dir.write_png("ink.png", ink_image)
        run_dir.write_png("camera.png", cv2.cvtColor(camera, cv2.COLOR_RGB2BGR))
        if self.frames:
            run_dir.write_file("animation.gif", lambda path: _write_gif(path, self.frames, res.t[-1]))
        names = self.pipe.joint_names
        cols = {"t": res.t}
        for j, nm in enumerate(names):
            cols[nm] = res.q[:, j]
        for j, nm in enumerate(names):
            cols[f"{nm}_sim"] = track.q_sim[:, j]
        cols["phase"] = res.phase.astype(float)
        cols["tip_height"] = track.above
        cols["servo_error"] = track.e_servo
        run_dir.write_csv("joints.csv", cols)

    def _summary(self, res: StreamResult, track: _Tracking, contact: _Contact, ink: _Ink,
                 warns: list[str], load_seconds: float, sim_wall: float) -> dict:
        p, ev = self.p, track.ev
        d = res.phase_mask("draw")
        e_servo, above = track.e_servo, track.above
        force_draw = contact.force[contact.drawing]
        sim_seconds = len(contact.phase) * self.h
        return {
            "arm": p.robot_label,
            "joints": list(p.joints),
            "control_rate": p.control_rate,
            "physics_rate": p.control_rate * p.physics_substeps,
            "ink_metric": ink.metric,
            "ink_metric_note": "ε of ink.png taken as a density against the target's φ_k (same K)",
            "ink_likeness": ink.likeness,
            "ink_pixels_fraction": float(np.mean(ink.image < 128)),
            "sim_tracking_rms_mm": ev["tracking_rms_mm"],
            "sim_tracking_max_mm": ev["tracking_max_mm"],
            "sim_tracking_note": "simulated pen tip's distance to the planned path while drawing",
            "sim_timing_rms_mm": ev["timing_rms_mm"],
            "sim_timing_max_mm": ev["timing_max_mm"],
            "servo_error_rms_mm": float(np.sqrt(np.mean(e_servo[d] ** 2)) * 1e3),
            "servo_error_max_mm": float(e_servo[d].max() * 1e3),
            "pen_on_board_share": contact.on_share,
            "pen_off_board_seconds": contact.off_seconds,
            "pen_off_board_longest_gap_seconds": contact.longest_gap,
            "contact_force_max_n": contact.max_force,
            "contact_force_mean_drawing_n": float(force_draw.mean()) if len(force_draw) else 0.0,
            "contact_force_limit_n": p.max_contact_force,
            "contact_force_over_limit": contact.max_force > p.max_contact_force,
            "tip_height_mm": {"min": float(np.min(above[d]) * 1e3), "max": float(np.max(above[d]) * 1e3)},
            "sim_seconds": sim_seconds,
            "wall_seconds": sim_wall,
            "load_seconds": load_seconds,
            "real_time_factor": sim_seconds / max(sim_wall, 1e-9),
            "frames": len(self.frames),
            **motion_summary(self.motion, ev, res),
            "board_pose_note": "maps canvas (x, y, height above the planned plane) to the base frame",
            "warnings": warns,
        }


@dataclass
class _Tracking:
    """Per control tick: the simulated joints, the pipeline's evaluation of them against the
    plan, the servo error (simulated vs commanded tip, m), the tip's canvas position and its
    height above the simulated surface."""

    q_sim: np.ndarray
    ev: dict
    e_servo: np.ndarray
    cxy: np.ndarray
    above: np.ndarray


@dataclass
class _Contact:
    """Per physics step: the phase index and the pen's contact force (N); and what they add
    up to over the drawing."""

    phase: np.ndarray
    force: np.ndarray
    drawing: np.ndarray  # the steps of the drawing phase
    draw_seconds: float
    on_share: float  # of the drawing's steps with the tip on the board
    off_seconds: float
    longest_gap: float  # s
    max_force: float
    i_force: int  # the step of max_force

    def per_tick(self, substeps: int, ticks: int) -> np.ndarray:
        """The largest force of each control tick's substeps (tick 0, before any step: 0)."""
        per_tick = self.force.reshape(-1, substeps).max(axis=1) if len(self.force) else np.zeros(0)
        return np.r_[0.0, per_tick][:ticks]


@dataclass
class _Ink:
    image: np.ndarray  # ink.png: 255 clean board, 0 full ink
    metric: float | None  # ε of the ink as a density
    likeness: float | None


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return int((edges[1::2] - edges[::2]).max())


def _write_gif(path, frames: list[np.ndarray], seconds: float) -> None:
    from PIL import Image

    ms = max(20, int(round(1000 * min(seconds / max(len(frames), 1), 0.2))))
    imgs = [Image.fromarray(f) for f in frames]
    # One shared palette keeps the file small and stops colours flickering frame to frame.
    pal = imgs[-1].quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    seq = [im.quantize(palette=pal, dither=Image.Dither.NONE) for im in imgs]
    seq[0].save(path, format="GIF", save_all=True, append_images=seq[1:], duration=ms, loop=0, optimize=True)
