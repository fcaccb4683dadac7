"""The paper's Figs. 2-5 as one set of checks: which missions each figure flies, what the
paper says it shows, and the tolerance of each claim, with the theory behind it.

Pure: flights come in (from ``simulate``, the SITL processes or a real flight stack), checks
and identified loops come out. ``qfsitl paper`` flies the missions and writes the report;
``tests/test_figures.py`` asserts the same tolerances on ``simulate``.

Tolerances (one place):

- each mission's own ``check`` section (RMS and max of actual − ideal, fractions of a step);
- Fig. 2 without the yaw compensator: horizontal RMS ≥ ``NO_COMPENSATOR_FACTOR`` × with it;
  the yaw settles on its reference within ``YAW_SETTLED_TOL_RAD``;
- Fig. 3: responses normalised by their amplitude coincide within ``SCALING_TOL`` plus each
  flight's hover noise divided by its amplitude (``scaling_limit``: the small flight's noise
  is magnified by its small amplitude, and is no part of the response to the reference);
- Fig. 4: stable (tilt below ``STABLE_TILT_RAD``); with inertia estimates k × the true ones
  the PD gains (∝ Ĵ) act on J, so the attitude loop's ωn and ζ both grow by √k;
- Fig. 5: PD settles g(m/m̂ − 1)/kp below the reference (§V's error equation), within
  ``OFFSET_REL_TOL``; PID within ``INTEGRAL_OFFSET_TOL_M`` of it;
- the loops identify as designed (§V: attitude 4.24 Hz / ζ 1, position 0.27 Hz / ζ 0.86)
  within ``IDENTIFICATION_REL_TOL``; the √k-shifted attitude loop within
  ``IDENTIFICATION_REL_TOL`` · √k (the nominal loop's error comes from motor lag and
  sampling, both relative to ωn, which is √k larger there);
- through a flight stack, the attitude loop as the stack's cascade runs the design
  (``stack_attitude_prediction``: its loop rate, the rate controller one loop behind, the
  loops the setpoint takes, ``STACK_LOOPS``), within how far the fit moves when the
  companion's answer takes from none to one of its periods.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qfsitl.analysis.identify import (
    fit_second_order,
    fit_second_order_to_input,
)
from qfsitl.analysis.metrics import check_tolerances
from qfsitl.compose.blocks import controller_config, vehicle_params
from qfsitl.compose.identification import EULER_AXES, identify_attitude_loop
from qfsitl.control.gains import position_gains
from qfsitl.mission import Mission
from qfsitl.runtime.exit_codes import EXIT_MODE_LOST, EXIT_VEHICLE_LOST
from sim_vehicle.bridge.rates import PAPER_STACK_RATES, STACK_RATE_PROFILES, StackRates

NO_COMPENSATOR_FACTOR = 10.0
#: Why Fig. 2's flight without the compensator may lose the vehicle
#: (missions/steps_no_yaw_compensation.yaml): at yaw 60° one mode of the linear PD loop has
#: ζ ≈ 0.18 and the attitude loop's lag takes the rest, so the horizontal error grows as a
#: ≈ 0.4 Hz oscillation until the vehicle is lost. In process the vehicle flies on to the
#: mission's end whatever it hits; through a stack, the stack ends it (ArduCopter's EKF3
#: gave up its position in the tumble, and the companion, without estimates, landed it).
NO_COMPENSATOR_LOSS = ("without the compensator at yaw 60° the loop's error grows until the "
                       "vehicle is lost (missions/steps_no_yaw_compensation.yaml)")
#: The exit statuses of a flight that ended with the vehicle lost: no estimate any more
#: (``EXIT_VEHICLE_LOST``) or the stack took it out of the companion's mode (a failsafe,
#: ``EXIT_MODE_LOST``). Any other end of a flight that may lose the vehicle (interrupted,
#: bad input, a check) is not a loss and leaves it not judged.
LOSS_EXITS = frozenset({EXIT_VEHICLE_LOST, EXIT_MODE_LOST})
YAW_SETTLED_TOL_RAD = 0.01
YAW_SETTLE_S = 3.0  # the attitude loop (4.24 Hz, ζ 1) settles a yaw step well within this
SCALING_TOL = 0.03
STABLE_TILT_RAD = 0.5
OFFSET_REL_TOL = 0.05
INTEGRAL_OFFSET_TOL_M = 1e-3
IDENTIFICATION_REL_TOL = 0.05
#: Through a flight stack the attitude step is held this long [s] (the experiment of
#: ``qfsitl.apps.offboard.attitude_steps``): a 4.24 Hz, ζ 1 loop has (1 + ωn t) e^(−ωn t)
#: < 2e-6 of the step left after 0.6 s; a 0.1 rad tilt held that long drifts ~0.2 m.
STACK_STEP_HOLD_S = 0.6
#: Figures that test the paper's own attitude loop: not applicable through a stack.
NOT_THROUGH_A_STACK = {
    4: "Fig. 4 tests the paper's attitude loop with inertia estimates 3× the true ones; "
       "through a flight stack the stack closes attitude with gains derived from the true "
       "inertias (sim_vehicle/bridge/tuning.py), so the mission's inertia estimate acts on "
       "nothing",
}
ATTITUDE_STEP_RAD = (0.1, 0.1, 0.02)  # roll, pitch, yaw steps of the attitude experiment


@dataclass(frozen=True)
class PaperRun:
    """One flight of a figure: a key, its mission file (in ``missions/``) and its label;
    ``may_lose``: why the design says this flight can lose the vehicle (a flight that
    ended with it lost is then judged on what it flew; None: it must run to the end)."""

    key: str
    mission_file: str
    label: str
    may_lose: str | None = None


@dataclass(frozen=True)
class PaperFigure:
    """A figure of §V: its caption (quoted), what it must show, and its flights."""

    number: int
    caption: str
    shows: str
    runs: tuple[PaperRun, ...]


FIGURES: tuple[PaperFigure, ...] = (
    PaperFigure(2, "Step response with and without yaw-compensator: reference signal (dotted "
                   "line), ideal response (dashed line), actual output with yaw compensator "
                   "(solid line) and actual output without yaw compensator (dash-dotted line).",
                "with the compensator the actual response follows the ideal one; without it "
                "the axes couple and the error is far larger",
                (PaperRun("steps", "steps.yaml", "with yaw compensator"),
                 PaperRun("steps_no_yaw_compensation", "steps_no_yaw_compensation.yaml",
                          "without yaw compensator", may_lose=NO_COMPENSATOR_LOSS))),
    PaperFigure(3, "Step response of positioning control loop for small and large reference "
                   "variations: reference signal (dotted line), ideal response (dashed line, "
                   "overlapped) and actual output (solid line).",
                "the loop is linearised: responses scaled by their amplitude coincide",
                (PaperRun("steps_small", "steps_small.yaml", "0.5 m steps"),
                 PaperRun("steps_large", "steps_large.yaml", "5 m steps"))),
    PaperFigure(4, "The case of overestimated inertias (3 times the real value): reference "
                   "signal (dotted line), ideal response (dashed line) and actual output "
                   "(solid line).",
                "still stable and close to the ideal response",
                (PaperRun("inertia_x3", "inertia_x3.yaml", "inertia estimates 3×"),)),
    PaperFigure(5, "Comparison between flat control system with and without integral action in "
                   "case of underestimated mass (20% less than the real value): reference "
                   "signal (dotted line), ideal response (dashed line) and actual output "
                   "signals (solid lines).",
                "PD settles g(m/m̂ − 1)/kp below the reference; integral action removes it",
                (PaperRun("mass_low_pd", "mass_low_pd.yaml", "PD"),
                 PaperRun("mass_low_pid", "mass_low_pid.yaml", "PID"))),
)


@dataclass
class Flight:
    """A flown mission: its log columns and metrics (``metrics["complete"]`` False when the
    flight did not finish)."""

    mission: Mission
    columns: Mapping[str, np.ndarray]
    metrics: dict[str, Any]

    @property
    def complete(self) -> bool:
        """True when the flight ran to the end of the mission."""
        return bool(self.metrics.get("complete", True)) and self.flown

    @property
    def flown(self) -> bool:
        """The flight has a log of the mission (at least two periods), complete or not."""
        return len(self.columns.get("t", ())) > 1

    @property
    def lost_at_s(self) -> float | None:
        """Mission time [s] of the last period flown when the flight ended with the vehicle
        lost (its exit status one of ``LOSS_EXITS``); None otherwise."""
        if self.complete or not self.flown or self.metrics.get("exit_status") not in LOSS_EXITS:
            return None
        return float(self.columns["t"][-1])


@dataclass
class Check:
    """One claim: what was measured, what is required, and whether it holds (None: not
    checked, e.g. a flight that did not complete)."""

    figure: str
    name: str
    measured: str
    required: str
    passed: bool | None
    applicable: bool = True  # False: the claim does not apply here (``measured`` says why)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"figure": self.figure, "name": self.name, "measured": self.measured,
                "required": self.required, "passed": self.passed,
                "applicable": self.applicable}


@dataclass
class LoopId:
    """A loop's design poles beside the identified ones."""

    loop: str
    source: str
    design_hz: float
    design_zeta: float
    identified_hz: float
    identified_zeta: float
    checked: bool = True
    tolerance: float = IDENTIFICATION_REL_TOL

    @property
    def passed(self) -> bool | None:
        """Within ``tolerance`` of the design (None when only shown)."""
        if not self.checked:
            return None
        return (_rel(self.identified_hz, self.design_hz) <= self.tolerance
                and _rel(self.identified_zeta, self.design_zeta) <= self.tolerance)

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"loop": self.loop, "source": self.source, "tolerance": self.tolerance,
                "design_hz": self.design_hz,
                "design_zeta": self.design_zeta, "identified_hz": self.identified_hz,
                "identified_zeta": self.identified_zeta, "passed": self.passed}


