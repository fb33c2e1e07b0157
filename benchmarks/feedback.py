"""Replan cost of ink-true CFEC (issue 13, must-be-true 4): ≤ 50 ms per second of drawing at K = 50.

    python benchmarks/feedback.py [--robot canvas] [--images portrait,chelsea,letter] [--repeats 3]

Plans each image with the profile's defaults (ink model, computed feedback, replan every
second) on one thread and prints the medians over the replans of: the replan itself (tidying
the strokes, the observer's rendering of the new ink, reading it back as coverage, the belief's
Fourier coefficients) and the planning of one second of drawing (the compiled feedback law),
both in ms per second of drawing, and the slowest replan seen. The first plan compiles and
is not counted.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ergoframe import gallery  # noqa: E402
from ergoframe.basis import Basis  # noqa: E402
from ergoframe.ink import ComputedObserver, Pen  # noqa: E402
from ergoframe.interfaces import Problem  # noqa: E402
from ergoframe.profile import build, load_profile  # noqa: E402
from ergoframe.target import Target, load_image  # noqa: E402


def plan_once(profile, name, K, feedback=True):
    tgt = Target.from_grey(load_image(gallery.path(name)), profile.size, name)
    d = profile.draw
    basis = Basis(K, profile.size)
    dyn = build("dynamics", d.dynamics, profile)
    ctl = build("controller", "cfec", profile)
    pen = Pen.of(profile)
    pb = Problem(basis=basis, phik=tgt.phi_k(basis), duration=d.duration, dt=d.dt,
                 x0=dyn.initial_state(np.asarray(d.start) * np.asarray(profile.size)), target=tgt.density, ink=pen)
    if feedback:
        pb.observe = ComputedObserver(profile.size, pen.width).observe
    return ctl.plan(pb, dyn).info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="canvas")
    ap.add_argument("--images", default="portrait,chelsea,letter")
    ap.add_argument("--coefficients", "-K", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    profile = load_profile(a.robot)
    names = [n for n in a.images.split(",") if n]
    plan_once(profile, names[0], a.coefficients)  # compile
    rep, per, worst = [], [], []
    for name in names:
        for _ in range(a.repeats):
            info = plan_once(profile, name, a.coefficients)
            T = info["replan_period_s"]
            rep.append(info["median_replan_s"] / T * 1e3)
            per.append(info["median_period_plan_s"] / T * 1e3)
            worst.append(info["max_replan_s"] / T * 1e3)
        r, q = np.median(rep[-a.repeats:]), np.median(per[-a.repeats:])
        print(f"{name:14s} replan {r:6.2f} ms/s   plan {q:6.2f} ms/s "
              f"({info['replans']} replans of {T:g} s)", flush=True)
    print(f"median over {len(rep)} plans, K = {a.coefficients}, {a.robot}: replan {np.median(rep):.2f} ms per "
          f"second of drawing, planning {np.median(per):.2f} ms per second, together "
          f"{np.median(np.add(rep, per)):.2f} ms/s (target ≤ 50); slowest replan {max(worst):.1f} ms/s")


if __name__ == "__main__":
    main()
