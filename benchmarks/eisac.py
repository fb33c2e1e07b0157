"""Planning speed of the eisac controller (printed figures, medians over --repeats runs).

Target (issue 3): 60 s, K = 20, double integrator ≤ 3 s of planning after warm-up.
Then a scaling table over K = 10, 20, 40 and duration 30, 60, 120 s, and the Python path
(any nonlinear model) timed on the double integrator with its linear model hidden.

    python benchmarks/eisac.py [--repeats 3] [--dynamics double_integrator] [--quick]

The letter N on the canvas profile's 18 × 20 cm sheet at the profile's dt, pen start at the
centre, the profile's eisac parameters. ε at the end is printed beside each time so a speed-up
that breaks the controller shows.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from ergoframe import registry
from ergoframe.basis import Basis
from ergoframe.interfaces import Problem
from ergoframe.profile import build, load_profile
from ergoframe.target import Target, render_text


def setup(dyn_name: str):
    prof = load_profile("canvas")
    size = prof.size
    target = Target.from_grey(render_text("N", aspect=size[0] / size[1]), size, "text:N", "auto")
    dyn = build("dynamics", dyn_name, prof)
    return prof, size, target, dyn, prof.plugin_params("controller", "eisac")


def run(size, target, dyn, params, K, duration, dt, repeats):
    EISAC = registry.load("controller", "eisac")
    basis = Basis(K, size)
    pb = Problem(basis=basis, phik=target.phi_k(basis), duration=duration, dt=dt,
                 x0=dyn.initial_state(np.asarray(size) / 2), seed=0)
    ctl = EISAC(**params)
    times, plan = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan = ctl.plan(pb, dyn)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), basis.metric(basis.c_k(plan.pen), pb.phik), plan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dynamics", default="double_integrator")
    ap.add_argument("--quick", action="store_true", help="skip the scaling table")
    a = ap.parse_args()

    prof, size, target, dyn, params = setup(a.dynamics)
    dt = prof.draw.dt
    run(size, target, dyn, params, 20, 1.0, dt, 1)  # warm-up: JIT compile / cache load

    sec, eps, plan = run(size, target, dyn, params, 20, 60.0, dt, a.repeats)
    steps = int(round(60.0 / dt))
    print(f"eisac + {a.dynamics}, K = 20, 60 s at dt = {dt:g} ({steps} steps), "
          f"median of {a.repeats}: {sec:.2f} s planning ({60.0 / sec:.0f}× real time, "
          f"{1e6 * sec / steps:.1f} µs per step), ε = {eps:.3g}  [target ≤ 3 s]")
    print(f"  {plan.info}")
    if dyn.name in ("single_integrator", "double_integrator"):
        sec, eps, _ = run(size, target, dyn, {**params, "nominal": "descent"}, 20, 60.0, dt, a.repeats)
        print(f"  nominal 'descent' (CFEC's law as feedback nominal): {sec:.2f} s planning, "
              f"ε = {eps:.3g}")

    if not a.quick:
        print("\nscaling (median seconds of planning; ε at the end in brackets)")
        durations = (30.0, 60.0, 120.0)
        print(f"{'K':>4} | " + " | ".join(f"{d:>17g} s" for d in durations))
        for K in (10, 20, 40):
            cells = []
            for d in durations:
                s, e, _ = run(size, target, dyn, params, K, d, dt, a.repeats)
                cells.append(f"{s:7.2f} s ({e:.2e})")
            print(f"{K:>4} | " + " | ".join(cells), flush=True)

    # The Python path (used for every nonlinear model): same algorithm, dynamics called from
    # Python. Timed on a short run, scaled per step.
    cls = type(dyn)
    hidden = type(f"Python{cls.__name__}", (cls,), {"linear_model": lambda self: None})
    slow = hidden(**dyn.get_params())
    sec, eps, plan = run(size, target, slow, params, 20, 2.0, dt, 1)
    steps = int(round(2.0 / dt))
    print(f"\npython path ({a.dynamics} with its linear model hidden), K = 20, 2 s: "
          f"{sec:.2f} s, {1e3 * sec / steps:.2f} ms per step "
          f"({2.0 / sec:.1f}× real time; {plan.info['path']})")


if __name__ == "__main__":
    main()
