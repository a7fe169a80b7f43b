"""Small matrix products with a fixed summation order, for every product on a flight's data path.

numpy's ``@`` hands these to BLAS, whose SIMD kernels choose their summation order by the memory
alignment of the operands; the same inputs then give results that differ in the last bit from one
run to the next (seen: two lockstep flights parting after 32 s). These loops are compiled without
fast-math, so LLVM keeps the order: bit-identical results for bit-identical inputs, always.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def matvec(a, x):
    """a (m, n) @ x (n,) -> (m,), summed left to right."""
    m, n = a.shape
    out = np.empty(m)
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += a[i, j] * x[j]
        out[i] = s
    return out


@njit(cache=True)
def matmul(a, b):
    """a (m, k) @ b (k, n) -> (m, n), summed left to right."""
    m, k = a.shape
    n = b.shape[1]
    out = np.empty((m, n))
    for i in range(m):
        for j in range(n):
            s = 0.0
            for p in range(k):
                s += a[i, p] * b[p, j]
            out[i, j] = s
    return out


@njit(cache=True)
def inverse(a):
    """Inverse of a small non-singular square matrix: Gauss-Jordan with partial pivoting, fixed order."""
    n = a.shape[0]
    m = np.zeros((n, 2 * n))
    for i in range(n):
        for j in range(n):
            m[i, j] = a[i, j]
        m[i, n + i] = 1.0
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[p, c]):
                p = r
        if m[p, c] == 0.0:
            raise ValueError("singular matrix")
        if p != c:
            for j in range(2 * n):
                tmp = m[c, j]
                m[c, j] = m[p, j]
                m[p, j] = tmp
        piv = m[c, c]
        for j in range(2 * n):
            m[c, j] /= piv
        for r in range(n):
            if r != c and m[r, c] != 0.0:
                f = m[r, c]
                for j in range(2 * n):
                    m[r, j] -= f * m[c, j]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = m[i, n + j]
    return out


def warm_up() -> None:
    """Compile (or load from cache) the common specialisations."""
    a = np.ones((3, 3))
    matvec(a, np.ones(3))
    matvec(a[0:2, 0:3], np.ones(3))
    matmul(a, a)
    matmul(a[0:2, 0:2], a[0:2, 0:3])
