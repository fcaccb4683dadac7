"""The attitude step experiment through a stack (``qfsitl.apps.offboard.attitude_steps``) on a
scripted companion link: the step it sends (the settled yaw kept, one axis stepped, thrust at
the weight), the samples it keeps (the stack's attitude estimate on the stack's clock, from
the state it answered) and the loop it identifies (that of the scripted stack)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from qfsitl.analysis.identify import unit_step_response
from qfsitl.apps.offboard.attitude_steps import GATE_SETTLES, run_attitude_steps, step_axis
from qfsitl.compose.paper import ATTITUDE_STEP_RAD, STACK_STEP_HOLD_S
from qfsitl.math.rotations import euler_to_quat, quat_to_euler
from qfsitl.mavlink.frames import quat_nwu_flu_to_ned_frd
from qfsitl.mission import load_mission
from tests.sitl import MISSIONS

MISSION = load_mission(MISSIONS / "steps.yaml")
PSI0 = math.radians(60.0)
HZ, ZETA = 3.7, 0.85  # the scripted stack's attitude loop
RATE_HZ = 50.0


@dataclass
class Msg:
    kind: str
    time_boot_ms: int
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def get_type(self) -> str:
        return self.kind

    @property
    def q1(self) -> float:
        return self.q[0]

    @property
    def q2(self) -> float:
        return self.q[1]

    @property
    def q3(self) -> float:
        return self.q[2]

    @property
    def q4(self) -> float:
        return self.q[3]


def _att(t_ms: int, euler: list[float]) -> Msg:
    return Msg("ATTITUDE_QUATERNION", t_ms, quat_nwu_flu_to_ned_frd(euler_to_quat(*euler)))


@dataclass
class ScriptedCompanion:
    """What ``step_axis`` uses of a StackCompanion: a stack whose attitude follows every step
    target as a second-order loop (HZ, ZETA), streaming state and attitude at RATE_HZ."""

    t0_ms: int = 10_000
    sent: list[tuple[tuple[float, ...], float, int]] = field(default_factory=list)
    queue: list[Msg] = field(default_factory=list)
    mission: Any = field(default_factory=lambda: MISSION)
    opts: Any = field(default_factory=lambda: SimpleNamespace(lost_timeout_s=5.0))
    stopping: bool = False
    foreign_every: int = 3  # an empty poll every few
    attitude_sink: list[Msg] | None = None
    hover_tilt: tuple[float, float] = (0.0, 0.0)  # roll, pitch the stack settles at [rad]
    gate_engages_after: int | None = None  # settles before the companion gate engages
    settles: int = 0

    def __post_init__(self) -> None:
        self.side = SimpleNamespace(controller=SimpleNamespace(
            estimates=SimpleNamespace(mass_kg=0.5, gravity_m_s2=9.81)))
        self.attitude = _att(self.t0_ms, [0.0, 0.0, PSI0])
        self._reads = 0
        self.gate = SimpleNamespace(enabled=self.gate_engages_after is not None, active=False)

    def _hover(self) -> list[float]:
        return [*self.hover_tilt, PSI0]

    def arm_and_settle(self) -> Msg:
        self.settles += 1
        self.gate.active = (self.gate.enabled
                            and self.settles > (self.gate_engages_after or 0))
        self.t0_ms += 5_000
        self.attitude = _att(self.t0_ms, self._hover())
        self.queue = []
        return Msg("LOCAL_POSITION_NED", self.t0_ms)

    def send_target(self, q: tuple[float, ...], u1_n: float, t_ms: int) -> None:
        self.sent.append((q, u1_n, t_ms))
        if len(self.sent) == 1 or self.sent[-2][2] < self.t0_ms:  # the step: script it
            target = quat_to_euler(q)
            period = round(1000 / RATE_HZ)
            for k in range(1, round(2 * STACK_STEP_HOLD_S * RATE_HZ)):
                t = k * period
                s = float(unit_step_response(np.array([t * 1e-3]), 2 * math.pi * HZ, ZETA)[0])
                euler = self._hover()
                for i in range(3):
                    euler[i] += (target[i] - euler[i]) * s
                self.queue += [_att(self.t0_ms + t, euler),
                               Msg("LOCAL_POSITION_NED", self.t0_ms + t)]

    def poll(self, _timeout_s: float) -> Msg | None:
        """One batch, as the companion's poll hands it: the attitudes up to the next state
        go to ``attitude_sink`` (and ``attitude``), the state is returned; every few polls
        nothing came (None)."""
        self._reads += 1
        if self._reads % self.foreign_every == 0:
            return None
        while self.queue:
            m = self.queue.pop(0)
            if m.kind == "LOCAL_POSITION_NED":
                return m
            self.attitude = m
            if self.attitude_sink is not None:
                self.attitude_sink.append(m)
        return None


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_step_is_sent_held_and_identified(axis: int) -> None:
    comp = ScriptedCompanion()
    r = step_axis(comp, axis, ATTITUDE_STEP_RAD[axis])  # type: ignore[arg-type]
    assert r is not None
    q, u1, t_ms = comp.sent[0]
    euler = quat_to_euler(q)
    want = [0.0, 0.0, PSI0]
    want[axis] += ATTITUDE_STEP_RAD[axis]
    assert euler == pytest.approx(want, abs=1e-9)  # level, the settled yaw, one axis stepped
    assert u1 == pytest.approx(0.5 * 9.81)  # thrust at the weight
    assert {s[0] for s in comp.sent} == {q}  # the same target for the whole hold
    held = (comp.sent[-1][2] - t_ms) * 1e-3
    assert STACK_STEP_HOLD_S - 0.05 <= held < STACK_STEP_HOLD_S
    assert r["t_s"][0] == 0.0 and max(r["t_s"]) <= STACK_STEP_HOLD_S + 0.05
    assert r["identified_hz"] == pytest.approx(HZ, rel=0.01)
    assert r["identified_zeta"] == pytest.approx(ZETA, rel=0.01)


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("tilt", [-0.002, 0.002])
def test_a_stack_hovering_off_level_is_identified_from_where_it_starts(axis: int,
                                                                       tilt: float) -> None:
    """The step goes to level + the amplitude: from a hover ``tilt`` off level the response
    spans amplitude − tilt (PX4 hovered at −1.5 mrad: read as 1.5 % overshoot, ζ 0.81)."""
    comp = ScriptedCompanion(hover_tilt=(tilt, tilt))
    r = step_axis(comp, axis, ATTITUDE_STEP_RAD[axis])  # type: ignore[arg-type]
    assert r is not None
    assert quat_to_euler(comp.sent[0][0])[axis] == pytest.approx(ATTITUDE_STEP_RAD[axis])
    assert r["identified_hz"] == pytest.approx(HZ, rel=0.01)
    assert r["identified_zeta"] == pytest.approx(ZETA, rel=0.01)


def test_every_axis_in_turn() -> None:
    comp = ScriptedCompanion()
    out = run_attitude_steps(comp)  # type: ignore[arg-type]
    assert [r["axis"] for r in out] == ["phi", "theta", "psi"]


def test_a_silent_stack_ends_the_step_unflown() -> None:
    comp = ScriptedCompanion(opts=SimpleNamespace(lost_timeout_s=0.05), foreign_every=1)
    assert step_axis(comp, 0, 0.1) is None  # type: ignore[arg-type]


@pytest.mark.parametrize("engages_after, settles, gated", [
    (None, 1, None),  # no gate: stepped at once
    (0, 1, True),  # engaged in the take-off's settle
    (2, 3, True),  # two more settles until the estimates came at the control rate
    (GATE_SETTLES + 5, GATE_SETTLES + 1, False),  # never: stepped anyway, and said so
])
def test_a_step_waits_for_the_companion_gate(engages_after, settles, gated) -> None:
    """With the companion gate on, the step is flown in the lockstep: settled again until the
    gate has engaged, ``GATE_SETTLES`` times at most (ungated, a loaded companion lets the
    stack run ahead and read the step late in its own time)."""
    comp = ScriptedCompanion(gate_engages_after=engages_after)
    result = step_axis(comp, 0, ATTITUDE_STEP_RAD[0])
    assert result is not None and comp.settles == settles
    assert result["gated"] is gated and result["t0_ms"] == comp.t0_ms
    assert abs(result["identified_hz"] - HZ) < 0.02 * HZ