@dataclass
class PaperResult:
    """Every check and identified loop of the figures flown."""

    checks: list[Check] = field(default_factory=list)
    loops: list[LoopId] = field(default_factory=list)
    theory: dict[str, Any] = field(default_factory=dict)

    @property
    def all_passed(self) -> bool:
        """True when every check and checked loop holds (not-checked counts as failed)."""
        return (all(c.passed is True for c in self.checks if c.applicable)
                and all(loop.passed is not False for loop in self.loops))


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def _pct(x: float) -> str:
    return f"{x * 100:.2f} %"


def _mission_checks(fig: str, key: str, flight: Flight) -> list[Check]:
    c = flight.mission.check
    out = []
    for axis in c.axes:
        m = flight.metrics["axes"][axis]
        if m["amplitude_m"] <= 0:  # no step on this axis: no fraction to judge
            continue
        fails = check_tolerances(flight.metrics, [axis], c.rms_fraction, c.max_fraction)
        out.append(Check(fig, f"{key}: {axis} actual − ideal (RMS / max of the step)",
                         f"{_pct(m['rms_fraction'])} / {_pct(m['max_fraction'])}",
                         f"≤ {_pct(c.rms_fraction)} / ≤ {_pct(c.max_fraction)}", not fails))
    return out


def horizontal_rms_m(cols: Mapping[str, np.ndarray]) -> float:
    """RMS of the horizontal distance between actual and ideal, m."""
    return float(np.sqrt(np.mean((cols["x"] - cols["x_ideal"]) ** 2
                                 + (cols["y"] - cols["y_ideal"]) ** 2)))


