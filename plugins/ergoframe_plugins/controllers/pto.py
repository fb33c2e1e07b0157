"""Projection-based trajectory optimisation of the ergodic metric (Miller & Murphey, ACC 2013;
Miller et al., T-RO 2016), in discrete time on the plan's own grid t_i = i·dt.

Gradient descent on the whole trajectory ξ = (x, u):

    J(ξ) = q ε(p_0..p_N) + Σ_i ½ R' |u_i|² dt + w_b · mean_i β(p_i)

with ε taken over the samples and the midpoints between them (so a coarse dt cannot hide
what the drawn polyline does between samples), β a quadratic barrier inside a margin along
the canvas border, and R' = R / (T ū²) with ū² the mean |u|² of the initial trajectory: R is
relative (the control term starts at ½R), so one value suits velocity- and
acceleration-controlled pens and any canvas size (q and R are the parameters metric_weight and
control_weight). Each iteration:

1. a_i = ∂J/∂x_i = J_penᵀ (q ∂ε/∂p_i + barrier), b_i = R' u_i dt.
2. The LQ descent direction ζ = (z, v): min Σ aᵀz + bᵀv + ½ zᵀQ_n z + ½ vᵀR_n v with
   z_{i+1} = A_i z_i + B_i v_i, z_0 = 0, by a Riccati sweep (P_N = Q_n, r_N = a_N).
3. Armijo line search on γ: the candidate (x + γz, u + γv) is projected back onto the
   dynamics with u_i = μ_i + K_i(α_i − x_i), K_i the Riccati feedback gain, and re-integrated.
   A candidate whose pen leaves the canvas is rejected, so the result never leaves it
   (nothing is clamped: the barrier steers, the rejection guarantees).
4. Stop when −DJ·ζ < tolerance · J or after ``iterations`` accepted steps.

The initial trajectory fits a reference pen path to the dynamics with the same machinery on
a tracking cost (for a linear model one exact LQ step). The default reference is a greedy
constant-speed ergodic sweep (the CFEC law, first stroke in a seeded direction), so PTO
starts from a drawing and refines it as a whole; ``init: lissajous`` starts from a Lissajous
figure over the canvas instead (frequency ratio and direction from the seed), which shows
the method's own behaviour from a non-ergodic start (more local minima).

Linear models (``Dynamics.linear_model()`` not None) use the exact zero-order-hold
discretisation and compiled kernels; any other model is linearised per step (∂f/∂x, ∂f/∂u)
and integrated with its own ``step`` in Python.
"""
from __future__ import annotations

import time
from typing import ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ergoframe.errors import PlanningError
from ergoframe.interfaces import Controller, Dynamics, Plan
from ergoframe.kernels import Border, barrier
from ergoframe.linalg import discretise

from . import _pto_kernels as kn

__all__ = ["PTO"]

TRACK_WEIGHT = 1.0  # pen tracking weight of the initial-trajectory problem, 1/(m² s)
TRACK_R = 1e-8  # its control weight: tight tracking, still well conditioned
GAMMA_MAX = 1e12


