"""Compiled helpers for controller plugins that evaluate the cosine basis in a loop."""
import math

import numba

__all__ = ["chebyshev"]


@numba.njit(cache=True)
def chebyshev(theta, K, c, s):
    """cos(kθ) into c and sin(kθ) into s for k < K, from one cos/sin by the recurrence
    cos((k+1)θ) = 2 cos θ cos kθ − cos((k−1)θ) (likewise sin): no per-coefficient trig."""
    c1, s1 = math.cos(theta), math.sin(theta)
    c[0], s[0] = 1.0, 0.0
    if K > 1:
        c[1], s[1] = c1, s1
    for k in range(2, K):
        c[k] = 2.0 * c1 * c[k - 1] - c[k - 2]
        s[k] = 2.0 * c1 * s[k - 1] - s[k - 2]