def _until(cols: Mapping[str, np.ndarray], t_end_s: float) -> dict[str, np.ndarray]:
    """The log's rows up to ``t_end_s`` [s] (all of them for inf)."""
    keep = cols["t"] <= t_end_s
    return {k: v[keep] for k, v in cols.items()}


def _changes_s(cols: Mapping[str, np.ndarray], name: str) -> np.ndarray:
    """The times [s] at which the reference column ``name`` changes value."""
    return cols["t"][1:][np.abs(np.diff(cols[name])) > 1e-9]


def yaw_settled_error_rad(cols: Mapping[str, np.ndarray]) -> float:
    """Largest |ψ − ψ_ref| (wrapped) once ``YAW_SETTLE_S`` has passed since the last change
    of the yaw reference."""
    t, ref = cols["t"], cols["psi_ref"]
    changes = _changes_s(cols, "psi_ref")
    last_change = np.full(t.size, -np.inf)
    if changes.size:
        idx = np.searchsorted(changes, t, side="right") - 1
        last_change = np.where(idx >= 0, changes[np.clip(idx, 0, None)], -np.inf)
    settled = t - np.maximum(last_change, t[0]) >= YAW_SETTLE_S
    err = np.angle(np.exp(1j * (cols["psi"] - ref)))
    return float(np.max(np.abs(err[settled]))) if settled.any() else float("nan")


def hover_noise_m(cols: Mapping[str, np.ndarray], axis: str) -> float:
    """Largest |actual − ideal| [m] of ``axis`` while the vehicle only hovers: from
    ``YAW_SETTLE_S`` after the last change of the yaw reference (or the flight's start)
    before the first position step, to that step. There the loop responds to nothing, so
    what the flight shows is its noise (through a flight stack, mostly the estimate's: the
    stack's EKF on GPS, accelerometers and barometer). 0 when the flight has no such window
    (no allowance)."""
    t = cols["t"]
    steps = [c for c in (_changes_s(cols, f"{a}_ref") for a in "xyz") if c.size]
    first_step = min(float(c[0]) for c in steps) if steps else float(t[-1])
    yaw = _changes_s(cols, "psi_ref")
    yaw = yaw[yaw < first_step]
    start = (float(yaw[-1]) if yaw.size else float(t[0])) + YAW_SETTLE_S
    hover = (t >= start) & (t < first_step)
    err = np.abs(cols[axis][hover] - cols[f"{axis}_ideal"][hover])
    err = err[np.isfinite(err)]  # a period without a sample: none of the noise
    return float(np.max(err)) if err.size else 0.0


