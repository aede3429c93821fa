"""Per-face blocks of the polish's projected-Hessian preconditioner (:mod:`..solve.hessian`).

Each face's part of P (rigidity, angle and area-barrier terms, with the area
matching scale held fixed) has its analytic gradient differentiated by central
differences along the tangent bases of its three vertices; with the sphere's
curvature term -(u . grad) I of each corner that is the face's Riemannian
Hessian in the tangent planes.  The 6 x 6 block is
made positive semidefinite by clamping its negative eigenvalues to 0, and a
small multiple of the face's rigidity Gauss-Newton block (2 w s^2 D^T D,
the cotangent Laplacian's part, the ARAP matrix K's) is added.  A serial
kernel, as :mod:`.kernels_polish`'s; each face's block is its own, so the
wrapper cuts the faces across the threads (:func:`.blocks.run_split`).
"""
import numpy as np

from .blocks import run_split
from .kernels import HAVE_NUMBA

#: central-difference step as a fraction of the face's shortest edge on the sphere: truncation
#: about (1e-3)^2 of the block, rounding about 1e-16 / 1e-6 of it, both far below what a
#: preconditioner needs
FD_STEP = 1e-3
#: Jacobi sweeps at most, and the squared off-diagonal norm, relative to the diagonal's, at which
#: they stop: eigenvalues to about 1e-6 of the block, more than a preconditioner needs
JACOBI_SWEEPS = 12
JACOBI_TOLERANCE = 1e-12
#: a block whose Cholesky succeeds with this multiple of its trace on the diagonal is kept as it is
#: (the rigid motions on the sphere are its null space: exact zeros come out of the differences as
#: rounding of either sign, about 1e-10 of the trace)
SEMIDEFINITE_SHIFT = 1e-8

