"""Compiled pieces of E-iSAC: ergodic cost and gradient over a predicted pen path, the
optimal action curve, and a whole receding-horizon loop for linear dynamics.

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

import numba
import numpy as np

from ergoframe.kernels import chebyshev

# Status codes returned by the compiled loop.
OK = 0
NONFINITE = 1  # the state
COST_NONFINITE = 2  # the predicted cost (a NaN in φ_k, a weight, ...)


@numba.njit(cache=True)
def trig(P, w1x, w1y, CX, SX, CY, SY):
    """cos/sin(k w1 p) for k < K at each pen point, by the Chebyshev recurrence."""
    H, K = CX.shape
    for j in range(H):
        cx1, sx1 = math.cos(w1x * P[j, 0]), math.sin(w1x * P[j, 0])
        cy1, sy1 = math.cos(w1y * P[j, 1]), math.sin(w1y * P[j, 1])
        CX[j, 0] = 1.0; SX[j, 0] = 0.0; CY[j, 0] = 1.0; SY[j, 0] = 0.0
        if K > 1:
            CX[j, 1] = cx1; SX[j, 1] = sx1; CY[j, 1] = cy1; SY[j, 1] = sy1
        for k in range(2, K):
            CX[j, k] = 2.0 * cx1 * CX[j, k - 1] - CX[j, k - 2]
            SX[j, k] = 2.0 * cx1 * SX[j, k - 1] - SX[j, k - 2]
            CY[j, k] = 2.0 * cy1 * CY[j, k - 1] - CY[j, k - 2]
            SY[j, k] = 2.0 * cy1 * SY[j, k - 1] - SY[j, k - 2]


@numba.njit(cache=True)
def sum_F(CX, CY, inv_h, S):
    """S = Σ_j F_k(p_j)."""
    H, K = CX.shape
    S[:, :] = 0.0
    for j in range(H):
        for a in range(K):
            ca = CX[j, a]
            for b in range(K):
                S[a, b] += ca * CY[j, b]
    for a in range(K):
        for b in range(K):
            S[a, b] *= inv_h[a, b]


@numba.njit(cache=True)
def barrier(P, Lx, Ly, mx, my, weight, G, with_grad):
    """Σ_j b(p_j); adds ∇b to G when ``with_grad``."""
    total = 0.0
    for j in range(P.shape[0]):
        for axis in range(2):
            p = P[j, axis]
            L = Lx if axis == 0 else Ly
            m = mx if axis == 0 else my
            d = 0.0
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


@numba.njit(cache=True)
def speed_cost(X, iv, vref, weight, GV, with_grad):
    """Σ_j w (|ṗ_j|/v_ref − 1)² over samples X[1..] faster than v_ref; ∇ into GV when asked.

    Nothing bounds the speed of a pen driven through acceleration, and the ergodic cost alone
    rewards rushing around; this soft limit keeps the ink where the image is.
    """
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
                c = 2.0 * weight * e / (vref * sp)
                gx = c * vx
                gy = c * vy
        if with_grad:
            GV[j, 0] = gx
            GV[j, 1] = gy
    return total


@numba.njit(cache=True)
def horizon_cost(P, w, S_past, n_past, phik, lam, inv_h, w1x, w1y, Q, Lx, Ly, mx, my, wb,
                 CX, SX, CY, SY, S):
    """J of the predicted pen path P (H, 2) after the memory (S_past, n_past); each predicted
    sample stands for ``w`` executed ones (the prediction step is w·dt)."""
    trig(P, w1x, w1y, CX, SX, CY, SY)
    sum_F(CX, CY, inv_h, S)
    S *= w
    n = n_past + w * P.shape[0]
    K = phik.shape[0]
    eps = 0.0
    for a in range(K):
        for b in range(K):
            d = (S_past[a, b] + S[a, b]) / n - phik[a, b]
            eps += lam[a, b] * d * d
    nog = np.empty((1, 2))
    bsum = barrier(P, Lx, Ly, mx, my, wb, nog, False)
    return Q * (eps + w * bsum / n)


@numba.njit(cache=True)
def horizon_cost_grad(P, w, S_past, n_past, phik, lam, inv_h, wx, wy, Q, Lx, Ly, mx, my, wb,
                      CX, SX, CY, SY, S, M, col, G):
    """J and G[j] = ∂J/∂p_j of the predicted pen path P (H, 2)."""
    H = P.shape[0]
    K = phik.shape[0]
    J = horizon_cost(P, w, S_past, n_past, phik, lam, inv_h, wx[1] if K > 1 else 0.0,
                     wy[1] if K > 1 else 0.0, Q, Lx, Ly, mx, my, wb, CX, SX, CY, SY, S)
    n = n_past + w * H
    for a in range(K):
        for b in range(K):
            M[a, b] = 2.0 * Q * w / n * lam[a, b] * ((S_past[a, b] + S[a, b]) / n - phik[a, b]) * inv_h[a, b]
    for j in range(H):
        gx = 0.0
        col[:] = 0.0
        for a in range(K):
            row = 0.0
            ca = CX[j, a]
            for b in range(K):
                row += M[a, b] * CY[j, b]
                col[b] += ca * M[a, b]
            gx -= wx[a] * SX[j, a] * row
        gy = 0.0
        for b in range(K):
            gy -= wy[b] * SY[j, b] * col[b]
        G[j, 0] = gx
        G[j, 1] = gy
    barrier(P, Lx, Ly, mx, my, Q * wb * w / n, G, True)
    return J


@numba.njit(cache=True)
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


@numba.njit(cache=True)
def best_time(dJ, window):
    """Index of the most negative dJ/dλ among the first ``window`` samples (−1: none < 0)."""
    best = -1
    val = 0.0
    for j in range(min(window, dJ.shape[0])):
        if dJ[j] < val:
            val = dJ[j]
            best = j
    return best


# -- the linear fast path -------------------------------------------------------------------
@numba.njit(cache=True)
def _reflect(x, ip, iv, Lx, Ly, sign):
    """Dynamics.reflect for pen indices ip and pen velocity indices iv (iv[0] < 0: none).

    ``sign`` gets the diagonal of the map's Jacobian (−1 where a coordinate was mirrored):
    the adjoint must see the mirror, or past the border it pushes the pen the wrong way and
    the pen slides along the edge.
    """
    sign[:] = 1.0
    for axis in range(2):
        L = Lx if axis == 0 else Ly
        i = ip[axis]
        flips = 0
        while x[i] < 0.0 or x[i] > L:
            x[i] = -x[i] if x[i] < 0.0 else 2.0 * L - x[i]
            flips += 1
        if flips % 2 == 1:
            sign[i] = -1.0
            if iv[0] >= 0:
                x[iv[axis]] = -x[iv[axis]]
                sign[iv[axis]] = -1.0


@numba.njit(cache=True)
def _simulate(x0, U, Ad, Bd, ip, iv, Lx, Ly, X, P, Fl):
    """X[0] = x0, X[j+1] = Ad X[j] + Bd U[j] reflected; P[j] = pen(X[j+1]); Fl[j] the
    reflection's Jacobian diagonal."""
    n = x0.shape[0]
    m = U.shape[1]
    X[0, :] = x0
    for j in range(U.shape[0]):
        for a in range(n):
            s = 0.0
            for b in range(n):
                s += Ad[a, b] * X[j, b]
            for b in range(m):
                s += Bd[a, b] * U[j, b]
            X[j + 1, a] = s
        _reflect(X[j + 1], ip, iv, Lx, Ly, Fl[j])
        P[j, 0] = X[j + 1, ip[0]]
        P[j, 1] = X[j + 1, ip[1]]


