"""Batched 3x3 linear algebra on (m, 3, 3) stacks, vectorised with numpy.

The bottom leaf of the package: determinants, cofactors, inverses, row-wise
cross products and the rotation factor of the polar decomposition (the ARAP
local step, paper Eq. 8), with no dependency on the rest of the package.
"""
import numpy as np


def unit_rows(X):
    """(k, 3) float64: the rows of ``X`` (k, 3) divided by their lengths."""
    X = np.asarray(X, dtype=np.float64)
    return X / np.linalg.norm(X, axis=1)[:, None]


def cross_rows(a, b):
    """Row-wise a x b of (k, 3) float64 arrays (1.6x faster than np.cross at k = 2k)."""
    a0, a1, a2 = a.T
    b0, b1, b2 = b.T
    out = np.empty_like(a)
    np.multiply(a1, b2, out=out[:, 0])
    out[:, 0] -= a2 * b1
    np.multiply(a2, b0, out=out[:, 1])
    out[:, 1] -= a0 * b2
    np.multiply(a0, b1, out=out[:, 2])
    out[:, 2] -= a1 * b0
    return out


def det3(A):
    """Determinants of (m, 3, 3) float64 matrices, (m,) float64."""
    return (A[:, 0, 0] * (A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1])
            - A[:, 0, 1] * (A[:, 1, 0] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 0])
            + A[:, 0, 2] * (A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0]))


def cofactor3(A):
    """Cofactor matrices C with A^{-T} = C / det(A), for (m, 3, 3) A."""
    C = np.empty_like(A)
    C[:, 0, 0] = A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1]
    C[:, 0, 1] = A[:, 1, 2] * A[:, 2, 0] - A[:, 1, 0] * A[:, 2, 2]
    C[:, 0, 2] = A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0]
    C[:, 1, 0] = A[:, 0, 2] * A[:, 2, 1] - A[:, 0, 1] * A[:, 2, 2]
    C[:, 1, 1] = A[:, 0, 0] * A[:, 2, 2] - A[:, 0, 2] * A[:, 2, 0]
    C[:, 1, 2] = A[:, 0, 1] * A[:, 2, 0] - A[:, 0, 0] * A[:, 2, 1]
    C[:, 2, 0] = A[:, 0, 1] * A[:, 1, 2] - A[:, 0, 2] * A[:, 1, 1]
    C[:, 2, 1] = A[:, 0, 2] * A[:, 1, 0] - A[:, 0, 0] * A[:, 1, 2]
    C[:, 2, 2] = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    return C


def inverse3(A):
    """Inverses of (m, 3, 3) matrices via cofactors (faster than numpy's LAPACK loop)."""
    return cofactor3(A).transpose(0, 2, 1) / det3(A)[:, None, None]


def cofactor_rows(X):
    """Cofactors of 3x3 matrices stored as rows of a (9, k) array (row-major entries)."""
    x0, x1, x2, x3, x4, x5, x6, x7, x8 = X
    C = np.empty_like(X)
    C[0] = x4 * x8 - x5 * x7
    C[1] = x5 * x6 - x3 * x8
    C[2] = x3 * x7 - x4 * x6
    C[3] = x2 * x7 - x1 * x8
    C[4] = x0 * x8 - x2 * x6
    C[5] = x1 * x6 - x0 * x7
    C[6] = x1 * x5 - x2 * x4
    C[7] = x2 * x3 - x0 * x5
    C[8] = x0 * x4 - x1 * x3
    return C


def polar_rotations(J, iterations=40, tol=1e-13):
    """Rotation factor R (det R = +1) of the polar decomposition J = R S.

    Parameters
    ----------
    J : (m, 3, 3) float64

    Returns
    -------
    R : (m, 3, 3) float64
        The rotation nearest to each J in the Frobenius norm (signed SVD:
        for det J < 0 the smallest singular direction is reflected).

    Notes
    -----
    Scaled Newton iteration X <- (g X + X^{-T} / g) / 2 (Higham 1986), run on
    all matrices at once with the nine entries stored as contiguous rows.  It
    converges quadratically for det J > 0 and needs no SVD; matrices with
    det J <= 0 use numpy's SVD.
    """
    J = np.asarray(J, dtype=np.float64)
    m = len(J)
    flat = J.reshape(m, 9)
    scale = np.sqrt(np.einsum("mi,mi->m", flat, flat) / 3.0)
    det = det3(J)
    good = det > 1e-14 * np.maximum(scale, 1e-300) ** 3
    X = np.ascontiguousarray((flat[good] / scale[good, None]).T)       # (9, k)
    for _ in range(iterations):
        C = cofactor_rows(X)
        d = X[0] * C[0] + X[1] * C[1] + X[2] * C[2]
        C /= d                                                       # X^{-T}
        g = np.sqrt(np.sqrt(np.einsum("ik,ik->k", C, C) / np.einsum("ik,ik->k", X, X)))
        Xn = 0.5 * (g * X + C / g)
        change = np.abs(Xn - X).max() if Xn.size else 0.0
        X = Xn
        if change < tol:
            break
    R = np.empty_like(J)
    R[good] = X.T.reshape(-1, 3, 3)
    bad = ~good
    if bad.any():
        Ub, _, Vt = np.linalg.svd(J[bad])
        sign = np.sign(det3(Ub @ Vt))
        sign[sign == 0] = 1.0
        Ub[:, :, 2] *= sign[:, None]
        R[bad] = Ub @ Vt
    return R


def cross_columns(a, b):
    """Column-wise a x b of (3, k) float64 arrays (one vector per column, each coordinate a
    contiguous row: the numpy polish's layout, faster than :func:`cross_rows`' strided columns)."""
    out = np.empty_like(a)
    np.multiply(a[1], b[2], out=out[0])
    out[0] -= a[2] * b[1]
    np.multiply(a[2], b[0], out=out[1])
    out[1] -= a[0] * b[2]
    np.multiply(a[0], b[1], out=out[2])
    out[2] -= a[1] * b[0]
    return out


def dot_columns(a, b):
    """(k,) float64: the dot products of the columns of (3, k) arrays, summed x, y, z in turn."""
    out = a[0] * b[0]
    out += a[1] * b[1]
    out += a[2] * b[2]
    return out
