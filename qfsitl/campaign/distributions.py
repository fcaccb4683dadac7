"""The distributions of ``--vary PATH=DIST``, parsed from text without evaluating it.

Random (one draw per run): ``uniform(low, high)``, ``normal(mean, std)``,
``lognormal(mean, sigma)`` (of the log), ``randint(low, high)`` (both included),
``choice(v1, v2, ...)``. Grid axes (every value, combined with the other axes as a cartesian
product): ``linspace(start, stop, n)``, ``grid(v1, v2, ...)``. Arguments are literals
(numbers, ``true``/``false``, quoted strings); anything else is a :class:`VaryError` that
says which forms exist.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Value = float | int | bool | str

FORMS = ("uniform(low, high)", "normal(mean, std)", "lognormal(mean, sigma)",
         "randint(low, high)", "choice(v1, v2, ...)", "linspace(start, stop, n)",
         "grid(v1, v2, ...)")


class VaryError(ValueError):
    """A ``--vary`` that cannot be used: ``str(error)`` says which and why, on one line."""


@dataclass(frozen=True)
class Distribution:
    """One parsed distribution: ``kind`` and its literal ``args``; ``text`` as written."""

    kind: str
    args: tuple[Value, ...]
    text: str

    @property
    def is_grid(self) -> bool:
        """True for a grid axis (every value taken), False for a random draw per run."""
        return self.kind in ("linspace", "grid")

    @property
    def size(self) -> int:
        """Values of a grid axis (without making them)."""
        return int(self.args[2]) if self.kind == "linspace" else len(self.args)

    def grid_values(self) -> list[Value]:
        """The values of a grid axis, in order."""
        if self.kind == "linspace":
            start, stop, n = self.args
            return [float(v) for v in np.linspace(float(start), float(stop), int(n))]
        return list(self.args)

    def sample(self, rng: np.random.Generator) -> Value:
        """One draw of a random distribution from ``rng``."""
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(float(a[0]), float(a[1])))
        if self.kind == "normal":
            return float(rng.normal(float(a[0]), float(a[1])))
        if self.kind == "lognormal":
            return float(rng.lognormal(float(a[0]), float(a[1])))
        if self.kind == "randint":
            return int(rng.integers(int(a[0]), int(a[1]), endpoint=True))
        return a[int(rng.integers(len(a)))]


def _literal(node: ast.expr, text: str) -> Value:
    """A literal argument: number (with sign), true/false, or a quoted string."""
    if isinstance(node, ast.Name) and node.id.lower() in ("true", "false"):
        return node.id.lower() == "true"
    try:
        value = ast.literal_eval(node)
    except ValueError:
        raise VaryError(f"{text!r}: arguments must be numbers, true/false or quoted strings, "
                        f"got {ast.unparse(node)!r}") from None
    if not isinstance(value, int | float | bool | str):
        raise VaryError(f"{text!r}: argument {value!r} is not a number, bool or string")
    if isinstance(value, float) and not math.isfinite(value):
        raise VaryError(f"{text!r}: argument {value!r} is not finite")
    return value


def _numbers(args: Sequence[Value], text: str, n: int) -> list[int | float]:
    """``args`` if they are ``n`` numbers (bools and strings are not), else VaryError."""
    numbers = [v for v in args if isinstance(v, int | float) and not isinstance(v, bool)]
    if len(args) != n or len(numbers) != n:
        raise VaryError(f"{text!r}: takes {n} numbers, got {len(args)} argument(s) {list(args)}")
    return numbers


def _check_two(low_high: bool, positive_second: bool) -> Callable[[tuple[Value, ...], str], None]:
    def check(args: tuple[Value, ...], text: str) -> None:
        first, second = _numbers(args, text, 2)
        if low_high and not first <= second:
            raise VaryError(f"{text!r}: low {args[0]} must not exceed high {args[1]}")
        if positive_second and not second >= 0:
            raise VaryError(f"{text!r}: the spread {args[1]} must be >= 0")
    return check


def _check_randint(args: tuple[Value, ...], text: str) -> None:
    _check_two(True, False)(args, text)
    if not all(isinstance(v, int) for v in args):
        raise VaryError(f"{text!r}: takes 2 integers, got {list(args)}")


def _check_values(args: tuple[Value, ...], text: str) -> None:
    if not args:
        raise VaryError(f"{text!r}: needs at least one value")


def _check_linspace(args: tuple[Value, ...], text: str) -> None:
    _numbers(args, text, 3)
    if not isinstance(args[2], int) or args[2] < 1:
        raise VaryError(f"{text!r}: the number of points {args[2]} must be an integer >= 1")


_CHECKS: dict[str, Callable[[tuple[Value, ...], str], None]] = {
    "uniform": _check_two(True, False),
    "normal": _check_two(False, True),
    "lognormal": _check_two(False, True),
    "randint": _check_randint,
    "choice": _check_values,
    "linspace": _check_linspace,
    "grid": _check_values,
}


def parse_distribution(text: str) -> Distribution:
    """Parse ``uniform(0.8, 1.2)`` and the other :data:`FORMS`; VaryError when it is none."""
    text = text.strip()
    try:
        node = ast.parse(text, mode="eval").body
    except SyntaxError:
        node = None
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords):
        raise VaryError(f"{text!r} is not a distribution; expected one of: {', '.join(FORMS)}")
    kind = node.func.id
    if kind not in _CHECKS:
        raise VaryError(f"unknown distribution {kind!r}; expected one of: {', '.join(FORMS)}")
    args = tuple(_literal(arg, text) for arg in node.args)
    _CHECKS[kind](args, text)
    return Distribution(kind, args, text)


@dataclass(frozen=True)
class Vary:
    """One varied field: its dotted mission ``path`` and its ``distribution``."""

    path: str
    distribution: Distribution


def parse_vary(text: str) -> Vary:
    """Parse ``PATH=DIST`` (e.g. ``controller.estimates.mass_scale=uniform(0.8,1.2)``)."""
    path, sep, dist = text.partition("=")
    if not sep or not path.strip():
        raise VaryError(f"--vary {text!r}: expected PATH=DISTRIBUTION, e.g. "
                        "controller.estimates.mass_scale=uniform(0.8, 1.2)")
    try:
        return Vary(path.strip(), parse_distribution(dist))
    except VaryError as exc:
        raise VaryError(f"--vary {path.strip()}: {exc}") from None
