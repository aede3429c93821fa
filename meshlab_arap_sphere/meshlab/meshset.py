"""The spherical parametrization as pymeshlab filters: :class:`MeshSet`.

pymeshlab cannot register Python filters (its filter list comes from compiled
MeshLab plugins), so :class:`MeshSet` subclasses ``pymeshlab.MeshSet``:

* ``apply_filter(name, **params)`` runs our filters (:mod:`.sphere_filters`,
  registered in :data:`.filters.FILTERS`) in Python and passes every other
  name to pymeshlab unchanged.  The native methods that pymeshlab binds at
  import time (``ms.meshing_remove_duplicate_vertices()``) call
  ``self.apply_filter`` and therefore go through the same override; our
  filters are bound as methods the same way, so ``ms.apply_filter(name, **kw)``
  and ``ms.<name>(**kw)`` are one code path.
* Our filters keep their own history; :meth:`MeshSet.save_filter_script`
  merges it with pymeshlab's native history into one .mlx file in which our
  steps are ``<pyfilter>`` elements (MeshLab skips them; see
  :mod:`.scriptfile`).

Per-vertex data and .ply
------------------------
The sphere position of every source vertex is the custom per-vertex point
attribute ``sphere_position`` (:data:`.layers.SPHERE_ATTRIBUTE`).  pymeshlab
writes custom attributes to *binary* .ply (``save_current_mesh(path,
**{'__ca_vp__sphere_position': True})``) but does not read them back;
:func:`meshlab_arap_sphere.mesh.plyattr.read_ply_vertex_attributes` is the
reader.  The per-face rigidity distortion is the face quality of both layers,
and ``texcoords=True`` adds per-wedge longitude/latitude texture coordinates
(:func:`meshlab_arap_sphere.core.products.uv.sphere_wedge_uv`: seam and poles handled
per face).
"""
from __future__ import annotations

import os
import re
import sys
import tempfile
import xml.etree.ElementTree as ET

import pymeshlab

from ..errors import FilterScriptError
from . import sphere_filters  # noqa: F401  (registers our filters)
from . import collection_filters  # noqa: F401,I001  (then the collection ones)
from .filters import FILTERS
from .layers import quiet_stderr
from .scriptfile import parse_filter_script, write_filter_script
from .scriptrun import run_parsed_script

__all__ = ["MeshSet", "run_filter_script", "filter_list", "print_filter_parameter_list"]


def filter_list():
    """Names of this package's filters (pymeshlab's own: ``pymeshlab.filter_list()``).

    Returns
    -------
    list of str
    """
    return list(FILTERS)


def print_filter_parameter_list(filter_name, file=None):
    """Print a filter's parameters with type, default and one-line help, like pymeshlab's.

    Native filter names are passed to ``pymeshlab.print_filter_parameter_list``.
    """
    spec = FILTERS.get(filter_name)
    if spec is None:
        if filter_name in pymeshlab.filter_list():
            pymeshlab.print_filter_parameter_list(filter_name)
            return
        raise FilterScriptError(f"unknown filter {filter_name!r}")
    out = file or sys.stdout
    print(f"{spec.name} filter - {spec.help}", file=out)
    if not spec.params:
        print("\t(no parameters)", file=out)
    for p in spec.params:
        extra = f" (one of {', '.join(map(repr, p.choices))})" if p.choices else ""
        print(f"\t{p.name} : {p.type_string()} = {p.default_string()}{extra}: {p.help}", file=out)


def _bind(name):
    def filter_function(self, **kwargs):
        result = self.apply_filter(name, **kwargs)
        if result:          # like pymeshlab.bind_function: a dict only when non-empty
            return result
    filter_function.__name__ = name
    filter_function.__doc__ = FILTERS[name].help
    return filter_function


