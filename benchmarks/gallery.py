"""Draw every gallery image with several planners at the same budget and score them.

    python benchmarks/gallery.py --out /tmp/gallery [--robot canvas] [--planners cfec,classic,salient]
        [--images portrait,landscape] [--duration 120]

Writes OUT/<image>/<planner>/ (run directories), OUT/<image>/compare.png (drawings and
reconstructions side by side), OUT/gallery.md (one table per image, the scorecard rows) and
OUT/gallery.json. Prints each row as it goes.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ergoframe import gallery
from ergoframe.compare import TABLE_COLUMNS, compare, figure, table_markdown


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--robot", default="canvas")
    ap.add_argument("--planners", default="cfec,classic,salient")
    ap.add_argument("--images", default=",".join(gallery.names()))
    ap.add_argument("--duration", type=float, default=None)
    a = ap.parse_args()
    planners = [p for p in a.planners.split(",") if p]
    rows, md = [], [f"# Gallery: {a.robot}, planners {', '.join(planners)}\n"]
    for name in [n for n in a.images.split(",") if n]:
        t0 = time.perf_counter()
        res = compare(str(gallery.path(name)), a.robot, planners, out=a.out / name, duration=a.duration)
        figure(res, a.out / name / "compare.png", f"{name} on {a.robot}")
        for r in res.rows:
            r["image"] = name
            print(json.dumps({k: r.get(k) for k in ("image",) + TABLE_COLUMNS}, default=float), flush=True)
        rows += res.rows
        md += [f"## {name}\n", table_markdown(res.rows), ""]
        print(f"# {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    (a.out / "gallery.md").write_text("\n".join(md))
    (a.out / "gallery.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")


if __name__ == "__main__":
    main()
