"""Path following: Fossen's lookahead-based line-of-sight (LOS) guidance along a route.

Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed. (2021), sec. 12.4:
for the straight segment from p_k to p_k+1, with path-tangential angle pi_p and cross-track
error y_e (positive to starboard of the path), the desired course is

    chi_d = pi_p - atan(y_e / Delta)                                          (12.80 - 12.82)

which is the course toward the point on the path a lookahead ``Delta`` ahead of the vessel's
projection on it. On a polyline we aim at that point measured *along the route*, so near a
vertex the point already lies on the next segment and the vessel turns early instead of
overshooting; on a straight segment the two are the same law.

Waypoint switching (Fossen sec. 12.4.1): the segment index moves on when the vessel passes the
end of its segment (along-track distance >= segment length), or, at the route's final vertex,
when it is inside the circle of acceptance.

Frames: local x east, y north, metres; angles radians clockwise from north. Pure functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from autopilot.geo import wrap_pi

Point = tuple[float, float]


@dataclass(frozen=True, kw_only=True)
class SegmentFrame:
    """The vessel relative to segment p_k -> p_k+1: ``along_m`` from p_k along the path,
    ``cross_m`` to starboard of it, the path angle and the segment's length."""

    along_m: float
    cross_m: float
    path_rad: float
    length_m: float


def segment_frame(start_xy_m: Point, end_xy_m: Point, xy_m: Point) -> SegmentFrame:
    """Along- and cross-track coordinates of ``xy_m`` for the segment (Fossen eq. 12.77)."""
    dx, dy = end_xy_m[0] - start_xy_m[0], end_xy_m[1] - start_xy_m[1]
    length = math.hypot(dx, dy)
    path = math.atan2(dx, dy) if length > 0.0 else 0.0
    ex, ey = xy_m[0] - start_xy_m[0], xy_m[1] - start_xy_m[1]
    s, c = math.sin(path), math.cos(path)
    return SegmentFrame(along_m=ex * s + ey * c, cross_m=ex * c - ey * s, path_rad=path, length_m=length)


@dataclass(frozen=True, kw_only=True)
class LosCommand:
    """What the LOS law asks for: ``course_rad`` and where the vessel is on the route."""

    course_rad: float
    segment_index: int  # the vessel is on route[segment_index] -> route[segment_index + 1]
    cross_track_m: float
    distance_to_end_m: float  # straight-line distance to the route's final vertex
    finished: bool  # the final vertex has been reached (acceptance circle or passed)


def advance_segment(route_xy_m: Sequence[Point], segment_index: int, xy_m: Point, *,
                    acceptance_radius_m: float) -> tuple[int, bool]:
    """Waypoint switching: ``(segment_index, finished)``.

    Moves past every segment whose end the vessel has passed (along-track >= length); at the
    final segment, finished when inside ``acceptance_radius_m`` of the end or past it."""
    last = len(route_xy_m) - 2
    if last < 0:
        return 0, True
    i = max(0, min(segment_index, last))
    while True:
        frame = segment_frame(route_xy_m[i], route_xy_m[i + 1], xy_m)
        passed = frame.along_m >= frame.length_m
        if i == last:
            end = route_xy_m[-1]
            inside = math.hypot(xy_m[0] - end[0], xy_m[1] - end[1]) <= acceptance_radius_m
            return i, passed or inside
        if not passed:
            return i, False
        i += 1


def point_along_route(route_xy_m: Sequence[Point], segment_index: int, along_m: float) -> Point:
    """The point ``along_m`` metres from the start of ``route[segment_index]``, walking on
    across vertices; clamped to the route's final vertex (and to its first)."""
    i = segment_index
    remaining = max(0.0, along_m)
    while i < len(route_xy_m) - 1:
        (x0, y0), (x1, y1) = route_xy_m[i], route_xy_m[i + 1]
        length = math.hypot(x1 - x0, y1 - y0)
        if remaining <= length and length > 0.0:
            f = remaining / length
            return (x0 + f * (x1 - x0), y0 + f * (y1 - y0))
        remaining -= length
        i += 1
    return tuple(route_xy_m[-1])  # type: ignore[return-value]


def los_command(route_xy_m: Sequence[Point], segment_index: int, xy_m: Point, *,
                lookahead_m: float, acceptance_radius_m: float) -> LosCommand:
    """The LOS course for a vessel at ``xy_m`` following ``route_xy_m`` (at least 2 vertices)
    from ``segment_index`` on: switches segments first, then aims at the point ``lookahead_m``
    along the route beyond the vessel's projection (equal to Fossen's eq. 12.80 on a straight
    segment). Within ``lookahead_m`` of the end it aims at the end itself."""
    if len(route_xy_m) < 2:
        raise ValueError("a route needs at least two vertices")
    if not lookahead_m > 0.0:
        raise ValueError(f"lookahead must be positive, got {lookahead_m}")
    i, finished = advance_segment(route_xy_m, segment_index, xy_m, acceptance_radius_m=acceptance_radius_m)
    frame = segment_frame(route_xy_m[i], route_xy_m[i + 1], xy_m)
    end = route_xy_m[-1]
    distance_to_end = math.hypot(end[0] - xy_m[0], end[1] - xy_m[1])
    if frame.length_m == 0.0:
        course = math.atan2(end[0] - xy_m[0], end[1] - xy_m[1])
    else:
        along = max(0.0, frame.along_m)
        target = point_along_route(route_xy_m, i, along + lookahead_m)
        if target_on_segment(route_xy_m, i, along + lookahead_m):
            course = frame.path_rad - math.atan(frame.cross_m / lookahead_m)
        else:  # beyond this segment's end: toward the aim point on a later one (or the end)
            course = math.atan2(target[0] - xy_m[0], target[1] - xy_m[1])
    return LosCommand(course_rad=wrap_pi(course), segment_index=i, cross_track_m=frame.cross_m,
                      distance_to_end_m=distance_to_end, finished=finished)


def target_on_segment(route_xy_m: Sequence[Point], segment_index: int, along_m: float) -> bool:
    """True if the point ``along_m`` from the segment's start is still on that segment."""
    (x0, y0), (x1, y1) = route_xy_m[segment_index], route_xy_m[segment_index + 1]
    return along_m <= math.hypot(x1 - x0, y1 - y0)


def route_length_m(route_xy_m: Sequence[Point]) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(route_xy_m[:-1], route_xy_m[1:]))
