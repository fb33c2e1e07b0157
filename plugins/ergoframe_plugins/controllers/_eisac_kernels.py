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

from ergoframe.kernels import (BasisArrays, Border, Trig, add_F, barrier, chebyshev, chebyshev_plain,
                               epsilon, field_gradient, reflect_pen, sum_F, trig_rows)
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
    iv, vref, weight = c.iv, c.vref, c.wv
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
    trig_rows(P, c.basis.w1x, c.basis.w1y, ws.T)
    sum_F(ws.T, P.shape[0], c.basis.inv_h, ws.S)
    ws.S[:, :] *= w
    n = n_past + w * P.shape[0]
    eps = epsilon(S_past, ws.S, n, c.phik, c.basis.lam)
    nog = np.empty((1, 2))
    bsum = barrier(P, c.border, c.wb, nog, False)
    return c.Q * (eps + w * bsum / n)


@_kernel
def horizon_cost_grad(P, w, S_past, n_past, c, ws, G):
    """:func:`horizon_cost` and G[j] = ∂J/∂p_j."""
    H = P.shape[0]
    K = c.phik.shape[0]
    J = horizon_cost(P, w, S_past, n_past, c, ws)
    n = n_past + w * H
    b = c.basis
    M = ws.M
    for i in range(K):
        for k in range(K):
            M[i, k] = 2.0 * c.Q * w / n * b.lam[i, k] * ((S_past[i, k] + ws.S[i, k]) / n - c.phik[i, k]) * b.inv_h[i, k]
    T = ws.T
    for j in range(H):
        gx, gy = field_gradient(M, T.cx[j], T.sx[j], T.cy[j], T.sy[j], b.wx, b.wy, ws.col)
        G[j, 0] = gx
        G[j, 1] = gy
    barrier(P, c.border, c.Q * c.wb * w / n, G, True)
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
def adjoint_linear(G, GV, Fl, Ad, Bd, ip, iv, dt, V):
    """λ_H = l_x(X_H), λ_j = l_x(X_j) + Adᵀ D_j λ_{j+1}; V[j] = Bdᵀ D_j λ_{j+1} / dt (= hᵀρ),
    D_j = diag(Fl[j]) the reflection after step j."""
    H = G.shape[0]
    n = Ad.shape[0]
    m = Bd.shape[1]
    lam = np.zeros(n)
    nxt = np.zeros(n)
    for j in range(H - 1, -1, -1):  # λ of sample j + 1
        for a in range(n):
            s = 0.0
            for b in range(n):
                s += Ad[b, a] * nxt[b]
            lam[a] = s
        lam[ip[0]] += G[j, 0]
        lam[ip[1]] += G[j, 1]
        if iv[0] >= 0:
            lam[iv[0]] += GV[j, 0]
            lam[iv[1]] += GV[j, 1]
        for a in range(n):
            lam[a] *= Fl[j, a]
        for i in range(m):
            s = 0.0
            for a in range(n):
                s += Bd[a, i] * lam[a]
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
class LinearModel(NamedTuple):
    """A linear model with the interface's pen map, reflection and saturation, compiled.

    The prediction runs at the prediction step w·dt with (Adp, Bdp), execution at dt with
    (Ad, Bd). With ``feedback`` the nominal control where no action is scheduled is the
    descent law on the period's frozen memory field ``Mn``; the rest is scratch.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Adp: np.ndarray
    Bdp: np.ndarray
    dp: float  # the prediction step, s
    ip: np.ndarray  # pen indices in the state
    iv: np.ndarray  # pen-velocity indices (iv[0] < 0: none)
    Lx: float
    Ly: float
    u_max: float  # bound on |u| (≤ 0: none)
    feedback: bool
    speed: float  # descent: the speed it tracks (the soft speed limit)
    basis: BasisArrays
    phik: np.ndarray
    Mn: np.ndarray  # (K, K)
    pt: Trig  # trig rows of one point
    col: np.ndarray  # (K,)
    u: np.ndarray  # (2,)
    x1: np.ndarray  # (n,)
    sign: np.ndarray  # (n,)

    @classmethod
    def build(cls, Ad, Bd, Adp, Bdp, dp, ip, iv, size, u_max, feedback, speed, basis, phik):
        K, n = basis.lam.shape[0], Ad.shape[0]
        return cls(Ad, Bd, Adp, Bdp, dp, ip, iv, size[0], size[1], u_max, feedback, speed, basis, phik,
                   np.empty((K, K)), Trig.empty(K), np.empty(K), np.empty(2), np.empty(n), np.empty(n))


@_kernel
def memory_field(m, S_past, n_past):
    """Mn = Λ_k (c_k − φ_k) / h_k of the memory: the field the descent nominal follows."""
    K = m.Mn.shape[0]
    b = m.basis
    for i in range(K):
        for k in range(K):
            m.Mn[i, k] = b.lam[i, k] * (S_past[i, k] / n_past - m.phik[i, k]) * b.inv_h[i, k]


@_kernel
def descent(x, m, u):
    """The descent nominal: CFEC's law on the frozen memory field g = Σ Mn_k F_k·h_k.

    First order u = −u_max ∇g/|∇g|; with the pen velocity in the state, u ∝ −(v − v_d),
    v_d = −speed ∇g/|∇g| (track the descent direction at the speed limit). A feedback
    nominal makes the horizon predict what the pen would really do next: an open-loop zero
    nominal lets a double-integrator pen coast straight for the whole horizon, and the
    far end of that ray then dominates the sensitivity (see eisac.py).
    """
    K = m.Mn.shape[0]
    b, pt, ip, iv = m.basis, m.pt, m.ip, m.iv
    chebyshev(b.w1x * x[ip[0]], K, pt.cx, pt.sx)
    chebyshev(b.w1y * x[ip[1]], K, pt.cy, pt.sy)
    bx, by = field_gradient(m.Mn, pt.cx, pt.sx, pt.cy, pt.sy, b.wx, b.wy, m.col)
    nb = math.sqrt(bx * bx + by * by)
    if not nb > 1e-300:
        u[0] = 0.0
        u[1] = 0.0
        return
    if iv[0] >= 0:
        zx = x[iv[0]] + m.speed * bx / nb
        zy = x[iv[1]] + m.speed * by / nb
    else:
        zx = bx
        zy = by
    nz = math.sqrt(zx * zx + zy * zy)
    if not nz > 1e-300:
        u[0] = 0.0
        u[1] = 0.0
        return
    u[0] = -m.u_max * zx / nz
    u[1] = -m.u_max * zy / nz


@_kernel
def predict_linear(m, x0, U, mask, X, P, Fl, Ureal):
    """X[0] = x0, X[j+1] = Adp X[j] + Bdp u_j reflected; u_j = U[j], or the descent nominal
    where ``mask`` is 0 (feedback models); the controls used go to Ureal. P[j] = pen(X[j+1]),
    Fl[j] the reflection's Jacobian diagonal. Returns the first row of X that is not finite
    (−1: none)."""
    X[0, :] = x0
    for j in range(U.shape[0]):
        if m.feedback and not mask[j]:
            descent(X[j], m, m.u)
            Ureal[j, 0] = m.u[0]
            Ureal[j, 1] = m.u[1]
        else:
            Ureal[j, :] = U[j]
        affine(m.Adp, m.Bdp, X[j], Ureal[j], X[j + 1])
        reflect_pen(X[j + 1], m.ip, m.iv, m.Lx, m.Ly, Fl[j])
        P[j, 0] = X[j + 1, m.ip[0]]
        P[j, 1] = X[j + 1, m.ip[1]]
    for j in range(X.shape[0]):
        for a in range(X.shape[1]):
            if not math.isfinite(X[j, a]):
                return j
    return -1


@_kernel
def advance_linear(m, x, u):
    """One executed step dt in place, reflected; False if the state is no longer finite."""
    affine(m.Ad, m.Bd, x, u, m.x1)
    reflect_pen(m.x1, m.ip, m.iv, m.Lx, m.Ly, m.sign)
    x[:] = m.x1
    for a in range(x.shape[0]):
        if not math.isfinite(x[a]):
            return False
    return True


@_kernel
def remember_linear(m, S_past, x):
    """S_past += F_k(pen(x)): an executed sample joins the memory."""
    K = S_past.shape[0]
    b, pt = m.basis, m.pt
    chebyshev_plain(b.w1x * x[m.ip[0]], K, pt.cx, pt.sx)
    chebyshev_plain(b.w1y * x[m.ip[1]], K, pt.cy, pt.sy)
    add_F(S_past, pt.cx, pt.cy, b.inv_h)
