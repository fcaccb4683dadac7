"""AUTO.MISSION: the navigator flies the stored mission plan item by item, as PX4's
``mission.cpp`` / ``mission_block.cpp`` do for a multicopter. (The autopilot's waypoint plan
of ``missions.py``, not a qfsitl mission YAML file.)

Each position item is a straight leg of the navigator's trapezoidal trajectory flown by the
paper's flatness loop, exactly as a go-to; an item is *reached* when the reference has
arrived and the vehicle is within the item's acceptance radius horizontally (param2; 0/NaN:
NAV_ACC_RAD) and ``arrival_z_m`` vertically. Then:

- NAV_WAYPOINT: hold param1 s there (hold time), then the next item; param4 the yaw [deg]
  (NaN: face the leg's direction, PX4's MPC_YAW_MODE 0 "towards waypoint");
- NAV_TAKEOFF: climb vertically to its altitude at MPC_TKO_SPEED (where the vehicle is);
- NAV_LOITER_TIME: hold param1 s; NAV_LOITER_UNLIM: hold until the plan is changed;
- NAV_LAND: fly to its position at the current altitude, then descend holding it (the
  AUTO.LAND descent); on the ground the plan is finished, the commander disarms
  (COM_DISARM_LAND);
- NAV_DELAY: hold param1 s where the vehicle is;
- NAV_RETURN_TO_LAUNCH: AUTO.RTL (nearest of home and the rally points);
- DO_CHANGE_SPEED: param2 [m/s] the horizontal speed of the following legs (-1: no change);
- DO_JUMP: to item param1, param2 times (-1: for ever), then on; the repeat counters are
  reset by a new plan.

Taking off from the ground with a plan whose current item is not a takeoff: a vertical climb
to MIS_TAKEOFF_ALT (or the item's altitude, if higher) first, as PX4 inserts one. End of the
plan: the vehicle holds where the last item left it (PX4 loiters at the last waypoint), the
mode stays AUTO.MISSION, MISSION_CURRENT says COMPLETE; a plan ending in a land ends on the
ground. Hold (AUTO.LOITER) pauses the plan; AUTO.MISSION again resumes it at the current
item, from where the vehicle is. MISSION_ITEM_REACHED is sent for every item completed
(MAVSDK counts the plan finished when the last item is reached).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import yaw_ned_to_nwu
from qfsitl.mavlink.px4_modes import AutoSubMode
from sim_vehicle.flightstack.missions import PlanStore
from sim_vehicle.flightstack.plan_items import MISSION, PlanItem
from sim_vehicle.flightstack.trajectory import Segment

if TYPE_CHECKING:
    from sim_vehicle.flightstack.navigator import Navigator

m = mavlink
Vec3 = tuple[float, float, float]

DEFAULT_ACCEPTANCE_M = 2.0  # PX4 NAV_ACC_RAD
ON_GROUND_Z_M = 0.3  # below this above home the vehicle counts as on the ground
MAX_STEPS = 1000  # items skipped through at once (DO_JUMP loops without a position item)


@dataclass
class MissionFlight:
    """The navigator's state in AUTO.MISSION (see the module docstring)."""

    store: PlanStore = field(default_factory=PlanStore)
    seq: int = -1  # the item flown now (-1: none)
    stage: str = "idle"  # climb, fly, hold, loiter, land, done
    hold_until_s: float = 0.0
    speed_m_s: float | None = None  # DO_CHANGE_SPEED
    jumps: dict[int, int] = field(default_factory=dict)
    version: int = -1  # the plan version flown

    # --- what the navigator calls --------------------------------------------------------

    def enter(self, nav: Navigator, t_s: float, on_ground: bool) -> None:
        """Entering AUTO.MISSION (start, or resume after a pause)."""
        p = self.store.progress
        p.active, p.paused = True, False
        self._sync_plan()
        if p.finished:  # started again after the end: from the first item
            p.current_seq, p.finished, p.reached_seq = 0, False, -1
            self.jumps.clear()
        self._start(nav, t_s, on_ground)

    def leave(self) -> None:
        """Left AUTO.MISSION: the plan is paused where it is."""
        p = self.store.progress
        if p.active:
            p.active = False
            p.paused = not p.finished
        self.seq, self.stage = -1, "idle"

    def advance(self, nav: Navigator, t_s: float, on_ground: bool) -> None:
        """Item changes, once a period."""
        p = self.store.progress
        moved = p.current_seq != self.seq if self.stage not in ("done", "landed") else (
            not p.finished)
        if self._sync_plan() or moved:
            self._start(nav, t_s, on_ground)  # a new plan, or the current item was set
            return
        item = self._item()
        st = self.stage
        if st == "climb" and nav._arrived(t_s, xy=False):
            self._start(nav, t_s, False, climbed=True)
        elif st == "fly" and self._reached(nav, t_s, item):
            self._arrive(nav, t_s, item)
        elif st == "hold" and t_s >= self.hold_until_s:
            self._next(nav, t_s)
        elif st == "land" and on_ground:
            self._done(nav, t_s, reached=True)

    @property
    def landing(self) -> bool:
        """Descending over a NAV_LAND item, or landed after it."""
        return self.stage in ("land", "landed")

    # --- items ---------------------------------------------------------------------------

    def _sync_plan(self) -> bool:
        v = self.store.version[MISSION]
        if v == self.version:
            return False
        self.version, self.speed_m_s = v, None
        self.jumps.clear()
        return True

    def _items(self) -> tuple[PlanItem, ...]:
        return self.store.items[MISSION]

    def _item(self) -> PlanItem | None:
        items = self._items()
        return items[self.seq] if 0 <= self.seq < len(items) else None

    def _start(self, nav: Navigator, t_s: float, on_ground: bool, climbed: bool = False
               ) -> None:
        """Plan the current item, going through the ones without a leg."""
        p = self.store.progress
        items = self._items()
        for _ in range(MAX_STEPS):
            if p.current_seq >= len(items):
                self._done(nav, t_s, reached=False)
                return
            it = items[p.current_seq]
            self.seq = p.current_seq
            cmd = it.command
            if cmd == m.MAV_CMD_DO_CHANGE_SPEED:
                if it.param2 > 0.0:
                    self.speed_m_s = it.param2
                self._complete(p.current_seq)
                continue
            if cmd == m.MAV_CMD_DO_JUMP:
                done = self.jumps.get(it.seq, 0)
                if it.param2 < 0 or done < it.param2:
                    self.jumps[it.seq] = done + 1
                    p.current_seq = int(it.param1)
                else:
                    self._complete(it.seq)
                continue
            break
        else:
            nav._notes.append(("Mission: DO_JUMP loop without a waypoint, holding",
                               m.MAV_SEVERITY_WARNING))
            self._hold_here(nav, t_s, math.inf)
            return
        self._fly_item(nav, t_s, it, on_ground and not climbed)

    def _fly_item(self, nav: Navigator, t_s: float, it: PlanItem, on_ground: bool) -> None:
        cfg = nav.config
        x, y, z = nav._pos_m
        cmd = it.command
        if cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._done(nav, t_s, reached=True)
            nav._mode_request = (int(AutoSubMode.MISSION), int(AutoSubMode.RTL))
            return
        if cmd == m.MAV_CMD_NAV_DELAY:
            self._hold_here(nav, t_s, t_s + max(it.param1, 0.0))
            return
        target = it.position_nwu_m(nav.home) if it.has_position() else (x, y, it.alt_above_home_m(
            nav.home))
        if cmd == m.MAV_CMD_NAV_TAKEOFF:
            self.stage = "fly"
            nav._segment = nav._leg((x, y, max(target[2], z)), t_s, nav.limits(
                speed_up_m_s=cfg.takeoff_speed_m_s), _yaw(it.param4))
            return
        if on_ground or z < ON_GROUND_Z_M:  # PX4 takes off first
            self.stage = "climb"
            nav._segment = nav._leg((x, y, max(cfg.takeoff_alt_m, target[2] if cmd !=
                                               m.MAV_CMD_NAV_LAND else 0.0)), t_s, nav.limits(
                speed_up_m_s=cfg.takeoff_speed_m_s))
            return
        if cmd == m.MAV_CMD_NAV_LAND:
            target = (target[0], target[1], z)  # there at this altitude, then down
        psi = _yaw(it.param4)
        if psi is None and math.hypot(target[0] - x, target[1] - y) > 1.0:
            psi = math.atan2(target[1] - y, target[0] - x)  # NWU: towards the waypoint
        self.stage = "fly"
        nav._segment = nav._leg(target, t_s, nav.limits(speed_xy_m_s=self.speed_m_s), psi)

    def _reached(self, nav: Navigator, t_s: float, it: PlanItem | None) -> bool:
        seg = nav._segment
        if it is None or seg is None or not seg.done(t_s):
            return False
        radius = it.param2 if (it.command == m.MAV_CMD_NAV_WAYPOINT and math.isfinite(
            it.param2) and it.param2 > 0.0) else DEFAULT_ACCEPTANCE_M
        e = [a - b for a, b in zip(nav._pos_m, seg.end_m, strict=True)]
        return math.hypot(e[0], e[1]) <= radius and abs(e[2]) <= nav.config.arrival_z_m

    def _arrive(self, nav: Navigator, t_s: float, it: PlanItem | None) -> None:
        assert it is not None
        cmd = it.command
        if cmd == m.MAV_CMD_NAV_LAND:
            self.stage = "land"  # the segment's end stays the horizontal reference
            nav._notes.append(("Mission: landing", m.MAV_SEVERITY_INFO))
            return
        if cmd == m.MAV_CMD_NAV_LOITER_UNLIM:  # reached, and the current item for ever
            self.store.progress.reached_seq = it.seq
            self.stage = "loiter"
            return
        hold_s = it.param1 if cmd in (m.MAV_CMD_NAV_WAYPOINT, m.MAV_CMD_NAV_LOITER_TIME) else 0.0
        if math.isfinite(hold_s) and hold_s > 0.0:
            self.stage, self.hold_until_s = "hold", t_s + hold_s
        else:
            self._next(nav, t_s)

    def _hold_here(self, nav: Navigator, t_s: float, until_s: float) -> None:
        seg = nav._segment
        point = seg.end_m if seg is not None and seg.done(t_s) else nav._pos_m
        psi = nav._psi_rad if seg is None else seg.psi_at(t_s)
        nav._segment = Segment(point, point, t_s, nav.limits(), psi, psi)
        self.stage, self.hold_until_s = "hold", until_s

    def _complete(self, seq: int) -> None:
        p = self.store.progress
        p.reached_seq = seq
        p.current_seq = seq + 1

    def _next(self, nav: Navigator, t_s: float) -> None:
        self._complete(self.seq)
        self._start(nav, t_s, False)

    def _done(self, nav: Navigator, t_s: float, reached: bool) -> None:
        p = self.store.progress
        if reached:
            p.reached_seq = self.seq
        if not p.finished:
            nav._notes.append(("Mission finished", m.MAV_SEVERITY_INFO))
        n = len(self._items())
        p.finished, p.current_seq = True, max(n - 1, 0)
        landed = self.stage == "land"
        if not landed:
            self._hold_here(nav, t_s, math.inf)
        self.stage = "landed" if landed else "done"
        self.seq = p.current_seq


def _yaw(param4_deg: float) -> float | None:
    """A mission item's yaw [deg, NED heading] in the paper frame; None if NaN."""
    if not math.isfinite(param4_deg):
        return None
    return yaw_ned_to_nwu(math.radians(param4_deg))
