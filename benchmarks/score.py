"""Speed of the scorecard and of the stroke planners (issue 12: scorecard of a 1440 × 1600
drawing ≤ 0.3 s; classic and salient plan a portrait in ≤ 5 s on one core).

    python benchmarks/score.py [--repeat 5]

Runs on one thread (BLAS and OpenCV). The scorecard is timed warm (imports done, as in a
script scoring many drawings) and the first call is printed apart; each planner is timed on
the canvas profile's portrait problem (120 s at dt = 2 ms, K = 50), its numba kernels
compiled (and cached) by a first call.
"""
from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)


def timed(fn, repeat):
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out), min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()

    from ergoframe import registry
    from ergoframe import score as S
    from ergoframe.basis import Basis
    from ergoframe.interfaces import Problem
    from ergoframe.profile import load_profile
    from ergoframe.target import Target, load_sample

    prof = load_profile("canvas")
    size, pen = prof.size, prof.pen.width
    portrait = load_sample("portrait")
    tgt = Target.from_grey(portrait, size, "sample:portrait")
    b = Basis(50, size)
    dyn = registry.load("dynamics", "single_integrator")(max_speed=0.75)
    pb = Problem(basis=b, phik=tgt.phi_k(b), duration=120.0, dt=0.002,
                 x0=dyn.initial_state(np.array([0.5, 0.5]) * np.array(size)), target=tgt.density)

    print("planner   plan [s] (median, min)   strokes   pen lifts")
    plans = {}
    for name in ("cfec", "classic", "salient"):
        ctl = registry.load("controller", name)(**({"cruise_speed": 0.75} if name == "cfec" else {}))
        ctl.plan(pb, dyn)  # compile / load the numba kernels
        med, best = timed(lambda: plans.__setitem__(name, ctl.plan(pb, dyn)), max(1, a.repeat // 2))
        info = plans[name].info
        print(f"{name:8s}  {med:6.2f} ({best:.2f})            {info.get('strokes', 1):7d}   {info.get('pen_lifts', 0):9d}")

    plan = plans["cfec"]
    with tempfile.TemporaryDirectory() as d:
        drawing = S.Drawing.from_path(plan.t, plan.pen, plan.pen_down, size, pen, source="cfec portrait")
        ink = drawing.ink()
        png = Path(d) / "drawing.png"
        cv2.imwrite(str(png), ink)
        raster = S.read_raster(png, size=size)
        t0 = time.perf_counter()
        S.scorecard(raster, portrait)
        cold = time.perf_counter() - t0
        print(f"\nscorecard of a {ink.shape[1]} x {ink.shape[0]} drawing (first call, imports included: {cold:.2f} s)")
        for label, dr in (("raster (drawing.png)", raster), ("pen path, rendered", drawing)):
            med, best = timed(lambda: S.scorecard(dr, portrait), a.repeat)
            print(f"  {label:22s} {med:.3f} s median, {best:.3f} s min")
        med, best = timed(lambda: S.read_raster(png, size=size), a.repeat)
        print(f"  {'reading the PNG':22s} {med:.3f} s median, {best:.3f} s min")


if __name__ == "__main__":
    main()
