"""What the stroke-based planners share: the target image, tracing pixel curves, ordering
strokes to cut pen-up travel, and timing strokes into a Plan at a bounded pen speed.

Frames: images have row 0 at the top (y = Ly), as ``Problem.target``; strokes are n × 2
arrays in canvas metres, origin bottom-left, y up (docs/design.md §2).
"""
from __future__ import annotations

import math

import cv2
import numba
import numpy as np

from ergoframe.errors import PlanningError
from ergoframe.interfaces import Plan, Problem

__all__ = ["step_length", "target_image", "supported", "pixels_to_canvas", "trace_curves", "order_strokes",
           "stroke_steps", "travel_steps", "steps_of", "timed_plan", "join_strokes"]


# -- the image the planner draws ------------------------------------------------------------
def target_image(problem: Problem, who: str) -> tuple[np.ndarray, str]:
    """The target density d ∈ [0, 1] (dark = 1) on its pixel grid, and where it came from.

    ``Problem.target`` when the core passes it; otherwise φ̂ = Σ φ_k F_k reconstructed at
    512 px wide, which only holds the detail K coefficients carry (reported in Plan.info)."""
    phik = np.asarray(problem.phik, dtype=float)
    if not np.isfinite(phik).all():
        k = np.argwhere(~np.isfinite(phik))[0]
        raise PlanningError(f"{who}: φ_k is not finite at k = ({k[0]}, {k[1]}); nothing planned at step 0")
    if problem.target is not None:
        d = np.asarray(problem.target, dtype=float)
        if d.ndim != 2 or min(d.shape) < 2:
            raise PlanningError(f"{who}: Problem.target must be a 2-D density grid; got shape {d.shape}")
        if not np.isfinite(d).all():
            raise PlanningError(f"{who}: Problem.target has non-finite pixels; nothing planned at step 0")
        source = "Problem.target"
    else:
        Lx, Ly = problem.size
        W = 512
        H = max(2, round(W * Ly / Lx))
        d = problem.basis.reconstruct(phik, W, H)
        source = f"φ̂ reconstructed from φ_k at K = {problem.basis.K} (no Problem.target given)"
    d = np.clip(d, 0.0, None)
    peak = d.max()
    if peak <= 0:
        raise PlanningError(f"{who}: the target has no dark pixels; nothing to draw at step 0")
    return (d / peak).astype(np.float32), source


def supported(dynamics) -> str | None:
    """The planners time their strokes at a bounded pen speed: a first-order pen ṗ = u with
    |u| ≤ u_max whose state is the pen position."""
    if dynamics.integrator_order != 1 or dynamics.u_max is None:
        return ("it times strokes at a bounded pen speed, so it needs a first-order pen (ṗ = u, "
                "|u| ≤ u_max), such as single_integrator")
    if dynamics.n != 2 or tuple(dynamics.pen_index) != (0, 1):
        return "it needs the state to be the pen position (x, y)"
    return None


def pixels_to_canvas(pts_px: np.ndarray, shape: tuple[int, int], size) -> np.ndarray:
    """Pixel (column, row) coordinates on an H × W grid covering the canvas → canvas metres
    (pixel centres; row 0 at y = Ly)."""
    H, W = shape
    Lx, Ly = size
    p = np.asarray(pts_px, dtype=float).reshape(-1, 2)
    return np.column_stack([(p[:, 0] + 0.5) * Lx / W, Ly - (p[:, 1] + 0.5) * Ly / H])


def trace_curves(thin: np.ndarray, min_points: int) -> tuple[list[np.ndarray], int]:
    """Open pixel curves of a one-pixel-wide binary image (an edge map or a skeleton), each
    pixel once, and the number of contours OpenCV found.

    ``findContours`` walks around a one-pixel-wide curve, so every pixel comes twice (out and
    back); a contour is cut into runs of pixels not yet emitted, which leaves each curve once,
    in traced order."""
    contours, _ = cv2.findContours(thin.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    seen = np.zeros(thin.shape, dtype=bool)
    curves = []
    for c in contours:
        c = c.reshape(-1, 2)
        fresh = ~seen[c[:, 1], c[:, 0]]
        # a pixel may repeat within one contour too: keep only its first visit
        _, first = np.unique(c[:, 1] * thin.shape[1] + c[:, 0], return_index=True)
        once = np.zeros(len(c), dtype=bool)
        once[first] = True
        keep = fresh & once
        seen[c[:, 1], c[:, 0]] = True
        edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            run = c[a:b]
            # consecutive pixels of a run must touch; split where the walk jumped
            gaps = np.flatnonzero(np.abs(np.diff(run, axis=0)).max(axis=1) > 1) + 1
            for piece in np.split(run, gaps):
                if len(piece) >= min_points:
                    curves.append(piece)
    return curves, len(contours)


# -- ordering: greedy nearest neighbour, then 2-opt -----------------------------------------
@numba.njit(cache=True)
def _greedy(S, E, p0):
    """Visit every stroke once, each time the nearest unvisited end (either end; entering by
    its end reverses the stroke). Returns the order and the reversal flags."""
    n = S.shape[0]
    left = np.arange(n)
    m = n
    order = np.empty(n, np.int64)
    flip = np.zeros(n, np.bool_)
    px, py = p0[0], p0[1]
    for step in range(n):
        best, bj, bf = np.inf, 0, False
        for jj in range(m):
            j = left[jj]
            ds = (S[j, 0] - px) ** 2 + (S[j, 1] - py) ** 2
            if ds < best:
                best, bj, bf = ds, jj, False
            de = (E[j, 0] - px) ** 2 + (E[j, 1] - py) ** 2
            if de < best:
                best, bj, bf = de, jj, True
        j = left[bj]
        left[bj] = left[m - 1]
        m -= 1
        order[step] = j
        flip[step] = bf
        if bf:
            px, py = S[j, 0], S[j, 1]
        else:
            px, py = E[j, 0], E[j, 1]
    return order, flip


@numba.njit(cache=True)
def _d(a, b):
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2)


