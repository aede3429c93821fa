"""Command line interface: ``arap-sphere`` (also ``python -m meshlab_arap_sphere``).

Examples
--------
Map one closed genus-0 mesh onto a sphere and write a JSON report::

    arap-sphere run samples/fish.obj -o fish.sphere.ply --report fish.report.json

Keep the cleaned input, whose vertices correspond one to one (same order) to
the vertices of the output sphere mesh::

    arap-sphere run dirty.obj -o dirty.sphere.ply --cleaned dirty.cleaned.ply

Exit codes
----------
0    a certified map was written to OUTPUT
1    the input was rejected (any ArapSphereError except CertificationError)
2    usage error (bad option or argument; argparse)
3    the map could not be certified (CertificationError)
4    unexpected internal error (a bug: please report it, with the -v traceback)
130  interrupted (Ctrl-C)

Errors are one line on stderr, ``error: <message>``; a traceback is printed only
with ``-v`` and only for internal errors.  This module imports nothing heavy at
import time (no numpy, no pymeshlab), so ``arap-sphere --help`` is fast; the
pipeline is imported when a subcommand runs.
"""
import argparse
import os
import sys
import time

from meshlab_arap_sphere import __version__
from meshlab_arap_sphere.errors import ArapSphereError, CertificationError

EXIT_OK = 0
EXIT_REJECTED = 1
EXIT_USAGE = 2
EXIT_NOT_CERTIFIED = 3
EXIT_INTERNAL = 4
EXIT_INTERRUPTED = 130

#: Output formats pymeshlab writes as triangle meshes (matched case-insensitively).
OUTPUT_EXTENSIONS = (".ply", ".obj", ".off", ".stl")
INIT_METHODS = ("auto", "tutte", "conformal", "harmonic")


class PathError(ArapSphereError):
    """A path given on the command line is unusable (checked before any work; exit 1)."""


# --------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------

def _one_line(text):
    """Collapse a message onto one line (some library messages contain newlines)."""
    return " ".join(str(text).split())


def _error(message):
    print(f"error: {_one_line(message)}", file=sys.stderr, flush=True)


