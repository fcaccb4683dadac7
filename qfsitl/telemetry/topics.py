"""Every telemetry topic and its payload, defined once.

Key expressions: ``qfsitl/<vehicle>/<topic>``. Payloads are JSON objects carrying an
envelope (``schema``, ``version``, ``seq``, ``t_sim_s``, ``t_wall_s``, ``vehicle``,
``source``) plus the topic's fields. Frames: the paper's E-frame as NWU (x north, y west,
z up) and the body frame FLU (x forward, y left, z up); Euler angles are ZYX
(phi roll, theta pitch, psi yaw). ``seq`` counts the samples one publisher (one
``source``) sent on one topic, from 0, so a gap in ``seq`` is a lost sample.

From the tables here come the JSON Schema of each topic (:func:`json_schema`, used in MCAP
files and in tests) and the documentation (:func:`topics_markdown`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

ROOT = "qfsitl"
SCHEMA_PREFIX = "qfsitl."
FOXGLOVE_PREFIX = "foxglove/"
"""Topics ``qfsitl/<vehicle>/foxglove/<kind>``: the Foxglove scene channels that the live
server and the recorder derive from the topics below (protobuf, Foxglove's schemas; see
:mod:`qfsitl.telemetry.foxglove_scene`), never published on zenoh."""


@dataclass(frozen=True)
class Field:
    """One payload field.

    :param kind: JSON type: ``number``, ``integer``, ``boolean``, ``string`` or ``object``.
    :param length: for arrays of numbers, the number of elements; None for a scalar.
    :param labels: element names of an array, for docs and CSV columns.
    """

    name: str
    unit: str
    description: str
    kind: str = "number"
    length: int | None = None
    labels: tuple[str, ...] = ()


@dataclass(frozen=True)
class Topic:
    """One topic: its name under ``qfsitl/<vehicle>/``, schema version, publisher, fields."""

    name: str
    version: int
    source: str
    description: str
    fields: tuple[Field, ...]

    @property
    def schema(self) -> str:
        """Schema name carried in every payload, e.g. ``qfsitl.state``."""
        return SCHEMA_PREFIX + self.name


def _vec(name: str, unit: str, description: str, labels: str = "x,y,z") -> Field:
    parts = tuple(labels.split(","))
    return Field(name, unit, description, "number", len(parts), parts)


ENVELOPE: tuple[Field, ...] = (
    Field("schema", "-", "payload schema name, e.g. qfsitl.state", "string"),
    Field("version", "-", "schema version; bumped on incompatible change", "integer"),
    Field("seq", "-", "per-publisher, per-topic sample number from 0 (gap = lost)", "integer"),
    Field("t_sim_s", "s", "simulated time of the sample", "number"),
    Field("t_wall_s", "s", "wall-clock time (Unix epoch) when published", "number"),
    Field("vehicle", "-", "vehicle name, as in the key expression", "string"),
    Field("source", "-", "publishing process, e.g. vehicle or offboard", "string"),
)

_ANGLES = "phi,theta,psi"
_ROTORS = "1,2,3,4"

EVENT_KINDS = (
    "arm",
    "disarm",
    "mode",
    "failsafe",
    "mission_start",
    "mission_end",
    "refused_input",
    "info",
    "warning",
    "error",
)

TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(
            "state",
            1,
            "vehicle",
            "true state of the simulated vehicle",
            (
                _vec("pos_m", "m", "position in E (NWU)"),
                _vec("vel_m_s", "m/s", "velocity in E (NWU)"),
                _vec("quat_wxyz", "-", "attitude quaternion body FLU -> E", "w,x,y,z"),
                _vec("euler_rad", "rad", "Euler angles ZYX (roll, pitch, yaw)", _ANGLES),
                _vec("omega_body_rad_s", "rad/s", "body rates p, q, r (FLU)", "p,q,r"),
                _vec("rotor_rad_s", "rad/s", "rotor speeds Omega1..Omega4", _ROTORS),
                Field("on_ground", "-", "vehicle rests on the ground", "boolean"),
            ),
        ),
        Topic(
            "sensors",
            1,
            "vehicle",
            "measurements the controller sees",
            (
                _vec("pos_m", "m", "measured position in E (NWU)"),
                _vec("vel_m_s", "m/s", "measured velocity in E (NWU)"),
                _vec("euler_rad", "rad", "measured Euler angles ZYX", _ANGLES),
                _vec("omega_body_rad_s", "rad/s", "measured body rates (FLU)", "p,q,r"),
            ),
        ),
        Topic(
            "reference",
            1,
            "offboard",
            "flat outputs x, y, z, psi and derivatives",
            (
                _vec("pos_m", "m", "reference position in E (NWU)"),
                _vec("vel_m_s", "m/s", "reference velocity"),
                _vec("acc_m_s2", "m/s^2", "reference acceleration"),
                Field("psi_rad", "rad", "reference yaw"),
                Field("psi_rate_rad_s", "rad/s", "reference yaw rate"),
                Field("psi_acc_rad_s2", "rad/s^2", "reference yaw acceleration"),
            ),
        ),
        Topic(
            "ideal",
            1,
            "offboard",
            "designed linear closed loop's response",
            (_vec("pos_m", "m", "ideal position in E (NWU)"),),
        ),
        Topic(
            "control",
            1,
            "offboard",
            "controller outputs",
            (
                _vec("v_m_s2", "m/s^2", "virtual input v of the position loop (after yaw comp.)"),
                _vec("u", "N, N m, N m, N m", "U1 thrust, U2..U4 torques", "U1,U2,U3,U4"),
                _vec("omega_cmd_rad_s", "rad/s", "commanded rotor speeds", _ROTORS),
                _vec("attitude_target_euler_rad", "rad", "attitude target ZYX", _ANGLES),
                Field("thrust_n", "N", "total thrust command"),
            ),
        ),
        Topic(
            "events",
            1,
            "any",
            "discrete events",
            (
                Field("kind", "-", "one of: " + ", ".join(EVENT_KINDS), "string"),
                Field("text", "-", "human-readable detail", "string"),
            ),
        ),
        Topic(
            "status",
            1,
            "any",
            "health of the publishing process",
            (
                Field("rates_hz", "Hz", "samples per second per topic", "object"),
                Field("counters", "-", "named counters (published, dropped, ...)", "object"),
                Field("link", "-", "link health (MAVLink, lockstep, ...)", "object"),
            ),
        ),
    )
}


def key(vehicle: str, topic: str) -> str:
    """Key expression of ``topic`` for ``vehicle``: ``qfsitl/<vehicle>/<topic>``."""
    if "/" in vehicle or not vehicle:
        raise ValueError(f"vehicle name must be non-empty without '/': {vehicle!r}")
    return f"{ROOT}/{vehicle}/{topic}"


def subscription(vehicle: str | None = None) -> str:
    """Key expression matching every topic of ``vehicle`` (None: of every vehicle)."""
    return f"{ROOT}/**" if vehicle is None else f"{ROOT}/{vehicle}/**"


def parse_key(key_expr: str) -> tuple[str, str]:
    """Split ``qfsitl/<vehicle>/<topic...>`` into ``(vehicle, topic)``."""
    parts = str(key_expr).split("/", 2)
    if len(parts) != 3 or parts[0] != ROOT:
        raise ValueError(f"not a qfsitl key expression: {key_expr!r}")
    return parts[1], parts[2]


def _field_schema(f: Field) -> dict[str, Any]:
    desc = f"{f.description} [{f.unit}]"
    if f.length is not None:
        return {
            "type": "array",
            "items": {"type": ["number", "null"]},
            "minItems": f.length,
            "maxItems": f.length,
            "description": desc,
        }
    if f.kind == "object":
        return {"type": "object", "description": desc}
    if f.kind == "number":
        return {"type": ["number", "null"], "description": desc}
    return {"type": f.kind, "description": desc}


def json_schema(topic: str) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of a topic's payload, envelope included."""
    t = TOPICS[topic]
    props = {f.name: _field_schema(f) for f in ENVELOPE + t.fields}
    props["schema"]["const"] = t.schema
    props["version"]["const"] = t.version
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": t.schema,
        "description": t.description,
        "type": "object",
        "properties": props,
        "required": [f.name for f in ENVELOPE + t.fields],
    }


