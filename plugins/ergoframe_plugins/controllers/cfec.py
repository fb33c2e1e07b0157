"""Closed-form ergodic control (Mathew & Mezić 2011, "spectral multiscale coverage").

S_k(t) = t (c_k(t) − φ_k),  B(t) = Σ Λ_k S_k(t) ∇F_k(p(t)).
First order (ṗ = u):  u = −u_max B / |B|.
Second order (p̈ = u): u = −u_max (c v + B) / |c v + B|.
The pen reflects at the canvas border. Each step costs O(K²); cos(kθ) and sin(kθ) for all
k come from one cos/sin by the Chebyshev recurrence.

Ink-true (when the problem has a pen, ``Problem.ink``; docs/design.md, "Ink"): the time
average counts the ink — pen-down samples, with pen-up travel at ``pen_up_weight`` — against
the coverage the target's tone asks for (ergoframe.ink), and the pen goes down only where
that coverage is still owed under it (hysteresis). Every ``replan_period`` the strokes are
tidied (a pen-up stretch or a stroke shorter than the pen's lift length is not worth a lift)
and the belief of the drawing is reset from what the observer sees (``Problem.observe``).
Without a pen it is the paper's controller, bit for bit.
"""
from __future__ import annotations

import time
from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.errors import PlanningError
from ergoframe.interfaces import Controller, Plan
from ergoframe.ink import LIFTS, InkGrid, coverage, fit_budget, footprint_factors, tidy_strokes, tone
from ergoframe.kernels import (CfecLaw, FeedbackTerms, InkTerms, cfec_run, deposit_path, grid_coefficients,
                               ink_run)

CHUNKS = 50  # progress granularity
# Multiply-adds per compiled call at most (≈ 0.02–0.05 s): between calls Python sees Ctrl-C and
# reports progress, so a large plan (K = 200, millions of steps) still stops within a second.
CHUNK_WORK = 2e7


def _ink_density(problem):
    """The ink grid for the problem's pen and the target's density on it, in [0, 1]."""
    grid = InkGrid(problem.basis.size, problem.ink.width)
    return grid, np.clip(grid.resample(problem.target), 0.0, 1.0)


