"""Ink the simulated pen leaves on the board, and how the ink compares with the target.

The board is a grid at the canvas resolution (the pixel size of drawing.png). Each physics
step whose pen tip is within ``reach`` of the board surface and inside the drawing area
marks the segment from the previous step's tip with the pen width; ink saturates where
strokes overlap, as a marker's does.
"""
from __future__ import annotations

from array import array

import cv2
import numpy as np

from ergoframe.basis import Basis
from ergoframe.render import MAX_FINE_PX, drawing_width_px, line_thickness

__all__ = ["INK_RGB", "InkGrid", "ink_likeness", "overlay"]

INK_RGB = (20, 30, 85)  # the fineliner's colour where the ink is solid, as the camera shows it

SHIFT = 4  # sub-pixel bits for OpenCV's line drawing
# Lines are drawn on a grid an integer factor finer and area-averaged down, so their width is
# the pen's, not ±1 px. OpenCV draws odd widths only, so the factor is the least one where the
# pen is within WIDTH_TOLERANCE of an odd number of fine pixels (else the nearest found).
SUPERS = range(3, 9)
WIDTH_TOLERANCE = 0.03


class InkGrid:
    """Ink on a (H, W) uint8 grid, 255 = clean board, 0 = full ink; row 0 at the top."""

    def __init__(self, size: tuple[float, float], pen_width: float, width_px: int | None = None,
                 line_width: float | None = None):
        self.size = (float(size[0]), float(size[1]))
        self.W = int(width_px or drawing_width_px(self.size, pen_width))
        self.H = max(1, round(self.W * self.size[1] / self.size[0]))
        self.scale = self.W / self.size[0]
        line = pen_width if line_width is None else line_width  # the line drawn (default: the pen's)
        px = line * self.scale
        fits = [k for k in SUPERS if k * max(self.W, self.H) <= MAX_FINE_PX] or [SUPERS[0]]
        error = {k: abs(line_thickness(px * k)[1] / (px * k) - 1) for k in fits}
        self.super = next((k for k in fits if error[k] <= WIDTH_TOLERANCE), min(fits, key=error.get))
        self.thickness, _ = line_thickness(px * self.super)
        self._hi = np.full((self.H * self.super, self.W * self.super), 255, np.uint8)
        self.image = np.full((self.H, self.W), 255, np.uint8)
        self._xy = array("d")  # x0, y0, x1, y1, …: one sample per physics step, compact
        self._on = array("b")
        self._drawn = 0  # samples already rasterised

    def add(self, xy: np.ndarray, on: bool) -> None:
        """One physics step: the tip's canvas position and whether it touches the board."""
        self._xy.extend((float(xy[0]), float(xy[1])))
        self._on.append(bool(on))

    @property
    def touched(self) -> np.ndarray:
        """Per sample added: did the tip touch the board (bool array, a copy)."""
        return np.frombuffer(self._on, np.int8).astype(bool)

    @property
    def steps_on(self) -> int:
        return int(self.touched.sum())

    def flush(self) -> np.ndarray:
        """Rasterise the samples added since the last flush; returns the grid (the live array:
        later flushes update it in place)."""
        n = len(self._on)
        a = max(0, self._drawn - 1)  # keep the last drawn sample: segments join up
        if n - a >= 1:
            xy = np.frombuffer(self._xy, float)[2 * a:2 * n].reshape(-1, 2).copy()  # no live view: adds resize
            on = np.frombuffer(self._on, np.int8)[a:n].astype(bool)
            S = self.super
            pts = np.stack([xy[:, 0] * self.scale, self.H - xy[:, 1] * self.scale], 1) * S
            edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
            polys = []
            for s, e in zip(edges[::2], edges[1::2]):
                seg = np.round(pts[s:e] * (1 << SHIFT)).astype(np.int32).reshape(-1, 1, 2)
                if len(seg) == 1:  # a single touch: a dot
                    seg = np.repeat(seg, 2, axis=0)
                polys.append(seg)
            if polys:
                cv2.polylines(self._hi, polys, False, 0, self.thickness, cv2.LINE_8, shift=SHIFT)
                # Only the region the new lines touch is averaged down again: a camera
                # watching the drawing flushes every replan, and the fine grid can be 12,000 px a side.
                lo = np.concatenate(polys).reshape(-1, 2).min(0) / (1 << SHIFT) - self.thickness
                hi = np.concatenate(polys).reshape(-1, 2).max(0) / (1 << SHIFT) + self.thickness
                x0, y0 = (max(0, int(v // S) - 1) for v in lo)
                x1, y1 = min(self.W, int(hi[0] // S) + 2), min(self.H, int(hi[1] // S) + 2)
                if x1 > x0 and y1 > y0:
                    self.image[y0:y1, x0:x1] = cv2.resize(self._hi[y0 * S:y1 * S, x0 * S:x1 * S],
                                                          (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        self._drawn = n
        return self.image

    @property
    def density(self) -> np.ndarray:
        """The ink as a density: 1 where fully inked, 0 on clean board."""
        return 1.0 - self.flush().astype(float) / 255.0

    def has_ink(self) -> bool:
        return bool((self.flush() < 255).any())

    def metric(self, basis: Basis, phik: np.ndarray) -> float:
        """ε of the ink taken as a density (the paper's assessment of any drawing)."""
        return basis.metric(basis.phi_k(self.density), phik)


def ink_likeness(ink_density: np.ndarray, target_density: np.ndarray, n: int = 64, sigma: float = 1.5) -> float:
    """Pearson correlation of the blurred ink and target densities at ``n`` px wide (the
    same scale and blur as the core's path likeness)."""
    H = max(8, int(round(n * ink_density.shape[0] / ink_density.shape[1])))
    a = cv2.GaussianBlur(cv2.resize(ink_density.astype(float), (n, H), interpolation=cv2.INTER_AREA), (0, 0), sigma)
    b = cv2.GaussianBlur(cv2.resize(np.asarray(target_density, float), (n, H), interpolation=cv2.INTER_AREA),
                         (0, 0), sigma)
    a, b = a.ravel() - a.mean(), b.ravel() - b.mean()
    den = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / den) if den > 0 else 0.0


def overlay(rgb: np.ndarray, seg: np.ndarray, board_id: int, ink: np.ndarray, corners_px: np.ndarray,
            colour=INK_RGB) -> np.ndarray:
    """The ink drawn into a camera image: warped onto the drawing area's projected corners
    (top-left, top-right, bottom-right, bottom-left) and shown only where the board is
    visible, so the arm in front of it hides it."""
    h, w = rgb.shape[:2]
    span = float(max(np.linalg.norm(corners_px[1] - corners_px[0]), np.linalg.norm(corners_px[2] - corners_px[3])))
    if span < 2:
        return rgb
    # Area-averaged first to about the camera's own pixel size, as a sensor integrates the
    # light of its pixels: a thin line becomes a light grey one, not a dashed one.
    k = min(1.0, span / ink.shape[1])
    if k < 1.0:
        ink = cv2.resize(ink, (max(2, int(round(ink.shape[1] * k))), max(2, int(round(ink.shape[0] * k)))),
                         interpolation=cv2.INTER_AREA)
    ah, aw = ink.shape
    # Only the image's part around the area is blended.
    u0, v0 = np.maximum(np.floor(corners_px.min(0)).astype(int) - 2, 0)
    u1, v1 = np.minimum(np.ceil(corners_px.max(0)).astype(int) + 3, (w, h))
    if u1 <= u0 or v1 <= v0:
        return rgb
    src = np.float32([[0, 0], [aw, 0], [aw, ah], [0, ah]]) - 0.5
    M = cv2.getPerspectiveTransform(src, np.float32(corners_px - (u0, v0) - 0.5))
    alpha = (255.0 - ink.astype(np.float32)) * (1.0 / 255.0)
    a = cv2.warpPerspective(alpha, M, (u1 - u0, v1 - v0), flags=cv2.INTER_LINEAR, borderValue=0.0)
    a = np.where(seg[v0:v1, u0:u1] == board_id, a, 0.0)[..., None]
    out = rgb.copy()
    part = rgb[v0:v1, u0:u1].astype(np.float32)
    out[v0:v1, u0:u1] = np.clip(part * (1 - a) + np.asarray(colour, np.float32) * a + 0.5, 0, 255).astype(np.uint8)
    return out
