"""Pictures for the README: model | sphere | remeshed, for a few shared meshes.

    python scripts/make_figures.py [--shared ../shared] [--out docs/images] [MESH ...]

Each mesh is loaded, cleaned, mapped (``parametrize``), pulled back through an
icosphere (``resample_through_sphere``, level 4 drawn with its edges so the
subdivision connectivity is visible) and drawn headless with matplotlib into
``<out>/<stem>.png`` (900x300 px, well under 300 KB).
"""
import argparse
import os
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DEFAULT_MESHES = ["spot.obj", "bimba.obj", "max-planck.obj", "fandisk.off"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("meshes", nargs="*", default=DEFAULT_MESHES)
    p.add_argument("--shared", default=str(REPO.parent / "shared"))
    p.add_argument("--out", default=str(REPO / "docs" / "images"))
    p.add_argument("--size", default="900x300")
    p.add_argument("--level", type=int, default=4, help="icosphere level of the remeshed panel")
    args = p.parse_args(argv)

    from meshlab_arap_sphere import parametrize
    from meshlab_arap_sphere.mesh.cleaning import clean_mesh
    from meshlab_arap_sphere.mesh.io import load_mesh
    from meshlab_arap_sphere.core.products.resample import resample_through_sphere
    from meshlab_arap_sphere.apps.render import render_map

    size = tuple(int(x) for x in args.size.split("x"))
    os.makedirs(args.out, exist_ok=True)
    for name in args.meshes:
        t = time.perf_counter()
        V, F = load_mesh(os.path.join(args.shared, "meshes", "clean", name))
        V, F, _ = clean_mesh(V, F)
        sphere = parametrize(V, F)
        V_new, F_new = resample_through_sphere(V, sphere.F, sphere.U, args.level)
        stem = os.path.splitext(name)[0]
        path = os.path.join(args.out, f"{stem}.png")
        render_map(path, V, sphere.F, sphere.U, size=size, name=stem, extra_panels=[
            {"V": V_new, "F": F_new, "values": None, "color": "0.85", "edges": True,
             "label": f"remeshed (level {args.level}, {len(V_new)} v)"}])
        print(f"{path}: {os.path.getsize(path) / 1024:.0f} KB, {time.perf_counter() - t:.1f} s",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
