"""Compiled twins of the hot-path functions, one source each.

``kernel`` is how every compiled block is made: ``numba.njit`` with ``cache=True`` (the
machine code lands in the ``__pycache__`` beside the source, so a CLI run loads it instead
of compiling) and ``fastmath=False`` (IEEE arithmetic, results equal to plain Python). With
``NUMBA_DISABLE_JIT=1`` numba hands back the Python function itself: the same code runs as
plain Python.

The rotations below are ``qfsitl.math.rotations`` compiled, not copies: Python callers keep
the plain functions (a call into numba costs more than their arithmetic), compiled callers
use these. numba's cache does not see changes in a callee's file; after editing a kernel's
callee, touch the caller's file (or clear ``__pycache__``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit

from qfsitl.math import rotations

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """``fn`` compiled by numba (cached, IEEE arithmetic); plain ``fn`` under
    ``NUMBA_DISABLE_JIT=1``."""
    return njit(cache=True, fastmath=False)(fn)  # type: ignore[return-value]


euler_to_quat = kernel(rotations.euler_to_quat)
quat_to_euler = kernel(rotations.quat_to_euler)
quat_mul = kernel(rotations.quat_mul)
quat_conj = kernel(rotations.quat_conj)
quat_rotate = kernel(rotations.quat_rotate)
quat_to_mrp = kernel(rotations.quat_to_mrp)
mrp_rate = kernel(rotations.mrp_rate)
