"""Every mapping and cleaning option with its default, range and help: the one source.

:class:`MappingOptions` (the chain of :func:`~meshlab_arap_sphere.parametrize`)
and :class:`CleaningOptions` (the cleaning of the file pipeline and of the
plugin's cleaning filter) are frozen dataclasses whose fields carry their
help and limits as metadata.  The API, the plugin's filter parameters
(``print_filter_parameter_list``), the command line flags (``--help``) and
batch all derive from :func:`option_specs` of these two classes, so a default
or a limit is written once, here.

Standard library only: the command line imports this module before numpy.
"""
from __future__ import annotations

import dataclasses
import math

#: initial maps a user can ask for ('auto': the package picks, see parametrize)
INIT_METHODS = ("auto", "progressive", "conformal", "tutte", "harmonic")
#: 'certified': the flip-free loop; 'paper': the paper's plain loop, then flip repair
MODES = ("certified", "paper")
#: the written sphere's rotation: 'model' (turned to face like the model), 'start' (the start's)
FRAMES = ("model", "start")
#: what the polish lowers: 'rigidity' (the paper's measures), 'sampling' (what a remesh needs)
OBJECTIVES = ("rigidity", "sampling")
#: the objective of ``arap-sphere remesh`` and the remesh filter when they map the mesh themselves
REMESH_OBJECTIVE = "sampling"
#: whether ``arap-sphere remesh`` and the remesh filter snap samples onto the surface vertices
#: the remesh would miss most (core/products/snapping.py; collections do not: their samples are
#: placed by the registration)
REMESH_SNAP = True
#: what 'sampling' adds to the polish's weights: w_area, and w_stretch of the inverse map's
#: squared stretch (to SAMPLING_STRETCH_POWER), both measured against a curvature-driven
#: density and metric (core/solve/sampling.py; docs/results.md, the sampling objective)
SAMPLING_AREA_WEIGHT = 0.07
SAMPLING_STRETCH_WEIGHT = 0.06
#: the stretch term sums each face's squared stretch to this power: above 1 it weighs the
#: worst-stretched faces, where a remesh's triangles are longest, more than the L2 sum; 2 made
#: the maps of one shape depend on its triangulation (docs/results.md, "Snapping")
SAMPLING_STRETCH_POWER = 1.5


@dataclasses.dataclass(frozen=True)
class OptionSpec:
    """One option: name, kind, default, one-line help and limits.

    ``kind`` is 'bool', 'int', 'float', 'enum' (``choices``) or 'str'.  ``min_open`` /
    ``max_open`` make the bounds exclusive.  ``cli`` / ``plugin`` say whether
    the command line and the pymeshlab filters expose it.
    """

    name: str
    kind: str
    default: object
    help: str
    choices: tuple = ()
    minimum: float | None = None
    maximum: float | None = None
    min_open: bool = False
    max_open: bool = False
    metavar: str | None = None
    cli: bool = True
    plugin: bool = True

    @property
    def flag(self):
        """The command line flag, e.g. ``--max-iterations``."""
        return "--" + self.name.replace("_", "-")

    def range_text(self):
        """The limits in words, e.g. 'in [0, 1)', '> 0', '>= 1' ('' when unbounded)."""
        low, high = self.minimum, self.maximum
        if low is not None and high is not None:
            return (f"in {'(' if self.min_open else '['}{low:g}, {high:g}"
                    f"{')' if self.max_open else ']'}")
        if low is not None:
            return f"{'>' if self.min_open else '>='} {low:g}"
        if high is not None:
            return f"{'<' if self.max_open else '<='} {high:g}"
        return ""

    def check(self, value):
        """``value`` in canonical form; ValueError (naming the option and the limit) if bad."""
        def bad(what):
            return ValueError(f"{self.name} must be {what}, got {value!r}")

        if self.kind == "bool":
            if value not in (True, False):
                raise bad("True or False")
            return bool(value)
        if self.kind in ("enum", "str"):
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise bad("one of " + ", ".join(self.choices) if self.choices else "a string")
            return value
        if isinstance(value, bool):
            raise bad("a number")
        try:
            number = int(value) if self.kind == "int" else float(value)
        except (TypeError, ValueError):
            raise bad("an integer" if self.kind == "int" else "a number") from None
        if self.kind == "int" and number != value:
            raise bad("an integer")
        if not math.isfinite(number) or not self._within(number):
            raise bad(("finite and " if self.kind == "float" else "") + (self.range_text() or "finite"))
        return number

    def _within(self, number):
        low, high = self.minimum, self.maximum
        if low is not None and (number <= low if self.min_open else number < low):
            return False
        return not (high is not None and (number >= high if self.max_open else number > high))


