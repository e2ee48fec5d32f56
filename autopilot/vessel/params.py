"""The vessel's tunable parameters: a typed table (name, unit, range, default, description) and
the immutable set of values in force.

Names follow MAVLink's rule (at most 16 characters, upper case) so that ``PARAM_SET`` and
every ground station can address them. Values are SI (metres, seconds, m/s, radians) and are
checked when they are set, never inside the control loops: :meth:`Params.with_values` checks
each value against its range (and integrality) and then the cross-parameter rules of
:func:`_check_combination`, raising :class:`ParamError` with one line naming the parameter.

Where values come from, later wins (see :func:`params_for_vessel`):

1. the defaults of :data:`PARAM_TABLE`;
2. the scenario's mission (``cruise_speed_kn`` -> ``CRUISE_SPEED``, ``acceptance_radius_m`` ->
   ``WP_RADIUS``) and the formation's ``spacing_m`` is not a parameter;
3. the scenario's ``[params]`` table (validated here: a bad name or value is a ScenarioError);
4. values a ground station set with ``PARAM_SET``, persisted in the state directory.

The formation, avoidance and peer parameters (``FORM_*``, ``APF_*``, ``PEER_*``) are what a
ground station tunes of the formation laws (issue 5): each law's frozen dataclass is built from
the values in force (``FormationGains.from_params``, ``ApfParams.from_params``,
``PeerRepulsionParams.from_params``). Each law's dataclass owns the defaults of its fields (as
ArduPilot's ``var_info`` belongs to the class it configures): a row bound to a law field
(:data:`LAW_PARAMS`) takes its default from that field, so it is written in one place. Every
combination is checked by building those dataclasses: a value they refuse is refused here,
with the parameter named.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from types import MappingProxyType

from autopilot.formation.apf import APF_PARAM_NAMES, PEER_PARAM_NAMES, ApfParams, PeerRepulsionParams
from autopilot.formation.consensus import FORMATION_PARAM_NAMES, FormationGains
from autopilot.formation.lost_leader import LOST_LEADER_PARAM_NAMES, LostLeaderParams
from autopilot.formation.shape_schedule import SHAPE_PARAM_NAMES, ShapeParams
from autopilot.scenario import Scenario, ScenarioError
from autopilot.units import KNOT_MPS
from autopilot.vessel.backoff import BACKOFF_PARAM_NAMES, Backoff
from autopilot.vessel.relay import RELAY_PARAM_NAMES, RelayParams

#: MAVLink's limit on a parameter name (PARAM_SET.param_id is char[16]).
PARAM_NAME_MAX_CHARS = 16


class ParamError(ValueError):
    """A parameter value that cannot be used; ``str()`` is one line naming the parameter."""


@dataclass(frozen=True, kw_only=True)
class ParamSpec:
    """One row of the parameter table. ``min_value``/``max_value`` are inclusive."""

    name: str
    unit: str
    min_value: float
    max_value: float
    default: float
    description: str
    integer: bool = False

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= PARAM_NAME_MAX_CHARS) or self.name != self.name.upper():
            raise ValueError(f"parameter name {self.name!r} must be 1-16 upper-case characters")
        if not self.min_value <= self.default <= self.max_value:
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min_value}, {self.max_value}]")

    def check(self, value: float) -> float:
        """The value as stored (float; integral for integer parameters), or ParamError."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{self.name}: must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{self.name}: must be finite, got {value}")
        if self.integer and value != round(value):
            raise ParamError(f"{self.name}: must be an integer, got {value:g}")
        if not self.min_value <= value <= self.max_value:
            raise ParamError(f"{self.name}: {value:g} {self.unit} is outside "
                             f"[{self.min_value:g}, {self.max_value:g}] {self.unit}")
        return value


#: The formation laws (and the route's backoff and the relay) configured by parameters: each
#: one's frozen dataclass and its map of field -> parameter name (its ``from_params`` builds it
#: from the values in force).
LAW_PARAMS: tuple[tuple[type, Mapping[str, str]], ...] = (
    (FormationGains, FORMATION_PARAM_NAMES),
    (ApfParams, APF_PARAM_NAMES),
    (PeerRepulsionParams, PEER_PARAM_NAMES),
    (Backoff, BACKOFF_PARAM_NAMES),
    (RelayParams, RELAY_PARAM_NAMES),
    (LostLeaderParams, LOST_LEADER_PARAM_NAMES),
    (ShapeParams, SHAPE_PARAM_NAMES),
)