def _make_log(verbose):
    """Return ``log(str)``: timestamped progress lines on stderr, only if verbose."""
    start = time.perf_counter()

    def log(message):
        if verbose:
            print(f"[{time.perf_counter() - start:7.2f} s] {message}", file=sys.stderr, flush=True)

    return log


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _nonnegative_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _unit_interval(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return value


def _same_path(a, b):
    """True if paths a and b name the same file (also through symlinks/hardlinks)."""
    if os.path.exists(a) and os.path.exists(b):
        return os.path.samefile(a, b)
    return os.path.normcase(os.path.realpath(a)) == os.path.normcase(os.path.realpath(b))


def _check_writable_target(path, what, input_path, extensions=None):
    """Refuse an output path that would overwrite the input or cannot be written."""
    if extensions is not None:
        ext = os.path.splitext(path)[1].lower()
        if ext not in extensions:
            raise PathError(
                f"{what} {path}: unsupported extension {ext or '(none)'!r}; "
                f"use one of {', '.join(extensions)}")
    if _same_path(path, input_path):
        raise PathError(f"{what} {path} is the input file; refusing to overwrite the input")
    if os.path.isdir(path):
        raise PathError(f"{what} {path} is a directory")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise PathError(f"{what} directory does not exist: {directory}")


def _get(mapping, *keys, default=None):
    """``mapping[k0][k1]...`` or default if any level is missing."""
    for key in keys:
        if not isinstance(mapping, dict) or key not in mapping:
            return default
        mapping = mapping[key]
    return mapping


def format_summary(name, report):
    """One stdout line summarising a report dict from ``pipeline.map_file``.

    Fields missing from the report are left out rather than guessed.
    """
    parts = []
    n = _get(report, "vertices")
    if n is None:
        n = _get(report, "certificate", "vertices")
    if n is not None:
        parts.append(f"{n} vertices")
    radius = _get(report, "radius")
    if radius is not None:
        parts.append(f"radius {radius:.4g}")
    for key, fmt in (("D_rigidity", ".4f"), ("D_angle", ".2f"), ("D_area", ".2f")):
        value = _get(report, "metrics", key)
        if value is not None:
            parts.append(f"{key} {value:{fmt}}")
    flips = _get(report, "certificate", "flipped")
    if flips is not None:
        parts.append(f"{flips} flips")
    parts.append("certified" if _get(report, "certificate", "certified") else "NOT certified")
    total = _get(report, "timings", "total")
    if total is not None:
        parts.append(f"{total:.1f} s")
    return f"{name}: " + ", ".join(parts)


# --------------------------------------------------------------------------
# subcommand: run
# --------------------------------------------------------------------------

def _hierarchy_setting(text):
    value = text.strip().lower()
    if value in ("auto", "off"):
        return value
    try:
        levels = int(value)
    except ValueError:
        levels = 0
    if levels < 1:
        raise argparse.ArgumentTypeError(f"expected auto, off or a number of levels >= 1, got {text!r}")
    return levels


def add_mapping_options(p):
    """The mapping options shared by ``run`` and ``batch`` (map_file's keywords)."""
    p.add_argument("--init", choices=INIT_METHODS, default="auto",
                   help="initial map (default: auto)")
    p.add_argument("--unit-sphere", action="store_true",
                   help="map onto the unit sphere instead of the sphere of optimal radius")
    p.add_argument("--max-iterations", type=_positive_int, metavar="N",
                   help="maximum ARAP iterations (default: the pipeline's)")
    p.add_argument("--tolerance", type=_positive_float, metavar="T",
                   help="relative energy change at which ARAP stops (default: the pipeline's)")
    p.add_argument("--similarity", type=_unit_interval, metavar="BETA",
                   help="blend weight of the as-similar-as-possible term, 0 <= BETA < 1 "
                        "(default 0: the paper's energy; ~0.5 lowers angle distortion)")
    p.add_argument("--mode", choices=("certified", "paper"),
                   help="certified (default): flip-free loop; paper: the paper's plain loop, "
                        "then flip repair")
    p.add_argument("--polish", choices=("on", "off"),
                   help="on (default): finish by lowering D_rigidity + W_ANGLE D_angle + "
                        "W_AREA D_area, the paper's measures, through certified maps only; "
                        "off: write the ARAP loop's own map")
    p.add_argument("--polish-angle-weight", type=_nonnegative_float, metavar="W_ANGLE",
                   help="weight of D_angle in the polish (default 0.3)")
    p.add_argument("--polish-area-weight", type=_positive_float, metavar="W_AREA",
                   help="weight of D_area in the polish, its barrier against squeezed faces "
                        "(default 0.02)")
    p.add_argument("--hierarchy", type=_hierarchy_setting, metavar="auto|off|LEVELS",
                   help="coarse-to-fine start: map a decimated copy first and carry the map up. "
                        "auto (default): 2 levels for 5k to 200k vertices when the initial map crushes "
                        ">= 2%% of the area; off; or a number of levels")


def polish_options(args):
    """map_file keywords for the --polish* options that were given."""
    options = {}
    if args.polish is not None:
        options["polish"] = args.polish == "on"
    if args.polish_angle_weight is not None:
        options["polish_angle_weight"] = args.polish_angle_weight
    if args.polish_area_weight is not None:
        options["polish_area_weight"] = args.polish_area_weight
    return options


def _add_run_parser(subparsers):
    p = subparsers.add_parser(
        "run",
        help="map one closed genus-0 triangle mesh onto a sphere",
        description="Clean INPUT, build an initial spherical map, optimise it as rigidly as "
                    "possible, repair flipped faces, certify the result and write it to OUTPUT. "
                    "OUTPUT's vertices are in the order of the cleaned mesh (see --cleaned).")
    p.add_argument("input", metavar="INPUT", help="input mesh (any format pymeshlab reads)")
    p.add_argument("-o", "--output", metavar="OUTPUT", required=True,
                   help=f"output sphere mesh ({' '.join(OUTPUT_EXTENSIONS)}); never the input")
    p.add_argument("--report", metavar="REPORT.json",
                   help="write the full JSON report (certificate, metrics, timings) here")
    p.add_argument("--cleaned", metavar="CLEANED",
                   help="write the cleaned input mesh here; its vertices correspond one to one to "
                        "OUTPUT's. Needed whenever cleaning or re-orientation changed the input")
    add_mapping_options(p)
    p.add_argument("--uv", metavar="UV.obj",
                   help="also write the cleaned mesh as .obj with longitude/latitude wedge "
                        "texture coordinates of the map")
    p.add_argument("--texture", choices=("checker",),
                   help="with --uv: write a checkerboard PNG referenced by the .obj's material")
    p.add_argument("--plots", metavar="PREFIX",
                   help="write PREFIX.energy.png (energy per iteration) and "
                        "PREFIX.distortion.png (per-face distortion histogram); needs matplotlib")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="progress on stderr; traceback on internal errors")
    p.set_defaults(func=_cmd_run)


