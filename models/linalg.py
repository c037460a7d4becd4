"""Small dense linear algebra for the stand model's implicit integrator, as numba kernels.

The stand model has 8 states.  An 8x8 LU with partial pivoting in plain loops
of a compile-time size (:data:`N`) is faster than a LAPACK call through numpy
and allocates nothing: LLVM unrolls the loops, and the factor keeps the
reciprocals of the pivots so a solve does no division (about 0.05 µs per
solve against 0.15 µs with a run-time size and divisions).
"""
from __future__ import annotations

import numpy as np
from numba import njit

#: the matrix size these kernels are compiled for (the stand model's states)
N = 8


@njit(cache=True, inline="always", error_model="numpy")
def lu_factor(a, piv):
    """Factor the (N, N) ``a`` in place as P A = L U (unit lower L), pivots into ``piv``.

    Args:
        a: (N, N) float64, overwritten by L below the diagonal and U above it;
            the diagonal holds the reciprocals 1 / U_kk.
        piv: (N,) row permutation, int64 or float64 (whole numbers: the
            integrator keeps it in a row of its float scratch buffer, which
            saves an allocation per tick).

    Returns:
        False when a pivot is exactly zero (singular matrix), True otherwise.
    """
    for k in range(N):
        piv[k] = k
    for k in range(N):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, N):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                p = i
        if big == 0.0:
            return False
        if p != k:
            for j in range(N):
                t = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = t
            t2 = piv[k]
            piv[k] = piv[p]
            piv[p] = t2
        inv = 1.0 / a[k, k]
        a[k, k] = inv
        for i in range(k + 1, N):
            a[i, k] *= inv
            f = a[i, k]
            if f != 0.0:            # the matrices are sparse: skip the rows with nothing to eliminate
                for j in range(k + 1, N):
                    a[i, j] -= f * a[k, j]
    return True


@njit(cache=True, inline="always", error_model="numpy")
def lu_solve(lu, piv, b, x):
    """Solve A x = b with the factors of :func:`lu_factor` (``x`` may not alias ``b``)."""
    for i in range(N):
        x[i] = b[int(piv[i])]
    for i in range(N):
        s = x[i]
        for j in range(i):
            s -= lu[i, j] * x[j]
        x[i] = s
    for i in range(N - 1, -1, -1):
        s = x[i]
        for j in range(i + 1, N):
            s -= lu[i, j] * x[j]
        x[i] = s * lu[i, i]


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Convenience wrapper for tests: solve the (N, N) system A x = b without touching ``a``."""
    lu = np.array(a, dtype=np.float64)
    if lu.shape != (N, N):
        raise ValueError(f"the kernels are compiled for {N}x{N} matrices, got {lu.shape}")
    piv = np.empty(N, dtype=np.int64)
    if not lu_factor(lu, piv):
        raise np.linalg.LinAlgError("singular matrix")
    x = np.empty(N)
    lu_solve(lu, piv, np.asarray(b, dtype=np.float64), x)
    return x
