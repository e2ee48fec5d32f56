"""The formation's shape in confined water (issue 13): the free widths either side of a route,
the leader's shape schedule (the morph path, q_req, just in time, the rate limit, back to the
V), FORM_ADAPT = 0, the FORM events and their parse, a follower's track of the commanded
shape, and the consensus law tracking a changing shape; analytic expectations throughout."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from autopilot.formation.channel import clearance_m, free_widths_m, route_stations
from autopilot.formation.consensus import consensus_velocity_mps
from autopilot.formation.events import EventKind, FormationShapeChanged
from autopilot.formation.shape_schedule import (ShapeParams, ShapePath, ShapeSchedule, arc_length_m, morph_target_s,
                                                next_morph_s, required_morph_s, shape_events)
from autopilot.formation.shape_track import RATE_MAX_GAP_S, ShapeTrack
from autopilot.formation.slots import (OPEN_WATER, FormationShape, column_slots_fwd_stbd_m, shaped_slot_fwd_stbd_m,
                                       shaped_slot_velocity_xy_mps, slot_offset_xy_m, v_slots_fwd_stbd_m)
from autopilot.geo import GeoOrigin
from autopilot.ground.report import parse_event_text
from autopilot.navigation.chart import Chart

GEO = GeoOrigin(lat_deg=30.0, lon_deg=122.0)
FOLLOWERS = (2, 3, 4, 5)
#: the paper's V: 60 deg between the wings, 200 m spacing (rank 2 at 346 m astern, 200 m abeam)
V = v_slots_fwd_stbd_m(FOLLOWERS, wing_angle_deg=60.0, spacing_m=200.0)
COLUMN = column_slots_fwd_stbd_m(FOLLOWERS, spacing_m=200.0)
SPEED_MPS = 7.72


def channel_chart(half_width_m, *, cell_m: float = 10.0, length_m: float = 9000.0, centre_x_m: float = 0.0) -> Chart:
    """A strait running north along x = ``centre_x_m``, water where ``|x - centre| <
    half_width_m(y)`` (a number or a function of y), land elsewhere; y from -1000 m."""
    nx, ny = int(3000 / cell_m), int((length_m + 1000.0) / cell_m)
    xs = -1500.0 + (np.arange(nx) + 0.5) * cell_m
    ys = -1000.0 + (np.arange(ny) + 0.5) * cell_m
    half = np.broadcast_to(half_width_m(ys) if callable(half_width_m) else half_width_m, ys.shape)
    land = np.abs(xs[None, :] - centre_x_m) > half[:, None]
    return Chart(land=land, cell_m=cell_m, origin_xy_m=(-1500.0, -1000.0), geo=GEO)


def path(**kw) -> ShapePath:
    return ShapePath(v_slots_fwd_stbd_m=V, column_slots_fwd_stbd_m=COLUMN,
                     scale_min=kw.get("scale_min", 0.5), slot_speed_mps=kw.get("slot_speed_mps", 1.0))


# ------------------------------------------------------------------------------------------------
# free widths
# ------------------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(half_m=st.floats(min_value=80.0, max_value=900.0), offset_m=st.floats(min_value=-60.0, max_value=60.0),
       cell_m=st.sampled_from([10.0, 20.0, 25.0]))
def test_the_free_widths_of_a_straight_channel_are_the_distances_to_its_banks(half_m, offset_m, cell_m):
    """A route up a channel of half-width H, ``offset_m`` east of its centre: the starboard
    (east) width is H - offset, the port width H + offset, within half a cell."""
    chart = channel_chart(half_m, cell_m=cell_m)
    stations = route_stations([(offset_m, 0.0), (offset_m, 8000.0)], spacing_m=20.0)
    assert stations.sigma_m[-1] == pytest.approx(8000.0) and np.diff(stations.sigma_m).max() <= 20.0 + 1e-9
    assert stations.course_rad == pytest.approx(0.0)
    port_m, stbd_m = free_widths_m(chart, stations, max_width_m=2000.0)
    # the banks are where the grid puts them: the outer edges of the outermost water cells
    centres_x = chart.cell_centres_m()[1][0]
    water_x = centres_x[np.abs(centres_x) <= half_m]
    east_bank, west_bank = water_x.max() + 0.5 * cell_m, water_x.min() - 0.5 * cell_m
    assert abs(east_bank - half_m) <= cell_m and abs(west_bank + half_m) <= cell_m
    assert stbd_m == pytest.approx(np.full_like(stbd_m, east_bank - offset_m), abs=0.5 * cell_m)
    assert port_m == pytest.approx(np.full_like(port_m, offset_m - west_bank), abs=0.5 * cell_m)


def test_widths_of_an_eastbound_route_and_a_found_obstacle_as_a_disc():
    """East-going route (course 90 deg: starboard is south) on open water, an obstacle disc of
    50 m radius centred 200 m south of it: starboard width 150 m, port the search's cap."""
    chart = Chart.open_water(min_xy_m=(-2000.0, -2000.0), max_xy_m=(4000.0, 2000.0), cell_m=20.0, geo=GEO)
    stations = route_stations([(0.0, 0.0), (1000.0, 0.0)], spacing_m=20.0)
    assert stations.course_rad == pytest.approx(math.pi / 2)
    port_m, stbd_m = free_widths_m(chart, stations, max_width_m=400.0, discs_xy_m=[(500.0, -200.0)],
                                   discs_radius_m=[50.0])
    i = int(np.argmin(np.abs(stations.sigma_m - 500.0)))
    assert stbd_m[i] == pytest.approx(150.0, abs=5.0) and port_m[i] == 400.0
    assert stbd_m[0] == 400.0  # the disc is not abeam of the start
    assert clearance_m(chart, [(500.0, -100.0)], discs_xy_m=[(500.0, -200.0)], discs_radius_m=[50.0]) \
        == pytest.approx([50.0])
    land_chart = channel_chart(300.0, cell_m=10.0)  # the bank at x = 300 m: within sqrt(2) cells, never beyond
    assert 100.0 - math.sqrt(2.0) * 10.0 - 1e-9 <= clearance_m(land_chart, [(200.0, 500.0)])[0] <= 100.0
    assert clearance_m(chart, [(-2100.0, 0.0)]) == pytest.approx([0.0])  # off the chart: aground


