"""Mission fields by dotted path: ``controller.estimates.mass_scale``, ``wind.velocity_m_s[0]``.

:func:`parse_path` checks a path against the schema (a field that does not exist, or a section
where a value is expected, is an error naming the path and what it could be);
:func:`with_fields` returns a copy of a mission with values set at paths, validated by the
schema like a mission file (a value it refuses is an error naming the field). A section left
out of the mission (``wind``) is created with its defaults when a path goes into it.
"""

from __future__ import annotations

import difflib
import re
import typing
from collections.abc import Mapping
from types import UnionType
from typing import Any

from pydantic import BaseModel, ValidationError

from qfsitl.mission.loader import describe_validation_error, format_loc
from qfsitl.mission.schema import Loc, Mission

_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


class FieldPathError(ValueError):
    """A path or value the schema refuses: ``str(error)`` is ``<field>: <what>``."""

    def __init__(self, field: str, detail: str) -> None:
        self.field = field
        self.detail = detail
        super().__init__(f"{field}: {detail}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.field, self.detail))


def _split(path: str) -> Loc:
    """``'a.b[2].c'`` -> ``('a', 'b', 2, 'c')``; FieldPathError when it is not that form."""
    loc: list[str | int] = []
    pos = 0
    while pos < len(path):
        match = _TOKEN.match(path, pos)
        if match is None or (pos == 0 and path.startswith(".")):
            raise FieldPathError(path, "not a field path (expected names joined by '.', "
                                       "list items as [i], e.g. wind.velocity_m_s[0])")
        name, index = match.groups()
        loc.append(name if name is not None else int(index))
        pos = match.end()
    if not loc:
        raise FieldPathError(path, "empty field path")
    return tuple(loc)


def _arms(tp: Any) -> list[Any]:
    """The alternatives of a type: ``Annotated`` stripped, ``None`` left out."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) in (typing.Union, UnionType):
        out = []
        for arm in typing.get_args(tp):
            if arm is not type(None):
                out.extend(_arms(arm))
        return out
    return [tp]


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _step(arms: list[Any], part: str | int, where: str) -> list[Any]:
    """The types found one step down at ``part``; FieldPathError when there is none."""
    found: list[Any] = []
    for arm in arms:
        origin = typing.get_origin(arm)
        if isinstance(part, int) and origin is list:
            found.extend(_arms(typing.get_args(arm)[0]))
        elif isinstance(part, str) and origin is dict:
            found.extend(_arms(typing.get_args(arm)[1]))
        elif isinstance(part, str) and _is_model(arm) and part in arm.model_fields:
            found.extend(_arms(arm.model_fields[part].annotation))
    if found:
        return found
    models = [arm for arm in arms if _is_model(arm)]
    if isinstance(part, str) and models:
        names = list(models[0].model_fields)
        close = difflib.get_close_matches(part, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return _fail(where, part, f"unknown field{hint}; expected one of: {', '.join(names)}")
    what = "a list" if any(typing.get_origin(a) is list for a in arms) else "a value"
    return _fail(where, part, f"{where or 'the mission'} is {what}, it has no {part!r}")


def _fail(where: str, part: str | int, detail: str) -> list[Any]:
    raise FieldPathError(format_loc((*_split(where), part)) if where else str(part), detail)


def parse_path(path: str) -> Loc:
    """The location of the value at dotted ``path`` in a mission, checked against the schema.

    Raises FieldPathError for a malformed path, an unknown field, or a path that ends at a
    section (a mapping of fields) rather than a value.
    """
    loc = _split(path.strip())
    arms: list[Any] = [Mission]
    for i, part in enumerate(loc):
        arms = _step(arms, part, format_loc(loc[:i]))
    if all(_is_model(arm) for arm in arms):
        raise FieldPathError(format_loc(loc), "is a section, not a value: name one of its "
                             f"fields ({', '.join(arms[0].model_fields)})")
    return loc


def _section_default(tp_arms: list[Any]) -> dict[str, Any]:
    """The defaults of a section left out of the mission (e.g. ``wind``)."""
    for arm in tp_arms:
        if _is_model(arm):
            return arm().model_dump()
    return {}


def _put(data: dict[str, Any], loc: Loc, value: object) -> None:
    """Set ``value`` at ``loc`` in the plain data of a mission (checked by parse_path)."""
    node: Any = data
    arms: list[Any] = [Mission]
    for i, part in enumerate(loc[:-1]):
        arms = _step(arms, part, format_loc(loc[:i]))
        child = node[part] if isinstance(part, int) and part < len(node) else (
            node.get(part) if isinstance(node, dict) else None)
        if child is None:
            if isinstance(part, int):
                raise FieldPathError(format_loc(loc[: i + 1]),
                                     f"index {part} is past the end of a list of {len(node)}")
            child = _section_default(arms)
            node[part] = child
        node = child
    last = loc[-1]
    if isinstance(last, int) and not (isinstance(node, list) and last < len(node)):
        size = len(node) if isinstance(node, list) else 0
        raise FieldPathError(format_loc(loc), f"index {last} is past the end of a list of {size}")
    node[last] = value


def with_fields(mission: Mission, values: Mapping[str, object]) -> Mission:
    """A copy of ``mission`` with each ``values[path]`` set at ``path``, validated by the schema.

    The copy keeps the mission's ``source_path``. Raises FieldPathError naming the field when a
    path is not in the schema or the schema refuses a value.
    """
    data = mission.model_dump()
    for path, value in values.items():
        _put(data, parse_path(path), value)
    try:
        out = Mission.model_validate(data)
    except ValidationError as exc:
        loc, detail = describe_validation_error(exc)
        raise FieldPathError(format_loc(loc) or "mission", detail) from None
    out.source_path = mission.source_path
    return out
