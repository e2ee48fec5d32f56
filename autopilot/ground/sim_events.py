"""The simulator's events file (``sim-events.jsonl``) as the bridge reads it: its new complete
lines as they are written (:class:`JsonlTail`), and a collision line as a bridge event
(:func:`collision_event`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from autopilot.ground.mqtt_topics import event_payload

LOG = logging.getLogger("fleetpilot.bridge")

class JsonlTail:
    """Reads the complete new lines of a growing JSON-lines file (the simulator's
    sim-events.jsonl). A missing file is no lines yet; a file that shrank is read again from
    the start; a line that is not a JSON object is logged and skipped."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._partial = b""
        self.bad_lines = 0

    def read_new(self) -> list[dict[str, Any]]:
        try:
            size = self.path.stat().st_size
            if size < self._offset:
                self._offset, self._partial = 0, b""
            if size == self._offset:
                return []
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read(size - self._offset)
        except FileNotFoundError:
            return []
        self._offset += len(data)
        *lines, self._partial = (self._partial + data).split(b"\n")
        out = []
        for raw in lines:
            if not raw.strip():
                continue
            try:
                obj = json.loads(raw)
                if not isinstance(obj, dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                self.bad_lines += 1
                LOG.warning("%s: skipped a line that is not a JSON object (%s): %r", self.path, exc, raw[:80])
                continue
            out.append(obj)
        return out


def collision_event(line: Mapping[str, Any]) -> dict[str, Any] | None:
    """The ``collision`` event of a sim-events.jsonl line ``{"kind": "collision", "sysid",
    "with", "t_s"}``, or None for a line of another kind; raises ValueError on a malformed
    collision line."""
    if line.get("kind") != "collision":
        return None
    sysid, with_, t_s = line.get("sysid"), line.get("with"), line.get("t_s")
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not isinstance(with_, str) \
            or isinstance(t_s, bool) or not isinstance(t_s, (int, float)):
        raise ValueError(f"a collision line needs integer sysid, string with and number t_s: {dict(line)}")
    return event_payload(t_s=float(t_s), sysid=sysid, kind="collision", text=f"collision with {with_}",
                         **{"with": with_})
