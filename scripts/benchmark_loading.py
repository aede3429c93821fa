"""Time ``load_mesh`` on every mesh of ../shared/meshes/{clean,hard}: median of 3 fresh processes.

Each process imports the package and times one ``load_mesh`` call, lazy
imports (pymeshlab, when a file needs it) included, as a run meets them.
Prints a markdown table (mesh, vertices, faces, seconds); with ``--against
CHECKOUT`` also the seconds of another checkout of the package, its runs
alternating with this one's.

    python scripts/benchmark_loading.py [--shared ../shared] [--repeat 3] [--against DIR]
"""
import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys

CHILD = """
import json, sys, time
from meshlab_arap_sphere.mesh.io import load_mesh
t = time.perf_counter()
V, F = load_mesh(sys.argv[1])
print(json.dumps([time.perf_counter() - t, len(V), len(F)]))
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = pathlib.Path(__file__).resolve().parent.parent
    parser.add_argument("--shared", default=str(here.parent / "shared"))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--against", help="another checkout of the package to time alternately")
    args = parser.parse_args()
    codes = [str(here)] + ([args.against] if args.against else [])
    print("| mesh | vertices | faces | seconds |" + (" seconds (--against) |" if args.against else "")
          + "\n|---|---|---|---|" + ("---|" if args.against else ""))
    for kind in ("clean", "hard"):
        for path in sorted((pathlib.Path(args.shared) / "meshes" / kind).iterdir()):
            runs = {code: [] for code in codes}
            for _ in range(args.repeat):
                for code in codes:
                    runs[code].append(_time_load(code, path))
            n_v, n_f = runs[codes[0]][0][1:]
            cells = " | ".join(f"{statistics.median(r[0] for r in runs[c]):.3f}" for c in codes)
            print(f"| {kind}/{path.name} | {n_v:,} | {n_f:,} | {cells} |", flush=True)


def _time_load(code, path):
    """(seconds, vertices, faces) of one load_mesh call in a fresh process importing ``code``."""
    env = dict(os.environ, PYTHONPATH=code)
    done = subprocess.run([sys.executable, "-c", CHILD, str(path)], check=True, capture_output=True,
                          text=True, env=env, cwd=code)
    return json.loads(done.stdout)


if __name__ == "__main__":
    main()
