"""C's ``%.9g`` of float64 rows, compiled: the run log's CSV text, byte for byte.

``np.savetxt(fmt="%.9g")`` formats a value at a time in Python (≈ 12 µs a row of 37
columns: 11 s for an hour's 900 000 rows). ``format_rows`` writes the same bytes in one
compiled call: each value is scaled to nine significant digits, m = round(|x| · 10^(8 − e)),
with the float product's error (≤ 3 ulp, far below 10⁻⁵ of a unit of m) bounded; a value
whose fraction lies within ``TIE_GUARD`` of one half (or |x| ≥ 1e290, or the scale at a
power of ten in doubt) is left to Python's own ``%.9g`` (``fix_rows``): the
result is exact in every case, the compiled path only where its rounding is certain.

The text follows C99's ``%g`` with precision P = 9: the exponent X of the rounded value
picks fixed notation when −4 ≤ X < P, else d.ddddddddde±XX; trailing zeros and a bare
decimal point are removed; ``nan``, ``inf``, ``-inf``, ``-0``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from qfsitl.math.jit import kernel

PRECISION = 9
TIE_GUARD = 1e-5  # |fraction − ½| below this: the product's error could flip the rounding
_LOG10_2 = 0.30102999566398120
_POW10 = np.array([10.0 ** k for k in range(309)])  # 10^0 … 10^308 (exact up to 10^22)
#: 10^k · 2^-600, correctly rounded, for the scales of |x| < 1e-280 (k = 287 … 340)
_TINY_K0 = 287
_TWO_600 = 2.0**600
_TINY10 = np.array([float(Fraction(10) ** k / Fraction(2) ** 600) for k in range(_TINY_K0, 341)])
_MAX_ROW_BYTES = 16  # "-1.23456789e-100" is the longest field


@kernel
def _put_int(buf, pos, v, width):  # noqa: ANN001
    """``v`` as ``width`` decimal digits at ``buf[pos]``; the position after."""
    for i in range(width - 1, -1, -1):
        buf[pos + i] = 48 + v % 10
        v //= 10
    return pos + width


@kernel
def _put_g(buf, pos, x, pow10, tiny10, dig):  # noqa: ANN001
    """``%.9g`` of ``x`` at ``buf[pos]``: the position after, or -1 when not certain
    (``dig``: room for nine digits)."""
    if x != x:
        buf[pos], buf[pos + 1], buf[pos + 2] = 110, 97, 110  # nan
        return pos + 3
    if x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0):
        buf[pos] = 45
        pos += 1
        x = -x
    if x == math.inf:
        buf[pos], buf[pos + 1], buf[pos + 2] = 105, 110, 102  # inf
        return pos + 3
    if x == 0.0:
        buf[pos] = 48
        return pos + 1
    if x >= 1e290:
        return -1
    tiny = x < 1e-280  # subnormal or near: scaled by 2^600 first (exact), then by _TINY10
    e = math.floor((math.frexp(x)[1] - 1) * _LOG10_2)
    found = False
    for _ in range(3):  # from the binary exponent: e or one below it
        k = 8 - e
        if tiny:
            scaled = (x * _TWO_600) * tiny10[k - _TINY_K0]
        elif k >= 0:
            scaled = x * pow10[k]
        else:
            scaled = x / pow10[-k]
        if scaled < 1e8:
            e -= 1
        elif scaled >= 1e9:
            e += 1
        else:
            found = True
            break
    if not found:  # at a power of ten the product's rounding hops across it: Python decides
        return -1
    m = math.floor(scaled)
    frac = scaled - m
    if abs(frac - 0.5) < TIE_GUARD:
        return -1
    mi = int(m) + (1 if frac > 0.5 else 0)
    if mi == 1000000000:
        mi = 100000000
        e += 1
    v = np.uint32(mi)
    for i in range(8, -1, -1):
        q = v // np.uint32(10)
        dig[i] = np.uint8(v - q * np.uint32(10))
        v = q
    last = 8  # the last digit kept (trailing zeros go)
    while last > 0 and dig[last] == 0:
        last -= 1
    if -4 <= e < 9:
        if e >= 0:
            for i in range(e + 1):
                buf[pos] = 48 + dig[i]
                pos += 1
            if last > e:
                buf[pos] = 46
                pos += 1
                for i in range(e + 1, last + 1):
                    buf[pos] = 48 + dig[i]
                    pos += 1
        else:
            buf[pos], buf[pos + 1] = 48, 46  # "0."
            pos += 2
            for _ in range(-e - 1):
                buf[pos] = 48
                pos += 1
            for i in range(last + 1):
                buf[pos] = 48 + dig[i]
                pos += 1
        return pos
    buf[pos] = 48 + dig[0]
    pos += 1
    if last > 0:
        buf[pos] = 46
        pos += 1
        for i in range(1, last + 1):
            buf[pos] = 48 + dig[i]
            pos += 1
    buf[pos] = 101  # e
    buf[pos + 1] = 45 if e < 0 else 43
    pos += 2
    ae = -e if e < 0 else e
    return _put_int(buf, pos, ae, 3 if ae >= 100 else 2)


@kernel
def _format_rows(data, pow10, tiny10, buf, row_end, uncertain):  # noqa: ANN001
    """Rows of ``data`` as comma-separated ``%.9g`` lines into ``buf``; ``row_end[i]`` is
    where row i ends; a row with a value not certain here is left empty, flagged."""
    pos = 0
    dig = np.empty(9, np.uint8)
    n, m = data.shape
    for i in range(n):
        start = pos
        ok = True
        for j in range(m):
            if j > 0:
                buf[pos] = 44
                pos += 1
            pos = _put_g(buf, pos, data[i, j], pow10, tiny10, dig)
            if pos < 0:
                ok = False
                break
        if ok:
            buf[pos] = 10
            pos += 1
        else:
            pos = start
            uncertain[i] = True
        row_end[i] = pos
    return pos


def _python_row(row: np.ndarray) -> bytes:
    return (",".join("%.9g" % v for v in row.tolist()) + "\n").encode()  # noqa: UP031


def format_rows(data: np.ndarray) -> bytes:
    """The rows of ``data`` (n × m float64) as ``np.savetxt(fmt="%.9g", delimiter=",")``
    writes them, byte for byte."""
    data = np.ascontiguousarray(data, dtype=np.float64)
    if data.ndim != 2 or data.shape[0] == 0:
        return b""
    n, m = data.shape
    buf = np.empty(n * m * (_MAX_ROW_BYTES + 1) + n, np.uint8)
    row_end = np.empty(n, np.int64)
    uncertain = np.zeros(n, np.bool_)
    end = _format_rows(data, _POW10, _TINY10, buf, row_end, uncertain)
    if not uncertain.any():
        return buf[:end].tobytes()
    return fix_rows(data, buf, row_end, uncertain)


def fix_rows(data: np.ndarray, buf: np.ndarray, row_end: np.ndarray,
             uncertain: np.ndarray) -> bytes:
    """The text of ``_format_rows`` with its flagged rows formatted by Python."""
    parts: list[bytes] = []
    start = 0
    for i in np.flatnonzero(uncertain).tolist():
        parts.append(buf[start:row_end[i]].tobytes())
        parts.append(_python_row(data[i]))
        start = int(row_end[i])
    parts.append(buf[start:row_end[-1]].tobytes())
    return b"".join(parts)
