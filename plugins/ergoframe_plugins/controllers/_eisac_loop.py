"""E-iSAC's receding-horizon loop, written once for every dynamics model.

:func:`run_periods` is one function with two ways to run: compiled (numba) on a
:class:`~._eisac_kernels.LinearModel`, or as plain Python (``run_periods.py_func``) on a
:class:`PythonModel` that calls the dynamics plugin. What differs between models goes
through a few small functions (predict, sensitivity, curve, refresh, nominal, advance,
remember) that call the model's method in Python and have a compiled overload for the linear
model; the loop, the action search and the execution are shared. The numerical work of a
period (the cost, its gradient, the action curve) is compiled in both cases.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numba import types
from numba.extending import overload

from ergoframe.interfaces import Dynamics

from . import _eisac_kernels as kern
from ._eisac_kernels import COST_NONFINITE, NONFINITE, OK


class Search(NamedTuple):
    """The schedule and the action search; counts in prediction steps unless said."""

    N: int  # executed steps of the plan
    w: int  # executed steps per prediction step
    S: int  # sampling period
    H: int  # horizon
    window: int  # τ is searched among the first `window` samples
    actions: int  # actions searched per period
    L0: int  # initial action duration
    omega: float  # backtracking factor of the duration
    max_backtracks: int
    zero_nominal: bool  # the nominal is `fill` throughout, not what is left of the schedule
    feedback: bool  # the descent nominal where no action is scheduled
    r: float  # relative control weight of the action curve
    gamma: float  # α_d = γ J
    u_max: float  # bound on |u| for the saturation count (≤ 0: none)
    fill: np.ndarray  # the nominal control where no action is scheduled


class Carry(NamedTuple):
    """What a call carries over to the next (in place) and the plan being written."""

    state: np.ndarray  # current x
    S_past: np.ndarray  # Σ F_k of the executed samples 0..i
    sched: np.ndarray  # the control schedule over the horizon (H, m)
    mask: np.ndarray  # 1 where the schedule holds an action (H,)
    stats: np.ndarray  # [actions tried, actions applied, saturated samples, samples]
    xs: np.ndarray  # executed states (N + 1, n)
    us: np.ndarray  # executed controls (N + 1, m)


# -- what differs between models ----------------------------------------------------------
# A model comes in three parts (forecast, execution, memory): for the compiled model each is a
# small group of arrays, because a call takes a reference to every array it is handed; a
# PythonModel is all three itself.
def parts(model):
    """(forecast, execution, memory) of a model."""
    return model, model, model


def predict(f, i, x0, U, mask, X, P, Fl, Ureal):
    """Predict the horizon from x0 under U (see ``predict_linear``); the first row of X that
    is not finite, or −1. ``i`` is the current step (for a model that reports it itself)."""
    return f.predict(i, x0, U, mask, X, P, Fl, Ureal)


def sensitivity(f, X, U, G, GV, qn, Fl, V):
    """V[j] = hᵀρ: ∂J/∂u_j per unit time, from the pen gradient G and the speed gradient qn·GV."""
    f.sensitivity(X, U, G, GV, qn, Fl, V)


def curve(f, V, U, alpha, r, Ustar, dJ):
    """The optimal action curve u* and dJ/dλ within the model's limits."""
    f.curve(V, U, alpha, r, Ustar, dJ)


def refresh(f, S_past, n_past):
    """Start of a period: whatever the model's nominal needs from the memory."""


def nominal(f, X, j, U, k):
    """The feedback nominal at the state X[j] into U[k] (models with Search.feedback only: the
    compiled linear models, through the overload below; plan() refuses 'descent' for the rest)."""
    raise TypeError(f"{type(f).__name__} has no feedback nominal")


def advance(e, x, U, k):
    """One executed step of the control U[k] from x, in place; False if the state is no longer
    finite."""
    return e.advance(x, U, k)


def remember(mem, S_past, x):
    """An executed sample joins the memory: S_past += F_k(pen(x))."""
    mem.remember(S_past, x)


def _of(t, cls) -> bool:
    return isinstance(t, types.NamedTuple) and t.instance_class is cls


@overload(parts, inline="always")
def _parts(model):
    if _of(model, kern.LinearModel):
        return lambda model: (model.forecast, model.exe, model.memory)


@overload(predict, inline="always")
def _predict(f, i, x0, U, mask, X, P, Fl, Ureal):
    if _of(f, kern.Forecast):
        return lambda f, i, x0, U, mask, X, P, Fl, Ureal: kern.predict_linear(f.step, x0, U, mask, f.descent, X, P,
                                                                               Fl, Ureal)


@overload(sensitivity, inline="always")
def _sensitivity(f, X, U, G, GV, qn, Fl, V):
    if _of(f, kern.Forecast):
        return lambda f, X, U, G, GV, qn, Fl, V: kern.adjoint_linear(G, GV, qn, Fl, f.step, f.dp, V)


@overload(curve, inline="always")
def _curve(f, V, U, alpha, r, Ustar, dJ):
    if _of(f, kern.Forecast):
        return lambda f, V, U, alpha, r, Ustar, dJ: kern.action_curve(V, U, alpha, r, f.u_max, Ustar, dJ)