@numba.njit(cache=True)
def _adjoint(G, GV, Fl, Ad, Bd, ip, iv, dt, V):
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


@numba.njit(cache=True)
def descent(x, ip, iv, Mn, wx, wy, cruise, u_max, cx, sx, cy, sy, u):
    """The descent nominal: CFEC's law on the frozen memory field g = Σ Mn_k F_k·h_k.

    First order u = −u_max ∇g/|∇g|; with the pen velocity in the state, u ∝ −(v − v_d),
    v_d = −cruise ∇g/|∇g| (track the descent direction at the cruise speed). A feedback
    nominal makes the horizon predict what the pen would really do next: an open-loop zero
    nominal lets a double-integrator pen coast straight for the whole horizon, and the
    far end of that ray then dominates the sensitivity (see the module docstring).
    """
    K = Mn.shape[0]
    px = x[ip[0]]
    py = x[ip[1]]
    chebyshev(wx[1] * px if K > 1 else 0.0, K, cx, sx)
    chebyshev(wy[1] * py if K > 1 else 0.0, K, cy, sy)
    bx = 0.0
    by = 0.0
    for a in range(K):
        gx = 0.0
        gy = 0.0
        for b in range(K):
            gx += Mn[a, b] * cy[b]
            gy += Mn[a, b] * wy[b] * sy[b]
        bx -= gx * wx[a] * sx[a]
        by -= gy * cx[a]
    nb = math.sqrt(bx * bx + by * by)
    if not nb > 1e-300:
        u[0] = 0.0
        u[1] = 0.0
        return
    if iv[0] >= 0:
        zx = x[iv[0]] + cruise * bx / nb
        zy = x[iv[1]] + cruise * by / nb
    else:
        zx = bx
        zy = by
    nz = math.sqrt(zx * zx + zy * zy)
    if not nz > 1e-300:
        u[0] = 0.0
        u[1] = 0.0
        return
    u[0] = -u_max * zx / nz
    u[1] = -u_max * zy / nz