def check_io_paths(input_path, output, cleaned=None, report=None):
    """Refuse, before any work, paths that would fail late or overwrite the input.

    INPUT must be an existing file; OUTPUT (and CLEANED) need a mesh extension
    pymeshlab writes, an existing directory, and must differ from INPUT and
    from each other; REPORT must not be one of the mesh files.
    """
    if not os.path.exists(input_path):
        raise PathError(f"input file not found: {input_path}")
    if not os.path.isfile(input_path):
        raise PathError(f"input is not a file: {input_path}")
    _check_writable_target(output, "output", input_path, OUTPUT_EXTENSIONS)
    if cleaned is not None:
        _check_writable_target(cleaned, "cleaned mesh", input_path, OUTPUT_EXTENSIONS)
        if _same_path(cleaned, output):
            raise PathError(f"--cleaned and -o are the same file: {output}")
    if report is not None:
        _check_writable_target(report, "report", input_path)
        for other in (output, cleaned):
            if other is not None and _same_path(report, other):
                raise PathError(f"--report would overwrite the mesh file {other}")


def _cmd_run(args, log):
    check_io_paths(args.input, args.output, args.cleaned, args.report)

    if args.texture is not None and args.uv is None:
        raise PathError("--texture needs --uv")
    if args.uv is not None:
        _check_writable_target(args.uv, "uv mesh", args.input, (".obj",))
    if args.plots is not None:
        from meshlab_arap_sphere.render import _matplotlib
        _matplotlib()                               # fail before mapping, not after

    from meshlab_arap_sphere.pipeline import map_file

    options = {}  # not given on the command line: let map_file use its own defaults
    if args.max_iterations is not None:
        options["max_iterations"] = args.max_iterations
    if args.tolerance is not None:
        options["tolerance"] = args.tolerance
    if args.similarity is not None:
        options["similarity"] = args.similarity
    if args.mode is not None:
        options["mode"] = args.mode
    if args.hierarchy is not None:
        options["hierarchy"] = args.hierarchy
    options.update(polish_options(args))
    report = map_file(args.input, args.output, init=args.init, report_path=args.report,
                      cleaned_path=args.cleaned, unit_sphere=args.unit_sphere, log=log,
                      uv_path=args.uv, texture=args.texture, plots_prefix=args.plots,
                      **options)
    if not _get(report, "certificate", "certified", default=False):  # also numpy bools
        # map_file should raise CertificationError instead; never report success here.
        raise CertificationError(
            f"map_file returned an uncertified map for {args.input}: "
            f"{_get(report, 'certificate', default='no certificate in the report')}")
    print(format_summary(os.path.basename(args.input), report), flush=True)
    return EXIT_OK


# --------------------------------------------------------------------------
# The other subcommands (script, batch, remesh, render) live in their own
# modules.  Each has an ``_add_<name>_parser(subparsers)`` that calls
# ``set_defaults(func=_cmd_<name>)`` and an entry in _SUBCOMMANDS below; a
# ``_cmd_<name>(args, log) -> int`` raises ArapSphereError (e.g. PathError) for bad
# input and lets main() turn exceptions into exit codes.
# --------------------------------------------------------------------------
from meshlab_arap_sphere.batch import add_batch_parser as _add_batch_parser  # noqa: E402

def _add_script_parser(subparsers):
    from meshlab_arap_sphere.filterscript import add_script_parser  # stdlib-only at import
    add_script_parser(subparsers)


from meshlab_arap_sphere.remesh import add_remesh_parser as _add_remesh_parser  # noqa: E402  stdlib-only at import
from meshlab_arap_sphere.render import add_render_parser as _add_render_parser  # noqa: E402  stdlib-only at import
_SUBCOMMANDS = (_add_run_parser, _add_batch_parser, _add_script_parser, _add_remesh_parser,
                _add_render_parser)


def build_parser():
    parser = argparse.ArgumentParser(
        prog="arap-sphere",
        description="As-rigid-as-possible spherical parametrization of closed genus-0 "
                    "triangle meshes, with a certified bijective result.",
        epilog="exit codes: 0 certified map written, 1 input rejected, 2 usage error, "
               "3 not certified, 4 internal error, 130 interrupted",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in _SUBCOMMANDS:
        add(subparsers)
    return parser


def main(argv=None):
    """Run the command line; return the exit code (see the module docstring)."""
    args = build_parser().parse_args(argv)  # exits 2 on usage errors, 0 on --help/--version
    verbose = getattr(args, "verbose", False)
    log = _make_log(verbose)
    import warnings

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        print(f"warning: {_one_line(str(message))}", file=sys.stderr, flush=True)

    warnings.showwarning = one_line_warning     # "works but suspicious": one line, no source
    try:
        return args.func(args, log)
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_INTERRUPTED
    except CertificationError as exc:
        _error(exc)
        return EXIT_NOT_CERTIFIED
    except ArapSphereError as exc:
        _error(exc)
        return EXIT_REJECTED
    except Exception as exc:  # a bug: say so, in one line, traceback only with -v
        if verbose:
            import traceback
            traceback.print_exc(file=sys.stderr)
        _error(f"internal error: {type(exc).__name__}: {exc} (run with -v for a traceback)")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
