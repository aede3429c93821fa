"""Two-sided Hausdorff distance between two meshes (pymeshlab's sampling)."""
from __future__ import annotations

import numpy as np
import pymeshlab

__all__ = ["hausdorff_report"]


def hausdorff_report(V_ref, F_ref, V_new, F_new, *, samples=None):
    """Two-sided Hausdorff distance with pymeshlab, relative to the reference diagonal.

    Parameters
    ----------
    V_ref : (n, 3) float64; F_ref : (m, 3) int
        Reference (input) mesh.
    V_new : (n', 3) float64; F_new : (m', 3) int
        Remeshed surface.
    samples : int, optional
        Face samples per direction (vertices are always sampled too);
        default ``max(100000, n, n')``.

    Returns
    -------
    dict
        ``diagonal`` (bounding-box diagonal of the reference),
        ``new_to_input`` and ``input_to_new`` (pymeshlab's ``RMS``, ``max``,
        ``mean``, ``n_samples``, absolute units), and the relative
        ``rms_rel`` (the larger RMS of both directions / diagonal) and
        ``max_rel`` (the larger max / diagonal).
    """
    V_ref = np.ascontiguousarray(V_ref, dtype=np.float64)
    V_new = np.ascontiguousarray(V_new, dtype=np.float64)
    diagonal = float(np.linalg.norm(V_ref.max(axis=0) - V_ref.min(axis=0)))
    samples = int(samples or max(100000, len(V_ref), len(V_new)))
    ms = pymeshlab.MeshSet()
    try:
        ms.add_mesh(pymeshlab.Mesh(V_ref, np.ascontiguousarray(F_ref, dtype=np.int32)), "input")
        ms.add_mesh(pymeshlab.Mesh(V_new, np.ascontiguousarray(F_new, dtype=np.int32)), "remeshed")
        out = {}
        for name, sampled, target in (("new_to_input", 1, 0), ("input_to_new", 0, 1)):
            r = ms.get_hausdorff_distance(sampledmesh=sampled, targetmesh=target, savesample=False,
                                          samplevert=True, sampleedge=False, samplefauxedge=False,
                                          sampleface=True, samplenum=samples,
                                          maxdist=pymeshlab.PureValue(2.0 * diagonal))
            out[name] = {key: float(r[key]) for key in ("RMS", "max", "mean", "min")}
            out[name]["n_samples"] = int(r["n_samples"])
    finally:
        ms.clear()
    out["diagonal"] = diagonal
    out["rms_rel"] = max(out["new_to_input"]["RMS"], out["input_to_new"]["RMS"]) / diagonal
    out["max_rel"] = max(out["new_to_input"]["max"], out["input_to_new"]["max"]) / diagonal
    return out