if HAVE_NUMBA:
    from numba import njit

    from .kernels_polish import _corner_gradients, _polish_face

    _jit_serial = njit(cache=True, nogil=True, error_model="numpy")

    #: the one face of a corner array X (3, 3), for :func:`.kernels_polish._polish_face`
    _ONE_FACE = np.array([[0, 1, 2]], dtype=np.int64)

    @njit(cache=True, inline="always")
    def _face_gradient(X, a, b, c, ref, w, rho, scale, wa, wr, G):
        """G (3, 3): the gradient of the face's P terms at its corners X (3, 3), the area
        matching scale held fixed (the face's part of :mod:`.kernels_polish`'s gradient)."""
        geometry = _polish_face(X, _ONE_FACE, 0, a, b, c)
        (ax, ay, az, bx, by, bz, nx, ny, nz, cx, cy, cz, cn,
         p0, p1, p2, q0, q1, q2) = geometry
        frob = p0 * p0 + p1 * p1 + p2 * p2 + q0 * q0 + q1 * q1 + q2 * q2
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        toward = nx * (cx / cn) + ny * (cy / cn) + nz * (cz / cn)
        det = 0.5 * nn / ref
        det_toward = 0.5 * toward / (ref * rho)
        s2 = scale * scale
        sum_sv = np.sqrt(frob + 2.0 * det)
        f2 = 2.0 * w * (s2 - scale / sum_sv + wa / det)
        ka = 0.5 * w * (-2.0 * scale / sum_sv - wa * frob / (det * det)) / ref
        kt = 0.5 * w * wr * (s2 - 1.0 / (s2 * det_toward * det_toward)) / (ref * rho)
        g = _corner_gradients(geometry, a, b, c, f2, ka, kt)
        for corner in range(3):
            for axis in range(3):
                G[corner, axis] = g[3 * corner + axis]

    @njit(cache=True)
    def _definite(H, L):
        """Whether H (6, 6) symmetric is positive semidefinite to rounding: a Cholesky
        factorization of H + SEMIDEFINITE_SHIFT tr(H) I into L."""
        size = H.shape[0]
        shift = 0.0
        for j in range(size):
            shift += SEMIDEFINITE_SHIFT * H[j, j]
        for j in range(size):
            d = H[j, j] + shift
            for k in range(j):
                d -= L[j, k] * L[j, k]
            if not d > 0.0:
                return False
            L[j, j] = np.sqrt(d)
            for i in range(j + 1, size):
                acc = H[i, j]
                for k in range(j):
                    acc -= L[i, k] * L[j, k]
                L[i, j] = acc / L[j, j]
        return True

    @njit(cache=True)
    def _clamp_psd(H, V):
        """H (6, 6) symmetric -> its positive part, by cyclic Jacobi rotations (V: workspace).

        Hand-written: numba's eigh calls LAPACK, whose first use in a process cost 0.5 s.
        """
        size = H.shape[0]
        V[:, :] = 0.0
        for p in range(size):
            V[p, p] = 1.0
        for _ in range(JACOBI_SWEEPS):
            off = 0.0
            scale = 0.0
            for p in range(size):
                scale += H[p, p] * H[p, p]
                for q in range(p):
                    off += H[p, q] * H[p, q]
            if off <= JACOBI_TOLERANCE * scale:
                break
            for p in range(size):
                for q in range(p + 1, size):
                    if H[p, q] == 0.0:
                        continue
                    theta = 0.5 * (H[q, q] - H[p, p]) / H[p, q]
                    tan = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                    cos = 1.0 / np.sqrt(tan * tan + 1.0)
                    sin = tan * cos
                    for k in range(size):         # H <- H J (columns p, q)
                        hp, hq = H[k, p], H[k, q]
                        H[k, p], H[k, q] = cos * hp - sin * hq, sin * hp + cos * hq
                    for k in range(size):         # H <- J^T H (rows p, q)
                        hp, hq = H[p, k], H[q, k]
                        H[p, k], H[q, k] = cos * hp - sin * hq, sin * hp + cos * hq
                    for k in range(size):
                        vp, vq = V[k, p], V[k, q]
                        V[k, p], V[k, q] = cos * vp - sin * vq, sin * vp + cos * vq
        lam = np.empty(size)
        for p in range(size):
            lam[p] = max(H[p, p], 0.0)
        for p in range(size):                  # V diag(lam) V^T
            for q in range(p + 1):
                acc = 0.0
                for k in range(size):
                    acc += V[p, k] * lam[k] * V[q, k]
                H[p, q] = H[q, p] = acc

    @njit(cache=True)
    def _face_block(U, T, F, t, a, b, c, ref, w, rho, scale, wa, wr, regularise, X, G, H, W):
        """H (6, 6): face t's clamped tangent Hessian plus its regularising block."""
        shortest = 1e300
        for p in range(3):
            vp, vq = F[t, p], F[t, (p + 1) % 3]
            d0, d1, d2 = U[vp, 0] - U[vq, 0], U[vp, 1] - U[vq, 1], U[vp, 2] - U[vq, 2]
            shortest = min(shortest, np.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
        h = FD_STEP * shortest
        for p in range(3):
            X[p, :] = U[F[t, p], :]
        _face_gradient(X, a, b, c, ref, w, rho, scale, wa, wr, G)
        for k in range(3):                 # the curvature term -(u . grad) of each corner
            v = F[t, k]
            bend = -(G[k, 0] * U[v, 0] + G[k, 1] * U[v, 1] + G[k, 2] * U[v, 2])
            for q in range(6):
                H[2 * k, q] = H[2 * k + 1, q] = 0.0
            H[2 * k, 2 * k] = H[2 * k + 1, 2 * k + 1] = bend
        for q in range(6):                 # column q: central differences of the gradient
            k, r = q // 2, q % 2
            v = F[t, k]
            for sign in (1.0, -1.0):
                for d in range(3):
                    X[k, d] = U[v, d] + sign * h * T[v, d, r]
                _face_gradient(X, a, b, c, ref, w, rho, scale, wa, wr, G)
                for p in range(3):
                    vp = F[t, p]
                    for s in range(2):
                        H[2 * p + s, q] += sign * (G[p, 0] * T[vp, 0, s] + G[p, 1] * T[vp, 1, s]
                                                   + G[p, 2] * T[vp, 2, s]) / (2.0 * h)
            for d in range(3):
                X[k, d] = U[v, d]
        for p in range(6):
            for q in range(p):
                H[p, q] = H[q, p] = 0.5 * (H[p, q] + H[q, p])
        if not _definite(H, W):            # a Cholesky is 1/20 of the Jacobi
            _clamp_psd(H, W)
        # the rigidity's Gauss-Newton block 2 w s^2 D^T D (x) I3 in the tangent bases, with
        # D = [[-a, a, 0], [-(b + c), b, c]] (j0 = e1 a, j1 = e1 b + e2 c)
        D0 = (-a, a, 0.0)
        D1 = (-(b + c), b, c)
        gn = regularise * 2.0 * w * scale * scale
        for p in range(3):
            for q in range(3):
                vp, vq = F[t, p], F[t, q]
                lpq = gn * (D0[p] * D0[q] + D1[p] * D1[q])
                for r in range(2):
                    for s in range(2):
                        H[2 * p + r, 2 * q + s] += lpq * (
                            T[vp, 0, r] * T[vq, 0, s] + T[vp, 1, r] * T[vq, 1, s]
                            + T[vp, 2, r] * T[vq, 2, s])

    @_jit_serial
    def _face_blocks_numba(U, T, F, g00, g01, g11, reference_area, weights, density, scale,
                           wa, wr, regularise, out):
        X, G, H, W = np.empty((3, 3)), np.empty((3, 3)), np.empty((6, 6)), np.empty((6, 6))
        for t in range(F.shape[0]):
            if weights[t] == 0.0:
                out[t] = 0.0
                continue
            _face_block(U, T, F, t, g00[t], g01[t], g11[t], reference_area[t], weights[t],
                        density[t], scale, wa, wr, regularise, X, G, H, W)
            out[t] = H


def face_blocks(U, T, F, g00, g01, g11, reference_area, weights, density, scale, wa, wr,
                regularise):
    """(m, 6, 6) float64 positive semidefinite tangent Hessian blocks of every face.

    U : (n, 3) unit vectors; T : (n, 3, 2) orthonormal tangent bases; F : (m, 3) int64; the
    rest as :class:`..solve.polish.PolishObjective`'s (``scale`` the area matching factor);
    ``regularise`` the multiple of the rigidity Gauss-Newton block added.  Rows and columns
    2 k + r are corner k's tangent coordinate r.
    """
    out = np.empty((len(F), 6, 6))
    constants = (float(scale), float(wa), float(wr), float(regularise))
    run_split(lambda b: _face_blocks_numba(U, T, F[b], g00[b], g01[b], g11[b], reference_area[b],
                                           weights[b], density[b], *constants, out[b]), len(F))
    return out
