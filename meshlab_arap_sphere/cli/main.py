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
5    batch: some inputs failed
130  interrupted (Ctrl-C)

Errors are one line on stderr, ``error: <message>``; a traceback is printed only
with ``-v`` and only for internal errors.  Nothing heavy is imported until a
subcommand runs (no numpy, no pymeshlab), so ``arap-sphere --help`` is fast.
Each subcommand is a module of its own (:mod:`.run`, :mod:`.script`,
:mod:`.batch`, :mod:`.remesh`, :mod:`.render`) with an ``add_<name>_parser``
and a ``cmd_<name>(args, log) -> exit code``.
"""
import argparse
import atexit
import os
import sys
import warnings

from .. import __version__
from ..apps.heap import steady_heap
from ..errors import ArapSphereError, CertificationError
from .batch import add_batch_parser
from .collection import add_collection_parser
from .common import (EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_NOT_CERTIFIED, EXIT_REJECTED, EXIT_USAGE,
                     make_log, one_line, print_error)
from .remesh import add_remesh_parser
from .render import add_render_parser
from .run import add_run_parser
from .script import add_script_parser

_SUBCOMMANDS = (add_run_parser, add_batch_parser, add_script_parser, add_remesh_parser,
                add_render_parser, add_collection_parser)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors: ``error: ...; try 'arap-sphere run --help'``."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"error: {one_line(message)}; try '{self.prog} --help'\n")


def build_parser():
    parser = _Parser(
        prog="arap-sphere",
        description="As-rigid-as-possible spherical parametrization of closed genus-0 "
                    "triangle meshes, with a certified bijective result.",
        epilog="exit codes: 0 certified map written, 1 input rejected, 2 usage error, "
               "3 not certified, 4 internal error, 5 batch inputs failed, 130 interrupted",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in _SUBCOMMANDS:
        add(subparsers)
    return parser


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {one_line(str(message))}", file=sys.stderr, flush=True)


def main(argv=None):
    """Run the command line; return the exit code (see the module docstring)."""
    args = build_parser().parse_args(argv)  # exits 2 on usage errors, 0 on --help/--version
    steady_heap()                           # this process is ours: keep what the map frees
    verbose = getattr(args, "verbose", False)
    log = make_log(verbose)
    warnings.showwarning = _one_line_warning     # "works but suspicious": one line, no source
    try:
        return args.func(args, log)
    except KeyboardInterrupt:
        print_error("interrupted")
        return EXIT_INTERRUPTED
    except CertificationError as exc:
        print_error(exc)
        return EXIT_NOT_CERTIFIED
    except ArapSphereError as exc:
        print_error(exc)
        return EXIT_REJECTED
    except Exception as exc:  # a bug: say so, in one line, traceback only with -v
        if verbose:
            import traceback
            traceback.print_exc(file=sys.stderr)
        print_error(f"internal error: {type(exc).__name__}: {exc} (run with -v for a traceback)")
        return EXIT_INTERNAL


def console_main():
    """The ``arap-sphere`` command: :func:`main`, then a quick exit.

    Python's own finalisation after a map (tearing down pymeshlab's plugins,
    numba and LLVM) takes 0.3-0.4 s for nothing: every output is written and
    closed by then.  So the exit handlers run and the streams are flushed, as
    at a normal exit, and the process then ends at once (``os._exit``).
    """
    code = main()
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None:            # not CPython: the normal exit
        sys.exit(code)
    run_exit_handlers()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):        # a closed pipe: nothing more to say
            pass
    os._exit(code)


if __name__ == "__main__":
    console_main()