@numba.njit(cache=True)
def _simulate_cl(x0, U, mask, Ad, Bd, ip, iv, Lx, Ly, Mn, wx, wy, cruise, u_max, cx, sx, cy,
                 sy, X, P, Fl, Ureal):
    """_simulate with the descent nominal wherever ``mask`` is 0 (U where it is 1); the
    controls used go to Ureal."""
    n = x0.shape[0]
    m = U.shape[1]
    X[0, :] = x0
    u = np.empty(2)
    for j in range(U.shape[0]):
        if mask[j]:
            for b in range(m):
                Ureal[j, b] = U[j, b]
        else:
            descent(X[j], ip, iv, Mn, wx, wy, cruise, u_max, cx, sx, cy, sy, u)
            Ureal[j, 0] = u[0]
            Ureal[j, 1] = u[1]
        for a in range(n):
            s = 0.0
            for b in range(n):
                s += Ad[a, b] * X[j, b]
            for b in range(m):
                s += Bd[a, b] * Ureal[j, b]
            X[j + 1, a] = s
        _reflect(X[j + 1], ip, iv, Lx, Ly, Fl[j])
        P[j, 0] = X[j + 1, ip[0]]
        P[j, 1] = X[j + 1, ip[1]]


@numba.njit(cache=True)
def run_linear(state, S_past, sched, i0, i1, N, S_steps, H, window, actions, lam_init,
               omega, max_backtracks, zero_nominal, Ad, Bd, Adp, Bdp, w, ip, iv, dt, Lx, Ly,
               mx, my, wb,
               vref, wv, phik, lam, inv_h, wx, wy, Q, r, gamma, u_max, xs, us, stats,
               feedback, mask, cruise):
    """Sampling periods starting at steps i0, i0 + w·S_steps, … < i1.

    The prediction runs at w·dt with (Adp, Bdp); execution at dt with (Ad, Bd), each
    prediction-step control held for w steps. Counts S_steps, H, window, lam_init are in
    prediction steps.
    ``state`` (current x), ``S_past`` (Σ F_k of executed samples 0..i) and ``sched`` (the
    control schedule over the horizon) are carried in place. xs[i], us[i] get the executed
    states and controls. Returns (status, step): a status other than OK names the bad step.
    ``stats`` accumulates [actions tried, actions applied, saturated samples, samples].
    """
    n = state.shape[0]
    m = sched.shape[1]
    K = phik.shape[0]
    X = np.empty((H + 1, n))
    P = np.empty((H, 2))
    Xc = np.empty((H + 1, n))
    Pc = np.empty((H, 2))
    CX = np.empty((H, K)); SX = np.empty((H, K)); CY = np.empty((H, K)); SY = np.empty((H, K))
    S = np.empty((K, K)); M = np.empty((K, K)); col = np.empty(K)
    G = np.empty((H, 2)); GV = np.empty((H, 2)); V = np.empty((H, m)); Ustar = np.empty((H, m)); dJ = np.empty(H)
    Uc = np.empty((H, m)); Ureal = np.empty((H, m)); maskc = np.empty(H, dtype=mask.dtype)
    Mn = np.empty((K, K)); cx = np.empty(K); sx = np.empty(K); cy = np.empty(K); sy = np.empty(K)
    ue = np.zeros(2)
    Fl = np.empty((H, n)); Flc = np.empty((H, n)); sign = np.empty(n)
    w1x = wx[1] if K > 1 else 0.0
    w1y = wy[1] if K > 1 else 0.0
    i = i0
    while i < i1:
        n_past = i + 1
        if zero_nominal:
            sched[:, :] = 0.0
            mask[:] = 0
        if feedback:  # the memory field of this period, frozen over its horizon
            for a in range(K):
                for b in range(K):
                    Mn[a, b] = lam[a, b] * (S_past[a, b] / n_past - phik[a, b]) * inv_h[a, b]
        for _ in range(actions):
            if feedback:
                _simulate_cl(state, sched, mask, Adp, Bdp, ip, iv, Lx, Ly, Mn, wx, wy, cruise,
                             u_max, cx, sx, cy, sy, X, P, Fl, Ureal)
            else:
                _simulate(state, sched, Adp, Bdp, ip, iv, Lx, Ly, X, P, Fl)
                Ureal[:, :] = sched
            for j in range(H + 1):
                for a in range(n):
                    if not math.isfinite(X[j, a]):
                        return NONFINITE, min(i + w * j, N)
            J0 = horizon_cost_grad(P, w, S_past, n_past, phik, lam, inv_h, wx, wy, Q, Lx, Ly,
                                   mx, my, wb, CX, SX, CY, SY, S, M, col, G)
            qn = Q * w / (n_past + w * H)
            J0 += qn * speed_cost(X, iv, vref, wv, GV, True)
            if not math.isfinite(J0):
                return COST_NONFINITE, i
            GV *= qn
            _adjoint(G, GV, Fl, Adp, Bdp, ip, iv, dt * w, V)
            action_curve(V, Ureal, gamma * J0, r, u_max, Ustar, dJ)
            tau = best_time(dJ, window)
            stats[0] += 1
            if tau < 0:
                break
            L = lam_init
            accepted = False
            for _k in range(max_backtracks + 1):
                j0 = max(0, tau - L // 2)
                j1 = min(H, j0 + L)
                Uc[:, :] = sched
                maskc[:] = mask
                for j in range(j0, j1):
                    Uc[j, :] = Ustar[tau]
                    maskc[j] = 1
                if feedback:
                    _simulate_cl(state, Uc, maskc, Adp, Bdp, ip, iv, Lx, Ly, Mn, wx, wy, cruise,
                                 u_max, cx, sx, cy, sy, Xc, Pc, Flc, Ureal)
                else:
                    _simulate(state, Uc, Adp, Bdp, ip, iv, Lx, Ly, Xc, Pc, Flc)
                Jc = horizon_cost(Pc, w, S_past, n_past, phik, lam, inv_h, w1x, w1y, Q, Lx, Ly,
                                  mx, my, wb, CX, SX, CY, SY, S)
                Jc += qn * speed_cost(Xc, iv, vref, wv, GV, False)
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
        steps = S_steps
        for jj in range(S_steps * w):
            j = jj // w
            if i >= N:
                break
            if feedback and not mask[j]:
                if jj % w == 0:  # held for a prediction step, as predicted
                    descent(state, ip, iv, Mn, wx, wy, cruise, u_max, cx, sx, cy, sy, ue)
                sched[j, 0] = ue[0]
                sched[j, 1] = ue[1]
            us[i, :] = sched[j]
            nu = 0.0
            for b in range(m):
                nu += sched[j, b] * sched[j, b]
            if u_max > 0.0 and math.sqrt(nu) >= u_max * (1.0 - 1e-9):
                stats[2] += 1
            stats[3] += 1
            for a in range(n):
                s = 0.0
                for b in range(n):
                    s += Ad[a, b] * state[b]
                for b in range(m):
                    s += Bd[a, b] * sched[j, b]
                X[0, a] = s
            _reflect(X[0], ip, iv, Lx, Ly, sign)
            state[:] = X[0]
            for a in range(n):
                if not math.isfinite(state[a]):
                    return NONFINITE, i + 1
            i += 1
            xs[i, :] = state
            P[0, 0] = state[ip[0]]
            P[0, 1] = state[ip[1]]
            trig(P[:1], w1x, w1y, CX[:1], SX[:1], CY[:1], SY[:1])
            for a in range(K):
                for b in range(K):
                    S_past[a, b] += CX[0, a] * CY[0, b] * inv_h[a, b]
        # Shift the schedule: what is left becomes the next nominal, zero after it.
        sched[: H - steps, :] = sched[steps:, :].copy()
        sched[H - steps:, :] = 0.0
        mask[: H - steps] = mask[steps:].copy()
        mask[H - steps:] = 0
    return OK, i


@numba.njit(cache=True)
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
