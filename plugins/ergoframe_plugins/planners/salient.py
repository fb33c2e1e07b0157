"""``salient``: salient lines first, then shading placed by computational feedback — the
open-loop variant of Tresset & Fol Leymarie's "Paul" (2013), as a planner.

1. *Salient lines*: dark line-like features at the scale of eyes and strokes, found as the
   positive part of a difference of Gaussians of the density (darker than the surround),
   kept by hysteresis, thinned to one pixel (scikit-image's ``skeletonize``), traced, and
   ranked by their summed response; the most salient are drawn first, within ``line_share``
   of the drawing time.
2. *Shading by computational feedback*: the ink so far is simulated on a coarse grid (each
   stroke adds pen width × length of coverage c to the cells it crosses; darkness 1 − e^(−c),
   as overlapping strokes darken paper), and the next shading stroke goes where the drawing is
   lighter than the target by the most, both averaged over a stroke's footprint: a small
   zig-zag patch of parallel lines along the local isophote (the direction of constant tone),
   jittered by the seed, its lines spaced so they add the coverage missing there (wide apart
   for a light tone). Patches are placed in batches, each batch ordered to cut travel, until
   the drawing time is used up or the drawing is nowhere lighter than the target by more than
   ``tolerance``.

The target tone is the density, scaled down when the budget's ink could not reach it (a
darkness the budget cannot buy is not asked for), capped at 0.9; a drawing finished early is
drawn slower so it takes the whole time (as the classic planner).
"""
from __future__ import annotations

import math
from typing import ClassVar

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.interfaces import Controller

from ..backends.polyline import simplify
from ._strokes import step_length, order_strokes, pixels_to_canvas, steps_of, supported, target_image, timed_plan, trace_curves

__all__ = ["Salient", "SalientParams"]

MAX_TONE = 0.9


class SalientParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    pen_width: float = Field(0.00025, gt=0, description="width of the pen's line, m (the profile's pen.width)")
    line_sigma_px: float = Field(1.5, gt=0, description="inner Gaussian σ of the line detector, target pixels")
    surround_sigma_px: float = Field(4.0, gt=0, description="outer Gaussian σ of the line detector, target pixels")
    line_high: float = Field(0.06, gt=0, description="hysteresis: response that starts a line (density units)")
    line_low: float = Field(0.03, gt=0, description="hysteresis: response that continues a line")
    min_line_px: int = Field(12, ge=2, description="lines shorter than this many pixels are dropped")
    line_share: float = Field(0.3, ge=0, le=1, description="most of the drawing time salient lines may take")
    feedback_px: int = Field(128, ge=16, le=512, description="width of the simulated-ink grid, cells")
    stroke_length: float = Field(0.05, gt=0, le=0.5, description="shading stroke length, fraction of canvas width")
    patch_lines: int = Field(3, ge=1, le=32, description="parallel lines per shading stroke (a zig-zag)")
    patch_spacing: float = Field(4.0, gt=0, description="closest spacing of a patch's lines (darkest tone), pen widths")
    hatch_angle: float = Field(45.0, description="shading direction where the tone is flat, degrees")
    jitter_deg: float = Field(15.0, ge=0, description="random turn of each shading stroke, degrees (seeded)")
    batch: int = Field(128, ge=1, description="shading strokes placed per feedback round before ordering")
    tolerance: float = Field(0.005, ge=0, description="stop when the drawing is nowhere lighter than this")