def normalised_mismatch(small: Mapping[str, np.ndarray], a_small: float,
                        large: Mapping[str, np.ndarray], a_large: float, axis: str) -> float:
    """Largest difference of the two responses normalised by their amplitudes (``large``
    interpolated onto ``small``'s times).

    A response is measured from the reference's start (the operating point both flights
    start from, where the ideal response starts): (y − y°(0)) / A. The flight's own first
    sample would carry where it happened to start into every later sample; through a flight
    stack that is wherever the companion's settle left it (``qfsitl.apps.offboard.approach``),
    a free response that the loop removes, not a part of the response to the reference."""
    ref = f"{axis}_ref"
    ns = (small[axis] - small[ref][0]) / a_small
    nl = np.interp(small["t"], large["t"], (large[axis] - large[ref][0]) / a_large)
    return float(np.max(np.abs(ns - nl)))


def scaling_limit(small: Mapping[str, np.ndarray], a_small: float,
                  large: Mapping[str, np.ndarray], a_large: float, axis: str) -> float:
    """The largest ``normalised_mismatch`` that still shows the loop linearised:
    ``SCALING_TOL`` (what the linearisation leaves) plus each flight's hover noise
    (``hover_noise_m``) divided by its amplitude. Noise n on a flight of amplitude A reads
    n / A in its normalised response whatever the loop does, and the two flights' noises
    are independent, so in the worst case they add: 0.5 mm of noise in process is 0.1 % of
    the 0.5 m step; through a flight stack its EKF's 1-7 mm are 0.2-1.5 %, as large as the
    margin the paper's own loop leaves under ``SCALING_TOL`` (2.2-2.7 % used). A flight noisy
    enough to widen it much fails its own mission check first (max ``check.max_fraction`` of
    the step from the ideal, 8 %), and both flights' responses are still compared whole."""
    return (SCALING_TOL + hover_noise_m(small, axis) / a_small
            + hover_noise_m(large, axis) / a_large)


def pd_offset_theory_m(mission: Mission) -> float:
    """§V's error equation: with PD on z and m̂ = s·m, z settles g(1/s − 1)/kp below."""
    cfg = controller_config(mission.controller)
    kp = position_gains(cfg.position, integral=False).kp
    g = vehicle_params(mission).gravity_m_s2
    return g * (1.0 / mission.controller.estimates.mass_scale - 1.0) / kp


def _fig2(f: Mapping[str, Flight]) -> list[Check]:
    w, wo = f["steps"], f["steps_no_yaw_compensation"]
    out = _mission_checks("2", "steps", w)
    yaw = yaw_settled_error_rad(w.columns)
    out.append(Check("2", "steps: ψ settles on its reference (60°)", f"{math.degrees(yaw):.2f}°",
                     f"≤ {math.degrees(YAW_SETTLED_TOL_RAD):.2f}°", yaw <= YAW_SETTLED_TOL_RAD))
    lost = wo.lost_at_s
    t_end = math.inf if lost is None else lost
    ratio = (horizontal_rms_m(_until(wo.columns, t_end))
             / max(horizontal_rms_m(_until(w.columns, t_end)), 1e-12))
    ended = ("" if lost is None else
             f" over t ≤ {lost:.2f} s, where that flight ended with the vehicle lost (exit "
             f"{wo.metrics['exit_status']})")
    out.append(Check("2", "without compensator: horizontal RMS error ÷ with it" + ended,
                     f"{ratio:.1f}×", f"≥ {NO_COMPENSATOR_FACTOR:.0f}×",
                     ratio >= NO_COMPENSATOR_FACTOR))
    return out


def _fig3(f: Mapping[str, Flight]) -> list[Check]:
    small, large = f["steps_small"], f["steps_large"]
    out = []
    for axis in ("x", "y", "z"):
        a_s = small.metrics["axes"][axis]["amplitude_m"]
        a_l = large.metrics["axes"][axis]["amplitude_m"]
        d = normalised_mismatch(small.columns, a_s, large.columns, a_l, axis)
        limit = scaling_limit(small.columns, a_s, large.columns, a_l, axis)
        out.append(Check("3", f"{axis}: responses ÷ amplitude ({a_s:g} m vs {a_l:g} m) differ",
                         f"{_pct(d)}", f"≤ {_pct(SCALING_TOL)} + {_pct(limit - SCALING_TOL)} "
                         "(hover noise ÷ amplitude)", d <= limit))
    return out + _mission_checks("3", "steps_small", small) + _mission_checks("3", "steps_large",
                                                                              large)