def _law_defaults() -> Mapping[str, float]:
    """Parameter name -> the default of the law field it is built into (a parameter that feeds
    two laws, FORM_SPD_MAX, needs both fields' defaults equal)."""
    out: dict[str, float] = {}
    for law, names in LAW_PARAMS:
        defaults = {f.name: f.default for f in fields(law)}
        for field_name, param in names.items():
            if defaults[field_name] is MISSING:
                raise TypeError(f"{law.__name__}.{field_name} has no default for {param}")
            value = float(defaults[field_name])
            if out.setdefault(param, value) != value:
                raise ValueError(f"{param}: the laws' defaults differ ({out[param]!r} and "
                                 f"{law.__name__}.{field_name} = {value!r})")
    return MappingProxyType(out)


_LAW_DEFAULT = _law_defaults()

#: The vessel's top speed through the water at full throttle, m/s (25 kn, the simulator's
#: small fast vessel of issue 3).
DEFAULT_SPEED_MAX_MPS = 25.0 * KNOT_MPS

PARAM_TABLE: tuple[ParamSpec, ...] = (
    # -- navigation --------------------------------------------------------------------------
    ParamSpec(name="CRUISE_SPEED", unit="m/s", min_value=0.5, max_value=20.0, default=15.0 * KNOT_MPS,
              description="speed through the water in AUTO and RTL (the scenario's cruise_speed_kn)"),
    ParamSpec(name="SPD_MAX", unit="m/s", min_value=1.0, max_value=30.0, default=DEFAULT_SPEED_MAX_MPS,
              description="speed at full throttle: throttle feed-forward is speed / SPD_MAX"),
    ParamSpec(name="WP_RADIUS", unit="m", min_value=1.0, max_value=1000.0, default=50.0,
              description="a mission waypoint is reached within this distance (acceptance_radius_m)"),
    ParamSpec(name="LOS_LOOKAHEAD_M", unit="m", min_value=5.0, max_value=2000.0, default=80.0,
              description="LOS lookahead distance Delta along the path (Fossen 2021, sec. 12.4)"),
    ParamSpec(name="HOLD_RADIUS", unit="m", min_value=1.0, max_value=1000.0, default=40.0,
              description="HOLD keeps station: drift free inside this radius, steer back outside"),
    ParamSpec(name="HOLD_SPEED", unit="m/s", min_value=0.1, max_value=10.0, default=2.0,
              description="speed when steering back to the station in HOLD"),
    ParamSpec(name="CHART_MARGIN_M", unit="m", min_value=0.0, max_value=2000.0, default=100.0,
              description="heading out of the chart this close to its edge switches to HOLD"),
    # -- heading and speed controllers -------------------------------------------------------
    ParamSpec(name="HDG_P", unit="1/rad", min_value=0.0, max_value=50.0, default=3.0,
              description="heading PID: rudder per radian of heading error"),
    ParamSpec(name="HDG_I", unit="1/(rad s)", min_value=0.0, max_value=10.0, default=0.02,
              description="heading PID: rudder per radian-second of integrated error"),
    ParamSpec(name="HDG_D", unit="s/rad", min_value=0.0, max_value=100.0, default=8.0,
              description="heading PID: rudder per rad/s of yaw rate (derivative on measurement)"),
    ParamSpec(name="HDG_IMAX", unit="1", min_value=0.0, max_value=1.0, default=0.2,
              description="heading PID: limit of the integral term, rudder units"),
    ParamSpec(name="SPD_P", unit="s/m", min_value=0.0, max_value=10.0, default=0.2,
              description="speed PI: throttle per m/s of speed error"),
    ParamSpec(name="SPD_I", unit="1/m", min_value=0.0, max_value=10.0, default=0.05,
              description="speed PI: throttle per metre of integrated speed error"),
    ParamSpec(name="SPD_IMAX", unit="1", min_value=0.0, max_value=1.0, default=0.3,
              description="speed PI: limit of the integral term, throttle units"),
    # -- formation (issue 5): FormationGains's fields and defaults ----------------------------
    ParamSpec(name="FORM_K", unit="1/s", min_value=1e-4, max_value=1.0, default=_LAW_DEFAULT["FORM_K"],
              description="consensus gain k of the formation law (paper eq. 23): the slot error "
                          "decays at k per unit in-degree, 1/s"),
    ParamSpec(name="FORM_SPD_MAX", unit="m/s", min_value=0.5, max_value=30.0, default=_LAW_DEFAULT["FORM_SPD_MAX"],
              description="bound on a follower's commanded speed in FOLLOW and avoidance, m/s"),
    ParamSpec(name="FORM_TURN_TAU", unit="s", min_value=0.1, max_value=60.0, default=2.0,
              description="time constant of the low-pass filter on the leader's estimated rate of "
                          "turn (fed forward as the slots' rate, eta_i'), s"),
    ParamSpec(name="FORM_PACE", unit="1/km", min_value=0.0, max_value=10.0, default=0.0,
              description="leader's pace: it gives up this fraction of its cruise speed per km of "
                          "its worst follower's slot error beyond the tolerance; 0 = off"),
    ParamSpec(name="FORM_PACE_MIN", unit="1", min_value=0.1, max_value=1.0, default=0.5,
              description="the leader's pace never drops below this fraction of CRUISE_SPEED"),
    # -- the formation in confined water (issue 13): ShapeParams's fields and defaults ------
    ParamSpec(name="FORM_ADAPT", unit="1", min_value=0, max_value=1, default=_LAW_DEFAULT["FORM_ADAPT"], integer=True,
              description="1: the leader adapts the formation's shape (scale, column) to the water; "
                          "0: the open-water V everywhere"),
    ParamSpec(name="FORM_SCL_MIN", unit="1", min_value=0.2, max_value=1.0, default=_LAW_DEFAULT["FORM_SCL_MIN"],
              description="s_min: the least scale of the V before the formation becomes a column"),
    ParamSpec(name="FORM_LAND_SAFE", unit="m", min_value=0.0, max_value=500.0,
              default=_LAW_DEFAULT["FORM_LAND_SAFE"],
              description="every slot (its centre) at least this far from land and from found "
                          "obstacles' edges, m"),
    ParamSpec(name="FORM_LOOKAHEAD", unit="s", min_value=0.0, max_value=1200.0,
              default=_LAW_DEFAULT["FORM_LOOKAHEAD"],
              description="the shape is reached this long before the leader is where it is needed "
                          "(the followers' settling margin, beyond the morph time), s"),
    ParamSpec(name="FORM_SLOT_SPD", unit="m/s", min_value=0.1, max_value=5.0, default=_LAW_DEFAULT["FORM_SLOT_SPD"],
              description="while the shape changes no slot moves faster than this relative to the "
                          "leader, m/s (< FORM_SPD_MAX - CRUISE_SPEED)"),
    # -- improved APF (issue 5): ApfParams's fields and defaults ------------------------------
    ParamSpec(name="APF_K_ATT", unit="1/s", min_value=1e-4, max_value=10.0, default=_LAW_DEFAULT["APF_K_ATT"],
              description="APF attraction gain k toward the slot (paper eq. 24-25): m/s per m, 1/s"),
    ParamSpec(name="APF_BETA", unit="m^4/s", min_value=1.0, max_value=1e9, default=_LAW_DEFAULT["APF_BETA"],
              description="APF repulsion gain beta (paper eq. 26-27), m^4/s"),
    ParamSpec(name="APF_RHO0", unit="m", min_value=10.0, max_value=5000.0, default=_LAW_DEFAULT["APF_RHO0"],
              description="APF influence distance rho0 from an obstacle's edge (the sensing range), m"),
    ParamSpec(name="APF_MARGIN", unit="m", min_value=0.0, max_value=1000.0, default=_LAW_DEFAULT["APF_MARGIN"],
              description="APF repulsion pole this far outside an obstacle's edge, m"),
    ParamSpec(name="APF_VBETA", unit="m^4/s", min_value=1.0, max_value=1e9, default=_LAW_DEFAULT["APF_VBETA"],
              description="virtual obstacle repulsion gain beta' (paper eq. 29-31), m^4/s"),
    ParamSpec(name="APF_VRHO0", unit="m", min_value=1.0, max_value=5000.0, default=_LAW_DEFAULT["APF_VRHO0"],
              description="virtual obstacle influence distance rho0', m"),
    ParamSpec(name="APF_VOFFSET", unit="m", min_value=1.0, max_value=1000.0, default=_LAW_DEFAULT["APF_VOFFSET"],
              description="a virtual obstacle is set this far abeam of the vessel, m"),
    ParamSpec(name="APF_VMAX", unit="count", min_value=0, max_value=50, default=_LAW_DEFAULT["APF_VMAX"], integer=True,
              description="most virtual obstacles per avoidance episode (0: the plain APF)"),
    ParamSpec(name="APF_STALL_S", unit="s", min_value=1.0, max_value=600.0, default=_LAW_DEFAULT["APF_STALL_S"],
              description="no APF_STALL_M of progress for this long is a local minimum; also the "
                          "least time between two virtual obstacles, s"),
    ParamSpec(name="APF_STALL_M", unit="m", min_value=1.0, max_value=1000.0, default=_LAW_DEFAULT["APF_STALL_M"],
              description="progress that counts against a local minimum, m"),
    ParamSpec(name="APF_EXIT_S", unit="s", min_value=0.1, max_value=600.0, default=_LAW_DEFAULT["APF_EXIT_S"],
              description="leave avoidance after nothing has been in range for this long, s"),
    ParamSpec(name="APF_SPD_MIN", unit="m/s", min_value=0.1, max_value=10.0, default=_LAW_DEFAULT["APF_SPD_MIN"],
              description="least commanded speed in avoidance (keeps steerage), m/s"),
    # -- peers (issue 5): PeerRepulsionParams's fields and defaults (PEER_MASK_M: the lookout's)
    ParamSpec(name="PEER_SAFE_DIST", unit="m", min_value=0.0, max_value=2000.0, default=_LAW_DEFAULT["PEER_SAFE_DIST"],
              description="safety distance between vessels (centre to centre): the peer repulsion's "
                          "pole, eq. 27 with rho = distance - this, m"),
    ParamSpec(name="PEER_REP_DIST", unit="m", min_value=1.0, max_value=2000.0, default=_LAW_DEFAULT["PEER_REP_DIST"],
              description="peers closer than this (centre to centre) repel each other, m"),
    ParamSpec(name="PEER_BETA", unit="m^4/s", min_value=1.0, max_value=1e9, default=_LAW_DEFAULT["PEER_BETA"],
              description="peer repulsion gain (eq. 27 between vessels), m^4/s"),
    ParamSpec(name="PEER_MASK_M", unit="m", min_value=0.0, max_value=500.0, default=30.0,
              description="range-sensor returns this close to a fresh peer's predicted position "
                          "are that peer, not an obstacle, m"),
    # -- the leader's re-planning (issue 5 item 7) -------------------------------------------
    ParamSpec(name="RPL_DIST", unit="m", min_value=0.0, max_value=5000.0, default=100.0,
              description="the leader re-plans when its route passes this close to the edge of an "
                          "obstacle its sensor found; 0 = never, m"),
    ParamSpec(name="RPL_MARGIN", unit="m", min_value=0.0, max_value=1000.0, default=50.0,
              description="a found obstacle goes on the leader's chart as land of its sensed "
                          "extent plus this, m"),
    # -- the leader's route over the radio and the relay (issue 12): Backoff's and RelayParams's
    ParamSpec(name="RTE_RETRY_S", unit="s", min_value=0.5, max_value=600.0, default=_LAW_DEFAULT["RTE_RETRY_S"],
              description="the leader pushes its route to a follower again this long after a failed "
                          "attempt, doubling with each failure in a row, s (vessel clock)"),
    ParamSpec(name="RTE_RETRY_MAX_S", unit="s", min_value=0.5, max_value=3600.0,
              default=_LAW_DEFAULT["RTE_RETRY_MAX_S"],
              description="cap of the route push's backoff, s (>= RTE_RETRY_S)"),
    ParamSpec(name="RLY_HOPS", unit="count", min_value=0, max_value=8, default=_LAW_DEFAULT["RLY_HOPS"], integer=True,
              description="relay hops the leader's traffic may make through followers (TUNNEL); 0 = relay off"),
    ParamSpec(name="RLY_STATE_S", unit="s", min_value=0.1, max_value=60.0, default=_LAW_DEFAULT["RLY_STATE_S"],
              description="least time between two relayed GLOBAL_POSITION_INT of the leader, s (vessel clock)"),
    ParamSpec(name="RLY_RATE_BPS", unit="bit/s", min_value=1500.0, max_value=1e6,
              default=_LAW_DEFAULT["RLY_RATE_BPS"],
              description="the relay's bandwidth bound (a token bucket of one second), bit/s"),
    # -- timeouts and failsafes --------------------------------------------------------------
    ParamSpec(name="SIM_TIMEOUT_S", unit="s", min_value=0.2, max_value=60.0, default=3.0,
              description="no simulator state for this long (wall clock): neutral controls"),
    ParamSpec(name="GCS_TIMEOUT_S", unit="s", min_value=1.0, max_value=600.0, default=5.0,
              description="ground station unheard this long (wall clock): GCS failsafe"),
    ParamSpec(name="PEER_TIMEOUT_S", unit="s", min_value=0.2, max_value=60.0, default=3.0,
              description="a peer unheard this long (vessel clock) is stale"),
    ParamSpec(name="FS_GCS_ACTION", unit="enum", min_value=0, max_value=1, default=0, integer=True,
              description="GCS failsafe: 0 carry on with the mission, 1 HOLD"),
    # -- the lost-leader failsafe (issue 12): LostLeaderParams's fields and defaults ----------
    ParamSpec(name="FS_LDR_TIMEOUT", unit="s", min_value=1.0, max_value=600.0, default=_LAW_DEFAULT["FS_LDR_TIMEOUT"],
              description="lost-leader failsafe: the leader's state older than this (vessel clock, from "
                          "its stamp) is lost: FS_LDR_ACTION, s"),
    ParamSpec(name="FS_LDR_ACTION", unit="enum", min_value=0, max_value=2, default=_LAW_DEFAULT["FS_LDR_ACTION"],
              integer=True,
              description="lost-leader failsafe: 0 carry on along the leader's last route at its last "
                          "speed (FOLLOW), 1 HOLD, 2 RTL; back to FOLLOW when it is heard again"),
    ParamSpec(name="SYSID_MYGCS", unit="sysid", min_value=1, max_value=255, default=255, integer=True,
              description="the ground station's system id: commands come from it or from the ground side's "
                          "245-255, others are DENIED (ArduPilot's SYSID_MYGCS)"),
)

