"""Compiled pieces of E-iSAC: the ergodic cost and gradient over a predicted pen path, the
optimal action curve, the adjoints, and the linear model the compiled loop runs on.

Conventions: a horizon has H predicted samples X[1..H] after the current state X[0] (which
is already in the memory). ``S`` is Σ F_k over samples, ``n`` their count, so c_k = S / n as
in ``Basis.c_k``. The cost of a horizon is

    J = Q (ε(c) + Σ_pred [b(p_j) + s(ṗ_j)] / n),   b = w_b (d / margin)²,  s = w_s (|ṗ|/v − 1)²₊

(d: depth into the border margin; s only above the speed limit v), and λ_j = ∂J/∂X_j is the
discrete adjoint, reflections at the border included, so ∂J/∂u_j = Bdᵀ D_j λ_{j+1} exactly
for linear models (checked against finite differences in tests/test_eisac.py).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ergoframe.kernels import (BasisArrays, Border, Trig, add_F, barrier, chebyshev, epsilon, field_gradient,
                               outside, recurrence, reflect_pen, sum_F, trig_rows)
from ergoframe.linalg import affine

_kernel = numba.njit(cache=True, fastmath=False)

# Status codes returned by the receding-horizon loop.
OK = 0
NONFINITE = 1  # the state
COST_NONFINITE = 2  # the predicted cost (a NaN in φ_k, a weight, ...)


class Cost(NamedTuple):
    """What the horizon cost J needs besides the predicted path."""

    basis: BasisArrays
    phik: np.ndarray
    Q: float  # weight on ε
    border: Border
    wb: float  # barrier weight, relative to ε
    iv: np.ndarray  # pen-velocity indices in the state (iv[0] < 0: none)
    vref: float  # soft speed limit, m/s
    wv: float  # its weight, relative to ε


class Work(NamedTuple):
    """Scratch of the cost kernels for a horizon of H samples, K coefficients."""

    T: Trig  # trig rows (H, K)
    S: np.ndarray  # Σ F_k of the prediction (K, K)
    M: np.ndarray  # ∂J/∂(F_k h_k) (K, K)
    col: np.ndarray  # (K,)

    @classmethod
    def empty(cls, H: int, K: int) -> "Work":
        return cls(Trig.empty(K, H), np.empty((K, K)), np.empty((K, K)), np.empty(K))


# -- the cost of a horizon ------------------------------------------------------------------
@_kernel
def speed_cost(X, c, GV, with_grad):
    """Σ_j w (|ṗ_j|/v_ref − 1)² over samples X[1..] faster than v_ref; ∇ into GV when asked.

    Nothing bounds the speed of a pen driven through acceleration, and the ergodic cost alone
    rewards rushing around; this soft limit keeps the ink where the image is.
    """
    _, _, _, _, _, iv, vref, weight = c
    total = 0.0
    if iv[0] < 0 or vref <= 0.0 or weight <= 0.0:
        if with_grad:
            GV[:, :] = 0.0
        return 0.0
    for j in range(X.shape[0] - 1):
        vx = X[j + 1, iv[0]]
        vy = X[j + 1, iv[1]]
        sp = math.sqrt(vx * vx + vy * vy)
        gx = 0.0
        gy = 0.0
        if sp > vref:
            e = sp / vref - 1.0
            total += weight * e * e
            if with_grad:
                g = 2.0 * weight * e / (vref * sp)
                gx = g * vx
                gy = g * vy
        if with_grad:
            GV[j, 0] = gx
            GV[j, 1] = gy
    return total


@_kernel
def horizon_cost(P, w, S_past, n_past, c, ws):
    """J of the predicted pen path P (H, 2) after the memory (S_past, n_past), speed term
    excluded; each predicted sample stands for ``w`` executed ones (the step is w·dt)."""
    basis, phik, Q, border, wb, _, _, _ = c
    lam, inv_h, _, _, w1x, w1y = basis
    T, S, _, _ = ws
    trig_rows(P, w1x, w1y, T)
    sum_F(T, P.shape[0], inv_h, S)
    S *= w
    n = n_past + w * P.shape[0]
    eps = epsilon(S_past, S, n, phik, lam)
    nog = np.empty((1, 2))
    bsum = barrier(P, border, wb, nog, False)
    return Q * (eps + w * bsum / n)


@_kernel
def horizon_cost_grad(P, w, S_past, n_past, c, ws, G):
    """:func:`horizon_cost` and G[j] = ∂J/∂p_j."""
    H = P.shape[0]
    J = horizon_cost(P, w, S_past, n_past, c, ws)
    basis, phik, Q, border, wb, _, _, _ = c
    lam, inv_h, wx, wy, _, _ = basis
    T, S, M, col = ws
    CX, SX, CY, SY = T
    K = phik.shape[0]
    n = n_past + w * H
    for a in range(K):
        for b in range(K):
            M[a, b] = 2.0 * Q * w / n * lam[a, b] * ((S_past[a, b] + S[a, b]) / n - phik[a, b]) * inv_h[a, b]
    for j in range(H):
        gx, gy = field_gradient(M, CX, SX, CY, SY, j, wx, wy, col)
        G[j, 0] = gx
        G[j, 1] = gy
    barrier(P, border, Q * wb * w / n, G, True)
    return J


# -- the action ---------------------------------------------------------------------------------
@_kernel
def action_curve(V, U, alpha_d, r, u_max, Ustar, dJ):
    """SAC's optimal action u* = (vvᵀ + rI)⁻¹ (vvᵀ u_nom + v α_d), v = hᵀρ (per unit time),
    saturated to |u| ≤ u_max (u_max ≤ 0: none), and dJ/dλ = vᵀ(u* − u_nom).

    R = r·max_j |v_j|²·I: relative, because |v| shrinks as the memory grows (∝ 1/n) and a
    fixed R would end up dominating. The inverse is then closed-form (Sherman–Morrison):
    u* = v (vᵀ u_nom + α_d) / (r' + |v|²).
    """
    H, m = V.shape
    vmax = 0.0
    for j in range(H):
        vv = 0.0
        for i in range(m):
            vv += V[j, i] * V[j, i]
        vmax = max(vmax, vv)
    r = r * vmax
    for j in range(H):
        vv = 0.0
        vu = 0.0
        for i in range(m):
            vv += V[j, i] * V[j, i]
            vu += V[j, i] * U[j, i]
        den = r + vv
        if den <= 0.0:  # no sensitivity here: keep the nominal
            Ustar[j, :] = U[j]
            dJ[j] = 0.0
            continue
        s = (vu + alpha_d) / den
        norm = 0.0
        for i in range(m):
            Ustar[j, i] = V[j, i] * s
            norm += Ustar[j, i] * Ustar[j, i]
        norm = math.sqrt(norm)
        if u_max > 0.0 and norm > u_max:
            for i in range(m):
                Ustar[j, i] *= u_max / norm
        d = 0.0
        for i in range(m):
            d += V[j, i] * (Ustar[j, i] - U[j, i])
        dJ[j] = d


@_kernel
def best_time(dJ, window):
    """Index of the most negative dJ/dλ among the first ``window`` samples (−1: none < 0)."""
    best = -1
    val = 0.0
    for j in range(min(window, dJ.shape[0])):
        if dJ[j] < val:
            val = dJ[j]
            best = j
    return best


# -- adjoints -----------------------------------------------------------------------------------
@_kernel
def adjoint_linear(G, GV, qn, Fl, st, dt, V):
    """λ_H = l_x(X_H), λ_j = l_x(X_j) + Aᵀ D_j λ_{j+1}; V[j] = Bᵀ D_j λ_{j+1} / dt (= hᵀρ),
    D_j = diag(Fl[j]) the reflection after step j; l_x from the pen gradient G and the speed
    gradient qn·GV; A, B, ip, iv from the Step ``st``."""
    A, B, ip, iv, _, _, _, _ = st
    H = G.shape[0]
    n = A.shape[0]
    m = B.shape[1]
    lam = np.zeros(n)
    nxt = np.zeros(n)
    for j in range(H - 1, -1, -1):  # λ of sample j + 1
        for a in range(n):
            s = 0.0
            for b in range(n):
                s += A[b, a] * nxt[b]
            lam[a] = s
        lam[ip[0]] += G[j, 0]
        lam[ip[1]] += G[j, 1]
        if iv[0] >= 0:
            lam[iv[0]] += GV[j, 0] * qn
            lam[iv[1]] += GV[j, 1] * qn
        for a in range(n):
            lam[a] *= Fl[j, a]
        for i in range(m):
            s = 0.0
            for a in range(n):
                s += B[a, i] * lam[a]
            V[j, i] = s / dt
        nxt[:] = lam


@_kernel
def adjoint_tv(LX, A_seq, B_seq, Fl, dt, V):
    """The adjoint for a time-varying linearisation (Euler: ∂X_{j+1}/∂X_j = D_j (I + dt A_j)).

    LX[j] = l_x(X_{j+1}); A_seq[j], B_seq[j] = ∂f/∂x, ∂f/∂u at (X_j, u_j); Fl[j] = diag D_j
    of the reflection after step j. V[j] = hᵀρ for u_j.
    """
    H, n = LX.shape
    m = B_seq.shape[2]
    lam = np.zeros(n)
    nxt = np.zeros(n)
    for j in range(H - 1, -1, -1):  # λ of sample j + 1
        for a in range(n):
            s = nxt[a]
            if j + 1 < H:
                for b in range(n):
                    s += dt * A_seq[j + 1, b, a] * nxt[b]
            lam[a] = (s + LX[j, a]) * Fl[j, a]
        for i in range(m):
            s = 0.0
            for a in range(n):
                s += B_seq[j, a, i] * lam[a]
            V[j, i] = s
        nxt[:] = lam


# -- the linear model -----------------------------------------------------------------------------
# Small tuples on purpose: every array a call receives costs a reference count in and out, so
# each kernel takes only the group it needs.
class Step(NamedTuple):
    """x⁺ = reflect(A x + B u): one step of a linear model with the interface's pen map."""

    A: np.ndarray
    B: np.ndarray
    ip: np.ndarray  # pen indices in the state
    iv: np.ndarray  # pen-velocity indices (iv[0] < 0: none)
    Lx: float
    Ly: float
    X2: np.ndarray  # scratch (2, n): a state and its successor
    sign: np.ndarray  # scratch (1, n)

    @classmethod
    def build(cls, A, B, ip, iv, size) -> "Step":
        n = A.shape[0]
        return cls(A, B, ip, iv, float(size[0]), float(size[1]), np.empty((2, n)), np.empty((1, n)))


class Descent(NamedTuple):
    """The descent nominal: CFEC's law on the frozen memory field of a period."""

    basis: BasisArrays
    phik: np.ndarray
    Mn: np.ndarray  # Λ_k (c_k − φ_k) / h_k of the memory, (K, K)
    pt: Trig  # scratch trig rows, (1, K)
    col: np.ndarray  # scratch (K,)
    speed: float  # the speed it tracks (the soft speed limit)
    u_max: float


class Memory(NamedTuple):
    """What adding an executed sample to Σ F_k needs."""

    inv_h: np.ndarray
    w1x: float
    w1y: float
    ip: np.ndarray
    pt: Trig  # scratch trig rows, (1, K)


class Forecast(NamedTuple):
    """What predicting a horizon and its sensitivity need."""

    step: Step  # one prediction step, w·dt
    dp: float  # the prediction step, s
    u_max: float  # bound on |u| (≤ 0: none)
    descent: Descent | None  # the nominal where no action is scheduled (None: the schedule's)


class LinearModel(NamedTuple):
    """A linear model whose pen map, reflection and saturation are the interface defaults,
    compiled: prediction at the prediction step w·dt, execution at dt. Its parts go to the
    loop's functions separately (``Carry`` style), so each call is handed few arrays."""

    forecast: Forecast
    exe: Step  # one executed step, dt
    memory: Memory

    @classmethod
    def build(cls, Ad, Bd, Adp, Bdp, dp, ip, iv, size, u_max, feedback, speed, basis, phik):
        K = basis.lam.shape[0]
        nominal = (Descent(basis, phik, np.empty((K, K)), Trig.empty(K), np.empty(K), speed, u_max)
                   if feedback else None)
        return cls(Forecast(Step.build(Adp, Bdp, ip, iv, size), dp, u_max, nominal), Step.build(Ad, Bd, ip, iv, size),
                   Memory(basis.inv_h, basis.w1x, basis.w1y, ip, Trig.empty(K)))


@_kernel
def memory_field(d, S_past, n_past):
    """Mn = Λ_k (c_k − φ_k) / h_k of the memory: the field the descent nominal follows."""
    basis, phik, Mn, _, _, _, _ = d
    lam, inv_h, _, _, _, _ = basis
    K = Mn.shape[0]
    for a in range(K):
        for b in range(K):
            Mn[a, b] = lam[a, b] * (S_past[a, b] / n_past - phik[a, b]) * inv_h[a, b]


@_kernel
def descent(d, ip, iv, X, j, U, k):
    """The descent nominal (Descent ``d``) at the state X[j] into U[k].

    First order u = −u_max ∇g/|∇g| with g = Σ Mn_k F_k·h_k; with the pen velocity in the
    state, u ∝ −(v − v_d), v_d = −speed ∇g/|∇g| (track the descent direction at the speed
    limit). A feedback nominal makes the horizon predict what the pen would really do next:
    an open-loop zero nominal lets a double-integrator pen coast straight for the whole
    horizon, and the far end of that ray then dominates the sensitivity (see eisac.py).
    """
    basis, _, Mn, pt, col, speed, u_max = d
    _, _, wx, wy, w1x, w1y = basis
    cx, sx, cy, sy = pt
    K = Mn.shape[0]
    chebyshev(w1x * X[j, ip[0]], w1y * X[j, ip[1]], K, cx, sx, cy, sy, 0)
    bx, by = field_gradient(Mn, cx, sx, cy, sy, 0, wx, wy, col)
    nb = math.sqrt(bx * bx + by * by)
    if not nb > 1e-300:
        U[k, 0] = 0.0
        U[k, 1] = 0.0
        return
    if iv[0] >= 0:
        zx = X[j, iv[0]] + speed * bx / nb
        zy = X[j, iv[1]] + speed * by / nb
    else:
        zx = bx
        zy = by
    nz = math.sqrt(zx * zx + zy * zy)
    if not nz > 1e-300:
        U[k, 0] = 0.0
        U[k, 1] = 0.0
        return
    U[k, 0] = -u_max * zx / nz
    U[k, 1] = -u_max * zy / nz


@_kernel
def predict_linear(st, x0, U, mask, d, X, P, Fl, Ureal):
    """X[0] = x0, X[j+1] = reflect(A X[j] + B u_j) with Step ``st``; u_j = U[j], or the
    descent nominal ``d`` (a Descent, or None) where ``mask`` is 0; the controls used go to
    Ureal. P[j] = pen(X[j+1]), Fl[j] the reflection's Jacobian diagonal. Returns the first
    row of X that is not finite (−1: none)."""
    A, B, ip, iv, Lx, Ly, _, _ = st
    for a in range(x0.shape[0]):
        X[0, a] = x0[a]
    Fl[:, :] = 1.0
    for j in range(U.shape[0]):
        if d is not None and not mask[j]:
            descent(d, ip, iv, X, j, Ureal, j)
        else:
            for b in range(U.shape[1]):
                Ureal[j, b] = U[j, b]
        affine(A, B, X, j, Ureal, j)
        if outside(X[j + 1, ip[0]], X[j + 1, ip[1]], Lx, Ly):
            reflect_pen(X, j + 1, ip, iv, Lx, Ly, Fl, j)
        P[j, 0] = X[j + 1, ip[0]]
        P[j, 1] = X[j + 1, ip[1]]
    for j in range(X.shape[0]):
        for a in range(X.shape[1]):
            if not math.isfinite(X[j, a]):
                return j
    return -1


@_kernel
def advance_linear(st, x, U, k):
    """One step (Step ``st``) of the control U[k] from x, in place; False if the state is no
    longer finite."""
    A, B, ip, iv, Lx, Ly, X2, sign = st
    for a in range(x.shape[0]):
        X2[0, a] = x[a]
    affine(A, B, X2, 0, U, k)
    if outside(X2[1, ip[0]], X2[1, ip[1]], Lx, Ly):
        reflect_pen(X2, 1, ip, iv, Lx, Ly, sign, 0)
    for a in range(x.shape[0]):
        x[a] = X2[1, a]
        if not math.isfinite(x[a]):
            return False
    return True


@_kernel
def remember_linear(mem, S_past, x):
    """S_past += F_k(pen(x)): an executed sample joins the memory (trig rows as
    :func:`~ergoframe.kernels.trig_rows` makes them)."""
    inv_h, w1x, w1y, ip, pt = mem
    CX, SX, CY, SY = pt
    K = S_past.shape[0]
    recurrence(w1x * x[ip[0]], w1y * x[ip[1]], K, CX, SX, CY, SY, 0)
    add_F(S_past, CX, CY, 0, inv_h)