def option(default, help, **limits):
    """A dataclass field whose metadata describes the option (see :class:`OptionSpec`)."""
    kind = limits.pop("kind", None) or {bool: "bool", int: "int", float: "float",
                                        str: "enum" if "choices" in limits else "str"}[type(default)]
    return dataclasses.field(default=default, metadata=dict(limits, kind=kind, help=help))


def option_specs(options_class):
    """The :class:`OptionSpec` of every field of ``options_class``, in declaration order."""
    return tuple(OptionSpec(name=f.name, default=f.default, **f.metadata)
                 for f in dataclasses.fields(options_class))


class _Options:
    """Shared behaviour: every value is checked on construction."""

    @classmethod
    def specs(cls):
        """The :class:`OptionSpec` of every field (see :func:`option_specs`)."""
        return option_specs(cls)

    def __post_init__(self):
        for spec in option_specs(type(self)):
            object.__setattr__(self, spec.name, spec.check(getattr(self, spec.name)))

    @classmethod
    def merged(cls, options=None, **values):
        """``options`` (or the defaults) with ``values`` replacing some fields.

        Raises
        ------
        ValueError
            An unknown name or a value outside its limits.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown option {unknown[0]!r}; options are {', '.join(sorted(names))}")
        base = cls() if options is None else options
        return dataclasses.replace(base, **values) if values else base

    def as_dict(self):
        """Plain dict of the fields (JSON serialisable)."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class MappingOptions(_Options):
    """How a mesh is mapped: start, solver, polish (see :func:`~meshlab_arap_sphere.parametrize`)."""

    init: str = option(
        "auto", "start map: progressive (coarse to fine, every level certified; auto from 2500 "
        "faces, the Tutte map under; the harmonic map where the coarse-to-fine one is poor), or "
        "the conformal, tutte or harmonic map of the whole mesh; a start that fails falls back "
        "to the others", choices=INIT_METHODS)
    mode: str = option(
        "certified", "certified: the flip-free loop; paper: the paper's plain loop, then flip repair",
        choices=MODES)
    max_iterations: int = option(
        300, "maximum ARAP local/global iterations", minimum=1, metavar="N")
    tolerance: float = option(
        1e-4, "relative energy change at which an ARAP stage stops", minimum=0.0, metavar="T")
    similarity: float = option(
        0.0, "weight of the as-similar-as-possible term blended into the energy "
        "(0: the paper's energy; about 0.5 lowers the angle distortion)",
        minimum=0.0, maximum=1.0, max_open=True, metavar="BETA")
    frame: str = option(
        "model", "the sphere's rotation: model (turned to face like the model, by the rotation "
        "that best aligns its points with the model's directions from its centre: one shape "
        "gives one sphere whatever its placement, vertex order or triangulation) or start (as "
        "the start map left it)", choices=FRAMES)
    unit_sphere: bool = option(
        False, "map onto the unit sphere instead of the sphere of optimal radius", plugin=False)
    objective: str = option(
        "rigidity", "what the polish lowers: rigidity (the paper's D_rigidity with the weights "
        "below) or sampling (for remeshing: also the inverse map's stretch and the area, against "
        "a density that grows with the curvature, so a pulled-back icosphere samples every part "
        "well; a little more D_rigidity)", choices=OBJECTIVES)
    polish: bool = option(
        True, "finish by lowering D_rigidity + w_angle D_angle + w_area D_area (the paper's "
        "measures) through certified maps only; off: the ARAP loop's own map")
    polish_angle_weight: float = option(
        0.3, "weight w_angle of D_angle in the polish", minimum=0.0, metavar="W")
    polish_area_weight: float = option(
        0.02, "weight w_area of D_area in the polish, its barrier against squeezed faces",
        minimum=0.0, min_open=True, metavar="W")


@dataclasses.dataclass(frozen=True)
class CleaningOptions(_Options):
    """How far cleaning may go to make a dirty mesh closed and genus 0."""

    max_hole_edges: int = option(
        100, "cleaning closes holes of at most N boundary edges; a mesh with a larger hole is "
        "refused", minimum=0, metavar="N")
    max_hole_size: float = option(
        1.0, "cleaning closes holes whose boundary is at most K x sqrt(surface area) long; a "
        "mesh with a longer hole is refused", minimum=0.0, metavar="K")
    debris_fraction: float = option(
        0.01, "components under this share of the faces and of the area are removed",
        minimum=0.0, maximum=1.0, cli=False)

#: icosphere level of ``arap-sphere remesh`` and the remesh filter (40962 vertices)
ICOSPHERE_DEFAULT_LEVEL = 6
#: largest icosphere level accepted (10 * 4**9 + 2 = 2.6 M vertices)
ICOSPHERE_MAX_LEVEL = 9
