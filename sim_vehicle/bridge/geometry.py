"""Rotor geometry as data: the paper's "+" quad and each flight stack's motor order.

A geometry lists its rotors in the order of the stack's outputs (PX4: ``CA_ROTORn`` /
``HIL_ACTUATOR_CONTROLS.controls[n]``; ArduPilot: motor n+1 = ``SERVO(n+1)`` = ``pwm[n]`` of
the JSON servo packet), each with a position in body **FRD** (x forward, y right, z down,
metres) and a spin direction seen from above (``+1`` CCW, ``-1`` CW).

Sign conventions, read from the sources (paths in the stacks' trees):

- **Paper** (``sim_vehicle/dynamics.py``): ``U2 = b l (Ω4² − Ω2²)`` about body x (FLU),
  ``U3 = b l (Ω3² − Ω1²)`` about body y (left), ``U4 = d(−Ω1² + Ω2² − Ω3² + Ω4²)`` about
  body z (up). A rotor at FLU (x, y) with thrust T along +z gives torque (y T, −x T): rotor 4
  (+U2) is left, 2 right, 3 (+U3) back, 1 front. A rotor spinning CCW seen from above makes
  the reaction torque −z (FLU), so rotors 1 and 3 (−d Ω² in U4) spin CCW, 2 and 4 CW.
  ``test_geometry`` checks this reading against the dynamics kernel itself.
- **PX4** (``src/modules/control_allocator/VehicleActuatorEffectiveness/
  ActuatorEffectivenessRotors.cpp``): axis (0, 0, −1) FRD, ``moment = ct (p × axis) − ct km
  axis``; ``module.yaml``: ``CA_ROTORn_KM`` "positive for a rotor with CCW rotation".
  Airframes ``ROMFS/px4fmu_common/init.d/airframes/5001_quad_+`` (rotor 0 right, 1 left,
  2 front, 3 back; KM +, +, −, −) and ``init.d-posix/airframes/10016_none_iris`` (quad X:
  0 front-right CCW, 1 rear-left CCW, 2 front-left CW, 3 rear-right CW).
- **ArduPilot** (``libraries/AP_Motors/AP_MotorsMatrix.cpp``, ``setup_quad_matrix``):
  ``add_motor(angle°, yaw_factor)`` with the angle from the nose, positive to the right;
  roll factor ``cos(angle + 90°)``, pitch factor ``cos(angle)``; ``AP_MotorsMatrix.h``:
  ``YAW_FACTOR_CCW = +1``, ``YAW_FACTOR_CW = −1``. PLUS (FRAME_TYPE 0): M1 90° CCW, M2 −90°
  CCW, M3 0° CW, M4 180° CW. PLUSREV (FRAME_TYPE 6, "plus with reversed motor directions"):
  the same positions, spins reversed. X (FRAME_TYPE 1): M1 45° CCW, M2 −135° CCW, M3 −45° CW,
  M4 135° CW.

Both stacks' stock "+" spin front/back **CW**, the paper's spin them **CCW**: flown with a
stock "+" mixer, every yaw command would turn the paper's vehicle the wrong way. So the
bridge flies the paper's vehicle with ArduPilot's **PLUSREV** and, on PX4, with the stock
"+" order and the KM signs reversed (``PX4_PLUS_QFSITL``, shipped in
``sim_vehicle/data/px4/qfsitl_plus.params``): the mixer then matches the physics exactly.
``rotor_map`` refuses a geometry whose positions or spins do not match the vehicle's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from qfsitl.mavlink.frames import vec_flu_to_frd, vec_frd_to_flu

Vec3 = tuple[float, float, float]

CCW = 1
CW = -1


@dataclass(frozen=True)
class Rotor:
    """One rotor: position in body FRD [m] (z = 0 plane) and spin seen from above."""

    pos_frd_m: tuple[float, float]
    spin: int  # +1 CCW, -1 CW (seen from above)

    @property
    def pos_flu_m(self) -> tuple[float, float]:
        """Position in body FLU [m]."""
        x, y, _ = vec_frd_to_flu((self.pos_frd_m[0], self.pos_frd_m[1], 0.0))
        return (x, y)

    @property
    def bearing_rad(self) -> float:
        """Direction from the centre, from the nose, positive to the right (FRD yaw) [rad]."""
        return math.atan2(self.pos_frd_m[1], self.pos_frd_m[0])


@dataclass(frozen=True)
class RotorGeometry:
    """Rotors in a stack's output order (index 0 = first output)."""

    name: str
    rotors: tuple[Rotor, ...]
    source: str = ""  # where the order and spins come from

    def __len__(self) -> int:
        return len(self.rotors)

    def scaled(self, arm_length_m: float, name: str | None = None) -> RotorGeometry:
        """The same directions and spins with every rotor at ``arm_length_m`` from the centre."""
        rotors = tuple(
            Rotor((round(arm_length_m * math.cos(r.bearing_rad), 12),
                   round(arm_length_m * math.sin(r.bearing_rad), 12)), r.spin)
            for r in self.rotors
        )
        return RotorGeometry(name or self.name, rotors, self.source)

    def body_torque_frd_n_m(self, thrust_n: tuple[float, ...], km_m: float) -> Vec3:
        """Body torque [N m] in FRD from per-rotor thrusts [N] (same order as ``rotors``).

        Thrust acts along −z FRD (up); a rotor's drag torque is ``km_m`` × thrust and its
        reaction on the body is +z FRD (clockwise seen from above) for a CCW rotor.
        """
        tx = ty = tz = 0.0
        for r, t in zip(self.rotors, thrust_n, strict=True):
            x, y = r.pos_frd_m
            # p × (0, 0, −T) = (−y T, x T, 0)
            tx += -y * t
            ty += x * t
            tz += r.spin * km_m * t
        return (tx, ty, tz)


