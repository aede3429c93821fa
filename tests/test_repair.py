"""Flip repair (paper Sec. 7.3) on maps with known folds."""
import numpy as np
import pytest

from conftest import icosphere
from meshlab_arap_sphere.core.arap import ArapSphereSolver
from meshlab_arap_sphere.core.faces import flipped_faces
from meshlab_arap_sphere.core.metrics import certify
from meshlab_arap_sphere.core.repair import repair_flips


def folded_icosphere():
    """Icosphere map with one vertex pushed across its one-ring (a local fold)."""
    V, F = icosphere(3)
    U = V.copy()
    v = 100
    ring = np.unique(F[np.any(F == v, axis=1)])
    ring = ring[ring != v]
    far = ring[np.argmax(np.linalg.norm(V[ring] - V[v], axis=1))]
    U[v] = V[v] + 2.5 * (V[far] - V[v])            # beyond its neighbour
    U[v] /= np.linalg.norm(U[v])
    return V, F, U


def test_repair_removes_a_local_fold():
    V, F, U = folded_icosphere()
    assert flipped_faces(U, F).sum() > 0
    repaired, info = repair_flips(F, U)
    assert info["flipped_before"] > 0 and info["flipped_after"] == 0
    assert certify(repaired, F).certified
    moved = np.linalg.norm(repaired - U, axis=1) > 1e-12
    assert moved.sum() < 0.2 * len(U)              # local: most vertices untouched


def test_repair_is_a_no_op_on_a_bijective_map():
    V, F = icosphere(2)
    repaired, info = repair_flips(F, V)
    assert info["flipped_before"] == 0 and info["rounds"] == 0
    assert np.array_equal(repaired, V)


def test_certified_solver_refuses_a_folded_start():
    V, F, U = folded_icosphere()
    with pytest.raises(ValueError, match="flipped"):
        ArapSphereSolver(V, F).run(U)