PARAM_SPECS: Mapping[str, ParamSpec] = MappingProxyType({p.name: p for p in PARAM_TABLE})


def _check_combination(values: Mapping[str, float]) -> None:
    """Rules between parameters (raise ParamError naming the first parameter involved)."""
    speed_max = values["SPD_MAX"]
    for name in ("CRUISE_SPEED", "FORM_SPD_MAX", "HOLD_SPEED"):
        if values[name] > speed_max:
            raise ParamError(f"{name}: {values[name]:g} m/s exceeds SPD_MAX = {speed_max:g} m/s")
    if values["FORM_SPD_MAX"] < values["CRUISE_SPEED"]:
        raise ParamError(f"FORM_SPD_MAX: {values['FORM_SPD_MAX']:g} m/s is below CRUISE_SPEED = "
                         f"{values['CRUISE_SPEED']:g} m/s: followers could never catch up")
    if values["APF_VRHO0"] > values["APF_RHO0"]:
        raise ParamError(f"APF_VRHO0: {values['APF_VRHO0']:g} m exceeds APF_RHO0 = {values['APF_RHO0']:g} m")
    for law, names in LAW_PARAMS:
        try:
            law.from_params(values)
        except ValueError as exc:
            raise ParamError(_named(str(exc), names)) from None
    if values["FORM_SLOT_SPD"] >= values["FORM_SPD_MAX"] - values["CRUISE_SPEED"]:
        raise ParamError(f"FORM_SLOT_SPD: {values['FORM_SLOT_SPD']:g} m/s is not below FORM_SPD_MAX - CRUISE_SPEED "
                         f"= {values['FORM_SPD_MAX'] - values['CRUISE_SPEED']:g} m/s: followers could not keep up "
                         f"with their moving slots")


