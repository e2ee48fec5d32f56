"""A scenario file's TOML tables read with one-line errors (README "Scenario files"): typed
getters that check type and range, and a check that no unknown key is left.

:class:`ScenarioError` is the one error of a scenario (``FILE: KEY: problem``, the CLI's exit 2);
:mod:`autopilot.scenario` re-exports it and reads each table of the file with :class:`Table`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from autopilot import scenario_limits as lim


class ScenarioError(ValueError):
    """A scenario that cannot be used; ``str()`` is one line: ``FILE: KEY: problem``."""

    def __init__(self, path: Path | str, key: str, problem: str) -> None:
        self.path = Path(path)
        self.key = key
        self.problem = problem
        super().__init__(f"{path}: {key}: {problem}" if key else f"{path}: {problem}")


MISSING = object()


class Table:
    """A TOML table being read: typed getters, and a check that nothing unknown is left."""

    def __init__(self, path: Path, key: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(path, key, f"must be a table, got {type_name(data)}")
        self.path, self.key, self.data = path, key, data
        self.seen: set[str] = set()

    def _name(self, k: str) -> str:
        return f"{self.key}.{k}" if self.key else k

    def error(self, k: str, problem: str) -> ScenarioError:
        return ScenarioError(self.path, self._name(k), problem)

    def raw(self, k: str, default: Any = MISSING) -> Any:
        self.seen.add(k)
        if k not in self.data:
            if default is MISSING:
                raise self.error(k, "is required")
            return default
        return self.data[k]

    def number(
        self,
        k: str,
        default: Any = MISSING,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
    ) -> Any:
        value = self.raw(k, default)
        if value is default and default is not MISSING:
            return value
        return as_number(self.error, k, value, lo=lo, hi=hi, lo_open=lo_open)

    def integer(self, k: str, default: Any = MISSING, *, lo: int | None = None, hi: int | None = None) -> Any:
        value = self.raw(k, default)
        if value is default and default is not MISSING:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(k, f"must be an integer, got {type_name(value)}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.error(k, f"must be in [{lo}, {hi}], got {value}")
        return value

    def string(self, k: str, default: Any = MISSING, *, choices: tuple[str, ...] | None = None) -> Any:
        value = self.raw(k, default)
        if value is default and default is not MISSING:
            return value
        if not isinstance(value, str):
            raise self.error(k, f"must be a string, got {type_name(value)}")
        if choices is not None and value not in choices:
            raise self.error(k, f"must be one of {', '.join(repr(c) for c in choices)}, got {value!r}")
        return value

    def point(self, k: str, default: Any = MISSING, *, bound: float = lim.MAX_COORD_M) -> Any:
        value = self.raw(k, default)
        if value is default and default is not MISSING:
            return value
        return as_point(self.error, k, value, bound=bound)

    def table(self, k: str, *, required: bool = False) -> "Table":
        value = self.raw(k, MISSING if required else {})
        return Table(self.path, self._name(k), value)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            known = ", ".join(sorted(self.seen)) or "none"
            raise self.error(unknown[0], f"unknown key (known keys here: {known})")


def type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def as_number(error, k, value, *, lo=None, hi=None, lo_open=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(k, f"must be a number, got {type_name(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise error(k, f"must be finite, got {value}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise error(k, f"must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
    if hi is not None and value > hi:
        raise error(k, f"must be <= {hi:g}, got {value:g}")
    return value


def as_point(error, k, value, *, bound: float = lim.MAX_COORD_M) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise error(k, f"must be an array of two numbers [x_east_m, y_north_m], got {value!r}"[:200])
    return (as_number(error, k, value[0], lo=-bound, hi=bound), as_number(error, k, value[1], lo=-bound, hi=bound))