def viewer_json_schema(topic: str) -> dict[str, Any]:
    """:func:`json_schema` as Foxglove's and Lichtblick's apps read it: each field with one
    type name (a nullable number, ``["number", "null"]``, becomes ``"number"``).

    Their JSON Schema reader (``parseJsonSchema`` in Lichtblick's ``packages/mcap-support``,
    from Foxglove's ``@foxglove/mcap-support``) takes ``type`` as a single name and refuses a
    channel whose schema has a list ("Failed to parse channel schema": no plot, no topic); a
    null value (a NaN sample) still decodes, the plots leave a gap."""

    def one_type(node: Any) -> Any:
        if isinstance(node, dict):
            out = {k: one_type(v) for k, v in node.items()}
            kind = out.get("type")
            if isinstance(kind, list):
                names = [k for k in kind if k != "null"]
                out["type"] = names[0] if len(names) == 1 else kind
            return out
        return [one_type(v) for v in node] if isinstance(node, list) else node

    return one_type(json_schema(topic))


def csv_columns(topic: str) -> list[str]:
    """Flat CSV column names of a topic: arrays become ``name_label`` columns."""
    cols = []
    for f in ENVELOPE + TOPICS[topic].fields:
        if f.length is None:
            cols.append(f.name)
        else:
            cols.extend(f"{f.name}_{label}" for label in f.labels)
    return cols


