"""The vessel's telemetry streams: which messages go to the ground stations and to the fleet,
how often on the vessel's clock, and to which ground-station addresses.

Streams: HEARTBEAT 1 Hz, SYS_STATUS 1 Hz, GLOBAL_POSITION_INT 5 Hz, ATTITUDE 5 Hz, VFR_HUD 2 Hz,
MISSION_CURRENT 1 Hz; a follower in FOLLOW also NAMED_VALUE_FLOAT ``SLOT_ERR`` (its distance from
its slot, metres) at 1 Hz. The clock is simulation time while the simulator runs (so rates
scale with the simulator's speed-up) and wall time otherwise; :class:`StreamSchedule` is told
which and restarts its deadlines when it changes. The peer stream (this vessel's
GLOBAL_POSITION_INT to every other vessel) runs at :data:`PEER_PERIOD_S` of simulation time.

Ground stations (:class:`GroundStations`): the fixed addresses the adapter gives (the launcher's
ground-station port), plus every address heard in the last :data:`GCS_ADDRESS_TTL_S`, at most
:data:`MAX_HEARD_GROUND_STATIONS` of them (the least recently heard is dropped first, so a flood
of spoofed sources cannot make the vessel send to an unbounded list).

The messages themselves are built by :mod:`autopilot.mavlink.telemetry` and
:mod:`autopilot.mavlink.position` from the vessel's SI state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink import telemetry
from autopilot.mavlink.hil import time_usec_of
from autopilot.mavlink.link import Address
from autopilot.mavlink.modes import Mode, base_mode_flags, system_status
from autopilot.mavlink.position import global_position_int
from autopilot.state import NavState
from autopilot.vessel.output import CoreOutput, Link, To

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore

#: stream -> period in seconds of the vessel's clock
STREAM_PERIODS_S = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "GLOBAL_POSITION_INT": 0.2,
    "ATTITUDE": 0.2,
    "VFR_HUD": 0.5,
    "MISSION_CURRENT": 1.0,
    "SLOT_ERR": 1.0,  # a follower's NAMED_VALUE_FLOAT "SLOT_ERR" (its slot error, metres)
}
#: The peer link's own stream: this vessel's GLOBAL_POSITION_INT to the other vessels (>= 5 Hz).
PEER_PERIOD_S = 0.2
#: A ground-station address keeps receiving telemetry this long after it last spoke (host s).
GCS_ADDRESS_TTL_S = 30.0
#: Most heard ground-station addresses kept at once (the fixed ones come on top).
MAX_HEARD_GROUND_STATIONS = 8
#: MAV_CMD_REQUEST_MESSAGE: the message ids this vessel sends on request, by stream name.
REQUESTABLE = {0: "HEARTBEAT", 1: "SYS_STATUS", 33: "GLOBAL_POSITION_INT", 30: "ATTITUDE", 74: "VFR_HUD",
               42: "MISSION_CURRENT", 242: "HOME_POSITION", 148: "AUTOPILOT_VERSION"}


@dataclass(kw_only=True)
class StreamSchedule:
    """Deadlines per stream on one clock; :meth:`due` returns the streams to send now.

    Deadlines are whole microseconds of the clock (the HIL ``time_usec``'s unit): the simulator's
    steps are t_k = k * step_s stamped in microseconds, so with a period that is a multiple of the
    step every deadline falls exactly on a step. (In float seconds, t + 0.2 is sometimes a
    rounding error above the step 0.2 s later, and the stream skipped a step.)"""

    periods_s: dict[str, float] = field(default_factory=lambda: dict(STREAM_PERIODS_S))
    clock: str = "wall"  # "wall" or "sim"
    _next_us: dict[str, int] = field(default_factory=dict)

    def use_clock(self, clock: str) -> None:
        """Switch clocks (sim <-> wall): every stream is due at once on the new one."""
        if clock != self.clock:
            self.clock = clock
            self._next_us.clear()

    def next_due_s(self) -> float:
        """The earliest deadline on the schedule's clock (-inf: a stream is due at once)."""
        if len(self._next_us) < len(self.periods_s):
            return float("-inf")
        return min(self._next_us.values()) * 1e-6

    def due(self, now_s: float) -> list[str]:
        now_us = time_usec_of(now_s)
        out = []
        for name, period_s in self.periods_s.items():
            period_us = time_usec_of(period_s)
            nxt = self._next_us.get(name)
            # due from the deadline's own float on (a HIL time_usec * 1e-6 equals it exactly; nothing
            # is due before the time next_due_s says, as the vessel's next_timer promises)
            if nxt is None or now_s >= nxt * 1e-6 or now_us < nxt - 2 * period_us:  # (clock went back: restart)
                out.append(name)
                # keep the grid (no drift) unless far behind
                self._next_us[name] = now_us + period_us if nxt is None or now_us - nxt > period_us \
                    else nxt + period_us
        return out


class GroundStations:
    """Where telemetry goes: the fixed addresses and those heard within ``ttl_s``, at most
    ``max_heard`` heard ones (least recently heard out first). :attr:`addresses` is kept sorted
    and current (a cheap read on the hot path)."""

    def __init__(self, fixed: Sequence[Address] = (), *, ttl_s: float = GCS_ADDRESS_TTL_S,
                 max_heard: int = MAX_HEARD_GROUND_STATIONS) -> None:
        self._fixed = frozenset(fixed)
        #: heard address -> when, in the order last heard (oldest first)
        self._heard_s: dict[Address, float] = {}
        self.ttl_s = ttl_s
        self.max_heard = max_heard
        self.addresses: list[Address] = sorted(self._fixed)

    def heard(self, addr: Address, now: float) -> None:
        if addr in self._fixed:
            return
        new = self._heard_s.pop(addr, None) is None
        self._heard_s[addr] = now  # re-inserted last: the dict's order is least recently heard first
        if new:
            while len(self._heard_s) > self.max_heard:
                del self._heard_s[next(iter(self._heard_s))]
            self._refresh()

    def next_timer(self) -> float | None:
        """When the oldest heard address expires (None: none heard)."""
        return next(iter(self._heard_s.values())) + self.ttl_s if self._heard_s else None

    def expire(self, now: float) -> None:
        old = [a for a, t in self._heard_s.items() if now >= t + self.ttl_s]
        for addr in old:
            del self._heard_s[addr]
        if old:
            self._refresh()

    def _refresh(self) -> None:
        self.addresses = sorted(self._fixed.union(self._heard_s))


class Telemetry:
    """The vessel's streams, built from the core's state (read only) on demand or when due."""

    def __init__(self, core: "VesselCore") -> None:
        self.core = core
        self.schedule = StreamSchedule()
        self.peer_schedule = StreamSchedule(periods_s={"GLOBAL_POSITION_INT": PEER_PERIOD_S}, clock="sim")

    # -- messages --------------------------------------------------------------------------------
    def heartbeat(self) -> mavlink.MAVLink_message:
        helm = self.core.helm
        return telemetry.heartbeat(custom_mode=int(helm.mode), base_mode=base_mode_flags(mode=helm.mode, armed=helm.armed),
                                   system_status=system_status(armed=helm.armed, failsafe=self.core.failsafes.sim_lost))

    def mission_current(self) -> mavlink.MAVLink_message:
        helm = self.core.helm
        n = len(helm.waypoints_xy_m)
        if n == 0:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif helm.mission_complete:
            state = mavlink.MISSION_STATE_COMPLETE
        elif helm.mode == Mode.AUTO:
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED if helm.current_seq <= 1 else mavlink.MISSION_STATE_PAUSED
        return telemetry.mission_current(seq=helm.current_seq, total=n, state=state, in_auto=helm.mode == Mode.AUTO)

    def home_position(self, now: float) -> mavlink.MAVLink_message:
        home_xy_m = self.core.helm.home_xy_m
        lat, lon = self.core.chart.latlon_of(home_xy_m)
        return telemetry.home_position(lat_deg=lat, lon_deg=lon, xy_m=home_xy_m, time_s=self.core.vessel_time_s(now))

    def message(self, name: str, *, time_s: float, now: float) -> mavlink.MAVLink_message | None:
        """Stream ``name``'s message now (None: nothing to say yet, e.g. no position)."""
        core = self.core
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "SYS_STATUS":
            return telemetry.sys_status(nav_healthy=core.failsafes.sim_live(now))
        if name == "MISSION_CURRENT":
            return self.mission_current()
        if name == "HOME_POSITION":
            return self.home_position(now)
        if name == "AUTOPILOT_VERSION":
            return telemetry.autopilot_version(sysid=core.sysid, uid=core.fleet_id)
        if name == "SLOT_ERR":
            error = core.pilot.slot_error_m
            return None if error is None else telemetry.named_value_float(
                name=telemetry.SLOT_ERROR_NAME, value=error, time_s=time_s)
        nav = core.nav
        if nav is None:
            return None
        if name == "GLOBAL_POSITION_INT":
            return global_position_int(nav, time_s=time_s)
        if name == "ATTITUDE":
            return telemetry.attitude(nav, time_s=time_s)
        if name == "VFR_HUD":
            return telemetry.vfr_hud(nav, throttle=core.throttle)
        return None

    # -- schedules -------------------------------------------------------------------------------
    def send_due(self, out: CoreOutput, *, clock: str, clock_s: float, time_s: float, now: float) -> None:
        """The streams due at ``clock_s`` of ``clock`` ("sim": simulation time, "wall": the
        host's ``now``) to every ground station, stamped with the vessel's clock ``time_s``."""
        self.schedule.use_clock(clock)
        for name in self.schedule.due(clock_s):
            msg = self.message(name, time_s=time_s, now=now)
            if msg is not None:
                out.send(Link.GCS, msg, To.GROUND_STATIONS)

    def send_peer_state(self, out: CoreOutput, nav: NavState) -> None:
        """This vessel's GLOBAL_POSITION_INT to the fleet every PEER_PERIOD_S of simulation time
        (the ground streams' schedule: on a grid of whole microseconds, so at step_s = 0.2 s every
        state goes out, at 0.1 s every second one)."""
        if self.core.peer_sysids and self.peer_schedule.due(nav.time_s):
            out.send(Link.PEER, global_position_int(nav, time_s=nav.time_s), To.FLEET)
