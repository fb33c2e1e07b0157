"""Sweep throughput (issue 15): runs per minute of a 16-point grid on a Dask LocalCluster of 1
and of 2 worker processes, and the cost per point against drawing the same points in a loop.

    python benchmarks/sweep.py [--repeat 3] [--duration 2]

Each figure is the median of ``--repeat`` rounds, every round into a fresh directory (so a
sweep does all its work: nothing is resumed). The sweep's time is its whole wall-clock time,
the start of its cluster included; "per point" subtracts that start (a one-off of each
invocation), which is printed on its own. The loops it is compared with:

- ``ergoframe draw`` run once per point from a shell loop (a new process each time: what one
  would do without the sweep);
- ``ergoframe.draw.draw()`` called per point in one warmed-up Python process (the drawing
  alone: the strictest baseline, what the ≤ 10 % overhead target is judged against).
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

POINTS = 16


def grid_file(folder: Path, duration: float) -> Path:
    path = folder / "grid.yaml"
    path.write_text("fixed: {robot: canvas, sample: letter, controller: cfec, dt: 0.01, coefficients: 10, "
                    f"duration: {duration}}}\naxes:\n  seed: [{', '.join(str(s) for s in range(POINTS))}]\n")
    return path


def sweep_once(grid: Path, out: Path, workers: int) -> tuple[float, float]:
    """(wall seconds of the whole sweep, seconds until its cluster was up)."""
    from ergoframe.sweep import load_grid, run_sweep

    t0 = time.perf_counter()
    started = {}

    def progress(event, data):
        if event == "start":
            started["t"] = time.perf_counter() - t0

    res = run_sweep(load_grid(grid), out, workers=workers, progress=progress)
    wall = time.perf_counter() - t0
    assert res.ran == POINTS and not res.failed, res.failed
    return wall, started["t"]


def draw_loop_cli(out: Path, duration: float) -> float:
    exe = shutil.which("ergoframe") or sys.exit("the ergoframe command is not on PATH")
    t0 = time.perf_counter()
    for seed in range(POINTS):
        subprocess.run([exe, "draw", "--sample", "letter", "--controller", "cfec", "--dt", "0.01", "-K", "10",
                        "--duration", str(duration), "--seed", str(seed), "-q", "--out", str(out / f"s{seed}")],
                       check=True, capture_output=True)
    return time.perf_counter() - t0


def draw_loop_inprocess(out: Path, duration: float) -> float:
    from ergoframe.draw import draw

    t0 = time.perf_counter()
    for seed in range(POINTS):
        draw("canvas", sample="letter", controller="cfec", dt=0.01, coefficients=10, duration=duration,
             seed=seed, out=out / f"s{seed}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=2.0, help="seconds of drawing per point")
    a = ap.parse_args()
    from ergoframe.sweep import cpu_count

    med = statistics.median
    with tempfile.TemporaryDirectory(prefix="ergoframe-bench-sweep-", dir=".") as tmp:
        tmp = Path(tmp)
        grid = grid_file(tmp, a.duration)
        from ergoframe.draw import draw

        draw("canvas", sample="letter", controller="cfec", dt=0.01, coefficients=10, duration=a.duration,
             out=tmp / "warm")  # numba's cache loaded once, as any later call finds it
        rounds: dict[str, list] = {"inprocess": [], "cli": [], 1: [], 2: []}
        for r in range(a.repeat):
            rounds["inprocess"].append(draw_loop_inprocess(tmp / f"loop{r}", a.duration))
            rounds["cli"].append(draw_loop_cli(tmp / f"cli{r}", a.duration))
            for w in (1, 2):
                rounds[w].append(sweep_once(grid, tmp / f"sweep{w}-{r}", w))
            print(f"round {r + 1}/{a.repeat} done", file=sys.stderr, flush=True)

    loop = med(rounds["inprocess"]) / POINTS
    cli = med(rounds["cli"]) / POINTS
    print(f"{POINTS}-point grid, {a.duration:g} s drawings (cfec, letter, K = 10), median of {a.repeat} rounds, "
          f"{cpu_count()} cores:")
    print(f"  draw() in one process, in a loop: {loop:.2f} s per point, {60 / loop:.1f} runs/min")
    print(f"  `ergoframe draw` in a shell loop: {cli:.2f} s per point, {60 / cli:.1f} runs/min")
    for w in (1, 2):
        wall = med(x[0] for x in rounds[w])
        start = med(x[1] for x in rounds[w])
        per = (wall - start) / POINTS
        print(f"  sweep, {w} worker{'s' * (w > 1)}: {wall:.1f} s in all, {POINTS * 60 / wall:.1f} runs/min "
              f"(cluster start {start:.1f} s; then {per:.2f} s per point)")
        if w == 1:
            print(f"    per-point overhead of the 1-worker sweep against draw() in a loop: "
                  f"{100 * (per / loop - 1):+.1f} % (target ≤ 10 %); against `ergoframe draw` in a loop: "
                  f"{100 * (per / cli - 1):+.1f} %; counting the cluster start too: {100 * (wall / POINTS / loop - 1):+.1f} %")


if __name__ == "__main__":  # Dask's worker processes are spawned: they import this file
    main()
