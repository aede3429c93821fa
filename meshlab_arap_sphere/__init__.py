"""meshlab-arap-sphere: as-rigid-as-possible spherical parametrization of
closed genus-zero triangle meshes (Wang, Liu, Liu), with certified
bijective output, for numpy arrays, pymeshlab and the command line.

The public names below are imported lazily (``arap-sphere --help`` must not
pay for numpy, scipy or pymeshlab).  The package is layered, each layer
importing only those below it::

    cli/        the commands (run, script, batch, remesh, render)
    apps/       applications: map a file, run a script, remesh, pictures, batch
    meshlab/    the MeshLab edge: MeshSet, the filter registry, filter scripts
    mesh/       files: pymeshlab I/O (all-or-nothing writes), cleaning
    core/       arrays in, arrays out: the maths
    options, presets, errors    (leaves: standard library only)
"""

__version__ = "0.1.0"

_LAZY = {
    "parametrize": ("core.solve.parametrize", "parametrize"),
    "SphereMap": ("core.solve.parametrize", "SphereMap"),
    "ArapSphereSolver": ("core.solve.arap", "ArapSphereSolver"),
    "MappingOptions": ("options", "MappingOptions"),
    "CleaningOptions": ("options", "CleaningOptions"),
    "MeshSet": ("meshlab.meshset", "MeshSet"),
    "run_filter_script": ("meshlab.meshset", "run_filter_script"),
    "filter_list": ("meshlab.meshset", "filter_list"),
    "print_filter_parameter_list": ("meshlab.meshset", "print_filter_parameter_list"),
    "read_ply_vertex_attributes": ("mesh.plyattr", "read_ply_vertex_attributes"),
    "load_mesh": ("mesh.io", "load_mesh"),
    "map_file": ("apps.pipeline", "map_file"),
}


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module 'meshlab_arap_sphere' has no attribute {name!r}")
    import importlib

    module, attribute = _LAZY[name]
    return getattr(importlib.import_module(f"{__name__}.{module}"), attribute)


__all__ = sorted(_LAZY) + ["__version__"]
