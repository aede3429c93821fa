"""The numerical core: arrays in, arrays out; no pymeshlab, no files.

Grouped by stage, each a folder:

``geometry/``
    meshes and maps as arrays: ``linalg3``, ``orient``, ``faces``, ``charts``,
    ``laplacians``, ``sparse``, ``linsolve``, ``bounded``, ``tetrahedra``,
    ``topology`` (edge table, fans, boundary loops), ``validation`` (the checks),
    ``metrics`` (measures and certificate), ``frame``;
``compiled/``
    the numba kernels: ``jit`` (compiled or numpy, per mesh), ``kernels`` and
    ``kernels_numpy`` (the loop's, compiled and reference), ``kernels_polish``,
    ``kernels_hessian`` (the polish's Hessian blocks), ``kernels_tetra``, ``kernels_graph``,
    ``kernels_faces`` (the certificate's face tests, the Möbius balancing's step),
    ``blocks`` (large meshes' faces in blocks on the cores), ``warmup``;
``start_map/``
    the start: ``initial`` (global maps), ``reembed``, ``decimate``,
    ``collapse``, ``placement``, ``progressive`` (coarse to fine), ``start``;
``solve/``
    ``arap`` (the loop), ``shortloop``, ``repair``, ``turning``, ``stopping``,
    ``lbfgs``, ``hessian`` (the long polishes' H0), ``polish``, ``sampling`` (the remeshing
    objective) and ``parametrize`` (the chain, stage by stage);
``products/``
    ``resample`` (remeshing through the sphere), ``uv`` and ``harmonics``.

The flat names of before the grouping (``meshlab_arap_sphere.core.polish``)
still import, as the same module objects, so code written against them keeps
working.
"""
import importlib
import importlib.abc
import importlib.util
import sys

#: flat module name -> its stage folder
MOVED = {
    "linalg3": "geometry",
    "orient": "geometry",
    "faces": "geometry",
    "charts": "geometry",
    "laplacians": "geometry",
    "sparse": "geometry",
    "linsolve": "geometry",
    "bounded": "geometry",
    "tetrahedra": "geometry",
    "validation": "geometry",
    "metrics": "geometry",
    "frame": "geometry",
    "jit": "compiled",
    "kernels": "compiled",
    "kernels_numpy": "compiled",
    "kernels_polish": "compiled",
    "kernels_tetra": "compiled",
    "kernels_graph": "compiled",
    "warmup": "compiled",
    "initial": "start_map",
    "reembed": "start_map",
    "decimate": "start_map",
    "collapse": "start_map",
    "placement": "start_map",
    "progressive": "start_map",
    "start": "start_map",
    "arap": "solve",
    "shortloop": "solve",
    "repair": "solve",
    "turning": "solve",
    "stopping": "solve",
    "lbfgs": "solve",
    "polish": "solve",
    "sampling": "solve",
    "parametrize": "solve",
    "resample": "products",
    "uv": "products",
    "harmonics": "products",
}


class _Alias(importlib.abc.Loader):
    def __init__(self, target):
        self.target = target

    def create_module(self, spec):
        return importlib.import_module(self.target)

    def exec_module(self, module):
        pass


class _FlatNames(importlib.abc.MetaPathFinder):
    """Finds ``core.<name>`` of a moved module as the module in its stage folder."""

    def find_spec(self, fullname, path=None, target=None):
        parent, _, name = fullname.rpartition(".")
        if parent != __name__ or name not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, _Alias(f"{__name__}.{MOVED[name]}.{name}"))


if not any(isinstance(finder, _FlatNames) for finder in sys.meta_path):
    sys.meta_path.append(_FlatNames())
