"""The ink a pen leaves: footprint, coverage and tone (issue 13; docs/design.md, docs/glossary.md).

Coverage. A line of width w and length ℓ inside a region of area A covers ℓ·w/A of it when
nothing overlaps: its *coverage* c. Many lines laid down independently of each other overlap
at random, so a point of paper stays white with probability exp(−c) (Poisson), and the
region's darkness, the *tone* the eye sees, is

    tone = 1 − exp(−c),   c = −ln(1 − tone).

Tone follows coverage at first (tone ≈ c for small c) and saturates: every further line adds
less darkness, and black is never reached. A drawing that should show tone T(x) needs
coverage −ln(1 − T(x)) there — the darker, the more than proportional.

The grid. :class:`InkGrid` holds c(x) on cells over the canvas (row 0 at the top), at least
one pen width wide, at most :data:`GRID_WIDTH_PX` across; a pen-down segment adds
width × length ÷ cell area to the cells it crosses (bilinear), so the pen's width is in the
model and a pen twice as wide needs half the path for the same tone.

The footprint in the metric. The ink of a path is the path convolved with the pen's footprint
(a disc of diameter w), so its Fourier coefficients are the path's times the footprint's,
ĝ_k = 2 J1(ρ_k)/ρ_k (:func:`disc_factor`) with ρ_k = (w/2)·|ω_k|. ε of the ink is Σ Λ_k (ĝ_k c_k − φ_k)² =
Σ Λ_k ĝ_k² (c_k − φ_k/ĝ_k)²: :func:`with_ink_metric` gives any controller that metric by
changing Λ_k and φ_k only (a point pen, w = 0, changes nothing).
"""
from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from .basis import Basis
from .interfaces import Observer, Plan, Problem
from .kernels import deposit_path, lift_run

__all__ = ["tone", "coverage", "TONE_MAX", "GRID_WIDTH_PX", "disc_factor", "footprint_factors", "with_ink_metric",
           "Pen", "LiftRule", "LIFTS", "flattened", "fit_budget", "tidy_strokes", "lift_along",
           "InkGrid", "ComputedObserver", "ink_darkness"]

TONE_MAX = 0.999  # darkness read back as coverage at most −ln(1 − 0.999) ≈ 6.9
GRID_WIDTH_PX = 192  # cells across the canvas at most: the scale the pen decision sees
MIN_FOOTPRINT = 0.05  # ĝ_k below this (a pen as wide as the wavelength) is taken as this


def tone(c):
    """Darkness of paper with coverage c of randomly overlapping lines: 1 − exp(−c)."""
    return -np.expm1(-np.asarray(c, dtype=float))


def coverage(t):
    """The coverage that shows tone t (inverse of :func:`tone`), t clipped to [0, TONE_MAX]."""
    return -np.log1p(-np.clip(np.asarray(t, dtype=float), 0.0, TONE_MAX))


def disc_factor(rho: np.ndarray, nodes: int = 48) -> np.ndarray:
    """2 J1(ρ)/ρ, the mean of cos(ω·x) over a disc of radius r at ρ = r|ω|: (2/π) ∫ √(1−s²) cos(ρs) ds
    over [−1, 1] by Gauss–Chebyshev quadrature of the second kind (exact to 1e-12 for ρ < 30;
    numpy only: the core does not import scipy)."""
    i = np.arange(1, nodes + 1)
    s = np.cos(i * np.pi / (nodes + 1))
    w = np.pi / (nodes + 1) * np.sin(i * np.pi / (nodes + 1)) ** 2
    rho = np.asarray(rho, dtype=float)
    return (2.0 / np.pi) * np.tensordot(np.cos(rho[..., None] * s), w, axes=([-1], [0]))


def footprint_factors(basis: Basis, width: float) -> np.ndarray:
    """ĝ_k of a disc footprint of diameter ``width`` (K × K, 1 at k = 0)."""
    rho = 0.5 * float(width) * np.hypot(basis.wx[:, None], basis.wy[None, :])
    return np.maximum(disc_factor(rho), MIN_FOOTPRINT)


