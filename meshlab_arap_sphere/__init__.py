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
    if name in ("MeshSet", "filter_list", "print_filter_parameter_list"):
        from . import plugin
        return getattr(plugin, name)
    if name == "run_filter_script":
        from .filterscript import run_filter_script
        return run_filter_script
    raise AttributeError(f"module 'meshlab_arap_sphere' has no attribute {name!r}")


__all__ = ["parametrize", "SphereMap", "ArapSphereSolver", "MeshSet", "filter_list",
           "print_filter_parameter_list", "run_filter_script", "__version__"]
