"""What the fleet's live view shows (``fleetpilot gcs watch``/``status`` and ``fleetpilot run``'s
progress): the leader's progress along its route (:func:`route_progress_m`), a follower's
distance to its slot (:func:`slot_error_m`), and a moment of the fleet (:func:`snapshot`)
from the ground station's telemetry and the mission's geometry (:class:`ViewGeometry`). The
text of the view is the command line's (:mod:`autopilot.cli.gcs`).

Local frame x east, y north, metres, from the view's ``geo`` origin; courses radians clockwise
from north.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from autopilot.formation.slots import formation_slots_fwd_stbd_m, slot_offset_xy_m
from autopilot.geo import GeoOrigin
from autopilot.ground.report import avoiding_now

if TYPE_CHECKING:
    from autopilot.ground.station import GroundStation


def route_progress_m(
    route_xy_m: Sequence[tuple[float, float]], xy_m: tuple[float, float], *, target_index: int | None = None
) -> tuple[float, float]:
    """(distance along the route, route length), metres, of a vessel at ``xy_m`` on the
    polyline ``route_xy_m`` (local frame; home first). The vessel is projected on the leg that
    ends at ``target_index`` (the point it is heading for, e.g. from MISSION_CURRENT), else on
    the nearest leg; the projection is clamped to the leg."""
    pts = [tuple(map(float, p)) for p in route_xy_m]
    legs = [math.dist(a, b) for a, b in zip(pts, pts[1:])]
    total_m = float(sum(legs))
    if len(pts) < 2:
        return 0.0, 0.0

    def along(i: int) -> tuple[float, float]:  # (distance along the route, distance off it) on leg i
        (ax, ay), (bx, by) = pts[i], pts[i + 1]
        length = legs[i]
        u = 0.0 if length == 0.0 else max(0.0, min(1.0, ((xy_m[0] - ax) * (bx - ax) + (xy_m[1] - ay) * (by - ay))
                                                  / (length * length)))
        off = math.dist(xy_m, (ax + u * (bx - ax), ay + u * (by - ay)))
        return sum(legs[:i]) + u * length, off

    if target_index is not None and 1 <= target_index < len(pts):
        return along(target_index - 1)[0], total_m
    return min((along(i) for i in range(len(legs))), key=lambda a_off: a_off[1])[0], total_m


def slot_error_m(
    *, leader_xy_m: tuple[float, float], leader_course_rad: float, follower_xy_m: tuple[float, float],
    slot_fwd_stbd_m: tuple[float, float],
) -> float:
    """Distance, metres, from a follower to its slot: the slot is ``slot_fwd_stbd_m``
    (forward, starboard) in the leader's frame, rotated with the leader's course over ground
    (clockwise from north) by :func:`autopilot.formation.slots.slot_offset_xy_m`, as the simulator's
    ``slot_error_m`` of trajectory.csv is."""
    offset = slot_offset_xy_m(slot_fwd_stbd_m, leader_course_rad)
    return math.dist(follower_xy_m, (leader_xy_m[0] + offset[0], leader_xy_m[1] + offset[1]))


@dataclass(frozen=True, kw_only=True)
class ViewGeometry:
    """What the view needs beside telemetry: the leader, its route in a local frame (metres
    from ``geo``), the followers' slots and the formation's tolerance (when known)."""

    leader: int
    geo: object | None = None  # autopilot.geo.GeoOrigin
    route_xy_m: tuple[tuple[float, float], ...] = ()
    route_seqs: tuple[int, ...] = ()  # the mission seq of each route point
    slots_fwd_stbd_m: dict[int, tuple[float, float]] = field(default_factory=dict)
    tolerance_m: float | None = None

    @classmethod
    def of(cls, *, leader: int, mission, scenario=None) -> "ViewGeometry":
        """From the leader's mission (home first) and, if given, the scenario's formation."""
        geo = scenario.world.origin if scenario is not None else None
        points = [it for it in mission if it.has_position]
        if geo is None and points:
            geo = GeoOrigin(lat_deg=points[0].lat_deg, lon_deg=points[0].lon_deg)
        slots: dict[int, tuple[float, float]] = {}
        tolerance = None
        if scenario is not None:
            slots = formation_slots_fwd_stbd_m(scenario.formation, [v.sysid for v in scenario.followers])
            tolerance = scenario.formation.tolerance_m
        route = tuple(geo.to_local_m(it.lat_deg, it.lon_deg) for it in points) if geo is not None else ()
        return cls(leader=leader, geo=geo, route_xy_m=route, route_seqs=tuple(it.seq for it in points),
                   slots_fwd_stbd_m=slots, tolerance_m=tolerance)


@dataclass(frozen=True, kw_only=True)
class FollowerRow:
    sysid: int
    mode: str
    armed: bool
    slot_error_m: float | None
    avoiding: bool


@dataclass(frozen=True, kw_only=True)
class FleetSnapshot:
    """One moment of the fleet as the view shows it."""

    time_s: float | None
    leader: int
    leader_mode: str
    leader_armed: bool
    along_m: float | None
    route_m: float | None
    waypoint: str
    followers: tuple[FollowerRow, ...]


def snapshot(gcs: GroundStation, geometry: ViewGeometry) -> FleetSnapshot:
    """The fleet now, from the ground station's telemetry."""
    lead = gcs.vessels.get(geometry.leader)
    now = time.monotonic()
    max_age_s = gcs.params.vessel_lost_s

    def fresh(v) -> bool:  # a stale position shows as unknown, never as a number
        return v is not None and v.position_fresh(now, max_age_s=max_age_s)

    along = total = None
    lead_xy = None
    if fresh(lead) and geometry.geo is not None:
        lead_xy = geometry.geo.to_local_m(lead.lat_deg, lead.lon_deg)
        if len(geometry.route_xy_m) >= 2:
            target = (geometry.route_seqs.index(lead.mission_seq)
                      if lead.mission_seq in geometry.route_seqs else None)
            along, total = route_progress_m(geometry.route_xy_m, lead_xy, target_index=target)
    waypoint = "-"
    if lead is not None and lead.mission_seq is not None and geometry.route_seqs:
        waypoint = f"{lead.mission_seq}/{geometry.route_seqs[-1]}"
    times = [v.time_s for v in gcs.vessels.values() if v.time_s is not None]
    rows = []
    for sysid in sorted(gcs.vessels):
        if sysid == geometry.leader:
            continue
        v = gcs.vessels[sysid]
        error = v.reported_slot_error_m
        if (error is None and lead_xy is not None and lead.course_rad is not None and fresh(v)
                and sysid in geometry.slots_fwd_stbd_m):
            error = slot_error_m(leader_xy_m=lead_xy, leader_course_rad=lead.course_rad,
                                 follower_xy_m=geometry.geo.to_local_m(v.lat_deg, v.lon_deg),
                                 slot_fwd_stbd_m=geometry.slots_fwd_stbd_m[sysid])
        rows.append(FollowerRow(sysid=sysid, mode=v.mode, armed=v.armed, slot_error_m=error,
                                avoiding=avoiding_now(v.events)))
    return FleetSnapshot(
        time_s=max(times) if times else None, leader=geometry.leader,
        leader_mode=lead.mode if lead is not None else "unheard", leader_armed=bool(lead and lead.armed),
        along_m=along, route_m=total, waypoint=waypoint, followers=tuple(rows),
    )
