"""``arap-sphere remesh INPUT -o OUTPUT``: an icosphere pulled back through the sphere map."""
import argparse
import os

from ..errors import PathError
from ..options import (ICOSPHERE_DEFAULT_LEVEL, ICOSPHERE_MAX_LEVEL, OBJECTIVES, REMESH_OBJECTIVE,
                       REMESH_SNAP, MappingOptions)
from .common import EXIT_OK, OUTPUT_EXTENSIONS, check_writable_target, positive_int, prepare_kernels


def format_remesh_summary(name, report):
    """One stdout line summarising :func:`remesh_file`'s report."""
    hd, measures = report["hausdorff"], report["map"]
    made = f"{report['objective']} map" if report["objective"] else "given sphere"
    return (f"{name}: level {report['level']}, {report['vertices']} vertices, "
            f"{report['faces']} faces, closed genus {report['genus']}, Hausdorff RMS "
            f"{100 * hd['rms_rel']:.3f}% max {100 * hd['max_rel']:.3f}% of the bbox diagonal; "
            f"{made}: D_rigidity {measures['D_rigidity']:.4f}, stretch "
            f"{measures['stretch_L2']:.3f}; {report['timings']['total']:.1f} s")


def _level_type(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= value <= ICOSPHERE_MAX_LEVEL:
        raise argparse.ArgumentTypeError(f"must be in 0..{ICOSPHERE_MAX_LEVEL}, got {value}")
    return value


def add_remesh_parser(subparsers):
    """Register ``arap-sphere remesh`` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "remesh",
        help="resample a mesh onto icosphere connectivity through its sphere map",
        description="Map INPUT onto the sphere (or reuse --sphere), locate every vertex of an "
                    "icosphere in the spherical triangulation and place it on the surface. "
                    "OUTPUT has the icosphere's faces: closed, manifold, genus 0. Prints the "
                    "two-sided Hausdorff distance to INPUT (RMS and max, in percent of the bbox diagonal).")
    p.add_argument("input", metavar="INPUT", help="input mesh (any format pymeshlab reads)")
    p.add_argument("-o", "--output", metavar="OUTPUT", required=True,
                   help="remeshed output (.ply .obj .off .stl); never the input")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--level", type=_level_type, metavar="L",
                      help=f"icosphere level, 10*4^L+2 vertices (default {ICOSPHERE_DEFAULT_LEVEL}: 40962)")
    size.add_argument("--vertices", type=positive_int, metavar="N",
                      help="smallest icosphere level with at least N vertices")
    p.add_argument("--sphere", metavar="SPHERE",
                   help="reuse this sphere mesh (from `arap-sphere run`) of the same cleaned "
                        "input instead of computing the map")
    objective = next(s for s in MappingOptions.specs() if s.name == "objective")
    p.add_argument("--objective", choices=OBJECTIVES, default=REMESH_OBJECTIVE,
                   help=f"{objective.help}; only when the map is computed here "
                        f"(default: {REMESH_OBJECTIVE})")
    p.add_argument("--snap", action=argparse.BooleanOptionalAction, default=REMESH_SNAP,
                   help="move the samples nearest to the surface points the remesh would miss "
                        "most (tips, corners, bumps) onto them; --no-snap: the icosphere's "
                        "vertices exactly as pulled back (default: %(default)s)")
    p.add_argument("--report", metavar="REPORT.json", help="write a JSON report here")
    p.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    p.set_defaults(func=cmd_remesh)
    return p


def cmd_remesh(args, log):
    """Run ``arap-sphere remesh``; return the exit code (0)."""
    from ..apps.remesh import remesh_file
    from ..core.products.resample import icosphere_level_for

    if not os.path.isfile(args.input):
        raise PathError(f"input file not found: {args.input}")
    check_writable_target(args.output, "output", args.input, OUTPUT_EXTENSIONS)
    if args.sphere is not None and not os.path.isfile(args.sphere):
        raise PathError(f"sphere file not found: {args.sphere}")
    if args.report is not None:
        check_writable_target(args.report, "report", args.input)
    if args.level is not None:
        level = args.level
    elif args.vertices is not None:
        level = icosphere_level_for(args.vertices)
    else:
        level = ICOSPHERE_DEFAULT_LEVEL
    if args.sphere is None:
        prepare_kernels()
    report = remesh_file(args.input, args.output, level=level, sphere_path=args.sphere,
                         report_path=args.report, log=log, objective=args.objective,
                         snap=args.snap)
    print(format_remesh_summary(os.path.basename(args.input), report), flush=True)
    return EXIT_OK
