"""The MeshLab filter-script presets: the repository's top-level ``filters/``, the one copy.

``setup.py`` installs that folder as the package data ``meshlab_arap_sphere/filters``;
in a checkout (or an editable install) the presets are read from ``filters/``
beside the package. Standard library only: the command line names them in its help.
"""
import os

#: preset file names, usable wherever a script is taken
PRESETS = ("sphere_full_chain.mlx", "sphere_raw_scan.mlx", "clean_only.mlx")
_PACKAGE = os.path.dirname(os.path.abspath(__file__))
#: the installed package data, else the checkout's top-level folder
PRESET_DIR = next((d for d in (os.path.join(_PACKAGE, "filters"),
                               os.path.join(os.path.dirname(_PACKAGE), "filters"))
                   if os.path.isdir(d)), os.path.join(_PACKAGE, "filters"))


def preset_path(name):
    """Absolute path of a preset shipped with the package (e.g. 'sphere_raw_scan.mlx')."""
    return os.path.join(PRESET_DIR, name)


def resolve_script(script):
    """``script`` itself, or the shipped preset when it is a bare preset name and no such file exists."""
    if not os.path.exists(script) and os.path.dirname(script) == "" \
            and os.path.exists(preset_path(script)):
        return preset_path(script)
    return script
