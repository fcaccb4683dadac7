"""Compiled twins of the hot-path functions, one source each.

``kernel`` is how every compiled block is made: ``numba.njit`` with ``cache=True`` (the
machine code lands in the ``__pycache__`` beside the source, so a CLI run loads it instead
of compiling) and ``fastmath=False`` (IEEE arithmetic, results equal to plain Python). With
``NUMBA_DISABLE_JIT=1`` numba hands back the Python function itself: the same code runs as
plain Python.

The rotations below are ``qfsitl.math.rotations`` compiled, not copies: Python callers keep
the plain functions (a call into numba costs more than their arithmetic), compiled callers
use these.

numba's cache checks only the stamp of the kernel's own file, so a cached caller would keep
the old code of a callee edited in another file. ``kernel`` therefore stamps each cache with
every file of ``KERNEL_SOURCES`` (their kernels call each other): an edit to any of them
recompiles the kernels once.

numba loads every implementation of its CPU target before the first kernel is loaded from
the cache, and one of them (``numba.np.arraymath``) checks for BLAS by importing
``scipy.linalg.cython_blas``: that runs ``scipy.linalg``'s package, ≈ 0.3 s of imports
(scipy's array-API layer clones numpy, loading ``numpy.f2py`` and ``numpy.testing``) for
kernels that call no BLAS. ``_blas_without_scipy_linalg`` loads that one extension module
alone first, so numba's check finds it (issue 17).
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, TypeVar, cast

from numba import njit

from qfsitl.math import rotations


def _blas_without_scipy_linalg() -> None:
    """Import ``scipy.linalg.cython_blas`` without running ``scipy.linalg/__init__.py``
    (its package held in ``sys.modules`` unexecuted for that one import, then removed, so
    a later ``import scipy.linalg`` runs it as always). Nothing if ``scipy.linalg`` is
    already imported, or if this fails: numba then imports it as it would."""
    if "scipy.linalg" in sys.modules or "scipy.linalg.cython_blas" in sys.modules:
        return
    try:
        spec = importlib.util.find_spec("scipy.linalg")
        if spec is None or spec.loader is None:
            return
        sys.modules["scipy.linalg"] = importlib.util.module_from_spec(spec)
        try:
            importlib.import_module("scipy.linalg.cython_blas")
        finally:
            del sys.modules["scipy.linalg"]
    except Exception:
        sys.modules.pop("scipy.linalg.cython_blas", None)


_blas_without_scipy_linalg()  # before any kernel is loaded

F = TypeVar("F", bound=Callable[..., Any])

_ROOT = Path(__file__).resolve().parents[2]
#: The files whose kernels call one another (directories: every ``.py`` in them).
KERNEL_SOURCES = ("qfsitl/math", "qfsitl/control", "qfsitl/compose/closed_loop.py",
                  "qfsitl/analysis/decimate.py", "qfsitl/mavlink/frames.py",
                  "qfsitl/mavlink/gcs_messages.py",
                  "qfsitl/mavlink/lean_jit.py", "sim_vehicle/dynamics.py",
                  "sim_vehicle/sensors.py", "sim_vehicle/lockstep_period.py",
                  "qfsitl/apps/offboard/compiled_period.py")


@functools.cache
def sources_stamp() -> tuple[tuple[str, float, int], ...]:
    """(path, mtime, size) of every file of ``KERNEL_SOURCES``."""
    files: list[Path] = []
    for rel in KERNEL_SOURCES:
        p = _ROOT / rel
        files += sorted(p.glob("*.py")) if p.is_dir() else [p]
    out = []
    for f in files:
        st = os.stat(f)
        out.append((str(f.relative_to(_ROOT)), st.st_mtime, st.st_size))
    return tuple(out)


def kernel(fn: F | None = None, *, nogil: bool = False,
           inline: Literal["never", "always"] = "never") -> Any:
    """``fn`` compiled by numba (cached, IEEE arithmetic, cache stamped with
    ``sources_stamp``); plain ``fn`` under ``NUMBA_DISABLE_JIT=1``. ``@kernel(nogil=True)``:
    the call releases the GIL (a kernel that touches only its arguments, called from a
    thread of its own); ``inline="always"``: numba inlines it into its compiled callers."""
    if fn is None:
        return lambda f: kernel(f, nogil=nogil, inline=inline)
    compiled = njit(cache=True, fastmath=False, nogil=nogil, inline=inline)(fn)
    cache_file = getattr(getattr(compiled, "_cache", None), "_cache_file", None)
    if cache_file is not None and hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = sources_stamp()
    # numba's Dispatcher is called as ``fn`` is (under NUMBA_DISABLE_JIT it is ``fn``)
    return cast(F, compiled)


def kernel_with(fn: F, **callees: Any) -> Any:
    """``fn``'s own body compiled (``kernel``) with the functions it calls by these global
    names replaced by their compiled twins: one source for a function whose callees are
    plain Python for Python callers (numba calls no plain function)."""
    scope = dict(fn.__globals__)
    scope.update(callees)
    twin = types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)
    twin.__qualname__, twin.__module__, twin.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    return kernel(twin)


euler_to_quat = kernel(rotations.euler_to_quat)
quat_to_euler = kernel(rotations.quat_to_euler)
quat_mul = kernel(rotations.quat_mul)
quat_conj = kernel(rotations.quat_conj)
quat_rotate = kernel(rotations.quat_rotate)
quat_to_mrp = kernel(rotations.quat_to_mrp)
#: ``rotations.specific_force_body``'s own body, its callees compiled
specific_force_body = kernel_with(rotations.specific_force_body, quat_rotate=quat_rotate,
                                  quat_conj=quat_conj)
mrp_rate = kernel(rotations.mrp_rate)
