"""Scenario files: the TOML of README.md's "Scenario files" loaded into immutable, typed configuration.

Every key is checked: an unknown key, a wrong type, a value out of its range or a grid too large
(:mod:`autopilot.scenario_limits`), a missing leader, two vessels with one sysid, a ``listens_to``
edge to a vessel that does not exist, a follower with no path to the leader, a chart that is
missing or not an image, a start, waypoint or obstacle on land or off the chart. Each raises
:class:`ScenarioError`: one line naming the file, the key and the problem (the CLI's exit 2).

SI inside: the file's ``speed_kn`` and ``course_deg`` become ``speed_mps`` and ``course_rad``
(clockwise from north). Positions are local metres, x east, y north, from ``world.origin``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

from autopilot.navigation.chart import Chart, ChartError
from autopilot.geo import GeoOrigin
from autopilot import scenario_limits as lim
from autopilot.scenario_table import ScenarioError, Table as _Table
from autopilot.scenario_table import as_number as _as_number, as_point as _as_point, type_name as _type_name
from autopilot.units import KNOT_MPS

#: Margin of water around everything named in a scenario with no chart file, metres.
OPEN_WATER_MARGIN_M = 2000.0
#: Cell size of the implicit open-water chart when ``chart_cell_m`` is not given, metres.
OPEN_WATER_CELL_M = 25.0
PLANNERS = ("fms", "fmm", "direct")
ROLES = ("leader", "follower")
SHAPES = ("V",)


class ParamValues(Protocol):
    """The vessel's tunable parameters in force, read by MAVLink name, SI values (``params["WP_RADIUS"]``,
    metres): what the helm, the controllers and the formation laws read. The table (units,
    ranges, defaults, checks) is the vessel's: :class:`autopilot.vessel.params.Params`."""

    def __getitem__(self, name: str) -> float: ...


# ------------------------------------------------------------------------------------------------
# The typed configuration
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class WorldConfig:
    origin: GeoOrigin
    chart_path: Path | None
    chart_cell_m: float
    chart_origin_xy_m: tuple[float, float]
    current_mps: tuple[float, float]  # (east, north)


@dataclass(frozen=True, kw_only=True)
class ObstacleConfig:
    """A circular obstacle the autopilots do not know of: only their sensors find it."""

    index: int  # 1-based, as named in events ("obstacle N")
    xy_m: tuple[float, float]
    collision_radius_m: float


@dataclass(frozen=True, kw_only=True)
class SensingConfig:
    range_m: float = 200.0  # the paper's influence distance (sec. V.B.1)


@dataclass(frozen=True, kw_only=True)
class FormationConfig:
    shape: str = "V"
    wing_angle_deg: float = 60.0  # between the two wings (paper sec. V.A.3)
    spacing_m: float = 200.0  # between adjacent vessels on one wing
    tolerance_m: float = 20.0  # "in formation" within this of the slot
    #: follower sysid -> the sysids it listens to (edges of the paper's directed graph, eq. 19)
    listens_to: Mapping[int, tuple[int, ...]] = field(default_factory=dict)
    #: explicit slots: follower sysid -> (forward_m, starboard_m) in the leader's frame
    slots_fwd_stbd_m: Mapping[int, tuple[float, float]] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class VesselConfig:
    sysid: int
    role: str  # "leader" or "follower"
    xy_m: tuple[float, float]
    speed_mps: float
    course_rad: float  # clockwise from north

    @property
    def is_leader(self) -> bool:
        return self.role == "leader"


