"""baxter_sim camera feedback: what one observation costs, and what drawing in pieces costs.

    python benchmarks/camera_feedback.py [--duration 30] [--period 1.0] [--repeat 3]

Plans a portrait once (the profile's controller, open loop), then executes it on baxter_sim
twice per repeat: in one go, and observed every ``--period`` seconds of plan (each
observation: the new samples drawn as a piece ending at rest, then the camera rendered,
rectified and turned into darkness) and finished. Prints medians: the observation's wall and
CPU time (render + rectification, the robot's motion excluded), the wall time of both
executions, and the robot time the rests add (stream_seconds). Run it on an idle machine:
on a shared one the wall times are upper bounds and the CPU times are the better guide.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from ergoframe.basis import Basis
from ergoframe.interfaces import Job, Problem
from ergoframe.profile import build, load_profile
from ergoframe.run import RunDir
from ergoframe.target import Target, load_sample


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--period", type=float, default=1.0, help="seconds of plan between observations")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    prof = load_profile("baxter_sim")
    target = Target.from_grey(load_sample("portrait"), prof.size, "sample:portrait", prof.draw.contrast)
    basis = Basis(prof.draw.coefficients, prof.size)
    dyn = build("dynamics", prof.draw.dynamics, prof)
    ctl = build("controller", prof.draw.controller, prof)
    start = np.asarray(prof.draw.start) * np.asarray(prof.size)
    problem = Problem(basis=basis, phik=target.phi_k(basis), duration=args.duration, dt=prof.draw.dt,
                      x0=dyn.initial_state(start))
    plan = ctl.plan(problem, dyn)
    backend = build("backend", "baxter_sim", prof)
    step = max(1, int(round(args.period / prof.draw.dt)))

    once, pieces, wall_ms, cpu_ms, robot = [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(args.repeat):
            job = Job(profile=prof, target=target, problem=problem, controller=prof.draw.controller, dynamics=dyn)
            t0 = time.perf_counter()
            with RunDir(Path(tmp) / f"once{i}") as run:
                ex0 = backend.execute(plan, job, run)
            once.append(time.perf_counter() - t0)
            job = Job(profile=prof, target=target, problem=problem, controller=prof.draw.controller, dynamics=dyn)
            job.observer = obs = backend.observer(job, None)
            t0 = time.perf_counter()
            for upto in range(step, len(plan.t), step):
                obs.observe(plan, upto)
                # CPU of the observation alone: the shot after the piece was streamed.
                c0 = time.process_time()
                w0 = time.perf_counter()
                obs.look()
                cpu_ms.append(1e3 * (time.process_time() - c0))
                wall_ms.append(1e3 * (time.perf_counter() - w0))
            with RunDir(Path(tmp) / f"pieces{i}") as run:
                ex1 = backend.execute(plan, job, run)
            pieces.append(time.perf_counter() - t0)
            robot.append((ex0.seconds, ex1.seconds, ex1.summary["camera_feedback"]["pieces"]))
    r0, r1, n = robot[-1]
    print(f"baxter_sim camera feedback, {args.duration:g} s portrait plan, an observation every {args.period:g} s "
          f"of plan, median of {args.repeat}:")
    print(f"  observation (render + rectify + darkness): {statistics.median(wall_ms):.1f} ms wall, "
          f"{statistics.median(cpu_ms):.1f} ms CPU ({len(cpu_ms)} observations)")
    print(f"  execute in one go: {statistics.median(once):.2f} s wall; observed in {n} pieces and finished: "
          f"{statistics.median(pieces):.2f} s wall")
    print(f"  robot time (stream_seconds): {r0:.2f} s in one go, {r1:.2f} s in pieces "
          f"(+{(r1 - r0) / max(n - 1, 1):.2f} s per rest)")


if __name__ == "__main__":
    main()
