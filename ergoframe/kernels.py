"""Compiled kernels of the ergodic metric, shared by every controller plugin.

Conventions as in :mod:`ergoframe.basis`: F_k(p) = cos(kx wx p_x) cos(ky wy p_y) / h_k on the
canvas [0, Lx] × [0, Ly], coefficients indexed [kx, ky]. A point's *trig rows* are cos(k w1 p)
and sin(k w1 p) for every k < K along each axis, from one cos/sin per axis by the Chebyshev
recurrence; everything below works on them, never on per-coefficient trigonometry.

Rounding. The controllers' figures (``ergoframe reproduce``) are reproduced bit for bit, and a
chaotic pen path amplifies any change in the order of floating-point operations, so each kernel
keeps the arithmetic its callers had and states its fastmath flags: a numba function without
them inherits the flags of whichever caller compiles it first, which made the rounding depend
on which controller ran first after a cache was cleared. The recurrence (:func:`recurrence`,
written once) therefore comes in two flavours that differ in the last bit: :func:`chebyshev`,
contracted (one fused multiply-add per step; what CFEC and PTO were tuned with), and plain in
:func:`trig_rows` (what E-iSAC was).

Speed. An array handed to a numba call costs a reference count in and out, which in the inner
loops costs more than the arithmetic: kernels take rows of 2-D tables by index rather than row
views, take small argument groups, and the leaf helpers of inner loops are inlined.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

__all__ = ["FAST", "as_plain", "BasisArrays", "FeedbackTerms", "Trig", "Border", "CfecLaw", "recurrence", "chebyshev",
           "trig_rows", "add_outer", "add_F", "sum_F", "epsilon", "field_gradient", "cfec_run", "InkTerms",
           "ink_run", "deposit", "splat_owed", "grid_coefficients", "barrier",
           "mirror", "outside", "reflect_pen"]

FAST = {"reassoc", "contract", "arcp", "nsz"}  # reassociation vectorises sums; NaN/inf kept
_kernel = numba.njit(cache=True, fastmath=False)
_fast_kernel = numba.njit(cache=True, fastmath=FAST)
# Leaf helpers of inner loops, inlined into their callers (numba IR, one level deep: an inlined
# function never calls another inlined one, which numba's SSA pass mishandles). Inlined code
# takes the caller's fastmath flags, so only callers without flags use them, except
# `recurrence`, which is inlined into one kernel per flavour on purpose.
_leaf = numba.njit(fastmath=False, inline="always")
MAX_MIRRORS = 16  # beyond this many widths outside, reflection folds in one step


# -- argument groups ----------------------------------------------------------------------
def as_plain(t):
    """A named tuple, nested ones included, as plain tuples of the same layout: numba dispatches
    a call from Python about twice as fast with those (a Python loop around compiled kernels)."""
    return tuple(as_plain(v) if isinstance(v, tuple) else v for v in t)


class BasisArrays(NamedTuple):
    """A :class:`~ergoframe.basis.Basis` as the kernels take it."""

    lam: np.ndarray  # Λ_k, (K, K)
    inv_h: np.ndarray  # 1 / h_k, (K, K)
    wx: np.ndarray  # angular frequency per axis, k π / L, (K,)
    wy: np.ndarray
    w1x: float  # wx[1] (0 for K = 1): the recurrence's angle per metre
    w1y: float

    @classmethod
    def of(cls, basis) -> "BasisArrays":
        K = basis.K
        return cls(basis.lam, 1.0 / basis.h, basis.wx, basis.wy,
                   float(basis.wx[1]) if K > 1 else 0.0, float(basis.wy[1]) if K > 1 else 0.0)


class FeedbackTerms(NamedTuple):
    """What the CFEC field needs besides the pen: the target and the basis weights."""

    phik: np.ndarray  # φ_k, (K, K)
    lam_h: np.ndarray  # Λ_k / h_k
    inv_h: np.ndarray  # 1 / h_k
    wx: np.ndarray
    wy: np.ndarray


class Trig(NamedTuple):
    """Trig tables: row j holds cos/sin(k w1 p) of point j along x and y, each (rows, K)."""

    cx: np.ndarray
    sx: np.ndarray
    cy: np.ndarray
    sy: np.ndarray

    @classmethod
    def empty(cls, K: int, rows: int = 1) -> "Trig":
        return cls(*(np.empty((rows, K)) for _ in range(4)))


class Border(NamedTuple):
    """The canvas and the barrier zone along its border, metres."""

    Lx: float
    Ly: float
    mx: float  # zone width along the left and right borders
    my: float  # along the bottom and top


# -- trig rows ------------------------------------------------------------------------------
@numba.njit(inline="always")
def recurrence(tx, ty, K, CX, SX, CY, SY, j):
    """cos(k t), sin(k t) for k < K into row j of the tables, for t = tx (CX, SX) and t = ty
    (CY, SY): cos((k+1)t) = 2 cos t cos kt − cos((k−1)t), likewise sin. Both axes in one loop
    (four independent chains: the recurrence is latency-bound). Inlined: it takes the fastmath
    flags of the kernel it is compiled into."""
    cx1, sx1, cy1, sy1 = math.cos(tx), math.sin(tx), math.cos(ty), math.sin(ty)
    CX[j, 0], SX[j, 0], CY[j, 0], SY[j, 0] = 1.0, 0.0, 1.0, 0.0
    if K > 1:
        CX[j, 1], SX[j, 1], CY[j, 1], SY[j, 1] = cx1, sx1, cy1, sy1
    for k in range(2, K):
        CX[j, k] = 2.0 * cx1 * CX[j, k - 1] - CX[j, k - 2]
        SX[j, k] = 2.0 * cx1 * SX[j, k - 1] - SX[j, k - 2]
        CY[j, k] = 2.0 * cy1 * CY[j, k - 1] - CY[j, k - 2]
        SY[j, k] = 2.0 * cy1 * SY[j, k - 1] - SY[j, k - 2]


@_fast_kernel
def chebyshev(tx, ty, K, CX, SX, CY, SY, j):
    """:func:`recurrence` in the contracted flavour (CFEC, PTO)."""
    recurrence(tx, ty, K, CX, SX, CY, SY, j)


@_kernel
def trig_rows(P, w1x, w1y, T):
    """Trig rows of each pen point P[j] into row j of the tables T, by the recurrence without
    contraction (E-iSAC's flavour of :func:`chebyshev`)."""
    CX, SX, CY, SY = T
    K = CX.shape[1]
    for j in range(P.shape[0]):
        recurrence(w1x * P[j, 0], w1y * P[j, 1], K, CX, SX, CY, SY, j)


# -- F_k, c_k, ε ----------------------------------------------------------------------------
@_leaf
def add_outer(S, CX, CY, j):
    """S[a, b] += CX[j, a]·CY[j, b]: one point's F_k·h_k (normalise the sum afterwards)."""
    K = S.shape[0]
    for a in range(K):
        ca = CX[j, a]
        for b in range(K):
            S[a, b] += ca * CY[j, b]


@_leaf
def add_F(S, CX, CY, j, inv_h):
    """S += F_k of the point in row j, normalised as it is added."""
    K = S.shape[0]
    for a in range(K):
        for b in range(K):
            S[a, b] += CX[j, a] * CY[j, b] * inv_h[a, b]


@_kernel
def sum_F(T, n, inv_h, S):
    """S = Σ_j F_k(p_j) over the first n rows of the trig tables T."""
    CX, _, CY, _ = T
    S[:, :] = 0.0
    for j in range(n):
        add_outer(S, CX, CY, j)
    K = S.shape[0]
    for a in range(K):
        for b in range(K):
            S[a, b] *= inv_h[a, b]


@_kernel
def epsilon(S1, S2, n, phik, lam):
    """ε = Σ Λ_k (c_k − φ_k)² with c_k = (S1 + S2) / n, two sums of F_k over n samples."""
    K = phik.shape[0]
    eps = 0.0
    for a in range(K):
        for b in range(K):
            d = (S1[a, b] + S2[a, b]) / n - phik[a, b]
            eps += lam[a, b] * d * d
    return eps


# -- gradients and the feedback field ---------------------------------------------------------
@_leaf
def field_gradient(W, CX, SX, CY, SY, j, wx, wy, col):
    """(∂/∂x, ∂/∂y) of Σ_k W_k F_k(p)·h_k at the point with trig rows j; ``col`` (K,) is
    scratch. With W_k ∝ Λ_k (c_k − φ_k) / h_k this is ∇ε w.r.t. the pen sample."""
    K = W.shape[0]
    gx = 0.0
    col[:] = 0.0
    for a in range(K):
        row = 0.0
        ca = CX[j, a]
        for b in range(K):
            row += W[a, b] * CY[j, b]
            col[b] += ca * W[a, b]
        gx -= wx[a] * SX[j, a] * row
    gy = 0.0
    for b in range(K):
        gy -= wy[b] * SY[j, b] * col[b]
    return gx, gy


class CfecLaw(NamedTuple):
    """The constants of CFEC's feedback law."""

    order: int  # 1: ṗ = u, 2: p̈ = u
    u_max: float
    gain: float  # second order: a fixed velocity gain c (0: c = |B| / pen_speed)
    pen_speed: float
    kick: np.ndarray  # the seeded direction of the first step


@_fast_kernel
def cfec_run(law, c, Lx, Ly, dt, state, acc, i0, i1, out):
    """Closed-form ergodic control (CFEC), steps i0..i1-1 at dt: acc += F_k(p)·dt (∫ F_k
    along the path so far), the feedback field B = Σ_k Λ_k S_k ∇F_k(p), S_k = acc_k − t φ_k
    (FeedbackTerms ``c``), u = −u_max B/|B| (first order) or −u_max (c v + B)/|c v + B|
    (second order), then the step and the reflection at the border. ``state`` = [x, y, vx, vy]
    and ``acc`` are carried in place, ``out`` = (xs, us) filled. Returns −1, or the first step
    whose feedback is not finite (the plan stops there). The field is one fused pass over the
    coefficients per step, inside the step loop (a call per step would cost more)."""
    xs, us = out
    order, u_max, gain, pen_speed, kick = law
    phik, lam_h, inv_h, wx, wy = c
    K = phik.shape[0]
    T = Trig(np.empty((1, K)), np.empty((1, K)), np.empty((1, K)), np.empty((1, K)))
    cx, sx, cy, sy = T.cx[0], T.sx[0], T.cy[0], T.sy[0]  # the same memory, as rows
    syw = np.empty(K)
    px, py, vx, vy = state[0], state[1], state[2], state[3]
    for i in range(i0, i1):
        xs[i, 0] = px; xs[i, 1] = py; xs[i, 2] = vx; xs[i, 3] = vy
        chebyshev(wx[1] * px if K > 1 else 0.0, wy[1] * py if K > 1 else 0.0, K, T.cx, T.sx, T.cy, T.sy, 0)
        t = (i + 1) * dt
        for b in range(K):
            syw[b] = sy[b] * wy[b]
        bx = 0.0
        by = 0.0
        for a in range(K):
            ca = cx[a]
            gx = 0.0
            gy = 0.0
            for b in range(K):
                acc[a, b] += ca * cy[b] * inv_h[a, b] * dt
                s = (acc[a, b] - t * phik[a, b]) * lam_h[a, b]
                gx += s * cy[b]
                gy += s * syw[b]
            bx -= gx * sx[a] * wx[a]
            by -= gy * ca
        if order == 2:
            # c v + B; with no fixed gain, g = |B| / pen_speed makes this u ∝ −(v − v_d) with
            # v_d = −pen_speed·B/|B|: track the first-order direction at the pen speed.
            g = gain if gain > 0.0 else math.sqrt(bx * bx + by * by) / pen_speed
            bx += g * vx
            by += g * vy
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


# -- ink-true CFEC ----------------------------------------------------------------------------
class InkTerms(NamedTuple):
    """What ink-true CFEC needs besides FeedbackTerms (ergoframe.ink): the ink grid and the pen
    decision. Grid: H × W cells over the canvas, row 0 at the top; ``want`` the coverage the
    target asks for per cell, ``per_m`` the coverage a metre of line adds to one cell (pen
    width ÷ cell area). The pen goes down where the owed coverage want − cov is ≥ ``hi``
    and up where it is < ``lo``; pen-up samples count in the time average with ``up_weight``."""

    want: np.ndarray
    per_m: float
    hi: float
    lo: float
    up_weight: float


@_leaf
def splat_owed(want, cov, x, y, Lx, Ly, amount):
    """Bilinear at canvas point (x, y): adds ``amount`` to cov (when nonzero) and returns
    want − cov there (before the add)."""
    H, W = cov.shape
    fx = x / Lx * W - 0.5
    fy = (Ly - y) / Ly * H - 0.5
    c0 = int(math.floor(fx))
    r0 = int(math.floor(fy))
    ax = fx - c0
    ay = fy - r0
    owed = 0.0
    for dr in range(2):
        r = min(max(r0 + dr, 0), H - 1)
        wr = ay if dr == 1 else 1.0 - ay
        for dc in range(2):
            c = min(max(c0 + dc, 0), W - 1)
            w = wr * (ax if dc == 1 else 1.0 - ax)
            owed += w * (want[r, c] - cov[r, c])
            if amount != 0.0:
                cov[r, c] += w * amount
    return owed


@_kernel
def deposit(cov, x0, y0, x1, y1, Lx, Ly, per_m):
    """The ink of a straight pen-down line (x0, y0) → (x1, y1) into the coverage grid cov:
    ``per_m`` coverage per metre, spread bilinearly at points at most half a cell apart."""
    H, W = cov.shape
    L = math.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2)
    n = max(1, int(math.ceil(L / (0.5 * min(Lx / W, Ly / H)))))
    a = per_m * L / n
    for j in range(n):
        f = (j + 0.5) / n
        splat_owed(cov, cov, x0 + f * (x1 - x0), y0 + f * (y1 - y0), Lx, Ly, a)


