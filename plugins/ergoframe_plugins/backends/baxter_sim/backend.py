"""The ``baxter_sim`` backend: the baxter pipeline, played by a PyBullet simulation of the arm.

Planning, IK, reachability, approach and lift and the Ruckig stream are the ``baxter``
backend's :class:`BaxterPipeline`, unchanged. Where the real backend puts each command on the
wire, this one hands it to PyBullet's position control and steps the physics
``physics_substeps`` times per control tick; between ticks the joint servo follows the
commanded state (q + q̇ τ + ½ q̈ τ²), as a joint controller interpolating its set-point does
(simulation.py, in the world of world.py). The ink is what the simulated pen tip leaves where
it touches the board (ink.py). With ``--feedback camera`` the plan is carried out a replan
period at a time and seen by the simulated camera (camera.py, chunks.py).
"""
from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from ergoframe.interfaces import Backend

from ..baxter.pipeline import BaxterPipeline
from ..baxter.stream import StopRequest, StreamStopped, stop_on_signals
from .camera import CameraObserver
from .params import BaxterSimParams, CameraParams
from .simulation import SimWarning, Simulation
from .world import SimWorld, WorldConfig

__all__ = ["BaxterSimBackend", "BaxterSimParams", "CameraParams", "SimWarning"]


class BaxterSimBackend(Backend):
    """Baxter drawing on a board in a PyBullet simulation (parameters: BaxterSimParams, robots/baxter_sim.yaml)."""

    name = "baxter_sim"
    Params = BaxterSimParams
    cli_params = ("gui", "frames")  # `ergoframe draw --robot baxter_sim --gui --frames N`
    renamed_params: ClassVar[dict[str, str]] = {"pen_speed": "approach_speed"}  # old → new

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
            sim = Simulation(world, pipe, p, job, motion)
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
