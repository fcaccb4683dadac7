"""Mission microservice (mavlink.io/en/services/mission.html) with storage for the vehicle's
three plan types: mission, geofence, rally. (The autopilot's waypoint *plans*, uploaded by a
ground station; not qfsitl's mission YAML files.)

As PX4 implements it (``src/modules/mavlink/mavlink_mission.cpp``):

- one transfer at a time, with one partner (sysid, compid). Upload: MISSION_COUNT ->
  MISSION_REQUEST_INT 0..n-1 (MISSION_REQUEST if the partner spoke the legacy float
  protocol) -> MISSION_ITEM_INT / MISSION_ITEM -> MISSION_ACK ACCEPTED; the new plan is
  written beside the stored one and replaces it only when the last item arrived (a
  transfer abandoned midway leaves the stored plan as it was). Download: MISSION_REQUEST_LIST
  -> MISSION_COUNT -> MISSION_REQUEST(_INT) k -> MISSION_ITEM(_INT) k -> the GCS's MISSION_ACK.
- count beyond the capacity (``plan_items.CAPACITY``): MAV_MISSION_NO_SPACE; count 0 clears;
- an item that cannot be flown: the feasibility answer of ``plan_items.check_item`` (e.g.
  MAV_MISSION_UNSUPPORTED for an unknown command), the transfer ends, a STATUSTEXT names the
  item's seq;
- an item out of order (not the seq requested) is ignored and the expected one requested
  again (PX4 ignores it and re-requests on its retry timer);
- retries: an item requested but not received is requested again every 0.25 s
  (MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT); no message from the partner for 5 s
  (MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT) ends the transfer ("Operation timeout"; a
  download whose items were all sent ends silently: MAVProxy sends no final MISSION_ACK);
- a second ground station's MISSION_COUNT during a transfer: MAV_MISSION_ERROR to it (PX4
  "busy"), the transfer goes on; a MISSION_REQUEST_LIST of another while busy is ignored with
  a STATUSTEXT;
- MISSION_CLEAR_ALL (per type or MAV_MISSION_TYPE_ALL): ACCEPTED; ignored while busy;
- MISSION_WRITE_PARTIAL_LIST (start, end; end -1 = the last item): the items start..end are
  requested and replace those of the stored plan, its count unchanged (PX4 dropped this
  message; mavlink's mission protocol still defines it). Invalid indices: MAV_MISSION_ERROR.
- MISSION_SET_CURRENT / MAV_CMD_DO_SET_MISSION_CURRENT (``navigator``) set the current item.

Every refusal counts in ``counters``; nothing raises. Periodic output (``poll``): the retry
and timeout above, MISSION_CURRENT at 1 Hz and on every change (seq, total (UINT16_MAX with no
mission), mission_state as PX4 computes it), MISSION_ITEM_REACHED on a change and repeated
with the next ten MISSION_CURRENTs (as PX4). The plans' ids (CRC32, ``plan_crc``) go out as
PX4 sends them: MISSION_CURRENT ``mission_id``/``fence_id``/``rally_points_id``, the
MISSION_ACK of an accepted upload and MISSION_COUNT ``opaque_id`` (``plan_wire``: extensions
pymavlink's ``common`` dialect lacks).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.frames import DEFAULT_HOME, Home
from qfsitl.mavlink.ids import DEFAULT_COMPID, DEFAULT_SYSID, GCS_COMPID
from qfsitl.mavlink.message import MAVLinkMessage
from qfsitl.mavlink.routing import sender_of
from sim_vehicle.flightstack.plan_items import (
    CAPACITY,
    FENCE,
    MISSION,
    PLAN_TYPES,
    RALLY,
    PlanItem,
    check_item,
    check_plan,
    plan_crc,
)
from sim_vehicle.flightstack.plan_wire import MissionAck, MissionCount, MissionCurrent

m = mavlink

RETRY_S = 0.25  # PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
TIMEOUT_S = 5.0  # PX4 MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
CURRENT_PERIOD_S = 1.0  # MISSION_CURRENT (PX4's slow rate limiter)
REACHED_REPEATS = 10


@dataclass
class MissionProgress:
    """Where the flight of the mission plan is (the navigator writes, MISSION_CURRENT reads)."""

    current_seq: int = 0
    reached_seq: int = -1
    finished: bool = False
    active: bool = False  # flying it (AUTO.MISSION)
    paused: bool = False  # left for Hold midway

    def state(self, total: int) -> int:
        """MISSION_STATE as PX4's ``get_mission_state``."""
        if total == 0:
            return m.MISSION_STATE_NO_MISSION
        if self.finished:
            return m.MISSION_STATE_COMPLETE
        if self.reached_seq < 0 and not self.active:
            return m.MISSION_STATE_NOT_STARTED
        if self.active:
            return m.MISSION_STATE_ACTIVE
        return m.MISSION_STATE_PAUSED if self.paused else m.MISSION_STATE_NOT_STARTED


