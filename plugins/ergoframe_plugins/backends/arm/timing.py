"""Time parametrisation of a joint path under the joint limits, at rest at both ends.

Every segment of the motion is a joint path sampled along a path parameter ``s`` (for the
drawing: canvas time) and timed by one routine, :func:`parametrize` (time-optimal TOPP-RA,
then a sliding average that makes it jerk-limited): the drawing keeps its canvas timing
(ds/dt = 1) wherever the limits allow and is slowed locally where they do not; every
segment starts and ends at rest with an S-curve. The timing does not depend on the control
rate; sampled at that rate it is the reference Ruckig follows.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ergoframe.errors import PlanningError

from .dependencies import require

__all__ = ["Limits", "Segment", "TimeLaw", "parametrize"]


@dataclass(frozen=True)
class Limits:
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


@dataclass
class Segment:
    """One phase of the motion at the control rate: joint state per tick, at rest at both ends.

    ``s`` is the path parameter per tick (canvas time for the drawing), ``sigma_min`` the
    smallest ds/dt the limits imposed (1 = never slowed).
    """

    phase: str
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    s: np.ndarray
    sigma_min: float = 1.0
    pen_down: bool = False
    law: "TimeLaw | None" = field(default=None, repr=False)  # the rate-independent timing

    def __len__(self) -> int:
        return len(self.q)


# Shares of the limits. The time-optimal profile (TOPP-RA) uses V_SHARE / A_SHARE of the
# velocity and acceleration limits and J_SHARE of the jerk limit for the path's own jerk
# (d³q/ds³ ṡ³); the smoothed reference must stay within CHECK_SHARE of every limit, which
# leaves Ruckig room to track it without touching a limit.
V_SHARE, A_SHARE, J_SHARE = 0.9, 0.7, 0.5
CHECK_SHARE = (0.95, 0.9, 0.85)  # velocity, acceleration, jerk
CHECK_STEP = 1e-3  # s: the reference is checked on this grid, whatever the control rate
CHECK_CHUNK = 65536  # check samples evaluated at a time (bounded memory)
MAX_REPAIRS = 15
# s: TOPP-RA's gridpoints are at least this far apart along s (every knot of a coarser path).
# Well inside the smoothing window (~0.075 s with the default limits), so the timing hardly
# changes, and the check above catches what happens between gridpoints; long drawings solve
# several times faster.
GRID_STEP = 0.02


class TimeLaw:
    """A joint path q(s) (C² cubic spline through the knots) and its timing s(t).

    s(t) is the time-optimal TOPP-RA profile under the velocity/acceleration limits and a
    per-knot speed cap, then averaged over a sliding window of ``width`` seconds: that
    turns its piecewise-constant s̈ into a continuous one (bounded jerk) and starts and ends
    every segment with an S-curve from rest. Everything is analytic in t, so the
    reference does not depend on the rate it is sampled at.
    """

    def __init__(self, Q: np.ndarray, h: float, limits: Limits, max_rate: float = 1.0,
                 grid_step: float = GRID_STEP):
        self.tp = require("toppra", "toppra", "toppra", PlanningError, submodules=("algorithm", "constraint"))
        self.Q = Q
        knots = np.arange(len(Q)) * h
        self.limits = limits
        self.path = self.tp.SplineInterpolator(knots, Q)
        spl = self.path.cspl
        # d³q/ds³ is constant per spline interval: take the larger side at each knot.
        j3 = np.abs(6.0 * spl.c[0])
        j3k = np.maximum(np.vstack([j3[:1], j3]), np.vstack([j3, j3[-1:]]))
        with np.errstate(divide="ignore"):
            sd_j = np.min(np.cbrt(J_SHARE * limits.jerk / j3k), axis=1)
        cap = np.minimum(max_rate, sd_j) ** 2  # bound on x = ṡ² per knot
        # TOPP-RA's grid: every m-th knot and the last; each gridpoint takes the tightest cap
        # of the knots in its two neighbouring grid intervals.
        # (At least three gridpoints: with only the two ends, both at rest, there is no timing.)
        m = max(1, min(int(round(grid_step / h)), (len(Q) - 1) // 2))
        idx = np.unique(np.r_[np.arange(0, len(Q), m), len(Q) - 1])
        self.s_grid = knots[idx]
        span = np.minimum.reduceat(cap, idx)  # knots idx[j] … idx[j+1]-1
        span = np.minimum(span[:-1], cap[idx[1:]]) if len(idx) > 1 else span  # … and idx[j+1]
        self.cap = np.minimum(np.r_[span[:1], span], np.r_[span, span[-1:]]) if len(idx) > 1 else cap[idx]
        # Window: the jerk the averaging adds, q' Δs̈ / width, stays within half the limit.
        self.width = float(np.max(2.0 * A_SHARE * limits.acceleration / (0.5 * limits.jerk)))
        self._solve()

    def _solve(self) -> None:
        tp = self.tp
        velocity, acceleration = _constraints(np.asarray(self.limits.velocity, float).tobytes(),
                                              np.asarray(self.limits.acceleration, float).tobytes())
        velocity = copy.copy(velocity)  # this law's own cap; the shared one stays untouched (threads)
        velocity.cap = self.cap
        cons = [velocity, acceleration]
        algo = tp.algorithm.TOPPRA(cons, self.path, gridpoints=self.s_grid, parametrizer="ParametrizeConstAccel")
        _, sd, _ = algo.compute_parameterization(0.0, 0.0)
        if sd is None or not np.all(np.isfinite(sd)):
            raise PlanningError("no timing within the joint limits exists for this path")
        sd = np.maximum(sd, 0.0)
        sd[0] = sd[-1] = 0.0
        ds = np.diff(self.s_grid)
        dtau = 2.0 * ds / np.maximum(sd[:-1] + sd[1:], 1e-12)
        self.sd = sd
        self.u = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)  # s̈, constant per interval
        self.tau = np.concatenate([[0.0], np.cumsum(dtau)])
        # ∫ s dt at the knots, for the window average.
        seg = self.s_grid[:-1] * dtau + sd[:-1] * dtau ** 2 / 2 + self.u * dtau ** 3 / 6
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.duration = float(self.tau[-1] + self.width)

    def _raw(self, t: np.ndarray):
        """TOPP-RA's s, ṡ, s̈ and ∫s at times t (at rest before 0 and after the end)."""
        tau, n = self.tau, len(self.tau)
        tc = np.clip(t, 0.0, tau[-1])
        i = np.clip(np.searchsorted(tau, tc, side="right") - 1, 0, n - 2)
        d = tc - tau[i]
        s0, v0, a = self.s_grid[i], self.sd[i], self.u[i]
        s = s0 + v0 * d + 0.5 * a * d ** 2
        v = v0 + a * d
        integ = self.cum[i] + s0 * d + v0 * d ** 2 / 2 + a * d ** 3 / 6 + self.s_grid[-1] * np.maximum(t - tau[-1], 0.0)
        inside = (t > 0.0) & (t < tau[-1])
        return s, np.where(inside, v, 0.0), np.where(inside, a, 0.0), integ

    def state(self, t: np.ndarray):
        """The smoothed timing at times t ∈ [0, duration]: s, ṡ, s̈, s⃛."""
        w = self.width
        t = np.asarray(t, float) - 0.5 * w
        sa, va, aa, ia = self._raw(t + 0.5 * w)
        sb, vb, ab, ib = self._raw(t - 0.5 * w)
        return (ia - ib) / w, (sa - sb) / w, (va - vb) / w, (aa - ab) / w

    def joints(self, t: np.ndarray):
        """s, q, q̇, q̈ and the jerk at times t."""
        s, sd, sdd, sddd = self.state(t)
        s = np.clip(s, 0.0, self.s_grid[-1])
        spl = self.path.cspl
        q, d1, d2, d3 = spl(s), spl(s, 1), spl(s, 2), spl(s, 3)
        qd = d1 * sd[:, None]
        qdd = d2 * sd[:, None] ** 2 + d1 * sdd[:, None]
        jerk = d3 * sd[:, None] ** 3 + 3 * d2 * (sd * sdd)[:, None] + d1 * sddd[:, None]
        return s, q, qd, qdd, jerk

    def check(self):
        """Check-grid times and each sample's largest use of CHECK_SHARE of a limit."""
        tc = np.append(np.arange(0.0, self.duration, CHECK_STEP), self.duration)
        lim = self.limits
        r = np.empty(len(tc))
        for a in range(0, len(tc), CHECK_CHUNK):  # a long drawing has millions of check samples
            _, _, qd, qdd, jerk = self.joints(tc[a:a + CHECK_CHUNK])
            r[a:a + CHECK_CHUNK] = np.max(np.maximum.reduce([np.abs(qd) / (CHECK_SHARE[0] * lim.velocity),
                                                             np.abs(qdd) / (CHECK_SHARE[1] * lim.acceleration),
                                                             np.abs(jerk) / (CHECK_SHARE[2] * lim.jerk)]), axis=1)
        return tc, r

    def repair(self, tc: np.ndarray, r: np.ndarray) -> None:
        """Lower the speed cap around every stretch of check samples above 1, then re-solve."""
        bad = r > 1.0
        edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(np.int8), 0]))
        w = self.width
        for a, b in zip(edges[::2], edges[1::2]):
            worst = float(r[a:b].max())
            lo, hi = self.state(np.array([tc[a] - w, tc[b - 1] + w]))[0]
            i0, i1 = np.searchsorted(self.s_grid, [lo, hi])
            i0, i1 = max(i0 - 1, 0), min(i1 + 1, len(self.s_grid))
            f = float(np.clip(0.97 / np.sqrt(worst), 0.5, 0.95))
            self.cap[i0:i1] = np.minimum(self.cap[i0:i1], (f * self.sd[i0:i1]) ** 2)
        self._solve()


