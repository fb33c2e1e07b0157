"""Sweep throughput (issue 15): runs per minute of a 16-point grid on a Dask LocalCluster of 1
and of 2 worker processes, and the cost per point against drawing the same points in a loop.

    python benchmarks/sweep.py [--repeat 3] [--duration 2]

Each figure is the median of ``--repeat`` rounds, every sweep into a fresh directory (so it does
all its work: nothing is resumed). Runs per minute count a sweep's whole wall-clock time: the
start of its cluster, the workers' first import of ergoframe and numba's cache, the index and
the contact sheet. The cost *per point* is the slope: (time of the 16-point sweep − time of a
4-point sweep) / 12, which leaves out what a sweep pays once whatever its size. It is compared
with a loop over the same points:

- ``ergoframe.draw.draw()`` called per point in one warmed-up Python process (the drawing alone:
  the strictest baseline; the ≤ 10 % overhead target is judged against it);
- ``ergoframe draw`` run once per point from a shell loop (a new process each time: what one
  would do without the sweep; 4 points, it is slow).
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


SMALL = 4


def grid_file(folder: Path, duration: float, points: int) -> Path:
    path = folder / f"grid{points}.yaml"
    path.write_text("fixed: {robot: canvas, sample: letter, controller: cfec, dt: 0.01, coefficients: 10, "
                    f"duration: {duration}}}\naxes:\n  seed: [{', '.join(str(s) for s in range(points))}]\n")
    return path


def sweep_once(grid: Path, out: Path, workers: int) -> tuple[float, float, float]:
    """(wall seconds of the whole sweep, seconds until its cluster was up, median seconds of
    draw() inside a worker)."""
    from ergoframe.sweep import load_grid, run_sweep

    t0 = time.perf_counter()
    started = {}

    def progress(event, data):
        if event == "start":
            started["t"] = time.perf_counter() - t0

    res = run_sweep(load_grid(grid), out, workers=workers, progress=progress)
    wall = time.perf_counter() - t0
    assert res.ran == len(res.points) and not res.failed, res.failed
    return wall, started["t"], statistics.median(r["wall_seconds"] for r in res.records.values())


def draw_loop_cli(out: Path, duration: float) -> float:
    exe = shutil.which("ergoframe") or sys.exit("the ergoframe command is not on PATH")
    t0 = time.perf_counter()
    for seed in range(SMALL):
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
    from ergoframe.draw import draw
    from ergoframe.sweep import cpu_count

    med = statistics.median
    rounds: dict[str, list] = {"inprocess": [], "cli": [], "small": [], 1: [], 2: []}
    with tempfile.TemporaryDirectory(prefix="ergoframe-bench-sweep-", dir=".") as tmp:
        tmp = Path(tmp)
        grid, small = grid_file(tmp, a.duration, POINTS), grid_file(tmp, a.duration, SMALL)
        draw("canvas", sample="letter", controller="cfec", dt=0.01, coefficients=10, duration=a.duration,
             out=tmp / "warm")  # numba's cache loaded once, as any later call finds it
        for r in range(a.repeat):
            rounds["inprocess"].append(draw_loop_inprocess(tmp / f"loop{r}", a.duration))
            rounds["cli"].append(draw_loop_cli(tmp / f"cli{r}", a.duration))
            rounds["small"].append(sweep_once(small, tmp / f"small-{r}", 1))
            for w in (1, 2):
                rounds[w].append(sweep_once(grid, tmp / f"sweep{w}-{r}", w))
            print(f"round {r + 1}/{a.repeat} done", file=sys.stderr, flush=True)

    loop = med(rounds["inprocess"]) / POINTS
    cli = med(rounds["cli"]) / SMALL
    print(f"{POINTS}-point grid, {a.duration:g} s drawings (cfec, letter, K = 10), median of {a.repeat} rounds, "
          f"{cpu_count()} cores:")
    print(f"  draw() in one process, in a loop: {loop:.2f} s per point, {60 / loop:.1f} runs/min")
    print(f"  `ergoframe draw` in a shell loop: {cli:.2f} s per point, {60 / cli:.1f} runs/min")
    for w in (1, 2):
        wall, start, inside = (med(x[i] for x in rounds[w]) for i in range(3))
        print(f"  sweep, {w} worker{'s' * (w > 1)}: {wall:.1f} s in all, {POINTS * 60 / wall:.1f} runs/min "
              f"(cluster start {start:.1f} s; draw() inside a worker {inside:.2f} s per point)")
    slope = med(big[0] - sm[0] for big, sm in zip(rounds[1], rounds["small"])) / (POINTS - SMALL)
    print(f"  1 worker, cost per point (16- minus 4-point sweep, / 12): {slope:.2f} s: "
          f"{100 * (slope / loop - 1):+.1f} % against draw() in a loop (target ≤ 10 %), "
          f"{100 * (slope / cli - 1):+.1f} % against `ergoframe draw` in a loop")


if __name__ == "__main__":  # Dask's worker processes are spawned: they import this file
    main()