def _fig4(f: Mapping[str, Flight]) -> list[Check]:
    x3 = f["inertia_x3"]
    tilt = float(max(np.max(np.abs(x3.columns["phi"])), np.max(np.abs(x3.columns["theta"]))))
    return [*_mission_checks("4", "inertia_x3", x3),
            Check("4", "stable: largest roll/pitch", f"{math.degrees(tilt):.1f}°",
                  f"< {math.degrees(STABLE_TILT_RAD):.1f}°", tilt < STABLE_TILT_RAD)]


def _fig5(f: Mapping[str, Flight]) -> list[Check]:
    pd, pid = f["mass_low_pd"], f["mass_low_pid"]
    theory = pd_offset_theory_m(pd.mission)
    sse = pd.metrics["axes"]["z"]["steady_state_error_m"]
    sse_i = pid.metrics["axes"]["z"]["steady_state_error_m"]
    return [
        Check("5", "PD: z offset below the reference vs g(m/m̂ − 1)/kp",
              f"{sse:.3f} m (theory {theory:.3f} m)", f"within {OFFSET_REL_TOL:.0%} of theory",
              _rel(sse, theory) <= OFFSET_REL_TOL),
        Check("5", "PID: z offset", f"{sse_i * 1000:.2f} mm",
              f"|·| ≤ {INTEGRAL_OFFSET_TOL_M * 1000:.0f} mm", abs(sse_i) <= INTEGRAL_OFFSET_TOL_M),
        *_mission_checks("5", "mass_low_pd", pd), *_mission_checks("5", "mass_low_pid", pid),
    ]


FIGURE_CHECKS: dict[int, Callable[[Mapping[str, Flight]], list[Check]]] = {
    2: _fig2, 3: _fig3, 4: _fig4, 5: _fig5,
}


def judged(run: PaperRun, flights: Mapping[str, Flight]) -> bool:
    """``run`` was flown so that its figure can judge it: to the end, or, if the design
    says it may lose the vehicle (``PaperRun.may_lose``), to where it ended with the vehicle
    lost (``Flight.lost_at_s``)."""
    f = flights.get(run.key)
    return f is not None and (f.complete or (run.may_lose is not None
                                             and f.lost_at_s is not None))


def figure_checks(figure: PaperFigure, flights: Mapping[str, Flight], *,
                  stack: str | None = None) -> list[Check]:
    """The figure's checks; all "not checked" when one of its flights is missing or did not
    complete; one "not applicable" with the reason when the figure does not apply through
    ``stack``."""
    if stack and figure.number in NOT_THROUGH_A_STACK:
        return [Check(str(figure.number), f"through {stack}",
                      f"not applicable: {NOT_THROUGH_A_STACK[figure.number]}", "—", None,
                      applicable=False)]
    broken = [r.key for r in figure.runs if not judged(r, flights)]
    if broken:
        return [Check(str(figure.number), f"flight {k} did not complete", "incomplete",
                      "a complete flight", None) for k in broken]
    return FIGURE_CHECKS[figure.number](flights)


def _uniform(t: np.ndarray, *series: np.ndarray) -> tuple[np.ndarray, ...]:
    """``series`` on a uniform grid of the log's median period: a companion that skipped a
    period (its row missing) leaves a gap the identification's simulation cannot take; the
    reference holds its value over the gap (zero-order hold, as it was sent), the output is
    interpolated."""
    dt = float(np.median(np.diff(t)))
    if np.allclose(np.diff(t), dt, rtol=1e-6, atol=1e-9):
        return (t, *series)
    grid = t[0] + dt * np.arange(round((t[-1] - t[0]) / dt) + 1)
    held = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, t.size - 1)
    ref, *rest = series
    return (grid, ref[held], *(np.interp(grid, t, s) for s in rest))


def position_loops(flight: Flight) -> list[LoopId]:
    """x, y, z identified from a whole flight: logged reference → logged output."""
    design = flight.mission.controller.position
    out = []
    for axis in ("x", "y", "z"):
        cols = flight.columns
        t, ref, y = _uniform(cols["t"], cols[f"{axis}_ref"], cols[axis])
        hz, zeta = fit_second_order_to_input(t, ref, y,
                                             guess=(design.natural_frequency_hz * 0.8, 0.7))
        out.append(LoopId(f"position {axis}", f"flight {flight.mission.name}",
                          design.natural_frequency_hz, design.damping, hz, zeta))
    return out


