"""The numerical core: arrays in, arrays out; no pymeshlab, no files.

Bottom leaves first: ``linalg3`` (batched 3x3 algebra), ``kernels``
(compiled per-triangle loops), ``faces`` (face predicates and tolerances),
``linsolve``, ``laplacians``, ``charts``, ``tetrahedra``; then ``validation``,
``initial``, ``reembed``, ``hierarchy``, ``arap`` (the solver), ``repair``,
``polish``, ``metrics`` (measures and certificate), ``start`` and
``parametrize`` (the chain, stage by stage), ``resample`` and ``uv``.
"""
