"""Load mission YAML files into :class:`~qfsitl.mission.schema.Mission`, with located errors.

Every problem (YAML syntax, duplicate key, schema violation, unusable vehicle parameter file)
raises :class:`MissionError` with a one-line message ``<file>:<line>: <field>: <what>``,
e.g. ``missions/bad.yaml:12: controller.position.damping: Input should be a valid number,
got 'high'``. Lines are 1-based; list indices appear as ``reference.steps[2].t_s``.

Line rules: a field that is present points at its key's line (a list item at the item's
line); a missing field points at the line of the mapping that lacks it (the key introducing
that mapping, or the first line of the document or list item).

YAML details: the safe loader of PyYAML (YAML 1.1) plus YAML 1.2 style floats such as
``1e-3`` (PyYAML alone reads those as strings); anchors, aliases and ``<<`` merge keys work;
duplicate keys and non-string keys are errors.
"""

from __future__ import annotations

import difflib
import re
import typing
from pathlib import Path
from types import UnionType
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from qfsitl.mission.schema import FieldError, Loc, Mission
from sim_vehicle.params import load_params

_MAP_TAG = "tag:yaml.org,2002:map"
_SEQ_TAG = "tag:yaml.org,2002:seq"
_MERGE_TAG = "tag:yaml.org,2002:merge"


