"""Polyline helpers for plotters: stroke splitting, simplification and a motion-time estimate.

Simplification is Douglas–Peucker returning the indices it keeps. OpenCV's approxPolyDP was
tried first, but on an open curve whose last point equals its first it drops the last point
(and the segment to it), and an ergodic scribble often returns to where it started.
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["strokes", "simplify", "polyline_time", "move_time"]

# Douglas–Peucker is O(n²) at worst; chunks of this many points bound the cost, for a few
# extra kept vertices (chunk ends) per stroke.
CHUNK = 4096


def strokes(pen_down: np.ndarray | None, n: int) -> list[tuple[int, int]]:
    """Index ranges [a, b) of the pen-down runs; no column means one stroke over all samples."""
    if pen_down is None:
        return [(0, n)] if n else []
    down = np.asarray(pen_down, dtype=bool).astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], down, [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


@numba.njit(cache=True)
def _dp(pts, eps, keep):
    """Mark the points Douglas–Peucker keeps (iterative, explicit stack)."""
    n = pts.shape[0]
    keep[0] = True
    keep[n - 1] = True
    stack = np.empty((n, 2), np.int64)
    top = 0
    stack[0, 0] = 0
    stack[0, 1] = n - 1
    top = 1
    while top > 0:
        top -= 1
        a = stack[top, 0]
        b = stack[top, 1]
        if b - a < 2:
            continue
        ax, ay = pts[a, 0], pts[a, 1]
        dx, dy = pts[b, 0] - ax, pts[b, 1] - ay
        L2 = dx * dx + dy * dy
        best, bi = -1.0, -1
        for i in range(a + 1, b):
            px, py = pts[i, 0] - ax, pts[i, 1] - ay
            if L2 > 0.0:
                s = (px * dx + py * dy) / L2
                if s < 0.0:
                    s = 0.0
                elif s > 1.0:
                    s = 1.0
                ex, ey = px - s * dx, py - s * dy
            else:  # the chord is a point: distance to it
                ex, ey = px, py
            d = ex * ex + ey * ey
            if d > best:
                best, bi = d, i
        if best > eps * eps:
            keep[bi] = True
            stack[top, 0] = a
            stack[top, 1] = bi
            stack[top + 1, 0] = bi
            stack[top + 1, 1] = b
            top += 2


def simplify(pts: np.ndarray, eps: float) -> np.ndarray:
    """Indices of ``pts`` (n × 2) kept so every point lies within ``eps`` of the polyline
    through the kept ones (distance to the segment, not the infinite line). The first and
    last points are always kept."""
    pts = np.ascontiguousarray(pts, dtype=float)
    n = len(pts)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, dtype=np.bool_)
    for a in range(0, n - 1, CHUNK):
        b = min(a + CHUNK, n - 1)
        sub = np.zeros(b - a + 1, dtype=np.bool_)
        _dp(pts[a : b + 1], float(eps), sub)
        keep[a : b + 1] |= sub
    return np.flatnonzero(keep)


@numba.njit(cache=True)
def _passes(L, vj, a):
    """Entry/exit speeds per segment: start and end at rest, each junction at most vj, and
    reachable with acceleration a forwards and backwards (a look-ahead planner)."""
    m = L.shape[0]
    v = np.empty(m + 1)  # speed at each vertex
    v[0] = 0.0
    v[m] = 0.0
    for i in range(1, m):
        v[i] = vj[i - 1]
    for i in range(m - 1, -1, -1):  # backward: able to slow down in time
        lim = math.sqrt(v[i + 1] * v[i + 1] + 2.0 * a * L[i])
        if v[i] > lim:
            v[i] = lim
    for i in range(m):  # forward: able to speed up in time
        lim = math.sqrt(v[i] * v[i] + 2.0 * a * L[i])
        if v[i + 1] > lim:
            v[i + 1] = lim
    return v


def _trapezoid(L, v0, v1, vmax, a):
    """Time of each segment: accelerate from v0, cruise at vmax if there is room, brake to v1."""
    d_acc = (vmax**2 - v0**2) / (2 * a)
    d_dec = (vmax**2 - v1**2) / (2 * a)
    cruise = d_acc + d_dec <= L
    vp = np.where(cruise, vmax, np.sqrt(np.maximum((2 * a * L + v0**2 + v1**2) / 2, 0.0)))
    vp = np.maximum(vp, np.maximum(v0, v1))
    t = (vp - v0) / a + (vp - v1) / a
    return t + np.where(cruise, (L - d_acc - d_dec) / vmax, 0.0)


def polyline_time(pts: np.ndarray, speed: float, accel: float, junction_deviation: float) -> float:
    """Seconds to run a polyline from rest to rest at ``speed`` (units/s) with ``accel``
    (units/s²). Corner speeds follow GRBL's junction-deviation rule: a circle of radius r
    tangent to both segments, r = δ sin(θ/2) / (1 − sin(θ/2)), taken at v² = a r."""
    pts = np.asarray(pts, dtype=float)
    d = np.diff(pts, axis=0)
    L = np.hypot(d[:, 0], d[:, 1])
    ok = L > 1e-12
    d, L = d[ok], L[ok]
    if len(L) == 0:
        return 0.0
    u = d / L[:, None]
    cos_theta = np.clip(-(u[:-1] * u[1:]).sum(1), -1.0, 1.0)  # θ: angle between the segments
    sin_half = np.sqrt(np.maximum(0.5 * (1.0 - cos_theta), 0.0))
    with np.errstate(divide="ignore"):
        r = np.where(sin_half < 1 - 1e-9, junction_deviation * sin_half / (1.0 - sin_half), np.inf)
    vj = np.minimum(np.sqrt(accel * r), speed)
    v = _passes(L, vj, float(accel))
    return float(_trapezoid(L, v[:-1], v[1:], speed, accel).sum())


def move_time(length: float, speed: float, accel: float) -> float:
    """A single straight move from rest to rest."""
    if length <= 0:
        return 0.0
    return float(_trapezoid(np.array([length]), np.zeros(1), np.zeros(1), speed, accel)[0])