@_kernel
def deposit_path(cov, P, down, i0, i1, Lx, Ly, per_m):
    """:func:`deposit` of every segment j−1 → j with both ends down, j in [max(i0, 1), i1)."""
    for j in range(max(i0, 1), i1):
        if down[j - 1] and down[j]:
            deposit(cov, P[j - 1, 0], P[j - 1, 1], P[j, 0], P[j, 1], Lx, Ly, per_m)


@_kernel
def lift_run(want, cov, P, down, hi, lo, Lx, Ly, per_m):
    """:func:`ink_run`'s pen decision along a given path P (N × 2): ``down[0]`` is the first
    sample's pen state; fills down[1:] from the coverage owed at each next sample (hysteresis
    ``hi``/``lo``) and adds each pen-down segment's ink to ``cov``."""
    for i in range(P.shape[0] - 1):
        pen = down[i]
        owed = splat_owed(want, cov, P[i + 1, 0], P[i + 1, 1], Lx, Ly, 0.0)
        nxt = owed >= lo if pen else owed >= hi
        down[i + 1] = nxt
        if pen and nxt:
            deposit(cov, P[i, 0], P[i, 1], P[i + 1, 0], P[i + 1, 1], Lx, Ly, per_m)


@_fast_kernel
def grid_coefficients(Cx, Cy, cov, tmp, out):
    """out[a, b] = Σ_rc Cx[a, c]·cov[r, c]·Cy[b, r]: Σ c F_k over the grid's cells (tables
    from Basis.grid_tables). Compiled, single-threaded: a BLAS product this small spends more
    on its thread pool than on the arithmetic, and far more on a busy machine."""
    K, W = Cx.shape
    H = cov.shape[0]
    for a in range(K):
        for r in range(H):
            s = 0.0
            for c in range(W):
                s += Cx[a, c] * cov[r, c]
            tmp[a, r] = s
    for a in range(K):
        for b in range(K):
            s = 0.0
            for r in range(H):
                s += tmp[a, r] * Cy[b, r]
            out[a, b] = s


