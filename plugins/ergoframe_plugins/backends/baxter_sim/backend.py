"""The ``baxter_sim`` backend: the baxter pipeline, played by a PyBullet simulation of the arm.

Planning, IK, reachability, approach and lift and the Ruckig stream are the ``baxter``
backend's :class:`BaxterPipeline`, unchanged. Where the real backend puts each command on the
wire, this one hands it to PyBullet's position control and steps the physics
``physics_substeps`` times per control tick; between ticks the joint servo follows the
commanded state (q + q̇ τ + ½ q̈ τ²), as a joint controller interpolating its set-point does.
The ink is what the simulated pen tip leaves where it touches the board (ink.py).
"""
from __future__ import annotations

import dataclasses
import time
from array import array
import warnings

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ergoframe.errors import PlanningError
from ergoframe.interfaces import Backend, Execution

from ..baxter.params import BaxterParams
from ..baxter.pipeline import BaxterPipeline, motion_summary
from ..baxter.planning import PHASES
from ..baxter.stream import StopRequest, StreamStopped, stop_on_signals
from .ink import InkGrid, ink_likeness, overlay
from .world import SimWorld, WorldConfig, project

__all__ = ["BaxterSimBackend", "BaxterSimParams", "CameraParams", "SimWarning"]

Vec3 = tuple[float, float, float]
MIN_PHYSICS_RATE = 240.0  # Hz: below this PyBullet's contacts and servos get coarse


class SimWarning(UserWarning):
    """Something in the simulated drawing deserves a look (also listed in summary.json)."""


class CameraParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    eye: Vec3 = Field((0.05, -1.15, 0.62), description="camera position, base frame, m")
    target: Vec3 = Field((0.74, -0.66, 0.25), description="point the camera looks at, base frame, m")
    up: Vec3 = Field((0.0, 0.0, 1.0), description="camera up direction")
    fov: float = Field(38.0, gt=5.0, lt=150.0, description="vertical field of view, degrees")
    width: int = Field(640, ge=64, le=2048, description="camera.png width, px")
    height: int = Field(480, ge=48, le=2048, description="camera.png height, px")
    frame_width: int = Field(320, ge=64, le=1280, description="animation frame width, px (height keeps the aspect)")


class BaxterSimParams(BaxterParams):
    """The baxter backend's parameters (same board, arm, limits, stream) plus the simulation's.

    There is no transport: the simulation is where the commands go.
    """

    transport: None = Field(None, description="not used: the simulation receives the commands")
    gui: bool = Field(False, description="open PyBullet's window (needs a display) and stream in real time")
    physics_substeps: int = Field(3, ge=1, le=50, description="physics steps per control tick; "
                                  "physics rate = control_rate × substeps, at least 240 Hz")
    position_gain: float = Field(1.0, gt=0.0, le=1.0, description="PyBullet positionGain (1 tracks to ~0.1 mm)")
    velocity_gain: float = Field(1.0, ge=0.0, le=1.0, description="PyBullet velocityGain")
    gravity: bool = Field(True, description="simulate gravity (the servos hold the arm against it)")
    ink_reach: float = Field(0.001, gt=0.0, le=0.01, description="the tip inks within this distance of the board, m")
    press_depth: float = Field(0.0005, ge=-0.05, le=0.005,
                               description="the simulated board surface lies this far in front of the planned "
                               "plane, m (negative: behind it, a board measured too close)")
    tip_stiffness: float = Field(4000.0, gt=0.0, description="contact stiffness of the felt tip, N/m")
    tip_damping: float = Field(90.0, ge=0.0, description="contact damping of the felt tip, N·s/m")
    board_margin: float = Field(0.05, ge=0.0, le=1.0, description="board beyond the drawing area on each side, m")
    board_thickness: float = Field(0.02, gt=0.0, le=0.2, description="m")
    max_contact_force: float = Field(10.0, gt=0.0, description="pen force above this is reported, N")
    max_off_board: float = Field(0.03, ge=0.0, le=1.0,
                                 description="share of the drawing time the pen may be off the board before a warning")
    frames: int = Field(0, ge=0, le=2000, description="animation.gif frames over the whole motion (0: none)")
    camera: CameraParams = Field(default_factory=CameraParams)

    @model_validator(mode="after")
    def _physics_rate(self):
        rate = self.control_rate * self.physics_substeps
        if rate < MIN_PHYSICS_RATE - 1e-9:
            need = int(np.ceil(MIN_PHYSICS_RATE / self.control_rate))
            raise ValueError(f"physics rate control_rate × physics_substeps = {rate:g} Hz is below "
                             f"{MIN_PHYSICS_RATE:g} Hz; use physics_substeps ≥ {need}")
        return self