def with_ink_metric(problem: Problem, width: float) -> Problem:
    """``problem`` whose ergodic metric is that of the ink (see the module docstring): a copy
    of the basis with Λ_k ĝ_k² and φ_k / ĝ_k. Unchanged for width 0."""
    if width <= 0:
        return problem
    g = footprint_factors(problem.basis, width)
    basis = copy.copy(problem.basis)
    basis.lam = problem.basis.lam * g * g
    return replace(problem, basis=basis, phik=problem.phik / g)


@dataclass(frozen=True)
class Pen:
    """The pen as the ink model sees it (from the profile's ``pen`` section).

    ``width``: the line it leaves, m. ``lift_length``: the pen-down path the machine draws in
    the time one lift (raise and lower) costs, m — ``pen.lift_seconds`` × the machine's drawing
    speed; a pen-up stretch or a stroke shorter than this is not worth a lift (docs/glossary.md).
    """

    width: float
    lift_length: float = 0.0

    @classmethod
    def of(cls, profile) -> "Pen":
        p = profile.pen
        speed = p.machine_speed if p.machine_speed is not None else (p.speed or 0.0)
        return cls(width=float(p.width), lift_length=float(p.lift_seconds) * float(speed))


@dataclass(frozen=True)
class LiftRule:
    """When the pen goes down (docs/design.md, "Ink"): where the coverage still owed under it is
    at least ``pen_down_owed`` lines' worth, up again below ``pen_up_owed`` (hysteresis); the
    target asks for tone ``darkest`` at its darkest (lowered to what the path can lay); strokes
    shorter than ``min_stroke`` (m) are dropped and pen-up stretches shorter than ``min_gap`` or
    ``lift_gap`` lift lengths are drawn through, unless they cross target whose tone is lighter
    than ``through_tone`` (0: only white paper); ``flatten``: the blur (share of the width) by
    which broad tones fade first when the time cannot lay them all (:func:`fit_budget`; 0, off:
    it trades the drawing's ε for its features, which the arm profiles choose).
    CFEC's parameters of the same names default to these; :func:`lift_along` applies them to a
    path planned without a pen."""

    darkest: float = 0.85
    pen_down_owed: float = 0.6
    pen_up_owed: float = 0.2
    min_stroke: float = 0.002
    min_gap: float = 0.001
    lift_gap: float = 0.25
    through_tone: float = 0.0
    flatten: float = 0.0


LIFTS = LiftRule()


class InkGrid:
    """Coverage c on cells over a canvas of ``size`` (row 0 at the top)."""

    def __init__(self, size: tuple[float, float], width: float, width_px: int | None = None):
        Lx, Ly = map(float, size)
        W = width_px or int(np.clip(round(Lx / max(width, 1e-9)), 16, GRID_WIDTH_PX))
        H = max(1, round(W * Ly / Lx))
        self.size, self.width = (Lx, Ly), float(width)
        self.cov = np.zeros((H, W))
        self.cell_area = (Lx / W) * (Ly / H)

    @property
    def shape(self) -> tuple[int, int]:
        return self.cov.shape

    @property
    def per_m(self) -> float:
        """Coverage one metre of line adds to one cell."""
        return self.width / self.cell_area

    def add(self, xy: np.ndarray, down: np.ndarray | None, i0: int = 0, i1: int | None = None) -> None:
        """The ink of samples [i0, i1) of a path (segments j−1 → j with both ends down)."""
        i1 = len(xy) if i1 is None else int(i1)
        a = max(int(i0) - 1, 0)  # only the samples needed: a replan must not cost the whole plan
        part = np.ascontiguousarray(xy[a:i1, :2], dtype=float)
        d = np.ones(len(part), bool) if down is None else np.ascontiguousarray(down[a:i1], dtype=bool)
        deposit_path(self.cov, part, d, int(i0) - a, len(part), *self.size, self.per_m)

    def darkness(self) -> np.ndarray:
        return tone(self.cov)

    def resample(self, image: np.ndarray) -> np.ndarray:
        """An image over the canvas (any resolution) on this grid's cells (area average)."""
        H, W = self.shape
        a = np.asarray(image, dtype=np.float64)
        if a.shape == (H, W):
            return a.copy()
        interp = cv2.INTER_AREA if a.shape[1] >= W else cv2.INTER_LINEAR
        return cv2.resize(a, (W, H), interpolation=interp)


