"""``arap-sphere batch INDIR -o OUTDIR``: map every mesh in a folder tree (see
:mod:`meshlab_arap_sphere.apps.batch.runner`)."""
import sys

from ..apps.batch.files import THUMB_SIZE, THUMB_SUFFIX
from ..apps.batch.limits import default_rule
from ..apps.batch.scan import MESH_EXTENSIONS
from ..options import CleaningOptions, MappingOptions
from .common import (EXIT_INPUTS_FAILED, EXIT_OK, add_option_flags, given_options, positive_float,
                     positive_int, prepare_kernels)


def add_batch_parser(subparsers):
    """Register ``batch`` on the CLI's subparsers (same mapping options as ``run``)."""
    p = subparsers.add_parser(
        "batch",
        help="map every mesh in a folder tree (parallel, resumable, failure-isolated)",
        description="Walk INDIR recursively and map every mesh file, in worker processes that "
                    "are replaced when one crashes, times out or runs out of memory, "
                    "into OUTDIR (same tree): <name>.sphere.ply, <name>.report.json, "
                    "<name>.cleaned.ply when cleaning changed the mesh, and summary.csv/.json. "
                    f"Exit 0 if no input failed (rejected inputs are expected outcomes), "
                    f"{EXIT_INPUTS_FAILED} if some failed, 1 if the batch cannot run.")
    p.add_argument("indir", metavar="INDIR", help="folder of input meshes (searched recursively)")
    p.add_argument("-o", "--output", metavar="OUTDIR", required=True, dest="outdir",
                   help="output folder (created if missing; mirrors INDIR's tree)")
    p.add_argument("-j", "--jobs", type=positive_int, default=1, metavar="N",
                   help="meshes mapped at the same time (default 1)")
    p.add_argument("--pattern", action="append", metavar="GLOB",
                   help="only files matching GLOB (file name or path relative to INDIR; "
                        "repeatable). Default: " + " ".join(MESH_EXTENSIONS))
    p.add_argument("--resume", action="store_true",
                   help="skip inputs whose outputs are complete and valid (same options)")
    p.add_argument("--timeout", type=positive_float, metavar="SECONDS",
                   help="per-mesh time limit; the worker is killed and the input marked failed "
                        f"(default: {default_rule()}, far above what valid meshes take)")
    p.add_argument("--max-memory", type=positive_int, metavar="MB",
                   help="per-mesh address-space limit (RLIMIT_AS) of the worker process")
    p.add_argument("--strict", action="store_true",
                   help=f"rejected inputs also make the exit status {EXIT_INPUTS_FAILED}")
    p.add_argument("--thumbnails", action="store_true",
                   help=f"also write a {THUMB_SIZE[0]}x{THUMB_SIZE[1]} render (model | sphere, coloured "
                        f"by rigidity distortion) per mesh: <name>{THUMB_SUFFIX} (needs matplotlib)")
    p.add_argument("--script", metavar="PRESET.mlx",
                   help="map each mesh with this MeshLab filter script or preset")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--dask", metavar="ADDRESS",
                       help="send each mesh as a task to this dask.distributed scheduler "
                            "(workers must see INDIR and OUTDIR at the same paths)")
    where.add_argument("--dask-local", type=positive_int, metavar="N",
                       help="start a local dask cluster with N workers")
    add_option_flags(p, MappingOptions)
    add_option_flags(p, CleaningOptions)
    p.add_argument("-v", "--verbose", action="store_true",
                   help="one line per finished input on stderr; worker logs and tracebacks")
    p.set_defaults(func=cmd_batch)


def cmd_batch(args, log):
    """Run ``arap-sphere batch``; return the exit status (0, or EXIT_INPUTS_FAILED)."""
    from ..apps.batch.runner import BatchSettings, check_settings, run_batch

    settings = BatchSettings(
        indir=args.indir, outdir=args.outdir, jobs=args.jobs, patterns=args.pattern,
        resume=args.resume, timeout=args.timeout, max_memory_mb=args.max_memory,
        strict=args.strict, thumbnails=args.thumbnails, script=args.script, dask=args.dask,
        dask_local=args.dask_local, verbose=args.verbose,
        progress=sys.stderr.isatty() and not args.verbose,
        options=given_options(args, MappingOptions),
        cleaning=given_options(args, CleaningOptions))
    check_settings(settings)
    prepare_kernels(now=True)         # once here, not in every worker at the same time
    outcome = run_batch(settings, log)
    print(f"{outcome.total} inputs: {outcome.counts['ok']} ok ({outcome.resumed} already done), "
          f"{outcome.counts['rejected']} rejected, {outcome.counts['failed']} failed, "
          f"{outcome.skipped} skipped paths; {outcome.seconds:.1f} s; summary: {outcome.summary}",
          flush=True)
    if outcome.bad:
        what = "failed" if not args.strict else "failed or were rejected"
        print(f"error: {outcome.bad} of {outcome.total} inputs {what}", file=sys.stderr, flush=True)
        return EXIT_INPUTS_FAILED
    return EXIT_OK
