"""Numerical pieces of the PTO controller: the ergodic cost on a sampled path (samples and
the midpoints between them), the discrete LQ (Riccati) sweep, the projection rollout for
linear models and the greedy sweep of the initial trajectory. The basis trigonometry, ∇ε,
the Cholesky solve and the affine step come from the core (:mod:`ergoframe.kernels`,
:mod:`ergoframe.linalg`).

The numba kernels use explicit loops on purpose: numba's ``np.dot`` and ``np.linalg`` need
SciPy, which ergoframe does not depend on. The systems are small (n ≤ ~10, m ≤ ~4).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from ergoframe.kernels import add_outer, chebyshev, field_gradient, mirror
from ergoframe.linalg import affine, cho_solve, cholesky


# -- ergodic cost ---------------------------------------------------------------------------
@numba.njit(cache=True)
def _point(pen, j, n):
    """Point j of the samples followed by the midpoints between consecutive samples."""
    if j < n:
        return pen[j, 0], pen[j, 1]
    i = j - n
    return 0.5 * (pen[i, 0] + pen[i + 1, 0]), 0.5 * (pen[i, 1] + pen[i + 1, 1])


@numba.njit(cache=True)
def _ck(pen, M, w1x, w1y, ihx, ihy):
    """c_k as the mean of F_k over the first M points (see :func:`_point`)."""
    K = ihx.shape[0]
    n = pen.shape[0]
    acc = np.zeros((K, K))
    cx = np.empty((1, K)); sx = np.empty((1, K)); cy = np.empty((1, K)); sy = np.empty((1, K))
    for j in range(M):
        px, py = _point(pen, j, n)
        chebyshev(w1x * px, w1y * py, K, cx, sx, cy, sy, 0)
        add_outer(acc, cx, cy, 0)
    for a in range(K):
        for b in range(K):
            acc[a, b] *= ihx[a] * ihy[b] / M
    return acc


@numba.njit(cache=True)
def _grad(pen, M, Wh, w1x, w1y, wx, wy):
    """Σ_k W_k ∇F_k at each of the M points, folded onto the samples (a midpoint passes half
    of its gradient to each end). ``Wh`` = W_k / h_k."""
    K = wx.shape[0]
    n = pen.shape[0]
    g = np.zeros((n, 2))
    cx = np.empty((1, K)); sx = np.empty((1, K)); cy = np.empty((1, K)); sy = np.empty((1, K))
    col = np.empty(K)
    for j in range(M):
        px, py = _point(pen, j, n)
        chebyshev(w1x * px, w1y * py, K, cx, sx, cy, sy, 0)
        gx, gy = field_gradient(Wh, cx, sx, cy, sy, 0, wx, wy, col)
        if j < n:
            g[j, 0] += gx
            g[j, 1] += gy
        else:
            i = j - n
            g[i, 0] += 0.5 * gx; g[i, 1] += 0.5 * gy
            g[i + 1, 0] += 0.5 * gx; g[i + 1, 1] += 0.5 * gy
    return g


class ErgodicTerm:
    """ε = Σ Λ_k (c_k − φ_k)² with c_k the mean of F_k over the pen samples (as
    :meth:`ergoframe.basis.Basis.c_k` computes it) or, with ``midpoints``, over the samples and
    the midpoints between them; and its gradient with respect to every sample. O(N K²),
    compiled, single-threaded."""

    def __init__(self, basis, phik: np.ndarray, midpoints: bool = False):
        self.basis = basis
        self.phik = np.asarray(phik, dtype=float)
        self.midpoints = midpoints
        self.w1 = (float(basis.wx[1]) if basis.K > 1 else 0.0,
                   float(basis.wy[1]) if basis.K > 1 else 0.0)
        self.ihx = 1.0 / basis.hx
        self.ihy = 1.0 / basis.hy

    def _M(self, pen):
        return 2 * len(pen) - 1 if self.midpoints else len(pen)

    def value(self, pen: np.ndarray) -> tuple[float, np.ndarray]:
        pen = np.ascontiguousarray(pen, dtype=float)
        ck = _ck(pen, self._M(pen), self.w1[0], self.w1[1], self.ihx, self.ihy)
        return self.basis.metric(ck, self.phik), ck

    def value_grad(self, pen: np.ndarray) -> tuple[float, np.ndarray]:
        """ε and ∂ε/∂p_i, shape (N + 1, 2)."""
        pen = np.ascontiguousarray(pen, dtype=float)
        M = self._M(pen)
        b = self.basis
        ck = _ck(pen, M, self.w1[0], self.w1[1], self.ihx, self.ihy)
        diff = ck - self.phik
        Wh = (2.0 / M) * b.lam * diff * np.outer(self.ihx, self.ihy)
        g = _grad(pen, M, Wh, self.w1[0], self.w1[1], b.wx, b.wy)
        return b.metric(ck, self.phik), g


# -- LQ descent direction -----------------------------------------------------------------------
@numba.njit(cache=True)
def riccati(A, B, Q, R, a, b, Kg, kf):
    """Backward sweep of min Σ_{i<N} (a_iᵀz_i + b_iᵀv_i + ½z_iᵀQz_i + ½v_iᵀRv_i)
    + a_Nᵀz_N + ½z_NᵀQz_N subject to z_{i+1} = A_i z_i + B_i v_i.

    P_N = Q, r_N = a_N: the last sample is weighted like every other one. (The continuous
    form's P(T) = 0 differs by one sample; with P_N = 0 the last control alone would carry
    an unbounded step for the last sample's gradient.) Fills the feedback gains
    ``Kg`` (N, m, n) and feedforward ``kf`` (N, m) of v_i = −K_i z_i − k_i.

    ``A``/``B`` hold one matrix (time-invariant) or one per step. Returns −1, or the first
    step (counted backwards from N) where the sweep went non-finite or indefinite."""
    N = kf.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    tv = A.shape[0] > 1
    P = Q.copy()
    r = a[N].copy()
    PA = np.empty((n, n))
    PB = np.empty((n, m))
    S = np.empty((m, m))
    rhs = np.empty((m, n + 1))
    Lf = np.empty((m, m))
    Pn = np.empty((n, n))
    rn = np.empty(n)
    for i in range(N - 1, -1, -1):
        Ai = A[i] if tv else A[0]
        Bi = B[i] if tv else B[0]
        for p in range(n):
            for q in range(n):
                s = 0.0
                for k in range(n):
                    s += P[p, k] * Ai[k, q]
                PA[p, q] = s
            for q in range(m):
                s = 0.0
                for k in range(n):
                    s += P[p, k] * Bi[k, q]
                PB[p, q] = s
        for p in range(m):
            for q in range(m):
                s = R[p, q]
                for k in range(n):
                    s += Bi[k, p] * PB[k, q]
                S[p, q] = s
            for q in range(n):  # G = Bᵀ P A
                s = 0.0
                for k in range(n):
                    s += Bi[k, p] * PA[k, q]
                rhs[p, q] = s
            s = b[i, p]  # h = Bᵀ r + b
            for k in range(n):
                s += Bi[k, p] * r[k]
            rhs[p, n] = s
        G = rhs[:, :n].copy()
        if not cholesky(S, Lf):
            return i
        cho_solve(Lf, rhs)
        for p in range(m):
            for q in range(n):
                Kg[i, p, q] = rhs[p, q]
            kf[i, p] = rhs[p, n]
        # P ← Q + AᵀPA − GᵀK,  r ← a + Aᵀr − Gᵀk
        for p in range(n):
            for q in range(n):
                s = Q[p, q]
                for k in range(n):
                    s += Ai[k, p] * PA[k, q]
                for k in range(m):
                    s -= G[k, p] * rhs[k, q]
                Pn[p, q] = s
            s = a[i, p]
            for k in range(n):
                s += Ai[k, p] * r[k]
            for k in range(m):
                s -= G[k, p] * rhs[k, n]
            rn[p] = s
        ok = True
        for p in range(n):
            if not math.isfinite(rn[p]):
                ok = False
            r[p] = rn[p]
            for q in range(n):
                v = 0.5 * (Pn[p, q] + Pn[q, p])
                if not math.isfinite(v):
                    ok = False
                P[p, q] = v
        if not ok:
            return i
    return -1


@numba.njit(cache=True)
def descent(A, B, Kg, kf, a, b, z, v):
    """Forward pass z_0 = 0, v_i = −K_i z_i − k_i; returns the directional derivative
    Σ a_iᵀz_i + Σ b_iᵀv_i."""
    N = kf.shape[0]
    n = A.shape[1]
    m = B.shape[2]
    tv = A.shape[0] > 1
    for p in range(n):
        z[0, p] = 0.0
    dj = 0.0
    for i in range(N):
        Ai = A[i] if tv else A[0]
        Bi = B[i] if tv else B[0]
        for p in range(m):
            s = -kf[i, p]
            for q in range(n):
                s -= Kg[i, p, q] * z[i, q]
            v[i, p] = s
            dj += b[i, p] * s
        for p in range(n):
            dj += a[i, p] * z[i, p]
        affine(Ai, Bi, z, i, v, i)
    for p in range(n):
        dj += a[N, p] * z[N, p]
    return dj


@numba.njit(cache=True)
def project_linear(Ad, Bd, x0, alpha, mu, Kg, x, u):
    """The projection onto x_{i+1} = Ad x_i + Bd u_i with u_i = μ_i + K_i(α_i − x_i).
    Returns −1, or the first step whose state is non-finite."""
    N = mu.shape[0]
    n = Ad.shape[0]
    m = Bd.shape[1]
    for p in range(n):
        x[0, p] = x0[p]
        if not math.isfinite(x0[p]):
            return 0
    for i in range(N):
        for p in range(m):
            s = mu[i, p]
            for q in range(n):
                s += Kg[i, p, q] * (alpha[i, q] - x[i, q])
            u[i, p] = s
        affine(Ad, Bd, x, i, u, i)
        for p in range(n):
            if not math.isfinite(x[i + 1, p]):
                return i + 1
    return -1


# -- initial sweep --------------------------------------------------------------------------------
class SweepTerms(NamedTuple):
    """The target and the basis as the greedy sweep takes them."""

    phik: np.ndarray
    lam: np.ndarray
    wx: np.ndarray
    wy: np.ndarray
    hx: np.ndarray
    hy: np.ndarray


@numba.njit(cache=True)
def greedy_sweep(p0, N, dt, speed, lo, hi, c, kick, lead):
    """A first-order greedy ergodic sweep at constant speed (the CFEC feedback law
    ṗ = −speed · B/|B|, B = Σ Λ_k S_k ∇F_k), mirrored inside [lo, hi], after ``lead`` steps
    along the seeded direction ``kick``. Only a reference for PTO's initial trajectory,
    shape (N + 1, 2).

    Not the core's CFEC field on purpose: this evaluates the basis per coefficient and sums
    per coefficient, and PTO's published figures start from exactly this path. The sweep is
    chaotic, so the core field (same law, other rounding) changes PTO's final ε by 2–14 %
    on the reproduce grid."""
    K = c.phik.shape[0]
    out = np.empty((N + 1, 2))
    acc = np.zeros((K, K))
    cx = np.empty(K); sx = np.empty(K); cy = np.empty(K); sy = np.empty(K)
    px, py = p0[0], p0[1]
    for i in range(N + 1):
        out[i, 0] = px
        out[i, 1] = py
        if i == N:
            break
        for k in range(K):
            cx[k] = math.cos(c.wx[k] * px); sx[k] = math.sin(c.wx[k] * px)
            cy[k] = math.cos(c.wy[k] * py); sy[k] = math.sin(c.wy[k] * py)
        t = (i + 1) * dt
        bx = 0.0
        by = 0.0
        for a in range(K):
            for b in range(K):
                f = cx[a] * cy[b] / (c.hx[a] * c.hy[b])
                acc[a, b] += f * dt
                s = c.lam[a, b] * (acc[a, b] - t * c.phik[a, b]) / (c.hx[a] * c.hy[b])
                bx -= s * c.wx[a] * sx[a] * cy[b]
                by -= s * cx[a] * c.wy[b] * sy[b]
        nb = math.sqrt(bx * bx + by * by)
        if nb > 1e-300 and i >= lead:
            px -= speed * dt * bx / nb
            py -= speed * dt * by / nb
        else:
            px += speed * dt * kick[0]
            py += speed * dt * kick[1]
        px = mirror(px, lo[0], hi[0])[0]
        py = mirror(py, lo[1], hi[1])[0]
    return out
