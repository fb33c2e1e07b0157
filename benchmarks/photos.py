"""What makes a photo recognisable (issue 13): the gallery drawn with the canvas defaults,
re-inked with the pen lifted over light target, and drawn again from tone-mapped targets.

    python benchmarks/photos.py --out photos-runs [--robot canvas] [--images portrait,chelsea]
        [--quantiles 0.3,0.5,0.7] [--mappings none,trc,gamma2,gamma0.7,stretch,clahe]

For every gallery image (ergoframe.gallery) and every target mapping it plans one drawing with
the profile's defaults (cfec, its duration, K, dt; contrast auto, fit contain) and scores the
ink with ergoframe.score against the original image (structure_256, ssim_64). Mapping
``none`` is the drawing ``ergoframe draw --image FILE`` makes today.

Pen lifts, without replanning: the same trajectory re-inked with the pen up wherever the
target density under the pen (the ``none`` target, at the pen's position) is light. The
threshold follows the image's own tones: q is the share of the drawing *time* to lift, i.e.
the pen goes up where the density is below the q-quantile of the density met along the path,
with hysteresis (down at or above the (q + h)-quantile, up below the (q − h)-quantile; white
paper, density 0, always up, so q is the least share lifted), pen-down
runs shorter than ``--min-stroke`` dropped and pen-up gaps shorter than ``--min-gap`` filled,
so the pen does not bob. ``lifts`` counts the pen-up runs between strokes.

Target mappings (options that need no controller change; D = 1 − I after the auto contrast
step, the density today, peak 1):

- ``trc``: tone-reproduction. Lines of width w laid down at random over an area with coverage
  c (pen-down length × w ÷ area) leave the paper dark 1 − exp(−c) (Poisson overlap: a pixel
  stays white with probability exp(−c); render.ink draws lines opaque, so overlaps add no
  ink). To *show* darkness β·D the density must ask for coverage c = −ln(1 − β·D); β < 1/max D
  is fixed so the mean of c over the canvas equals the coverage the drawing will have (the
  ink budget: path length × pen width ÷ area of the ``none`` drawing). Dense regions get
  more than proportional time, light ones less.
- ``gammaG``: D^G (G > 1 darkens less of the picture, G < 1 more).
- ``stretch``: (D − m)⁺ / (1 − m) with m the median of D over the image's area: the image's
  middle tone becomes paper, a soft, replanned analogue of the lift threshold.
- ``clahe``: the existing ``--contrast clahe`` mode (local histogram equalisation).

Writes OUT/<image>/<mapping>/ (run directories: drawing.png, target.png),
OUT/<image>/lifted_q<q>.png (the re-inked drawings), OUT/photos.md and OUT/photos.json.

Before and after the ink model (docs/photos.md, section 4):

    python benchmarks/photos.py --before-after --out ink-runs [--robots canvas,plotter]

draws every gallery image with each profile's defaults twice, ``before`` as main drew it until
the ink model (``ink: false``: the paper's point pen, one stroke, open loop) and ``after`` with
today's defaults (ink model, pen lifts, computed feedback), and writes OUT/<robot>/<image>/
{before,after}/ (run directories), OUT/ink.md, OUT/ink.json and OUT/<robot>_gallery.png (per
image: target, before, after). ``--cfec '{"pen_up_weight": 0.5}'`` overrides cfec's parameters
of the "after" drawings, the same for every image (how the defaults were chosen, docs/photos.md).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from ergoframe import gallery
from ergoframe.draw import _draw
from ergoframe.profile import load_profile
from ergoframe.run import Settings, read_csv
from ergoframe.score import Drawing, score, score_file
from ergoframe.target import Target, load_image

MAPPINGS = ("none", "trc", "gamma2", "gamma0.7", "stretch", "clahe")


# -- targets ---------------------------------------------------------------------------------
def _requantised(density: np.ndarray, like: Target) -> Target:
    """A Target with ``density`` (peak 1) quantised as target.png stores it."""
    d = np.clip(density, 0, None)
    d = d / d.max()
    png = np.round(255 * (1 - d)).astype(np.uint8)
    return Target(density=1.0 - png.astype(float) / 255, size=like.size, source=like.source)


def trc_density(D: np.ndarray, coverage: float) -> np.ndarray:
    """Density asking for the coverage c = −ln(1 − β·D) whose ink shows darkness β·D, with β
    set so mean(c) = ``coverage`` (see the module docstring)."""
    D = np.clip(D, 0, 1)
    top = 1.0 / max(D.max(), 1e-9)

    def mean_c(beta):
        return float(np.mean(-np.log1p(-np.minimum(beta * D, 1 - 1e-6))))

    lo, hi = 0.0, top * (1 - 1e-6)
    if mean_c(hi) <= coverage:  # the budget saturates even the darkest pixel: use its limit
        beta = hi
    else:
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mean_c(mid) < coverage else (lo, mid)
        beta = 0.5 * (lo + hi)
    return -np.log1p(-np.minimum(beta * D, 1 - 1e-6))


def mapped_target(mapping: str, grey: np.ndarray, size, source: str, coverage: float,
                  area: np.ndarray) -> Target:
    base = Target.from_grey(grey, size, source, "clahe" if mapping == "clahe" else "auto")
    D = base.density
    if mapping in ("none", "clahe"):
        return base
    if mapping == "trc":
        return _requantised(trc_density(D, coverage), base)
    if mapping.startswith("gamma"):
        return _requantised(D ** float(mapping[5:]), base)
    if mapping == "stretch":
        m = float(np.median(D[area]))
        return _requantised(np.clip((D - m) / max(1 - m, 1e-6), 0, 1), base)
    raise SystemExit(f"unknown mapping {mapping!r}; choose from {', '.join(MAPPINGS)}")


def fitted_box(grey: np.ndarray, size, W: int, H: int) -> np.ndarray:
    """The canvas pixels (W × H grid) the contained image covers."""
    f = min(W / grey.shape[1], H / grey.shape[0])
    w, h = max(1, round(grey.shape[1] * f)), max(1, round(grey.shape[0] * f))
    x0, y0 = (W - w) // 2, (H - h) // 2
    m = np.zeros((H, W), bool)
    m[y0 : y0 + h, x0 : x0 + w] = True
    return m


# -- pen lifts -------------------------------------------------------------------------------
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def lift_mask(xy: np.ndarray, target: Target, q: float, h: float = 0.05, min_stroke: float = 0.002,
              min_gap: float = 0.001) -> tuple[np.ndarray, dict]:
    """Pen-down per sample: up where the target under the pen is below the path's q-quantile
    of density (hysteresis ± h in quantile), strokes < min_stroke m dropped, gaps < min_gap
    m filled. Returns (down, info)."""
    H, W = target.density.shape
    Lx, Ly = target.size
    c = np.clip((xy[:, 0] / Lx * W).astype(int), 0, W - 1)
    r = np.clip(((Ly - xy[:, 1]) / Ly * H).astype(int), 0, H - 1)
    d = target.density[r, c]
    lo, hi = np.quantile(d, [max(0.0, q - h), min(1.0, q + h)])
    # white paper (density 0) is never drawn, and a two-tone image (a silhouette, whose path
    # quantiles are all 1) still draws its darkest tone: down at >= hi, up below lo
    lo, hi = max(lo, 0.5 / 255), max(hi, 0.5 / 255)
    down = np.zeros(len(d), bool)
    state = d[0] >= hi
    for i, v in enumerate(d):  # hysteresis
        if state and v < lo:
            state = False
        elif not state and v >= hi:
            state = True
        down[i] = state
    seg = np.r_[0.0, np.hypot(*np.diff(xy, axis=0).T)]
    arc = np.cumsum(seg)
    for a, b in _runs(~down):  # short pen-up gaps inside a stroke: keep drawing
        if a > 0 and b < len(down) and arc[b] - arc[a - 1] < min_gap:
            down[a:b] = True
    for a, b in _runs(down):  # short strokes: not worth lowering the pen for
        if arc[b - 1] - arc[a] < min_stroke:
            down[a:b] = False
    strokes = _runs(down)
    return down, {"q": q, "lo": float(lo), "hi": float(hi), "lifts": max(0, len(strokes) - 1),
                  "kept": float(seg[1:][down[1:] & down[:-1]].sum() / max(seg.sum(), 1e-12))}


# -- scoring ---------------------------------------------------------------------------------
def scored(t, xy, down, size, pen_width, image) -> dict:
    card = score(Drawing.from_path(t, xy, down, size, pen_width), image).card
    return {k: card[k] for k in ("structure_256", "ssim_64", "tone_correlation_64", "metric_ratio",
                                 "ink_coverage", "pen_lifts")}


def gallery_figure(root: Path, images: list[str], path: Path, h: int = 200, cols: int = 2) -> None:
    """Per image a tile: the target, the drawing before, the drawing after; tiles in ``cols``."""
    tiles = []
    for name in images:
        row = []
        for part in ("before/target.png", "before/drawing.png", "after/drawing.png"):
            ink = root / name / part.replace("drawing.png", "ink.png")  # a simulated arm: its ink
            im = cv2.imread(str(ink if ink.is_file() else root / name / part), cv2.IMREAD_GRAYSCALE)
            row += [cv2.resize(im, (round(im.shape[1] * h / im.shape[0]), h), interpolation=cv2.INTER_AREA),
                    np.full((h, 4), 255, np.uint8)]
        tile = np.hstack(row)
        cv2.putText(tile, name, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, 0, 1, cv2.LINE_AA)
        tiles.append(np.pad(tile, ((0, 6), (0, 6)), constant_values=160))
    w = max(t.shape[1] for t in tiles)
    tiles = [np.pad(t, ((0, 0), (0, w - t.shape[1])), constant_values=255) for t in tiles]
    while len(tiles) % cols:
        tiles.append(np.full_like(tiles[0], 255))
    grid = np.vstack([np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)])
    cv2.imwrite(str(path), grid)


# What main drew with before the ink model, where a profile's default has changed since: "before"
# stays that drawing, bit for bit.
OLD_DEFAULTS = {"plotter": {"duration": 120.0, "coefficients": 50},
                "baxter_sim": {"duration": 600.0, "coefficients": 50, "pen_width": 0.00035}}


def before_after(out: Path, robots: list[str], images: list[str], cfec: dict | None = None) -> None:
    rows = []
    for robot in robots:
        profile = load_profile(robot)
        if cfec:  # the same overrides of cfec's parameters for every image (a sweep of the defaults)
            profile.controllers["cfec"] = {**profile.controllers.get("cfec", {}), **cfec}
        for name in images:
            path = gallery.path(name)
            grey = load_image(path)
            row: dict = {"robot": robot, "image": name}
            for when, ink in (("before", False), ("after", True)):
                old = {} if ink else OLD_DEFAULTS.get(robot, {})
                detail = profile.draw.detail if ink else 0.0  # before: the image as main took it, unsharpened
                tgt = Target.from_grey(grey, profile.size, str(path), profile.draw.contrast, fit=profile.draw.fit,
                                       detail=detail)
                prof = profile if "pen_width" not in old else \
                    profile.model_copy(update={"pen": profile.pen.model_copy(update={"width": old["pen_width"]})})
                s = Settings.resolve(profile.draw, duration=old.get("duration"), dt=None,
                                     coefficients=old.get("coefficients"), controller=None, dynamics=None, seed=None,
                                     fit=None, ink=ink, detail=detail,
                                     feedback=None if ink else "none")
                if ink and "duration" not in old:  # as draw() plans it: the duration may follow the tones
                    s = s.replace(duration_range=profile.draw.duration_range)
                t0 = time.perf_counter()
                res = _draw(prof, s, str(path), tgt, None, out / robot / name / when, True, None, original=grey,
                            feedback_asked=False)
                wall = time.perf_counter() - t0
                card = res.summary["scorecard"]
                if (res.out / "ink.png").is_file():  # a simulated arm: what its pen left on the board
                    ink_card = score_file(res.out / "ink.png", path, robot=robot).card
                    card = {**card, **{k: ink_card[k] for k in ("structure_256", "ssim_64", "tone_correlation_64")}}
                row[when] = {k: card[k] for k in ("structure_256", "ssim_64", "pen_lifts", "ink_coverage",
                                                  "robot_seconds", "pen_down_length_m")}
                row[when]["duration"] = res.summary["duration"]
                row[when]["plan_seconds"] = res.summary["plan_seconds"]
                row[when]["wall_seconds"] = wall
            rows.append(row)
            b, a = row["before"], row["after"]
            print(f"{robot:8s} {name:18s} structure {b['structure_256']:.3f} -> {a['structure_256']:.3f}  "
                  f"ssim {b['ssim_64']:.3f} -> {a['ssim_64']:.3f}  lifts {a['pen_lifts']}  "
                  f"robot {b['robot_seconds']:.0f} -> {a['robot_seconds']:.0f} s  plan {a['plan_seconds']:.1f} s",
                  flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ink.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    lines = ["| robot | image | structure before → after | ssim_64 before → after | lifts | "
             "planned s after | robot s before → after |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        b, a = r["before"], r["after"]
        lines.append(f"| {r['robot']} | {r['image']} | {b['structure_256']:.2f} → {a['structure_256']:.2f} | "
                     f"{b['ssim_64']:.2f} → {a['ssim_64']:.2f} | {a['pen_lifts']} | {a['duration']:g} | "
                     f"{b['robot_seconds']:.0f} → {a['robot_seconds']:.0f} |")
    for robot in robots:
        rr = [r for r in rows if r["robot"] == robot]
        up = sum(r["after"]["structure_256"] > r["before"]["structure_256"] for r in rr)
        lines.append(f"\n{robot}: structure up on {up}/{len(rr)}; median after "
                     f"{np.median([r['after']['structure_256'] for r in rr]):.2f}, before "
                     f"{np.median([r['before']['structure_256'] for r in rr]):.2f}; median plan "
                     f"{np.median([r['after']['plan_seconds'] for r in rr]):.1f} s")
    (out / "ink.md").write_text("\n".join(lines) + "\n")
    for robot in robots:
        gallery_figure(out / robot, [r["image"] for r in rows if r["robot"] == robot], out / f"{robot}_gallery.png")
    print((out / "ink.md").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before-after", action="store_true", help="the ink model's before/after table")
    ap.add_argument("--robots", default="canvas,plotter")
    ap.add_argument("--cfec", default="", help='with --before-after: cfec parameters for "after", JSON')
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--robot", default="canvas")
    ap.add_argument("--images", default=",".join(gallery.names()))
    ap.add_argument("--quantiles", default="0.3,0.5,0.7", help="shares of drawing time to lift the pen for")
    ap.add_argument("--hysteresis", type=float, default=0.05, help="± in quantile")
    ap.add_argument("--min-stroke", type=float, default=0.002, help="m")
    ap.add_argument("--min-gap", type=float, default=0.001, help="m")
    ap.add_argument("--mappings", default=",".join(MAPPINGS))
    a = ap.parse_args()
    if a.before_after:
        return before_after(a.out, [r for r in a.robots.split(",") if r], [n for n in a.images.split(",") if n],
                            json.loads(a.cfec) if a.cfec else None)
    profile = load_profile(a.robot)
    size, pw = profile.size, profile.pen.width
    s = Settings.resolve(profile.draw, duration=None, dt=None, coefficients=None, controller=None,
                         dynamics=None, seed=None)
    quantiles = [float(v) for v in a.quantiles.split(",") if v]
    mappings = [m for m in a.mappings.split(",") if m]
    if mappings[0] != "none":
        mappings.insert(0, "none")
    rows = []
    for name in [n for n in a.images.split(",") if n]:
        t0 = time.perf_counter()
        path = gallery.path(name)
        grey = load_image(path)
        row: dict = {"image": name}
        coverage = None
        for mapping in mappings:
            base = Target.from_grey(grey, size, str(path))
            area = fitted_box(grey, size, base.density.shape[1], base.density.shape[0])
            tgt = mapped_target(mapping, grey, size, str(path), coverage or 0.6, area)
            res = _draw(profile, s, str(path), tgt, None, a.out / name / mapping, True, None)
            tr = read_csv(res.out / "trajectory.csv")
            t, xy = tr["t"], np.stack([tr["x"], tr["y"]], 1)
            card = scored(t, xy, None, size, pw, path)
            row[mapping] = card
            if mapping == "none":
                coverage = card["ink_coverage"]
                row["lifted"] = {}
                for q in quantiles:
                    down, info = lift_mask(xy, base, q, a.hysteresis, a.min_stroke, a.min_gap)
                    row["lifted"][str(q)] = {**scored(t, xy, down, size, pw, path), **info}
                    cv2.imwrite(str(a.out / name / f"lifted_q{q:g}.png"),
                                Drawing.from_path(t, xy, down, size, pw).ink())
        rows.append(row)
        b = row["none"]
        line = [f"{name:18s} structure {b['structure_256']:.3f} ssim {b['ssim_64']:.3f}"]
        for q, L in row["lifted"].items():
            line.append(f"q{q}: {L['structure_256']:.3f}/{L['ssim_64']:.3f} ({L['lifts']} lifts)")
        for m in mappings[1:]:
            line.append(f"{m}: {row[m]['structure_256']:.3f}/{row[m]['ssim_64']:.3f}")
        print("  ".join(line) + f"  [{time.perf_counter() - t0:.0f} s]", flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "photos.json").write_text(json.dumps(rows, indent=1, default=float) + "\n")
    (a.out / "photos.md").write_text(markdown(rows, quantiles, mappings, " ".join(sys.argv[1:])))
    print(f"written {a.out / 'photos.md'}")


def markdown(rows, quantiles, mappings, args) -> str:
    out = [f"# Photos (benchmarks/photos.py {args})\n",
           "## Pen lifts, same trajectory (structure_256 / ssim_64)\n",
           "| image | before | " + " | ".join(f"lift q={q:g}" for q in quantiles) + " |",
           "|---|---|" + "---|" * len(quantiles)]
    for r in rows:
        b = r["none"]
        cells = [f"{r['lifted'][str(q)]['structure_256']:.2f} / {r['lifted'][str(q)]['ssim_64']:.2f} "
                 f"({r['lifted'][str(q)]['lifts']} lifts)" for q in quantiles]
        out.append(f"| {r['image']} | {b['structure_256']:.2f} / {b['ssim_64']:.2f} | " + " | ".join(cells) + " |")
    out += ["", "## Target mappings, replanned (structure_256 / ssim_64)\n",
            "| image | " + " | ".join(mappings) + " |", "|---|" + "---|" * len(mappings)]
    for r in rows:
        out.append(f"| {r['image']} | " + " | ".join(f"{r[m]['structure_256']:.2f} / {r[m]['ssim_64']:.2f}"
                                                   for m in mappings) + " |")
    out.append("")
    for m in mappings[1:]:
        better = [r["image"] for r in rows if r[m]["structure_256"] > r["none"]["structure_256"]]
        out.append(f"- {m}: structure up on {len(better)}/{len(rows)}")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
