"""scipy's matrix exponential of a small matrix, computed once and then read from disk.

The ideal response discretises each designed loop with ``scipy.linalg.expm`` (a 6 × 6
matrix per axis). Importing ``scipy.linalg`` costs ≈ 0.3 s of a ``simulate`` start-up
(scipy's array-API layer clones numpy, loading ``numpy.f2py`` and ``numpy.testing``), for
three exponentials of microseconds each. ``expm`` keeps scipy's answer in a ``.npy`` file
named by a hash of the matrix's bytes, of the scipy and numpy versions and of the host CPU
(BLAS kernels are chosen per CPU), beside numba's kernel cache (``__pycache__/expm`` here):
a run with the same gains reads scipy's own bits back instead of importing scipy. A file
that cannot be read or holds another shape is computed again; where the directory cannot
be written, every call computes (nothing is cached, nothing fails).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

#: Where the exponentials are kept (numba keeps the kernels' machine code beside it).
CACHE_DIR = Path(__file__).resolve().parent / "__pycache__" / "expm"


def cache_key(m: np.ndarray) -> str:
    """The name of ``m``'s entry: its dtype, shape and bytes, the scipy and numpy
    versions, the host CPU."""
    # loaded with numba already: its name of the host CPU (llvmlite ships no types)
    import llvmlite.binding  # type: ignore[import-untyped]
    import scipy  # the package alone (not scipy.linalg): its version

    h = hashlib.sha256()
    h.update(f"{scipy.__version__} {np.__version__} {llvmlite.binding.get_host_cpu_name()} "
             f"{m.dtype.str} {m.shape}".encode())
    h.update(m.tobytes())
    return h.hexdigest()[:40]


def _store(path: Path, e: np.ndarray) -> None:
    """Write ``e`` to ``path`` whole or not at all (a temporary file renamed: campaign
    workers may write the same entry at once); an unwritable directory is skipped."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    except OSError:
        return
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, e, allow_pickle=False)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def expm(m: np.ndarray, cache_dir: Path | None = CACHE_DIR) -> np.ndarray:
    """``scipy.linalg.expm(m)`` of a square float matrix, bit for bit: read from
    ``cache_dir`` when it was computed before, else computed and stored there
    (``cache_dir`` None: always computed)."""
    a = np.ascontiguousarray(m, dtype=float)
    path = None if cache_dir is None else Path(cache_dir) / f"{cache_key(a)}.npy"
    if path is not None:
        try:
            e = np.load(path, allow_pickle=False)
            if e.shape == a.shape and e.dtype == a.dtype:
                return e
        except (OSError, ValueError, EOFError):
            pass  # none yet, or unreadable: computed and written again
    from scipy.linalg import expm as scipy_expm

    e = np.ascontiguousarray(scipy_expm(a), dtype=float)
    if path is not None:
        _store(path, e)
    return e
