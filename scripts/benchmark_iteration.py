#!/usr/bin/env python3
"""Cost of one local/global iteration, by part; print a Markdown table (issue 4).

usage: python scripts/benchmark_iteration.py [MESH ...] [--repeat 20]

For each mesh (default: bunny_hr.obj from ../shared/meshes/clean) it times, as
medians over ``--repeat`` calls on the conformal start: the local step with
the energies (Jacobians, polar rotations: :func:`kernels.evaluate` or the numpy
path), the right-hand side of Eq. 10, one back-substitution, the projection,
one whole paper-mode iteration (the matrix factored) and a factorization.
Both the compiled kernels and the numpy fallback are measured.  A measuring
tool, not a test.
"""
import argparse
import pathlib
import statistics
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _median_ms(fn, repeat):
    fn()                                   # warm-up (and numba compilation)
    samples = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    return 1e3 * statistics.median(samples)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*")
    ap.add_argument("--shared", default=str(REPO.parent / "shared" / "meshes" / "clean"))
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args(argv)
    import numpy as np

    from meshlab_arap_sphere.core import kernels
    from meshlab_arap_sphere.core.solve.arap import ArapSphereSolver
    from meshlab_arap_sphere.core.start_map.initial import initial_map
    from meshlab_arap_sphere.mesh.io import load_mesh

    meshes = args.meshes or ["bunny_hr.obj"]
    print("| mesh | V | faces | path | local step + energy ms | rhs ms | back-solve ms "
          "| project ms | paper iteration ms | factorization ms |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in meshes:
        path = pathlib.Path(name)
        if not path.exists():
            path = pathlib.Path(args.shared) / name
        V, F = load_mesh(str(path))[:2]
        U0, _ = initial_map(V, F, "conformal")
        paths = [("numba", True)] if kernels.HAVE_NUMBA else []
        paths.append(("numpy", False))
        for label, use in paths:
            solver = ArapSphereSolver(V, F, use_kernels=use)
            U = solver.project(U0)
            _, _, J, R = solver.energies(U)
            solver._refactor()
            local = _median_ms(lambda: solver.energies(U), args.repeat)
            if use:
                rhs = _median_ms(lambda: kernels.rhs(J, R, solver.G, solver.F, solver.n,
                                                     solver.volume), args.repeat)
            else:
                rhs = float("nan")
            B = solver.K @ U
            back = _median_ms(lambda: solver._precond.solve(B), args.repeat)
            proj = _median_ms(lambda: solver.project(U), args.repeat)

            def paper_iteration():
                _, _, Jk, Rk = solver.energies(U)
                solver.project(solver.global_step(Jk, Rk, x0=U))

            whole = _median_ms(paper_iteration, args.repeat)
            factor = _median_ms(solver._refactor, max(3, args.repeat // 5))
            rhs_text = f"{rhs:.1f}" if np.isfinite(rhs) else "(in the iteration)"
            print(f"| {path.name} | {len(V)} | {len(F)} | {label} | {local:.1f} | {rhs_text} "
                  f"| {back:.1f} | {proj:.1f} | {whole:.1f} | {factor:.0f} |", flush=True)


if __name__ == "__main__":
    main()
