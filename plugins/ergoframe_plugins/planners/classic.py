"""``classic``: the multi-stage pipeline of Calinon, Epiney & Billard (2005), as a planner.

Outlines come from edge detection (a Gaussian blur, OpenCV's Canny), traced into contours
(``findContours``) and filtered by length; fill regions come from binarising the image and
filtering the binary image morphologically (an opening, then a closing); the fill primitive is
hatching at one angle, adjacent hatch lines joined into zig-zags where the pen can stay inside
the region; the strokes of each stage are ordered to cut pen-up travel (greedy nearest
neighbour over both stroke ends, then 2-opt), and the pen lifts between strokes.

Like the original it renders two tones (ink or paper) and its thresholds are tuned to
portraits (the shipped sample); the paper's point is that this tuning does not carry over to
other subjects. To compare planners at the same budget, the hatch spacing is the one knob
chosen for it: the smallest spacing (densest fill, down to the pen width) whose drawing, pen-up
travel included, fits the drawing time at the dynamics' speed bound (docs/design.md §2 on why
the amount of ink matters).
"""
from __future__ import annotations

import math
from typing import ClassVar

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.interfaces import Controller

from ..backends.polyline import simplify
from ._strokes import (step_length, join_strokes, order_strokes, pixels_to_canvas, steps_of, supported, target_image,
                       timed_plan, trace_curves)

__all__ = ["Classic", "ClassicParams", "hatch"]


class ClassicParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    pen_width: float = Field(0.00025, gt=0, description="width of the pen's line, m (the profile's pen.width)")
    blur_px: float = Field(1.0, ge=0, description="Gaussian σ before edge detection, target pixels (512 wide)")
    canny_low: float = Field(40.0, ge=0, le=255, description="Canny hysteresis, lower gradient threshold (8-bit)")
    canny_high: float = Field(110.0, ge=0, le=255, description="Canny hysteresis, upper gradient threshold (8-bit)")
    min_contour_px: int = Field(10, ge=2, description="contours shorter than this many pixels are dropped")
    simplify_px: float = Field(0.6, ge=0, description="contour simplification tolerance, target pixels")
    fill_threshold: float = Field(0.55, gt=0, lt=1, description="density above which a pixel is a fill region")
    morph_px: int = Field(3, ge=0, description="diameter of the opening/closing element, target pixels (0: none)")
    hatch_angle: float = Field(45.0, description="hatch direction, degrees from canvas +x")
    max_hatch_spacing: float = Field(0.004, gt=0, description="widest hatch spacing tried, m")
    two_opt: bool = Field(True, description="improve the nearest-neighbour stroke order by 2-opt")


def _mask(d: np.ndarray, p: ClassicParams) -> np.ndarray:
    binary = (d > p.fill_threshold).astype(np.uint8)
    if p.morph_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (p.morph_px, p.morph_px))
        binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, k)
        binary = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, k)
    return binary.astype(bool)


def hatch(mask: np.ndarray, size, spacing: float, angle_deg: float, min_length: float) -> list[np.ndarray]:
    """Parallel lines ``spacing`` apart at ``angle_deg`` (canvas frame), cut to the parts
    inside ``mask`` (H × W over the canvas, row 0 at the top), as two-point strokes in metres."""
    H, W = mask.shape
    Lx, Ly = size
    a = math.radians(angle_deg)
    along, across = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    corners = np.array([[0, 0], [Lx, 0], [0, Ly], [Lx, Ly]])
    w = corners @ across
    u = corners @ along
    step = 0.5 * min(Lx / W, Ly / H)  # half a pixel along each line
    offsets = np.arange(w.min() + spacing / 2, w.max(), spacing)
    us = np.arange(u.min(), u.max() + step, step)
    if len(offsets) == 0 or len(us) < 2:
        return []
    P = offsets[:, None, None] * across + us[None, :, None] * along  # lines × samples × 2
    col = np.floor(P[..., 0] / Lx * W).astype(np.int64)
    row = np.floor((Ly - P[..., 1]) / Ly * H).astype(np.int64)
    ok = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    inside = np.zeros(ok.shape, bool)
    inside[ok] = mask[row[ok], col[ok]]
    pad = np.zeros((len(offsets), 1), np.int8)
    edges = np.diff(np.hstack([pad, inside.astype(np.int8), pad]), axis=1)
    li, a0 = np.nonzero(edges == 1)
    _, b0 = np.nonzero(edges == -1)  # same row order: runs pair up in sequence
    out = []
    for i, s0, s1 in zip(li, a0, b0 - 1):
        p, q = P[i, s0], P[i, s1]
        if np.hypot(*(q - p)) >= min_length:
            out.append(np.array([p, q]))
    return out