class MeshSet(pymeshlab.MeshSet):
    """``pymeshlab.MeshSet`` plus this package's filters (see the module docstring).

    Every native filter works unchanged.  Our filters are methods and
    ``apply_filter`` names; they raise :class:`~meshlab_arap_sphere.errors.ArapSphereError`
    subclasses (``FilterScriptError`` for bad parameters, ``InvalidMeshError``
    for a mesh that is not closed genus 0, ``CertificationError``).

    Examples
    --------
    >>> ms = MeshSet()
    >>> ms.load_new_mesh("fish.obj")
    >>> result = ms.generate_spherical_parametrization_arap()
    >>> ms.mesh_number(), result["certified"]
    (2, True)
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._py_history = []      # (number of native steps before it, name, resolved params)
        self._last_sphere = None

    # -- dispatch ----------------------------------------------------------
    def apply_filter(self, filter_name, **kwargs):
        """Apply a filter: ours in Python, any other name by pymeshlab (unchanged)."""
        spec = FILTERS.get(filter_name)
        if spec is None:
            return super().apply_filter(filter_name, **kwargs)
        params = spec.resolve(kwargs)
        native = self._native_script_elements()
        try:
            result = spec.function(self, **params)
        finally:
            # replacing a layer runs pymeshlab's 'Delete Current Mesh', which pymeshlab
            # records: put the native history back as it was before our step
            self._set_native_history(native)
        self._py_history.append((len(native), filter_name, params))
        return result

    def _set_native_history(self, elements):
        """Make pymeshlab's stored script exactly ``elements`` (load_filter_script replaces it)."""
        doc = ET.Element("FilterScript")
        doc.extend(elements)
        fd, tmp = tempfile.mkstemp(suffix=".mlx")
        os.close(fd)
        try:
            ET.ElementTree(doc).write(tmp, encoding="unicode")
            with quiet_stderr():
                super().load_filter_script(tmp)
        finally:
            os.unlink(tmp)

    # -- history and scripts -------------------------------------------------
    def _native_script_elements(self):
        """The native filter history as a list of ``<filter>`` Elements."""
        fd, tmp = tempfile.mkstemp(suffix=".mlx")
        os.close(fd)
        try:
            super().save_filter_script(tmp)
            with open(tmp, "rb") as fh:
                data = fh.read()
        finally:
            os.unlink(tmp)
        # written by pymeshlab itself: no DTD subset; strip the bare DOCTYPE line
        data = re.sub(rb"<!DOCTYPE[^>\[]*>", b"", data)
        if not data.strip():
            return []
        return [e for e in ET.fromstring(data) if e.tag == "filter"]

    def filter_history(self):
        """Applied steps in order: list of ``(kind, name, params)``; kind 'native' or 'python'.

        Native entries carry the MeshLab display name and a dict of the raw
        ``<Param>`` attributes.
        """
        native = self._native_script_elements()
        steps, i = [], 0
        for position, name, params in self._py_history:
            while i < min(position, len(native)):
                steps.append(("native", native[i].get("name"),
                              {p.get("name"): dict(p.attrib) for p in native[i].iter("Param")}))
                i += 1
            steps.append(("python", name, dict(params)))
        for element in native[i:]:
            steps.append(("native", element.get("name"),
                          {p.get("name"): dict(p.attrib) for p in element.iter("Param")}))
        return steps

    def clear_filter_script(self):
        """Forget the native and our recorded steps."""
        super().clear_filter_script()
        self._py_history = []

    def save_filter_script(self, filter_script_name):
        """Write every applied step, native and ours, in order, to a .mlx file.

        Native steps are MeshLab ``<filter>`` elements exactly as pymeshlab
        writes them; ours are ``<pyfilter>`` elements (skipped by MeshLab,
        run by :func:`run_filter_script`).
        """
        native = self._native_script_elements()
        elements, i = [], 0
        for position, name, params in self._py_history:
            elements.extend(native[i:position])
            i = max(i, position)
            elements.append((name, params))
        elements.extend(native[i:])
        write_filter_script(filter_script_name, elements)

    def load_filter_script(self, filter_script_name):
        """Parse and validate a .mlx file (native and our steps) for :meth:`apply_filter_script`.

        Unlike pymeshlab's, a missing, unsafe or invalid file raises
        FilterScriptError at once.
        """
        self._loaded_script = parse_filter_script(filter_script_name)

    def apply_filter_script(self):
        """Run the script given to :meth:`load_filter_script`; return the list of step results."""
        script = getattr(self, "_loaded_script", None)
        if script is None:
            raise FilterScriptError("no filter script loaded: call load_filter_script(path) first")
        return run_parsed_script(self, script)

    def sphere_layers(self):
        """(source layer id, sphere layer id) of the last generate_spherical_parametrization_arap, or None."""
        if self._last_sphere is None:
            return None
        return self._last_sphere["source_id"], self._last_sphere["sphere_id"]


for _name in FILTERS:
    setattr(MeshSet, _name, _bind(_name))


def run_filter_script(path, ms=None, log=None):
    """Validate, then run, a .mlx script on a MeshSet.

    Parameters
    ----------
    path : str
    ms : MeshSet, optional
        The mesh set to work on (a new, empty one if None).
    log : callable(str), optional

    Returns
    -------
    ms : MeshSet
    results : list
        Per step: the filter's result dict (ours) or None (native steps).
    """
    steps = parse_filter_script(path)
    if ms is None:
        ms = MeshSet()
    return ms, run_parsed_script(ms, steps, log=log)
