"""The run log: one row per control period, named columns, written as CSV.

Columns (paper E-frame, z up; angles rad; SI units):

==================  ==========================================================
t                   simulated time, s
x, y, z             true position, m
vx, vy, vz          true velocity, m/s
phi, theta, psi     true roll, pitch, yaw (ZYX), rad
p, q, r             true body rates (FLU), rad/s
x_ref … psi_ref     reference flat outputs, m and rad
x_ideal … z_ideal   ideal response (designed linear loop), m
phi_ref, theta_ref  attitude reference from eq. 9, rad
v1, v2, v3          virtual input after the yaw compensator (eq. 13), m/s²
U1, U2, U3, U4      inputs realised by the mixer, N and N m
omega1 … omega4     rotor speeds, rad/s
omega_cmd1 … 4      rotor speed commands, rad/s
==================  ==========================================================
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

COLUMNS: tuple[str, ...] = (
    "t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
    "x_ref", "y_ref", "z_ref", "psi_ref", "x_ideal", "y_ideal", "z_ideal",
    "phi_ref", "theta_ref", "v1", "v2", "v3", "U1", "U2", "U3", "U4",
    "omega1", "omega2", "omega3", "omega4",
    "omega_cmd1", "omega_cmd2", "omega_cmd3", "omega_cmd4",
)

Columns = Mapping[str, np.ndarray]


def rows_to_columns(rows: list[tuple[float, ...]]) -> dict[str, np.ndarray]:
    """Column arrays of rows laid out as ``COLUMNS``."""
    data = np.asarray(rows, dtype=float).reshape(-1, len(COLUMNS))
    return {name: data[:, i] for i, name in enumerate(COLUMNS)}


def write_csv(columns: Columns, path: str | Path) -> None:
    """CSV with a header line of column names."""
    names = [c for c in COLUMNS if c in columns]
    data = np.column_stack([columns[c] for c in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a CSV written by ``write_csv``."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name], dtype=float) for name in data.dtype.names}