def _from_angles(name: str, defs: tuple[tuple[float, int], ...], source: str) -> RotorGeometry:
    """ArduPilot ``MotorDef`` style: (angle from the nose, +right [deg], yaw factor ±1)."""
    rotors = tuple(
        Rotor((math.cos(math.radians(a)), math.sin(math.radians(a))), int(spin)) for a, spin in defs
    )
    return RotorGeometry(name, rotors, source)


def _from_px4(name: str, defs: tuple[tuple[float, float, float], ...], source: str
              ) -> RotorGeometry:
    """PX4 ``CA_ROTORn_PX/PY/KM`` style (FRD position, KM > 0 = CCW)."""
    rotors = tuple(Rotor((px, py), CCW if km > 0 else CW) for px, py, km in defs)
    return RotorGeometry(name, rotors, source)


#: The paper's "+" quad, rotors 1..4 as in ``sim_vehicle/dynamics.py`` (unit arm; use
#: ``scaled(params.arm_length_m)``): 1 front CCW, 2 right CW, 3 back CCW, 4 left CW.
PAPER_PLUS = RotorGeometry(
    "paper +",
    (
        Rotor((1.0, 0.0), CCW),
        Rotor((0.0, 1.0), CW),
        Rotor((-1.0, 0.0), CCW),
        Rotor((0.0, -1.0), CW),
    ),
    "sim_vehicle/dynamics.py: U2 = b l (Ω4² − Ω2²), U3 = b l (Ω3² − Ω1²), "
    "U4 = d(−Ω1² + Ω2² − Ω3² + Ω4²)",
)

#: PX4 stock "+" (airframe 5001_quad_+): front/back CW — opposite to the paper's spins.
PX4_PLUS = _from_px4(
    "PX4 +",
    ((0.0, 1.0, 0.05), (0.0, -1.0, 0.05), (1.0, 0.0, -0.05), (-1.0, 0.0, -0.05)),
    "ROMFS/px4fmu_common/init.d/airframes/5001_quad_+",
)

#: PX4 "+" with the stock motor order and the spins of the paper's vehicle (KM signs
#: reversed): what ``sim_vehicle/data/px4/qfsitl_plus.params`` configures.
PX4_PLUS_QFSITL = _from_px4(
    "PX4 + (qfsitl, reversed spins)",
    ((0.0, 1.0, -0.05), (0.0, -1.0, -0.05), (1.0, 0.0, 0.05), (-1.0, 0.0, 0.05)),
    "5001_quad_+ order, KM signs reversed (sim_vehicle/data/px4/qfsitl_plus.params)",
)

#: PX4 quad X (airframes 4001_quad_x and 10016_none_iris, same order and spins).
PX4_X = _from_px4(
    "PX4 X",
    ((1.0, 1.0, 0.05), (-1.0, -1.0, 0.05), (1.0, -1.0, -0.05), (-1.0, 1.0, -0.05)),
    "ROMFS/px4fmu_common/init.d/airframes/4001_quad_x, init.d-posix/airframes/10016_none_iris",
)

#: ArduPilot QUAD/PLUS (FRAME_CLASS 1, FRAME_TYPE 0): front/back CW — opposite to the paper.
AP_PLUS = _from_angles(
    "ArduPilot PLUS", ((90, CCW), (-90, CCW), (0, CW), (180, CW)),
    "libraries/AP_Motors/AP_MotorsMatrix.cpp setup_quad_matrix MOTOR_FRAME_TYPE_PLUS",
)

#: ArduPilot QUAD/PLUSREV (FRAME_TYPE 6): the paper's spins. The bridge's choice.
AP_PLUSREV = _from_angles(
    "ArduPilot PLUSREV", ((90, CW), (-90, CW), (0, CCW), (180, CCW)),
    "libraries/AP_Motors/AP_MotorsMatrix.cpp setup_quad_matrix MOTOR_FRAME_TYPE_PLUSREV",
)

