"""Speed of the arm backends for every arm profile (issue 14): IK of 6000 points ≤ 0.2 s,
Ruckig at 1 kHz ≤ 0.6 s per 60 s of motion, and each arm's default simulated drawing
(`ergoframe draw --robot PROFILE`, the whole command) ≤ 30 s wall. Prints medians of wall
time and, in brackets, of CPU time: on a machine shared with other work the CPU time is
what the wall time would be on an idle one (the work is single-threaded).

    python benchmarks/arms.py [--runs 3] [--whole 1] [--robots panda_sim,ur5_sim,...]
"""
from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ergoframe.profile import build, load_profile
from ergoframe_plugins.backends.arm.pipeline import ArmPipeline

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baxter import drawing  # noqa: E402 - the same 60 s pen path the Baxter benchmark uses

ARMS = ("baxter_sim", "panda_sim", "ur5_sim", "xarm7_sim", "so101_sim")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--whole", type=int, default=1, help="runs of the whole default command per arm (0: skip)")
    ap.add_argument("--robots", default=",".join(ARMS))
    a = ap.parse_args()
    t, xy0 = drawing(6000)  # 60 s of a portrait at 100 Hz on a 0.4 × 0.3 m canvas
    for robot in a.robots.split(","):
        prof = load_profile(robot)
        params = build("backend", prof.backend.name, prof).params
        size = prof.size
        xy = xy0 * np.asarray(size) / np.array([0.4, 0.3])  # the same drawing on this arm's canvas
        pipe = ArmPipeline(params)
        board = pipe.board(size)
        P = board.points(xy)
        start = pipe.start
        Q0 = pipe.arm.solve_path(P[:10], board.axis, start)  # compile and settle once
        ik, ik_cpu = [], []
        for _ in range(a.runs):
            t0, c0 = time.perf_counter(), time.process_time()
            Q = pipe.arm.solve_path(P, board.axis, start)
            ik.append(time.perf_counter() - t0)
            ik_cpu.append(time.process_time() - c0)
        Pf, _ = pipe.arm.fk_many(Q)
        del Q0
        fast = ArmPipeline(params.model_copy(update={"control_rate": 1000.0}))
        motion = fast.solve(t, xy, size)
        st, st_cpu = [], []
        for _ in range(a.runs):
            t0, c0 = time.perf_counter(), time.process_time()
            res = fast.stream(motion)
            st.append(time.perf_counter() - t0)
            st_cpu.append(time.process_time() - c0)
        per60 = statistics.median(st) * 60000 / len(res.t)
        per60_cpu = statistics.median(st_cpu) * 60000 / len(res.t)
        line = (f"{robot} ({len(params.joints)} joints): IK {len(P)} points median {statistics.median(ik):.3f} s "
                f"(cpu {statistics.median(ik_cpu):.3f}) [≤ 0.2], residual max {np.linalg.norm(Pf - P, axis=1).max() * 1e3:.4f} mm; Ruckig 1 kHz "
                f"{per60:.3f} s (cpu {per60_cpu:.3f}) per 60 s of motion [≤ 0.6] ({res.t[-1]:.0f} s streamed, time_scale "
                f"{motion.info['time_scale']:.2f})")
        if a.whole:
            walls, cpus = [], []
            for _ in range(a.whole):
                with tempfile.TemporaryDirectory() as d:
                    t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
                    subprocess.run([sys.executable, "-m", "ergoframe", "draw", "--robot", robot, "--quiet",
                                    "--out", str(Path(d) / "run")], check=True, capture_output=True)
                    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                    walls.append(time.perf_counter() - t0)
                    cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
            line += (f"; default drawing {statistics.median(walls):.1f} s wall (cpu {statistics.median(cpus):.1f}) "
                     "[≤ 30]")
        print(line, flush=True)


if __name__ == "__main__":
    main()
