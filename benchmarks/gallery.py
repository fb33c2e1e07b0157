"""Draw every gallery image with several planners at the same budget and score them.

    python benchmarks/gallery.py --out gallery-runs [--robot canvas] [--planners cfec,classic,salient]
        [--images portrait,landscape] [--duration 120]

Writes OUT/<image>/<planner>/ (run directories), OUT/<image>/compare.png (drawings and
reconstructions side by side), OUT/gallery.md (one table for the whole gallery, then each
planner's wins per number and one table per image), OUT/gallery.json (every row). Prints each
row as it goes.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ergoframe import gallery
from ergoframe.compare import TABLE_COLUMNS, compare, figure, table_markdown

SUMMARY = ("image", "planner", "metric_ratio", "ssim_64", "tone_correlation_64", "structure_256", "strokes",
           "pen_lifts", "plan_seconds")
# larger is better for these; smaller for metric_ratio
HIGHER = ("ssim_64", "tone_correlation_64", "structure_256")


def wins(rows: list[dict], planners: list[str]) -> str:
    """How often each planner has the best value of each number, over the images."""
    keys = ("metric_ratio", *HIGHER)
    count = {p: dict.fromkeys(keys, 0) for p in planners}
    for image in dict.fromkeys(r["image"] for r in rows):
        done = [r for r in rows if r["image"] == image and "skipped" not in r]
        for k in keys:
            best = (min if k == "metric_ratio" else max)(done, key=lambda r: r[k])
            count[best["planner"]][k] += 1
    lines = ["| planner | " + " | ".join(f"best {k}" for k in keys) + " |", "|" + "---|" * (len(keys) + 1)]
    lines += [f"| {p} | " + " | ".join(str(count[p][k]) for k in keys) + " |" for p in planners]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--robot", default="canvas")
    ap.add_argument("--planners", default="cfec,classic,salient")
    ap.add_argument("--images", default=",".join(gallery.names()))
    ap.add_argument("--duration", type=float, default=None)
    a = ap.parse_args()
    planners = [p for p in a.planners.split(",") if p]
    rows, per_image = [], []
    t_all = time.perf_counter()
    for name in [n for n in a.images.split(",") if n]:
        t0 = time.perf_counter()
        res = compare(str(gallery.path(name)), a.robot, planners, out=a.out / name, duration=a.duration,
                      overwrite=True)
        figure(res, a.out / name / "compare.png", f"{name} on {a.robot}")
        for r in res.rows:
            r["image"] = name
            print(json.dumps({k: r.get(k) for k in ("image",) + TABLE_COLUMNS}, default=float), flush=True)
        rows += res.rows
        per_image += [f"### {name}\n", table_markdown(res.rows)]
        print(f"# {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    md = [f"# Gallery: {a.robot}, planners {', '.join(planners)}, "
          f"{'the profile' if a.duration is None else f'{a.duration:g} s'} drawing time each\n",
          table_markdown(rows, SUMMARY), "## Best per number (images won)\n", wins(rows, planners),
          "## Each image\n", *per_image,
          f"(whole gallery: {time.perf_counter() - t_all:.0f} s)\n"]
    (a.out / "gallery.md").write_text("\n".join(md))
    (a.out / "gallery.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
