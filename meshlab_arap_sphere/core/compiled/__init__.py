"""The compiled (numba) per-triangle kernels, their numpy reference, the per-mesh choice
between them (:mod:`.jit`) and the one-time warm-up.
"""