@overload(refresh, inline="always")
def _refresh(f, S_past, n_past):
    if _of(f, kern.Forecast):
        if isinstance(f.types[3], types.NoneType):
            return lambda f, S_past, n_past: None
        # the memory field of this period, frozen over its horizon
        return lambda f, S_past, n_past: kern.memory_field(f.descent, S_past, n_past)


@overload(nominal, inline="always")
def _nominal(f, X, j, U, k):
    if _of(f, kern.Forecast):
        if isinstance(f.types[3], types.NoneType):  # typed, never called (no Search.feedback)
            return lambda f, X, j, U, k: None
        return lambda f, X, j, U, k: kern.descent(f.descent, f.step.ip, f.step.iv, X, j, U, k)


@overload(advance, inline="always")
def _advance(e, x, U, k):
    if _of(e, kern.Step):
        return lambda e, x, U, k: kern.advance_linear(e, x, U, k)


@overload(remember, inline="always")
def _remember(mem, S_past, x):
    if _of(mem, kern.Memory):
        return lambda mem, S_past, x: kern.remember_linear(mem, S_past, x)


# -- the loop -------------------------------------------------------------------------------
@numba.njit(cache=True, fastmath=False)
def _fill_rows(sched, j0, fill):
    """sched[j] = fill for j ≥ j0."""
    for j in range(j0, sched.shape[0]):
        for b in range(sched.shape[1]):
            sched[j, b] = fill[b]