@numba.njit(cache=True)
def _two_opt(S, E, p0, max_passes, max_evals):
    """2-opt on an open tour of reversible strokes from p0: reversing the block i+1..j flips
    each stroke in it, so only the two travel moves at the block's ends change. S and E
    (starts and ends in tour order) are updated in place; returns the permutation applied
    and the flips."""
    n = S.shape[0]
    perm = np.arange(n)
    flipped = np.zeros(n, np.bool_)
    evals = 0
    for _ in range(max_passes):
        improved = False
        for i in range(-1, n - 2):
            a = p0 if i < 0 else E[i]
            d_in = _d(a, S[i + 1])
            for j in range(i + 1, n):
                evals += 1
                if j < n - 1:
                    delta = _d(a, E[j]) + _d(S[i + 1], S[j + 1]) - d_in - _d(E[j], S[j + 1])
                else:
                    delta = _d(a, E[j]) - d_in
                if delta < -1e-12:
                    lo, hi = i + 1, j
                    while lo < hi:
                        for c in range(2):
                            t = S[lo, c]; S[lo, c] = E[hi, c]; E[hi, c] = t
                            t = E[lo, c]; E[lo, c] = S[hi, c]; S[hi, c] = t
                        t2 = perm[lo]; perm[lo] = perm[hi]; perm[hi] = t2
                        f = flipped[lo]; flipped[lo] = not flipped[hi]; flipped[hi] = not f
                        lo += 1
                        hi -= 1
                    if lo == hi:
                        for c in range(2):
                            t = S[lo, c]; S[lo, c] = E[lo, c]; E[lo, c] = t
                        flipped[lo] = not flipped[lo]
                    improved = True
                    d_in = _d(a, S[i + 1])
            if evals > max_evals:
                return perm, flipped
        if not improved:
            break
    return perm, flipped


def order_strokes(strokes: list[np.ndarray], start, two_opt: bool = True,
                  max_evals: int = 150_000_000) -> tuple[list[np.ndarray], float]:
    """Strokes in drawing order (some reversed) from the pen at ``start``, cutting pen-up
    travel: greedy nearest neighbour, then 2-opt moves until none helps (or ``max_evals``
    move evaluations); returns them and the pen-up travel length."""
    if not strokes:
        return [], 0.0
    p0 = np.asarray(start, dtype=float)
    S = np.array([s[0] for s in strokes], dtype=float)
    E = np.array([s[-1] for s in strokes], dtype=float)
    order, flip = _greedy(S, E, p0)
    S2 = np.where(flip[:, None], E[order], S[order])
    E2 = np.where(flip[:, None], S[order], E[order])
    if two_opt and len(strokes) > 2:
        perm, flipped = _two_opt(S2, E2, p0, 8, max_evals)
        order, flip = order[perm], flip[perm] ^ flipped
    out = [strokes[j][::-1] if f else strokes[j] for j, f in zip(order, flip)]
    ends = np.array([s[0] for s in out])
    prev = np.vstack([p0] + [s[-1] for s in out[:-1]])  # one stroke: just the start
    return out, float(np.linalg.norm(ends - prev, axis=1).sum())


def join_strokes(strokes: list[np.ndarray], joinable) -> list[np.ndarray]:
    """Consecutive strokes drawn as one (no lift) where ``joinable(end, start)`` says the pen
    may stay down across the gap."""
    if not strokes:
        return []
    out = [strokes[0]]
    for s in strokes[1:]:
        if joinable(out[-1][-1], s[0]):
            out[-1] = np.vstack([out[-1], s])
        else:
            out.append(s)
    return out


# -- timing -----------------------------------------------------------------------------------
def step_length(speed: float, dt: float) -> float:
    """The farthest the pen goes in one sample, just inside the speed bound."""
    return speed * dt * (1 - 1e-9)