#: ArduPilot QUAD/X (FRAME_TYPE 1).
AP_X = _from_angles(
    "ArduPilot X", ((45, CCW), (-135, CCW), (-45, CW), (135, CW)),
    "libraries/AP_Motors/AP_MotorsMatrix.cpp setup_quad_matrix MOTOR_FRAME_TYPE_X",
)

#: Every geometry known here, by a short key.
GEOMETRIES: dict[str, RotorGeometry] = {
    "paper_plus": PAPER_PLUS,
    "px4_plus": PX4_PLUS,
    "px4_plus_qfsitl": PX4_PLUS_QFSITL,
    "px4_x": PX4_X,
    "ap_plus": AP_PLUS,
    "ap_plusrev": AP_PLUSREV,
    "ap_x": AP_X,
}

#: ArduPilot FRAME_TYPE of each ArduPilot geometry (FRAME_CLASS 1 = quad).
AP_FRAME_TYPE: dict[str, int] = {"ap_plus": 0, "ap_x": 1, "ap_plusrev": 6}


class GeometryMismatchError(ValueError):
    """A stack geometry's rotors do not sit where, or spin as, the vehicle's do."""


def rotor_map(stack: RotorGeometry, vehicle: RotorGeometry = PAPER_PLUS,
              tol_rad: float = math.radians(1.0)) -> tuple[int, ...]:
    """Stack output index -> vehicle rotor index (0-based), matched by bearing and spin.

    Raises ``GeometryMismatchError`` if a stack rotor has no vehicle rotor in the same direction
    (within ``tol_rad``) or spins the other way, or if the counts differ.
    """
    if len(stack) != len(vehicle):
        raise GeometryMismatchError(
            f"{stack.name}: {len(stack)} rotors, vehicle has {len(vehicle)}"
        )
    mapping: list[int] = []
    for i, r in enumerate(stack.rotors):
        match = None
        for j, v in enumerate(vehicle.rotors):
            d = math.atan2(math.sin(r.bearing_rad - v.bearing_rad),
                           math.cos(r.bearing_rad - v.bearing_rad))
            if abs(d) <= tol_rad:
                match = j
                break
        if match is None:
            raise GeometryMismatchError(
                f"{stack.name}: output {i} at {math.degrees(r.bearing_rad):.0f}° has no rotor of "
                f"{vehicle.name} there"
            )
        if vehicle.rotors[match].spin != r.spin:
            raise GeometryMismatchError(
                f"{stack.name}: output {i} spins {'CCW' if r.spin > 0 else 'CW'}, rotor "
                f"{match + 1} of {vehicle.name} spins the other way"
            )
        mapping.append(match)
    if sorted(mapping) != list(range(len(vehicle))):
        raise GeometryMismatchError(f"{stack.name}: outputs map twice onto one rotor: {mapping}")
    return tuple(mapping)


def paper_inputs(omega_rad_s: tuple[float, float, float, float], thrust_factor_n_s2: float,
                 drag_factor_n_m_s2: float, arm_length_m: float) -> tuple[float, float, float,
                                                                          float]:
    """The paper's input map (§II): (U1 [N], U2, U3, U4 [N m], body FLU) from Ω1..Ω4 [rad/s]."""
    b, d, l = thrust_factor_n_s2, drag_factor_n_m_s2, arm_length_m
    s1, s2, s3, s4 = (w * w for w in omega_rad_s)
    return (b * (s1 + s2 + s3 + s4), b * l * (s4 - s2), b * l * (s3 - s1),
            d * (-s1 + s2 - s3 + s4))


def paper_torque_frd_n_m(omega_rad_s: tuple[float, float, float, float],
                         thrust_factor_n_s2: float, drag_factor_n_m_s2: float,
                         arm_length_m: float) -> Vec3:
    """(U2, U3, U4) of ``paper_inputs`` expressed in body FRD [N m]."""
    _, u2, u3, u4 = paper_inputs(omega_rad_s, thrust_factor_n_s2, drag_factor_n_m_s2,
                                 arm_length_m)
    return vec_flu_to_frd((u2, u3, u4))


def outputs_to_rotor_commands(outputs: tuple[float, ...] | list[float], mapping: tuple[int, ...],
                              omega_max_rad_s: float) -> tuple[float, float, float, float]:
    """Stack outputs in [0, 1] (stack order) -> rotor speed commands Ω [rad/s], vehicle order.

    Rotor speed is linear in the command (Ω = c Ω_max, ``sim_vehicle/dynamics.py``); values
    are clamped to [0, 1]. The caller refuses non-finite outputs before calling this.
    """
    omega = [0.0, 0.0, 0.0, 0.0]
    for i, j in enumerate(mapping):
        c = outputs[i]
        omega[j] = (0.0 if c < 0.0 else 1.0 if c > 1.0 else c) * omega_max_rad_s
    return (omega[0], omega[1], omega[2], omega[3])