@numba.njit(cache=True, fastmath=False)
def run_periods(model, cost, search, carry, i0, i1):
    """Sampling periods starting at steps i0, i0 + w·S, … < i1 (executed steps).

    Each period: up to ``actions`` times, predict the horizon under the schedule, take J and
    its sensitivity, find the best application time τ of the optimal action and its duration
    by backtracking until the predicted cost drops, and insert it; then execute one sampling
    period (w·S steps, each prediction-step control held for w of them) and shift the
    schedule. Returns (status, step): a status other than OK names the bad step.
    """
    state, S_past, sched, mask, stats, xs, us = carry
    N, w, steps, H, window, actions, L0, omega, max_backtracks, zero_nominal, feedback, r, gamma, u_max, fill = search
    _, phik, Q, _, _, _, _, _ = cost  # a Cost, or the same layout as plain tuples
    fc, ex, mem = parts(model)
    n = state.shape[0]
    m = sched.shape[1]
    K = phik.shape[0]
    X = np.empty((H + 1, n))
    P = np.empty((H, 2))
    Xc = np.empty((H + 1, n))
    Pc = np.empty((H, 2))
    # a Work as plain tuples (see as_plain): run as Python, this loop hands it to every cost call
    ws = ((np.empty((H, K)), np.empty((H, K)), np.empty((H, K)), np.empty((H, K))),
          np.empty((K, K)), np.empty((K, K)), np.empty(K))
    G = np.empty((H, 2))
    GV = np.empty((H, 2))
    V = np.empty((H, m))
    Ustar = np.empty((H, m))
    dJ = np.empty(H)
    Uc = np.empty((H, m))
    Ureal = np.empty((H, m))
    maskc = np.empty(H, dtype=mask.dtype)
    Fl = np.empty((H, n))
    Flc = np.empty((H, n))
    ue = np.zeros((1, m))
    xe = np.empty((1, n))
    i = i0
    while i < i1:
        n_past = i + 1
        if zero_nominal:
            _fill_rows(sched, 0, fill)
            mask[:] = 0
        refresh(fc, S_past, n_past)
        for _ in range(actions):
            bad = predict(fc, i, state, sched, mask, X, P, Fl, Ureal)
            if bad >= 0:
                return NONFINITE, min(i + w * bad, N)
            J0 = kern.horizon_cost_grad(P, w, S_past, n_past, cost, ws, G)
            qn = Q * w / (n_past + w * H)
            J0 += qn * kern.speed_cost(X, cost, GV, True)
            if not math.isfinite(J0):
                return COST_NONFINITE, i
            sensitivity(fc, X, Ureal, G, GV, qn, Fl, V)
            curve(fc, V, Ureal, gamma * J0, r, Ustar, dJ)
            tau = kern.best_time(dJ, window)
            stats[0] += 1
            if tau < 0:
                break
            L = L0
            accepted = False
            for _k in range(max_backtracks + 1):
                j0 = max(0, tau - L // 2)
                j1 = min(H, j0 + L)
                Uc[:, :] = sched
                maskc[:] = mask
                Uc[j0:j1, :] = Ustar[tau]
                maskc[j0:j1] = 1
                predict(fc, i, state, Uc, maskc, Xc, Pc, Flc, Ureal)
                Jc = kern.horizon_cost(Pc, w, S_past, n_past, cost, ws)
                Jc += qn * kern.speed_cost(Xc, cost, GV, False)
                if Jc < J0:
                    accepted = True
                    break
                L = int(L * omega)
                if L < 1:
                    break
            if not accepted:
                break
            sched[:, :] = Uc
            mask[:] = maskc
            stats[1] += 1
        # Execute one sampling period of the schedule.
        for jj in range(steps * w):
            j = jj // w
            if i >= N:
                break
            if feedback and not mask[j]:
                if jj % w == 0:  # held for a prediction step, as predicted
                    for a in range(n):
                        xe[0, a] = state[a]
                    nominal(fc, xe, 0, ue, 0)
                sched[j, 0] = ue[0, 0]
                sched[j, 1] = ue[0, 1]
            us[i, :] = sched[j]
            nu = 0.0
            for b in range(m):
                nu += sched[j, b] * sched[j, b]
            if u_max > 0.0 and math.sqrt(nu) >= u_max * (1.0 - 1e-9):
                stats[2] += 1
            stats[3] += 1
            if not advance(ex, state, sched, j):
                return NONFINITE, i + 1
            i += 1
            xs[i, :] = state
            remember(mem, S_past, state)
        # Shift the schedule: what is left becomes the next nominal, `fill` after it.
        sched[: H - steps, :] = sched[steps:, :].copy()
        _fill_rows(sched, H - steps, fill)
        mask[: H - steps] = mask[steps:].copy()
        mask[H - steps:] = 0
    return OK, i


# -- any dynamics model, from Python --------------------------------------------------------
class PythonModel:
    """A dynamics plugin as :func:`run_periods` (run as Python) takes it: ``step``,
    ``reflect``, ``pen`` and its Jacobians are called per sample; the adjoint is that of the
    time-varying Euler linearisation (∂f/∂x, ∂f/∂u along the prediction)."""

    def __init__(self, dyn: Dynamics, basis, size, dt: float, w: int, H: int, u_lim: float,
                 input_scale: np.ndarray, jacobian_diagonal, nonfinite):
        self.dyn, self.basis, self.size = dyn, basis, size
        self.dt, self.dp, self.w = dt, w * dt, w
        self.nonfinite = nonfinite  # raises the plan's error for a step
        self.jacobian_diagonal = jacobian_diagonal  # of dyn.reflect at a state outside
        n, m = dyn.n, dyn.m
        self.A_seq, self.B_seq, self.LX = np.empty((H, n, n)), np.empty((H, n, m)), np.empty((H, n))
        self.default_jac = type(dyn).pen_jacobian is Dynamics.pen_jacobian
        # Limits other than the ball |u| ≤ u_max: u* unsaturated, then the model's saturate.
        self.own_limits = type(dyn).saturate is not Dynamics.saturate
        self.curve_lim = -1.0 if self.own_limits else u_lim
        self.D = input_scale
        self.Dsafe = np.where(input_scale > 0, input_scale, 1.0)
        self.ip = list(dyn.pen_index)
        self.iv = np.array(dyn.pen_velocity_index if dyn.pen_velocity_index is not None
                           else (-1, -1), dtype=np.int64)

    def predict(self, i, x, U, mask, X, P, Fl, Ureal):
        dyn, size = self.dyn, self.size
        X[0] = x
        Fl[:] = 1.0
        for j in range(len(U)):
            raw = dyn.step(X[j], U[j], self.dp)
            X[j + 1] = dyn.reflect(raw, size)
            if not np.isfinite(X[j + 1]).all():
                self.nonfinite(i + self.w * (j + 1))
            if any(not 0.0 <= raw[self.ip[axis]] <= size[axis] for axis in (0, 1)):
                Fl[j] = self.jacobian_diagonal(dyn, raw, size)  # the adjoint must see it
        P[:] = dyn.pen(X[1:])
        Ureal[:] = U
        return -1

    def sensitivity(self, X, U, G, GV, qn, Fl, V):
        dyn, LX, iv = self.dyn, self.LX, self.iv
        for j in range(len(U)):
            self.A_seq[j] = dyn.dfdx(X[j], U[j])
            self.B_seq[j] = dyn.dfdu(X[j], U[j])
            if self.default_jac:
                LX[j] = 0.0
                LX[j, self.ip] = G[j]
            else:
                LX[j] = dyn.pen_jacobian(X[j + 1]).T @ G[j]
            if iv[0] >= 0:
                LX[j, iv] += qn * GV[j]
        kern.adjoint_tv(LX, self.A_seq, self.B_seq, Fl, self.dp, V)

    def curve(self, V, U, alpha, r, Ustar, dJ):
        # SAC's u* lies along hᵀρ: in inputs scaled to their limits (identity for a ball)
        D, lim = self.D, self.curve_lim
        kern.action_curve(V * D, np.where(D > 0, U / self.Dsafe, 0.0), alpha, r,
                          lim / D.max() if lim > 0 else lim, Ustar, dJ)
        Ustar *= D
        if self.own_limits:
            for j in range(len(U)):
                Ustar[j] = self.dyn.saturate(Ustar[j])
            dJ[:] = np.einsum("ji,ji->j", V, Ustar - U)

    def advance(self, x, U, k):
        x[:] = self.dyn.reflect(self.dyn.step(x, U[k], self.dt), self.size)
        return bool(np.isfinite(x).all())

    def remember(self, S_past, x):
        S_past += self.basis.F(self.dyn.pen(x)[None])[0]
