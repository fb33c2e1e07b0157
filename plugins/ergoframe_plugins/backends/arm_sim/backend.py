"""The ``arm_sim`` backend: the arm pipeline, played by a PyBullet simulation of the arm.

Planning, IK, reachability, approach and lift and the Ruckig stream are the ``arm``
backend's :class:`ArmPipeline`, unchanged. Where the real backend puts each command on the
wire, this one hands it to PyBullet's position control and steps the physics
``physics_substeps`` times per control tick; between ticks the joint servo follows the
commanded state (q + q̇ τ + ½ q̈ τ²), as a joint controller interpolating its set-point does
(simulation.py, in the world of world.py). The ink is what the simulated pen tip leaves where
it touches the board (ink.py). With ``--feedback camera`` the plan is carried out a replan
period at a time and seen by the simulated camera (camera.py, chunks.py).
"""
from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from ergoframe.errors import deprecated
from ergoframe.interfaces import Backend

from ..arm.backend import ArmBackend
from ..arm.pipeline import ArmPipeline
from ..arm.stream import StopRequest, StreamStopped, stop_on_signals
from .camera import CameraObserver
from .params import ArmSimParams, BaxterSimParams, CameraParams
from .simulation import SimWarning, Simulation
from .view import camera_view
from .world import SimWorld, WorldConfig

__all__ = ["ArmSimBackend", "ArmSimParams", "BaxterSimBackend", "BaxterSimParams", "CameraParams", "SimWarning"]


class ArmSimBackend(Backend):
    """A serial arm drawing on a board in a PyBullet simulation (parameters: ArmSimParams; docs/arms.md)."""

    name = "arm_sim"
    Params = ArmSimParams
    cli_params = ("gui", "frames")  # `ergoframe draw --robot panda_sim --gui --frames N`
    renamed_params: ClassVar[dict[str, str]] = {"pen_speed": "approach_speed"}  # old → new

    def pipeline(self) -> ArmPipeline:
        return ArmPipeline(self.params)

    place = ArmBackend.place  # the same search: the simulated arm is the arm
    conformance_limits = ArmBackend.conformance_limits

    @classmethod
    def conformance_params(cls, kind: str, params) -> dict | None:
        """Backend-parameter overrides for the conformance suite: ``unreachable`` (a board far
        out of reach), ``paced`` (streaming at the robot's pace, so a signal lands mid-stream)."""
        if kind == "paced":
            return {"realtime": True}
        return ArmBackend.conformance_params(kind, params)

    def world_config(self, pen_width: float) -> WorldConfig:
        p = self.params
        return WorldConfig(chain=p.chain(), pen_offset=p.pen_mount.offset, pen_axis=p.pen_mount.axis, pen_radius=max(0.5 * pen_width, 0.001),
                           physics_dt=1.0 / (p.control_rate * p.physics_substeps),
                           solver_iterations=p.solver_iterations,
                           position_gain=p.position_gain, velocity_gain=p.velocity_gain,
                           tip_stiffness=p.tip_stiffness, tip_damping=p.tip_damping, press_depth=p.press_depth,
                           board_margin=p.board_margin, board_thickness=p.board_thickness,
                           gravity=p.gravity, gui=p.gui)

    def observer(self, job, run_dir) -> CameraObserver:
        """The simulated camera for ``--feedback camera``: it carries out the plan as it is
        handed over and sees the board (camera.py)."""
        return CameraObserver(self, job)

    def execute(self, plan, job, run_dir):
        obs = job.observer
        if isinstance(obs, CameraObserver):
            if obs.started:  # finish the drawing the camera has watched, on the same simulation
                return obs.finish(plan, run_dir)
            obs.close()
        p = self.params
        pipe = self.pipeline()
        t, xy = np.asarray(plan.t, float), np.asarray(plan.pen, float)
        motion = pipe.solve(t, xy, job.size, plan.pen_down)  # unreachable boards fail here, before any physics
        wall0 = time.perf_counter()
        with SimWorld(self.world_config(job.pen_width), motion.board) as world:
            load_seconds = time.perf_counter() - wall0
            sim = Simulation(world, pipe, p, job, motion, camera_view(pipe, p.camera, motion.board, world))
            stop = StopRequest()
            with stop_on_signals(stop):
                res = pipe.stream(motion, send=sim.send, stop=stop, realtime=p.gui or p.realtime)
            if res.stopped:
                raise StreamStopped(
                    f"stopped by {res.stopped} at t = {res.t[res.stop_tick]:.2f} s of the simulated stream; "
                    "no run directory written", res.stopped, res)
            sim_wall = time.perf_counter() - wall0 - load_seconds
            camera = sim.camera_image(p.camera.width, p.camera.height)
        return sim.finish(res, t, xy, run_dir, camera, load_seconds, sim_wall)


class BaxterSimBackend(ArmSimBackend):
    """The ``baxter_sim`` backend of earlier releases: the arm_sim backend with Baxter's facts
    from ``arm`` and ``pen_length``. Deprecated: use ``backend: {name: arm_sim}`` (robots/baxter_sim.yaml)."""

    name = "baxter_sim"
    Params = BaxterSimParams
    alias_of = "arm_sim"  # the conformance suite checks the backend it stands for

    def __init__(self, _where: str = "", **params: Any):
        deprecated("backend 'baxter_sim' is deprecated: use backend 'arm_sim' with the Baxter facts of "
                   "robots/baxter_sim.yaml (the old name is accepted until the next release)")
        super().__init__(_where, **params)
