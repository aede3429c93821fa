"""meshlab-arap-sphere: as-rigid-as-possible spherical parametrization of
closed genus-zero triangle meshes (Wang, Liu, Liu), with certified
bijective output, for numpy arrays, pymeshlab and the command line.
"""

__version__ = "0.1.0"


def __getattr__(name):
    # Lazy: `arap-sphere --help` must not pay for numpy/scipy/pymeshlab imports.
    if name in ("parametrize", "SphereMap"):
        from . import api
        return getattr(api, name)
    if name == "ArapSphereSolver":
        from .arap import ArapSphereSolver
        return ArapSphereSolver
    raise AttributeError(f"module 'meshlab_arap_sphere' has no attribute {name!r}")


__all__ = ["parametrize", "SphereMap", "ArapSphereSolver", "__version__"]
