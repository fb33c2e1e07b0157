"""Closed-form ergodic control (Mathew & Mezić 2011, "spectral multiscale coverage").

S_k(t) = t (c_k(t) − φ_k),  B(t) = Σ Λ_k S_k(t) ∇F_k(p(t)).
First order (ṗ = u):  u = −u_max B / |B|.
Second order (p̈ = u): u = −u_max (c v + B) / |c v + B|.
The pen reflects at the canvas border. Each step costs O(K²); cos(kθ) and sin(kθ) for all
k come from one cos/sin by the Chebyshev recurrence.
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.errors import PlanningError
from ergoframe.interfaces import Controller, Plan
from ergoframe.kernels import CfecLaw, FeedbackTerms, cfec_run

CHUNKS = 50  # progress granularity
# Multiply-adds per compiled call at most (≈ 0.02–0.05 s): between calls Python sees Ctrl-C and
# reports progress, so a large plan (K = 200, millions of steps) still stops within a second.
CHUNK_WORK = 2e7


class CFEC(Controller):
    """Closed-form ergodic control for ṗ = u (first order) and p̈ = u (second order)."""

    name = "cfec"
    saturates = True

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        pen_speed: float = Field(0.5, gt=0, description=(
            "second order: the speed the pen settles at, m/s; sets the velocity gain "
            "c = |B| / pen_speed in u ∝ −(c v + B)"))
        velocity_gain: float = Field(0.0, ge=0, description=(
            "second order: a fixed velocity gain c instead, 1/s (the published form; 0 = use "
            "pen_speed); the pen then settles near |B| / c, which depends on K"))

    # the keys these fields had (old → new), accepted for one release
    renamed_params: ClassVar[dict[str, str]] = {"cruise_speed": "pen_speed", "damping": "velocity_gain"}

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
        law = CfecLaw(order, float(dynamics.u_max), self.params.velocity_gain, self.params.pen_speed, kick)
        chunks = max(CHUNKS, int(np.ceil((N + 1) * basis.K ** 2 / CHUNK_WORK)))
        bounds = np.linspace(0, N + 1, chunks + 1).astype(int)
        for i0, i1 in zip(bounds[:-1], bounds[1:]):
            bad = cfec_run(law, terms, Lx, Ly, problem.dt, state, acc, i0, i1, (xs, us))
            if bad >= 0:
                raise PlanningError(f"cfec: the feedback became non-finite at step {bad} "
                                    f"(t = {bad * problem.dt:.3f} s); check the target and the parameters")
            if progress is not None:
                progress(i1 / (N + 1))
        us[N] = us[N - 1] if N > 0 else us[N]
        x = xs[:, : dynamics.n]
        return Plan(t=problem.times, x=x, u=us, pen=xs[:, :2].copy(), info={"order": order})
