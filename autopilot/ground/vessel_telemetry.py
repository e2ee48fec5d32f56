"""What the ground station knows of each vessel (:class:`VesselTelemetry`), kept from its latest
messages, and the STATUSTEXTs it sent (:class:`StatusEvent`, long ones joined from their
MAVLink 2 chunks by :class:`StatusTextJoiner`).

Positions WGS84 degrees; courses radians clockwise from north; speeds m/s over ground; a
vessel's ``time_s`` is its ``time_boot_ms`` (simulation time); ``*_monotonic_s`` are this
process's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address
from autopilot.mavlink.modes import mode_name
from autopilot.mavlink.position import decode_global_position_int

#: a vessel's autopilot component (its HEARTBEAT and telemetry come from it; commands go to it)
VESSEL_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
#: the longest STATUSTEXT chunk, characters
STATUSTEXT_CHARS = 50
#: below this speed over ground the course is the heading (GLOBAL_POSITION_INT hdg), m/s
COURSE_MIN_SPEED_MPS = 0.05
#: NAMED_VALUE_FLOAT name under which a follower may report its own slot error, metres
SLOT_ERROR_VALUE_NAME = "SLOT_ERR"
SEVERITY_NAMES = {v: k.removeprefix("MAV_SEVERITY_") for k, v in vars(mavlink).items()
                  if k.startswith("MAV_SEVERITY_") and isinstance(v, int)}


@dataclass(frozen=True, kw_only=True)
class StatusEvent:
    """A STATUSTEXT a vessel sent: ``time_s`` is the vessel's simulation time when it arrived
    (its latest ``time_boot_ms``; None before any telemetry), ``wall_s`` the Unix time."""

    sysid: int
    time_s: float | None
    wall_s: float
    severity: int
    text: str

    @property
    def severity_name(self) -> str:
        return SEVERITY_NAMES.get(self.severity, str(self.severity))


@dataclass(kw_only=True)
class VesselTelemetry:
    """What the ground station knows of one vessel, from its latest messages.

    Positions WGS84 degrees; ``course_rad`` clockwise from north (GLOBAL_POSITION_INT ``hdg``,
    else the velocity's direction), ``speed_mps`` over ground; ``time_s`` the vessel's clock
    (``time_boot_ms``: simulation time). ``heartbeat_monotonic_s`` is this process's clock."""

    sysid: int
    address: Address | None = None
    heartbeat_monotonic_s: float = -math.inf
    vehicle_type: int | None = None
    custom_mode: int | None = None
    armed: bool = False
    system_status: int | None = None
    time_s: float | None = None
    position_monotonic_s: float = -math.inf  # when the last GLOBAL_POSITION_INT came, this process's clock
    lat_deg: float | None = None
    lon_deg: float | None = None
    course_rad: float | None = None
    speed_mps: float | None = None
    mission_seq: int | None = None
    mission_total: int | None = None
    mission_state: int | None = None
    reached_seqs: set[int] = field(default_factory=set)
    events: list[StatusEvent] = field(default_factory=list)
    #: a follower's own slot error, metres, if it sends NAMED_VALUE_FLOAT "SLOT_ERR"
    reported_slot_error_m: float | None = None

    @property
    def mode(self) -> str:
        return mode_name(self.custom_mode)

    def age_s(self, now_monotonic_s: float) -> float:
        """Seconds since the last heartbeat."""
        return now_monotonic_s - self.heartbeat_monotonic_s

    def position_fresh(self, now_monotonic_s: float, *, max_age_s: float) -> bool:
        """True if a position has come within ``max_age_s`` (wall seconds)."""
        return self.lat_deg is not None and now_monotonic_s - self.position_monotonic_s <= max_age_s

    def update(self, msg: mavlink.MAVLink_message, addr: Address, *, now_monotonic_s: float) -> None:
        """Keep what a message of the vessel says (HEARTBEAT, GLOBAL_POSITION_INT,
        MISSION_CURRENT, MISSION_ITEM_REACHED, NAMED_VALUE_FLOAT ``SLOT_ERR``; STATUSTEXTs are
        the ground station's to join and record); ``now_monotonic_s`` is this process's clock."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self.heartbeat_monotonic_s = now_monotonic_s
            self.address = addr
            self.vehicle_type, self.custom_mode, self.system_status = msg.type, msg.custom_mode, msg.system_status
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif mtype == "GLOBAL_POSITION_INT":
            report = decode_global_position_int(msg)
            self.time_s = report.time_s
            self.lat_deg, self.lon_deg = report.lat_deg, report.lon_deg
            self.position_monotonic_s = now_monotonic_s
            self.speed_mps = report.speed_mps
            if self.speed_mps > COURSE_MIN_SPEED_MPS:  # course over ground, as the slots are defined
                ve_mps, vn_mps = report.vel_en_mps
                self.course_rad = math.atan2(ve_mps, vn_mps) % (2.0 * math.pi)
            elif report.heading_rad is not None:  # nearly stopped: the heading
                self.course_rad = report.heading_rad
        elif mtype == "MISSION_CURRENT":
            self.mission_seq, self.mission_total = msg.seq, msg.total
            self.mission_state = getattr(msg, "mission_state", None)
        elif mtype == "MISSION_ITEM_REACHED":
            self.reached_seqs.add(msg.seq)
        elif mtype == "NAMED_VALUE_FLOAT" and msg.name.rstrip("\x00") == SLOT_ERROR_VALUE_NAME:
            self.reported_slot_error_m = float(msg.value) if math.isfinite(msg.value) else None


class StatusTextJoiner:
    """Joins the chunks of long STATUSTEXTs (MAVLink 2 chunking: chunks share a non-zero
    ``id``; the last one is shorter than 50 characters), per vessel."""

    def __init__(self) -> None:
        self._chunks: dict[tuple[int, int], dict[int, str]] = {}

    def text(self, sysid: int, msg: mavlink.MAVLink_statustext_message) -> str | None:
        """The whole text of a STATUSTEXT, or None while chunks of it are missing."""
        text = msg.text.rstrip("\x00")
        chunk_id = getattr(msg, "id", 0)
        if not chunk_id:
            return text
        parts = self._chunks.setdefault((sysid, chunk_id), {})
        parts[getattr(msg, "chunk_seq", 0)] = text
        if len(text) >= STATUSTEXT_CHARS:
            return None
        del self._chunks[(sysid, chunk_id)]
        return "".join(parts[k] for k in sorted(parts))