def flatten(topic: str | None, payload: dict[str, Any]) -> dict[str, Any]:
    """Flatten a payload to CSV cells (arrays to ``name_label``; objects stay as dicts)."""
    spec = {f.name: f for f in TOPICS[topic].fields} if topic in TOPICS else {}
    row: dict[str, Any] = {}
    for name, value in payload.items():
        f = spec.get(name)
        if f is not None and f.length is not None and isinstance(value, list):
            row.update(zip((f"{name}_{lbl}" for lbl in f.labels), value, strict=False))
        else:
            row[name] = value
    return row


def validate(payload: dict[str, Any]) -> list[str]:
    """Light validation without jsonschema: list of problems (empty when valid)."""
    problems = []
    schema = payload.get("schema", "")
    name = schema[len(SCHEMA_PREFIX) :] if isinstance(schema, str) else ""
    topic = TOPICS.get(name)
    if topic is None:
        return [f"unknown schema {schema!r}"]
    if payload.get("version") != topic.version:
        problems.append(f"{schema}: version {payload.get('version')!r} != {topic.version}")
    for f in ENVELOPE + topic.fields:
        if f.name not in payload:
            problems.append(f"{schema}: missing field {f.name}")
        elif f.length is not None and len(payload[f.name]) != f.length:
            problems.append(f"{schema}: {f.name} has {len(payload[f.name])} != {f.length}")
    return problems


def topics_markdown() -> str:
    """Markdown documentation of every topic: key, schema, version and a field table."""
    lines = [
        "Key expressions `qfsitl/<vehicle>/<topic>`; JSON payloads. Every payload carries:",
        "",
        "| field | unit | description |",
        "|---|---|---|",
    ]
    lines += [f"| `{f.name}` | {f.unit} | {f.description} |" for f in ENVELOPE]
    for t in TOPICS.values():
        lines += [
            "",
            f"### `{t.name}` — {t.description}",
            "",
            f"Schema `{t.schema}` version {t.version}, published by: {t.source}.",
            "",
            "| field | unit | elements | description |",
            "|---|---|---|---|",
        ]
        for f in t.fields:
            elements = ", ".join(f.labels) if f.labels else f.kind
            lines.append(f"| `{f.name}` | {f.unit} | {elements} | {f.description} |")
    return "\n".join(lines) + "\n"