class ComputedObserver(Observer):
    """``--feedback computed``: the ink model of the plan so far (Paul's computational feedback).
    Each call adds the ink of the samples since the previous call."""

    def __init__(self, size, width: float, width_px: int | None = None):
        self.grid = InkGrid(size, width, width_px)
        self.done = 0

    def observe(self, plan: Plan, upto: int) -> np.ndarray:
        self.grid.add(plan.pen, plan.pen_down, self.done, upto)
        self.done = max(self.done, int(upto))
        return self.grid.darkness()


def ink_darkness(xy, down, size, width: float, width_px: int | None = None) -> np.ndarray:
    """The ink model's darkness of a whole path (H × W, row 0 at the top)."""
    g = InkGrid(size, width, width_px)
    g.add(np.asarray(xy, dtype=float), down)
    return g.darkness()


# -- pen lifts ------------------------------------------------------------------------------
def flattened(density: np.ndarray, gamma: float, blur: float, blurred: np.ndarray | None = None) -> np.ndarray:
    """``density`` less ``gamma`` times its Gaussian blur (σ = ``blur`` × its width), clipped at 0
    and scaled back so its 99.5th percentile is the density's: broad tones fade, what is darker
    than its surroundings (an eye, a frame, the sky's rim around a star) keeps its darkness. (The
    scaling undoes the fading of a perfectly even field until γ = 1; photos are never that even.)"""
    if gamma <= 0:
        return density
    b = _blurred(density, blur) if blurred is None else blurred
    f = np.clip(density - gamma * b, 0.0, None)
    top, ref = float(np.percentile(f, 99.5)), float(np.percentile(density, 99.5))
    return np.clip(f * (ref / top), 0.0, 1.0) if top > 0 else f


def _blurred(density: np.ndarray, blur: float) -> np.ndarray:
    return cv2.GaussianBlur(density, (0, 0), max(1.0, blur * density.shape[1]), borderType=cv2.BORDER_REFLECT)


