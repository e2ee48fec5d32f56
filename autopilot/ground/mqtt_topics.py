"""The MQTT bridge's topics (:class:`Topics`) and their JSON payloads, pure functions of what
the ground station knows (:mod:`autopilot.ground.bridge` says when each is published):

- ``.../vessel/<sysid>/state``: :func:`state_payload`; ``.../vessel/<sysid>/status`` and
  ``.../bridge/status``: :data:`ONLINE` / :data:`OFFLINE`;
- ``.../events``: :func:`event_payload` of a kind of :data:`EVENT_KINDS` (a vessel's STATUSTEXT
  through :func:`statustext_event`);
- ``.../cmd/ack``: :func:`ack_payload`.

Times ``t_s`` are the vessel's simulation time; positions WGS84 degrees and the scenario's
local frame (x east, y north, metres); courses degrees clockwise from north.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from autopilot.formation.events import EventKind
from autopilot.geo import GeoOrigin
from autopilot.ground.report import parse_event_text
from autopilot.ground.vessel_telemetry import VesselTelemetry
from autopilot.mavlink.modes import mode_name

TOPIC_ROOT = "fleetpilot"
ONLINE = "online"
OFFLINE = "offline"

EVENT_KINDS = ("mission_accepted", "waypoint_reached", "avoidance_entered", "avoidance_left",
               "virtual_obstacle", "formation_shape", "failsafe", "collision", "statustext", "bridge_dropped")
#: The formation events published under their own kind (its value); the rest are "statustext".
_FORMATION_KINDS = frozenset({EventKind.AVOIDANCE_ENTERED, EventKind.AVOIDANCE_LEFT, EventKind.VIRTUAL_OBSTACLE,
                              EventKind.FORMATION_SHAPE})

@dataclass(frozen=True, kw_only=True)
class Topics:
    """The fleet's MQTT topics."""

    fleet: str

    @property
    def prefix(self) -> str:
        return f"{TOPIC_ROOT}/{self.fleet}"

    def state(self, sysid: int) -> str:
        return f"{self.prefix}/vessel/{sysid}/state"

    def status(self, sysid: int) -> str:
        return f"{self.prefix}/vessel/{sysid}/status"

    @property
    def bridge_status(self) -> str:
        return f"{self.prefix}/bridge/status"

    @property
    def bridge_dropped(self) -> str:
        return f"{self.prefix}/bridge/dropped"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    @property
    def cmd(self) -> str:
        return f"{self.prefix}/cmd"

    @property
    def cmd_ack(self) -> str:
        return f"{self.prefix}/cmd/ack"


def to_json(obj: Mapping[str, Any]) -> bytes:
    """Compact JSON; a non-finite float is ``null`` (JSON has no NaN)."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, Mapping):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    return json.dumps(clean(obj), separators=(",", ":"), allow_nan=False).encode()


def state_payload(*, telemetry: VesselTelemetry, origin: GeoOrigin | None,
                  slot_error_m: float | None) -> dict[str, Any]:
    """The ``state`` JSON of one vessel. ``t_s`` simulation time (s); ``lat_deg``/``lon_deg``
    WGS84; ``x_m``/``y_m`` local frame (x east, y north, m, from the scenario's ``world.origin``;
    null without a scenario); ``course_deg`` over ground (the heading when nearly stopped: the
    ground station's ``course_rad``), clockwise from north in [0, 360);
    ``speed_mps`` over ground; ``mode`` Rover's name of ``custom_mode``; ``armed``;
    ``slot_error_m`` distance to the formation slot (null when unknown)."""
    v = telemetry
    x_m = y_m = None
    if origin is not None and v.lat_deg is not None and v.lon_deg is not None:
        x_m, y_m = (round(c, 2) for c in origin.to_local_m(v.lat_deg, v.lon_deg))
    return {
        "t_s": None if v.time_s is None else round(v.time_s, 3),
        "lat_deg": None if v.lat_deg is None else round(v.lat_deg, 7),
        "lon_deg": None if v.lon_deg is None else round(v.lon_deg, 7),
        "x_m": x_m,
        "y_m": y_m,
        "course_deg": None if v.course_rad is None else round(math.degrees(v.course_rad) % 360.0, 2),
        "speed_mps": None if v.speed_mps is None else round(v.speed_mps, 3),
        "mode": mode_name(v.custom_mode),
        "armed": v.armed,
        "slot_error_m": None if slot_error_m is None or not math.isfinite(slot_error_m) else round(slot_error_m, 2),
    }


def event_payload(*, t_s: float | None, sysid: int | None, kind: str, text: str, **extra: Any) -> dict[str, Any]:
    """An ``events`` JSON: ``t_s`` simulation time (s; null when unknown, e.g. the bridge's own
    events), ``sysid`` the vessel (null for the bridge), ``kind`` one of :data:`EVENT_KINDS`."""
    assert kind in EVENT_KINDS, kind
    return {"t_s": None if t_s is None else round(t_s, 3), "sysid": sysid, "kind": kind, "text": text, **extra}


def statustext_event(text: str) -> tuple[str, dict[str, Any]]:
    """The event kind of a vessel's STATUSTEXT, and extra fields: formation events through
    :func:`autopilot.ground.report.parse_event_text` (``AVOID enter``/``AVOID leave``/``VOBST x= y=``
    and the older human texts; a virtual obstacle adds ``xy_m``), ``Mission accepted...`` (the
    vessel's mission server), any text containing "failsafe" (any case), else ``statustext``."""
    formation = parse_event_text(text)
    if formation is not None and formation.kind in _FORMATION_KINDS:
        extra: dict[str, Any] = {}
        if formation.xy_m is not None:
            extra["xy_m"] = list(formation.xy_m)
        if formation.shape is not None:  # the leader's FORM events: "V", "scaled" or "column", its scale
            extra.update(shape=formation.shape, scale=formation.scale)
        return formation.kind.value, extra
    lowered = text.strip().lower()
    if lowered.startswith("mission accepted"):
        return "mission_accepted", {}
    if "failsafe" in lowered:
        return "failsafe", {}
    return "statustext", {}


def ack_payload(*, command_id: Any, ok: bool, result: str | None, error: str | None) -> dict[str, Any]:
    """The ``cmd/ack`` JSON: ``result`` the final MAV_RESULT name (null without an answer)."""
    return {"id": command_id, "ok": ok, "result": result, "error": error}
