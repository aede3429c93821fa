"""The default per-mesh time limit of a batch, so that one hanging input cannot stall it.

Without ``--timeout``, an input may take :data:`DEFAULT_TIMEOUT_BASE_S` plus
:data:`DEFAULT_TIMEOUT_PER_MB_S` per MB of its file before its worker is
killed and it is marked failed.  The file size is known before anything is
read, so the rule holds for an input whose reading hangs too.  Why these
numbers (the slowest valid meshes measured, per MB): docs/batch.md.
"""
from __future__ import annotations

import math

#: seconds every input may take, whatever its size
DEFAULT_TIMEOUT_BASE_S = 120.0
#: seconds more per MB (10**6 bytes) of input file
DEFAULT_TIMEOUT_PER_MB_S = 60.0


def default_timeout(size_bytes):
    """The default time limit of an input file of ``size_bytes`` bytes, in whole seconds (rounded up)."""
    return float(math.ceil(DEFAULT_TIMEOUT_BASE_S + DEFAULT_TIMEOUT_PER_MB_S * size_bytes / 1e6))


def default_rule():
    """The rule in words, for ``--help`` and the failure reason."""
    return f"{DEFAULT_TIMEOUT_BASE_S:g} s + {DEFAULT_TIMEOUT_PER_MB_S:g} s per MB of the input file"