@dataclass
class PlanStore:
    """The stored plans by type, their ids (CRC32) and versions (+1 at each change)."""

    items: dict[int, tuple[PlanItem, ...]] = field(
        default_factory=lambda: {t: () for t in PLAN_TYPES})
    crc: dict[int, int] = field(default_factory=lambda: dict.fromkeys(PLAN_TYPES, 0))
    version: dict[int, int] = field(default_factory=lambda: dict.fromkeys(PLAN_TYPES, 0))
    progress: MissionProgress = field(default_factory=MissionProgress)

    def set_current(self, seq: int) -> bool:
        """Make mission item ``seq`` the current one; False if it is not in the plan."""
        if not 0 <= seq < len(self.items[MISSION]):
            return False
        p = self.progress
        p.current_seq, p.finished = seq, False  # the navigator flies to it in AUTO.MISSION
        return True

    def replace(self, mission_type: int, items: tuple[PlanItem, ...]) -> None:
        """Store a checked plan; the mission's progress starts again (its ``current``
        item, if one is marked, else the first)."""
        self.items[mission_type] = items
        self.crc[mission_type] = plan_crc(items)
        self.version[mission_type] += 1
        if mission_type == MISSION:
            cur = next((it.seq for it in items if it.current), 0)
            self.progress = MissionProgress(current_seq=cur)


@dataclass
class _Transfer:
    upload: bool
    partner: tuple[int, int]
    mission_type: int
    count: int  # items in the transfer's plan
    seq: int  # upload: next seq expected; download: next seq to send
    end: int  # upload: one past the last seq to receive
    as_int: bool
    last_recv_s: float
    last_sent_s: float
    items: list[PlanItem] = field(default_factory=list)


