"""Typed exceptions raised by meshlab_arap_sphere.

Every error that reaches a user carries the measured fact in its message, e.g.
``GenusError("genus 4 (Euler characteristic -6): only genus-0 meshes can be
mapped to a sphere")``.  The command line prints ``error: <message>`` and exits
non-zero; it never shows a traceback for these.
"""


class ArapSphereError(Exception):
    """Base class of every error this package raises on purpose."""


class MeshInputError(ArapSphereError, ValueError):
    """The input file cannot be read as a triangle mesh (missing, empty, garbage)."""


class InvalidMeshError(ArapSphereError, ValueError):
    """The (V, F) arrays are not a closed, manifold, genus-0 triangle mesh."""


class EmptyMeshError(InvalidMeshError):
    """No vertices or no faces."""


class NotTriangulatedError(InvalidMeshError):
    """F is not an (m, 3) array of triangles."""


class NonFiniteVertexError(InvalidMeshError):
    """A vertex coordinate is NaN or infinite."""


class FaceIndexError(InvalidMeshError):
    """A face refers to a vertex index outside ``[0, n)`` or repeats an index."""


class UnreferencedVertexError(InvalidMeshError):
    """Some vertices are used by no face."""


class DegenerateFaceError(InvalidMeshError):
    """A face has zero area."""


class NotConnectedError(InvalidMeshError):
    """The mesh has more than one connected component."""


class OpenBoundaryError(InvalidMeshError):
    """The mesh has boundary edges (holes): it is not closed."""


class NonManifoldEdgeError(InvalidMeshError):
    """An edge is shared by more than two faces."""


class NonManifoldVertexError(InvalidMeshError):
    """A vertex's faces form more than one fan (a pinched vertex)."""


class InconsistentOrientationError(InvalidMeshError):
    """Neighbouring faces traverse their shared edge in the same direction."""


class GenusError(InvalidMeshError):
    """The Euler characteristic is not 2: the surface is not a topological sphere."""


class CleaningError(InvalidMeshError):
    """Cleaning could not turn the input into a valid closed genus-0 mesh."""


class HierarchyError(ArapSphereError):
    """A coarse-to-fine start or a fold re-embedding could not be built (the caller falls back)."""


class InitialMapError(ArapSphereError):
    """No initial map without flipped faces could be built.

    ``tutte_map`` is the Tutte map that was tried and failed ((n, 3) float64,
    with its folds), when one was, so that a fallback which repairs it need not
    build it again; else None.
    """

    def __init__(self, message, tutte_map=None):
        super().__init__(message)
        self.tutte_map = tutte_map


class HarmonicDegreeError(ArapSphereError, ValueError):
    """A spherical-harmonic degree the mesh cannot carry: below 0, or with as many
    coefficients per coordinate as vertices or more (the message gives both counts)."""


class CertificationError(ArapSphereError):
    """The computed map could not be certified (flips, degenerate faces, degree != 1)."""


class FilterScriptError(ArapSphereError, ValueError):
    """A filter script or filter call is refused: unsafe or malformed XML, an
    unknown filter or parameter, or a bad parameter value (the message names
    the script line), or a step that failed while the script ran."""


class PathError(ArapSphereError):
    """A path given on the command line is unusable (checked before any work; exit 1)."""


class BatchError(ArapSphereError):
    """The batch as a whole cannot run (bad INDIR/OUTDIR, OUTDIR locked, missing extra)."""


class SphereMismatchError(MeshInputError):
    """A sphere mesh given for reuse is not a map of the (cleaned) input."""


class MissingDependencyError(ArapSphereError):
    """An optional dependency (e.g. matplotlib for pictures) is not installed."""


class ThumbnailError(ArapSphereError):
    """A batch map succeeded but its ``--thumbnails`` render could not be written."""


class WorkerLostError(BatchError):
    """A batch worker process ended, did not start, or went past a time limit; the message is
    the failure reason of the input it was mapping (it never leaves the batch's job runner)."""