def fit_budget(density: np.ndarray, darkest: float, budget: float, floor: float = 0.0,
               flatten: float = 0.0) -> np.ndarray:
    """Coverage per cell for tone β·density, β ≤ darkest the largest whose total ≤ budget, but
    at least ``floor``.

    With ``flatten`` > 0 (a blur, share of the width), a budget the darkest tone does not fit is
    met by fading the broad tones first (:func:`flattened`, γ the least that fits): a busy or
    dark photo keeps its features dark instead of every tone paling alike into an even
    scribble. Only if γ = 1 does not fit is β lowered."""
    def total(beta, d):
        return float(coverage(beta * d).sum())

    if total(darkest, density) <= budget:
        return coverage(darkest * density)
    if flatten > 0:
        b = _blurred(density, flatten)  # the same for every γ

        def fade(gamma):
            return flattened(density, gamma, flatten, b)

        lo, hi, faded = 0.0, 1.0, fade(1.0)
        if total(darkest, faded) <= budget:
            for _ in range(20):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if total(darkest, fade(mid)) <= budget else (mid, hi)
            faded = fade(hi)
        density = faded
        if total(darkest, density) <= budget:
            return coverage(darkest * density)
    lo, hi = 0.0, darkest
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if total(mid, density) <= budget else (lo, mid)
    return coverage(max(lo, floor) * density)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def tidy_strokes(down, xs, a, b, want, grid, stroke_min, gap_min, final=False, through_tone=0.0) -> int:
    """Strokes and pen-up stretches of down[a:b] that are not worth a lift, removed in place:
    gaps shorter than ``gap_min`` (m of path) drawn through unless they cross target lighter than
    ``through_tone`` (0: white), then strokes shorter than ``stroke_min`` dropped. The
    last run may go on in the next window and is left alone (unless ``final``); returns where it
    starts (the new commit point)."""
    if b - a < 2:
        return a
    seg = np.r_[0.0, np.hypot(*np.diff(xs[a:b, :2], axis=0).T)]
    arc = np.cumsum(seg)
    d = down[a:b]
    H, W = want.shape
    Lx, Ly = grid.size
    light = float(coverage(through_tone))  # want is coverage

    def white(i, j):
        x, y = xs[a + i : a + j, 0], xs[a + i : a + j, 1]
        c = np.clip((x / Lx * W).astype(int), 0, W - 1)
        r = np.clip(((Ly - y) / Ly * H).astype(int), 0, H - 1)
        return bool((want[r, c] <= light).any())

    # a first run that goes on from before a was committed as it is: left alone
    keep = int(np.argmax(d != d[0])) if (a > 0 and down[a - 1] == d[0]) and (d != d[0]).any() else 0
    if a > 0 and down[a - 1] == d[0] and not (d != d[0]).any():
        return b  # the whole window goes on with that run
    runs = [(i, j) for i, j in _runs(~d) if i >= keep]
    for i, j in runs:
        closed_left = i > 0 or a > 0
        if closed_left and j < b - a and arc[j] - arc[max(i - 1, 0)] < gap_min and not white(i, j):
            d[i:j] = True
    runs = [(i, j) for i, j in _runs(d) if i >= keep]
    for k, (i, j) in enumerate(runs):
        if (j < b - a or final) and arc[j - 1] - arc[i] < stroke_min:
            if j == b - a and not final:
                continue
            d[i:j] = False
    if final:
        return b
    change = np.flatnonzero(d[1:] != d[:-1])
    start = int(change[-1]) + 1 if len(change) else 0
    # A last run already long enough to stay as it is (a stroke past min_stroke, a pen-up
    # stretch past gap_min) is committed too: pending work stays bounded however long it lasts.
    if arc[-1] - arc[start] >= (stroke_min if d[-1] else gap_min):
        return b
    return a + start


def lift_along(plan: Plan, target: np.ndarray, size, pen: Pen, rule: LiftRule = LIFTS) -> Plan:
    """``plan`` with its pen lowered only where the ink model still owes coverage: the decision
    CFEC makes as it plans (:class:`LiftRule`), made along a path planned without it (E-iSAC,
    PTO). The path is not changed; the target asks for the coverage the path's own length can
    lay, and what its pen-up stretches would have drawn is simply not drawn."""
    grid = InkGrid(size, pen.width)
    density = np.clip(grid.resample(target), 0.0, 1.0)
    P = np.ascontiguousarray(plan.pen, dtype=float)
    budget = float(np.hypot(*np.diff(P, axis=0).T).sum()) * grid.per_m
    one_line = grid.per_m * np.sqrt(grid.cell_area)
    hi, lo = rule.pen_down_owed * one_line, rule.pen_up_owed * one_line
    want = fit_budget(density, rule.darkest, budget, floor=min(rule.darkest, float(tone(2.0 * hi))),
                      flatten=rule.flatten)
    (Lx, Ly), (H, W) = grid.size, grid.shape
    down = np.zeros(len(P), bool)
    down[0] = want[min(H - 1, max(0, int((Ly - P[0, 1]) / Ly * H))), min(W - 1, max(0, int(P[0, 0] / Lx * W)))] >= hi
    lift_run(want, grid.cov, P, down, hi, lo, Lx, Ly, grid.per_m)
    tidy_strokes(down, P, 0, len(P), want, grid, rule.min_stroke, max(rule.min_gap, rule.lift_gap * pen.lift_length),
                 final=True, through_tone=rule.through_tone)
    strokes = len(_runs(down))
    info = {**plan.info, "lifted_after_planning": True, "lift_rule": asdict(rule), "strokes": strokes,
            "pen_lifts": max(0, strokes - 1)}
    return replace(plan, pen_down=down, info=info)