def stroke_steps(stroke: np.ndarray, h: float) -> int:
    """Samples a stroke takes at most ``h`` metres per step, one vertex per sample at least:
    each segment takes ⌈length / h⌉ steps, so the pen slows on dense, curly strokes."""
    seg = np.hypot(*np.diff(stroke, axis=0).T)
    return int(np.maximum(np.ceil(seg / h), 1).sum()) if len(seg) else 0


def travel_steps(d: float, h: float) -> int:
    """Steps of a pen-up move: at least two, so one sample between strokes has the pen up."""
    return max(2, int(math.ceil(d / h)))


def _resample(stroke: np.ndarray, h: float) -> np.ndarray:
    """Every vertex kept, long segments cut into ⌈length / h⌉ equal steps; the first vertex
    is left out (the sample before is already there)."""
    seg = np.diff(stroke, axis=0)
    n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / h), 1).astype(int)
    idx = np.repeat(np.arange(len(seg)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 1) / np.repeat(n, n)
    return stroke[idx] + seg[idx] * frac[:, None]


def timed_plan(strokes: list[np.ndarray], problem: Problem, dynamics, speed: float,
               info: dict) -> Plan:
    """The strokes drawn in order from the pen's start at ≤ ``speed`` (pen-up travel too),
    sampled at dt over the duration. What does not fit is cut off (``info['cut_strokes']``);
    a drawing that needs less time than the duration is drawn slower to fill it
    (``info['drawing_speed_m_s']``, ``info['time_needed_s']`` at the full speed); what is
    left after that is spent resting with the pen up where it stopped."""
    N, dt = problem.steps, problem.dt
    h = step_length(speed, dt)
    here = np.asarray(dynamics.pen(problem.x0), dtype=float)
    strokes = [s for s in strokes if len(s) >= 2]
    need = steps_of(strokes, here, h)
    info["time_needed_s"] = need * dt  # at the full speed
    if 0 < need < N:
        # Done early: draw slower, so the drawing takes the whole time. The pen's time density
        # then follows its ink (what ε judges), instead of resting on one point at the end.
        lo, hi = h * need / N, h  # the slowest step length that still fits, by bisection
        for _ in range(20):  # short segments take a whole step at any speed: widen the bracket
            if steps_of(strokes, here, lo) > N:
                break
            hi, lo = lo, lo / 2
        for _ in range(24):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if steps_of(strokes, here, mid) <= N else (mid, hi)
        h = hi
    info["drawing_speed_m_s"] = h / dt
    pts = [here[None, :]]
    down = [np.zeros(1, bool)]
    used = drawn = 0
    pen_down_m = travel_m = 0.0
    for s in strokes:
        if len(s) < 2:
            continue
        d = float(np.hypot(*(s[0] - here)))
        m = travel_steps(d, h)
        body = _resample(s, h)
        partial = used + m + len(body) > N
        if partial:  # draw what fits of this stroke, then stop
            body = body[: max(0, N - used - m)]
            if len(body) == 0:
                break
        f = (np.arange(1, m + 1) / m)[:, None]
        flags = np.zeros(m, bool)
        flags[-1] = True  # the pen goes down on the stroke's first vertex
        pts += [here + (s[0] - here) * f, body]
        down += [flags, np.ones(len(body), bool)]
        used += m + len(body)
        travel_m += d
        pen_down_m += float(np.hypot(*np.diff(np.vstack([s[:1], body]), axis=0).T).sum())
        here = body[-1]
        if partial:
            break
        drawn += 1
    cut = len(strokes) - drawn
    xy = np.vstack(pts)
    pen_down = np.concatenate(down)
    if len(xy) < N + 1:  # rest, pen up
        xy = np.vstack([xy, np.repeat(xy[-1:], N + 1 - len(xy), axis=0)])
        pen_down = np.concatenate([pen_down, np.zeros(N + 1 - len(pen_down), bool)])
    xy = np.clip(xy[: N + 1], 0.0, np.asarray(problem.size))
    pen_down = pen_down[: N + 1]
    u = np.empty_like(xy)
    u[:-1] = np.diff(xy, axis=0) / dt
    u[-1] = u[-2] if N >= 1 else 0.0
    runs = int(np.count_nonzero(np.diff(np.concatenate([[0], pen_down.astype(np.int8)])) == 1))
    info.update(strokes=runs, pen_lifts=max(0, runs - 1), strokes_planned=len(strokes),
                cut_strokes=int(cut), pen_down_length_m=pen_down_m, travel_length_m=travel_m,
                busy_fraction=min(1.0, used / max(N, 1)))
    return Plan(t=problem.times, x=xy.copy(), u=u, pen=xy, info=info, pen_down=pen_down)


def steps_of(strokes: list[np.ndarray], start, h: float) -> int:
    """The samples ``timed_plan`` needs for these strokes in this order."""
    here = np.asarray(start, dtype=float)
    total = 0
    for s in strokes:
        total += travel_steps(float(np.hypot(*(s[0] - here))), h) + stroke_steps(s, h)
        here = s[-1]
    return total
