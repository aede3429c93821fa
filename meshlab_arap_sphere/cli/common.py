"""What every subcommand shares: exit codes, argument types, path checks, the option flags.

The mapping option flags (``--init``, ``--max-iterations``, ...) are made
from :mod:`meshlab_arap_sphere.options` (:func:`add_option_flags`), so
their defaults, limits and help are those of the API and the plugin.
Standard library only at import time: ``arap-sphere --help`` stays fast.
"""
import argparse
import os
import sys
import time

from ..errors import PathError

EXIT_OK = 0
EXIT_REJECTED = 1
EXIT_USAGE = 2
EXIT_NOT_CERTIFIED = 3
EXIT_INTERNAL = 4
#: ``batch``: at least one input failed (or, with --strict, was rejected)
EXIT_INPUTS_FAILED = 5
EXIT_INTERRUPTED = 130

#: Output formats pymeshlab writes as triangle meshes (matched case-insensitively).
OUTPUT_EXTENSIONS = (".ply", ".obj", ".off", ".stl")


def one_line(text):
    """Collapse a message onto one line (some library messages contain newlines)."""
    return " ".join(str(text).split())


def print_error(message):
    print(f"error: {one_line(message)}", file=sys.stderr, flush=True)


def make_log(verbose):
    """Return ``log(str)``: timestamped progress lines on stderr, only if verbose."""
    start = time.perf_counter()

    def log(message):
        if verbose:
            print(f"[{time.perf_counter() - start:7.2f} s] {message}", file=sys.stderr, flush=True)

    return log


def _compile_kernels_if_needed():
    from ..core.compiled.warmup import kernels_ready, warm_up

    if not kernels_ready():
        print("compiling the numba kernels (first run after installing only, about 20 s)",
              file=sys.stderr, flush=True)
        warm_up()


def prepare_kernels(now=False):
    """Compile the numba kernels if this is the first run after installing, and say so.

    That happens before the first mesh that uses them is mapped (small meshes are
    mapped without numba, :mod:`..core.compiled.jit`); ``now``: here (before a batch starts its
    workers, so that they do not all compile at once).
    """
    from ..core.compiled import jit

    jit.on_first_compiled_use(_compile_kernels_if_needed)
    if now:
        jit.prepare()


# --------------------------------------------------------------------------
# argument types


def positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _option_type(spec):
    """argparse type for an option: parse the text, then the option's own check."""
    def parse(text):
        try:
            if spec.kind == "int":
                value = int(text)
            elif spec.kind == "float":
                value = float(text)
            else:
                value = text
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"not {'an integer' if spec.kind == 'int' else 'a number'}: {text!r}") from None
        try:
            return spec.check(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace(f"{spec.name} must be", "must be")) from None
    parse.__name__ = spec.kind
    return parse


def _flag_help(spec):
    if spec.kind == "bool":
        default = "on" if spec.default else "off"
    else:
        default = spec.default
    limits = spec.range_text()
    return (spec.help + (f"; {limits}" if limits else "")
            + f" (default: {default})").replace("%", "%%")


def add_option_flags(parser, options_class):
    """Add a flag for every option of ``options_class`` the command line exposes.

    Every flag's argparse default is None (not given), so the options object
    keeps its own default; a bool option that is off by default is a switch
    (``--unit-sphere``), one that is on is ``--polish on|off``.
    """
    for spec in options_class.specs():
        if not spec.cli:
            continue
        if spec.kind == "bool" and not spec.default:
            parser.add_argument(spec.flag, action="store_const", const=True, default=None,
                                help=spec.help)
        elif spec.kind == "bool":
            parser.add_argument(spec.flag, choices=("on", "off"), default=None, help=_flag_help(spec))
        elif spec.kind == "enum":
            parser.add_argument(spec.flag, choices=spec.choices, default=None, help=_flag_help(spec))
        else:
            parser.add_argument(spec.flag, type=_option_type(spec), default=None,
                                metavar=spec.metavar, help=_flag_help(spec))


def given_options(args, options_class):
    """The options of ``options_class`` given on the command line, as keyword values."""
    given = {}
    for spec in options_class.specs():
        value = getattr(args, spec.name, None) if spec.cli else None
        if value is not None:
            given[spec.name] = (value == "on") if spec.kind == "bool" and isinstance(value, str) else value
    return given


# --------------------------------------------------------------------------
# paths


def same_path(a, b):
    """True if paths a and b name the same file (also through symlinks/hardlinks)."""
    if os.path.exists(a) and os.path.exists(b):
        return os.path.samefile(a, b)
    return os.path.normcase(os.path.realpath(a)) == os.path.normcase(os.path.realpath(b))


def check_writable_target(path, what, input_path, extensions=None):
    """Refuse an output path that would overwrite the input or cannot be written."""
    if extensions is not None:
        ext = os.path.splitext(path)[1].lower()
        if ext not in extensions:
            raise PathError(
                f"{what} {path}: unsupported extension {ext or '(none)'!r}; "
                f"use one of {', '.join(extensions)}")
    if same_path(path, input_path):
        raise PathError(f"{what} {path} is the input file; refusing to overwrite the input")
    if os.path.isdir(path):
        raise PathError(f"{what} {path} is a directory")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise PathError(f"{what} directory does not exist: {directory}")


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
    check_writable_target(output, "output", input_path, OUTPUT_EXTENSIONS)
    if cleaned is not None:
        check_writable_target(cleaned, "cleaned mesh", input_path, OUTPUT_EXTENSIONS)
        if same_path(cleaned, output):
            raise PathError(f"--cleaned and -o are the same file: {output}")
    if report is not None:
        check_writable_target(report, "report", input_path)
        for other in (output, cleaned):
            if other is not None and same_path(report, other):
                raise PathError(f"--report would overwrite the mesh file {other}")


# --------------------------------------------------------------------------
# the summary line


def _get(mapping, *keys, default=None):
    """``mapping[k0][k1]...`` or default if any level is missing."""
    for key in keys:
        if not isinstance(mapping, dict) or key not in mapping:
            return default
        mapping = mapping[key]
    return mapping


def format_summary(name, report):
    """One stdout line summarising a report dict from ``map_file``.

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


def is_certified(report):
    """Whether a report says its map is certified (also for numpy bools)."""
    return bool(_get(report, "certificate", "certified", default=False))