class _Model:
    """The dynamics on the time grid: projection (rollout) and per-step linearisation."""

    def __init__(self, dyn: Dynamics, dt: float, N: int, x0: np.ndarray):
        self.dyn, self.dt, self.N = dyn, dt, N
        self.x0 = np.asarray(x0, dtype=float).reshape(-1)
        self.n, self.m = dyn.n, dyn.m
        if self.x0.shape != (self.n,):
            raise PlanningError(f"pto: the start state has {self.x0.size} entries; dynamics "
                                f"'{dyn.name}' has {self.n} states")
        lin = dyn.linear_model()
        self.linear = lin is not None
        if self.linear:
            Ad, Bd = discretise(lin[0], lin[1], dt)  # exact zero-order hold
            self.Ad, self.Bd = Ad, Bd
            self.A, self.B = Ad[None].copy(), Bd[None].copy()
        # The default pen map is a fixed selection: its Jacobian is constant.
        self.const_jac = type(dyn).pen_jacobian is Dynamics.pen_jacobian
        self.J0 = np.asarray(dyn.pen_jacobian(self.x0), float)

    def _where(self, i: int, what: str) -> str:
        return f"step {i} (t = {i * self.dt:.3f} s) {what}"

    def project(self, alpha, mu, Kg, what: str):
        x = np.empty((self.N + 1, self.n))
        u = np.empty((self.N, self.m))
        if self.linear:
            bad = kn.project_linear(self.Ad, self.Bd, self.x0, alpha, mu, Kg, x, u)
            if bad >= 0:
                raise PlanningError(f"pto: the state became non-finite at {self._where(bad, what)}")
            return x, u
        dyn, dt = self.dyn, self.dt
        x[0] = self.x0
        if not np.isfinite(self.x0).all():
            raise PlanningError(f"pto: the state became non-finite at {self._where(0, what)}")
        for i in range(self.N):
            u[i] = mu[i] + Kg[i] @ (alpha[i] - x[i])
            x[i + 1] = dyn.step(x[i], u[i], dt)
            if not np.isfinite(x[i + 1]).all():
                raise PlanningError(f"pto: the state became non-finite at {self._where(i + 1, what)}")
        return x, u

    def linearise(self, x, u, what: str):
        if self.linear:
            return self.A, self.B
        A = np.empty((self.N, self.n, self.n))
        B = np.empty((self.N, self.n, self.m))
        for i in range(self.N):
            Ai = np.asarray(self.dyn.dfdx(x[i], u[i]), float)
            Bi = np.asarray(self.dyn.dfdu(x[i], u[i]), float)
            if not (np.isfinite(Ai).all() and np.isfinite(Bi).all()):
                raise PlanningError(f"pto: ∂f/∂x or ∂f/∂u is non-finite at {self._where(i, what)}")
            A[i], B[i] = discretise(Ai, Bi, self.dt, order=2)
        return A, B

    def pen(self, x):
        p = np.asarray(self.dyn.pen(x), float)
        if p.shape != (len(x), 2):
            p = np.array([self.dyn.pen(xi) for xi in x], float)
        return p

    def pull_back(self, x, g):
        """J_pen(x_i)ᵀ g_i for every sample: a pen-space gradient as a state gradient."""
        if self.const_jac:
            return g @ self.J0
        return np.einsum("ik,ikn->in", g, np.array([self.dyn.pen_jacobian(xi) for xi in x]))


class _ErgodicCost:
    """J = q ε + ½ R' Σ|u|² dt + w_b · mean β(p) (β: squared depth into the border margin)."""

    def __init__(self, problem, params, model: _Model, R_abs: float):
        self.erg = kn.ErgodicTerm(problem.basis, problem.phik, midpoints=True)
        self.q, self.R = params.metric_weight, R_abs
        self.wb = params.barrier_weight
        Lx, Ly = problem.size
        self.border = Border(Lx, Ly, params.barrier_margin * Lx, params.barrier_margin * Ly)
        self.model = model
        self.dt = problem.dt

    def _barrier(self, p, grad):
        """w_b · mean β(p) and its gradient (zero unless ``grad``)."""
        p = np.ascontiguousarray(p, dtype=float)
        g = np.zeros_like(p)
        return barrier(p, self.border, self.wb / len(p), g, grad), g

    def value(self, x, u):
        p = self.model.pen(x)
        eps, _ = self.erg.value(p)
        bar, _ = self._barrier(p, False)
        ctrl = 0.5 * self.R * self.dt * float(np.sum(u * u))
        return self.q * eps + ctrl + bar, {"metric": eps, "control": ctrl, "barrier": bar}

    def grad(self, x, u):
        p = self.model.pen(x)
        _, g = self.erg.value_grad(p)
        _, gb = self._barrier(p, True)
        a = self.model.pull_back(x, self.q * g + gb)
        return a, self.R * self.dt * u