def attitude_loops(mission: Mission, *, inertia_scale: float = 1.0,
                   axes: tuple[int, ...] = (0, 1, 2)) -> list[LoopId]:
    """The attitude loop's step experiment on the mission's controller; with inertia
    estimates ``inertia_scale`` × the true ones the design is the √scale-shifted loop."""
    d = mission.controller.attitude
    k = math.sqrt(inertia_scale)
    source = "attitude step experiment" + (f", inertia estimates {inertia_scale:g}×"
                                           if inertia_scale != 1.0 else "")
    out = []
    for axis in axes:
        hz, zeta = identify_attitude_loop(mission, axis, ATTITUDE_STEP_RAD[axis])
        out.append(LoopId(f"attitude {EULER_AXES[axis]}", source, d.natural_frequency_hz * k,
                          d.damping * k, hz, zeta, tolerance=IDENTIFICATION_REL_TOL * k))
    return out


@dataclass(frozen=True)
class StackLoop:
    """When a flight stack's attitude cascade acts on the companion's setpoint, from the
    stack's source (the facts behind ``stack_attitude_prediction``).

    Both stacks run an angle P and a rate P once per loop, the rate controller first: it
    uses the rate setpoint the angle controller made one loop before (``cascade_loops``).
    A setpoint that answers the estimate of loop j is read by the angle controller
    ``first_loop`` loops later when the companion answers at once; ``send_jitter_loops``
    more when the stack sends its estimate that much later than it made it."""

    loop_hz: float
    first_loop: int
    send_jitter_loops: int = 0
    cascade_loops: int = 1

    @property
    def period_s(self) -> float:
        """One loop [s]."""
        return 1.0 / self.loop_hz


#: - PX4 (lockstep, one loop per HIL_SENSOR of the bridge, ``px4_imu_rate_hz``):
#:   ``mc_rate_control`` runs on ``vehicle_angular_velocity`` (the gyro, published by
#:   ``sensors`` before EKF2's ``vehicle_attitude`` of the same sample) with the newest
#:   ``vehicle_rates_setpoint``, the one ``mc_att_control`` made on the sample before;
#:   ``mc_att_control`` runs on ``vehicle_attitude``. The estimate of sample j (EKF2's
#:   ``vehicle_local_position``; LOCAL_POSITION_NED ``time_boot_ms`` is its timestamp) is
#:   sent by MAVLink's own thread, which sleeps ``_main_loop_delay`` (≥ 1 ms) on the
#:   lockstep clock between passes (``Mavlink::task_main``), so in sample j or j + 1, after
#:   that sample's ``mc_att_control`` has run; the answer, published at once as
#:   ``vehicle_attitude_setpoint`` by the MAVLink receiver, is read on the next sample.
#: - ArduCopter (``SCHED_LOOP_RATE``, one thread): ``Copter.cpp``'s fast tasks run
#:   ``run_rate_controller_main`` before ``update_flight_mode`` (the mode's angle
#:   controller, which sets the rate target for the next loop); then the scheduler's
#:   ``GCS::update_receive`` (priority 102) before ``GCS::update_send`` (105). The estimate
#:   sent in loop j is answered at the earliest in loop j + 1's ``update_receive``, and the
#:   mode's angle controller reads it in loop j + 2.
#:
#: The loop rates are a profile's (``sim_vehicle.bridge.rates``): ``stack_loop``.
_STACK_LOOP_FACTS: dict[str, dict[str, int]] = {
    "px4": {"first_loop": 1, "send_jitter_loops": 1},
    "ardupilot": {"first_loop": 2},
}


def stack_loop(stack: str, rates: StackRates = STACK_RATE_PROFILES[PAPER_STACK_RATES]
               ) -> StackLoop:
    """``stack``'s loop (the facts above) at the loop rates of ``rates`` (by default the
    profile ``qfsitl paper --stack`` flies, ``PAPER_STACK_RATES``; ``qfsitl run --stack``
    flies ``DEFAULT_STACK_RATES`` unless told)."""
    hz = rates.px4_imu_rate_hz if stack == "px4" else rates.ardupilot_loop_rate_hz
    return StackLoop(hz, **_STACK_LOOP_FACTS[stack])


#: Each stack's loop as ``qfsitl paper --stack`` flies it.
STACK_LOOPS: dict[str, StackLoop] = {stack: stack_loop(stack) for stack in _STACK_LOOP_FACTS}


