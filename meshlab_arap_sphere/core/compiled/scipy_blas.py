"""scipy's BLAS for numba, without importing all of ``scipy.linalg``.

numba's CPU target, when it first loads or compiles a kernel, imports
``scipy.linalg.cython_blas`` to see whether ``np.dot`` can use BLAS
(``numba.np.arraymath._check_blas``).  Imported through its package, that
runs ``scipy/linalg/__init__.py``, which imports every part of scipy.linalg
and scipy's array-API layer, the largest part of a compiled run's start-up
after numba's own, for one extension module that needs nothing of its package
(docs/results.md, "numba without all of scipy.linalg").  :func:`load_cython_blas_alone`
loads that module from its file and registers it under its name, so numba's
import finds it (as does the BLAS pointer look-up of its ``np.dot``).  When
something later imports ``scipy.linalg`` itself, the package is imported as
usual and the module is bound to it as its attribute, as a normal import
would have done.  If scipy is missing or laid out otherwise, nothing is done
and numba imports scipy.linalg as before.
"""
import importlib.machinery
import importlib.util
import os
import sys

NAME = "scipy.linalg.cython_blas"


def load_cython_blas_alone():
    """Register ``scipy.linalg.cython_blas`` loaded alone (module docstring); True if loaded now."""
    if NAME in sys.modules or "scipy.linalg" in sys.modules:
        return False
    try:
        import scipy
        folder = os.path.join(scipy.__path__[0], "linalg")
        spec = importlib.machinery.PathFinder.find_spec(NAME, [folder])
        if spec is None or not isinstance(spec.loader, importlib.machinery.ExtensionFileLoader):
            return False
        module = importlib.util.module_from_spec(spec)
        sys.modules[NAME] = module
        spec.loader.exec_module(module)
    except Exception:                       # numba then imports it the usual way
        sys.modules.pop(NAME, None)
        return False
    sys.meta_path.insert(0, _BindToPackage())
    return True


class _BindToPackage:
    """A one-shot finder: when ``scipy.linalg`` is imported, bind the module loaded alone to it."""

    def find_spec(self, name, path=None, target=None):
        if name != "scipy.linalg":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        exec_package = spec.loader.exec_module

        def exec_and_bind(package):
            exec_package(package)
            if NAME in sys.modules:
                package.cython_blas = sys.modules[NAME]

        spec.loader.exec_module = exec_and_bind
        return spec
