"""The vessel autopilot process: the asyncio adapter of one :class:`autopilot.vessel.core.VesselCore`.

The core does everything the vessel decides (see :mod:`autopilot.vessel.core`); this module owns
what the core must not touch: three :class:`~autopilot.mavlink.link.MavEndpoint` sockets, the
tlog, the clock (``time.monotonic()`` as ``now``), the planner's worker thread, signals and the
task group.

- **simulator link** (ephemeral port -> ``ports.sim_hil``): To.SIMULATOR, and with
  ``peer_link="sim"`` (the default) the ``Link.PEER`` transmits too (To.FLEET and PeerId
  alike, one transmission each: the simulator's radio is a broadcast medium and a PeerId
  message is addressed by its own target_system; and replies to what the radio brought, whose
  address is the simulator's; a reply to what came to the peer port goes back there). Everything one core output sends on this
  socket goes in ONE datagram, in order (:meth:`MavEndpoint.send_together`), so the lockstep
  answer and what was sent with it reach the simulator together, stamped with one step. A
  message that arrives here from a sysid other than the simulator's (the radio's deliveries,
  ahead of each step's frames) goes to the core as ``Link.PEER`` (its address: the simulator's).
- **ground-station link** (bound to ``ports.vessel_gcs(sysid)``, recorded in the tlog):
  replies to the address they answer; To.GROUND_STATIONS to ``ports.gcs_output`` and every
  address heard lately (the core's list), each message encoded once.
- **peer link** (bound to ``ports.vessel_peer(sysid)``): what arrives here is ``Link.PEER``
  (tests, a wired link); with ``peer_link="udp"`` Link.PEER also goes out here, as before the
  radio: To.FLEET to every other vessel's peer port (encoded once), PeerId(s) to
  ``ports.vessel_peer(s)``, replies to the address they answer.

The named loops of the task group: ``receive`` (the endpoints' lifetime; their callbacks hand
each message to the core and send what it returns at once, so the lockstep answer leaves in
the same callback), ``timer`` (sleeps until the core's next timer, at most
:data:`TIMER_MAX_SLEEP_S` so new deadlines are seen, and flushes the tlog), ``planner`` (the
core's plan jobs in a worker thread, each within :data:`PLAN_TIMEOUT_S`) and ``shutdown``
(SIGINT/SIGTERM). Signing: the links open signed when the core has a key (each its own link id,
:data:`LINK_IDS`), and take a new key (or none) the moment the core's output says so
(``CoreOutput.signing``, before that output's messages go out); the timer loop tells the core
the links' signing timestamps, which it persists. Cancellation closes every socket and flushes the tlog. A bug raised in the
core (in a callback or a loop) is printed with its traceback and stops the process with status 1
(never swallowed). The core's log lines go to stderr as ``vessel N: ...``.
"""

from __future__ import annotations

import asyncio
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.hil import SIM_SYSID
from autopilot.mavlink.link import Address, MavEndpoint, TlogWriter
from autopilot.mavlink.signing import SigningSetup, signing_timestamp
from autopilot.ports import PEER_LINKS, FleetPorts
from autopilot.scenario import Scenario
from autopilot.vessel.core import CoreOutput, Link, PeerId, PlanJob, To, VesselCore, plan_route
from autopilot.vessel.link_signing import LINK_IDS, SigningChange, VesselSigning
from autopilot.vessel.persist import StateDir
from autopilot.vessel.signing_store import SigningStore

__all__ = ["PLAN_TIMEOUT_S", "VesselOptions", "VesselProcess", "default_state_dir", "plan_route", "run_vessel"]

#: The longest a route may take to plan before the vessel gives up and holds (wall s).
PLAN_TIMEOUT_S = 300.0
#: The timer loop's longest sleep (wall s): a deadline set meanwhile is seen this late at most.
TIMER_MAX_SLEEP_S = 0.1
#: The tlog is flushed this often (wall s).
TLOG_FLUSH_S = 1.0
EXIT_OK = 0
EXIT_BUG = 1


@dataclass(frozen=True, kw_only=True)
class VesselOptions:
    scenario: Scenario
    sysid: int
    ports: FleetPorts
    state_dir: Path
    tlog_path: Path | None = None
    fleet_id: int = 0  # reported in AUTOPILOT_VERSION's uid (the launcher's fleet identity)
    resume: bool = True  # resume the state directory's flight record (False: a new flight)
    #: the fleet's signing key (SHA-256 of its passphrase); None: the stored one, if any
    signing_key: bytes | None = field(default=None, repr=False)
    #: where Link.PEER goes (:data:`PEER_LINKS`): "sim", the simulator's radio; "udp", the peer ports
    peer_link: str = PEER_LINKS[0]

    def __post_init__(self) -> None:
        if self.peer_link not in PEER_LINKS:
            raise ValueError(f"peer_link must be one of {', '.join(PEER_LINKS)}, got {self.peer_link!r}")


