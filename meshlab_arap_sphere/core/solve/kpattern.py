"""The sparsity pattern of the ARAP matrix K (paper Eq. 10), built once per mesh.

Entry (F[t, a], F[t, b]) of K gets w_t V_t (G_t G_t^T)[a, b].  The pattern is
fixed, so K for new proxy weights or a new radius is one bincount, and the
solver reuses an older factorization as a preconditioner (conjugate
gradients) instead of refactoring.
"""
import numpy as np

from ..compiled import jit
from ..geometry.sparse import CsrMatrix, csr_pattern


class KPattern:
    """Where each face's 3 x 3 block of K lands.

    Parameters
    ----------
    F : (m, 3) int64
    n : int
        Vertices.
    terms : module or None
        The compiled kernels (their ``csr_matmul``; the pattern is ``kernels_graph``'s), or None
        for numpy.
    """

    def __init__(self, F, n, terms=None):
        if terms is None:
            ii = np.repeat(F, 3, axis=1).reshape(-1)
            jj = np.tile(F, (1, 3)).reshape(-1)
            self.indices, self.indptr, slot = csr_pattern(ii, jj, n)
        else:
            graph = jit.compiled_module("kernels_graph", len(F), True)
            self.indices, self.indptr, slot = graph.face_pattern(F, n)
        # 9 slots a face, the pattern's largest array: int32 halves it
        self.slot = slot.astype(np.int32) if len(self.indices) < 2 ** 31 else slot
        self._matmul = None if terms is None else terms.csr_matmul

    def matrix(self, GG, face_weights):
        """K with ``face_weights`` (m,) (w_t V_t) and ``GG`` (9 m,) the faces' G G^T, row-major.

        Returns
        -------
        CsrMatrix
        """
        data = np.bincount(self.slot, weights=GG * np.repeat(face_weights, 9),
                           minlength=len(self.indices))
        return CsrMatrix(data, self.indices, self.indptr, matmul=self._matmul)
