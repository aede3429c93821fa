"""Mesh files read as text: line endings, comments, line continuations, line
numbers, strict number tokens, and numbers wrapped as ``name(number)``.

Every token a reader takes as a number goes through :func:`floats` or
:func:`integers`: anything numpy would read loosely (``1_0``) or not at all
(``abc``, ``1,5``) is refused with the file, the line and the token, and a
NaN or infinite coordinate is refused with its line and value.
"""
from __future__ import annotations

import re
import warnings

import numpy as np

from ..errors import MeshInputError

__all__ = ["Text", "floats", "integers", "row_lengths", "has_wrapped_numbers", "unwrap_numbers",
           "show"]

NUMBER = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
#: how C libraries print a NaN or an infinity (glibc, MSVC, Python)
NON_FINITE = re.compile(rb"(?i)[+-]?(?:nan|inf|infinity|\d\.#(?:inf|qnan|snan|ind)\d*)(?:\([^()]*\))?")
INTEGER = re.compile(rb"[+-]?\d+")
#: ``name(number)`` as numpy >= 2 prints a scalar: ``np.float64(0.5)``, ``float(1e-3)``.
_WRAPPED_NUMBER = rb"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*\([ \t]*([^()\s]*)[ \t]*\)"
_WRAPPED_V_LINE = re.compile(rb"^[ \t]*v[ \t][^\n]*?" + _WRAPPED_NUMBER, re.M)
_CONTINUATION = re.compile(rb"\\[ \t]*\n")
_BOM = b"\xef\xbb\xbf"


class Text:
    """A text mesh file's bytes, ready for line-wise regular expressions.

    ``data`` has ``\\n`` line ends only (CRLF and CR converted), comments
    (``comment`` to the end of the line) removed and continued lines (a ``\\``
    at the end) joined; :meth:`line` maps an offset in ``data`` back to the
    file's 1-based line number.
    """

    def __init__(self, raw: bytes, name: str, comment: bytes | None = b"#"):
        self.name = name
        data = raw[len(_BOM):] if raw.startswith(_BOM) else raw
        if b"\r" in data:
            data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        if comment is not None and comment in data:
            # not the '#' of MSVC's '1.#INF' / '1.#QNAN': those are refused as non-finite
            keep = rb"(?<![0-9]\.)" if b".#" in data else b""
            data = re.sub(keep + re.escape(comment) + rb"[^\n]*", b"", data)
        self._join_rows = np.zeros(0, dtype=np.int64)   # rows of data that joined two lines
        if b"\\" in data:
            joins = list(_CONTINUATION.finditer(data))
            if joins:
                starts = np.array([m.start() for m in joins], dtype=np.int64)
                removed = np.array([m.end() - m.start() - 1 for m in joins], dtype=np.int64)
                data = _CONTINUATION.sub(b" ", data)
                offsets = starts - np.concatenate([[0], np.cumsum(removed)[:-1]])
                newlines = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 10)
                self._join_rows = np.searchsorted(newlines, offsets)
        self.data = data

    def line(self, offset: int) -> int:
        """1-based line number in the file of the byte at ``offset`` in :attr:`data`."""
        return self.line_of_row(self.data.count(b"\n", 0, offset))

    def line_of_row(self, row: int) -> int:
        """1-based line number in the file of row ``row`` (0-based) of ``data.split(b'\\n')``."""
        return row + 1 + int(np.searchsorted(self._join_rows, row, side="left"))

    def fail(self, offset: int, what: str):
        """Raise MeshInputError '<file>: line <k>: <what>'."""
        raise MeshInputError(f"{self.name}: line {self.line(offset)}: {what}")


def show(token: bytes, limit: int = 40) -> str:
    """A token or line as the messages quote it."""
    text = token.decode("utf-8", "replace")
    return repr(text if len(text) <= limit else text[:limit] + "...")


def row_lengths(blob: bytes, n_rows: int) -> np.ndarray:
    """(n_rows,) int64: the number of whitespace-separated tokens on each ``\\n``-separated row of ``blob``."""
    if n_rows == 0:
        return np.zeros(0, dtype=np.int64)
    chars = np.frombuffer(blob, dtype=np.uint8)
    space = chars <= 32                              # blanks and control characters, as split() takes them
    starts = np.flatnonzero(~space[1:] & space[:-1]) + 1
    if len(chars) and not space[0]:
        starts = np.r_[0, starts]
    row = np.searchsorted(np.flatnonzero(chars == 10), starts)
    return np.bincount(row, minlength=n_rows).astype(np.int64)


def floats(tokens, where, blob=None) -> np.ndarray:
    """(k,) float64 of ``tokens`` (bytes: a list or an array), each a strict decimal number or a NaN/inf spelling.

    ``where(i)`` gives the message's prefix for token ``i`` ('x.obj: line 7: vertex 3'),
    called only to report a bad token; ``blob``, the bytes the tokens were
    split from, saves joining them again.

    Raises
    ------
    MeshInputError
        A token that is not a number.
    """
    if len(tokens) == 0:
        return np.zeros(0)
    values = parsed_at_once(blob, len(tokens), np.float64)
    if values is not None:
        return values
    try:
        values = np.asarray(tokens, dtype=bytes).astype(np.float64)
        if b"_" not in (b"".join(tokens) if blob is None else blob):   # numpy reads '1_0' as 10
            return values
    except (ValueError, OverflowError):
        pass
    for i, token in enumerate(tokens):
        if not (NUMBER.fullmatch(token) or NON_FINITE.fullmatch(token)):
            raise MeshInputError(f"{where(i)}: {show(token)} is not a number")
    return np.array([_non_finite(t) if NON_FINITE.fullmatch(t) else float(t) for t in tokens])


def parsed_at_once(blob, count, dtype):
    """``blob``'s ``count`` whitespace-separated numbers in one C pass, or None to check them
    one by one: when the blob is not given, holds a character the pass would read
    differently from the strict rules ('_', hexadecimal 'x'), or does not parse to its end."""
    if blob is None or b"_" in blob or b"x" in blob or b"X" in blob:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            values = np.fromstring(blob, dtype=dtype, sep=" ")
        except ValueError:
            return None
    return values if len(values) == count else None


def _non_finite(token: bytes) -> float:
    low = token.lower()
    if b"nan" in low or b"ind" in low:
        return float("nan")
    return float("-inf") if low.startswith(b"-") else float("inf")


def integers(tokens, where, blob=None) -> np.ndarray:
    """(k,) int64 of ``tokens``, each a strict decimal integer (see :func:`floats`)."""
    if len(tokens) == 0:
        return np.zeros(0, dtype=np.int64)
    values = parsed_at_once(blob, len(tokens), np.int64)
    if values is not None:
        return values
    try:
        values = np.asarray(tokens, dtype=bytes).astype(np.int64)
        if b"_" not in (b"".join(tokens) if blob is None else blob):
            return values
    except (ValueError, OverflowError):
        pass
    for i, token in enumerate(tokens):
        if not INTEGER.fullmatch(token) or abs(int(token)) >= 2 ** 62:
            raise MeshInputError(f"{where(i)}: {show(token)} is not an integer")
    return np.array([int(t) for t in tokens], dtype=np.int64)


def has_wrapped_numbers(path) -> bool:
    """True if an OBJ file's ``v`` lines contain ``name(number)`` tokens."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError:
        return False
    return _WRAPPED_V_LINE.search(data) is not None


def unwrap_numbers(blob: bytes) -> bytes:
    """``blob`` with every ``name(number)`` replaced by ``number``."""
    return re.sub(_WRAPPED_NUMBER, rb"\1", blob)