class Classic(Controller):
    """Edges + binarisation + hatching, Calinon-style; one pen lift per stroke."""

    name = "classic"
    Params = ClassicParams
    saturates = True
    processes: ClassVar[list[tuple[str, tuple[str, ...]]]] = [
        ("edge detection (Gaussian blur, Canny)", ("blur_px", "canny_low", "canny_high")),
        ("contour extraction and filtering (findContours, length filter, simplification)",
         ("min_contour_px", "simplify_px")),
        ("binarisation", ("fill_threshold",)),
        ("morphological filtering (opening, closing)", ("morph_px",)),
        ("hatching fill primitive, zig-zag joins", ("hatch_angle", "max_hatch_spacing")),
        ("stroke ordering (greedy nearest neighbour, 2-opt)", ("two_opt",)),
        ("budget fit (hatch spacing from the drawing time) and timing at the speed bound", ()),
    ]

    @classmethod
    def unsupported_reason(cls, dynamics):
        return supported(dynamics)

    def plan(self, problem, dynamics, progress=None):
        p: ClassicParams = self.params
        d, source = target_image(problem, self.name)
        size = problem.size
        H, W = d.shape
        px = size[0] / W  # metres per target pixel
        speed = float(dynamics.u_max)
        h = step_length(speed, problem.dt)
        N = problem.steps
        start = np.asarray(dynamics.pen(problem.x0), dtype=float)

        # 1–2. outlines
        grey = np.round(255 * (1 - d)).astype(np.uint8)
        if p.blur_px > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), p.blur_px)
        edges = cv2.Canny(grey, p.canny_low, p.canny_high, L2gradient=True) > 0
        curves, found = trace_curves(edges, p.min_contour_px)
        contours = []
        for c in curves:
            c = c[simplify(c.astype(float), p.simplify_px)] if p.simplify_px > 0 else c
            contours.append(pixels_to_canvas(c, d.shape, size))
        if progress:
            progress(0.2)
        contours, _ = order_strokes(contours, start, p.two_opt)
        dropped = 0
        if steps_of(contours, start, h) > N:  # outlines alone exceed the budget: keep the longest
            lengths = np.array([np.hypot(*np.diff(c, axis=0).T).sum() for c in contours])
            by_length = [contours[i] for i in np.argsort(-lengths)]
            lo, hi = 0, len(by_length)
            while lo < hi:  # the most contours whose ordered drawing fits
                mid = (lo + hi + 1) // 2
                trial, _ = order_strokes(by_length[:mid], start, two_opt=False)
                lo, hi = (mid, hi) if steps_of(trial, start, h) <= N else (lo, mid - 1)
            dropped = len(contours) - lo
            contours, _ = order_strokes(by_length[:lo], start, p.two_opt)
        used = steps_of(contours, start, h)
        here = contours[-1][-1] if contours else start
        if progress:
            progress(0.4)

        # 3–5. fill regions and hatching, at the densest spacing that fits what is left
        mask = _mask(d, p)
        near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)

        def fill(spacing: float, two_opt: bool) -> list[np.ndarray]:
            lines = hatch(mask, size, spacing, p.hatch_angle, min_length=2 * px)
            lines, _ = order_strokes(lines, here, two_opt)

            def joinable(a, b):  # a zig-zag turn: short, and inside the region all along
                if np.hypot(*(b - a)) > 2.5 * spacing:
                    return False
                t = np.linspace(0, 1, 5)[:, None]
                q = a + (b - a) * t
                c = np.clip((q[:, 0] / size[0] * W).astype(int), 0, W - 1)
                r = np.clip(((size[1] - q[:, 1]) / size[1] * H).astype(int), 0, H - 1)
                return bool(near[r, c].all())

            return join_strokes(lines, joinable)

        room = N - used
        lo_s = p.pen_width
        hi_s = max(p.max_hatch_spacing, lo_s)
        hatches: list[np.ndarray] = []
        spacing = hi_s
        if mask.any() and room > 0:
            if steps_of(fill(lo_s, False), here, h) <= room:
                spacing = lo_s
            else:
                for _ in range(10):  # bisection on log spacing
                    mid = math.sqrt(lo_s * hi_s)
                    if steps_of(fill(mid, False), here, h) <= room:
                        hi_s = mid
                    else:
                        lo_s = mid
                spacing = hi_s
            hatches = fill(spacing, p.two_opt)
        if progress:
            progress(0.8)

        info = {
            "planner": "classic (Calinon et al. 2005: edges + binarisation + hatching)",
            "target_source": source,
            "contours_found": int(found),
            "contours_drawn": len(contours),
            "contours_dropped_for_time": int(dropped),
            "fill_fraction": float(mask.mean()),
            "hatch_strokes": len(hatches),
            "hatch_spacing_m": float(spacing) if hatches else None,
            "speed_m_s": speed,
            "independent_processes": len(self.processes),
            "processes": [{"name": n, "parameters": {k: getattr(p, k) for k in ks}} for n, ks in self.processes],
            "parameters": p.model_dump(),
        }
        plan = timed_plan(contours + hatches, problem, dynamics, speed, info)
        if progress:
            progress(1.0)
        return plan
