"""Many runs of ``simulate``'s compiled closed loop in few compiled calls: a campaign's batch.

Each run is built as ``simulate`` builds it (``build_vehicle``, ``build_control_side``), its
whole reference, ideal response and sensor noise drawn up front; then ``_fly_runs`` flies
:data:`CALL_RUNS` runs in one compiled call, one after the other, through
``closed_loop.fly_periods`` (the very kernel of ``simulate``, on the same numbers: the rows
are equal bit for bit), keeping of each the columns of :data:`KEPT_COLUMNS` — what the
run's metrics and its sampled trajectory read — instead of the whole run log.

A run ``prepare`` does not take (the attitude feedforward, which is not compiled, or a run
longer than :data:`MAX_BATCH_PERIODS`, whose log ``simulate`` streams a block at a time) is
flown by ``simulate`` instead.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from qfsitl.analysis.timeseries import COLUMNS
from qfsitl.compose import blocks as setup
from qfsitl.compose.closed_loop import BLOCK_PERIODS, fly_periods
from qfsitl.compose.vehicle import build_vehicle
from qfsitl.math.jit import kernel
from qfsitl.mission import Mission
from sim_vehicle.vehicle import Vehicle

#: The run-log columns a batch keeps per run: those ``compute_metrics`` and the campaign's
#: trajectory table read (time, actual, reference and ideal x, y, z, and ψ, ψ_ref).
KEPT_COLUMNS = ("t", "x", "y", "z", "x_ref", "y_ref", "z_ref", "psi", "psi_ref", "x_ideal",
                "y_ideal", "z_ideal")
_KEPT = np.array([COLUMNS.index(c) for c in KEPT_COLUMNS], dtype=np.int64)
#: The longest run a batch flies (periods): a longer one is streamed by ``simulate``.
MAX_BATCH_PERIODS = BLOCK_PERIODS
_NOISE = 12  # values per noise row (sim_vehicle.sensors.noisy_state)
#: Runs per compiled call: their inputs (≈ 2 MB a 40 s run at 250 Hz) stay in memory the
#: call touches again, not a whole batch's; a campaign's 50-run batch in one call cost
#: ≈ 15 % more CPU a run (bench/campaign.py's mission, docs/benchmarks.md).
CALL_RUNS = 8


@kernel(nogil=True)
def _fly_runs(n_steps, scratch, kept, out, noise, ref_pos, ref_vel, ref_acc,  # noqa: ANN001
              ref_psi, ideal, law, integ, dt_s, kp_att, kd_att, b, bl, d,  # noqa: ANN001
              w2_min, w2_max, y, cmd, accel, p, wind, lo, hi, dt_phys_s, n_sub):  # noqa: ANN001
    """Run r (row r of every argument but ``scratch`` and ``kept``) flies its ``n_steps[r]``
    periods from physics step 0 into ``scratch`` (a run log, n × len(COLUMNS)); its columns
    ``kept`` go to ``out[r]`` (len(kept) × n). The state arrays are stepped in place."""
    for r in range(n_steps.size):
        n = n_steps[r]
        kp = (kp_att[r, 0], kp_att[r, 1], kp_att[r, 2])
        kd = (kd_att[r, 0], kd_att[r, 1], kd_att[r, 2])
        fly_periods(0, n, 0, scratch, noise[r], ref_pos[r], ref_vel[r], ref_acc[r], ref_psi[r],
                    ideal[r], law[r], integ[r], dt_s[r], kp, kd, b[r], bl[r], d[r], w2_min[r],
                    w2_max[r], y[r], cmd[r], accel[r], p[r], wind[r], lo[r], hi[r],
                    dt_phys_s[r], 0, n_sub[r])
        for c in range(kept.size):
            for k in range(n):
                out[r, c, k] = scratch[k, kept[c]]


@dataclass
class Flight:
    """One run of a batch, built and not flown: its vehicle and controller side."""

    mission: Mission
    vehicle: Vehicle
    side: setup.ControlSide

    @property
    def n_steps(self) -> int:
        """Control periods of the run."""
        return self.side.n_steps


def prepare(mission: Mission) -> Flight | None:
    """The run of ``mission`` built as ``simulate`` builds it; None when a batch does not
    fly it (attitude feedforward, or longer than MAX_BATCH_PERIODS periods)."""
    vehicle = build_vehicle(mission)
    side = setup.build_control_side(mission, vehicle.params)
    if side.config.attitude_feedforward or side.n_steps > MAX_BATCH_PERIODS:
        return None
    return Flight(mission, vehicle, side)


def _stack(rows: Sequence[object], dtype: type = float) -> np.ndarray:
    return np.ascontiguousarray(np.array(rows, dtype=dtype))


class _Inputs:
    """The per-period inputs of up to CALL_RUNS runs of up to ``n_max`` periods, allocated
    once a batch and filled again for each call (fresh pages cost more than the flight)."""

    def __init__(self, runs: int, n_max: int) -> None:
        self.noise = np.zeros((runs, n_max, _NOISE))
        self.pos, self.vel, self.acc = (np.zeros((runs, n_max, 3)) for _ in range(3))
        self.psi, self.ideal = np.zeros((runs, n_max)), np.zeros((runs, n_max, 3))
        self.out = np.zeros((runs, len(KEPT_COLUMNS), n_max))
        self.scratch = np.empty((n_max, len(COLUMNS)))

    def fill(self, r: int, f: Flight) -> None:
        """Row r: the whole reference, ideal response and sensor noise of run ``f``."""
        n = f.n_steps
        s, self.ideal[r, :n] = f.side.window(0, n)
        self.pos[r, :n], self.vel[r, :n], self.acc[r, :n], self.psi[r, :n] = (
            s.pos_m, s.vel_m_s, s.acc_m_s2, s.psi_rad)
        self.noise[r, :n] = f.vehicle.noise_rows(n)

    def fly(self, flights: Sequence[Flight]) -> float:
        """Fly ``flights`` (rows 0 … len − 1, filled) in one compiled call; its wall time, s."""
        m = len(flights)
        ctrl = [f.side.controller.kernel_args() for f in flights]
        veh = [f.vehicle.arrays()[:8] for f in flights]  # y … dt_s; every run from step 0
        law, integ, dt_s, kp, kd, b, bl, d, w2_min, w2_max = (
            _stack(c) for c in zip(*ctrl, strict=True))
        y, cmd, accel, p, wind, lo, hi, dt_phys = (_stack(c) for c in zip(*veh, strict=True))
        n_sub = _stack([f.mission.physics_steps_per_control for f in flights], np.int64)
        n_steps = _stack([f.n_steps for f in flights], np.int64)
        t0 = time.perf_counter()
        _fly_runs(n_steps, self.scratch, _KEPT, self.out[:m], self.noise[:m], self.pos[:m],
                  self.vel[:m], self.acc[:m], self.psi[:m], self.ideal[:m], law, integ, dt_s,
                  kp, kd, b, bl, d, w2_min, w2_max, y, cmd, accel, p, wind, lo, hi, dt_phys,
                  n_sub)
        return time.perf_counter() - t0


def fly_batch(flights: Sequence[Flight]) -> Iterator[tuple[int, dict[str, np.ndarray], float]]:
    """Fly ``flights``, CALL_RUNS at a time in one compiled call each; yields, in order, per
    run its index in ``flights``, its columns of KEPT_COLUMNS (its n_steps rows, as
    ``simulate``'s log has them: views valid until the next item is taken) and its share of
    the call's wall time, s."""
    if not flights:
        return
    inputs = _Inputs(min(CALL_RUNS, len(flights)), max(f.n_steps for f in flights))
    for first in range(0, len(flights), CALL_RUNS):
        chunk = flights[first:first + CALL_RUNS]
        for r, f in enumerate(chunk):
            inputs.fill(r, f)
        share = inputs.fly(chunk) / len(chunk)
        for r, f in enumerate(chunk):
            yield first + r, {c: inputs.out[r, i, :f.n_steps]
                              for i, c in enumerate(KEPT_COLUMNS)}, share
