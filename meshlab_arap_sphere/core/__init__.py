"""The numerical core: arrays in, arrays out; no pymeshlab, no files.

Bottom leaves first: ``linalg3`` (batched 3x3 algebra), ``kernels`` and
``kernels_polish`` (compiled per-triangle loops; ``kernels_numpy`` is their
numpy reference), ``faces`` (face predicates and tolerances), ``orient``
(exact orientation signs), ``linsolve``, ``bounded``, ``laplacians``,
``charts``, ``tetrahedra``; then ``validation``, ``initial`` (global maps),
``reembed``, ``arap`` (the solver) and ``shortloop``, ``repair``, ``polish``,
``metrics`` (measures and certificate), ``decimate``, ``placement`` and
``progressive`` (the coarse-to-fine start), ``start`` and ``parametrize``
(the chain, stage by stage), ``warmup``, ``resample`` and ``uv``.
"""
