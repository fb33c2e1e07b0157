"""Foundation benchmarks (issue: speed of the ergodic core). Prints each figure.

    python benchmarks/run.py

Medians over repeated runs after warm-up, on one core (numba is single-threaded here).
"""
from __future__ import annotations

import os

# One core, as the targets are stated: a multi-threaded BLAS on a shared 2-core machine
# spends more time waiting for its threads than computing a 512 × 512 product.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import statistics
import subprocess
import sys
import time

import numpy as np

from ergoframe import registry
from ergoframe.basis import Basis
from ergoframe.interfaces import Problem
from ergoframe.target import Target, load_sample, render_text


def median_time(fn, repeat: int) -> float:
    fn()  # warm-up (JIT, caches)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_phi_k() -> None:
    img = np.random.default_rng(0).random((512, 512))
    b = Basis(20, (1.0, 1.0))
    tables = b.grid_tables(512, 512)
    t_tab = median_time(lambda: b.phi_k(img, tables), 50)
    t_all = median_time(lambda: b.phi_k(img), 50)
    print(f"phi_k 512x512, K=20: {t_tab * 1e3:.3f} ms with cached tables, {t_all * 1e3:.3f} ms building them "
          f"(target <= 2 ms)")


def bench_cfec() -> None:
    size = (0.18, 0.20)
    tgt = Target.from_grey(render_text("N", aspect=0.9), size, "text:N")
    cfec = registry.load("controller", "cfec")()
    for dyn_name, params in (("single_integrator", {"pen_speed": 0.75}), ("double_integrator", {"max_acceleration": 200.0})):
        dyn = registry.load("dynamics", dyn_name)(**params)
        for K in (20, 50):
            b = Basis(K, size)
            prob = Problem(basis=b, phik=tgt.phi_k(b), duration=60.0, dt=0.01,
                           x0=dyn.initial_state(np.array([0.09, 0.1])))
            t = median_time(lambda: cfec.plan(prob, dyn), 9)
            note = " (target <= 10 ms)" if K == 20 else ""
            print(f"cfec {dyn_name}, 60 s at dt=0.01 (6000 steps), K={K}: {t * 1e3:.2f} ms{note}")


STARTUP_PROBE = """
import time, numpy as np
t0 = time.perf_counter()
import ergoframe.cli, ergoframe.draw
from ergoframe import registry
from ergoframe.basis import Basis
from ergoframe.interfaces import Problem
from ergoframe.profile import load_profile
prof = load_profile("canvas")
dyn = registry.load("dynamics", "single_integrator")()
ctl = registry.load("controller", "cfec")()
b = Basis(20, prof.size)
ctl.plan(Problem(b, np.zeros((20, 20)), 0.05, 0.01, dyn.initial_state(np.array([0.1, 0.1]))), dyn)
print(time.perf_counter() - t0)
"""


def bench_startup() -> None:
    """`ergoframe draw` start-up overhead: interpreter, imports, plugin discovery, profile, and
    the numba cache load on the first plan call — everything before real planning starts."""
    import tempfile

    inner, walls = [], []
    for _ in range(6):
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", STARTUP_PROBE], check=True, capture_output=True, text=True)
        walls.append(time.perf_counter() - t0)
        inner.append(float(out.stdout.strip()))
    print(f"ergoframe draw start-up overhead (process start to first plan, incl. JIT cache load): "
          f"{statistics.median(walls[1:]):.2f} s (of which imports+JIT {statistics.median(inner[1:]):.2f} s; "
          "target <= 2 s)")
    tiny = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "ergoframe.cli", "draw", "--text", "N", "--duration", "1",
                            "-K", "20", "--out", f"{d}/r", "--quiet"], check=True, capture_output=True)
            tiny.append(time.perf_counter() - t0)
    print(f"  whole `ergoframe draw --text N --duration 1` incl. writing all six files: {statistics.median(tiny):.2f} s")


def bench_default_run() -> None:
    import json
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ergoframe.cli", "draw", "--out", f"{d}/r", "--quiet"],
                       check=True, capture_output=True)
        wall = time.perf_counter() - t0
        s = json.load(open(f"{d}/r/summary.json"))
    print(f"default `ergoframe draw` (portrait, K={s['coefficients']}, {s['duration']:g} s at dt={s['dt']}): "
          f"planning {s['plan_seconds']:.2f} s, whole command {wall:.2f} s")


if __name__ == "__main__":
    load_sample("portrait")
    bench_phi_k()
    bench_cfec()
    bench_startup()
    bench_default_run()