class BaxterSimBackend(Backend):
    """Baxter drawing on a board in a PyBullet simulation (parameters: BaxterSimParams, robots/baxter_sim.yaml)."""

    name = "baxter_sim"
    Params = BaxterSimParams

    def pipeline(self) -> BaxterPipeline:
        return BaxterPipeline(self.params)

    def world_config(self, pen_width: float) -> WorldConfig:
        p = self.params
        return WorldConfig(side=p.arm, pen_length=p.pen_length, pen_radius=max(0.5 * pen_width, 0.001),
                           physics_dt=1.0 / (p.control_rate * p.physics_substeps),
                           position_gain=p.position_gain, velocity_gain=p.velocity_gain,
                           tip_stiffness=p.tip_stiffness, tip_damping=p.tip_damping, press_depth=p.press_depth,
                           board_margin=p.board_margin, board_thickness=p.board_thickness,
                           gravity=p.gravity, gui=p.gui)

    def execute(self, plan, job, run_dir):
        if plan.pen_down is not None and not np.asarray(plan.pen_down, bool).all():
            raise PlanningError("the baxter_sim backend draws one continuous stroke; this plan lifts the pen "
                                "(pen_down has False samples), which it does not support yet")
        p = self.params
        pipe = self.pipeline()
        t, xy = np.asarray(plan.t, float), np.asarray(plan.pen, float)
        motion = pipe.solve(t, xy, job.size)  # unreachable boards fail here, before any physics
        wall0 = time.perf_counter()
        with SimWorld(self.world_config(job.pen_width), motion.board) as world:
            load_seconds = time.perf_counter() - wall0
            sim = _Simulation(world, pipe, p, job, motion)
            stop = StopRequest()
            with stop_on_signals(stop):
                res = pipe.stream(motion, send=sim.send, stop=stop, realtime=p.gui)
            if res.stopped:
                raise StreamStopped(
                    f"stopped by {res.stopped} at t = {res.t[res.stop_tick]:.2f} s of the simulated stream; "
                    "no run directory written", res.stopped, res)
            sim_wall = time.perf_counter() - wall0 - load_seconds
            camera = sim.camera_image(p.camera.width, p.camera.height)
        return sim.finish(res, t, xy, run_dir, camera, load_seconds, sim_wall)