@_fast_kernel
def ink_run(law, c, ink, Lx, Ly, dt, state, acc, vis, tw, cov, down, i0, i1, out):
    """CFEC whose time average is the ink (:func:`cfec_run` with a pen that lifts).

    ``acc`` += F_k(p)·dt for pen-down samples, ``vis`` += up_weight·F_k(p)·dt for pen-up
    ones, ``tw`` = [pen-down time, weighted pen-up time]; the field uses
    S_k = acc_k + vis_k − (tw0 + tw1) φ_k. After each step the pen state of the next sample is
    decided from the owed coverage there (hysteresis ``hi``/``lo`` of InkTerms) and a pen-down
    segment adds its ink to ``cov``. ``down[i0]`` is the pen state at the first step; steps
    i0..i1-1 fill down[i0+1..i1]. Returns −1 or the first non-finite step."""
    xs, us = out
    order, u_max, gain, pen_speed, kick = law
    phik, lam_h, inv_h, wx, wy = c
    want, per_m, hi, lo, up_weight = ink
    K = phik.shape[0]
    T = Trig(np.empty((1, K)), np.empty((1, K)), np.empty((1, K)), np.empty((1, K)))
    cx, sx, cy, sy = T.cx[0], T.sx[0], T.cy[0], T.sy[0]
    syw = np.empty(K)
    px, py, vx, vy = state[0], state[1], state[2], state[3]
    n = down.shape[0]
    for i in range(i0, i1):
        xs[i, 0] = px; xs[i, 1] = py; xs[i, 2] = vx; xs[i, 3] = vy
        chebyshev(wx[1] * px if K > 1 else 0.0, wy[1] * py if K > 1 else 0.0, K, T.cx, T.sx, T.cy, T.sy, 0)
        pen = down[i]
        if pen:
            tw[0] += dt
            wgt = dt
        else:
            tw[1] += up_weight * dt
            wgt = up_weight * dt
        t = tw[0] + tw[1]
        for b in range(K):
            syw[b] = sy[b] * wy[b]
        bx = 0.0
        by = 0.0
        for a in range(K):
            ca = cx[a]
            gx = 0.0
            gy = 0.0
            for b in range(K):
                f = ca * cy[b] * inv_h[a, b] * wgt
                if pen:
                    acc[a, b] += f
                else:
                    vis[a, b] += f
                s = (acc[a, b] + vis[a, b] - t * phik[a, b]) * lam_h[a, b]
                gx += s * cy[b]
                gy += s * syw[b]
            bx -= gx * sx[a] * wx[a]
            by -= gy * ca
        if order == 2:
            g = gain if gain > 0.0 else math.sqrt(bx * bx + by * by) / pen_speed
            bx += g * vx
            by += g * vy
        nb = math.sqrt(bx * bx + by * by)
        if not math.isfinite(nb):
            state[0] = px; state[1] = py; state[2] = vx; state[3] = vy
            return i
        if i > 0 and nb > 1e-300:
            ux = -u_max * bx / nb
            uy = -u_max * by / nb
        else:
            ux = u_max * kick[0]
            uy = u_max * kick[1]
        us[i, 0] = ux; us[i, 1] = uy
        ox, oy = px, py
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
        if i + 1 < n:
            owed = splat_owed(want, cov, px, py, Lx, Ly, 0.0)
            nxt = owed >= lo if pen else owed >= hi
            down[i + 1] = nxt
            if pen and nxt:
                deposit(cov, ox, oy, px, py, Lx, Ly, per_m)
    state[0] = px; state[1] = py; state[2] = vx; state[3] = vy
    return -1