@lru_cache(maxsize=16)
def _constraints(velocity: bytes, acceleration: bytes) -> tuple:
    """TOPP-RA's velocity (with a per-gridpoint cap on ṡ², set before each solve) and
    acceleration constraints for one set of limits. Made once (each law copies the velocity one
    to set its cap): toppra formats its limits into log messages whenever a constraint is built,
    which cost more than a short segment's solve."""
    tp = require("toppra", "toppra", "toppra", PlanningError, submodules=("algorithm", "constraint"))

    class _Cap(tp.constraint.JointVelocityConstraint):
        cap: np.ndarray

        def compute_constraint_params(self, path, gridpoints):
            out = list(super().compute_constraint_params(path, gridpoints))
            out[-1][:, 1] = np.minimum(out[-1][:, 1], self.cap)
            return tuple(out)

    v, a = np.frombuffer(velocity), np.frombuffer(acceleration)
    return _Cap(V_SHARE * v), tp.constraint.JointAccelerationConstraint(A_SHARE * a)


def parametrize(Q: np.ndarray, h: float, limits: Limits, dt: float, phase: str,
                max_rate: float = 1.0) -> Segment:
    """Time-parametrise the joint path Q (samples every ``h`` of path parameter s) and sample
    it at the control period ``dt``: ds/dt ≤ ``max_rate``, as fast as the limits allow
    (time-optimal, then smoothed), at rest at both ends. The timing itself does not depend
    on ``dt``."""
    Q = np.asarray(Q, float)
    if len(Q) < 2:
        Q = np.vstack([Q, Q])
    n = len(Q)
    if np.abs(Q - Q[0]).max() < 1e-12:  # nothing moves: one tick at rest
        z = np.zeros((2, Q.shape[1]))
        return Segment(phase, Q[[0, -1]].copy(), z, z.copy(), np.array([0.0, (n - 1) * h]))
    if n == 2:  # a one-step move (a short stroke between pen lifts): a midpoint gives it a timing
        Q, h = np.vstack([Q[0], 0.5 * (Q[0] + Q[1]), Q[1]]), 0.5 * h
    law = TimeLaw(Q, h, limits, max_rate)
    for _ in range(MAX_REPAIRS):
        tc, r = law.check()
        if r.max() <= 1.0:
            break
        law.repair(tc, r)
    else:
        tc, r = law.check()
        if r.max() > 1.0:
            j = int(np.argmax(r))
            raise PlanningError(f"cannot time the {phase} motion within the joint limits (at {tc[j]:.2f} s of it); "
                                "lower the drawing speed or raise the acceleration limits")
    ticks = int(np.ceil(law.duration / dt - 1e-9))
    tt = np.arange(ticks + 1) * dt
    s, q, qd, qdd, _ = law.joints(tt)
    q[-1], s[-1] = Q[-1], law.s_grid[-1]
    for a in (qd, qdd):
        a[0] = a[-1] = 0.0
    inner = (tc > law.width) & (tc < law.duration - law.width)
    sigma = float(law.state(tc[inner])[1].min()) if inner.any() else 1.0
    return Segment(phase, q, qd, qdd, s, sigma_min=min(sigma, 1.0), law=law)
