"""``arap-sphere run INPUT -o OUTPUT``: map one mesh file onto a sphere."""
import os

from ..errors import CertificationError, PathError
from ..options import CleaningOptions, MappingOptions
from .common import (EXIT_OK, OUTPUT_EXTENSIONS, add_option_flags, check_io_paths,
                     check_writable_target, format_summary, given_options, is_certified,
                     prepare_kernels)


def add_run_parser(subparsers):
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
    add_option_flags(p, MappingOptions)
    add_option_flags(p, CleaningOptions)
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
    p.set_defaults(func=cmd_run)


def cmd_run(args, log):
    check_io_paths(args.input, args.output, args.cleaned, args.report)
    if args.texture is not None and args.uv is None:
        raise PathError("--texture needs --uv")
    if args.uv is not None:
        check_writable_target(args.uv, "uv mesh", args.input, (".obj",))
    if args.plots is not None:
        for suffix in (".energy.png", ".distortion.png"):
            check_writable_target(args.plots + suffix, "plot", args.input, (".png",))
        from ..apps.render import require_matplotlib
        require_matplotlib()                        # fail before mapping, not after

    from ..apps.pipeline import map_file

    prepare_kernels()
    report = map_file(args.input, args.output, report_path=args.report,
                      cleaned_path=args.cleaned, log=log, uv_path=args.uv, texture=args.texture,
                      plots_prefix=args.plots,
                      cleaning=CleaningOptions(**given_options(args, CleaningOptions)),
                      **given_options(args, MappingOptions))
    if not is_certified(report):
        # map_file raises CertificationError instead; never report success here.
        raise CertificationError(
            f"map_file returned an uncertified map for {args.input}: "
            f"{report.get('certificate', 'no certificate in the report')}")
    print(format_summary(os.path.basename(args.input), report), flush=True)
    return EXIT_OK