class MissionError(ValueError):
    """A bad mission: ``str(error)`` is one line ``<source>:<line>: <field>: <detail>``.

    Attributes: ``source`` (file path as given, or ``"<string>"``), ``line`` (1-based, or
    None when unknown), ``field`` (dotted path such as ``reference.steps[2].t_s``, or None)
    and ``detail`` (what is wrong).
    """

    def __init__(self, source: str, line: int | None, field: str | None, detail: str) -> None:
        self.source = source
        self.line = line
        self.field = field
        self.detail = " ".join(detail.split())  # one line, whatever the cause said
        where = source if line is None else f"{source}:{line}"
        what = self.detail if not field else f"{field}: {self.detail}"
        super().__init__(f"{where}: {what}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.source, self.line, self.field, self.detail))


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, also reading ``1e-3`` and ``2.5E4`` as floats (YAML 1.2)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def format_loc(loc: Loc) -> str:
    """A location as a dotted path, e.g. ``('reference', 'steps', 2)`` -> ``reference.steps[2]``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


class _Converter:
    """Turns a composed YAML node tree into plain Python values and remembers lines.

    ``lines`` maps each data location (tuple of keys and indices) to the 1-based line of the
    key (mapping entries) or of the item (list items) that holds it; ``()`` is the document.
    """

    def __init__(self, loader: _Loader, source: str) -> None:
        self._loader = loader
        self._source = source
        self._active: set[int] = set()
        self.lines: dict[Loc, int] = {}

    def convert(self, node: Node, loc: Loc, line: int) -> object:
        """The Python value of ``node`` found at ``loc`` (entry on ``line``)."""
        self.lines[loc] = line
        if isinstance(node, ScalarNode):
            try:
                return self._loader.construct_object(node, deep=True)
            except yaml.MarkedYAMLError as exc:
                raise _yaml_error(self._source, exc) from None
        if id(node) in self._active:
            raise self._error(node, loc, "recursive YAML alias")
        self._active.add(id(node))
        try:
            if isinstance(node, SequenceNode):
                self._check_tag(node, _SEQ_TAG, loc)
                return [
                    self.convert(item, (*loc, i), _line(item)) for i, item in enumerate(node.value)
                ]
            if isinstance(node, MappingNode):
                self._check_tag(node, _MAP_TAG, loc)
                return self._mapping(node, loc)
            raise self._error(node, loc, f"unsupported YAML node {type(node).__name__}")
        finally:
            self._active.discard(id(node))

    def _mapping(self, node: MappingNode, loc: Loc) -> dict[str, object]:
        result: dict[str, object] = {}
        first_line: dict[str, int] = {}
        explicit: list[tuple[str, Node, int]] = []
        merges: list[Node] = []
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE_TAG:
                merges.append(value_node)
                continue
            key = self._key(key_node, loc)
            line = _line(key_node)
            if key in first_line:
                raise MissionError(
                    self._source,
                    line,
                    format_loc((*loc, key)),
                    f"duplicate key (first given on line {first_line[key]})",
                )
            first_line[key] = line
            explicit.append((key, value_node, line))
        # Merged mappings first (earlier ones win), then explicit keys override them.
        for merge_node in merges:
            sources = merge_node.value if isinstance(merge_node, SequenceNode) else [merge_node]
            for source in reversed(sources):
                if not isinstance(source, MappingNode):
                    raise self._error(source, loc, "a '<<' merge needs a mapping or mappings")
                merged = self.convert(source, loc, self.lines.get(loc, _line(node)))
                assert isinstance(merged, dict)
                result.update(merged)
        for key, value_node, line in explicit:
            self._forget((*loc, key))
            result[key] = self.convert(value_node, (*loc, key), line)
        return result

    def _key(self, key_node: Node, loc: Loc) -> str:
        if isinstance(key_node, ScalarNode):
            try:
                key = self._loader.construct_object(key_node, deep=True)
            except yaml.MarkedYAMLError as exc:
                raise _yaml_error(self._source, exc) from None
            if isinstance(key, str):
                return key
            raise self._error(key_node, loc, f"field names must be strings, got {key!r}")
        raise self._error(key_node, loc, "field names must be plain strings")

    def _forget(self, prefix: Loc) -> None:
        """Drop recorded lines under ``prefix`` (a merged value being overridden)."""
        n = len(prefix)
        for loc in [loc for loc in self.lines if loc[:n] == prefix]:
            del self.lines[loc]

    def _check_tag(self, node: Node, expected: str, loc: Loc) -> None:
        if node.tag != expected:
            raise self._error(node, loc, f"unsupported YAML tag {node.tag!r}")

    def _error(self, node: Node, loc: Loc, detail: str) -> MissionError:
        return MissionError(self._source, _line(node), format_loc(loc) or None, detail)


def _line(node: Node) -> int:
    """1-based line where ``node`` starts."""
    return node.start_mark.line + 1


def _yaml_error(source: str, exc: yaml.MarkedYAMLError) -> MissionError:
    """A PyYAML syntax or construction error as a :class:`MissionError`."""
    problem = exc.problem or exc.context or "invalid YAML"
    mark = exc.problem_mark or exc.context_mark
    context = ""
    if exc.context and exc.problem and exc.context_mark is not None:
        context_line = exc.context_mark.line + 1
        if exc.context.startswith("while scanning a simple key"):
            # "could not find expected ':'": the culprit is the key, not the next line.
            mark = exc.context_mark
        elif not exc.context.startswith("while"):
            problem = f"{exc.context}, {problem}"  # e.g. "expected a single document ..."
        elif mark is None or context_line != mark.line + 1:
            context = f" ({exc.context} on line {context_line})"
    line = None if mark is None else mark.line + 1
    return MissionError(source, line, None, f"YAML syntax error: {problem}{context}")


def _unwrap(tp: Any) -> Any:
    """Strip ``Annotated`` and ``X | None`` from a type annotation."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            tp = typing.get_args(tp)[0]
        elif origin is typing.Union or origin is UnionType:
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp
            tp = args[0]
        else:
            return tp


def _model_at(loc: Loc) -> type[BaseModel] | None:
    """The schema model that validates the mapping at ``loc``, if there is one."""
    tp: Any = Mission
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(part, int):
            tp = typing.get_args(tp)[0] if typing.get_origin(tp) is list else None
        elif isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            tp = tp.model_fields[part].annotation
        else:
            return None
    tp = _unwrap(tp)
    return tp if isinstance(tp, type) and issubclass(tp, BaseModel) else None


def _short_repr(value: object) -> str | None:
    """``repr(value)`` when short enough to quote in a one-line message."""
    text = repr(value)
    return text if len(text) <= 60 else None


def _describe(error: Any) -> tuple[Loc, str]:
    """Location and one-line description of one pydantic error (``ValidationError.errors()``)."""
    loc: Loc = tuple(error["loc"])
    kind = error["type"]
    cause = (error.get("ctx") or {}).get("error")
    if isinstance(cause, FieldError):
        return (*loc, *cause.loc), str(cause)
    if kind == "missing":
        return loc, "Field required"
    if kind == "extra_forbidden":
        model = _model_at(loc[:-1])
        if model is None:
            return loc, "unknown field"
        names = list(model.model_fields)
        close = difflib.get_close_matches(str(loc[-1]), names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return loc, f"unknown field{hint}; expected one of: {', '.join(names)}"
    message = str(error["msg"]).removeprefix("Value error, ")
    message = re.sub(r"a valid dictionary or instance of \w+", "a mapping", message)
    got = _short_repr(error.get("input"))
    if got is not None and kind != "value_error":
        message += f", got {got}"
    return loc, message


def describe_validation_error(exc: ValidationError) -> tuple[Loc, str]:
    """Location and one-line description of the first error of a schema validation."""
    return _describe(exc.errors()[0])


def _line_of(loc: Loc, lines: dict[Loc, int]) -> int | None:
    """Line of ``loc``, or of its deepest recorded parent (a missing field's mapping)."""
    for n in range(len(loc), -1, -1):
        if loc[:n] in lines:
            return lines[loc[:n]]
    return None


def _check_params_file(mission: Mission, source: str, lines: dict[Loc, int]) -> None:
    """Fail now, not at launch, if ``vehicle.params_file`` (with overrides) cannot be used."""
    path = mission.resolved_params_file()
    if path is None:
        return
    loc: Loc = ("vehicle", "params_file")
    try:
        load_params(path, **mission.vehicle.overrides)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise MissionError(
            source, _line_of(loc, lines), format_loc(loc), f"cannot read {path}: {reason}"
        ) from None
    except (ValueError, TypeError, yaml.YAMLError) as exc:
        raise MissionError(
            source, _line_of(loc, lines), format_loc(loc), f"bad vehicle parameter file: {exc}"
        ) from None


def _parse(text: str, source: str, path: Path | None) -> Mission:
    """Parse, locate errors, validate; ``path`` becomes ``Mission.source_path``."""
    loader = _Loader(text)
    try:
        try:
            root = loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            raise _yaml_error(source, exc) from None
        except yaml.reader.ReaderError as exc:
            line = text.count("\n", 0, exc.position) + 1
            raise MissionError(source, line, None, f"unreadable character: {exc.reason}") from None
        if root is None:
            raise MissionError(source, 1, None, "empty mission: expected a mapping of fields")
        converter = _Converter(loader, source)
        data = converter.convert(root, (), _line(root))
    finally:
        loader.dispose()
    if data is None:
        raise MissionError(source, _line(root), None, "empty mission: expected a mapping of fields")
    if not isinstance(data, dict):
        raise MissionError(
            source,
            _line(root),
            None,
            f"a mission is a mapping of fields, not a {type(data).__name__}",
        )
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        loc, detail = _describe(exc.errors()[0])
        raise MissionError(
            source, _line_of(loc, converter.lines), format_loc(loc) or None, detail
        ) from None
    mission.source_path = path
    _check_params_file(mission, source, converter.lines)
    return mission


def parse_mission(text: str, source: str = "<string>") -> Mission:
    """Parse and validate mission YAML ``text``; ``source`` names it in error messages.

    The mission has no ``source_path``, so a relative ``vehicle.params_file`` is relative to
    the working directory. Raises :class:`MissionError` on any problem.
    """
    return _parse(text, source, None)


def load_mission(path: str | Path) -> Mission:
    """Read, parse and validate the mission file at ``path``.

    Errors name ``path`` as given. ``Mission.source_path`` is set to ``path``, so a relative
    ``vehicle.params_file`` resolves against the mission file's directory. Raises
    :class:`MissionError` on any problem, an unreadable file included.
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionError(
            source, None, None, f"cannot read mission: {exc.strerror or exc}"
        ) from None
    except UnicodeDecodeError as exc:
        raise MissionError(source, None, None, f"not UTF-8 text: {exc.reason}") from None
    return _parse(text, source, Path(path))
