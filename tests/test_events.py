"""The formation's events: typed from the law, with their kinds and MAVLink severities, one
formatter to the agreed STATUSTEXTs (byte for byte), parsed back on the ground side."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.formation.events import (
    AvoidanceEntered, AvoidanceLeft, EventKind, FormationChoice, FormationSource, MarkedObstacle,
    VirtualObstacleAdded, statustext,
)
from autopilot.ground.mqtt_topics import EVENT_KINDS, statustext_event
from autopilot.ground.report import parse_event_text

CASES = [
    (AvoidanceEntered(t_s=162.25, clearance_m=199.6), EventKind.AVOIDANCE_ENTERED, mavlink.MAV_SEVERITY_NOTICE,
     "AVOID enter t=162.2 obstacle 200 m"),
    (AvoidanceLeft(t_s=204.0, duration_s=41.4, virtual_obstacles=1), EventKind.AVOIDANCE_LEFT,
     mavlink.MAV_SEVERITY_INFO, "AVOID leave t=204.0 after 41 s"),
    (VirtualObstacleAdded(t_s=180.0, xy_m=(410.55, -3.0), side="port", reason="balance"),
     EventKind.VIRTUAL_OBSTACLE, mavlink.MAV_SEVERITY_INFO, "VOBST x=410.6 y=-3.0 t=180.0 port"),
    (MarkedObstacle(centre_xy_m=(1200.0, 35.5), radius_m=150.2, t_s=100.0, threat=True), EventKind.REPLAN,
     mavlink.MAV_SEVERITY_NOTICE, "REPLAN x=1200.0 y=35.5 r=150 t=100.0"),
    (MarkedObstacle(centre_xy_m=(1200.0, 35.5), radius_m=150.2, t_s=100.0, threat=False),
     EventKind.OBSTACLE_MARKED, mavlink.MAV_SEVERITY_NOTICE, "OBST x=1200.0 y=35.5 r=150 t=100.0"),
    (FormationChoice(source=FormationSource.CONSENSUS, neighbours=(4,), stale=(3,)), EventKind.FORMATION_LAW,
     mavlink.MAV_SEVERITY_INFO, "FOLLOW: consensus on 4, 3 stale"),
    (FormationChoice(source=FormationSource.LEADER_ONLY, neighbours=(), stale=(2, 3)), EventKind.FORMATION_LAW,
     mavlink.MAV_SEVERITY_NOTICE, "FOLLOW: neighbours 2,3 stale: slot from leader"),
    (FormationChoice(source=FormationSource.ROUTE_DEAD_RECKONING, neighbours=(), stale=(2,)),
     EventKind.FORMATION_LAW, mavlink.MAV_SEVERITY_NOTICE, "FOLLOW: all stale: slot from leader's route"),
    (FormationChoice(source=FormationSource.NONE, neighbours=(), stale=(2,)), EventKind.FORMATION_LAW,
     mavlink.MAV_SEVERITY_WARNING, "FOLLOW: all stale, no leader route: holding"),
    (FormationChoice(source=FormationSource.NONE, neighbours=(), leader_heard=False), EventKind.FORMATION_LAW,
     mavlink.MAV_SEVERITY_WARNING, "FOLLOW: leader never heard: holding"),
]


@pytest.mark.parametrize(("event", "kind", "severity", "text"), CASES)
def test_each_event_has_its_kind_severity_and_agreed_text(event, kind, severity, text):
    assert (event.kind, event.severity, event.text, statustext(event)) == (kind, severity, text, text)
    assert len(text) <= 50


@pytest.mark.parametrize(("event", "kind", "severity", "text"), CASES)
def test_the_ground_reads_back_what_it_parses(event, kind, severity, text):
    parsed = parse_event_text(event.text)
    if kind in (EventKind.OBSTACLE_MARKED, EventKind.FORMATION_LAW):
        assert parsed is None  # plain STATUSTEXTs for the ground: no report or bridge reads them
        assert statustext_event(event.text) == ("statustext", {})
        return
    assert parsed.kind == kind and parsed.t_s == pytest.approx(event.t_s, abs=0.051)
    if kind == EventKind.REPLAN:
        assert statustext_event(event.text) == ("statustext", {})  # the bridge has no replan kind
    else:
        bridge_kind, _ = statustext_event(event.text)
        assert bridge_kind == kind.value and bridge_kind in EVENT_KINDS


def test_not_an_event():
    with pytest.raises(TypeError):
        statustext("AVOID enter")  # type: ignore[arg-type]
