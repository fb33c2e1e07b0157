"""Several pens: how much the pens pile ink on each other, and how well the colours come out,
for GCR (the default) against the naive split, on scikit-image's colour photographs.

For each image and separation it draws the CMYK picture on the plotter profile (its default
duration unless --duration) and prints, from the run directory it wrote:
  stacked   share of the separations' ink that lies on another pen's (summary pens.stacked_ink)
  overlap   share of the inked pixels of the drawing that two or more pens inked (pens.drawn_overlap)
  ink_m     metres of pen-down path, all pens
  tone_r    Pearson r of the preview's and the picture's darkness (64 px wide, blurred)
  chroma_r  Pearson r of their two opponent colour channels (R−G, (R+G)/2−B), averaged
  eps       ε of the whole path against target.png
usage: python benchmarks/pens.py [--duration S] [--images astronaut,chelsea,...] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np
from skimage import data

from ergoframe.draw import draw
from ergoframe.pens import fit_colour
from ergoframe.profile import load_profile


def _small(rgb: np.ndarray, width: int = 64) -> np.ndarray:
    h = max(8, round(width * rgb.shape[0] / rgb.shape[1]))
    return cv2.GaussianBlur(cv2.resize(rgb.astype(np.float32), (width, h), interpolation=cv2.INTER_AREA), (0, 0), 1.0)


def _r(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.ravel() - a.mean(), b.ravel() - b.mean()
    den = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / den) if den > 0 else 0.0


def colour_scores(preview_bgr: np.ndarray, picture_rgb: np.ndarray) -> tuple[float, float]:
    p = _small(preview_bgr[..., ::-1].astype(float) / 255)
    q = _small(picture_rgb)
    tone = _r(1 - p.mean(-1), 1 - q.mean(-1))

    def opp(x):
        return np.stack([x[..., 0] - x[..., 1], (x[..., 0] + x[..., 1]) / 2 - x[..., 2]], -1)

    po, qo = opp(p), opp(q)
    return tone, float(np.mean([_r(po[..., i], qo[..., i]) for i in range(2)]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float)
    ap.add_argument("--images", default="astronaut,chelsea,coffee,rocket")
    ap.add_argument("--robot", default="plotter")
    ap.add_argument("--out", help="keep the runs here (default: a temporary directory)")
    a = ap.parse_args()
    prof = load_profile(a.robot)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.out or tmp)
        print(f"{'image':<10} {'split':<6} {'stacked':>8} {'overlap':>8} {'ink_m':>7} {'tone_r':>7} {'chroma_r':>8} "
              f"{'eps':>8}")
        for name in a.images.split(","):
            rgb = getattr(data, name)()
            src = root / f"{name}.png"
            src.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(src), rgb[..., ::-1])
            picture = fit_colour(rgb / 255.0, prof.size, prof.draw.contrast, prof.draw.fit)
            for split in ("gcr", "naive"):
                res = draw(a.robot, image=src, pens="cmyk", separation=split, duration=a.duration,
                           out=root / f"{name}-{split}", overwrite=True)
                s = json.loads((res.out / "summary.json").read_text())
                tone, chroma = colour_scores(cv2.imread(str(res.out / "drawing_pens.png")), picture)
                print(f"{name:<10} {split:<6} {s['pens']['stacked_ink'][split]:8.3f} {s['pens']['drawn_overlap']:8.3f} "
                      f"{s['path_length_m']:7.1f} {tone:7.3f} {chroma:8.3f} {s['metric_final']:8.2e}", flush=True)


if __name__ == "__main__":
    main()
