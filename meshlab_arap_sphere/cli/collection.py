"""``arap-sphere collection INDIR -o OUTDIR``: a folder of meshes in correspondence (see
:mod:`meshlab_arap_sphere.apps.collection`)."""
import argparse
import sys

from ..apps.batch.limits import default_rule
from ..apps.batch.scan import MESH_EXTENSIONS
from ..apps.collection_settings import (ALIGNMENTS, DEFAULT_ALIGNMENT, DEFAULT_DEGREE, DEFAULT_MODES,
                                        DEFAULT_REGISTRATION, REGISTRATIONS, CollectionSettings)
from ..options import (ICOSPHERE_DEFAULT_LEVEL, ICOSPHERE_MAX_LEVEL, REMESH_OBJECTIVE,
                       CleaningOptions, MappingOptions)
from .common import (EXIT_INPUTS_FAILED, EXIT_OK, add_option_flags, given_options, positive_float,
                     positive_int, prepare_kernels)


def _bounded_int(low, high):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be in {low}..{high}, got {value}")
        return value
    parse.__name__ = "int"
    return parse


def add_collection_parser(subparsers):
    """Register ``collection`` on the CLI's subparsers (mapping options as ``batch``)."""
    p = subparsers.add_parser(
        "collection",
        help="map a folder of meshes and put them in correspondence (one connectivity, mean, "
             "modes, harmonics)",
        description="Map every mesh below INDIR (as batch, into OUTDIR/maps, with the "
                    f"{REMESH_OBJECTIVE} objective unless --objective is given), turn every "
                    "sphere so that its remesh best matches the template's (a given mesh, or "
                    "the collection's mean by generalized Procrustes), and write into OUTDIR: "
                    "remeshes/ (one icosphere connectivity), mean.ply, correspondence.npy "
                    "(meshes x vertices x 3, aligned), modes.npz, harmonics.npz and "
                    "collection.json (residuals per mesh).")
    p.add_argument("indir", metavar="INDIR", help="folder of input meshes (searched recursively)")
    p.add_argument("-o", "--output", metavar="OUTDIR", required=True, dest="outdir",
                   help="output folder (created if missing); may not lie inside INDIR")
    p.add_argument("--template", metavar="MESH",
                   help="align to this mesh's remesh (default: the collection's mean)")
    p.add_argument("--level", type=_bounded_int(0, ICOSPHERE_MAX_LEVEL), metavar="L",
                   default=ICOSPHERE_DEFAULT_LEVEL,
                   help=f"icosphere level of the remeshes, 10*4^L+2 vertices (default "
                        f"{ICOSPHERE_DEFAULT_LEVEL}, as remesh)")
    p.add_argument("--align", choices=ALIGNMENTS, default=DEFAULT_ALIGNMENT,
                   help="models aligned with scale (similarity: shape without size; each "
                        "mesh's scale is in collection.json) or rigidly "
                        f"(default {DEFAULT_ALIGNMENT})")
    p.add_argument("--register", choices=REGISTRATIONS, default=DEFAULT_REGISTRATION,
                   help="after the rotation, register every sphere non-rigidly to the template "
                        "or mean (nonrigid: fold-free tangent displacements of the icosphere "
                        "samples; residuals in collection.json) or keep the rotation alone "
                        f"(default {DEFAULT_REGISTRATION})")
    p.add_argument("--degree", type=_bounded_int(0, 64), metavar="L", default=DEFAULT_DEGREE,
                   help=f"spherical-harmonic degree of the descriptors (default {DEFAULT_DEGREE})")
    p.add_argument("--modes", type=_bounded_int(0, 100), metavar="N", default=DEFAULT_MODES,
                   help=f"principal modes written (default {DEFAULT_MODES})")
    p.add_argument("-j", "--jobs", type=positive_int, default=1, metavar="N",
                   help="meshes mapped at the same time (default 1)")
    p.add_argument("--pattern", action="append", metavar="GLOB",
                   help="only files matching GLOB (repeatable). Default: " + " ".join(MESH_EXTENSIONS))
    p.add_argument("--resume", action="store_true",
                   help="keep the maps that are complete and valid (same options); the "
                        "alignment and its outputs are always made again")
    p.add_argument("--timeout", type=positive_float, metavar="SECONDS",
                   help=f"per-mesh time limit of the maps (default: {default_rule()})")
    p.add_argument("--max-memory", type=positive_int, metavar="MB",
                   help="per-mesh address-space limit (RLIMIT_AS) of the worker process")
    p.add_argument("--thumbnails", action="store_true",
                   help="also write thumbnails/<name>.png: the aligned remesh beside the mean, "
                        "coloured by their distance (needs matplotlib)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--dask", metavar="ADDRESS",
                       help="map each mesh as a task on this dask.distributed scheduler")
    where.add_argument("--dask-local", type=positive_int, metavar="N",
                       help="start a local dask cluster with N workers")
    add_option_flags(p, MappingOptions)
    add_option_flags(p, CleaningOptions)
    p.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    p.set_defaults(func=cmd_collection)


def cmd_collection(args, log):
    """Run ``arap-sphere collection``; return the exit status (0, or EXIT_INPUTS_FAILED when
    some input failed: the outputs are written without it)."""
    from ..apps.collection import check_collection, run_collection

    settings = CollectionSettings(
        indir=args.indir, outdir=args.outdir, template=args.template, level=args.level,
        alignment=args.align, registration=args.register, degree=args.degree, modes=args.modes, jobs=args.jobs,
        patterns=args.pattern, resume=args.resume, timeout=args.timeout,
        max_memory_mb=args.max_memory, thumbnails=args.thumbnails, dask=args.dask,
        dask_local=args.dask_local, verbose=args.verbose,
        progress=sys.stderr.isatty() and not args.verbose,
        options=given_options(args, MappingOptions), cleaning=given_options(args, CleaningOptions))
    check_collection(settings)
    prepare_kernels(now=True)
    summary = run_collection(settings, log)
    excluded = len(summary["excluded"])
    mean = summary["mean"]
    print(f"{summary['inputs']} inputs: {summary['aligned']} aligned, {excluded} left out; "
          f"{summary['vertices']} vertices each; {summary['alignment']} alignment to "
          f"{'the template' if summary['template'] else 'the mean'} in {summary['rounds']} "
          f"rounds, residual median {100 * summary['residual_median']:.2f}% of the diagonal; mean "
          + ("closed genus 0" if mean["closed"] else f"not valid ({mean['problem']})")
          + f"; {summary['timings']['total']:.1f} s; summary: {args.outdir}/collection.json",
          flush=True)
    failed = [e for e in summary["excluded"] if e["status"] == "failed"]
    if failed:                  # as batch: a crash or a map not certified is not an expected outcome
        print(f"error: {len(failed)} of {summary['inputs']} inputs failed and were left out "
              f"(see {args.outdir}/maps/summary.csv)", file=sys.stderr, flush=True)
        return EXIT_INPUTS_FAILED
    return EXIT_OK
