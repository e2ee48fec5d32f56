"""The vessel's flight record: what it is doing, kept in its state directory so that a
restarted process resumes it (a warm restart, issue 11).

A :class:`FlightRecord` is the mode (Rover ``custom_mode``), the armed state, the mission item
AUTO heads for and whether the mission is complete, home (local metres, x east, y north), and
for a follower the leader's route (local metres) and its slot (forward, starboard, metres, in
the leader's frame). :class:`FlightRecorder` (a service of the core) writes it through the
core's ``store`` (``flight.json``, atomically: :mod:`autopilot.vessel.persist`) whenever it
changes, never on a step where nothing changed.

At construction the recorder reads the stored record; if there is one, the vessel resumes it at
its first valid simulator state (so a route is planned from where the hull is, not from home):
home and the leader's route restored, armed, the mission item made current, then the mode set
through the same path as a ground station's DO_SET_MODE, with a STATUSTEXT
``Restarted: resuming AUTO at item 2`` (or ``Restarted: resuming FOLLOW``). Nothing is written
before the resume, so a crash while starting keeps the record. A record that cannot be read is
dropped with a warning (STATUSTEXT at start). The slot comes from the scenario: a stored slot
that differs is reported, and the scenario's kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.modes import Mode
from autopilot.vessel.output import CoreOutput
from autopilot.vessel.persist import StateFileError

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore, VesselStore

Point = tuple[float, float]


def _point(value: Any) -> Point:
    x, y = (float(v) for v in value)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"not a finite point: {value!r}")
    return (x, y)


@dataclass(frozen=True, kw_only=True)
class FlightRecord:
    """What the vessel was doing (see the module's docstring); positions in local metres."""

    mode: Mode
    armed: bool
    current_seq: int
    mission_complete: bool
    home_xy_m: Point
    leader_route_xy_m: tuple[Point, ...] = ()
    slot_fwd_stbd_m: Point | None = None

    def to_json(self) -> dict[str, Any]:
        return {"mode": int(self.mode), "armed": self.armed, "current_seq": self.current_seq,
                "mission_complete": self.mission_complete, "home_xy_m": list(self.home_xy_m),
                "leader_route_xy_m": [list(p) for p in self.leader_route_xy_m],
                "slot_fwd_stbd_m": None if self.slot_fwd_stbd_m is None else list(self.slot_fwd_stbd_m)}

    @classmethod
    def from_json(cls, data: Any) -> "FlightRecord":
        """The record of :meth:`to_json`; ValueError, TypeError, KeyError or OverflowError if
        it is not one."""
        if not isinstance(data, dict):
            raise TypeError("not an object")
        seq = data["current_seq"]
        if not isinstance(seq, int) or isinstance(seq, bool) or not 0 <= seq <= 10_000:
            raise ValueError(f"current_seq {seq!r}")
        if not isinstance(data["armed"], bool) or not isinstance(data["mission_complete"], bool):
            raise TypeError("armed and mission_complete must be true or false")
        route = data.get("leader_route_xy_m") or []
        slot = data.get("slot_fwd_stbd_m")
        return cls(mode=Mode(data["mode"]), armed=data["armed"], current_seq=seq,
                   mission_complete=data["mission_complete"], home_xy_m=_point(data["home_xy_m"]),
                   leader_route_xy_m=tuple(_point(p) for p in route[:10_000]),
                   slot_fwd_stbd_m=None if slot is None else _point(slot))


class FlightRecorder:
    """The core's service that keeps the flight record and resumes it after a restart."""

    def __init__(self, core: "VesselCore", *, store: "VesselStore", resume: bool = True) -> None:
        self.core = core
        self.store = store
        self.warnings: list[str] = []
        self._saved: FlightRecord | None = None
        self._saved_key: tuple | None = None  # a cheap fingerprint of _saved (see _key)
        self.resume: FlightRecord | None = None  # the stored record, until resumed
        if not resume:
            return  # a new flight: the first change overwrites the stored record
        try:
            data = store.load_flight()
            if data is not None:
                self.resume = self._saved = FlightRecord.from_json(data)
        except (StateFileError, KeyError, TypeError, ValueError, ArithmeticError) as exc:
            self.warnings.append(f"Stored flight unreadable: {exc}"[:200])

    def snapshot(self) -> FlightRecord:
        helm, follower = self.core.helm, self.core.pilot.follower
        return FlightRecord(
            mode=helm.mode, armed=helm.armed, current_seq=helm.current_seq, mission_complete=helm.mission_complete,
            home_xy_m=helm.home_xy_m,
            leader_route_xy_m=follower.leader_route_xy_m if follower is not None else (),
            slot_fwd_stbd_m=follower.slots_fwd_stbd_m[follower.sysid] if follower is not None else None)

    def _key(self) -> tuple:
        """What the record is made of, cheaply: the helm's scalars and the leader route's identity
        (a new route is a new tuple; the saved record keeps the old one alive, so its id is not
        reused). Called after every message, so no record is built when nothing changed."""
        helm, follower = self.core.helm, self.core.pilot.follower
        route = follower.leader_route_xy_m if follower is not None else ()
        return helm.mode, helm.armed, helm.current_seq, helm.mission_complete, helm.home_xy_m, id(route)

    def save_if_changed(self, out: CoreOutput) -> None:
        """Write the record if it differs from the one written last (not before the resume)."""
        if self.resume is not None:
            return
        key = self._key()
        if key == self._saved_key:
            return
        record = self.snapshot()
        if record == self._saved:
            self._saved_key = key
            return
        try:
            self.store.save_flight(record.to_json())
        except OSError as exc:  # the vessel flies on; the next change tries again
            out.log(f"flight record not saved: {exc}")
            return
        self._saved, self._saved_key = record, key

    def resume_if_due(self, out: CoreOutput, now: float) -> None:
        """After the first valid simulator state: resume the stored record (once)."""
        record, core = self.resume, self.core
        if record is None or core.nav is None:
            return
        self.resume = None
        helm, follower = core.helm, core.pilot.follower
        if follower is not None:
            if record.leader_route_xy_m:
                follower.set_leader_route(record.leader_route_xy_m)
            slot = follower.slots_fwd_stbd_m[follower.sysid]
            if record.slot_fwd_stbd_m is not None and record.slot_fwd_stbd_m != tuple(slot):
                core.announce(out, mavlink.MAV_SEVERITY_WARNING, "Restarted: stored slot differs, scenario's kept")
        if record.armed:
            helm.set_armed(True)
        helm.home_xy_m = record.home_xy_m  # after arming, which would set home here
        what = record.mode.name
        if record.mode == Mode.AUTO and not record.mission_complete and helm.waypoints_xy_m:
            seq = min(max(record.current_seq, 1), len(helm.waypoints_xy_m))
            helm.set_current(seq)
            what = f"AUTO at item {seq}"
        elif record.mode == Mode.AUTO:
            what = "HOLD (mission complete)" if record.mission_complete else "HOLD (no mission)"
            record = replace(record, mode=Mode.HOLD)
        if record.mission_complete and 1 <= record.current_seq <= len(helm.waypoints_xy_m):
            helm.current_seq, helm.mission_complete = record.current_seq, True
        if record.mode != helm.mode:
            core.commands.set_mode(out, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, record.mode, now)
        core.announce(out, mavlink.MAV_SEVERITY_NOTICE,
                      f"Restarted: resuming {what}" + ("" if record.armed else " (disarmed)"))
        core.send_heartbeats(out)
