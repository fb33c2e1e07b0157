"""baxter_sim speed (issue 5): 60 s of drawing simulated in ≤ 20 s of wall time on one core,
and the whole default command (`ergoframe draw --robot baxter_sim`) in ≤ 60 s.

    python benchmarks/baxter_sim.py [--repeat 3] [--whole 1]

Plans a 60 s portrait once with the profile's defaults, then times the backend's execution
(PyBullet load, streaming through Ruckig into the simulation, ink, camera) several times
and prints medians; then runs the default command as a user would, ``--whole`` times.
Run it on an otherwise idle machine: the figures are wall time.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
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
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--whole", type=int, default=1, help="runs of the whole default command (0: skip)")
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
    job = Job(profile=prof, target=target, problem=problem, controller=prof.draw.controller, dynamics=dyn)
    backend = build("backend", "baxter_sim", prof)

    walls, sims, totals, loads = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                with RunDir(Path(tmp) / f"run{i}") as run:
                    ex = backend.execute(plan, job, run)
            totals.append(time.perf_counter() - t0)
            s = ex.summary
            walls.append(s["wall_seconds"])
            sims.append(s["sim_seconds"])
            loads.append(s["load_seconds"])
    sim = statistics.median(sims)
    wall = statistics.median(walls)
    print(f"baxter_sim, {args.duration:g} s portrait drawing ({sim:.1f} s simulated: approach, drawing at time scale "
          f"{s['time_scale']:.2f}, lift, return), {s['physics_rate']:g} Hz physics, median of {args.repeat}:")
    print(f"  simulation (stream + physics + ink): {wall:.2f} s wall, real-time factor {sim / wall:.1f}x")
    print(f"  PyBullet world load: {statistics.median(loads):.2f} s")
    print(f"  whole execute (IK, load, simulation, camera, ink.png): {statistics.median(totals):.2f} s "
          f"(target: 60 s of drawing in <= 20 s)")
    if args.whole > 0:
        whole = []
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.whole):
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "ergoframe", "draw", "--robot", "baxter_sim", "--quiet",
                                "--out", str(Path(tmp) / f"default{i}")], check=True, capture_output=True)
                whole.append(time.perf_counter() - t0)
        d = prof.draw
        print(f"  whole default command ({d.duration:g} s {d.dynamics} plan, K = {d.coefficients}): "
              f"{statistics.median(whole):.1f} s, median of {args.whole} (target: <= 60 s)")


if __name__ == "__main__":
    main()
