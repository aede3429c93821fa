"""Running a MeshLab filter script (.mlx) on a mesh file (``arap-sphere script``, ``batch --script``).

The script is validated completely before anything runs; the current layer
(the certified sphere when the script maps one), the sphere's source layer
and the report are written all or nothing.
"""
from __future__ import annotations

import os
import warnings

import numpy as np
import pymeshlab

from ..core.geometry.metrics import certify, map_report
from ..errors import CertificationError, PathError
from ..meshlab.meshset import MeshSet
from ..meshlab.scriptfile import parse_filter_script
from ..meshlab.scriptrun import run_parsed_script
from ..mesh.io import OutputSet, jsonable, read_mesh, save_mesh, write_json

__all__ = ["run_script_file"]


def _layer_arrays(ms, mesh_id):
    """(V, F, face quality or None) of one layer."""
    mesh = ms.mesh(mesh_id)
    mesh.compact()
    return (np.array(mesh.vertex_matrix(), dtype=np.float64),
            np.array(mesh.face_matrix(), dtype=np.int64),
            np.array(mesh.face_scalar_array(), dtype=np.float64) if mesh.has_face_scalar() else None)


def run_script_file(script, input_path, output_path, *, report_path=None, cleaned_path=None,
                    log=None):
    """Run a .mlx script on a mesh file and write the current layer.

    Parameters
    ----------
    script : str
        The .mlx file (validated completely before anything runs).
    input_path, output_path : str
    report_path : str, optional
        JSON report: per-step results, certificate, vertices, faces.
    cleaned_path : str, optional
        The sphere's source layer (same faces and vertex order as OUTPUT);
        needs a script that maps a sphere.
    log : callable(str), optional

    Returns
    -------
    dict
        The report (``certificate`` is None when the script maps no sphere;
        ``mesh_changed_by_cleaning`` tells whether the source layer differs
        from the input).

    Raises
    ------
    FilterScriptError, ArapSphereError, CertificationError
        Nothing is written then.
    """
    log = log or (lambda _message: None)
    steps = parse_filter_script(script)            # validates everything before any work
    log(f"{os.path.basename(script)}: {len(steps)} steps validated")

    loaded = read_mesh(input_path)
    V, F = loaded.V, loaded.F
    triangulated = loaded.triangulation_note(os.path.basename(input_path))
    if triangulated:
        warnings.warn(triangulated, stacklevel=2)
    ms = MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F),
                os.path.splitext(os.path.basename(input_path))[0])
    results = run_parsed_script(ms, steps, log=log)

    layers = ms.sphere_layers()
    if cleaned_path is not None and layers is None:
        raise PathError("--cleaned needs a script that maps a sphere (generate_spherical_parametrization_arap)")
    U, G, quality = _layer_arrays(ms, ms.current_mesh_id())
    certificate = None
    if layers is not None and ms.current_mesh_id() == layers[1]:
        certificate = certify(U, G)
        if not certificate.certified:
            raise CertificationError("the sphere map is not certified: " + "; ".join(certificate.reasons))
    changed, measures = True, {}
    if layers is not None:
        Vs, Fs, qs = _layer_arrays(ms, layers[0])
        changed = not (Vs.shape == V.shape and np.array_equal(Fs, F) and np.array_equal(Vs, V))
        if certificate is not None:
            measures = {"radius": float(np.linalg.norm(U, axis=1).mean()),
                        "metrics": {k: v for k, v in map_report(Vs, Fs, U, certificate).items()
                                    if k not in certificate.as_dict()}}
    report = {"script": os.path.abspath(script), "input": os.path.abspath(input_path),
              "output": os.path.abspath(output_path),
              "steps": [{"line": s.line, "kind": s.kind, "name": s.name, "result": r}
                        for s, r in zip(steps, results)],
              "certificate": certificate.as_dict() if certificate else None,
              "mesh_changed_by_cleaning": bool(changed),
              "vertices": int(len(U)), "faces": int(len(G)),
              "triangulated_polygons": loaded.polygons, "warnings": [triangulated] if triangulated else [],
              **measures}
    with OutputSet() as out:
        save_mesh(out.stage(output_path), U, G, face_quality=quality)
        if cleaned_path is not None:
            save_mesh(out.stage(cleaned_path), Vs, Fs, face_quality=qs)
        if report_path is not None:
            write_json(out.stage(report_path), report)
    return jsonable(report)
