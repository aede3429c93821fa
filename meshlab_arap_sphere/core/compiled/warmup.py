"""Compile the numba kernels once, before the first map, so a caller can say so.

numba compiles :mod:`.kernels` on first use and caches the machine code on
disk (``cache=True``), which takes 10-20 s once after installing and nothing
after.  :func:`kernels_ready` tells whether that has happened for this
sources, numba and Python (a marker beside numba's cache), and
:func:`warm_up` clears the old cache files and compiles every kernel by
mapping a small ellipsoid.
"""
import hashlib
import importlib
import importlib.util
import pathlib
import sys

from . import jit

#: the modules whose numba functions are cached on disk
COMPILED_MODULES = ("core.compiled.kernels", "core.compiled.kernels_polish",
                    "core.compiled.kernels_hessian", "core.compiled.kernels_graph", "core.compiled.kernels_tetra",
                    "core.compiled.kernels_faces", "core.compiled.kernels_measures",
                    "core.geometry.orient", "core.start_map.collapse", "core.start_map.placement")
_PACKAGE = __package__.rsplit(".", 2)[0]


def _compiled():
    """The modules of :data:`COMPILED_MODULES` (importing them imports numba)."""
    return [importlib.import_module(f"{_PACKAGE}.{name}") for name in COMPILED_MODULES]


def _marker():
    """The marker file of the current kernel sources, or None without numba.

    Made without importing numba or the kernels (0.4 s, before a batch starts
    its workers): the sources are read from their files, numba's version from
    its installed metadata (the same as ``numba.__version__``).
    """
    if not jit.numba_installed():
        return None
    from importlib.metadata import PackageNotFoundError, version   # only here: 10 ms, not numba's 0.4 s

    try:
        numba_version = version("numba")
    except PackageNotFoundError:          # numba importable but not installed as a distribution
        import numba                      # only then: the import is what this avoids
        numba_version = numba.__version__
    sources = [_source(f"{_PACKAGE}.{name}") for name in COMPILED_MODULES]
    stamp = b"".join(pathlib.Path(source).read_bytes() for source in sources)
    stamp += numba_version.encode() + sys.version.encode()
    folder = pathlib.Path(sources[0]).parent / "__pycache__"
    return folder / f"kernels.warm-{hashlib.sha256(stamp).hexdigest()[:16]}"


def _source(name):
    """The source file of module ``name``, without importing it when it is not imported yet
    (a module imported by its flat name, ``core.kernels``, has the alias's spec)."""
    module = sys.modules.get(name)
    return module.__file__ if module is not None else importlib.util.find_spec(name).origin


def kernels_ready():
    """Whether the kernels are compiled and cached (True without numba: nothing to compile)."""
    marker = _marker()
    if marker is None or marker.exists():
        return True
    if not marker.parent.is_dir() or not _writable(marker.parent):
        return True          # numba caches elsewhere; nothing to say once per install
    from . import kernels    # numba installed but failing to import: nothing to compile either
    return not kernels.HAVE_NUMBA


def _writable(folder):
    try:
        probe = folder / ".arap-sphere-write-probe"
        probe.touch()
        probe.unlink()
        return True
    except OSError:
        return False


def _clear_cache_files(folder=None):
    """Remove numba's cache files of :data:`COMPILED_MODULES` from ``folder``, or (None) from the
    cache folder beside each module (a cached function that calls another module's compiled
    function is not recompiled when only the callee changes)."""
    for module in _compiled():
        source = pathlib.Path(module.__file__)
        where = source.parent / "__pycache__" if folder is None else folder
        for path in where.glob(f"{source.stem}.*.nb[ic]"):
            try:
                path.unlink()
            except OSError:
                pass


def warm_up():
    """Compile every kernel afresh by mapping a 162-vertex ellipsoid; write the marker."""
    # only here: checking the marker (every run of a large mesh, every batch) imports none of these
    import numpy as np

    from ...options import MappingOptions
    from ..products.resample import icosphere
    from ..solve.parametrize import parametrize
    from ..solve.sampling import polish_objective
    from . import kernels, kernels_faces, kernels_graph, kernels_hessian, kernels_measures

    marker = _marker() if kernels.HAVE_NUMBA else None
    if marker is not None and marker.parent.is_dir():
        _clear_cache_files()
    V, F = icosphere(2)
    with jit.forced():
        parametrize(V * np.array([1.6, 1.0, 0.7]), F, max_iterations=12)
    if kernels.HAVE_NUMBA:       # what the ellipsoid's map does not reach: the long polishes'
        # Hessian blocks (core/solve/hessian.py), the global starts' Moebius balancing, the
        # large matrices' ordering (core/geometry/linsolve.py) and the sampling objective's
        # stretch in its metric (remesh's default, core/solve/sampling.py), and the needle
        # test and the folds' check of the progressive start (core/start_map/relax.py)
        U = V / np.linalg.norm(V, axis=1)[:, None]
        polish_objective(V, F, MappingOptions(objective="sampling"), use_kernels=True)(U)
        kernels_hessian.face_blocks(U, np.zeros((len(U), 3, 2)), np.asarray(F, dtype=np.int64),
                                    *(np.ones(len(F)),) * 6, 1.0, 0.3, 0.02, 1e-3)
        kernels_faces.mobius_automorphism(U, np.zeros(3), 1.0)
        kernels_measures.smallest_corner_angles(U, F)
        kernels_faces.revert_folds(U, U.copy(), np.asarray(F, dtype=np.int64),
                                   np.ones(len(U), dtype=bool), 1, 1e-6, 1e-12)
        indices, indptr, _ = kernels_graph.face_pattern(F, len(U))
        kernels_graph.nested_dissection(U, indptr, indices, 4)
    if marker is not None:
        try:
            marker.parent.mkdir(exist_ok=True)
            marker.touch()
        except OSError:
            pass