@dataclass(frozen=True, kw_only=True)
class MissionConfig:
    waypoints_xy_m: tuple[tuple[float, float], ...]
    planner: str = "fms"
    safety_distance_m: float | None = None  # FMS saturation distance; None: the planner's default
    cruise_speed_mps: float = 15.0 * KNOT_MPS
    acceptance_radius_m: float = 50.0
    time_limit_s: float = 3600.0


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    step_s: float = 0.1  # lockstep period: one HIL frame per vessel per step
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class RadioSpec:
    """The vessels' radio, the ``[radio]`` table (README "The radio"; the model and its equations:
    :class:`sim.radio.Radio`). A frame sent at t reaches every other vessel within ``range_m``
    (m) at t + airtime + ``latency_s`` + U(0, ``jitter_s``) (s), unless lost: at random with
    probability ``loss`` (0..1), or all of it during a burst of a directed pair (Gilbert-Elliott:
    bursts of mean ``burst_mean_s``, s, 0 = none, one every ``burst_interval_s`` s on average).
    Each vessel sends ``bandwidth_bps`` (bits/s; airtime 8 * bytes / bandwidth) from a queue of
    ``queue_bytes`` (None: one second of bandwidth) that drops its oldest frame when full.
    ``seed`` seeds every random draw. Absent table (``Scenario.radio`` None): the ideal link."""

    range_m: float = math.inf
    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    burst_mean_s: float = 0.0
    burst_interval_s: float = 30.0
    bandwidth_bps: float = math.inf
    queue_bytes: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if (problem := lim.radio_problem(**{f.name: getattr(self, f.name) for f in fields(self)})) is not None:
            raise ValueError(f"RadioSpec.{problem[0]}: {problem[1]}")

    @property
    def queue_capacity_bytes(self) -> float:
        """The transmit queue's capacity, bytes: ``queue_bytes``, or one second of bandwidth."""
        return self.bandwidth_bps / 8.0 if self.queue_bytes is None else float(self.queue_bytes)


@dataclass(frozen=True, kw_only=True, eq=False)
class Scenario:
    name: str
    path: Path
    world: WorldConfig
    chart: Chart
    obstacles: tuple[ObstacleConfig, ...]
    sensing: SensingConfig
    formation: FormationConfig
    vessels: tuple[VesselConfig, ...]
    mission: MissionConfig
    sim: SimConfig
    #: parameter overrides by MAVLink name, applied to every vessel (checked by autopilot.vessel.params)
    params: Mapping[str, float]
    #: the vessels' radio (the [radio] table); None: the ideal link (every frame, at once)
    radio: RadioSpec | None = None

    @property
    def leader(self) -> VesselConfig:
        return next(v for v in self.vessels if v.is_leader)

    @property
    def followers(self) -> tuple[VesselConfig, ...]:
        return tuple(v for v in self.vessels if not v.is_leader)

    def vessel(self, sysid: int) -> VesselConfig:
        for v in self.vessels:
            if v.sysid == sysid:
                return v
        raise KeyError(f"scenario {self.name!r} has no vessel with sysid {sysid}")


# ------------------------------------------------------------------------------------------------
# Reading, with one-line errors
# ------------------------------------------------------------------------------------------------
def _sysid_key(table: _Table, k: str) -> int:
    try:
        sysid = int(k)
    except ValueError:
        raise table.error(k, f"must be a vessel sysid (an integer {lim.MIN_SYSID}-{lim.MAX_SYSID})") from None
    if not lim.MIN_SYSID <= sysid <= lim.MAX_SYSID:
        raise table.error(k, f"must be a vessel sysid (an integer {lim.MIN_SYSID}-{lim.MAX_SYSID})")
    return sysid


