"""Small dense linear algebra for the controllers and backends: a Cholesky solver, the affine
step x⁺ = A x + B u, and the discretisation of ẋ = A x + B u with u held over a step.

The compiled kernels are plain loops on purpose: numba's ``np.dot`` and ``np.linalg`` need
SciPy's BLAS/LAPACK, which ergoframe does not depend on, and the systems are small (n ≤ ~10).
Every kernel states its fastmath flags: a numba function without them inherits the flags of
the first caller that compiles it, so its rounding would depend on which plan ran first.
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["cholesky", "cho_solve", "spd_solve", "affine", "expm", "discretise"]

_kernel = numba.njit(cache=True, fastmath=False)


# -- Cholesky -----------------------------------------------------------------------------
@_kernel
def cholesky(S, L):
    """The lower factor L (zeroed here) of a symmetric positive definite S, S = L Lᵀ.
    False (L unfinished) at the first pivot that is not positive."""
    m = S.shape[0]
    L[:, :] = 0.0
    for i in range(m):
        for j in range(i + 1):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    return True


@_kernel
def cho_solve(L, rhs):
    """Solve L Lᵀ X = rhs in place of rhs (m × ncol), L from :func:`cholesky`."""
    m = L.shape[0]
    for c in range(rhs.shape[1]):
        for i in range(m):
            s = rhs[i, c]
            for k in range(i):
                s -= L[i, k] * rhs[k, c]
            rhs[i, c] = s / L[i, i]
        for i in range(m - 1, -1, -1):
            s = rhs[i, c]
            for k in range(i + 1, m):
                s -= L[k, i] * rhs[k, c]
            rhs[i, c] = s / L[i, i]


@_kernel
def spd_solve(S, b):
    """x = S⁻¹ b for a small symmetric positive definite S (NaN where S is not)."""
    n = b.shape[0]
    L = np.empty((n, n))
    x = np.empty((n, 1))
    x[:, 0] = b
    if not cholesky(S, L):
        x[:, 0] = np.nan
    else:
        cho_solve(L, x)
    return x[:, 0].copy()


# -- the linear step ------------------------------------------------------------------------
@numba.njit(fastmath=False, inline="always")  # inlined into its (flagless) callers
def affine(A, B, X, j, U, k):
    """X[j + 1] = A X[j] + B U[k], each row summed in column order (A's terms, then B's).
    Rows by index: a row view would take a reference to the array at every step."""
    n = A.shape[0]
    for a in range(n):
        s = 0.0
        for b in range(A.shape[1]):
            s += A[a, b] * X[j, b]
        for b in range(B.shape[1]):
            s += B[a, b] * U[k, b]
        X[j + 1, a] = s


# -- discretisation -------------------------------------------------------------------------
def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    M = np.asarray(M, dtype=float)
    norm = np.linalg.norm(M, 1)
    s = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    X = M / 2.0**s
    E = np.eye(len(M))
    term = np.eye(len(M))
    for j in range(1, 20):
        term = term @ X / j
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def discretise(A: np.ndarray, B: np.ndarray, dt: float,
               order: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) with x⁺ = Ad x + Bd u after a step dt of ẋ = A x + B u, u held over the step.

    ``order`` None: exact (zero-order hold, the matrix exponential of [[A, B], [0, 0]] dt).
    ``order`` k: the series of that exponential truncated after (dt A)^k, which is exactly
    what a k-stage Runge–Kutta method of order k does to a linear model: 4 is one classic
    RK4 step (``Dynamics.step``), 2 a second-order step of a local linearisation.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    if order is None:
        m = B.shape[1]
        M = np.zeros((n + m, n + m))
        M[:n, :n] = A * dt
        M[:n, n:] = B * dt
        E = expm(M)
        return E[:n, :n].copy(), E[:n, n:].copy()
    Ad = np.eye(n)
    Bd = np.zeros_like(B, dtype=float)
    term = np.eye(n)
    for k in range(1, order + 1):  # term = (dt A)^(k-1) / (k-1)!
        Bd = Bd + term @ B * (dt / k)
        term = term @ A * (dt / k)
        Ad = Ad + term
    return Ad, Bd
