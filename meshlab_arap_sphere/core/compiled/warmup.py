"""Compile the numba kernels once, before the first map, so a caller can say so.

numba compiles :mod:`.kernels` on first use and caches the machine code on
disk (``cache=True``), which takes 10-20 s once after installing and nothing
after.  :func:`kernels_ready` tells whether that has happened for this
sources, numba and Python (a marker beside numba's cache), and
:func:`warm_up` clears the old cache files and compiles every kernel by
mapping a small ellipsoid.
"""
import hashlib
import pathlib
import sys

import numpy as np

from ..start_map import collapse, placement
from . import jit, kernels, kernels_graph, kernels_polish, kernels_tetra
from ..geometry import orient

#: the modules whose numba functions are cached on disk
COMPILED = (kernels, kernels_polish, kernels_graph, kernels_tetra, orient, collapse, placement)


def _marker():
    """The marker file of the current kernel sources, or None without numba."""
    if not kernels.HAVE_NUMBA:
        return None
    stamp = b"".join(pathlib.Path(m.__file__).read_bytes() for m in COMPILED)
    stamp += kernels.numba.__version__.encode() + sys.version.encode()
    folder = pathlib.Path(kernels.__file__).parent / "__pycache__"
    return folder / f"kernels.warm-{hashlib.sha256(stamp).hexdigest()[:16]}"


def kernels_ready():
    """Whether the kernels are compiled and cached (True without numba: nothing to compile)."""
    marker = _marker()
    if marker is None:
        return True
    if not marker.parent.is_dir() or not _writable(marker.parent):
        return True          # numba caches elsewhere; nothing to say once per install
    return marker.exists()


def _writable(folder):
    try:
        probe = folder / ".arap-sphere-write-probe"
        probe.touch()
        probe.unlink()
        return True
    except OSError:
        return False


def _clear_cache_files(folder=None):
    """Remove numba's cache files of :data:`COMPILED` from ``folder``, or (None) from the
    cache folder beside each module (a cached function that calls another module's compiled
    function is not recompiled when only the callee changes)."""
    for module in COMPILED:
        source = pathlib.Path(module.__file__)
        where = source.parent / "__pycache__" if folder is None else folder
        for path in where.glob(f"{source.stem}.*.nb[ic]"):
            try:
                path.unlink()
            except OSError:
                pass


def warm_up():
    """Compile every kernel afresh by mapping a 162-vertex ellipsoid; write the marker."""
    from ..solve.parametrize import parametrize
    from ..products.resample import icosphere

    marker = _marker()
    if marker is not None and marker.parent.is_dir():
        _clear_cache_files()
    V, F = icosphere(2)
    with jit.forced():
        parametrize(V * np.array([1.6, 1.0, 0.7]), F, max_iterations=12)
    if marker is not None:
        try:
            marker.parent.mkdir(exist_ok=True)
            marker.touch()
        except OSError:
            pass
