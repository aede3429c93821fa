"""``arap-sphere render INPUT SPHERE -o FIGURE.png``: the model and its sphere, coloured by distortion."""
import argparse
import os
import time

from ..apps.render import DEFAULT_SIZE
from ..errors import PathError
from .common import EXIT_OK, check_writable_target


def _size_type(text):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 1600x800, got {text!r}") from None
    if not (50 <= w <= 10000 and 50 <= h <= 10000):
        raise argparse.ArgumentTypeError(f"width and height must be 50..10000 pixels, got {text}")
    return w, h


def add_render_parser(subparsers):
    """Register ``arap-sphere render`` on an argparse subparsers object."""
    p = subparsers.add_parser(
        "render",
        help="draw a mesh and its sphere map coloured by distortion (PNG, headless)",
        description="Draw INPUT and SPHERE side by side from the same viewpoint, faces coloured "
                    "by rigidity distortion on a shared scale, the three distortion measures "
                    "in the title. SPHERE is a sphere mesh written by `arap-sphere run` for "
                    "INPUT (same vertices after cleaning). Needs matplotlib.")
    p.add_argument("input", metavar="INPUT", help="the mesh (or the cleaned mesh from --cleaned)")
    p.add_argument("sphere", metavar="SPHERE", help="its sphere mesh")
    p.add_argument("-o", "--output", metavar="FIGURE.png", required=True, help="output PNG")
    p.add_argument("--size", type=_size_type, default=DEFAULT_SIZE, metavar="WxH",
                   help=f"pixels (default {DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})")
    p.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    p.set_defaults(func=cmd_render)
    return p


def cmd_render(args, log):
    """Run ``arap-sphere render``; return the exit code (0)."""
    from ..apps.render import load_mesh_and_sphere, render_map, require_matplotlib

    for what, p in (("input", args.input), ("sphere", args.sphere)):
        if not os.path.isfile(p):
            raise PathError(f"{what} file not found: {p}")
    check_writable_target(args.output, "figure", args.input, (".png",))
    if os.path.abspath(args.output) == os.path.abspath(args.sphere):
        raise PathError(f"figure {args.output} is the sphere file; refusing to overwrite it")
    require_matplotlib()                       # fail early, before loading meshes
    t = time.perf_counter()
    V, F, U = load_mesh_and_sphere(args.input, args.sphere)
    log(f"loaded {len(V)} vertices ({time.perf_counter() - t:.2f} s)")
    out = render_map(args.output, V, F, U, size=args.size, name=os.path.basename(args.input))
    m = out["metrics"]
    print(f"{os.path.basename(args.input)}: wrote {args.output} ({args.size[0]}x{args.size[1]}), "
          f"D_rigidity {m['D_rigidity']:.4f}, D_angle {m['D_angle']:.2f}, D_area {m['D_area']:.2f}, "
          f"{time.perf_counter() - t:.1f} s", flush=True)
    return EXIT_OK
