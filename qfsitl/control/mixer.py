"""Mixer: (U1..U4) -> rotor speeds Ω1..Ω4 (§II), with a desaturation order.

Inverse of the paper's input map (b, l, d are the controller's estimates)::

    Ω1² = U1/4b - U3/2bl - U4/4d        Ω2² = U1/4b - U2/2bl + U4/4d
    Ω3² = U1/4b + U3/2bl - U4/4d        Ω4² = U1/4b + U2/2bl + U4/4d

When the rotors cannot deliver: thrust is clamped to what four rotors give, then roll/pitch
torque is scaled down only if it does not fit even with zero yaw, and yaw torque is shed
first (clamped to what fits around thrust and roll/pitch). Large yaw steps therefore
saturate yaw only (d is small), as docs/design.md asks ("The paper's rough edges").
"""

from __future__ import annotations

import math

from qfsitl.control.estimates import Estimates
from qfsitl.math.jit import kernel


@kernel
def mix(b, bl, d, w2_min, w2_max, u1, u2, u3, u4):  # noqa: ANN001, ANN201
    """Rotor speeds (rad/s) Ω1..Ω4 followed by the achieved U1..U4 (8 floats), for the
    factors b, b·l, d and the range of Ω² [``w2_min``, ``w2_max``]."""
    lo, hi = w2_min, w2_max
    # thrust share per rotor, clamped to the range
    c = u1 / (4.0 * b)
    c = lo if c < lo else hi if c > hi else c
    # roll/pitch: Ω² offsets ±a (rotors 2/4), ±e (rotors 1/3); fit with zero yaw
    a = u2 / (2.0 * bl)
    e = u3 / (2.0 * bl)
    room = min(c - lo, hi - c)
    m = max(abs(a), abs(e))
    if m > room:
        k = room / m if m > 0.0 else 0.0
        a *= k
        e *= k
    # yaw: +y on rotors 2/4, -y on rotors 1/3; the largest |y| that keeps all in range
    y = u4 / (4.0 * d)
    if y > 0.0:
        y_max = min(hi - (c - a), hi - (c + a), (c - e) - lo, (c + e) - lo)
        y = min(y, max(y_max, 0.0))
    elif y < 0.0:
        y_min = -min((c - a) - lo, (c + a) - lo, hi - (c - e), hi - (c + e))
        y = max(y, min(y_min, 0.0))
    s1 = c - e - y
    s2 = c - a + y
    s3 = c + e - y
    s4 = c + a + y
    return (
        math.sqrt(s1 if s1 > 0.0 else 0.0), math.sqrt(s2 if s2 > 0.0 else 0.0),
        math.sqrt(s3 if s3 > 0.0 else 0.0), math.sqrt(s4 if s4 > 0.0 else 0.0),
        4.0 * b * c, 2.0 * bl * a, 2.0 * bl * e, 4.0 * d * y,
    )


class Mixer:
    """Pure: U in, Ω out (and the U that the Ω actually realise)."""

    def __init__(self, est: Estimates) -> None:
        self.b = est.thrust_factor_n_s2
        self.bl = est.thrust_factor_n_s2 * est.arm_length_m
        self.d = est.drag_factor_n_m_s2
        self.w2_min = est.omega_min_rad_s**2
        self.w2_max = est.omega_max_rad_s**2

    def mix(self, u1: float, u2: float, u3: float, u4: float) -> tuple[float, ...]:
        """Rotor speeds (rad/s) Ω1..Ω4 followed by the achieved U1..U4."""
        return mix(self.b, self.bl, self.d, self.w2_min, self.w2_max, u1, u2, u3, u4)

    def forward(self, omega_rad_s: tuple[float, float, float, float]) -> tuple[float, ...]:
        """U1..U4 of rotor speeds (§II), for tests and logging."""
        s1, s2, s3, s4 = (w * w for w in omega_rad_s)
        return (
            self.b * (s1 + s2 + s3 + s4), self.bl * (s4 - s2), self.bl * (s3 - s1),
            self.d * (-s1 + s2 - s3 + s4),
        )
