"""The formation's events, typed from the law that raises them to the STATUSTEXT that tells the
ground: an enum of kinds, one frozen dataclass per event with SI fields and its MAVLink
severity, and one formatter (:func:`statustext`) to the agreed texts, which the ground side
parses back (:func:`autopilot.ground.report.parse_event_text`, the one parser).

| kind | raised by | event | severity | STATUSTEXT |
|---|---|---|---|---|
| AVOIDANCE_ENTERED | the APF state machine | :class:`AvoidanceEntered` | NOTICE | ``AVOID enter t=<s> obstacle <m> m`` |
| AVOIDANCE_LEFT | the APF state machine | :class:`AvoidanceLeft` | INFO | ``AVOID leave t=<s> after <s> s`` |
| VIRTUAL_OBSTACLE | the APF state machine | :class:`VirtualObstacleAdded` | INFO | ``VOBST x=<m> y=<m> t=<s> <side>`` |
| OBSTACLE_MARKED | the leader's chart | :class:`MarkedObstacle` | NOTICE | ``OBST x=<m> y=<m> r=<m> t=<s>`` |
| REPLAN | the leader's chart | :class:`MarkedObstacle` (``threat``) | NOTICE | ``REPLAN x=<m> y=<m> r=<m> t=<s>`` |
| FORMATION_LAW | a follower's fallbacks | :class:`FormationChoice` | INFO consensus, NOTICE a fallback, WARNING none | ``FOLLOW: <reason>`` |
| LEADER_LOST | the lost-leader failsafe | :class:`LeaderLost` | CRITICAL | ``Leader lost: <continuing on its route, holding, RTL> t=<s>`` |
| LEADER_REGAINED | the lost-leader failsafe | :class:`LeaderRegained` | INFO | ``Leader regained t=<s>`` |
| FORMATION_SHAPE | the leader's shape schedule | :class:`FormationShapeChanged` | NOTICE | ``FORM scale=<0.00> t=<s>``, ``FORM column t=<s>``, ``FORM V t=<s>`` |

Every text fits a STATUSTEXT (at most 50 characters) for positions within +-100 km and times
below 10^5 s. Positions are the local frame (x east, y north, metres), times the vessel's
simulation seconds. The kinds' values are the names the MQTT bridge publishes them under.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink

Point = tuple[float, float]


class EventKind(enum.StrEnum):
    """What happened in the formation."""

    AVOIDANCE_ENTERED = "avoidance_entered"
    AVOIDANCE_LEFT = "avoidance_left"
    VIRTUAL_OBSTACLE = "virtual_obstacle"
    #: the leader put an obstacle its sensor found on its chart ...
    OBSTACLE_MARKED = "obstacle_marked"
    #: ... and it threatens the route, so the leader re-plans round it
    REPLAN = "replan"
    #: a follower keeps its slot with another law (consensus, or one of its fallbacks)
    FORMATION_LAW = "formation_law"
    #: the leader's state grew older than FS_LDR_TIMEOUT: the follower took FS_LDR_ACTION ...
    LEADER_LOST = "leader_lost"
    #: ... and it is heard again
    LEADER_REGAINED = "leader_regained"
    #: the leader commands another shape of the formation (scaled V, column, whole V again)
    FORMATION_SHAPE = "formation_shape"


class LostLeaderAction(enum.IntEnum):
    """FS_LDR_ACTION: what a follower does when the leader is lost
    (:mod:`autopilot.formation.lost_leader`), with the words of its STATUSTEXT."""

    #: carry on along the leader's last known route at its last speed, in FOLLOW
    CONTINUE = 0
    #: keep station (HOLD)
    HOLD = 1
    #: return to launch (RTL)
    RTL = 2

    @property
    def words(self) -> str:
        return {0: "continuing on its route", 1: "holding", 2: "RTL"}[self.value]


class FormationSource(enum.Enum):
    """Which law a follower keeps its slot with (:func:`autopilot.formation.consensus.choose_formation_source`)."""

    #: at least one vessel it listens to is fresh: the consensus law over the fresh ones
    CONSENSUS = "consensus"
    #: none of its neighbours is fresh, but the leader itself is heard: track the slot from it
    LEADER_ONLY = "leader only"
    #: nobody fresh; the leader's last known state propagated along its route
    ROUTE_DEAD_RECKONING = "route dead reckoning"
    #: nothing to steer by (no neighbour, no leader state, no route): hold
    NONE = "none"


@dataclass(frozen=True, kw_only=True)
class AvoidanceEntered:
    """A follower begins an avoidance episode at ``t_s``; ``clearance_m`` the nearest obstacle's
    clearance from its edge, m."""

    kind: ClassVar[EventKind] = EventKind.AVOIDANCE_ENTERED
    severity: ClassVar[int] = mavlink.MAV_SEVERITY_NOTICE
    t_s: float
    clearance_m: float

    @property
    def text(self) -> str:
        return statustext(self)


@dataclass(frozen=True, kw_only=True)
class AvoidanceLeft:
    """The episode ends at ``t_s`` after ``duration_s``, having placed ``virtual_obstacles``."""

    kind: ClassVar[EventKind] = EventKind.AVOIDANCE_LEFT
    severity: ClassVar[int] = mavlink.MAV_SEVERITY_INFO
    t_s: float
    duration_s: float
    virtual_obstacles: int

    @property
    def text(self) -> str:
        return statustext(self)


@dataclass(frozen=True, kw_only=True)
class VirtualObstacleAdded:
    """A virtual obstacle at ``xy_m`` (local m), to ``side`` ("port" or "starboard") of the
    ship, because of ``reason`` ("balance": |F| ~ 0, or "no progress")."""

    kind: ClassVar[EventKind] = EventKind.VIRTUAL_OBSTACLE
    severity: ClassVar[int] = mavlink.MAV_SEVERITY_INFO
    t_s: float
    xy_m: Point
    side: str
    reason: str

    @property
    def text(self) -> str:
        return statustext(self)


@dataclass(frozen=True, kw_only=True)
class MarkedObstacle:
    """An obstacle put on the leader's chart: a disc of land (centre in local metres, radius m),
    found at ``t_s``; ``threat`` if it made the leader re-plan."""

    severity: ClassVar[int] = mavlink.MAV_SEVERITY_NOTICE
    centre_xy_m: Point
    radius_m: float
    t_s: float
    threat: bool

    @property
    def kind(self) -> EventKind:
        return EventKind.REPLAN if self.threat else EventKind.OBSTACLE_MARKED

    @property
    def text(self) -> str:
        return statustext(self)


@dataclass(frozen=True, kw_only=True)
class FormationChoice:
    """The law a follower uses now, and why: ``neighbours`` the fresh vessels it runs the
    consensus over (empty unless CONSENSUS, sorted), ``stale`` those it listens to that are
    stale, ``leader_heard`` False while the leader has never been heard. Announced once per
    change of :attr:`reason`."""

    kind: ClassVar[EventKind] = EventKind.FORMATION_LAW
    source: FormationSource
    neighbours: tuple[int, ...]
    stale: tuple[int, ...] = ()
    leader_heard: bool = True

    @property
    def severity(self) -> int:
        if self.source == FormationSource.CONSENSUS:
            return mavlink.MAV_SEVERITY_INFO
        return mavlink.MAV_SEVERITY_WARNING if self.source == FormationSource.NONE else mavlink.MAV_SEVERITY_NOTICE

    @property
    def reason(self) -> str:
        """One line for the STATUSTEXT and the log (the text after ``FOLLOW: ``)."""
        match self.source:
            case FormationSource.CONSENSUS:
                return f"consensus on {_ids(self.neighbours)}" + (f", {_ids(self.stale)} stale" if self.stale else "")
            case FormationSource.LEADER_ONLY:
                return f"neighbours {_ids(self.stale)} stale: slot from leader"
            case FormationSource.ROUTE_DEAD_RECKONING:
                return "all stale: slot from leader's route"
        return "all stale, no leader route: holding" if self.leader_heard else "leader never heard: holding"

    @property
    def text(self) -> str:
        return statustext(self)


@dataclass(frozen=True, kw_only=True)
class LeaderLost:
    """At ``t_s`` (vessel s) the leader's state was ``age_s`` old, beyond FS_LDR_TIMEOUT: the
    follower takes ``action``."""

    kind: ClassVar[EventKind] = EventKind.LEADER_LOST
    severity: ClassVar[int] = mavlink.MAV_SEVERITY_CRITICAL
    t_s: float
    age_s: float
    action: LostLeaderAction

    @property
    def text(self) -> str:
        return statustext(self)


@dataclass(frozen=True, kw_only=True)
class LeaderRegained:
    """At ``t_s`` the leader is heard again; ``action`` the one taken when it was lost."""

    kind: ClassVar[EventKind] = EventKind.LEADER_REGAINED
    severity: ClassVar[int] = mavlink.MAV_SEVERITY_INFO
    t_s: float
    action: LostLeaderAction

    @property
    def text(self) -> str:
        return statustext(self)


@dataclass(frozen=True, kw_only=True)
class FormationShapeChanged:
    """At ``t_s`` the leader commands the formation's shape ``scale`` (0, 1] and ``column``
    [0, 1] (:class:`autopilot.formation.slots.FormationShape`; raised by
    :func:`autopilot.formation.shape_schedule.shape_events`): a new 0.1 step of scale, the
    column reached or left, or the whole V back. :attr:`shape` is "column", "V" or "scaled"."""

    kind: ClassVar[EventKind] = EventKind.FORMATION_SHAPE
    severity: ClassVar[int] = mavlink.MAV_SEVERITY_NOTICE
    t_s: float
    scale: float
    column: float

    @property
    def shape(self) -> str:
        if self.column >= 1.0:
            return "column"
        return "V" if self.column <= 0.0 and self.scale >= 1.0 else "scaled"

    @property
    def text(self) -> str:
        return statustext(self)


FormationEvent = (AvoidanceEntered | AvoidanceLeft | VirtualObstacleAdded | MarkedObstacle | FormationChoice
                  | LeaderLost | LeaderRegained | FormationShapeChanged)
#: The events of the APF state machine (:func:`autopilot.formation.apf.step_avoidance`).
AvoidanceEvent = AvoidanceEntered | AvoidanceLeft | VirtualObstacleAdded


def statustext(event: FormationEvent) -> str:
    """The agreed STATUSTEXT of a formation event (the table of the module's docstring), the
    one place the texts are written; byte for byte what the ground side parses."""
    match event:
        case AvoidanceEntered(t_s=t_s, clearance_m=clearance_m):
            return f"AVOID enter t={t_s:.1f} obstacle {clearance_m:.0f} m"
        case AvoidanceLeft(t_s=t_s, duration_s=duration_s):
            return f"AVOID leave t={t_s:.1f} after {duration_s:.0f} s"
        case VirtualObstacleAdded(t_s=t_s, xy_m=(x_m, y_m), side=side):
            return f"VOBST x={x_m:.1f} y={y_m:.1f} t={t_s:.1f} {side}"
        case MarkedObstacle(centre_xy_m=(x_m, y_m), radius_m=radius_m, t_s=t_s, threat=threat):
            word = "REPLAN" if threat else "OBST"
            return f"{word} x={x_m:.1f} y={y_m:.1f} r={radius_m:.0f} t={t_s:.1f}"
        case FormationChoice():
            return f"FOLLOW: {event.reason}"
        case LeaderLost(t_s=t_s, action=action):
            return f"Leader lost: {action.words} t={t_s:.1f}"
        case LeaderRegained(t_s=t_s):
            return f"Leader regained t={t_s:.1f}"
        case FormationShapeChanged(t_s=t_s, scale=scale):
            match event.shape:
                case "column":
                    return f"FORM column t={t_s:.1f}"
                case "V":
                    return f"FORM V t={t_s:.1f}"
            return f"FORM scale={scale:.2f} t={t_s:.1f}"
    raise TypeError(f"not a formation event: {event!r}")


_SHAPE_TEXT = re.compile(r"^FORM (?:scale=(\d+(?:\.\d*)?)|(column)|(V))(?:\s|$)")


def parse_shape_text(text: str) -> tuple[str, float | None] | None:
    """The (shape, scale) of a :class:`FormationShapeChanged`'s text (its inverse; the ground's
    :func:`autopilot.ground.report.parse_event_text` reads it through this): ("scaled", s),
    ("column", None) or ("V", 1.0); None for any other text."""
    m = _SHAPE_TEXT.match(text.strip())
    if m is None:
        return None
    if m.group(2):
        return "column", None
    return ("V", 1.0) if m.group(3) else ("scaled", float(m.group(1)))


def _ids(sysids: Iterable[int]) -> str:
    return ",".join(str(s) for s in sysids)
