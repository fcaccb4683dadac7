"""One place for every address: no port literal and no loopback address outside
``qfsitl/mavlink/ports.py``, no ground-station or companion id outside
``qfsitl/mavlink/ids.py`` (issue 21, "one module per fact").

The scan reads every ``*.py`` under qfsitl/, sim_vehicle/, bench/, scripts/ and tests/ with
:mod:`ast` and looks at code only: an integer constant that is one of qfsitl's ports, or a
string constant (f-string pieces included) that holds ``127.0.0.1`` or such a port as a
number. Comments are not in the tree at all, and docstrings (a string that is a statement by
itself: module, class, function and attribute docstrings) are prose that may say
"14540 + N"; they are skipped. A port is any base of ``qfsitl.mavlink.ports`` plus the
instances 0..9 of it, read from that module's own functions, so the list is not written
twice. The ids are checked where they are given: a constant 255, 190 or 191 passed to
``MavCodec(...)`` or as ``source_system=`` / ``source_component=``.
"""

from __future__ import annotations

import ast
import functools
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from qfsitl.mavlink import ids, ports

ROOT = Path(__file__).resolve().parents[1]
TREES = ("qfsitl", "sim_vehicle", "bench", "scripts", "tests")
OWNER = ROOT / "qfsitl" / "mavlink" / "ports.py"
IDS_OWNER = ROOT / "qfsitl" / "mavlink" / "ids.py"
INSTANCES = range(10)
"""Instances whose ports count as literals (a base plus 0..9, or 0..90 in ArduPilot's tens)."""


def port_literals() -> frozenset[int]:
    """Every port number qfsitl uses, from ``qfsitl.mavlink.ports`` (bases and instances)."""
    per_instance = (ports.offboard_port, ports.vehicle_offboard_port, ports.vehicle_gcs_port,
                    ports.gcs_port, ports.px4_sim_port, ports.ardupilot_json_port,
                    ports.zenoh_vehicle_port, ports.zenoh_offboard_port, ports.vehicle_gate_port)
    found = {f(n) for f in per_instance for n in INSTANCES}
    found |= {ports.ardupilot_mavlink_port(n, serial)
              for n in INSTANCES for serial in range(len(ports.ARDUPILOT_SERIAL_OFFSETS))}
    return frozenset(found | {ports.ZENOH_ROUTER_PORT, ports.FOXGLOVE_PORT,
                              *ports.zenoh_tool_ports()})


