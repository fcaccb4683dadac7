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


_SLACK = 16  # bytes past a field the nine digits may be written to before it is cut back
#: "0000" … "9999": the digits of m four at a time, and how many trailing zeros each has
_D4 = np.frombuffer("".join(f"{i:04d}" for i in range(10_000)).encode(), np.uint8).copy()
_TZ4 = np.array([4] + [len(f"{i:04d}") - len(f"{i:04d}".rstrip("0")) for i in range(1, 10_000)],
                np.int64)


@kernel
def _digit(q, top, mid, lo):  # noqa: ANN001
    """Digit ``q`` (0 … 8, as an ASCII code) of m = top·10⁸ + mid·10⁴ + lo."""
    if q == 0:
        return 48 + top
    if q < 5:
        return _D4[4 * mid + q - 1]
    return _D4[4 * lo + q - 5]


@kernel(nogil=True)
def _format_rows(data, bits, buf, row_end, uncertain):  # noqa: ANN001
    """Rows of ``data`` (``bits``: the same array viewed as int64) as comma-separated
    ``%.9g`` lines into ``buf``; ``row_end[i]`` is where row i ends; a row with a value not
    certain here is left empty, flagged in ``uncertain``; the end of the text.

    One function, no call per value: numba counts a reference up and down for every array a
    call is handed (two atomic operations each), which cost more than the formatting. Each
    value's cases run in a ``while True`` pass that ``break`` ends."""
    pos = 0
    n, m = data.shape
    for i in range(n):
        start = pos
        bad = False
        for j in range(m):
            if j > 0:
                buf[pos] = 44  # ,
                pos += 1
            x = data[i, j]
            while True:
                if x != x:
                    buf[pos], buf[pos + 1], buf[pos + 2] = 110, 97, 110  # nan
                    pos += 3
                    break
                if x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0):
                    buf[pos] = 45  # -
                    pos += 1
                    x = -x
                if x == math.inf:
                    buf[pos], buf[pos + 1], buf[pos + 2] = 105, 110, 102  # inf
                    pos += 3
                    break
                if x == 0.0:
                    buf[pos] = 48
                    pos += 1
                    break
                if x >= 1e290:
                    bad = True
                    break
                tiny = x < 1e-280  # subnormal or near: scaled by 2^600 first (exact)
                biased = (bits[i, j] >> 52) & 0x7FF  # the binary exponent (0: subnormal)
                e2 = biased - 1023 if biased else math.frexp(x)[1] - 1
                e = math.floor(e2 * _LOG10_2)
                found = False
                scaled = 0.0
                for _ in range(3):  # from the binary exponent: e or one below it
                    k = 8 - e
                    if tiny:
                        scaled = (x * _TWO_600) * _TINY10[k - _TINY_K0]
                    elif k >= 0:
                        scaled = x * _POW10[k]
                    else:
                        scaled = x / _POW10[-k]
                    if scaled < 1e8:
                        e -= 1
                    elif scaled >= 1e9:
                        e += 1
                    else:
                        found = True
                        break
                if not found:  # at a power of ten the product's rounding hops: Python decides
                    bad = True
                    break
                whole = math.floor(scaled)
                frac = scaled - whole
                if abs(frac - 0.5) < TIE_GUARD:
                    bad = True
                    break
                mi = int(whole) + (1 if frac > 0.5 else 0)
                if mi == 1000000000:
                    mi = 100000000
                    e += 1
                v = np.uint32(mi)
                hi = v // np.uint32(10_000)
                lo = v - hi * np.uint32(10_000)
                top = hi // np.uint32(10_000)
                mid = hi - top * np.uint32(10_000)
                if lo != 0:  # the last digit kept (trailing zeros go)
                    last = 8 - _TZ4[lo]
                elif mid != 0:
                    last = 4 - _TZ4[mid]
                else:
                    last = 0
                if 0 <= e < 9:  # ddd.ddd: nine digits with the point after digit e, cut back
                    for q in range(9):
                        buf[pos + q + (1 if q > e else 0)] = _digit(q, top, mid, lo)
                    buf[pos + e + 1] = 46
                    pos += last + 2 if last > e else e + 1
                    break
                if -4 <= e < 0:  # 0.000ddd
                    buf[pos], buf[pos + 1] = 48, 46
                    buf[pos + 2], buf[pos + 3], buf[pos + 4] = 48, 48, 48
                    p = pos + 1 - e
                    for q in range(9):
                        buf[p + q] = _digit(q, top, mid, lo)
                    pos = p + last + 1
                    break
                buf[pos], buf[pos + 1] = 48 + top, 46  # d.dddde±XX
                for q in range(1, 9):
                    buf[pos + 1 + q] = _digit(q, top, mid, lo)
                pos += last + 2 if last > 0 else 1
                buf[pos] = 101
                buf[pos + 1] = 45 if e < 0 else 43
                ae = -e if e < 0 else e
                if ae >= 100:
                    buf[pos + 2] = 48 + ae // 100
                    ae %= 100
                    pos += 1
                buf[pos + 2] = 48 + ae // 10
                buf[pos + 3] = 48 + ae % 10
                pos += 4
                break
            if bad:
                break
        if bad:
            pos = start
            uncertain[i] = True
        else:
            buf[pos] = 10
            pos += 1
        row_end[i] = pos
    return pos


def _python_row(row: np.ndarray) -> bytes:
    return (",".join("%.9g" % v for v in row.tolist()) + "\n").encode()  # noqa: UP031


class RowFormatter:
    """``format_rows`` into a buffer of its own, kept from call to call (a writer that
    formats block after block touches the same pages instead of fresh ones each time)."""

    def __init__(self) -> None:
        self._buf = np.zeros(0, np.uint8)

    def format(self, data: np.ndarray) -> bytes | memoryview:
        """The text of ``format_rows(data)``; a view valid until the next call."""
        data = np.ascontiguousarray(data, dtype=np.float64)
        if data.ndim != 2 or data.shape[0] == 0:
            return b""
        n, m = data.shape
        size = n * m * (_MAX_ROW_BYTES + 1) + n + _SLACK
        if len(self._buf) < size:
            self._buf = np.empty(size, np.uint8)
        buf = self._buf
        row_end = np.empty(n, np.int64)
        uncertain = np.zeros(n, np.bool_)
        end = _format_rows(data, data.view(np.int64), buf, row_end, uncertain)
        if not uncertain.any():
            return memoryview(buf[:end])  # type: ignore[arg-type]  # numpy arrays are buffers; numpy's stubs do not say so
        return fix_rows(data, buf, row_end, uncertain)


def format_rows(data: np.ndarray) -> bytes:
    """The rows of ``data`` (n × m float64) as ``np.savetxt(fmt="%.9g", delimiter=",")``
    writes them, byte for byte."""
    return bytes(RowFormatter().format(data))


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
