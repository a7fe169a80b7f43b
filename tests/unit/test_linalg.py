"""uam_sitl.contracts.linalg: fixed-order products agree with numpy and do not depend on memory alignment."""

import numpy as np

from uam_sitl.contracts.linalg import inverse, matmul, matvec


def test_products_and_inverse_match_numpy():
    rng = np.random.default_rng(3)
    for m, n in ((2, 6), (3, 3), (4, 4), (6, 2)):
        a = rng.normal(size=(m, n))
        x = rng.normal(size=n)
        b = rng.normal(size=(n, 3))
        np.testing.assert_allclose(matvec(a, x), a @ x, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(matmul(a, b), a @ b, rtol=1e-13, atol=1e-14)
    a = rng.normal(size=(4, 4)) + 4 * np.eye(4)
    np.testing.assert_allclose(inverse(a) @ a, np.eye(4), atol=1e-12)


def test_result_bits_do_not_depend_on_alignment():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(6, 6))
    x = rng.normal(size=6)
    ref = matvec(a, x).tobytes()
    for shift in range(1, 8):  # the same numbers at addresses shifted by 8 bytes at a time
        buf = np.empty(36 + 6 + shift)
        a2 = buf[shift:shift + 36].reshape(6, 6)
        x2 = buf[shift + 36:shift + 42]
        a2[:] = a
        x2[:] = x
        assert matvec(a2, x2).tobytes() == ref


def test_strided_views():
    rng = np.random.default_rng(5)
    big = rng.normal(size=(8, 8))
    v = rng.normal(size=6)
    np.testing.assert_allclose(matvec(big[6:8, 0:6], v), big[6:8, 0:6] @ v, rtol=1e-13, atol=1e-14)