def _deposit(C: np.ndarray, pts: np.ndarray, size, cell: float, width: float) -> tuple[slice, slice]:
    """Add a polyline's ink to the coverage grid C (row 0 at the top): pen width × length per
    cell area, sampled every half cell. Returns the rows and columns it touched."""
    Hc, Wc = C.shape
    seg = np.diff(pts, axis=0)
    L = np.hypot(seg[:, 0], seg[:, 1])
    n = np.maximum(np.ceil(L / (0.5 * cell)), 1).astype(int)
    idx = np.repeat(np.arange(len(seg)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 0.5) / np.repeat(n, n)
    q = pts[idx] + seg[idx] * frac[:, None]
    c = np.clip((q[:, 0] / cell).astype(int), 0, Wc - 1)
    r = np.clip(((size[1] - q[:, 1]) / cell).astype(int), 0, Hc - 1)
    np.add.at(C, (r, c), (L / n)[idx] * width / cell**2)
    return slice(r.min(), r.max() + 1), slice(c.min(), c.max() + 1)


def _hysteresis(response: np.ndarray, low: float, high: float) -> np.ndarray:
    """Pixels above ``low`` connected (8-neighbourhood) to a pixel above ``high``."""
    n, labels = cv2.connectedComponents((response > low).astype(np.uint8), connectivity=8)
    strong = np.zeros(n, bool)
    strong[np.unique(labels[response > high])] = True
    strong[0] = False
    return strong[labels]


def _tone_gain(T: np.ndarray, ink_area: float, cell: float) -> float:
    """g such that the coverage −ln(1 − min(g·T, MAX_TONE)) summed over the cells equals the
    ink the budget lays (pen width × length), by bisection."""
    def need(g):
        t = np.minimum(g * T, MAX_TONE)
        return float(-np.log1p(-t).sum() * cell**2)

    lo, hi = 0.0, 1.0
    while need(hi) < ink_area and hi < 1e6 and need(hi) < need(hi * 2):
        hi *= 2
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if need(mid) < ink_area else (lo, mid)
    return hi


def _patch(centre, angle, length, lines, spacing, size) -> np.ndarray:
    """A zig-zag of ``lines`` parallel lines of ``length`` at ``angle``, ``spacing`` apart,
    centred on ``centre``, kept on the canvas."""
    a = np.array([math.cos(angle), math.sin(angle)])
    n = np.array([-a[1], a[0]])
    offs = (np.arange(lines) - (lines - 1) / 2) * spacing
    pts = []
    for i, o in enumerate(offs):
        ends = [centre + o * n - a * length / 2, centre + o * n + a * length / 2]
        pts += ends if i % 2 == 0 else ends[::-1]
    return np.clip(np.array(pts), 0.0, np.asarray(size))


class Salient(Controller):
    """Salient lines, then feedback shading, Paul-style; one pen lift per stroke."""

    name = "salient"
    Params = SalientParams
    saturates = True
    processes: ClassVar[list[tuple[str, tuple[str, ...]]]] = [
        ("salient-line extraction (difference of Gaussians, hysteresis)",
         ("line_sigma_px", "surround_sigma_px", "line_high", "line_low")),
        ("thinning and tracing (skeletonize, length filter)", ("min_line_px",)),
        ("line selection by saliency within a share of the time", ("line_share",)),
        ("simulated ink (computational feedback)", ("feedback_px", "tolerance")),
        ("shading primitive (zig-zag patch along the isophote)",
         ("stroke_length", "patch_lines", "patch_spacing", "hatch_angle", "jitter_deg")),
        ("stroke ordering per feedback round (greedy nearest neighbour, 2-opt)", ("batch",)),
        ("tone scaling to the budget and timing at the speed bound", ()),
    ]

    @classmethod
    def unsupported_reason(cls, dynamics):
        return supported(dynamics)

    def plan(self, problem, dynamics, progress=None):
        from skimage.morphology import skeletonize

        p: SalientParams = self.params
        d, source = target_image(problem, self.name)
        size = problem.size
        Lx, Ly = size
        speed = float(dynamics.u_max)
        h = step_length(speed, problem.dt)
        N = problem.steps
        start = np.asarray(dynamics.pen(problem.x0), dtype=float)
        rng = np.random.default_rng(problem.seed)

        # 1. salient lines: darker than their surround at the scale of features
        response = cv2.GaussianBlur(d, (0, 0), p.line_sigma_px) - cv2.GaussianBlur(d, (0, 0), p.surround_sigma_px)
        lines_px = _hysteresis(response, min(p.line_low, p.line_high), p.line_high)
        curves, found = trace_curves(skeletonize(lines_px), p.min_line_px)
        scored = []
        for c in curves:
            strength = float(response[c[:, 1], c[:, 0]].sum())
            c = c[simplify(c.astype(float), 0.6)]
            scored.append((strength, pixels_to_canvas(c, d.shape, size)))
        scored.sort(key=lambda z: -z[0])
        budget_lines = int(p.line_share * N)
        chosen: list[np.ndarray] = []
        for _, c in scored:  # the most salient first, while the ordered lines fit their share
            chosen.append(c)
            if len(chosen) % 16 == 0 and steps_of(order_strokes(chosen, start, False)[0], start, h) > budget_lines:
                break
        lines, _ = order_strokes(chosen, start, True)
        while lines and steps_of(lines, start, h) > budget_lines:
            lines = lines[:-1]
        used = steps_of(lines, start, h)
        here = lines[-1][-1] if lines else start
        if progress:
            progress(0.2)

        # 2. shading by computational feedback
        Wc = p.feedback_px
        Hc = max(4, round(Wc * Ly / Lx))
        cell = Lx / Wc
        T = cv2.GaussianBlur(cv2.resize(d, (Wc, Hc), interpolation=cv2.INTER_AREA), (0, 0), 1.0)
        gy, gx = np.gradient(cv2.GaussianBlur(T, (0, 0), 1.5))
        iso = np.arctan2(gy, -gx) + np.pi / 2  # canvas frame (rows run down): along constant tone
        flat = np.hypot(gx, gy) < 0.01
        iso[flat] = math.radians(p.hatch_angle)
        C = np.zeros((Hc, Wc))
        for c in lines:
            _deposit(C, c, size, cell, p.pen_width)
        ink_area = p.pen_width * speed * problem.duration * 0.85  # leave some time for pen-up travel
        # Tones are compared over a patch's footprint (Gaussian σ = a quarter stroke length):
        # one stroke is far darker than a light tone where it lies, so cell by cell every
        # light cell would look done after one stroke; averaged, strokes spread as the tone asks.
        sb = max(0.5, 0.25 * p.stroke_length * Lx / cell)
        m = int(math.ceil(3 * sb))

        def aim(ink_area):
            """The target tone for this much ink (never darker than the image asks), blurred,
            and the deficit field."""
            gain = min(1.0, _tone_gain(T, ink_area, cell))
            target = np.minimum(gain * T, MAX_TONE)
            Tb = cv2.GaussianBlur(target, (0, 0), sb)
            return gain, target, Tb, Tb - cv2.GaussianBlur(1 - np.exp(-C), (0, 0), sb)

        gain, target, Tb, E = aim(ink_area)
        shade_len = 0.0
        shade_steps = 0
        length = p.stroke_length * Lx
        spacing = p.patch_spacing * p.pen_width
        patches: list[np.ndarray] = []
        rounds = 0
        done = False
        while not done and used < N:
            batch = []
            for _ in range(p.batch):
                i = int(np.argmax(E))  # where the drawing is lighter than the target by the most
                r, col = divmod(i, Wc)
                if E[r, col] <= p.tolerance:
                    done = True
                    break
                centre = np.array([(col + rng.uniform()) * cell, Ly - (r + rng.uniform()) * cell])
                angle = iso[r, col] + math.radians(p.jitter_deg) * rng.standard_normal()
                # hatching as tone: lines as far apart as the missing coverage asks (w / Δc),
                # so a light tone is sparse lines rather than a few dark patches
                missing = math.log((1 - (1 - math.exp(-C[r, col]))) / (1 - target[r, col]))
                gap = min(max(p.pen_width / max(missing, 1e-6), spacing), length / p.patch_lines)
                patch = _patch(centre, angle, length, p.patch_lines, gap, size)
                rs, cs = _deposit(C, patch, size, cell, p.pen_width)
                r0, r1 = max(0, rs.start - m), min(Hc, rs.stop + m)  # what the blur changes
                c0, c1 = max(0, cs.start - m), min(Wc, cs.stop + m)
                R0, R1, C0, C1 = max(0, r0 - m), min(Hc, r1 + m), max(0, c0 - m), min(Wc, c1 + m)
                Db = cv2.GaussianBlur(1 - np.exp(-C[R0:R1, C0:C1]), (0, 0), sb)
                E[r0:r1, c0:c1] = Tb[r0:r1, c0:c1] - Db[r0 - R0 : r1 - R0, c0 - C0 : c1 - C0]
                batch.append(patch)
            rounds += 1
            batch, _ = order_strokes(batch, here, True)
            for s in batch:
                more = steps_of([s], here, h)
                if used + more > N:
                    done = True
                    break
                patches.append(s)
                used += more
                shade_steps += more
                shade_len += float(np.hypot(*np.diff(s, axis=0).T).sum())
                here = s[-1]
            if not done and shade_steps:
                # re-aim with the ink the remaining time can really lay, at the pen-down
                # length per step the strokes so far achieved (travel and timing included)
                laid = float(C.sum()) * cell**2
                gain, target, Tb, E = aim(laid + p.pen_width * shade_len / shade_steps * (N - used))
            if progress:
                progress(0.2 + 0.75 * min(1.0, used / N))

        info = {
            "planner": "salient (Tresset & Fol Leymarie 2013, 'Paul': salient lines + feedback shading)",
            "target_source": source,
            "contours_found": int(found),
            "lines_traced": len(curves),
            "salient_lines": len(lines),
            "shading_strokes": len(patches),
            "feedback_rounds": rounds,
            "tone_gain": gain,
            "lighter_than_target_max": float(E.max()),
            "speed_m_s": speed,
            "independent_processes": len(self.processes),
            "processes": [{"name": n, "parameters": {k: getattr(p, k) for k in ks}} for n, ks in self.processes],
            "parameters": p.model_dump(),
        }
        plan = timed_plan(lines + patches, problem, dynamics, speed, info)
        if progress:
            progress(1.0)
        return plan
