"""Small dense Cholesky kernels for the active-set solver (numba, private).

The free variables of a frame are an ordered list idx[0:n] with the lower Cholesky factor L of
G[idx, idx]. Freeing a variable appends a row to L; binding one deletes its row and restores the
triangle with Givens rotations on neighbouring columns — O(n²) per change instead of the O(n³)
of a new factorization.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["chol_factor", "chol_append", "chol_delete", "chol_solve"]

# Reassociation lets numba vectorize the inner products (the data here is always finite).
FAST = {"reassoc", "contract", "nsz"}


@njit(cache=True, nogil=True, fastmath=FAST)
def _pivot(d, diag):
    floor = 1e-13 * diag + 1e-300  # a pivot lost to round-off: keep it positive
    return np.sqrt(d if d > floor else floor)


@njit(cache=True, nogil=True, fastmath=FAST)
def chol_factor(G, idx, n, L):
    for j in range(n):
        gj = idx[j]
        d = G[gj, gj]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        ljj = _pivot(d, G[gj, gj])
        L[j, j] = ljj
        for i in range(j + 1, n):
            s = G[idx[i], gj]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ljj


@njit(cache=True, nogil=True, fastmath=FAST)
def chol_append(G, idx, n, j, L):
    """Append variable j as position n (row n of L)."""
    for i in range(n):
        s = G[idx[i], j]
        for k in range(i):
            s -= L[i, k] * L[n, k]
        L[n, i] = s / L[i, i]
    d = G[j, j]
    for k in range(n):
        d -= L[n, k] * L[n, k]
    L[n, n] = _pivot(d, G[j, j])
    idx[n] = j


@njit(cache=True, nogil=True, fastmath=FAST)
def chol_delete(idx, n, p, L):
    """Remove position p from the list and its row from L (Givens on column pairs)."""
    for i in range(p, n - 1):
        idx[i] = idx[i + 1]
        for k in range(i + 2):
            L[i, k] = L[i + 1, k]
    for i in range(p, n - 1):
        a = L[i, i]
        b = L[i, i + 1]
        r = np.sqrt(a * a + b * b)
        if r == 0.0:
            continue
        c = a / r
        s = b / r
        for k in range(i, n - 1):
            x = L[k, i]
            y = L[k, i + 1]
            L[k, i] = c * x + s * y
            L[k, i + 1] = c * y - s * x
        L[i, i + 1] = 0.0


@njit(cache=True, nogil=True, fastmath=FAST)
def chol_solve(L, n, rhs, z):
    for i in range(n):  # forward: L y = rhs
        s = rhs[i]
        for k in range(i):
            s -= L[i, k] * z[k]
        z[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):  # backward: Lᵀ z = y
        s = z[i]
        for k in range(i + 1, n):
            s -= L[k, i] * z[k]
        z[i] = s / L[i, i]