class _TrackingCost:
    """½ w Σ|p_i − r_i|² dt + ½ R_t Σ|u_i|² dt: builds a feasible initial trajectory."""

    def __init__(self, ref, dt, model: _Model):
        self.ref, self.dt, self.model = ref, dt, model

    def value(self, x, u):
        e = self.model.pen(x) - self.ref
        J = 0.5 * self.dt * (TRACK_WEIGHT * float(np.sum(e * e)) + TRACK_R * float(np.sum(u * u)))
        return J, {}

    def grad(self, x, u):
        e = self.model.pen(x) - self.ref
        return self.model.pull_back(x, TRACK_WEIGHT * self.dt * e), TRACK_R * self.dt * u


class PTO(Controller):
    """Projection-based trajectory optimisation: smooth, continuous, unsaturated controls."""

    name = "pto"
    saturates = False
    renamed_params: ClassVar[dict[str, str]] = {"q": "metric_weight", "R": "control_weight", "init_speed": "pen_speed"}

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        iterations: int = Field(100, ge=0, le=100_000, description="at most this many descent steps")
        metric_weight: float = Field(1.0, gt=0, description="q: weight on the ergodic metric ε in J")
        control_weight: float = Field(1e-3, ge=0, description="R: control weight, relative: J's control term "
                                      "½∫uᵀR'u dt with R' = R / (T ū²), ū² the initial trajectory's mean |u|², "
                                      "so it starts at ½R")
        armijo_alpha: float = Field(0.1, gt=0, lt=1, description="Armijo sufficient-decrease fraction")
        armijo_beta: float = Field(0.5, gt=0, lt=1, description="Armijo backtracking factor for γ")
        max_backtracks: int = Field(40, ge=1, le=200, description="line-search trials per iteration before stopping")
        tolerance: float = Field(1e-6, ge=0, description="stop when −DJ·ζ < tolerance · J (directional derivative)")
        barrier_weight: float = Field(1.0, ge=0, description="weight w_b of the border barrier")
        barrier_margin: float = Field(0.03, gt=0, lt=0.5, description="barrier zone along each border, fraction of the canvas side")
        descent_q: float = Field(1.0, gt=0, description="pen-deviation weight Q_n of the descent metric, 1/(m² s)")
        descent_r: float = Field(1e-4, gt=0, description="control weight of the descent metric, relative: "
                                 "R_n = R' + descent_r (L/ū)² Q_n with L the canvas diagonal; larger = smoother, "
                                 "more global descent steps")
        init: Literal["sweep", "lissajous"] = Field(
            "sweep", description="initial pen path: 'sweep' (a greedy constant-speed ergodic sweep, the "
            "CFEC law, after a straight lead-in in a seeded direction) or 'lissajous' (a Lissajous "
            "figure over the canvas); either is then fitted to the dynamics")
        pen_speed: float = Field(0.2, gt=0, description="'sweep': pen speed of the initial path, m/s")
        init_frequency: float = Field(0.5, gt=0, description="'lissajous': x frequency, Hz")
        init_margin: float = Field(0.03, ge=0, lt=0.5, description="initial path stays this fraction of the canvas away from the border")
        init_iterations: int = Field(10, ge=1, le=1000, description="Gauss-Newton steps fitting the initial path to a nonlinear model (linear: one exact step)")

    # -- the initial trajectory -------------------------------------------------------------
    def _reference(self, problem, p0: np.ndarray) -> tuple[np.ndarray, dict]:
        pr = self.params
        rng = np.random.default_rng(problem.seed)
        if pr.init == "sweep":
            b = problem.basis
            L = np.asarray(problem.size, float)
            lo, hi = pr.init_margin * L, (1 - pr.init_margin) * L
            angle = rng.uniform(0, 2 * np.pi)
            # The seed picks the first stroke: a straight lead-in of 5 % of the canvas.
            lead = int(np.ceil(0.05 * min(L) / (pr.pen_speed * problem.dt)))
            terms = kn.SweepTerms(np.ascontiguousarray(problem.phik, float), b.lam, b.wx, b.wy, b.hx, b.hy)
            ref = kn.greedy_sweep(np.clip(p0, lo, hi), problem.steps, problem.dt, pr.pen_speed, lo, hi,
                                  terms, np.array([np.cos(angle), np.sin(angle)]), lead)
            return ref, {"initial": "sweep", "initial_speed": pr.pen_speed}
        # A Lissajous figure through the start point that starts at rest (time warp).
        ratio = float(rng.uniform(0.55, 0.85))
        flip = rng.random(2) < 0.5
        L = np.asarray(problem.size, float)
        c, amp = L / 2, L / 2 * (1 - 2 * pr.init_margin)
        s = np.clip((p0 - c) / np.maximum(amp, 1e-12), -1.0, 1.0)
        phase = np.where(flip, np.pi - np.arcsin(s), np.arcsin(s))
        f = pr.init_frequency * np.array([1.0, ratio])
        tau = 0.25 / pr.init_frequency
        t = problem.times
        w = t - tau * (1.0 - np.exp(-t / tau))  # ẇ(0) = 0: the sweep starts at rest
        ref = c + amp * np.sin(2 * np.pi * np.outer(w, f) + phase)
        return ref, {"initial": "lissajous", "initial_frequency_hz": [float(f[0]), float(f[1])]}

    # -- the descent loop -------------------------------------------------------------------
    def _descend(self, model, cost, x, u, Q, R, size, iterations, tol, what, log=None, progress=None):
        pr = self.params
        N, n, m = model.N, model.n, model.m
        Kg = np.zeros((N, m, n))
        kf = np.zeros((N, m))
        z = np.empty((N + 1, n))
        v = np.empty((N, m))
        J, parts = cost.value(x, u)
        if log is not None:
            log["cost"].append(J)
            log["metric"].append(parts["metric"])
        gamma, stop, done = 1.0, "iterations", 0
        for it in range(iterations):
            step = f"in {what} iteration {it + 1}"
            a, b = cost.grad(x, u)
            if not (np.isfinite(a).all() and np.isfinite(b).all()):
                i = int(np.argmax(~np.isfinite(a).all(axis=1)))
                raise PlanningError(f"pto: the cost gradient is non-finite at {model._where(i, step)}")
            A, B = model.linearise(x, u, step)
            bad = kn.riccati(A, B, Q, R, a, b, Kg, kf)
            if bad >= 0:
                raise PlanningError(f"pto: the Riccati sweep became non-finite at {model._where(bad, step)}")
            dj = kn.descent(A, B, Kg, kf, a, b, z, v)
            if not np.isfinite(dj):
                raise PlanningError(f"pto: the descent direction is non-finite {step}")
            if -dj <= tol * max(abs(J), 1e-300):
                stop = "converged"
                break
            g = min(gamma / pr.armijo_beta, GAMMA_MAX) if it else 1.0
            best = None
            for _ in range(pr.max_backtracks):
                xc, uc = model.project(x + g * z, u + g * v, Kg, f"projecting the candidate {step}")
                p = model.pen(xc)
                if (p >= 0).all() and (p <= size).all():
                    Jc, pc = cost.value(xc, uc)
                    if Jc <= J + pr.armijo_alpha * g * dj:
                        best = (g, xc, uc, Jc, pc)
                        break
                g *= pr.armijo_beta
            if best is None:
                stop = "line search found no decrease"
                break
            gamma, x, u, J, parts = best
            done += 1
            if log is not None:
                log["cost"].append(J)
                log["metric"].append(parts["metric"])
                log["step"].append(gamma)
                log["directional_derivative"].append(dj)
            if progress is not None:
                progress(done / max(iterations, 1))
        return x, u, done, stop

    # -- plan -------------------------------------------------------------------------------
    def plan(self, problem, dynamics, progress=None):
        pr = self.params
        t0 = time.perf_counter()
        N, dt = problem.steps, problem.dt
        if N < 1:
            raise PlanningError(f"pto: the duration ({problem.duration:g} s) must span at least one step of {dt:g} s")
        model = _Model(dynamics, dt, N, problem.x0)
        n, m = model.n, model.m
        JtJ = model.J0.T @ model.J0
        L = np.asarray(problem.size, float)

        # Initial trajectory: the sweep, projected onto the dynamics.
        p0 = model.pen(model.x0[None])[0]
        if not np.isfinite(p0).all():
            raise PlanningError("pto: the state became non-finite at step 0 (t = 0.000 s) (the start state)")
        ref, info = self._reference(problem, p0)
        x, u = model.project(np.zeros((N, n)), np.zeros((N, m)), np.zeros((N, m, n)),
                             "integrating the rest trajectory")
        rest = (x, u)
        track = _TrackingCost(ref, dt, model)
        x, u, _, _ = self._descend(model, track, x, u, TRACK_WEIGHT * dt * JtJ, TRACK_R * dt * np.eye(m), L,
                                   1 if model.linear else pr.init_iterations, 1e-9, "fitting the initial path")
        p = model.pen(x)
        if not ((p >= 0).all() and (p <= L).all()):
            # The fitted sweep overshoots the border (an unusual model): start at rest instead.
            x, u = rest
            info["initial"] = "rest"
            p = model.pen(x)
            if not ((p >= 0).all() and (p <= L).all()):
                raise PlanningError("pto: the pen leaves the canvas even with zero control; "
                                    "start it inside, at rest")

        # Scales of the relative weights: the initial trajectory's rms control, the canvas size.
        u_rms2 = float(np.mean(np.sum(u * u, axis=1)))
        if not np.isfinite(u_rms2) or u_rms2 <= 1e-24:
            u_rms2 = 1.0  # a pen at rest gives no scale: take the weights as absolute
        R_abs = pr.control_weight / (problem.duration * u_rms2)
        diag2 = float(np.sum(L * L))
        cost = _ErgodicCost(problem, pr, model, R_abs)
        log = {"cost": [], "metric": [], "step": [], "directional_derivative": []}
        t1 = time.perf_counter()
        Qn = pr.descent_q * dt * JtJ
        Rn = (R_abs + pr.descent_r * pr.descent_q * diag2 / u_rms2) * dt * np.eye(m)
        x, u, done, stop = self._descend(model, cost, x, u, Qn, Rn, L, pr.iterations, pr.tolerance,
                                         "descent", log, progress)
        t2 = time.perf_counter()
        if progress is not None:
            progress(1.0)

        pen = model.pen(x)
        if not ((pen >= 0).all() and (pen <= L).all()):  # guaranteed by the line search
            raise PlanningError("pto: internal error: the optimised pen path leaves the canvas")
        u_full = np.vstack([u, u[-1:]])
        info.update({
            "iterations": done,
            "stop": stop,
            "cost": [float(c) for c in log["cost"]],
            "metric": [float(c) for c in log["metric"]],
            "step": [float(c) for c in log["step"]],
            "directional_derivative": [float(c) for c in log["directional_derivative"]],
            "metric_initial": float(log["metric"][0]),
            "model": "linear (exact zero-order hold)" if model.linear else "nonlinear (per-step linearisation)",
            "seconds_initial": t1 - t0,
            "control_weight_absolute": R_abs,
            "seconds_per_iteration": (t2 - t1) / max(done, 1),
        })
        return Plan(t=problem.times, x=x, u=u_full, pen=pen, info=info)