# -- the border -------------------------------------------------------------------------------
@_kernel
def barrier(P, border, weight, G, with_grad):
    """Σ_j w (d_j / margin)² over pen points P (N, 2), d_j the depth into the border zone;
    adds its gradient to G (N, 2) when ``with_grad``."""
    Lx, Ly, mx, my = border
    total = 0.0
    for j in range(P.shape[0]):
        for axis in range(2):
            p = P[j, axis]
            L = Lx if axis == 0 else Ly
            m = mx if axis == 0 else my
            d = 0.0
            sign = 0.0
            if p < m:
                d = m - p
                sign = -1.0
            elif p > L - m:
                d = p - (L - m)
                sign = 1.0
            if d > 0.0:
                total += weight * (d / m) ** 2
                if with_grad:
                    G[j, axis] += sign * 2.0 * weight * d / (m * m)
    return total


@_kernel
def _fold(p, lo, hi, odd):
    # far outside: the mirror images repeat every 2 (hi − lo); fold once with fmod
    W = hi - lo
    if not W > 0.0:
        return lo, odd
    q = np.fmod(p - lo, 2.0 * W)
    if q < 0.0:
        q += 2.0 * W
    if q > W:
        q = 2.0 * W - q
        odd = not odd
    return min(max(lo + q, lo), hi), odd


