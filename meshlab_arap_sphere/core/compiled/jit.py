"""Whether a mesh is mapped with the compiled (numba) kernels or the numpy ones.

numba costs about 0.45 s a process before the first kernel runs (its import,
its typing and lowering registries, loading the cached machine code): more
than a 1k-vertex mesh takes to map with numpy.  So meshes under
:data:`COMPILED_MIN_FACES` faces are mapped with numpy and a global start,
and numba is not imported for them; larger meshes (and the levels of the
progressive start, which runs only for them) use the compiled kernels.  The
numpy and compiled kernels agree to rounding, and the small meshes' global
start ends at the progressive start's measures (the fish and the shared
meshes decimated to 1500 faces: the same D_rigidity to 4 digits; tested on
the fish to 1 %).

This module imports nothing heavy: deciding must not cost what it saves.
"""
import contextlib
import functools
import importlib.util
import os

#: meshes with at least this many faces use the compiled kernels (docs/results.md: the
#: whole run on the 15 shared meshes decimated to 1500 faces takes 0.2-0.8 s with numpy and
#: 0.7-1.1 s with numba; at 3800 faces numpy is slower on the hard ones, up to 4 s)
COMPILED_MIN_FACES = 2500

_forced = False
_callback = None
_prepared = False


def numba_installed():
    """Whether numba can be used (installed and not disabled by MESHLAB_ARAP_SPHERE_NO_NUMBA)."""
    if os.environ.get("MESHLAB_ARAP_SPHERE_NO_NUMBA"):
        return False
    return _numba_found()


@functools.lru_cache(maxsize=None)
def _numba_found():
    """Whether numba is on the path: looked up once a process (it walks sys.path; 11 calls a map)."""
    return importlib.util.find_spec("numba") is not None


def compiled_for(n_faces):
    """Whether a mesh of ``n_faces`` faces is mapped with the compiled kernels, bool."""
    return numba_installed() and (_forced or n_faces >= COMPILED_MIN_FACES)


def compiled_module(name, n_faces, use_kernels=None):
    """The kernel module ``name`` ('kernels', 'kernels_polish') if a mesh of ``n_faces`` uses it, else None.

    use_kernels : bool or None
        True: compiled when numba is installed; False: numpy; None: :func:`compiled_for`.
    """
    wanted = compiled_for(n_faces) if use_kernels is None else bool(use_kernels) and numba_installed()
    if not wanted:
        return None
    module = importlib.import_module(f"{__package__}.{name}")
    return module if module.HAVE_NUMBA else None          # None when numba is there but broken


@contextlib.contextmanager
def forced():
    """Use the compiled kernels for every mesh inside the block (the warm-up, tests)."""
    global _forced
    before, _forced = _forced, True
    try:
        yield
    finally:
        _forced = before


def on_first_compiled_use(callback):
    """Call ``callback()`` once, before the first mesh mapped with the compiled kernels.

    callback : callable() or None
        The command line checks there that numba's cache holds the current
        kernels, and if not says so and compiles them (10-20 s, once after
        installing; :mod:`.warmup`).  Without one, numba compiles on first use.
    """
    global _callback
    _callback = callback


def prepare():
    """Run the :func:`on_first_compiled_use` callback if it has not run in this process."""
    global _prepared
    if _prepared or _callback is None or not numba_installed():
        return
    _prepared = True
    _callback()