def _named(message: str, names: Mapping[str, str]) -> str:
    """A law's ValueError in the parameters' words: its field names replaced by the parameter
    names, the first one mentioned in front (``APF_VOFFSET: APF_VOFFSET (150) must be ...``)."""
    found = sorted((message.find(f), f) for f in names if f in message)
    for _, f in sorted(found, key=lambda pair: -len(pair[1])):
        message = message.replace(f, names[f])
    return f"{names[found[0][1]]}: {message}" if found else message


@dataclass(frozen=True, kw_only=True)
class Params:
    """The values in force, by name; immutable, always valid. Build with :meth:`defaults` and
    :meth:`with_values`."""

    values: Mapping[str, float] = field(default_factory=lambda: MappingProxyType(
        {p.name: float(p.default) for p in PARAM_TABLE}))

    def __post_init__(self) -> None:
        if set(self.values) != set(PARAM_SPECS):
            missing = sorted(set(PARAM_SPECS) - set(self.values)) or sorted(set(self.values) - set(PARAM_SPECS))
            raise ParamError(f"{missing[0]}: parameter set incomplete or unknown")
        for name, value in self.values.items():
            PARAM_SPECS[name].check(value)
        _check_combination(self.values)
        object.__setattr__(self, "values", MappingProxyType(dict(self.values)))

    @classmethod
    def defaults(cls) -> "Params":
        return cls()

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def with_values(self, changes: Mapping[str, float]) -> "Params":
        """A copy with ``changes`` applied, all checked together; raises ParamError (an
        unknown name, a value out of range, a broken combination)."""
        merged = dict(self.values)
        for name, value in changes.items():
            spec = PARAM_SPECS.get(name)
            if spec is None:
                raise ParamError(f"{name}: no such parameter")
            merged[name] = spec.check(value)
        return Params(values=merged)

    def index_of(self, name: str) -> int:
        return _INDEX[name]