# ------------------------------------------------------------------------------------------------
# the morph path and q_req
# ------------------------------------------------------------------------------------------------
@settings(max_examples=20, deadline=None)
@given(scale_min=st.floats(min_value=0.2, max_value=0.95), slot_speed_mps=st.floats(min_value=0.1, max_value=5.0))
def test_the_fastest_slot_moves_at_form_slot_spd_while_q_moves_at_1_s_per_s(scale_min, slot_speed_mps):
    p = path(scale_min=scale_min, slot_speed_mps=slot_speed_mps)
    # T_scale = (1 - s_min) * 400 m / v; T_col = s_min * max |col - v| / v (rank 2's: from (-346, 200) to (-800, 0))
    assert p.t_scale_s == pytest.approx((1.0 - scale_min) * 400.0 / slot_speed_mps)
    assert p.t_column_s == pytest.approx(scale_min * math.hypot(800.0 - 346.41, 200.0) / slot_speed_mps, rel=1e-4)
    qs = np.linspace(0.0, p.q_max_s, 2001)
    scale, column = p.scale_column(qs)
    assert scale[0] == 1.0 and column[0] == 0.0 and scale[-1] == pytest.approx(scale_min) and column[-1] == 1.0
    slots = np.array([[shaped_slot_fwd_stbd_m(V[s], COLUMN[s], FormationShape(scale=a, column=b)) for s in FOLLOWERS]
                      for a, b in zip(scale, column)])  # (q, k, 2)
    speeds = np.hypot(*np.diff(slots, axis=0).transpose(2, 0, 1)) / np.diff(qs)[:, None]
    assert speeds.max() == pytest.approx(slot_speed_mps, rel=1e-6)