class _Simulation:
    """The per-run state: what each streamed command does in the world, and what it left."""

    def __init__(self, world: SimWorld, pipe: BaxterPipeline, p: BaxterSimParams, job, motion):
        self.w, self.pipe, self.p, self.job, self.motion = world, pipe, p, job, motion
        self.size = job.size
        self.n = p.physics_substeps
        self.h = pipe.dt / self.n
        self.ink = InkGrid(job.size, job.pen_width)
        T = motion.board.T  # the canvas frame in the base frame, as plain tuples for send()
        self.canvas_origin, self.canvas_x, self.canvas_y, self.canvas_normal = (
            tuple(float(v) for v in T[:3, c]) for c in (3, 0, 1, 2))
        q0 = np.array(p.start_posture)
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
        total = len(motion.stacked()["t"])
        self.frame_ticks = set(np.linspace(0, total - 1, p.frames).round().astype(int).tolist()) if p.frames else set()

    # -- one control tick ------------------------------------------------------------------
    def send(self, k, tk, q, qd, qdd, phase) -> None:
        w, n = self.w, self.n
        tau = (np.arange(1, n + 1) * self.h)[:, None]
        targets = (q + qd * tau + 0.5 * qdd * tau * tau).tolist()
        rates = (qd + qdd * tau).tolist()
        (ox, oy, oz), (rx, ry, rz) = self.canvas_origin, self.canvas_x
        (ux, uy, uz), (nx, ny, nz) = self.canvas_y, self.canvas_normal
        Lx, Ly = self.size
        reach, m = self.p.ink_reach, self.p.board_margin
        for i in range(n):
            w.command(targets[i], rates[i])
            w.step()
            # Plain floats here: this runs at the physics rate, where numpy's overhead shows.
            at = w.tip_and_axis()
            tx, ty, tz = at[0]
            dx, dy, dz = tx - ox, ty - oy, tz - oz
            x, y = dx * rx + dy * ry + dz * rz, dx * ux + dy * uy + dz * uz
            # Height above the simulated surface (press_depth in front of the planned plane).
            above = dx * nx + dy * ny + dz * nz - self.p.press_depth
            # On the board body (the drawing area plus its margin); the grid keeps what falls
            # inside the drawing area.
            on = above <= reach and -m <= x <= Lx + m and -m <= y <= Ly + m
            self.ink.add((x, y), on)
            force, others = w.contacts(at)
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
        c = self.p.camera
        w = self.w
        view, proj = w.matrices(c.eye, c.target, c.up, c.fov, width, height)
        rgb, seg = w.render(width, height, view, proj)
        Lx, Ly = self.size
        corners = self.motion.board.points(np.array([[0.0, Ly], [Lx, Ly], [Lx, 0.0], [0.0, 0.0]]),
                                           self.p.press_depth)
        return overlay(rgb, seg, w.board, self.ink.flush(), project(corners, view, proj, width, height))

    # -- after the stream ------------------------------------------------------------------
    def finish(self, res, t, xy, run_dir, camera, load_seconds, sim_wall) -> Execution:
        p, job, pipe, motion = self.p, self.job, self.pipe, self.motion
        M = len(res.t)
        q_sim = np.array(self.q_sim[:M])  # state i is the robot at res.t[i]
        tip_sim = np.array(self.tip_sim[:M])
        ev = pipe.evaluate(dataclasses.replace(res, q=q_sim), motion, t, xy)
        d = res.phase_mask("draw")
        # The servo's own error: simulated tip against the commanded tip at the same instant.
        P_cmd, _ = pipe.arm.fk_many(res.q)
        e_servo = np.linalg.norm(tip_sim - P_cmd, axis=1)
        cxy, height = motion.board.canvas(tip_sim)
        above = height - p.press_depth

        ph = np.frombuffer(self.step_phase, np.int8)
        on = self.ink.touched
        force = np.frombuffer(self.step_force, float)
        drawing = ph == PHASES.index("draw")
        draw_steps = int(drawing.sum())
        on_share = float(on[drawing].mean()) if draw_steps else 0.0
        off_seconds = float((~on[drawing]).sum() * self.h)
        gap = _longest_run(~on[drawing]) * self.h
        max_force = float(force.max()) if len(force) else 0.0
        i_force = int(np.argmax(force)) if len(force) else 0
        force_draw = force[drawing]

        warns: list[str] = []
        draw_seconds = draw_steps * self.h
        if 1.0 - on_share > p.max_off_board:
            warns.append(f"the pen was off the board for {100 * (1 - on_share):.1f}% of the drawing "
                         f"({off_seconds:.2f} s of {draw_seconds:.2f} s, longest gap {gap:.2f} s; tip up to "
                         f"{float(np.max(np.frombuffer(self.step_height, float)[drawing])) * 1e3:.1f} mm above the board), more "
                         f"than max_off_board = {100 * p.max_off_board:g}%")
        if max_force > p.max_contact_force:
            over = float(np.mean(force > p.max_contact_force))
            warns.append(f"the largest pen contact force {max_force:.1f} N (at t = {i_force * self.h:.2f} s, "
                         f"{PHASES[self.step_phase[i_force]]}) exceeds max_contact_force = {p.max_contact_force:g} N; "
                         f"{100 * over:.1f}% of the physics steps were above it")
        if self.other_links:
            names = ", ".join(sorted(self.other_links))
            warns.append(f"robot links other than the pen touched the board: {names}")

        ink_img = self.ink.flush()
        ink_metric = ink_like = None
        if self.ink.has_ink():
            ink_metric = self.ink.metric(job.problem.basis, job.problem.phik)
            ink_like = ink_likeness(self.ink.density, job.target.density)
        else:
            warns.append("the pen left no ink on the board")
        for msg in warns:
            warnings.warn(msg, SimWarning, stacklevel=2)

        run_dir.write_png("ink.png", ink_img)
        run_dir.write_png("camera.png", cv2.cvtColor(camera, cv2.COLOR_RGB2BGR))
        if self.frames:
            run_dir.write_file("animation.gif", lambda path: _write_gif(path, self.frames, res.t[-1]))
        cols = {"t": res.t}
        for j, nm in enumerate(pipe.joint_names):
            cols[nm] = res.q[:, j]
        for j, nm in enumerate(pipe.joint_names):
            cols[f"{nm}_sim"] = q_sim[:, j]
        cols["phase"] = res.phase.astype(float)
        cols["tip_height"] = above
        cols["servo_error"] = e_servo
        run_dir.write_csv("joints.csv", cols)

        sim_seconds = len(ph) * self.h
        t_draw = res.t[d] - res.t[d][0]
        per_tick_force = force.reshape(-1, self.n).max(axis=1) if len(force) else np.zeros(0)
        tick_force = np.r_[0.0, per_tick_force][:M]
        summary = {
            "arm": p.arm,
            "control_rate": p.control_rate,
            "physics_rate": p.control_rate * p.physics_substeps,
            "ink_metric": ink_metric,
            "ink_metric_note": "ε of ink.png taken as a density against the target's φ_k (same K)",
            "ink_likeness": ink_like,
            "ink_pixels_fraction": float(np.mean(ink_img < 128)),
            "sim_tracking_rms_mm": ev["tracking_rms_mm"],
            "sim_tracking_max_mm": ev["tracking_max_mm"],
            "sim_tracking_note": "simulated pen tip's distance to the planned path while drawing",
            "sim_timing_rms_mm": ev["timing_rms_mm"],
            "sim_timing_max_mm": ev["timing_max_mm"],
            "servo_error_rms_mm": float(np.sqrt(np.mean(e_servo[d] ** 2)) * 1e3),
            "servo_error_max_mm": float(e_servo[d].max() * 1e3),
            "pen_on_board_share": on_share,
            "pen_off_board_seconds": off_seconds,
            "pen_off_board_longest_gap_seconds": gap,
            "contact_force_max_n": max_force,
            "contact_force_mean_drawing_n": float(force_draw.mean()) if len(force_draw) else 0.0,
            "contact_force_limit_n": p.max_contact_force,
            "contact_force_over_limit": max_force > p.max_contact_force,
            "tip_height_mm": {"min": float(np.min(above[d]) * 1e3), "max": float(np.max(above[d]) * 1e3)},
            "sim_seconds": sim_seconds,
            "wall_seconds": sim_wall,
            "load_seconds": load_seconds,
            "real_time_factor": sim_seconds / max(sim_wall, 1e-9),
            "frames": len(self.frames),
            **motion_summary(motion, ev, res),
            "board_pose_note": "maps canvas (x, y, height above the planned plane) to the base frame",
            "warnings": warns,
        }
        return Execution(t=t_draw, xy=cxy[d], summary=summary,
                         columns={"plan_t": res.s[d], "height": above[d], "force": tick_force[d]})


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