_INDEX: Mapping[str, int] = MappingProxyType({p.name: i for i, p in enumerate(PARAM_TABLE)})


def params_for_vessel(scenario: Scenario, *, overrides: Mapping[str, float] | None = None) -> Params:
    """Defaults, then the scenario's mission and ``[params]``, then persisted ``overrides``.

    A bad scenario value raises :class:`ScenarioError` naming the scenario key; bad persisted
    overrides raise :class:`ParamError` (the caller decides what to do with a damaged file)."""
    base = {"CRUISE_SPEED": scenario.mission.cruise_speed_mps, "WP_RADIUS": scenario.mission.acceptance_radius_m}
    try:
        params = Params.defaults().with_values(base)
    except ParamError as exc:
        raise ScenarioError(scenario.path, "mission", str(exc)) from None
    try:
        params = params.with_values(dict(scenario.params))
    except ParamError as exc:
        name = str(exc).split(":", 1)[0]
        raise ScenarioError(scenario.path, f"params.{name}", str(exc).split(": ", 1)[-1]) from None
    if overrides:
        params = params.with_values(overrides)
    return params


def slot_land_safe_m(params: Mapping[str, float]) -> float | None:
    """How far from land the followers keep their slots (FORM_LAND_SAFE, m), or None when they
    do not adapt to the water (FORM_ADAPT = 0): what the simulator's ground truth measures the
    slot errors against (:class:`sim.world.World`'s ``slot_land_safe_m``)."""
    return float(params["FORM_LAND_SAFE"]) if params["FORM_ADAPT"] else None