PORTS = port_literals()
_NUMBER = re.compile(r"(?<![\d.])\d{4,5}(?![\d.])")


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the string constants that are statements by themselves (docstrings)."""
    return {id(node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
            and isinstance(node.value.value, str)}


def scan_source(source: str, name: str) -> Iterator[str]:
    """``name:line: what`` for each port literal or loopback address in the code of
    ``source`` (comments and docstrings aside)."""
    return scan_tree(ast.parse(source, filename=name), name)


def scan_tree(tree: ast.AST, name: str) -> Iterator[str]:
    """:func:`scan_source` of a parsed module."""
    prose = _docstrings(tree)
    constants = (n for n in ast.walk(tree) if isinstance(n, ast.Constant))
    for node in sorted(constants, key=lambda n: (n.lineno, n.col_offset)):
        if id(node) in prose:
            continue
        value = node.value
        if isinstance(value, int) and not isinstance(value, bool) and value in PORTS:
            yield f"{name}:{node.lineno}: port {value}"
        elif isinstance(value, str):
            if ports.LOOPBACK in value:
                yield f"{name}:{node.lineno}: address {ports.LOOPBACK!r}"
            for number in _NUMBER.findall(value):
                if int(number) in PORTS:
                    yield f"{name}:{node.lineno}: port {number} in a string"


IDS = frozenset({ids.GCS_SYSID, ids.GCS_COMPID, ids.OFFBOARD_COMPID})
ID_CALLS = frozenset({"MavCodec"})
ID_KEYWORDS = frozenset({"sysid", "compid", "source_system", "source_component"})


def _call_name(call: ast.Call) -> str:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""


def scan_ids(source: str, name: str) -> Iterator[str]:
    """``name:line: what`` for each ground-station or companion id written as a number where
    an id is given (``MavCodec(255, 190)``, ``source_system=255``)."""
    return scan_ids_tree(ast.parse(source, filename=name), name)


def scan_ids_tree(tree: ast.AST, name: str) -> Iterator[str]:
    """:func:`scan_ids` of a parsed module."""
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        given = [*node.args] if _call_name(node) in ID_CALLS else []
        given += [k.value for k in node.keywords if k.arg in ID_KEYWORDS]
        for arg in given:
            if isinstance(arg, ast.Constant) and arg.value in IDS:
                yield f"{name}:{arg.lineno}: id {arg.value}"


@functools.cache
def parsed_tree() -> tuple[tuple[Path, ast.Module], ...]:
    """Every ``*.py`` the rules cover, parsed once for all the scans."""
    paths = sorted(p for tree in TREES for p in (ROOT / tree).rglob("*.py")
                   if ".venv" not in p.parts)
    return tuple((p, ast.parse(p.read_text(), filename=str(p))) for p in paths)


def test_no_port_or_loopback_literal_outside_the_ports_module() -> None:
    offences = [hit for path, tree in parsed_tree() if path != OWNER
                for hit in scan_tree(tree, str(path.relative_to(ROOT)))]
    assert not offences, ("ports and the loopback address live in qfsitl/mavlink/ports.py; "
                          "import them:\n"
                          + "\n".join(offences))


@pytest.mark.parametrize("snippet", [
    f"PEER = {ports.OFFBOARD_PORT_BASE}\n",
    f"addr = ('{ports.LOOPBACK}', base + n)\n",
    f"url = f'udpin:{{host}}:{{{ports.GCS_PORT} + instance}}'\n",
    f"def f():\n    return {ports.ardupilot_mavlink_port(1, 1)}\n",
    f"help = 'default port {ports.FOXGLOVE_PORT}'\n",
])
def test_the_scan_names_a_literal_in_code(snippet: str) -> None:
    hits = list(scan_source("import os\n" + snippet, "snippet.py"))
    assert hits and all(h.startswith("snippet.py:") for h in hits), hits
    assert int(hits[0].split(":")[1]) >= 2  # the line of the literal, not of the import


def test_the_scan_leaves_prose_alone() -> None:
    prose = (f'"""Listens on {ports.LOOPBACK}:{ports.OFFBOARD_PORT_BASE} + N."""\n'
             f"# the vehicle sends from {ports.VEHICLE_OFFBOARD_PORT_BASE} + N\n"
             "def f():\n"
             f'    """Port {ports.GCS_PORT}."""\n'
             "    return 1\n"
             "X = 2\n"
             f'"""Attribute docstring: {ports.PX4_SIM_PORT_BASE} + N."""\n')
    assert list(scan_source(prose, "prose.py")) == []


def test_no_ground_station_or_companion_id_outside_the_ids_module() -> None:
    offences = [hit for path, tree in parsed_tree() if path != IDS_OWNER
                for hit in scan_ids_tree(tree, str(path.relative_to(ROOT)))]
    assert not offences, ("system and component ids live in qfsitl/mavlink/ids.py; import "
                          "them:\n" + "\n".join(offences))


@pytest.mark.parametrize("snippet", [
    f"codec = MavCodec({ids.GCS_SYSID}, {ids.GCS_COMPID})\n",
    f"c = mavutil.mavlink_connection(url, source_system={ids.GCS_SYSID})\n",
    f"codec = MavCodec(sysid=1, compid={ids.OFFBOARD_COMPID})\n",
])
def test_the_id_scan_names_an_id_given_as_a_number(snippet: str) -> None:
    hits = list(scan_ids("import os\n" + snippet, "snippet.py"))
    assert hits and hits[0].startswith("snippet.py:2:"), hits


def test_the_id_scan_leaves_other_numbers_alone() -> None:
    assert list(scan_ids("codec = MavCodec(1, 1)\nx = f(255)\n", "ok.py")) == []


def test_the_port_list_reaches_every_base() -> None:
    """The list the scan uses holds each base the module defines (so none escapes it)."""
    bases = {value for key, value in vars(ports).items()
             if key.isupper() and isinstance(value, int) and key.endswith(("_PORT", "_BASE"))}
    assert bases and bases <= PORTS


DOCKER = ROOT / "docker"
_ADDRESS = re.compile(r"\b\d{1,3}(?:\.\d{1,3}){3}\b")


def test_both_processes_offset_their_ports_by_the_ports_module_s_rule(tmp_path) -> None:
    """The vehicle's and the offboard's options resolve a base port (the default or one
    given on the command line) for an instance by ``ports.with_instance``: the same ports
    as the module's own functions for the defaults, and a given base moved the same way."""
    from qfsitl.apps.offboard.app import OffboardOptions
    from qfsitl.mission import load_mission
    from sim_vehicle.process import VehicleOptions
    from tests.sitl import MISSIONS

    off = OffboardOptions(mission=load_mission(MISSIONS / "steps_short.yaml"),
                          out_dir=tmp_path, instance=3)
    assert (off.listen_port_n, off.vehicle_port_n) == (ports.offboard_port(3),
                                                        ports.vehicle_offboard_port(3))
    veh = VehicleOptions(instance=3)
    assert veh.port(veh.offboard_listen_port) == ports.vehicle_offboard_port(3)
    assert veh.port(veh.offboard_peer_port) == ports.offboard_port(3)
    assert veh.port(veh.gcs_listen_port) == ports.vehicle_gcs_port(3)
    given = OffboardOptions(mission=off.mission, out_dir=tmp_path, instance=3,
                            listen_port=20000)
    assert given.listen_port_n == ports.with_instance(20000, 3) == 20003


def test_the_docker_files_spell_the_ports_modules_numbers() -> None:
    """The compose files and zenoh configs cannot import ``ports.py``, so their numbers are
    checked against it: every address is loopback, the only port written is the zenoh
    router's (their comments name the others by role: README, "Ports and frames"), and
    the zenoh endpoints are written as ``zenoh_endpoint`` writes them."""
    allowed = {ports.ZENOH_ROUTER_PORT}
    router = ports.zenoh_endpoint(ports.ZENOH_ROUTER_PORT)
    files = sorted(p for p in DOCKER.iterdir() if p.suffix in (".yaml", ".json5"))
    assert files
    for path in files:
        text = path.read_text()
        for n, line in enumerate(text.splitlines(), 1):
            assert set(_ADDRESS.findall(line)) <= {ports.LOOPBACK}, f"{path.name}:{n}: {line}"
            if "_ms:" in line:  # zenoh's timings in ms, not ports
                continue
            numbers = {int(m) for m in _NUMBER.findall(line)}
            assert numbers <= allowed, f"{path.name}:{n}: {sorted(numbers - allowed)}"
        if path.suffix == ".json5":
            assert f'"{router}"' in text, f"{path.name}: no endpoint {router}"