@pytest.mark.parametrize("half_m", [500.0, 400.0, 300.0, 250.0])
def test_q_req_scales_the_v_to_the_channel(half_m):
    """A channel of half-width H: the widest slots (rank 2, 200 m abeam at scale 1) keep
    FORM_LAND_SAFE = 60 m from the banks at scale (H - 60) / 200, within a cell and a grid step."""
    chart, p = channel_chart(half_m), path()
    stations = route_stations([(0.0, 0.0), (0.0, 8000.0)], spacing_m=20.0)
    q = required_morph_s(path=p, chart=chart, stations=stations, land_safe_m=60.0)
    scale, column = p.scale_column(q[len(q) // 2])
    assert column == 0.0
    assert 200.0 * scale == pytest.approx(min(200.0, half_m - 60.0), abs=math.sqrt(2.0) * 10.0 + 2.0)
    assert 200.0 * scale <= half_m - 60.0 + 1e-9


def test_q_req_is_the_column_where_even_s_min_does_not_fit_and_q_max_where_nothing_does():
    p = path()
    stations = route_stations([(0.0, 0.0), (0.0, 8000.0)], spacing_m=20.0)
    # half-width 130: s_min's rank 2 (100 m abeam) would be 30 m from the bank; the column (on the route) is 130
    q = required_morph_s(path=p, chart=channel_chart(130.0), stations=stations, land_safe_m=60.0)
    assert p.scale_column(q[len(q) // 2]) == (pytest.approx(0.5), 1.0)  # not a blend: the column
    q = required_morph_s(path=p, chart=channel_chart(50.0), stations=stations, land_safe_m=60.0)
    assert q == pytest.approx(np.full_like(q, p.q_max_s))  # nothing fits: the column


def test_the_target_is_just_in_time_and_q_moves_at_most_1_s_per_s():
    stations = route_stations([(0.0, 0.0), (0.0, 10000.0)], spacing_m=20.0)
    q_req = np.where(np.abs(stations.sigma_m - 5000.0) < 1.0, 100.0, 0.0)  # 100 s of morph needed at 5 km
    at = dict(stations=stations, q_req_s=q_req, speed_mps=10.0, lookahead_s=60.0, q_max_s=200.0)
    assert morph_target_s(sigma_now_m=0.0, **at) == 0.0  # 500 s away: too early
    assert morph_target_s(sigma_now_m=5000.0 - 10.0 * 160.0, **at) == pytest.approx(0.0, abs=1e-9)
    assert morph_target_s(sigma_now_m=5000.0 - 10.0 * 110.0, **at) == pytest.approx(50.0)
    assert morph_target_s(sigma_now_m=5000.0 - 10.0 * 60.0, **at) == pytest.approx(100.0)  # reached 60 s early
    assert morph_target_s(sigma_now_m=5000.0, **at) == pytest.approx(100.0)
    assert morph_target_s(sigma_now_m=5100.0, **at) == 0.0  # passed
    assert next_morph_s(10.0, target_s=100.0, dt_s=0.2) == pytest.approx(10.2)
    assert next_morph_s(10.0, target_s=10.1, dt_s=0.2) == pytest.approx(10.1)
    assert next_morph_s(10.0, target_s=0.0, dt_s=0.5) == pytest.approx(9.5)
    assert arc_length_m([(0.0, 0.0), (0.0, 100.0), (100.0, 100.0)], (50.0, 110.0), 1) == pytest.approx(150.0)


# ------------------------------------------------------------------------------------------------
# the schedule along a strait that narrows ahead
# ------------------------------------------------------------------------------------------------
def strait(y_m):
    """Open (half-width 700 m), a passage (300 m: a scaled V) from 9 to 12 km, a neck (110 m: the
    column) from 10 to 10.6 km, then open again to 20 km (far enough from the start and the end
    for the slowest morph, 900 s at FORM_SLOT_SPD = 0.5 m/s, and the longest look-ahead)."""
    half = np.where((y_m > 9000.0) & (y_m < 12000.0), 300.0, 700.0)
    return np.where((y_m > 10000.0) & (y_m < 10600.0), 110.0, half)


def fly_schedule(params: ShapeParams, *, step_s: float = 1.0):
    """The leader sailing the strait's centre line at SPEED_MPS: times, its arc length, the
    shapes, q, the events; and the schedule."""
    chart = channel_chart(strait, length_m=20500.0)
    schedule = ShapeSchedule(chart=chart, v_slots_fwd_stbd_m=V, column_slots_fwd_stbd_m=COLUMN, params=params)
    route = [(0.0, 0.0), (0.0, 20000.0)]
    times, sigmas, shapes, qs, events = [], [], [], [], []
    t_s = 0.0
    while SPEED_MPS * t_s <= 20000.0:
        sigma = SPEED_MPS * t_s
        events += schedule.step(time_s=t_s, xy_m=(0.0, sigma), route_xy_m=route, segment_index=0,
                                speed_mps=SPEED_MPS)
        times.append(t_s), sigmas.append(sigma), shapes.append(schedule.shape), qs.append(schedule.q_s)
        t_s += step_s
    return np.array(times), np.array(sigmas), shapes, np.array(qs), events, schedule


@settings(max_examples=6, deadline=None)
@given(lookahead_s=st.sampled_from([0.0, 60.0, 180.0]), slot_speed_mps=st.sampled_from([0.5, 1.0, 2.5]))
def test_the_shape_is_reached_form_lookahead_before_it_is_needed_rate_limited_and_back_to_v(lookahead_s, slot_speed_mps):
    params = ShapeParams(lookahead_s=lookahead_s, slot_speed_mps=slot_speed_mps)
    times, sigmas, shapes, qs, events, schedule = fly_schedule(params)
    stations, q_req = schedule._stations, schedule._q_req_s
    step_s = times[1] - times[0]
    # just in time: at every station, q has reached q_req by FORM_LOOKAHEAD before the leader is there
    for sigma, need in zip(stations.sigma_m, q_req):
        t_needed = sigma / SPEED_MPS - lookahead_s
        if need > 0.0:
            k = int(np.searchsorted(times, t_needed, side="right")) - 1
            assert qs[k] >= need - step_s - 1e-9, (sigma, need, qs[k])
    # the rate limit: q at most 1 s per s, so no slot faster than FORM_SLOT_SPD relative to the leader
    assert np.abs(np.diff(qs)).max() <= step_s + 1e-9
    slots = np.array([[shaped_slot_fwd_stbd_m(V[s], COLUMN[s], shape) for s in FOLLOWERS] for shape in shapes])
    speeds = np.hypot(*np.diff(slots, axis=0).transpose(2, 0, 1)) / step_s
    assert speeds.max() <= slot_speed_mps * (1.0 + 1e-6)
    # the fed-forward rates are those of the commanded change
    rates = np.array([s.scale_rate_per_s for s in shapes[1:]])
    assert rates == pytest.approx(np.diff([s.scale for s in shapes]) / step_s, abs=1e-9)
    # the neck needs the column, and the V is back at the end
    assert max(s.column for s in shapes) == 1.0 and shapes[-1] == OPEN_WATER
    words = [e.text.split(" t=")[0] for e in events]
    assert words == ["FORM scale=0.90", "FORM scale=0.80", "FORM scale=0.70", "FORM scale=0.60", "FORM scale=0.50",
                     "FORM column", "FORM scale=0.50", "FORM scale=0.60", "FORM scale=0.70", "FORM scale=0.80",
                     "FORM scale=0.90", "FORM V"]
    # every event at the time the shape crossed: its text's t is the step's
    assert all(e.t_s in set(times.tolist()) for e in events)


def test_form_adapt_0_keeps_the_open_water_v():
    times, sigmas, shapes, qs, events, _ = fly_schedule(ShapeParams(adapt=0))
    assert set(shapes) == {OPEN_WATER} and not qs.any() and events == []


def test_open_water_needs_no_adaptation():
    chart = Chart.open_water(min_xy_m=(-3000.0, -3000.0), max_xy_m=(8000.0, 8000.0), cell_m=50.0, geo=GEO)
    schedule = ShapeSchedule(chart=chart, v_slots_fwd_stbd_m=V, column_slots_fwd_stbd_m=COLUMN, params=ShapeParams())
    for k in range(200):
        assert schedule.step(time_s=k * 0.2, xy_m=(k * 1.1, k * 1.1), route_xy_m=[(0.0, 0.0), (5000.0, 5000.0)],
                             segment_index=0, speed_mps=SPEED_MPS) == ()
    assert schedule.shape == OPEN_WATER


# ------------------------------------------------------------------------------------------------
# events: texts and their parse
# ------------------------------------------------------------------------------------------------
def test_the_form_events_texts_are_the_agreed_ones_and_parse_back():
    cases = [(FormationShapeChanged(t_s=123.4, scale=0.6, column=0.0), "FORM scale=0.60 t=123.4", "scaled", 0.6),
             (FormationShapeChanged(t_s=123.4, scale=0.5, column=1.0), "FORM column t=123.4", "column", None),
             (FormationShapeChanged(t_s=123.4, scale=1.0, column=0.0), "FORM V t=123.4", "V", 1.0)]
    for event, text, shape, scale in cases:
        assert event.text == text and event.kind == EventKind.FORMATION_SHAPE and event.shape == shape
        parsed = parse_event_text(text)
        assert (parsed.kind, parsed.shape, parsed.scale, parsed.t_s) == (EventKind.FORMATION_SHAPE, shape, scale, 123.4)
    assert parse_event_text("FORMATION lost") is None and parse_event_text("FORM scaled t=1") is None


@given(scale=st.floats(min_value=0.2, max_value=0.999), t_s=st.floats(min_value=0.0, max_value=99_999.0))
def test_any_scaled_event_fits_a_statustext_and_parses_back(scale, t_s):
    event = FormationShapeChanged(t_s=t_s, scale=scale, column=0.0)
    assert len(event.text) <= 50
    parsed = parse_event_text(event.text)
    assert parsed.shape == "scaled" and parsed.scale == pytest.approx(scale, abs=0.005)
    assert parsed.t_s == pytest.approx(t_s, abs=0.05)


def test_shape_events_fire_on_tenths_the_column_and_the_v():
    def shape(scale, column=0.0):
        return FormationShape(scale=scale, column=column)

    assert shape_events(shape(1.0), shape(0.999), t_s=1.0, scale_min=0.5) == ()  # leaving 1: nothing crossed yet
    assert [e.scale for e in shape_events(shape(0.901), shape(0.8995), t_s=1.0, scale_min=0.5)] == [0.9]
    assert [e.text for e in shape_events(shape(0.71), shape(0.58), t_s=1.0, scale_min=0.5)] == ["FORM scale=0.60 t=1.0"]
    assert [e.scale for e in shape_events(shape(0.58), shape(0.71), t_s=1.0, scale_min=0.5)] == [0.7]
    assert shape_events(shape(0.9), shape(0.8995), t_s=1.0, scale_min=0.5) == ()  # announced at 0.9 already
    assert [e.scale for e in shape_events(shape(0.56), shape(0.55), t_s=1.0, scale_min=0.55)] == [0.55]  # s_min
    assert shape_events(shape(0.55), shape(0.55, 0.01), t_s=1.0, scale_min=0.55) == ()  # blending: quiet
    assert [e.shape for e in shape_events(shape(0.55, 0.99), shape(0.55, 1.0), t_s=1.0, scale_min=0.55)] == ["column"]
    assert [e.shape for e in shape_events(shape(0.55, 1.0), shape(0.55, 0.99), t_s=1.0, scale_min=0.55)] == ["scaled"]
    assert [e.shape for e in shape_events(shape(0.999), shape(1.0), t_s=1.0, scale_min=0.5)] == ["V"]


# ------------------------------------------------------------------------------------------------
# a follower's track of the commanded shape
# ------------------------------------------------------------------------------------------------
def test_the_track_differences_the_values_over_the_senders_stamps():
    track = ShapeTrack()
    assert track.at(5.0) == OPEN_WATER  # nothing heard yet
    assert track.heard(scale=0.9, time_s=10.0) and track.heard(column=0.0, time_s=10.0)
    assert track.at(10.0) == FormationShape(scale=0.9)  # one sample: no rate yet
    assert track.heard(scale=0.88, time_s=11.0)
    shape = track.at(11.5)
    assert shape.scale_rate_per_s == pytest.approx(-0.02) and shape.scale == pytest.approx(0.87)  # carried on
    assert track.at(20.0).scale_rate_per_s == 0.0 and track.at(20.0).scale == pytest.approx(0.88)  # stale: held
    assert track.heard(scale=0.8, time_s=10.5) and track.at(11.0).scale == pytest.approx(0.88)  # older: ignored
    assert track.heard(scale=0.5, time_s=11.0 + RATE_MAX_GAP_S + 1.0)
    assert track.at(15.0).scale_rate_per_s == 0.0  # the previous sample too old for a rate
    assert not track.heard(scale=0.0, time_s=20.0) and not track.heard(column=1.5, time_s=20.0)
    assert not track.heard(scale=math.nan, time_s=20.0)


# ------------------------------------------------------------------------------------------------
# consensus tracking a changing shape (pure laws, single integrators)
# ------------------------------------------------------------------------------------------------
def fly_consensus(*, feed_forward: bool, step_s: float = 0.2):
    """The paper's graph, every follower in its slot, the leader north at 7.72 m/s while the
    shape goes V -> s_min 0.5 -> column at FORM_SLOT_SPD 1 m/s and back; the largest slot error."""
    listens_to = {2: [1], 3: [1, 2], 4: [2], 5: [3, 4]}
    p = path()
    q_profile = np.concatenate((np.arange(0.0, p.q_max_s, step_s), np.full(200, p.q_max_s),
                                np.arange(p.q_max_s, 0.0, -step_s), np.zeros(200)))
    leader, v_leader, course = np.zeros(2), np.array([0.0, SPEED_MPS]), 0.0
    x = {s: slot_offset_xy_m(V[s], course) for s in FOLLOWERS}
    worst = 0.0
    for k in range(len(q_profile) - 1):
        shape = p.shape(q_profile[k + 1], q_before_s=q_profile[k], dt_s=step_s)
        now = p.shape(q_profile[k])
        eta = {s: slot_offset_xy_m(shaped_slot_fwd_stbd_m(V[s], COLUMN[s], now), course) for s in FOLLOWERS}
        eta[1] = np.zeros(2)
        v = {}
        for s in FOLLOWERS:
            rate = shaped_slot_velocity_xy_mps(V[s], COLUMN[s], shape, course, 0.0) if feed_forward else np.zeros(2)
            v[s] = consensus_velocity_mps(own_xy_m=x[s], own_slot_xy_m=eta[s],
                                          neighbours_xy_m=[leader if j == 1 else x[j] for j in listens_to[s]],
                                          neighbours_slot_xy_m=[eta[j] for j in listens_to[s]],
                                          leader_velocity_xy_mps=v_leader, own_slot_velocity_xy_mps=rate,
                                          gain_per_s=0.008, max_speed_mps=12.86)
        for s in FOLLOWERS:
            x[s] = x[s] + step_s * v[s]
        leader = leader + step_s * v_leader
        after = p.shape(q_profile[k + 1])
        worst = max(worst, max(float(np.hypot(*(x[s] - leader - slot_offset_xy_m(
            shaped_slot_fwd_stbd_m(V[s], COLUMN[s], after), course)))) for s in FOLLOWERS))
    return worst


def test_consensus_with_the_slots_rate_fed_forward_keeps_the_changing_shape():
    """Fed forward, the slot errors stay within a metre while the scale ramps and the V folds
    into the column and back; without, they lag by about |eta'| / k = 1 m/s / 0.008 1/s."""
    assert fly_consensus(feed_forward=True) < 1.0
    assert fly_consensus(feed_forward=False) > 50.0


def test_the_peer_repulsion_shrinks_with_the_formation():
    """At scale 0.5 the slots are 100 m apart instead of 200: the repulsion's influence and pole
    (150 m and 60 m by default) are halved, so it does not push the vessels out of the shape."""
    from autopilot.formation.follower import Follower
    from autopilot.formation.slots import least_slot_separation_m
    from autopilot.vessel.params import Params

    assert least_slot_separation_m(V.values()) == pytest.approx(200.0)
    assert least_slot_separation_m(COLUMN.values()) == pytest.approx(200.0)
    follower = Follower(sysid=2, leader_sysid=1, listens_to=(1,), slots_fwd_stbd_m=V, column_slots_fwd_stbd_m=COLUMN,
                        params=Params())
    assert follower._peer_under(OPEN_WATER) is follower._peer
    half = follower._peer_under(FormationShape(scale=0.5))
    assert (half.influence_m, half.safety_distance_m) == pytest.approx((75.0, 30.0))
    column = follower._peer_under(FormationShape(scale=0.5, column=1.0))
    assert column.influence_m == pytest.approx(75.0)


@settings(max_examples=8, deadline=None)
@given(halves_m=st.lists(st.sampled_from([90.0, 130.0, 180.0, 250.0, 320.0, 700.0]), min_size=6, max_size=6),
       lookahead_s=st.sampled_from([0.0, 60.0]))
def test_on_random_straits_every_commanded_slot_keeps_form_land_safe_from_land(halves_m, lookahead_s):
    """A strait of six 1.5-km sections of random half-widths after 3 km of open water: wherever
    the schedule has had time to reach the shape needed there (q >= q_req) and commands a scaled
    V or the column, every slot about the leader is at least FORM_LAND_SAFE from the land's
    squares (the chart's exact clearance, not the schedule's distance field)."""
    def half(y_m):
        k = np.clip(((y_m - 3000.0) // 1500.0).astype(int), -1, 5)
        return np.where(k < 0, 700.0, np.asarray(halves_m)[np.maximum(k, 0)])

    chart = channel_chart(half, length_m=13000.0)
    params = ShapeParams(lookahead_s=lookahead_s)
    schedule = ShapeSchedule(chart=chart, v_slots_fwd_stbd_m=V, column_slots_fwd_stbd_m=COLUMN, params=params)
    route = [(0.0, 0.0), (0.0, 12000.0)]
    checked = 0
    for k in range(int(12000.0 / SPEED_MPS)):
        sigma = SPEED_MPS * k
        schedule.step(time_s=float(k), xy_m=(0.0, sigma), route_xy_m=route, segment_index=0, speed_mps=SPEED_MPS)
        i = int(np.searchsorted(schedule._stations.sigma_m, sigma))
        shape = schedule.shape
        if schedule.q_s + 1e-9 < schedule._q_req_s[max(i - 1, 0):i + 1].max() or 0.0 < shape.column < 1.0:
            continue
        slots = np.array([slot_offset_xy_m(shaped_slot_fwd_stbd_m(V[s], COLUMN[s], shape), 0.0) for s in FOLLOWERS])
        assert chart.clearance_m(slots + (0.0, sigma)).min() >= params.land_safe_m - 1e-6, (sigma, shape)
        checked += 1
    assert checked > 300
