"""``arap-sphere script SCRIPT.mlx INPUT -o OUTPUT``: run a MeshLab filter script on one mesh."""
import os

from ..errors import PathError
from ..presets import PRESET_DIR, PRESETS, resolve_script
from .common import EXIT_OK, check_io_paths, prepare_kernels, same_path


def add_script_parser(subparsers):
    """Register ``arap-sphere script``."""
    p = subparsers.add_parser(
        "script",
        help="run a MeshLab .mlx filter script (native and spherical steps) on one mesh",
        description="Validate SCRIPT (refused before anything runs if unsafe, malformed or naming "
                    "an unknown filter or parameter), run it on INPUT and write the current layer "
                    "to OUTPUT: the certified sphere when the script maps one. Presets: "
                    + ", ".join(PRESETS) + f" in {PRESET_DIR}")
    p.add_argument("script", metavar="SCRIPT.mlx", help="filter script (or a preset's file name)")
    p.add_argument("input", metavar="INPUT", help="input mesh (any format pymeshlab reads)")
    p.add_argument("-o", "--output", metavar="OUTPUT", required=True,
                   help="output mesh (.ply .obj .off .stl); never the input")
    p.add_argument("--report", metavar="REPORT.json", help="JSON report: per-step results")
    p.add_argument("--cleaned", metavar="CLEANED",
                   help="also write the sphere's source layer (same faces and vertex order as OUTPUT)")
    p.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    p.set_defaults(func=cmd_script)


def cmd_script(args, log):
    """Run ``arap-sphere script``; see :func:`add_script_parser`.  Returns the exit code."""
    script = resolve_script(args.script)
    check_io_paths(args.input, args.output, args.cleaned, args.report)
    for target in (args.output, args.cleaned, args.report):
        if target is not None and os.path.exists(script) and same_path(target, script):
            raise PathError(f"{target} is the script file; refusing to overwrite it")

    from ..apps.script_runner import run_script_file

    prepare_kernels()
    report = run_script_file(script, args.input, args.output, report_path=args.report,
                             cleaned_path=args.cleaned, log=log)
    cert = report.get("certificate") or {}
    summary = f"{os.path.basename(args.input)}: {report['vertices']} vertices"
    if cert:
        summary += f", {cert.get('flipped')} flips, certified"
    print(summary + f" (script {os.path.basename(script)})", flush=True)
    return EXIT_OK