def cascade_step_response(hz: float, zeta: float, motor_tau_s: float, loop: StackLoop,
                          setpoint_loop: int, duration_s: float = STACK_STEP_HOLD_S,
                          substeps: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(t [s] of each loop, angle) of a unit setpoint step read by the angle controller at
    loop ``setpoint_loop`` (t = 0: the estimate the setpoint answers), through the stack's
    cascade realising the design (``sim_vehicle.bridge.tuning``: angle P ωn/2ζ, rate P with
    A·K_rate = 2ζωn), its output held over the loop and lagged by the rotors' first-order
    ``motor_tau_s`` (the bridge's physics), on the rigid body (θ̈ = torque / J)."""
    wn = 2.0 * math.pi * hz
    k_rate, k_angle = 2.0 * zeta * wn, wn / (2.0 * zeta)
    dt = loop.period_s / substeps
    lag = 1.0 - math.exp(-dt / motor_tau_s) if motor_tau_s > 0 else 1.0
    theta = rate = accel = 0.0
    rate_sp = [0.0] * (loop.cascade_loops + 1)  # the angle controller's outputs, newest last
    n = round(duration_s / loop.period_s) + 1
    t, y = np.arange(n) * loop.period_s, np.empty(n)
    for k in range(n):
        y[k] = theta
        ref = 1.0 if k >= setpoint_loop else 0.0
        rate_sp.append(k_angle * (ref - theta))
        command = k_rate * (rate_sp[-1 - loop.cascade_loops] - rate)
        rate_sp.pop(0)
        for _ in range(substeps):
            accel += (command - accel) * lag
            rate += accel * dt
            theta += rate * dt
    return t, y


def answer_late_loops(loop: StackLoop, rate_hz: float) -> int:
    """Loops a companion at ``rate_hz`` may take to answer: within its own period (it flies
    the newest estimate; an older one that waited a period is skipped), at least one."""
    return max(1, round(loop.loop_hz / rate_hz))


def read_window(loop: StackLoop, rate_hz: float) -> tuple[int, int]:
    """(earliest, latest) loop after its estimate at which ``loop``'s angle controller reads
    the answer of a companion at ``rate_hz``: at once, or as late as the stack's sending and
    a companion answering within its own period make it."""
    return (loop.first_loop,
            loop.first_loop + loop.send_jitter_loops + answer_late_loops(loop, rate_hz))


@functools.lru_cache(maxsize=64)
def stack_attitude_prediction(hz: float, zeta: float, rate_hz: float, stack: str,
                              motor_tau_s: float, rates: StackRates | None = None,
                              path: tuple[int, int, int] | None = None
                              ) -> tuple[float, float, float]:
    """(ωn in Hz, ζ, relative tolerance) the step experiment through ``stack`` identifies
    when the stack realises the design exactly (``sim_vehicle.bridge.tuning``).

    The experiment times the step from the estimate it answers and samples the stack's
    attitude as the stack streams it at the companion's rate (every loop at most). With a
    companion that answers at once, the stack's angle controller reads the setpoint
    ``first_loop`` to ``first_loop + send_jitter_loops`` loops after that estimate
    (``StackLoop``), each as likely: the prediction is their mean response, identified as
    the experiment identifies it (no dead time in the model). The companion's answer may
    take up to ``answer_late_loops`` more: the tolerance is the larger relative change of
    ωn or ζ between the prediction and the earliest or the latest case. ``rates``: the
    profile the stack flew (default: ``paper --stack``'s, ``STACK_LOOPS``).

    ``path``: where the stack's log placed the step (``qfsitl.compose.px4_cascade``): the
    angle controller read it ``read`` loops after the estimate and the rate controller used
    the stepped rate setpoints ``cascade`` (smallest, largest over the step) loops after
    they were made. A loaded machine moves both (PX4's EKF2 running a loop behind, its
    threads answering a loop late); the prediction is then the design through that path
    (the mean response over the cascades), the tolerance still the one above: the log
    places the read, but what the model leaves out of the stack's loops (PX4's rate D term
    and filters, EKF2's attitude) was measured 2-5 % below it, which one loop of read
    (≈ 7 % at 250 Hz, ≈ 4 % at 500 Hz) would not safely cover."""
    loop = STACK_LOOPS[stack] if rates is None else stack_loop(stack, rates)
    every = max(1, round(loop.loop_hz / rate_hz))

    def response(setpoint_loop: int, cascade: StackLoop = loop) -> tuple[np.ndarray, np.ndarray]:
        return cascade_step_response(hz, zeta, motor_tau_s, cascade, setpoint_loop)

    def fit(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
        return fit_second_order(t[::every], y[::every], 0.0, 1.0, guess=(hz * 0.7, 0.7))

    t, _ = response(0)
    first, latest = read_window(loop, rate_hz)
    mid = fit(t, np.mean([response(k)[1] for k in
                          range(first, first + loop.send_jitter_loops + 1)], axis=0))
    extremes = (fit(*response(first)), fit(*response(latest)))
    tol = max(_rel(x[i], mid[i]) for x in extremes for i in (0, 1))
    if path is not None:
        read, lowest, highest = path
        cascades = [dataclasses.replace(loop, cascade_loops=c)
                    for c in range(lowest, highest + 1)]
        mid = fit(t, np.mean([response(read, c)[1] for c in cascades], axis=0))
    return mid[0], mid[1], tol


def stack_attitude_loops(flight: Flight, stack: str) -> list[LoopId]:
    """The attitude loop identified by the step experiment through ``stack`` (the flight's
    ``metrics["attitude_steps"]``) beside what the design predicts through it
    (``stack_attitude_prediction``)."""
    d = flight.mission.controller.attitude
    rate = float(flight.metrics.get("rate_hz", flight.mission.controller.rate_hz))
    loop = STACK_LOOPS[stack]
    out = []
    for r in flight.metrics.get("attitude_steps", ()):
        path = step_path_of(r)
        hz, zeta, tol = stack_attitude_prediction(
            d.natural_frequency_hz, d.damping, rate, stack,
            vehicle_params(flight.mission).motor_time_constant_s, None, path)
        if path is None:
            first, last = read_window(loop, rate)
            read = f"the setpoint read {first}-{last} loops after its estimate"
        else:
            cascade = f"{path[1]}" if path[1] == path[2] else f"{path[1]}-{path[2]}"
            read = (f"{stack}'s log: the setpoint read {path[0]} loops after its estimate, "
                    f"the rate controller {cascade} after that")
        source = (f"step experiment through {stack} (design {d.natural_frequency_hz:g} Hz / ζ "
                  f"{d.damping:g} as {stack}'s {loop.loop_hz:g} Hz cascade, {read}; "
                  f"{rate:g} Hz companion)")
        out.append(LoopId(f"attitude {r['axis']}", source, hz, zeta, float(r["identified_hz"]),
                          float(r["identified_zeta"]), tolerance=tol))
    return out


def step_path_of(step: Mapping[str, Any]) -> tuple[int, int, int] | None:
    """(read, smallest cascade, largest cascade) loops of a step experiment's entry in
    metrics.json where the stack's log placed it (``px4_path``,
    ``qfsitl.compose.px4_cascade``), else None (no path, or not one the model can fly)."""
    path = step.get("px4_path")
    if not isinstance(path, Mapping):
        return None
    try:
        read = int(path["read_loops"])
        lowest, highest = (int(x) for x in path["cascade_loops"])
    except (KeyError, TypeError, ValueError):
        return None
    return (read, lowest, highest) if read >= 1 and 1 <= lowest <= highest else None


def evaluate(flights: Mapping[str, Flight], figures: tuple[PaperFigure, ...] = FIGURES, *,
             attitude_experiments: bool = True, stack: str | None = None) -> PaperResult:
    """Every check of ``figures`` on ``flights``, the identified loops and the theory's
    figures. Through a ``stack`` the attitude loop is the stack's, identified by the step
    experiment flown with the Fig. 2 flight."""
    result = PaperResult()
    for fig in figures:
        result.checks += figure_checks(fig, flights, stack=stack)
    steps = flights.get("steps")
    if steps is not None and steps.complete:
        result.loops += position_loops(steps)
    if stack and steps is not None:
        result.loops += stack_attitude_loops(steps, stack)
        if not result.loops or not any(lp.loop.startswith("attitude") for lp in result.loops):
            result.checks.append(Check("loops", f"attitude loop through {stack}",
                                       "no step experiment in the flight", "identified",
                                       None))
    elif attitude_experiments and steps is not None:
        result.loops += attitude_loops(steps.mission)
    x3 = flights.get("inertia_x3")
    if attitude_experiments and not stack and x3 is not None:
        scale = x3.mission.controller.estimates.inertia_scale
        if isinstance(scale, (int, float)):  # roll and pitch: the √k prediction holds there
            result.loops += attitude_loops(x3.mission, inertia_scale=float(scale), axes=(0, 1))
    pd = flights.get("mass_low_pd")
    if pd is not None:
        result.theory["fig5_pd_offset_m"] = pd_offset_theory_m(pd.mission)
        if pd.complete:
            result.theory["fig5_pd_offset_measured_m"] = (
                pd.metrics["axes"]["z"]["steady_state_error_m"])
    return result