class PlanServer:
    """Mission protocol handler and plan storage (see the module docstring)."""

    def __init__(self, sysid: int = DEFAULT_SYSID, compid: int = DEFAULT_COMPID,
                 home: Home = DEFAULT_HOME, clock: Callable[[], float] = time.monotonic,
                 store: PlanStore | None = None) -> None:
        self.sysid = sysid
        self.compid = compid
        self.home = home
        self.clock = clock
        self.store = store if store is not None else PlanStore()
        self._transfer: _Transfer | None = None
        self._notes: list[tuple[str, int]] = []
        self._current_next_s = 0.0
        self._sent_current: tuple[int, int, int] | None = None
        self._sent_reached = -1
        self._reached_repeats = 0
        self.counters: dict[str, int] = {
            "plan_uploads": 0, "plan_downloads": 0, "plan_refused_items": 0,
            "plan_out_of_order": 0, "plan_retries": 0, "plan_timeouts": 0, "plan_busy": 0,
            "plan_no_space": 0, "plan_errors": 0, "plan_downloads_unacked": 0}

    # --- helpers --------------------------------------------------------------------------

    def _for_us(self, msg: MAVLinkMessage) -> bool:
        return (int(msg.target_system) == self.sysid and int(msg.target_component) in (
            self.compid, GCS_COMPID, 0))

    def _ack(self, to: tuple[int, int], result: int, mission_type: int,
             opaque_id: int = 0) -> MAVLinkMessage:
        return MissionAck(*to, result, mission_type, opaque_id=opaque_id)

    def _note(self, text: str, severity: int = m.MAV_SEVERITY_CRITICAL) -> None:
        self._notes.append((text, severity))

    def take_notes(self) -> list[tuple[str, int]]:
        """STATUSTEXTs to send (text, MAV_SEVERITY) since the last call."""
        notes, self._notes = self._notes, []
        return notes

    def _request(self, tr: _Transfer) -> MAVLinkMessage:
        tr.last_sent_s = self.clock()
        if tr.as_int:
            return m.MAVLink_mission_request_int_message(*tr.partner, tr.seq, tr.mission_type)
        return m.MAVLink_mission_request_message(*tr.partner, tr.seq, tr.mission_type)

    def _refuse(self, counter: str, to: tuple[int, int], result: int, mission_type: int,
                text: str | None = None) -> list[MAVLinkMessage]:
        self.counters[counter] += 1
        if text:
            self._note(text)
        return [self._ack(to, result, mission_type)]

    # --- the protocol ---------------------------------------------------------------------

    def handle(self, msg: MAVLinkMessage) -> list[MAVLinkMessage] | None:
        """Replies to a mission-protocol message; None if ``msg`` is not one of them."""
        handler = _HANDLERS.get(msg.get_type())
        if handler is None:
            return None
        if not self._for_us(msg):
            return []
        mtype = int(getattr(msg, "mission_type", MISSION))
        if msg.get_type() in ("MISSION_SET_CURRENT", "MISSION_ACK"):
            return handler(self, msg)  # no type to check (an ACK is never answered)
        if mtype not in PLAN_TYPES and not (
                msg.get_type() == "MISSION_CLEAR_ALL" and mtype == m.MAV_MISSION_TYPE_ALL):
            return self._refuse("plan_errors", sender_of(msg), m.MAV_MISSION_INVALID, mtype)
        return handler(self, msg)

    def _active(self) -> _Transfer | None:
        """The transfer going on; a download whose items were all sent counts as done (its
        final MISSION_ACK lost, or never sent: MAVProxy), as PX4 takes a new request then."""
        tr = self._transfer
        if tr is not None and not tr.upload and tr.seq >= tr.count:
            self._transfer = tr = None
        return tr

    def _count(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        who, mtype, count = sender_of(msg), int(msg.mission_type), int(msg.count)
        tr = self._active()
        if tr is not None:
            if tr.upload and tr.partner == who and tr.seq == 0 and tr.mission_type == mtype:
                tr.last_recv_s = self.clock()  # our first request was lost: again
                return [self._request(tr)]
            return self._refuse("plan_busy", who, m.MAV_MISSION_ERROR, mtype,
                                "WPM: REJ. CMD: Busy")
        if count > CAPACITY[mtype]:
            return self._refuse("plan_no_space", who, m.MAV_MISSION_NO_SPACE, mtype,
                                f"Plan of {count} items refused: capacity {CAPACITY[mtype]}")
        if count == 0:
            self.store.replace(mtype, ())
            self.counters["plan_uploads"] += 1
            return [self._ack(who, m.MAV_MISSION_ACCEPTED, mtype)]  # opaque_id 0: empty
        now = self.clock()
        self._transfer = _Transfer(True, who, mtype, count, 0, count, True, now, now)
        return [self._request(self._transfer)]

    def _partial(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        who, mtype = sender_of(msg), int(msg.mission_type)
        stored = self.store.items[mtype]
        start, end = int(msg.start_index), int(msg.end_index)
        if end == -1:
            end = len(stored) - 1
        if self._active() is not None:
            return self._refuse("plan_busy", who, m.MAV_MISSION_ERROR, mtype,
                                "WPM: REJ. CMD: Busy")
        if not (0 <= start <= end < len(stored)):
            return self._refuse("plan_errors", who, m.MAV_MISSION_ERROR, mtype,
                                f"Partial update {start}..{end} outside the plan")
        now = self.clock()
        tr = _Transfer(True, who, mtype, len(stored), start, end + 1, True, now, now)
        tr.items = list(stored)
        self._transfer = tr
        return [self._request(tr)]

    def _item(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        who, mtype = sender_of(msg), int(getattr(msg, "mission_type", MISSION))
        tr = self._transfer
        if tr is None or not tr.upload:
            return self._refuse("plan_errors", who, m.MAV_MISSION_ERROR, mtype,
                                "IGN MISSION_ITEM: No transfer")
        if tr.partner != who:
            return self._refuse("plan_busy", who, m.MAV_MISSION_ERROR, mtype,
                                "REJ. MIS ITEM: partner id mismatch")
        if mtype != tr.mission_type:
            self._transfer = None
            return self._refuse("plan_errors", who, m.MAV_MISSION_ERROR, mtype)
        tr.last_recv_s = self.clock()
        tr.as_int = msg.get_type() == "MISSION_ITEM_INT"
        if int(msg.seq) != tr.seq:
            self.counters["plan_out_of_order"] += 1
            return [self._request(tr)]
        item = PlanItem.from_message(msg)
        refusal = check_item(item, mtype, self.home)
        if refusal is not None:
            self._transfer = None
            return self._refuse("plan_refused_items", who, refusal[0], mtype,
                                f"Plan refused: {refusal[1]}")
        if tr.seq < len(tr.items):
            tr.items[tr.seq] = item
        else:
            tr.items.append(item)
        tr.seq += 1
        if tr.seq < tr.end:
            return [self._request(tr)]
        self._transfer = None
        refusal = check_plan(tr.items, mtype)
        if refusal is not None:
            return self._refuse("plan_refused_items", who, refusal[0], mtype,
                                f"Plan refused: {refusal[1]}")
        self.store.replace(mtype, tuple(tr.items))
        self.counters["plan_uploads"] += 1
        return [self._ack(who, m.MAV_MISSION_ACCEPTED, mtype, self.store.crc[mtype])]

    def _request_list(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        who, mtype = sender_of(msg), int(msg.mission_type)
        tr = self._active()
        if tr is not None and not (not tr.upload and tr.partner == who):
            self.counters["plan_busy"] += 1
            self._note("Mission download request ignored, already active", m.MAV_SEVERITY_INFO)
            return []
        count = len(self.store.items[mtype])
        now = self.clock()
        self._transfer = _Transfer(False, who, mtype, count, 0, count, True, now, now)
        self.counters["plan_downloads"] += 1
        return [MissionCount(*who, count, mtype, opaque_id=self.store.crc[mtype])]

    def _request_item(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        who, mtype, seq = sender_of(msg), int(msg.mission_type), int(msg.seq)
        tr = self._transfer
        if tr is None:
            return []  # PX4 ignores it silently (buggy OSDs)
        if tr.upload or tr.partner != who or tr.mission_type != mtype:
            self.counters["plan_busy"] += 1
            return []
        tr.last_recv_s = self.clock()
        if seq == tr.seq and seq < tr.count:
            tr.seq += 1
        elif seq != tr.seq - 1:
            self._transfer = None
            return self._refuse("plan_out_of_order", who, m.MAV_MISSION_ERROR, mtype,
                                "WPM: REJ. CMD: Req. WP was unexpected")
        items = self.store.items[mtype]
        if seq >= len(items):  # the plan changed under the download
            self._transfer = None
            return self._refuse("plan_errors", who, m.MAV_MISSION_ERROR, mtype)
        as_int = msg.get_type() == "MISSION_REQUEST_INT"
        return [items[seq].message(who, as_int, self.store.progress.current_seq)]

    def _gcs_ack(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        tr = self._transfer
        if tr is not None and sender_of(msg) == tr.partner:
            if not tr.upload and int(msg.mission_type) == tr.mission_type:
                self._transfer = None  # end of a download (or the GCS cancelled it)
            elif tr.upload and int(msg.type) == m.MAV_MISSION_OPERATION_CANCELLED:
                self._transfer = None
        return []

    def _clear(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        who, mtype = sender_of(msg), int(msg.mission_type)
        if self._active() is not None:
            self.counters["plan_busy"] += 1
            self._note("WPM: IGN CLEAR CMD: Busy")
            return []
        for t in (PLAN_TYPES if mtype == m.MAV_MISSION_TYPE_ALL else (mtype,)):
            self.store.replace(t, ())
        return [self._ack(who, m.MAV_MISSION_ACCEPTED, mtype)]

    def load(self, plans: dict[int, tuple[PlanItem, ...]]) -> None:
        """Store checked plans by type (``qgc_plan.load_plan``: ``qfsitl vehicle --plan``)."""
        for mission_type, items in plans.items():
            self.store.replace(mission_type, items)

    def _set_current_message(self, msg: MAVLinkMessage) -> list[MAVLinkMessage]:
        if not self.set_current(int(msg.seq)):
            self._note("WPM: WP CURR CMD: Not in list")
        return []

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current mission item; False if it is not in the plan (or a
        transfer is going on, as PX4 "busy")."""
        if self._active() is not None or not self.store.set_current(seq):
            self.counters["plan_errors"] += 1
            return False
        return True

    # --- periodic -------------------------------------------------------------------------

    def poll(self) -> list[MAVLinkMessage]:
        """What is due now: a retried request, a timeout, MISSION_CURRENT and
        MISSION_ITEM_REACHED."""
        now = self.clock()
        out: list[MAVLinkMessage] = []
        tr = self._transfer
        if tr is not None:
            if now - tr.last_recv_s > TIMEOUT_S:
                self._transfer = None
                if not tr.upload and tr.seq >= tr.count:
                    self.counters["plan_downloads_unacked"] += 1  # all sent (MAVProxy)
                else:
                    self.counters["plan_timeouts"] += 1
                    self._note("Operation timeout")
            elif tr.upload and now - tr.last_sent_s > RETRY_S:
                self.counters["plan_retries"] += 1
                out.append(self._request(tr))
        out.extend(self._progress_messages(now))
        return out

    def _progress_messages(self, now: float) -> list[MAVLinkMessage]:
        p = self.store.progress
        total = len(self.store.items[MISSION])
        state = p.state(total)
        current = (p.current_seq, total, state)
        out: list[MAVLinkMessage] = []
        periodic = now >= self._current_next_s
        if p.reached_seq != self._sent_reached and p.reached_seq >= 0 and total > 0:
            self._sent_reached, self._reached_repeats = p.reached_seq, 0
            out.append(m.MAVLink_mission_item_reached_message(p.reached_seq))
        if current != self._sent_current or periodic:
            self._sent_current = current
            self._current_next_s = now + CURRENT_PERIOD_S
            crc = self.store.crc
            out.append(MissionCurrent(
                p.current_seq, total if total > 0 else 0xFFFF, state, 0,
                mission_id=crc[MISSION], fence_id=crc[FENCE], rally_points_id=crc[RALLY]))
            if periodic and self._sent_reached >= 0 and self._reached_repeats < REACHED_REPEATS:
                self._reached_repeats += 1
                out.append(m.MAVLink_mission_item_reached_message(self._sent_reached))
        return out


_HANDLERS: dict[str, Callable[[PlanServer, MAVLinkMessage], list[MAVLinkMessage]]] = {
    "MISSION_COUNT": PlanServer._count,
    "MISSION_WRITE_PARTIAL_LIST": PlanServer._partial,
    "MISSION_ITEM_INT": PlanServer._item,
    "MISSION_ITEM": PlanServer._item,
    "MISSION_REQUEST_LIST": PlanServer._request_list,
    "MISSION_REQUEST_INT": PlanServer._request_item,
    "MISSION_REQUEST": PlanServer._request_item,
    "MISSION_ACK": PlanServer._gcs_ack,
    "MISSION_CLEAR_ALL": PlanServer._clear,
    "MISSION_SET_CURRENT": PlanServer._set_current_message,
}