@_kernel
def mirror(p, lo, hi):
    """p mirrored into [lo, hi] at its bounds, and whether that took an odd number of mirrors
    (a velocity along the axis then changes sign). Never a clamp: the cosine basis has zero
    normal gradient at the border, so a clamped pen sticks there. Non-finite p is returned as
    is; one far outside (a diverging prediction, 1e308) folds in one step, so this always ends."""
    if not math.isfinite(p):
        return p, False
    flips = 0
    while p < lo or p > hi:
        if flips == MAX_MIRRORS:
            return _fold(p, lo, hi, flips % 2 == 1)
        p = 2.0 * lo - p if p < lo else 2.0 * hi - p
        flips += 1
    return p, flips % 2 == 1


@_kernel
def reflect_pen(X, j, ip, iv, Lx, Ly, sign, k):
    """``Dynamics.reflect`` of the state X[j] in place, for pen indices ip and pen-velocity
    indices iv (iv[0] < 0: none). sign[k] gets the diagonal of the map's Jacobian (−1 where
    a coordinate was mirrored): an adjoint must see the mirror, or past the border it pushes
    the pen the wrong way and the pen slides along the edge. Callers test :func:`outside`
    first: the call is the rare case."""
    for a in range(sign.shape[1]):
        sign[k, a] = 1.0
    for axis in range(2):
        i = ip[axis]
        p, odd = mirror(X[j, i], 0.0, Lx if axis == 0 else Ly)
        X[j, i] = p
        if odd:
            sign[k, i] = -1.0
            if iv[0] >= 0:
                X[j, iv[axis]] = -X[j, iv[axis]]
                sign[k, iv[axis]] = -1.0


@numba.njit(fastmath=False, inline="always")
def outside(px, py, Lx, Ly):
    """Whether the pen (px, py) is off the canvas [0, Lx] × [0, Ly]."""
    return px < 0.0 or px > Lx or py < 0.0 or py > Ly
