"""The ideal loop's matrix exponential kept on disk (``qfsitl.math.expm_cache``): scipy's
bits, read back without scipy, recomputed when the file is bad, never failing."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from qfsitl.math import expm_cache


def _loop(kp: float, kd: float, ki: float, dt_s: float) -> np.ndarray:
    """A 6 × 6 matrix as the ideal loop discretises (``qfsitl.control.ideal``)."""
    m = np.zeros((6, 6))
    m[:3, :3] = np.array([[0.0, 1.0, 0.0], [-kp, -kd, ki], [-1.0, 0.0, 0.0]]) * dt_s
    m[:3, 3:] = np.array([[0.0, 0.0, 0.0], [kp, kd, 1.0], [1.0, 0.0, 0.0]]) * dt_s
    return m


def test_the_first_call_is_scipys_and_the_second_reads_it_back(tmp_path, monkeypatch) -> None:
    m = _loop(16.0, 8.0, 2.0, 0.004)
    first = expm_cache.expm(m, tmp_path)
    assert first.tobytes() == scipy.linalg.expm(m).tobytes()  # bit for bit
    assert len(list(tmp_path.glob("*.npy"))) == 1

    def no_scipy(_m: np.ndarray) -> np.ndarray:
        raise AssertionError("computed again")

    monkeypatch.setattr(scipy.linalg, "expm", no_scipy)
    again = expm_cache.expm(m, tmp_path)
    assert again.tobytes() == first.tobytes()
    with pytest.raises(AssertionError, match="computed again"):  # another matrix: computed
        expm_cache.expm(_loop(16.0, 8.0, 2.0, 0.002), tmp_path)


def test_a_bad_file_is_computed_again_and_no_directory_caches_nothing(tmp_path) -> None:
    m = _loop(25.0, 10.0, 0.0, 0.004)
    want = scipy.linalg.expm(m).tobytes()
    (tmp_path / f"{expm_cache.cache_key(m)}.npy").write_bytes(b"not an array")
    assert expm_cache.expm(m, tmp_path).tobytes() == want
    assert expm_cache.expm(m, tmp_path).tobytes() == want  # rewritten whole: read back
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert expm_cache.expm(m, blocked / "sub").tobytes() == want  # cannot be written
    assert expm_cache.expm(m, None).tobytes() == want


def test_the_key_names_the_matrix_bytes() -> None:
    a = _loop(16.0, 8.0, 2.0, 0.004)
    b = a.copy()
    b[1, 0] = np.nextafter(b[1, 0], 0.0)  # one ulp apart
    assert expm_cache.cache_key(a) == expm_cache.cache_key(a.copy())
    assert expm_cache.cache_key(a) != expm_cache.cache_key(b)