class CFEC(Controller):
    """Closed-form ergodic control for ṗ = u (first order) and p̈ = u (second order)."""

    name = "cfec"
    saturates = True
    replans = True

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        pen_speed: float = Field(0.5, gt=0, description=(
            "second order: the speed the pen settles at, m/s; sets the velocity gain "
            "c = |B| / pen_speed in u ∝ −(c v + B)"))
        velocity_gain: float = Field(0.0, ge=0, description=(
            "second order: a fixed velocity gain c instead, 1/s (the published form; 0 = use "
            "pen_speed); the pen then settles near |B| / c, which depends on K"))
        # ink-true drawing (used when the problem has a pen: ergoframe draw; not reproduce)
        darkest: float = Field(LIFTS.darkest, gt=0, lt=1, description=(
            "ink: the tone the darkest part of the target is drawn at (1 − e^(−c) of the coverage c "
            "asked for); lighter parts in proportion to their density"))
        pen_down_owed: float = Field(LIFTS.pen_down_owed, ge=0, description=(
            "ink: the pen goes down where the coverage still owed under it is at least this many "
            "lines' worth (one line across a cell of the ink grid = one)"))
        pen_up_owed: float = Field(LIFTS.pen_up_owed, ge=0, description=(
            "ink: the pen goes up where less than this many lines' worth is owed (hysteresis: "
            "at most pen_down_owed)"))
        pen_up_weight: float = Field(0.2, gt=0, le=1, description=(
            "ink: the weight of pen-up travel in the time average; it keeps the pen moving on once "
            "what it hovers over is done (at 0 the pen stalls there and the drawing stays blank)"))
        min_stroke: float = Field(LIFTS.min_stroke, ge=0, description=(
            "ink: strokes shorter than this, m, are not drawn (nor shorter than the pen's lift length)"))
        min_gap: float = Field(LIFTS.min_gap, ge=0, description=(
            "ink: pen-up stretches shorter than this, m, are drawn through (nor shorter than the "
            "pen's lift length), unless they cross white target"))
        lift_gap: float = Field(LIFTS.lift_gap, ge=0, description=(
            "ink: pen-up stretches shorter than this many of the pen's lift lengths are drawn through "
            "(1: a lift must spare as much path as the machine draws in its time)"))
        through_tone: float = Field(LIFTS.through_tone, ge=0, lt=1, description=(
            "ink: a short pen-up stretch is drawn through only where the target is darker than this "
            "tone all along (0: anything but white paper); lighter target is lifted over"))
        flatten: float = Field(LIFTS.flatten, ge=0, le=0.5, description=(
            "ink: when the time cannot lay every tone, the broad ones fade first: the target less "
            "its blur at this share of the width, as much as the budget needs (0: all tones pale alike; "
            "fading keeps the features but moves the ink's distribution, and so ε, from the target's)"))
        ink_budget: float = Field(1.0, gt=0, description=(
            "ink: the coverage asked for at most, as a share of what the pen lays in the whole duration "
            "at full speed (the darkest tone is lowered to fit, after the broad ones fade with flatten)"))
        replan_period: float = Field(1.0, gt=0, description=(
            "ink: seconds of drawing between replans from the observed ink"))

    # the keys these fields had (old → new), accepted for one release
    renamed_params: ClassVar[dict[str, str]] = {"cruise_speed": "pen_speed", "damping": "velocity_gain"}

    @classmethod
    def unsupported_reason(cls, dynamics):
        if dynamics.integrator_order in (1, 2) and dynamics.u_max is not None:
            return None
        return ("CFEC is closed-form only for a pen that is a first- or second-order "
                "integrator of a bounded control")

    def plan(self, problem, dynamics, progress=None):
        if problem.ink is not None:
            return self._plan_ink(problem, dynamics, progress)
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

    # -- ink-true --------------------------------------------------------------------------
    def _ink_per_second(self, dynamics, pen, grid) -> float:
        """The coverage (summed over the ink grid) asked for per second of drawing: what the pen
        lays pen-down at full speed, times ink_budget."""
        speed = dynamics.u_max if dynamics.integrator_order == 1 else self.params.pen_speed
        return float(speed) * pen.width / grid.cell_area * self.params.ink_budget

    def time_needed(self, problem, dynamics):
        """The duration whose ink budget lays every tone at ``darkest`` (nothing lowered or faded)."""
        if problem.ink is None or problem.target is None:
            return None
        grid, density = _ink_density(problem)
        return float(coverage(self.params.darkest * density).sum()) / self._ink_per_second(dynamics, problem.ink, grid)

    def _plan_ink(self, problem, dynamics, progress=None):
        p, pen = self.params, problem.ink
        if p.pen_up_owed > p.pen_down_owed:
            raise PlanningError(f"cfec: pen_up_owed ({p.pen_up_owed:g}) must not exceed pen_down_owed "
                                f"({p.pen_down_owed:g})")
        if problem.target is None:
            raise PlanningError("cfec: drawing ink needs the target image (Problem.target)")
        basis = problem.basis
        order = dynamics.integrator_order
        Lx, Ly = basis.size
        N, dt = problem.steps, problem.dt
        K = basis.K
        grid, density = _ink_density(problem)
        # Ask for no more ink than the time can lay (pen-down at full speed throughout): the
        # darkest tone is lowered (after fading the broad tones, with flatten) until the coverage
        # asked for fits that budget, so the dark half does not eat all the time.
        budget = self._ink_per_second(dynamics, pen, grid) * problem.duration
        one_line = grid.per_m * np.sqrt(grid.cell_area)
        hi, lo = p.pen_down_owed * one_line, p.pen_up_owed * one_line
        # ... but the darkest part always asks for the pen (a short drawing draws it first)
        want = fit_budget(density, p.darkest, budget, floor=min(p.darkest, float(tone(2.0 * hi))), flatten=p.flatten)
        if not want.sum() > 0:
            raise PlanningError("cfec: the target asks for no ink")
        g = footprint_factors(basis, pen.width)
        Cx, Cy = basis.grid_tables(grid.shape[1], grid.shape[0])
        tmp = np.empty((K, grid.shape[0]))
        grid_coefficients(Cx, Cy, want, tmp, acc := np.zeros((K, K)))
        phik = acc / want.sum() / g  # φ_k of the coverage asked for, normalised
        inv_h = 1.0 / basis.h
        terms = FeedbackTerms(np.ascontiguousarray(phik), basis.lam * g * g * inv_h, inv_h, basis.wx, basis.wy)
        v_nom = float(dynamics.u_max) if order == 1 else p.pen_speed
        ink = InkTerms(want, grid.per_m, hi, lo, p.pen_up_weight)

        x0 = np.asarray(problem.x0, dtype=float)
        state = np.zeros(4)
        state[: len(x0)] = x0[:4]
        xs = np.empty((N + 1, 4))
        us = np.zeros((N + 1, 2))
        down = np.zeros(N + 1, bool)
        angle = np.random.default_rng(problem.seed).uniform(0, 2 * np.pi)
        kick = np.array([np.cos(angle), np.sin(angle)])
        law = CfecLaw(order, float(dynamics.u_max), p.velocity_gain, p.pen_speed, kick)
        acc, vis, tw = np.zeros((K, K)), np.zeros((K, K)), np.zeros(2)
        cov = grid.cov  # the belief: committed ink as observed, plus the pending run as planned
        owed0 = float(want[min(grid.shape[0] - 1, int((Ly - state[1]) / Ly * grid.shape[0])),
                           min(grid.shape[1] - 1, int(state[0] / Lx * grid.shape[1]))])
        down[0] = owed0 >= hi
        lift = pen.lift_length
        # A pen-up stretch shorter than lift_gap lift lengths is drawn through, so there are at
        # most (pen-up path) / (lift_gap · lift length) lifts: their time is at most 1/lift_gap
        # times the pen-up travel's at the machine's speed. Strokes only need min_stroke: what
        # they draw is still owed.
        stroke_min, gap_min = p.min_stroke, max(p.min_gap, p.lift_gap * lift)
        period = max(1, int(round(p.replan_period / dt)))
        scale = grid.cell_area / (v_nom * pen.width)  # coverage·area → pen-down seconds
        committed, replans, done_at = 0, 0, None
        plan = Plan(t=problem.times, x=xs[:, : dynamics.n], u=us, pen=xs[:, :2], pen_down=down)
        timings = []  # (seconds planning the period, seconds replanning after it)
        for i0 in range(0, N + 1, period):
            i1 = min(N + 1, i0 + period)
            t0 = time.perf_counter()
            bad = ink_run(law, terms, ink, Lx, Ly, dt, state, acc, vis, tw, cov, down, i0, i1, (xs, us))
            if bad >= 0:
                raise PlanningError(f"cfec: the feedback became non-finite at step {bad} "
                                    f"(t = {bad * dt:.3f} s); check the target and the parameters")
            if i1 <= N:
                xs[i1] = state
            t1 = time.perf_counter()
            last = N + 1 if i1 == N + 1 else i1
            commit = tidy_strokes(down, xs, committed, last, want, grid, stroke_min, gap_min, final=i1 == N + 1,
                                  through_tone=p.through_tone)
            if problem.observe is not None:
                dark = np.asarray(problem.observe(plan, commit), dtype=float)
                cov[:] = coverage(grid.resample(dark))  # what is on the paper, as coverage
                deposit_path(cov, xs, down, commit, min(i1 + 1, N + 1), Lx, Ly, grid.per_m)
                grid_coefficients(Cx, Cy, cov, tmp, acc)
                acc *= scale / g
                tw[0] = cov.sum() * scale
                replans += 1
            committed = commit
            timings.append((t1 - t0, time.perf_counter() - t1))
            if progress is not None:
                progress(i1 / (N + 1))
            if order == 1 and i1 <= N and float((want - cov).max()) < lo:
                done_at = i1  # nothing is owed anywhere: the pen rests, lifted
                xs[i1:] = state
                us[i1:] = 0.0
                down[i1:] = False
                break
        if problem.observe is not None and committed < N + 1:
            problem.observe(plan, N + 1)  # the observer carries out the rest (the camera's drawing)
        us[N] = us[N - 1] if N > 0 else us[N]
        tm = np.array(timings).reshape(-1, 2)
        info = {"order": order, "ink": True, "replans": replans, "replan_period_s": period * dt,
                "lift_length_m": lift, "shortest_lift_m": gap_min,
                "finished_at_s": None if done_at is None else done_at * dt,
                "median_period_plan_s": float(np.median(tm[:, 0])), "median_replan_s": float(np.median(tm[:, 1])),
                "max_replan_s": float(tm[:, 1].max())}
        return Plan(t=problem.times, x=xs[:, : dynamics.n], u=us, pen=xs[:, :2].copy(), info=info,
                    pen_down=down.copy())
