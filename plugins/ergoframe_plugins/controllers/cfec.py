"""Closed-form ergodic control (Mathew & Mezić 2011, "spectral multiscale coverage").

S_k(t) = t (c_k(t) − φ_k),  B(t) = Σ Λ_k S_k(t) ∇F_k(p(t)).
First order (ṗ = u):  u = −u_max B / |B|.
Second order (p̈ = u): u = −u_max (c v + B) / |c v + B|.
The pen reflects at the canvas border. Each step costs O(K²); cos(kθ) and sin(kθ) for all
k come from one cos/sin by the Chebyshev recurrence.
"""
from __future__ import annotations

import math
from typing import ClassVar, NamedTuple

import numba
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.errors import PlanningError
from ergoframe.interfaces import Controller, Plan
from ergoframe.kernels import FAST, FeedbackTerms, Trig, accumulate_field, chebyshev, mirror

CHUNKS = 50  # progress granularity


class Law(NamedTuple):
    """The feedback law's constants."""

    order: int  # 1: ṗ = u, 2: p̈ = u
    u_max: float
    gain: float  # second order: a fixed velocity gain c (0: c = |B| / pen_speed)
    pen_speed: float
    kick: np.ndarray  # the seeded direction of the first step


@numba.njit(cache=True, fastmath=FAST)
def _cfec_run(law, terms, Lx, Ly, dt, state, acc, i0, i1, out):
    """Steps i0..i1-1; ``state`` = [x, y, vx, vy] and ``acc`` = Σ F_k dt are carried in place,
    ``out`` = (xs, us) filled. Returns -1, or the first step whose feedback is not finite (the
    plan stops there)."""
    xs, us = out
    order, u_max, gain, pen_speed, kick = law
    wx, wy = terms.wx, terms.wy
    K = wx.shape[0]
    T = Trig(np.empty((1, K)), np.empty((1, K)), np.empty((1, K)), np.empty((1, K)))
    pt = Trig(T.cx[0], T.sx[0], T.cy[0], T.sy[0])  # the same memory, as rows
    syw = np.empty(K)
    px, py, vx, vy = state[0], state[1], state[2], state[3]
    for i in range(i0, i1):
        xs[i, 0] = px; xs[i, 1] = py; xs[i, 2] = vx; xs[i, 3] = vy
        chebyshev(wx[1] * px if K > 1 else 0.0, K, T.cx, T.sx, 0)
        chebyshev(wy[1] * py if K > 1 else 0.0, K, T.cy, T.sy, 0)
        t = (i + 1) * dt
        bx, by = accumulate_field(acc, t, dt, terms, pt, syw)
        if order == 2:
            # c v + B; with no fixed gain, c = |B| / pen_speed makes this u ∝ −(v − v_d) with
            # v_d = −pen_speed·B/|B|: track the first-order direction at the pen speed.
            c = gain if gain > 0.0 else math.sqrt(bx * bx + by * by) / pen_speed
            bx += c * vx
            by += c * vy
        nb = math.sqrt(bx * bx + by * by)
        if not math.isfinite(nb):
            state[0] = px; state[1] = py; state[2] = vx; state[3] = vy
            return i
        if i > 0 and nb > 1e-300:
            ux = -u_max * bx / nb
            uy = -u_max * by / nb
        else:  # one sample says nothing yet: the first step goes in a seeded direction
            ux = u_max * kick[0]
            uy = u_max * kick[1]
        us[i, 0] = ux; us[i, 1] = uy
        if order == 1:
            px += ux * dt
            py += uy * dt
        else:
            px += vx * dt + 0.5 * ux * dt * dt
            py += vy * dt + 0.5 * uy * dt * dt
            vx += ux * dt
            vy += uy * dt
        px, flip = mirror(px, 0.0, Lx)
        vx = -vx if flip else vx
        py, flip = mirror(py, 0.0, Ly)
        vy = -vy if flip else vy
    state[0] = px; state[1] = py; state[2] = vx; state[3] = vy
    return -1


class CFEC(Controller):
    """Closed-form ergodic control for ṗ = u (first order) and p̈ = u (second order)."""

    name = "cfec"
    saturates = True

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        cruise_speed: float = Field(
            0.5, gt=0, description="second order: the speed the pen settles at, m/s; sets the "
            "velocity gain c = |B| / cruise_speed in u ∝ −(c v + B)")
        damping: float = Field(
            0.0, ge=0, description="second order: a fixed velocity gain c instead (the published "
            "form, 0 = use cruise_speed); the pen then settles near |B| / c, which depends on K")

    @classmethod
    def unsupported_reason(cls, dynamics):
        if dynamics.integrator_order in (1, 2) and dynamics.u_max is not None:
            return None
        return ("CFEC is closed-form only for a pen that is a first- or second-order "
                "integrator of a bounded control")

    def plan(self, problem, dynamics, progress=None):
        basis = problem.basis
        order = dynamics.integrator_order
        Lx, Ly = basis.size
        N = problem.steps
        x0 = np.asarray(problem.x0, dtype=float)
        state = np.zeros(4)
        state[: len(x0)] = x0[:4]
        acc = np.zeros((basis.K, basis.K))
        xs = np.empty((N + 1, 4))
        us = np.zeros((N + 1, 2))
        angle = np.random.default_rng(problem.seed).uniform(0, 2 * np.pi)
        kick = np.array([np.cos(angle), np.sin(angle)])
        inv_h = 1.0 / basis.h
        terms = FeedbackTerms(np.ascontiguousarray(problem.phik, dtype=float), basis.lam * inv_h, inv_h,
                              basis.wx, basis.wy)
        law = Law(order, float(dynamics.u_max), self.params.damping, self.params.cruise_speed, kick)
        bounds = np.linspace(0, N + 1, CHUNKS + 1).astype(int)
        for i0, i1 in zip(bounds[:-1], bounds[1:]):
            bad = _cfec_run(law, terms, Lx, Ly, problem.dt, state, acc, i0, i1, (xs, us))
            if bad >= 0:
                raise PlanningError(f"cfec: the feedback became non-finite at step {bad} "
                                    f"(t = {bad * problem.dt:.3f} s); check the target and the parameters")
            if progress is not None:
                progress(i1 / (N + 1))
        us[N] = us[N - 1] if N > 0 else us[N]
        x = xs[:, : dynamics.n]
        return Plan(t=problem.times, x=x, u=us, pen=xs[:, :2].copy(), info={"order": order})
