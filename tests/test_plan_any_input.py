"""Any input to the mission protocol and the .plan loader: never an exception.

The link-level fuzz (``test_any_input``) sends one message at a time, so a MISSION_ITEM never
arrives inside a transfer. Here sequences of mission-protocol messages with any field values
(``tests.fuzzing.payloads``) go to a ``PlanServer`` in process, with a valid MISSION_COUNT
often first so that fuzzed items reach the feasibility checks and the store; every answer,
every periodic message and a download of whatever was stored must pack onto the wire. And
QGroundControl .plan files with any leaf replaced by any JSON value load or raise
``PlanFileError``, never anything else; what loads is stored and downloads.
"""

from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from qfsitl.mavlink.codec import MavCodec
from qfsitl.mavlink.frames import DEFAULT_HOME
from qfsitl.mavlink.ids import GCS_COMPID, GCS_SYSID
from sim_vehicle.flightstack.missions import PlanServer
from sim_vehicle.flightstack.plan_items import PLAN_TYPES
from sim_vehicle.flightstack.qgc_plan import PlanFileError, load_plan
from tests.fuzzing import frame, payloads

M = mavlink
GCS = MavCodec(GCS_SYSID, GCS_COMPID)
VEHICLE = MavCodec()
EXAMPLE = Path(__file__).resolve().parents[1] / "missions" / "plans" / "square.plan"
CLASSES = (M.MAVLink_mission_count_message, M.MAVLink_mission_item_int_message,
           M.MAVLink_mission_item_message, M.MAVLink_mission_request_list_message,
           M.MAVLink_mission_request_int_message, M.MAVLink_mission_request_message,
           M.MAVLink_mission_ack_message, M.MAVLink_mission_clear_all_message,
           M.MAVLink_mission_set_current_message,
           M.MAVLink_mission_write_partial_list_message)
#: as tests/test_any_input.py: QFSITL_FUZZ_EXAMPLES=500 for a deeper search (1500 of each
#: passed once by hand); the default keeps the fast tier fast
EXAMPLES = int(os.environ.get("QFSITL_FUZZ_EXAMPLES", "10"))
SEQUENCES = settings(max_examples=8 * EXAMPLES, deadline=None, database=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FILES = settings(SEQUENCES, max_examples=4 * EXAMPLES)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@st.composite
def message(draw: st.DrawFn) -> M.MAVLink_message | None:
    """A mission-protocol message with any fields, aimed at the vehicle more often than not."""
    cls = draw(st.sampled_from(CLASSES))
    decoded = VEHICLE.decode(frame(cls.id, draw(payloads(cls)), GCS_SYSID, GCS_COMPID))
    if not decoded:
        return None
    (msg,) = decoded
    if draw(st.booleans()):
        msg.target_system, msg.target_component = 1, 1
    if hasattr(msg, "mission_type") and draw(st.booleans()):
        msg.mission_type = draw(st.sampled_from(PLAN_TYPES))
    return msg


def _packs(msgs: list[M.MAVLink_message] | None) -> None:
    for msg in msgs or []:
        GCS.decode(VEHICLE.pack(msg))  # raises if a field does not fit its wire type


def _download_all(server: PlanServer) -> None:
    for mtype in PLAN_TYPES:
        _packs(server.handle(M.MAVLink_mission_request_list_message(1, 1, mtype)))
        for seq in range(len(server.store.items[mtype])):
            req = M.MAVLink_mission_request_int_message(1, 1, seq, mtype)
            _packs(server.handle(GCS.decode(GCS.pack(req))[0]))
            legacy = M.MAVLink_mission_request_message(1, 1, seq, mtype)
            _packs(server.handle(GCS.decode(GCS.pack(legacy))[0]))
        _packs(server.handle(M.MAVLink_mission_ack_message(1, 1, 0, mtype)))


@SEQUENCES
@given(steps=st.lists(st.tuples(st.integers(0, 5), message(), st.floats(0.0, 6.0)),
                      min_size=1, max_size=12))
def test_any_mission_messages_never_raise_and_every_answer_packs(steps) -> None:
    clock = Clock()
    server = PlanServer(clock=clock)
    for count, msg, dt_s in steps:
        if count:  # a valid start, so that the fuzzed items land inside a transfer
            mtype = getattr(msg, "mission_type", 0) if msg is not None else 0
            mtype = mtype if mtype in PLAN_TYPES else 0
            _packs(server.handle(GCS.decode(GCS.pack(
                M.MAVLink_mission_count_message(1, 1, count, mtype)))[0]))
            if msg is not None and hasattr(msg, "seq") and msg.get_type().startswith(
                    "MISSION_ITEM"):
                msg.seq = server._transfer.seq if server._transfer else 0
        if msg is not None:
            _packs(server.handle(msg))
        clock.t += dt_s
        _packs(server.poll())
    _download_all(server)
    clock.t += 10.0
    _packs(server.poll())


LEAVES = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70),
    st.sampled_from([0, -1, 255, 256, 65535, 65536, 2**31, 2**32, 2**63, 5001, 16, 177]),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([1e300, -1e300, 3.5e38, 1e10, -0.0]), st.text(max_size=4),
    st.just([]), st.just({}), st.just([1, 2, 3]))


def _paths(doc: Any, path: tuple = ()) -> list[tuple]:
    out = [path]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*path, i))
    return out


DOC = json.loads(EXAMPLE.read_text())
PATHS = [p for p in _paths(DOC) if p]


@FILES
@example(edits=[(("mission", "items", 2, "params", 2), 3.5e38)])  # crashed the plan's CRC
@example(edits=[(("mission", "items", 3, "frame"), 300)])
@given(edits=st.lists(st.tuples(st.sampled_from(PATHS), LEAVES), min_size=1, max_size=3))
def test_a_plan_file_with_any_value_anywhere_loads_or_names_its_error(edits, tmp_path_factory
                                                                      ) -> None:
    doc = copy.deepcopy(DOC)
    for path, value in edits:
        node = doc
        try:
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed this path
    f = tmp_path_factory.mktemp("plan") / "fuzz.plan"
    f.write_text(json.dumps(doc, indent=4))
    try:
        plans = load_plan(f, DEFAULT_HOME)
    except PlanFileError as exc:
        assert str(exc).startswith(str(f)), exc
        return
    server = PlanServer()
    server.load(plans)
    _download_all(server)
    _packs(server.poll())
    assert all(math.isfinite(it.x) or not it.has_position()
               for items in plans.values() for it in items)
