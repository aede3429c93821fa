"""The settings of ``arap-sphere collection`` and their defaults (standard library only: the
command line imports them for its help without numpy)."""
from __future__ import annotations

import dataclasses

from ..options import ICOSPHERE_DEFAULT_LEVEL

#: how models are aligned to the template; similarity by default (shape without size, as in
#: morphometrics; each mesh's size is kept as its scale and centroid size in collection.json)
ALIGNMENTS = ("similarity", "rigid")
DEFAULT_ALIGNMENT = "similarity"
#: how the spheres are put in correspondence after their rotation: a non-rigid registration on
#: the sphere (default: it meets the correspondence bars the rotation alone misses, with no
#: fold; docs/results.md) or the rotation alone
REGISTRATIONS = ("nonrigid", "rotation")
DEFAULT_REGISTRATION = "nonrigid"
#: spherical-harmonic degree of the descriptors (289 functions per coordinate)
DEFAULT_DEGREE = 16
#: principal modes written
DEFAULT_MODES = 5
MAPS, REMESHES, TEMPLATE, THUMBS = "maps", "remeshes", "template", "thumbnails"
SUMMARY = "collection.json"
OUTPUT_FILES = ("mean.ply", "correspondence.npy", "modes.npz", "harmonics.npz", SUMMARY)


@dataclasses.dataclass
class CollectionSettings:
    """Everything one collection needs (the command line's arguments, parsed).

    ``options``/``cleaning``: mapping and cleaning options given explicitly
    (the objective is 'sampling' unless given); ``template``: a mesh file,
    or None for the collection's mean.
    """

    indir: str
    outdir: str
    template: str | None = None
    level: int = ICOSPHERE_DEFAULT_LEVEL
    alignment: str = DEFAULT_ALIGNMENT
    registration: str = DEFAULT_REGISTRATION
    degree: int = DEFAULT_DEGREE
    modes: int = DEFAULT_MODES
    jobs: int = 1
    patterns: list | None = None
    resume: bool = False
    timeout: float | None = None
    max_memory_mb: int | None = None
    thumbnails: bool = False
    dask: str | None = None
    dask_local: int | None = None
    verbose: bool = False
    progress: bool = False
    options: dict = dataclasses.field(default_factory=dict)
    cleaning: dict = dataclasses.field(default_factory=dict)