def default_state_dir(scenario: Scenario, *, sysid: int, port_base: int) -> Path:
    """``runs/state/<scenario name>-p<port_base>/vessel-<sysid>`` under the working directory."""
    return Path("runs") / "state" / f"{scenario.name}-p{port_base}" / f"vessel-{sysid}"


class VesselProcess:
    """One vessel: build with options, then ``await run()`` (returns the exit status)."""

    def __init__(self, options: VesselOptions) -> None:
        self.options = options
        self.sysid = options.sysid
        self.ports = ports = options.ports
        self.core = VesselCore(scenario=options.scenario, sysid=self.sysid, store=StateDir.opened(options.state_dir),
                               ground_stations=[(ports.host, ports.gcs_output)], fleet_id=options.fleet_id,
                               resume=options.resume,
                               signing=VesselSigning(store=SigningStore(path=options.state_dir),
                                                     start_key=options.signing_key,
                                                     wall_timestamp=signing_timestamp(time.time())))
        self._fleet: list[Address] = [(ports.host, ports.vessel_peer(s)) for s in sorted(self.core.peer_sysids)]
        self._stop = asyncio.Event()
        self._exit_status = EXIT_OK
        self._plan_queue: asyncio.Queue[PlanJob] = asyncio.Queue()
        self._tlog: TlogWriter | None = None
        self._sim: MavEndpoint | None = None
        self._gcs: MavEndpoint | None = None
        self._peer: MavEndpoint | None = None
        #: messages that came before every socket was open and the core had started: handed to
        #: the core, in order, right after its start (none is lost, none is answered early)
        self._early: list[tuple[Link, mavlink.MAVLink_message, Address]] | None = []

    # ==========================================================================================
    # The process
    # ==========================================================================================
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        loop.set_exception_handler(self._on_loop_error)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._stop.set)
        if self.options.tlog_path is not None:
            self._tlog = TlogWriter(self.options.tlog_path)
        host, ports = self.ports.host, self.ports
        signing = self.core.signing.links_change(time.monotonic())  # open signed: nothing unsigned gets in
        try:
            self._gcs = await MavEndpoint.open(sysid=self.sysid, local_addr=(host, ports.vessel_gcs(self.sysid)),
                                               on_message=self._on_gcs_message, tlog=self._tlog, name="gcs",
                                               signing=_setup(signing, Link.GCS))
            self._peer = await MavEndpoint.open(sysid=self.sysid, local_addr=(host, ports.vessel_peer(self.sysid)),
                                                on_message=self._on_peer_message, name="peer",
                                                signing=_setup(signing, Link.PEER))
            self._sim = await MavEndpoint.open(sysid=self.sysid, remote_addr=(host, ports.sim_hil),
                                               on_message=self._on_sim_message, name="sim",
                                               signing=_setup(signing, Link.SIM))
            self._dispatch(self.core.start(time.monotonic()))
            early, self._early = self._early or [], None
            for link, msg, addr in early:
                self._dispatch(self.core.receive(link, msg, addr, time.monotonic()))
            try:
                async with asyncio.TaskGroup() as tg:
                    loops = [
                        tg.create_task(self._receive_loop(), name="receive"),
                        tg.create_task(self._timer_loop(), name="timer"),
                        tg.create_task(self._planner_loop(), name="planner"),
                    ]
                    tg.create_task(self._shutdown_loop(loops), name="shutdown")
            except* Exception as group:  # a bug in a loop: the traceback, status 1
                for exc in group.exceptions:
                    print(f"vessel {self.sysid}: internal error:", file=sys.stderr)
                    traceback.print_exception(exc, file=sys.stderr)
                self._exit_status = EXIT_BUG
        finally:
            await self._close()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        return self._exit_status

    def _endpoints(self) -> list[MavEndpoint]:
        return [ep for ep in (self._sim, self._gcs, self._peer) if ep is not None]

    async def _close(self) -> None:
        endpoints = self._endpoints()
        for ep in endpoints:
            ep.close()
        for ep in endpoints:
            try:
                async with asyncio.timeout(2.0):
                    await ep.wait_closed()
            except TimeoutError:
                print(f"vessel {self.sysid}: socket {ep.name} did not close in 2 s", file=sys.stderr)
        if self._tlog is not None:
            self._tlog.close()

    def _on_loop_error(self, loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        exc = context.get("exception")
        print(f"vessel {self.sysid}: internal error: {context.get('message')}", file=sys.stderr)
        if exc is not None:
            traceback.print_exception(exc, file=sys.stderr)
        self._exit_status = EXIT_BUG
        self._stop.set()

    async def _shutdown_loop(self, loops: list[asyncio.Task]) -> None:
        """On SIGINT/SIGTERM (or an internal error) cancel every loop: the task group then
        ends normally and ``run`` closes the sockets."""
        await self._stop.wait()
        for task in loops:
            task.cancel()

    async def _receive_loop(self) -> None:
        """The endpoints' callbacks do the receiving; this task lives as long as they do."""
        # shielded: cancelling this task must not cancel the endpoints' own "closed" futures
        await asyncio.gather(*(asyncio.shield(ep.wait_closed()) for ep in (self._sim, self._gcs, self._peer)
                               if ep is not None))
        raise RuntimeError("a socket closed while the vessel was running")

    async def _timer_loop(self) -> None:
        next_flush_s = time.monotonic() + TLOG_FLUSH_S
        while True:
            now = time.monotonic()
            if self.core.signing.key is not None:
                self.core.signing.observe_timestamp(max(ep.signing_timestamp for ep in self._endpoints()), now)
            deadline = self.core.next_timer()
            delay = TIMER_MAX_SLEEP_S if deadline is None else min(TIMER_MAX_SLEEP_S, deadline - now)
            if delay > 0.0:
                await asyncio.sleep(delay)
                now = time.monotonic()
            self._dispatch(self.core.handle_timer(now))
            if self._tlog is not None and now >= next_flush_s:
                next_flush_s = now + TLOG_FLUSH_S
                self._tlog.flush()
            if delay <= 0.0:
                await asyncio.sleep(0)  # let the callbacks in even if a timer is always due

    async def _planner_loop(self) -> None:
        """The core's plan jobs, one at a time, in a worker thread (so heartbeats and the
        lockstep go on), each given up after PLAN_TIMEOUT_S."""
        loop = asyncio.get_running_loop()
        while True:
            job = await self._plan_queue.get()
            route = error = None
            try:
                async with asyncio.timeout(PLAN_TIMEOUT_S):
                    route = await loop.run_in_executor(None, job.run)
            except TimeoutError:
                error = TimeoutError(f"planner took over {PLAN_TIMEOUT_S:.0f} s")
            except (ValueError, RuntimeError, ArithmeticError) as exc:  # the planner's refusals
                error = exc
            self._dispatch(self.core.plan_finished(job, route=route, error=error, now=time.monotonic()))

    # ==========================================================================================
    # The links: messages in, the core's output out
    # ==========================================================================================
    def _on_sim_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        # the radio's deliveries come on the simulator socket, from the other vessels' sysids
        self._receive(Link.SIM if msg.get_srcSystem() == SIM_SYSID else Link.PEER, msg, addr)

    def _on_gcs_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        self._receive(Link.GCS, msg, addr)

    def _on_peer_message(self, msg: mavlink.MAVLink_message, addr: Address) -> None:
        self._receive(Link.PEER, msg, addr)

    def _receive(self, link: Link, msg: mavlink.MAVLink_message, addr: Address) -> None:
        if self._early is not None:  # a socket opened before the others: wait for the start
            self._early.append((link, msg, addr))
            return
        self._dispatch(self.core.receive(link, msg, addr, time.monotonic()))

    def _dispatch(self, out: CoreOutput) -> None:
        """Send the core's transmits in order (what goes on the simulator socket in one
        datagram), log its lines, queue its plan jobs."""
        sim, gcs, peer = self._sim, self._gcs, self._peer
        assert sim is not None and gcs is not None and peer is not None
        if out.signing is not None:
            for link, ep in ((Link.SIM, sim), (Link.GCS, gcs), (Link.PEER, peer)):
                ep.set_signing(_setup(out.signing, link))
        on_sim: list[mavlink.MAVLink_message] = []
        peer_on_sim = self.options.peer_link == "sim"
        sim_addr = (self.ports.host, self.ports.sim_hil)
        for t in out.transmits:
            to = t.to
            # on the radio: the fleet, one peer, or a reply to what the radio brought (a reply to
            # what came to the peer port, a wired link, goes back there)
            if to is To.SIMULATOR or (peer_on_sim and t.link is Link.PEER and (
                    to is To.FLEET or type(to) is PeerId or to == sim_addr)):
                on_sim.append(t.message)
            elif to is To.GROUND_STATIONS:
                gcs.send_to_all(t.message, self.core.ground_stations.addresses)
            elif to is To.FLEET:
                peer.send_to_all(t.message, self._fleet)
            elif type(to) is PeerId:
                peer.send(t.message, (self.ports.host, self.ports.vessel_peer(to.sysid)))
            else:
                (sim if t.link is Link.SIM else gcs if t.link is Link.GCS else peer).send(t.message, to)
        if on_sim:
            sim.send_together(on_sim)
        if out.log_lines:
            for line in out.log_lines:
                print(f"vessel {self.sysid}: {line}", file=sys.stderr, flush=True)
        for job in out.plan_jobs:
            self._plan_queue.put_nowait(job)


def _setup(change: SigningChange | None, link: Link) -> SigningSetup | None:
    """A link's signing from the core's change (None: unsigned)."""
    if change is None or change.key is None:
        return None
    return SigningSetup(key=change.key, link_id=LINK_IDS[link], initial_timestamp=change.timestamp)


async def run_vessel(options: VesselOptions) -> int:
    return await VesselProcess(options).run()
