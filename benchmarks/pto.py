"""Planning speed of the pto controller (printed figures, medians over --repeats runs).

Target (issue 3): 60 s at dt = 0.01 (6000 steps), 100 iterations, ≤ 5 s of planning.
Then a scaling table over K = 10, 20, 40 and duration 30, 60, 120 s.

    python benchmarks/pto.py [--repeats 3] [--dynamics double_integrator] [--quick]

Every run is forced to take exactly ``--iterations`` descent steps (tolerance 0); a run whose
line search stops earlier is flagged. The letter N on the canvas profile's 18 × 20 cm sheet,
pen start at the centre, the profile's pto parameters.
"""
from __future__ import annotations

import argparse
import os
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
    params = prof.plugin_params("controller", "pto")
    return size, target, dyn, params


def run(size, target, dyn, params, K, duration, dt, iterations, repeats):
    PTO = registry.load("controller", "pto")
    basis = Basis(K, size)
    pb = Problem(basis=basis, phik=target.phi_k(basis), duration=duration, dt=dt,
                 x0=dyn.initial_state(np.asarray(size) / 2), seed=0)
    ctl = PTO(**{**params, "iterations": iterations, "tolerance": 0.0})
    times, plan = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan = ctl.plan(pb, dyn)
        times.append(time.perf_counter() - t0)
    info = plan.info
    return {
        "seconds": statistics.median(times),
        "iterations": info["iterations"],
        "stop": info["stop"],
        "per_iteration": info["seconds_per_iteration"],
        "initial": info["seconds_initial"],
        "us_per_step_iteration": 1e6 * info["seconds_per_iteration"] / pb.steps,
        "eps0": info["metric_initial"],
        "eps": info["metric"][-1],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--dynamics", default="double_integrator", help="for the scaling table")
    ap.add_argument("--quick", action="store_true", help="one repeat, no scaling table")
    a = ap.parse_args()
    reps = 1 if a.quick else a.repeats
    print(f"pto benchmark: {os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, median of {reps}")

    # Warm the numba caches so compile time is not counted.
    size, target, dyn, params = setup("single_integrator")
    run(size, target, dyn, params, 10, 2.0, 0.01, 2, 1)

    print(f"\n60 s, dt = 0.01 (6000 steps), {a.iterations} iterations; target ≤ 5 s")
    print(f"{'dynamics':<19}{'K':>4}{'plan s':>9}{'init s':>8}{'ms/it':>8}{'µs/step·it':>12}"
          f"{'ε initial':>11}{'ε final':>10}  stop")
    for dname in ("single_integrator", "double_integrator", "damped_spring"):
        size, target, dyn, params = setup(dname)
        for K in (10, 20):
            r = run(size, target, dyn, params, K, 60.0, 0.01, a.iterations, reps)
            flag = "" if r["iterations"] == a.iterations else f"  ({r['iterations']} iterations)"
            print(f"{dname:<19}{K:>4}{r['seconds']:>9.2f}{r['initial']:>8.2f}{1e3 * r['per_iteration']:>8.1f}"
                  f"{r['us_per_step_iteration']:>12.2f}{r['eps0']:>11.3g}{r['eps']:>10.3g}  {r['stop']}{flag}")

    if a.quick:
        return
    size, target, dyn, params = setup(a.dynamics)
    print(f"\nscaling: {a.dynamics}, dt = 0.01, {a.iterations} iterations, plan seconds (median of {reps})")
    durations = (30.0, 60.0, 120.0)
    print(f"{'K':>4}" + "".join(f"{f'{d:g} s':>10}" for d in durations))
    for K in (10, 20, 40):
        cells = [run(size, target, dyn, params, K, d, 0.01, a.iterations, reps)["seconds"] for d in durations]
        print(f"{K:>4}" + "".join(f"{c:>10.2f}" for c in cells))


if __name__ == "__main__":
    main()