def load_scenario(path: str | Path) -> Scenario:
    """Read, validate and type a scenario file; raises :class:`ScenarioError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(path, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(path, "", f"cannot be read ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, "", f"is not valid TOML ({exc})") from None
    return parse_scenario(data, path=path)


def parse_scenario(data: dict[str, Any], *, path: Path) -> Scenario:
    """Validate and type an already-parsed scenario (``path`` names it in errors and anchors
    the relative chart path)."""
    top = _Table(path, "", data)
    name = top.string("name", path.stem)

    world = _read_world(top.table("world", required=True), path)
    obstacles = _read_obstacles(top, path)
    sensing_t = top.table("sensing")
    sensing = SensingConfig(range_m=sensing_t.number("range_m", 200.0, lo=0.0, lo_open=True, hi=lim.MAX_SENSOR_RANGE_M))
    sensing_t.finish()
    vessels = _read_vessels(top, path)
    formation = _read_formation(top.table("formation"), vessels)
    mission = _read_mission(top.table("mission", required=True))
    sim_t = top.table("sim")
    sim = SimConfig(
        step_s=sim_t.number("step_s", 0.1, lo=0.001, hi=1.0),
        seed=sim_t.integer("seed", 0, lo=0, hi=lim.MAX_SEED),
    )
    sim_t.finish()
    params_t = top.table("params")
    params = {k: params_t.number(k) for k in list(params_t.data)}
    params_t.finish()
    radio = _read_radio(top.table("radio")) if "radio" in data else None
    top.finish()

    chart = _load_chart(world, path, vessels, mission, obstacles, range_m=sensing.range_m)
    _check_on_water(path, chart, vessels, mission, obstacles)
    return Scenario(
        name=name, path=path, world=world, chart=chart, obstacles=obstacles, sensing=sensing,
        formation=formation, vessels=vessels, mission=mission, sim=sim, params=params, radio=radio,
    )


def _read_radio(t: _Table) -> RadioSpec:
    hi = {"range_m": lim.MAX_RADIO_RANGE_M, "latency_s": lim.MAX_RADIO_DELAY_S, "jitter_s": lim.MAX_RADIO_DELAY_S,
          "burst_mean_s": lim.MAX_RADIO_BURST_S, "burst_interval_s": lim.MAX_RADIO_BURST_S,
          "bandwidth_bps": lim.MAX_RADIO_BANDWIDTH_BPS}
    positive = ("range_m", "burst_interval_s", "bandwidth_bps")
    values: dict[str, Any] = {k: t.number(k, None, lo=0.0, lo_open=k in positive, hi=hi[k]) for k in hi}
    values["loss"] = t.number("loss", None, lo=0.0, hi=1.0)
    values["queue_bytes"] = t.integer("queue_bytes", None, lo=0, hi=lim.MAX_RADIO_QUEUE_BYTES)
    values["seed"] = t.integer("seed", None, lo=0, hi=lim.MAX_SEED)
    t.finish()
    spec = {k: v for k, v in values.items() if v is not None}
    defaults = {f.name: f.default for f in fields(RadioSpec)}
    if (problem := lim.radio_problem(**{**defaults, **spec})) is not None:
        raise t.error(*problem)
    return RadioSpec(**spec)


def _read_world(t: _Table, path: Path) -> WorldConfig:
    origin_t = t.table("origin", required=True)
    origin = GeoOrigin(
        lat_deg=origin_t.number("lat_deg", lo=-89.0, hi=89.0),
        lon_deg=origin_t.number("lon_deg", lo=-180.0, hi=180.0),
    )
    origin_t.finish()
    chart_name = t.string("chart", None)
    chart_path = (path.parent / chart_name) if chart_name is not None else None
    world = WorldConfig(
        origin=origin,
        chart_path=chart_path,
        chart_cell_m=t.number("chart_cell_m", 50.0 if chart_name else OPEN_WATER_CELL_M, lo=lim.MIN_CELL_M, hi=lim.MAX_CELL_M),
        chart_origin_xy_m=t.point("chart_origin_xy_m", (0.0, 0.0)),
        current_mps=t.point("current_mps", (0.0, 0.0), bound=lim.MAX_CURRENT_MPS),
    )
    t.finish()
    return world


def _read_obstacles(top: _Table, path: Path) -> tuple[ObstacleConfig, ...]:
    items = top.raw("obstacles", [])
    if not isinstance(items, list) or len(items) > lim.MAX_OBSTACLES:
        raise top.error("obstacles", f"must be an array of at most {lim.MAX_OBSTACLES} tables ([[obstacles]]), got "
                                     + (_type_name(items) if not isinstance(items, list) else f"{len(items)}"))
    out = []
    for i, item in enumerate(items):
        t = _Table(path, f"obstacles[{i}]", item)
        out.append(ObstacleConfig(
            index=i + 1,
            xy_m=t.point("xy_m"),
            collision_radius_m=t.number("collision_radius_m", lo=0.0, lo_open=True, hi=lim.MAX_DISTANCE_M),
        ))
        t.finish()
    return tuple(out)


def _read_vessels(top: _Table, path: Path) -> tuple[VesselConfig, ...]:
    items = top.raw("vessels")
    if not isinstance(items, list) or not items:
        raise top.error("vessels", "must be a non-empty array of tables ([[vessels]])")
    vessels: list[VesselConfig] = []
    seen: dict[int, int] = {}
    for i, item in enumerate(items):
        t = _Table(path, f"vessels[{i}]", item)
        sysid = t.integer("sysid", lo=lim.MIN_SYSID, hi=lim.MAX_SYSID)
        if sysid in seen:
            raise t.error("sysid", f"sysid {sysid} is already used by vessels[{seen[sysid]}]")
        seen[sysid] = i
        vessels.append(VesselConfig(
            sysid=sysid,
            role=t.string("role", "follower", choices=ROLES),
            xy_m=t.point("xy_m"),
            speed_mps=t.number("speed_kn", 0.0, lo=0.0, hi=lim.MAX_SPEED_KN) * KNOT_MPS,
            course_rad=math.radians(t.number("course_deg", 0.0, lo=-360.0, hi=360.0)),
        ))
        t.finish()
    leaders = [i for i, v in enumerate(vessels) if v.is_leader]
    if not leaders:
        raise top.error("vessels", 'no vessel has role = "leader": exactly one is needed')
    if len(leaders) > 1:
        raise ScenarioError(path, f"vessels[{leaders[1]}].role",
                            f'a second leader (vessels[{leaders[0]}] is one already): exactly one is needed')
    return tuple(vessels)


def _read_formation(t: _Table, vessels: tuple[VesselConfig, ...]) -> FormationConfig:
    by_sysid = {v.sysid: v for v in vessels}
    leader = next(v for v in vessels if v.is_leader)
    followers = [v.sysid for v in vessels if not v.is_leader]

    edges_t = t.table("listens_to")
    listens_to: dict[int, tuple[int, ...]] = {}
    for k in list(edges_t.data):
        edges_t.seen.add(k)
        sysid = _sysid_key(edges_t, k)
        if sysid not in by_sysid:
            raise edges_t.error(k, f"there is no vessel with sysid {sysid}")
        if sysid == leader.sysid:
            raise edges_t.error(k, "the leader follows its route and listens to no vessel")
        targets = edges_t.data[k]
        if not isinstance(targets, list) or not targets:
            raise edges_t.error(k, f"must be a non-empty array of sysids, got {targets!r}")
        for j in targets:
            if isinstance(j, bool) or not isinstance(j, int) or j not in by_sysid:
                raise edges_t.error(k, f"listens to {j!r}, which is not a vessel's sysid")
            if j == sysid:
                raise edges_t.error(k, "a vessel cannot listen to itself")
        listens_to[sysid] = tuple(dict.fromkeys(targets))
    if not edges_t.data:  # no graph given: every follower listens to the leader
        listens_to = {s: (leader.sysid,) for s in followers}

    # every follower needs a directed path from the leader (Ren & Beard 2005: a spanning tree)
    reached = {leader.sysid}
    grew = True
    while grew:
        grew = False
        for s, targets in listens_to.items():
            if s not in reached and any(j in reached for j in targets):
                reached.add(s)
                grew = True
    for s in followers:
        if s not in reached:
            key = str(s) if s in listens_to else "listens_to"
            problem = (f"follower {s} has no path to the leader {leader.sysid}"
                       if s in listens_to else f"follower {s} listens to nobody, so it has no path to the leader")
            raise (edges_t.error(key, problem) if s in listens_to else t.error(key, problem))

    slots_t = t.table("slots_fwd_stbd_m")
    slots: dict[int, tuple[float, float]] = {}
    for k in list(slots_t.data):
        slots_t.seen.add(k)
        sysid = _sysid_key(slots_t, k)
        if sysid not in by_sysid or sysid == leader.sysid:
            raise slots_t.error(k, f"there is no follower with sysid {sysid}")
        slots[sysid] = _as_point(slots_t.error, k, slots_t.data[k])
    if slots and set(slots) != set(followers):
        missing = sorted(set(followers) - set(slots))
        raise t.error("slots_fwd_stbd_m", f"explicit slots must name every follower; missing {missing}")

    formation = FormationConfig(
        shape=t.string("shape", "V", choices=SHAPES),
        wing_angle_deg=t.number("wing_angle_deg", 60.0, lo=0.0, hi=180.0, lo_open=True),
        spacing_m=t.number("spacing_m", 200.0, lo=0.0, lo_open=True, hi=lim.MAX_DISTANCE_M),
        tolerance_m=t.number("tolerance_m", 20.0, lo=0.0, lo_open=True, hi=lim.MAX_DISTANCE_M),
        listens_to=listens_to,
        slots_fwd_stbd_m=slots,
    )
    t.finish()
    return formation


def _read_mission(t: _Table) -> MissionConfig:
    wps = t.raw("waypoints_xy_m")
    if not isinstance(wps, list) or not wps or len(wps) > lim.MAX_WAYPOINTS:
        raise t.error("waypoints_xy_m", f"must be a non-empty array of at most {lim.MAX_WAYPOINTS} [x_east_m, y_north_m] points")
    waypoints = tuple(_as_point(t.error, f"waypoints_xy_m[{i}]", p) for i, p in enumerate(wps))
    safety = t.raw("safety_distance_m", None)
    mission = MissionConfig(
        waypoints_xy_m=waypoints,
        planner=t.string("planner", "fms", choices=PLANNERS),
        safety_distance_m=None if safety is None else _as_number(
            t.error, "safety_distance_m", safety, lo=0.0, lo_open=True, hi=lim.MAX_DISTANCE_M),
        cruise_speed_mps=t.number("cruise_speed_kn", 15.0, lo=0.0, hi=lim.MAX_SPEED_KN, lo_open=True) * KNOT_MPS,
        acceptance_radius_m=t.number("acceptance_radius_m", 50.0, lo=0.0, lo_open=True, hi=lim.MAX_DISTANCE_M),
        time_limit_s=t.number("time_limit_s", 3600.0, lo=0.0, lo_open=True, hi=lim.MAX_TIME_LIMIT_S),
    )
    t.finish()
    return mission


def _load_chart(world: WorldConfig, path: Path, vessels, mission, obstacles, *, range_m: float) -> Chart:
    def check_grid(key: str, nx: int, ny: int) -> None:
        if (problem := lim.grid_problem(nx=nx, ny=ny, cell_m=world.chart_cell_m, range_m=range_m)) is not None:
            raise ScenarioError(path, key, problem)

    if world.chart_path is not None:
        try:
            check_grid("world.chart", *Chart.png_size(world.chart_path))
            return Chart.from_png(world.chart_path, cell_m=world.chart_cell_m,
                                  origin_xy_m=world.chart_origin_xy_m, geo=world.origin)
        except ChartError as exc:
            raise ScenarioError(path, "world.chart", str(exc)) from None
    pts = [v.xy_m for v in vessels] + list(mission.waypoints_xy_m) + [o.xy_m for o in obstacles]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    check_grid("world.chart_cell_m", *(math.ceil((max(v) - min(v) + 2 * OPEN_WATER_MARGIN_M) / world.chart_cell_m) for v in (xs, ys)))
    return Chart.open_water(
        min_xy_m=(min(xs) - OPEN_WATER_MARGIN_M, min(ys) - OPEN_WATER_MARGIN_M),
        max_xy_m=(max(xs) + OPEN_WATER_MARGIN_M, max(ys) + OPEN_WATER_MARGIN_M),
        cell_m=world.chart_cell_m, geo=world.origin,
    )


def _check_on_water(path: Path, chart: Chart, vessels, mission, obstacles) -> None:
    named = [(f"vessels[{i}].xy_m", v.xy_m) for i, v in enumerate(vessels)]
    named += [(f"mission.waypoints_xy_m[{i}]", p) for i, p in enumerate(mission.waypoints_xy_m)]
    for key, xy in named:
        where = f"({xy[0]:g}, {xy[1]:g}) m"
        if not chart.contains(xy):
            x_min, x_max, y_min, y_max = chart.extent_xy_m
            raise ScenarioError(path, key, f"{where} is off the chart, which spans x {x_min:g}..{x_max:g} m, "
                                           f"y {y_min:g}..{y_max:g} m")
        if chart.is_land(xy):
            raise ScenarioError(path, key, f"{where} is on land")
    for i, o in enumerate(obstacles):
        if not chart.contains(o.xy_m):
            raise ScenarioError(path, f"obstacles[{i}].xy_m", f"({o.xy_m[0]:g}, {o.xy_m[1]:g}) m is off the chart")
