"""The vessel's state directory: the last accepted mission and the parameters a ground station
set, written atomically so that a SIGKILL at any moment leaves either the old file or the new
one, never a torn one.

Atomic write (POSIX rename semantics): write a temporary file in the same directory, flush and
``fsync`` it, ``os.replace`` it over the target, then ``fsync`` the directory so the rename
itself is durable.

Files: ``mission.json`` (``{"version": 1, "items": [...]}``, the MAVLink mission items as
received, item 0 home) and ``params.json`` (``{"version": 1, "params": {NAME: value}}``, only
the values set with PARAM_SET; the defaults and the scenario's ``[params]`` come first) and
``flight.json`` (``{"version": 1, "flight": {...}}``, what the vessel is doing:
:class:`autopilot.vessel.flight_record.FlightRecord`).

Robust reading (issue 11): whatever JSON a state file holds (a wrong type, ``null``, ``[]``, a
5000-digit integer, ``1e999``, nesting too deep to parse), loading raises only
:class:`StateFileError` with one line, and the vessel starts without that file's content (a
warning on stderr and in a STATUSTEXT). Values must be plain finite numbers (integers within
:data:`MAX_ABS_NUMBER`). :meth:`StateDir.opened` removes the temporary files an interrupted
write left behind (``.mission.json.*.tmp``, ``.params.json.*.tmp``, ``.flight.json.*.tmp``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT_VERSION = 1
MISSION_FILE = "mission.json"
PARAMS_FILE = "params.json"
#: what the vessel is doing (autopilot.vessel.flight_record), for a warm restart
FLIGHT_FILE = "flight.json"
#: Largest magnitude of a number in a state file (degE7 and parameter values are far smaller).
MAX_ABS_NUMBER = 2.0**53


class StateFileError(ValueError):
    """A state file that exists but cannot be used (one line naming the file)."""


def atomic_write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` atomically (temp + fsync + os.replace + dir fsync)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def read_json(path: Path) -> Any | None:
    """The parsed file, or None when it does not exist; StateFileError when unreadable."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise StateFileError(f"{path}: cannot be read ({exc})") from None
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, an integer too long to convert, too deep
        raise StateFileError(f"{path}: is not valid JSON ({str(exc)[:100]})") from None
    if data is None:
        raise StateFileError(f"{path}: holds null")
    return data


def plain_number(value: Any) -> bool:
    """A JSON number a state file may hold: int or float (not bool), finite, at most
    :data:`MAX_ABS_NUMBER` in magnitude."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value)) and abs(value) <= MAX_ABS_NUMBER
    except OverflowError:
        return False


@dataclass(frozen=True, kw_only=True)
class StateDir:
    """One vessel's state directory."""

    path: Path

    @classmethod
    def opened(cls, path: Path) -> "StateDir":
        """The state directory at ``path``, with the temporary files of interrupted writes removed."""
        state = cls(path=path)
        for name in (MISSION_FILE, PARAMS_FILE, FLIGHT_FILE):
            for tmp in path.glob(f".{name}.*.tmp"):
                with contextlib.suppress(OSError):  # one we cannot remove is harmless: never read
                    tmp.unlink(missing_ok=True)
        return state

    @property
    def mission_path(self) -> Path:
        return self.path / MISSION_FILE

    @property
    def params_path(self) -> Path:
        return self.path / PARAMS_FILE

    def save_mission(self, items: list[dict[str, Any]]) -> None:
        atomic_write_json(self.mission_path, {"version": FORMAT_VERSION, "items": items})

    def load_mission(self) -> list[dict[str, Any]] | None:
        """The stored items, or None if there is no mission file."""
        data = read_json(self.mission_path)
        if data is None:
            return None
        if not isinstance(data, dict) or data.get("version") != FORMAT_VERSION or not isinstance(
                data.get("items"), list) or not all(
                isinstance(item, dict) and all(isinstance(k, str) and plain_number(v) for k, v in item.items())
                for item in data["items"]):
            raise StateFileError(f"{self.mission_path}: not a version-{FORMAT_VERSION} mission file")
        return data["items"]

    def save_params(self, overrides: Mapping[str, float]) -> None:
        atomic_write_json(self.params_path, {"version": FORMAT_VERSION, "params": dict(overrides)})

    def load_params(self) -> dict[str, float]:
        """The stored PARAM_SET values ({} if there is no file)."""
        data = read_json(self.params_path)
        if data is None:
            return {}
        params = data.get("params") if isinstance(data, dict) else None
        if not isinstance(params, dict) or data.get("version") != FORMAT_VERSION or not all(
                isinstance(k, str) and plain_number(v) for k, v in params.items()):
            raise StateFileError(f"{self.params_path}: not a version-{FORMAT_VERSION} parameter file")
        return {k: float(v) for k, v in params.items()}

    @property
    def flight_path(self) -> Path:
        return self.path / FLIGHT_FILE

    def save_flight(self, record: Mapping[str, Any]) -> None:
        atomic_write_json(self.flight_path, {"version": FORMAT_VERSION, "flight": dict(record)})

    def load_flight(self) -> dict[str, Any] | None:
        """The stored flight record, or None if there is no flight file."""
        data = read_json(self.flight_path)
        if data is None:
            return None
        if not isinstance(data, dict) or data.get("version") != FORMAT_VERSION or not isinstance(
                data.get("flight"), dict):
            raise StateFileError(f"{self.flight_path}: not a version-{FORMAT_VERSION} flight file")
        return data["flight"]


@dataclass(kw_only=True)
class MemoryStore:
    """A vessel's state directory in memory (the core's ``store`` in tests and in the in-process
    fleet): ``params`` starts as stored PARAM_SET values; with ``fail_saves`` every save raises
    OSError (a full disk), as :class:`StateDir` may."""

    params: dict[str, float] = field(default_factory=dict)
    mission: list[dict[str, Any]] | None = None
    flight: dict[str, Any] | None = None
    fail_saves: bool = False

    def _check_save(self) -> None:
        if self.fail_saves:
            raise OSError(28, "No space left on device")

    def load_params(self) -> dict[str, float]:
        return dict(self.params)

    def save_params(self, overrides: Mapping[str, float]) -> None:
        self._check_save()
        self.params = dict(overrides)

    def load_mission(self) -> list[dict[str, Any]] | None:
        return None if self.mission is None else list(self.mission)

    def save_mission(self, items: list[dict[str, Any]]) -> None:
        self._check_save()
        self.mission = list(items)

    def load_flight(self) -> dict[str, Any] | None:
        return None if self.flight is None else dict(self.flight)

    def save_flight(self, record: Mapping[str, Any]) -> None:
        self._check_save()
        self.flight = dict(record)
