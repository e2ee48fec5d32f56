"""The simulator's link to the autopilots: MAVLink 2 over UDP, HIL style, in lockstep.

One :class:`~autopilot.mavlink.link.MavEndpoint` (sysid 250, compid 1) bound at
``FleetPorts(port_base).sim_hil``. Every autopilot sends HEARTBEAT and HIL_ACTUATOR_CONTROLS
there from its own socket; the simulator learns each vessel's address from the source of its
datagrams. The address a vessel's first message came from is its link's; messages claiming
that sysid from another address are counted (``foreign_address_messages``) and dropped, so a
stranger's HEARTBEAT cannot move the link nor its controls steer the hull. The one exception is
a restarted process (:func:`may_move_link`): once the vessel is ``dead`` by the reply-timeout
rule below (``dead_after_misses`` replies missed in a row), a message from a new address moves
its link there and it rejoins.

Start: the simulator holds at t = 0, re-sending the initial frames about every
``hold_resend_s`` (wall) to the vessels it knows, until every vessel of the scenario has sent a
HEARTBEAT or ``start_timeout_s`` passes (then it starts with those it has; the others join when
they first send anything); with ``hold_until_released`` (``--hold``) it holds on until a ground
station releases it (:mod:`sim.lockstep_hold`), so the mission starts at t = 0 in every run.

The radio (:class:`sim.radio.Radio`, the ``[radio]`` table; without it the ideal link): what a
vessel sends here that is not in :data:`autopilot.mavlink.hil.SIMULATOR_MESSAGES` goes on the air
as its frame's bytes (its signature and all), stamped with the world's time (the step whose
replies are awaited); a step's deliveries go at the head of the vessel's frame datagram. The
ground truth overhears the leader's formation shape among them
(:func:`sim.formation_shape.overhear_shape`: its slot errors are to the slots of that shape).

Each step k, at t_k = k * step_s:

1. run the radio to t_k (``radio.step``), then send each vessel with a known address its radio
   deliveries, OBSTACLE_DISTANCE at t_k, then HIL_STATE_QUATERNION at t_k, encoded with
   :mod:`autopilot.mavlink.hil`, all in one datagram (one system call and one wake-up per vessel)
   and in that order, so an autopilot that answers the state already holds the scan of the same
   instant and what the others said before it;
2. wait until every *live* vessel has answered with HIL_ACTUATOR_CONTROLS whose ``time_usec`` is
   ``time_usec_of(t_k)``, at most ``reply_timeout_s`` of wall time (a vessel that sends hold
   notices for t_k while it plans is waited for as long as they keep coming, at most
   ``hold_max_s``: :mod:`sim.lockstep_hold`; their controls are not applied). A vessel that misses keeps
   its last controls and is counted late (a stderr line and a ``late`` event); after
   ``dead_after_misses`` misses in a row it is no longer waited for (``dead``), so one dead
   process never freezes the fleet, and its hull goes on under neutral controls (rudder 0,
   throttle 0), not its last ones. A dead vessel still gets every frame, and is live again
   (``rejoin``) as soon as it answers the frame of the moment or, being dead, speaks from a new
   address (a restarted process); a process that only sends heartbeats, or whose answers always come a
   step late, is not waited for again. With no live vessel at all,
   steps go no faster than real time, so a stopped fleet does not race ahead;
3. integrate the world to t_{k+1}; its collisions and clearances are checked, and its
   trajectory rows written, right after its frames are sent (while the autopilots work).

``speedup`` paces steps to that many times the wall clock (if the processes fall behind by more
than half a second the schedule restarts from now instead of bursting); ``None`` (``max``) goes
as fast as the replies come. Controls stamped with another ``time_usec`` are counted and
dropped (``wrong_time_controls`` in the summary, split by vessel into ``stale_controls``, an
earlier step's stamp, and ``future_controls``, a stamp never sent); datagrams that are not
MAVLink (the endpoint counts them) and messages from a sysid that is not in the scenario are
counted and dropped.

Outputs in ``out_dir``: ``trajectory.csv`` (every ``record_interval_s`` of simulation time from
t = 0, and the final instant on a clean stop),
``sim-events.jsonl`` (start, missing, join, late, dead, rejoin, collision, stop) and, on a clean
stop, ``sim-summary.json`` (with ``timing``: where the stepping's wall time went, the simulator's
own work against its wait for the replies, each vessel's reply latency; and ``link``: the
endpoint's datagram, byte and message counters).
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.hil import SIM_COMPID, SIM_SYSID, SIMULATOR_MESSAGES, decode_actuators, is_hold_notice, time_usec_of
from autopilot.mavlink.link import Address, MavEndpoint
from autopilot.mavlink.signing import wall_clock_setup
from autopilot.mavlink.modes import mode_name
from autopilot.ports import FleetPorts
from sim.lockstep_frames import send_frames
from sim.lockstep_hold import mission_over, release_answer
from sim.lockstep_links import VesselLink, may_move_link
from sim.lockstep_timing import StepTiming
from sim.formation_shape import overhear_shape
from sim.radio import Radio
from sim.world import EventLog, TrajectoryWriter, World


@dataclass(frozen=True, kw_only=True)
class LockstepParams:
    """How the simulator steps and talks; times are wall-clock seconds unless named sim."""

    port_base: int = 0
    #: steps paced to this many times real time; None: as fast as the replies come ("max")
    speedup: float | None = None
    #: stop after this much simulation time, s; None: run until stopped
    duration_s: float | None = None
    #: longest hold at t = 0 waiting for every vessel's first HEARTBEAT, s
    start_timeout_s: float = 30.0
    #: longest wait for a step's replies, s
    reply_timeout_s: float = 1.0
    #: consecutive missed replies after which a vessel is no longer waited for
    dead_after_misses: int = 3
    #: re-send period of the initial frames while holding at t = 0, s
    hold_resend_s: float = 0.5
    #: interval of trajectory.csv rows, s of simulation time (rounded to whole steps)
    record_interval_s: float = 1.0
    #: interval of the progress line on stderr, s
    progress_interval_s: float = 5.0
    #: the fleet's MAVLink signing key (32 bytes; None: unsigned): the HIL link signs with it
    #: and takes only what is signed with it (autopilot.mavlink.signing)
    signing_key: bytes | None = field(default=None, repr=False)
    #: after the start hold, hold on at t = 0 until a ground station releases it (``--hold``)
    hold_until_released: bool = False
    #: at ``duration_s``, or when the leader holds at its last waypoint (sim.lockstep_hold), record
    #: the final instant and hold there until stopped (``--hold-at-end``: the run ends on the same
    #: step in every run, not when the launcher's signal comes)
    hold_at_end: bool = False
    #: longest a vessel's hold notices keep one step waiting, s (> the vessel's PLAN_TIMEOUT_S, 300 s)
    hold_max_s: float = 330.0

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"{name} must be {what}, got {getattr(self, name)!r}")

        check("port_base", 0 <= self.port_base <= 50_000, "in [0, 50000]")
        check("speedup", self.speedup is None or (math.isfinite(self.speedup) and self.speedup > 0), "> 0 or max")
        check("duration_s", self.duration_s is None or (math.isfinite(self.duration_s) and self.duration_s > 0), "> 0")
        check("start_timeout_s", math.isfinite(self.start_timeout_s) and self.start_timeout_s >= 0, ">= 0")
        check("reply_timeout_s", math.isfinite(self.reply_timeout_s) and self.reply_timeout_s > 0, "> 0")
        check("dead_after_misses", self.dead_after_misses >= 1, ">= 1")
        check("hold_resend_s", self.hold_resend_s > 0, "> 0")
        check("record_interval_s", math.isfinite(self.record_interval_s) and self.record_interval_s > 0, "> 0")
        check("progress_interval_s", self.progress_interval_s > 0, "> 0")
        check("hold_max_s", math.isfinite(self.hold_max_s) and self.hold_max_s > 0, "> 0")


class LockstepSimulator:
    """Runs a :class:`~sim.world.World` against the fleet's autopilot processes; see the
    module's docstring for the protocol. Use :meth:`run` once."""

    def __init__(self, world: World, *, params: LockstepParams, out_dir: Path, log: TextIO | None = None) -> None:
        self.world = world
        self.params = params
        self.out_dir = out_dir
        self._log_file = log if log is not None else sys.stderr
        self.links = {s: VesselLink(sysid=s) for s in world.sysids}
        self.unknown_sysid_messages = 0
        self.stopped_by = "signal"
        self._endpoint: MavEndpoint | None = None
        self._events: EventLog | None = None
        self._awaited_usec = 0
        self._waiting: set[int] = set()
        #: vessels whose answer to the awaited frame was taken (the first answer counts)
        self._answered_now: set[int] = set()
        #: the t = 0 frames of the hold, sent again as step 0 (a reply to either is the same)
        self._hold_frames: tuple | None = None
        self._last_recorded_step = -1
        self._answered: asyncio.Event | None = None
        self._heard_new: asyncio.Event | None = None
        self._record_every_steps = max(1, round(params.record_interval_s / world.step_s))
        self._wall0 = time.monotonic()
        self._stepping_wall0: float | None = None
        self._pace_wall0 = 0.0
        self._pace_t0_s = 0.0
        self.timing = StepTiming()
        self._sent_at = 0.0
        self.radio = Radio(world.scenario.radio, sysids=world.sysids)
        #: the start hold released by a ground station (hold_until_released)
        self._released = False

    # -- life cycle ---------------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> dict[str, Any]:
        """Bind, hold, step until ``stop`` is set or ``duration_s`` is reached; write the
        summary and return it. Raises OSError if the port cannot be bound."""
        ports = FleetPorts(port_base=self.params.port_base)
        self._answered = asyncio.Event()
        self._heard_new = asyncio.Event()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._endpoint = await MavEndpoint.open(
            sysid=SIM_SYSID, compid=SIM_COMPID, local_addr=(ports.host, ports.sim_hil),
            on_message=self._on_message, name="sim", signing=wall_clock_setup(self.params.signing_key),
        )
        trajectory = TrajectoryWriter(self.out_dir / "trajectory.csv")
        self._events = EventLog(self.out_dir / "sim-events.jsonl")
        try:
            self._log(f"listening on {ports.host}:{ports.sim_hil}; scenario {self.world.scenario.name!r}, "
                      f"vessels {', '.join(map(str, self.world.sysids))}, step {self.world.step_s:g} s, "
                      f"speedup {self.params.speedup or 'max'}; out {self.out_dir}")
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._step_loop(stop, trajectory), name="sim step loop")
                tg.create_task(self._progress_loop(stop), name="sim progress")
        finally:
            trajectory.close()
            self._endpoint.close()
            try:
                async with asyncio.timeout(2.0):
                    await self._endpoint.wait_closed()
            except TimeoutError:
                self._log("the UDP endpoint did not close within 2 s")
        summary = self.summary()
        self._event({"kind": "stop", "t_s": round(self.world.time_s, 6), "by": self.stopped_by})
        self._events.close()
        (self.out_dir / "sim-summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        self._log(f"stopped ({self.stopped_by}) at t={summary['sim_time_s']:.1f} s after {summary['steps']} steps, "
                  f"{summary['realtime_factor']:.1f}x real time; {len(self.world.collisions)} collision(s)")
        return summary

    def summary(self) -> dict[str, Any]:
        """The run so far, as ``sim-summary.json`` has it (``null`` for an infinite distance)."""
        wall_s = time.monotonic() - (self._stepping_wall0 or time.monotonic())
        sim_s = self.world.time_s

        def finite(v: float) -> float | None:
            return round(v, 3) if math.isfinite(v) else None

        return {
            "scenario": self.world.scenario.name,
            "steps": self.world.steps,
            "step_s": self.world.step_s,
            "sim_time_s": round(sim_s, 6),
            "wall_time_s": round(wall_s, 3),
            "realtime_factor": round(sim_s / wall_s, 3) if wall_s > 0 else None,
            "hold_wall_time_s": round((self._stepping_wall0 or time.monotonic()) - self._wall0, 3),
            "stopped_by": self.stopped_by,
            "vessels": list(self.world.sysids),
            "counters": {
                "invalid_datagrams": self._endpoint.stats.invalid_datagrams if self._endpoint else 0,
                "unknown_sysid_messages": self.unknown_sysid_messages,
                "wrong_time_controls": sum(link.future_controls + link.stale_controls
                                           for link in self.links.values()),
                "late_replies": {str(s): link.late_replies for s, link in self.links.items()},
                "stale_controls": {str(s): link.stale_controls for s, link in self.links.items()},
                "future_controls": {str(s): link.future_controls for s, link in self.links.items()},
                "foreign_address_messages": {str(s): link.foreign_address_messages for s, link in self.links.items()},
                "hold_notices": {str(s): link.holds.notices for s, link in self.links.items()},
                "held_steps": {str(s): link.holds.held_steps for s, link in self.links.items()},
                "shape_refused": self.world.shape_refused,
            },
            "collisions": [{"sysid": c.sysid, "with": c.with_, "t_s": round(c.t_s, 6)} for c in self.world.collisions],
            "min_obstacle_clearance_m": finite(self.world.min_obstacle_clearance_m),
            "min_vessel_separation_m": finite(self.world.min_vessel_separation_m),
            "min_land_clearance_m": finite(self.world.min_land_clearance_m),
            "record_interval_s": self._record_every_steps * self.world.step_s,
            "timing": self.timing.as_dict(),
            "link": self._endpoint.stats.as_dict() if self._endpoint else None,
            "radio": self.radio.stats(),
        }

    # -- stepping -----------------------------------------------------------------------------
    async def _step_loop(self, stop: asyncio.Event, trajectory: TrajectoryWriter) -> None:
        try:
            await self._hold(stop)
            self._stepping_wall0 = self._pace_wall0 = time.monotonic()
            self._pace_t0_s = self.world.time_s
            while not stop.is_set():
                if self.params.duration_s is not None and self.world.time_s >= self.params.duration_s - 1e-9:
                    self.stopped_by = "duration"
                    break
                if self.params.hold_at_end and mission_over(self.world, self.links):
                    self.stopped_by = "mission"
                    break
                await self._step_once(trajectory)
            for c in self.world.check_contacts():  # the final state, on a clean stop
                self._collision(c)
            if self._last_recorded_step != self.world.steps:
                self._record(trajectory, self.world.nav_states())
            if self.params.hold_at_end and self.stopped_by in ("duration", "mission"):
                self._event({"kind": "end", "t_s": round(self.world.time_s, 6)})
                self._log(f"holding at the end, t={self.world.time_s:.1f} s, until stopped")
                await stop.wait()
        finally:
            stop.set()

    async def _hold(self, stop: asyncio.Event) -> None:
        """Hold at t = 0 until every vessel has sent a HEARTBEAT or the start timeout passes,
        and, with ``hold_until_released``, until a ground station releases it."""
        self._event({"kind": "start", "t_s": 0.0, "vessels": list(self.world.sysids)})
        for c in self.world.initial_collisions():
            self._collision(c)
        deadline = time.monotonic() + self.params.start_timeout_s
        scans = self.world.scan_ranges_m()
        navs = self.world.nav_states()
        self._hold_frames = (scans, navs)
        self._awaited_usec = time_usec_of(self.world.time_s)
        gave_up_waiting = False  # on the missing vessels' heartbeats
        while not stop.is_set():
            missing = [s for s, link in self.links.items() if not link.heartbeat_seen]
            now = time.monotonic()
            if missing and not gave_up_waiting and now >= deadline:
                gave_up_waiting = True
                self._log(f"starting without vessel(s) {', '.join(map(str, missing))}: no HEARTBEAT within "
                          f"{self.params.start_timeout_s:g} s (they join when they first send)")
                self._event({"kind": "missing", "t_s": 0.0, "sysids": missing})
            waiting = missing and not gave_up_waiting
            if not waiting and (self._released or not self.params.hold_until_released):
                return
            send_frames(self._endpoint, self.world, self.links, scans, navs)
            self._heard_new.clear()
            try:
                async with asyncio.timeout(min(self.params.hold_resend_s, deadline - now) if waiting
                                           else self.params.hold_resend_s):
                    await self._heard_new.wait()
            except TimeoutError:
                pass

    async def _step_once(self, trajectory: TrajectoryWriter) -> None:
        """One step: the frames of this instant out first, then (while the autopilots work on
        them) its collisions, clearances and trajectory rows, then the replies, then the world
        to the next instant."""
        world = self.world
        t_s = world.time_s
        live = {s for s, link in self.links.items() if link.live}
        marks = [(time.perf_counter(), time.thread_time())]  # after each phase of STEP_PHASES
        await self._pace(t_s, speedup=self.params.speedup if live else min(self.params.speedup or 1.0, 1.0))
        marks.append((time.perf_counter(), time.thread_time()))
        if world.steps == 0 and self._hold_frames is not None:
            scans, navs = self._hold_frames  # step 0 is the frame the hold was repeating
        else:
            scans, navs = world.scan_ranges_m(), world.nav_states()
        deliveries = self.radio.step(t_s, {s: nav.xy_m for s, nav in navs.items()})
        marks.append((time.perf_counter(), time.thread_time()))
        if time_usec_of(t_s) != self._awaited_usec:
            self._answered_now = set()
        self._awaited_usec = time_usec_of(t_s)
        self._waiting = live - self._answered_now
        self._answered.clear()
        send_frames(self._endpoint, self.world, self.links, scans, navs, deliveries=deliveries,
                    skip=self._answered_now)
        self._sent_at = time.perf_counter()
        marks.append((self._sent_at, time.thread_time()))
        for c in world.check_contacts():
            self._collision(c)
        if world.steps % self._record_every_steps == 0:
            self._record(trajectory, navs)
        marks.append((time.perf_counter(), time.thread_time()))
        if self._waiting:
            await self._wait_replies(t_s)
        else:
            await asyncio.sleep(0)  # let datagrams and signals in
        self._waiting = set()
        marks.append((time.perf_counter(), time.thread_time()))
        world.advance()
        marks.append((time.perf_counter(), time.thread_time()))
        self.timing.add_step(marks)

    async def _wait_replies(self, t_s: float) -> None:
        """Until every vessel waited for has answered; one that is silent for ``reply_timeout_s``
        is late, unless its hold notices for this step keep coming (:mod:`sim.lockstep_hold`)."""
        params = self.params
        while self._waiting:
            try:
                async with asyncio.timeout(params.reply_timeout_s):
                    await self._answered.wait()
                return
            except TimeoutError:
                now = time.monotonic()
                holding = {s for s in self._waiting if self.links[s].holds.holding(
                    self._awaited_usec, now, quiet_max_s=params.reply_timeout_s, hold_max_s=params.hold_max_s)}
                late = sorted(self._waiting - holding)
                if late:
                    self._missed(late, t_s)
                self._waiting = holding

    def _record(self, trajectory: TrajectoryWriter, navs) -> None:
        trajectory.write(self.world.trajectory_rows({s: link.mode for s, link in self.links.items()}, navs))
        self._last_recorded_step = self.world.steps

    async def _pace(self, t_s: float, *, speedup: float | None) -> None:
        if speedup is None:
            return
        now = time.monotonic()
        delay = self._pace_wall0 + (t_s - self._pace_t0_s) / speedup - now
        if delay < -0.5:  # fell behind: start the schedule again from here, no burst
            self._pace_wall0, self._pace_t0_s = now, t_s
        elif delay > 0:
            await asyncio.sleep(delay)

    def _missed(self, sysids: list[int], t_s: float) -> None:
        for s in sysids:
            link = self.links[s]
            link.consecutive_misses += 1
            link.late_replies += 1
            self._event({"kind": "late", "sysid": s, "t_s": round(t_s, 6), "in_a_row": link.consecutive_misses})
            if link.consecutive_misses >= self.params.dead_after_misses and not link.dead:
                link.dead = True
                self.world.set_controls(s, rudder=0.0, throttle=0.0)  # a dead autopilot steers nothing
                self._event({"kind": "dead", "sysid": s, "t_s": round(t_s, 6)})
                self._log(f"vessel {s} dead at t={t_s:.1f} s: {link.consecutive_misses} replies missed in a row; "
                          "no longer waited for (it rejoins when it answers)")
            else:
                self._log(f"vessel {s} late at t={t_s:.1f} s: no reply within {self.params.reply_timeout_s:g} s "
                          f"({link.consecutive_misses} in a row); it keeps its last controls")

    def _collision(self, c) -> None:
        self._event(c.as_event())
        self._log(f"COLLISION at t={c.t_s:.1f} s: vessel {c.sysid} with {c.with_}")

    async def _progress_loop(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            try:
                async with asyncio.timeout(self.params.progress_interval_s):
                    await stop.wait()
            except TimeoutError:
                s = self.summary()
                live = sum(link.live for link in self.links.values())
                late = sum(link.late_replies for link in self.links.values())
                rtf = s["realtime_factor"]
                self._log(f"t={s['sim_time_s']:.1f} s, {s['steps']} steps, "
                          f"{'holding' if self._stepping_wall0 is None else f'{rtf or 0:.1f}x real time'}, "
                          f"{live}/{len(self.links)} live, {late} late, {len(self.world.collisions)} collision(s)")

    # -- receiving ----------------------------------------------------------------------------
    def _on_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        mtype = msg.get_type()
        link = self.links.get(msg.get_srcSystem())
        if link is None:
            if mtype == "COMMAND_LONG":  # a ground station's (the release of the start hold)
                self._on_command(msg, addr)
                return
            self.unknown_sysid_messages += 1
            return
        t_s = round(self.world.time_s, 6)
        if not may_move_link(link, addr):
            link.foreign_address_messages += 1
            return
        if link.addr != addr:
            first = link.addr is None
            link.addr = addr
            if first:
                if self._stepping_wall0 is not None:
                    self._event({"kind": "join", "sysid": link.sysid, "t_s": t_s})
                    self._log(f"vessel {link.sysid} joined at t={t_s:.1f} s from {addr[0]}:{addr[1]}")
            else:
                self._log(f"vessel {link.sysid} now speaks from {addr[0]}:{addr[1]}")
                self._rejoin(link, t_s)
        if mtype not in SIMULATOR_MESSAGES:  # for the other vessels: on the air, at the world's time
            self.radio.transmit(link.sysid, msg.get_msgbuf(), t_s=self.world.time_s)
            overhear_shape(self.world, link.sysid, msg)  # the leader's formation shape: the ground truth's slots
        elif mtype == "HEARTBEAT":
            if msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
                link.mode = mode_name(msg.custom_mode)
                link.was_auto = link.was_auto or link.mode == "AUTO"
            if not link.heartbeat_seen:
                link.heartbeat_seen = True
                self._heard_new.set()
        elif mtype == "HIL_ACTUATOR_CONTROLS":
            if is_hold_notice(msg):  # it plans: wait for it, apply nothing
                if msg.time_usec == self._awaited_usec:
                    link.holds.notice(msg.time_usec, time.monotonic())
                return
            if msg.time_usec != self._awaited_usec:
                if msg.time_usec < self._awaited_usec:  # an earlier step's: late, or a repeat
                    link.stale_controls += 1
                else:
                    link.future_controls += 1
                return
            if link.sysid in self._answered_now:
                return  # a repeat answer to a frame we repeated (the hold's t = 0): the first counts
            self._answered_now.add(link.sysid)
            self._rejoin(link, t_s)  # a dead vessel answering the frame of the moment is live again
            rudder, throttle = decode_actuators(msg)
            self.world.set_controls(link.sysid, rudder=rudder, throttle=throttle)
            link.consecutive_misses = 0
            if link.sysid in self._waiting:
                self.timing.reply(link.sysid, time.perf_counter() - self._sent_at)
                self._waiting.discard(link.sysid)
                if not self._waiting:
                    self.timing.last_to_answer[link.sysid] = self.timing.last_to_answer.get(link.sysid, 0) + 1
                    self._answered.set()

    def _on_command(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        answer = release_answer(msg)
        if answer is None:
            return
        release, ack = answer
        self._endpoint.send(ack, addr)
        if release and not self._released:
            self._released = True
            self._heard_new.set()
            self._event({"kind": "released", "t_s": round(self.world.time_s, 6), "by": msg.get_srcSystem()})
            self._log(f"released by system {msg.get_srcSystem()} at t={self.world.time_s:.1f} s")

    def _rejoin(self, link: VesselLink, t_s: float) -> None:
        if link.dead:
            link.dead = False
            link.consecutive_misses = 0
            self._event({"kind": "rejoin", "sysid": link.sysid, "t_s": t_s})
            self._log(f"vessel {link.sysid} rejoined at t={t_s:.1f} s")

    # -- output -------------------------------------------------------------------------------
    def _event(self, event: dict[str, Any]) -> None:
        if self._events is not None:
            self._events.write(event)

    def _log(self, text: str) -> None:
        print(f"sim: {text}", file=self._log_file, flush=True)
