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

#: The run log's columns, in groups: the one definition used by ``simulate``, the offboard,
#: recordings (``qfsitl.analysis.recording``) and the CSV. ``log_row`` takes one argument per
#: group, in this order.
LOG_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("t_s", ("t",)),
    ("pos_m", ("x", "y", "z")),
    ("vel_m_s", ("vx", "vy", "vz")),
    ("euler_rad", ("phi", "theta", "psi")),
    ("omega_body_rad_s", ("p", "q", "r")),
    ("reference", ("x_ref", "y_ref", "z_ref", "psi_ref")),
    ("ideal_m", ("x_ideal", "y_ideal", "z_ideal")),
    ("attitude_ref_rad", ("phi_ref", "theta_ref")),
    ("v_m_s2", ("v1", "v2", "v3")),
    ("u", ("U1", "U2", "U3", "U4")),
    ("rotor_rad_s", ("omega1", "omega2", "omega3", "omega4")),
    ("rotor_cmd_rad_s", ("omega_cmd1", "omega_cmd2", "omega_cmd3", "omega_cmd4")),
)

COLUMNS: tuple[str, ...] = tuple(c for _, cols in LOG_GROUPS for c in cols)

#: Index of each group's first column in a row (for loops that fill rows of an array).
LOG_OFFSETS: dict[str, int] = {
    name: sum(len(c) for _, c in LOG_GROUPS[:i]) for i, (name, _) in enumerate(LOG_GROUPS)
}

Vec = tuple[float, ...] | list[float]


def log_row(t_s: float, pos_m: Vec, vel_m_s: Vec, euler_rad: Vec, omega_body_rad_s: Vec,
            reference: Vec, ideal_m: Vec, attitude_ref_rad: Vec, v_m_s2: Vec, u: Vec,
            rotor_rad_s: Vec, rotor_cmd_rad_s: Vec) -> tuple[float, ...]:
    """One row laid out as ``COLUMNS``: one argument per group of ``LOG_GROUPS``."""
    return (t_s, *pos_m, *vel_m_s, *euler_rad, *omega_body_rad_s, *reference, *ideal_m,
            *attitude_ref_rad, *v_m_s2, *u, *rotor_rad_s, *rotor_cmd_rad_s)


Columns = Mapping[str, np.ndarray]


def rows_to_columns(rows: list[tuple[float, ...]]) -> dict[str, np.ndarray]:
    """Column arrays of rows laid out as ``COLUMNS``."""
    data = np.asarray(rows, dtype=float).reshape(-1, len(COLUMNS))
    return {name: data[:, i] for i, name in enumerate(COLUMNS)}


#: The CSV's text: one header line of names, values as C's ``%.9g``, comma-separated. The
#: definition of the file; the streamed writer (``qfsitl.analysis.log_file``) writes the
#: same bytes with a compiled twin of this format (``qfsitl.math.printf_g``).
CSV_FORMAT = "%.9g"
CSV_DELIMITER = ","


def write_csv(columns: Columns, path: str | Path) -> None:
    """CSV with a header line of column names, the whole run at once."""
    names = [c for c in COLUMNS if c in columns]
    data = np.column_stack([columns[c] for c in names])
    np.savetxt(path, data, delimiter=CSV_DELIMITER, header=CSV_DELIMITER.join(names),
               comments="", fmt=CSV_FORMAT)


def columns_of(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Column arrays (views) of a block of rows laid out as ``COLUMNS``."""
    return {name: rows[:, i] for i, name in enumerate(COLUMNS)}


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a CSV written by ``write_csv`` or streamed (a line cut short by a killed
    writer is left out: the file reads up to its last complete row)."""
    import io

    import pyarrow as pa
    import pyarrow.csv as pcsv

    data = Path(path).read_bytes()
    head, _, body = data.partition(b"\n")
    names = head.decode().strip().split(CSV_DELIMITER)
    body = body[:body.rfind(b"\n") + 1]
    if not body:
        return {n: np.zeros(0) for n in names}
    table = pcsv.read_csv(
        io.BytesIO(body), read_options=pcsv.ReadOptions(column_names=names),
        parse_options=pcsv.ParseOptions(delimiter=CSV_DELIMITER),
        convert_options=pcsv.ConvertOptions(column_types={n: pa.float64() for n in names}))
    return {n: table[n].to_numpy(zero_copy_only=False).astype(float) for n in names}
