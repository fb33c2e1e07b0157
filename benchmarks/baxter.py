"""Baxter backend speed: IK of a 6000-point drawing, and 60 s of streaming at 1 kHz through Ruckig.

Targets (issue 4): IK ≤ 1 s, streaming ≤ 1 s. Prints medians over several runs.
usage: python benchmarks/baxter.py [--runs N]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from ergoframe.draw import draw
from ergoframe.run import read_csv
from ergoframe_plugins.backends.arm import BaxterParams, BaxterPipeline
from ergoframe_plugins.backends.arm.planning import PHASES


def drawing(n: int):
    """A real 6000-sample CFEC pen path (portrait, canvas 0.4 × 0.3 m), via the core."""
    prof = {"name": "bench", "backend": {"name": "canvas"}, "canvas": {"width": 0.4, "height": 0.3},
            "pen": {"width": 0.003}, "draw": {"duration": n * 0.01, "dt": 0.01, "coefficients": 40},
            "dynamics": {"single_integrator": {"pen_speed": 0.2}}}
    t, xy = canvas_plan(prof)
    return t[:n], xy[:n]


def profile_plan(**kw):
    """The pen path robots/baxter.yaml plans (60 s portrait), executed on the ideal canvas."""
    root = Path(__file__).resolve().parents[1]
    prof = yaml.safe_load((root / "robots/baxter.yaml").read_text())
    prof["name"], prof["backend"] = "baxter_plan", {"name": "canvas"}
    return canvas_plan(prof, **kw)


def canvas_plan(prof: dict, **kw):
    """t and the pen path of the profile ``prof`` (a dict) drawn on the ideal canvas."""
    d = Path(tempfile.mkdtemp())
    (d / "p.yaml").write_text(yaml.safe_dump(prof))
    res = draw(d / "p.yaml", out=d / "run", **kw)
    tr = read_csv(res.out / "trajectory.csv")
    return tr["t"], np.c_[tr["x"], tr["y"]]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()

    t, xy = drawing(6000)
    pipe = BaxterPipeline(BaxterParams())
    board = pipe.board((0.4, 0.3))
    P = board.points(xy)
    start = np.array(pipe.p.start_posture)
    pipe.arm.solve_path(P[:10], board.axis, start)  # compile the numba kernel once
    ik = []
    for _ in range(a.runs):
        t0 = time.perf_counter()
        Q = pipe.arm.solve_path(P, board.axis, start)
        ik.append(time.perf_counter() - t0)
    Pf, _ = pipe.arm.fk_many(Q)
    print(f"IK, {len(P)} points: median {statistics.median(ik):.3f} s "
          f"({statistics.median(ik) / len(P) * 1e6:.1f} µs/point), max residual "
          f"{np.linalg.norm(Pf - P, axis=1).max() * 1e3:.4f} mm  [target ≤ 1 s]")

    # 60 s of drawing at 1 kHz: the same pen path, solved and timed at 1 ms, then streamed.
    t60, xy60 = drawing(6000)
    fast = BaxterPipeline(BaxterParams(control_rate=1000.0))
    motion = fast.solve(t60, xy60, (0.4, 0.3))
    ref = motion.stacked()
    draw_ticks = int((ref["phase"] == PHASES.index("draw")).sum())
    st = []
    for _ in range(a.runs):
        t0 = time.perf_counter()
        res = fast.stream(motion)
        st.append(time.perf_counter() - t0)
    n = len(res.t)
    per60 = statistics.median(st) * 60000 / n
    print(f"Ruckig stream at 1 kHz: {n} ticks ({res.t[-1]:.1f} s of motion, {draw_ticks / 1000:.1f} s drawing) in "
          f"median {statistics.median(st):.3f} s = {per60:.3f} s per 60 s of motion "
          f"({statistics.median(st) / n * 1e6:.1f} µs/tick)  [target ≤ 1 s per 60 s]")
    ev = fast.evaluate(res, motion, t60, xy60)
    print(f"  at 1 kHz: time_scale {motion.info['time_scale']:.3f}, tracking max {ev['tracking_max_mm']:.3f} mm, "
          f"limit usage {ev['limit_usage']}")

    # Motion quality on the profile's own plans (CFEC portrait, PTO), at 100 Hz and 1 kHz.
    for tag, kw in (("portrait (cfec)", {}), ("pto, dt 0.01", {"controller": "pto", "dt": 0.01})):
        tp, xyp = profile_plan(**kw)
        for rate in (100.0, 1000.0):
            p = BaxterPipeline(BaxterParams(control_rate=rate))
            t0 = time.perf_counter()
            m = p.solve(tp, xyp, (0.4, 0.3))
            solve_s = time.perf_counter() - t0
            r = p.stream(m)
            e = p.evaluate(r, m, tp, xyp)
            use = ", ".join(f"{k} {v:.2f}" for k, v in e["limit_usage"].items())
            print(f"{tag} at {rate:g} Hz: time_scale {m.info['time_scale']:.3f} (slowed {m.info['slowed_fraction']:.0%}), "
                  f"tracking rms {e['tracking_rms_mm']:.3f} / max {e['tracking_max_mm']:.3f} mm "
                  f"(smoothing alone {m.info['smoothing_max_mm']:.2f} mm point-wise), pen height max "
                  f"{e['pen_height_max_mm']:.3f} mm, limit usage {use}, solve {solve_s:.2f} s")


if __name__ == "__main__":
    main()
