"""meshlab-arap-sphere: as-rigid-as-possible spherical parametrization of
closed genus-zero triangle meshes (Wang, Liu, Liu), with certified
bijective output, for numpy arrays, pymeshlab and the command line.
"""

__version__ = "0.1.0"
