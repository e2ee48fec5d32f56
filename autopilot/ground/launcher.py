"""The launcher: the simulated fleet's processes, and a scenario flown through the ground station.

:class:`FleetProcesses` starts ``fleetpilot sim`` and one ``fleetpilot vessel`` per vessel of
the scenario (``sys.executable -m autopilot ...``), each in its own session and so its own
process group, with stdout and stderr to ``sim.log`` / ``vessel-<sysid>.log`` in the output
folder. :meth:`FleetProcesses.stop` ends them all: SIGTERM to each group, a bounded wait, then
SIGKILL; it is idempotent and also runs synchronously (:meth:`FleetProcesses.kill_now`) so an
error, Ctrl-C or SIGTERM anywhere leaves no orphan process and no bound port.

:func:`fly_scenario` is the mission, through the same ground-station code ``fleetpilot gcs``
uses (:mod:`autopilot.ground.station`): wait for every vessel's heartbeat on the ground-station output port
(bounded), wait until each knows its position, upload the scenario's mission to the leader, arm
every vessel, start (leader AUTO + MISSION_START, followers FOLLOW), then watch until the
mission ends (the leader reached its last waypoint and holds, and the simulator's ground truth
agrees: :mod:`autopilot.ground.ground_truth`), the scenario's ``time_limit_s`` of simulation time
passes (the vessels' ``time_boot_ms``), the wall-clock timeout passes, or a process dies for good
(a vessel process is restarted: :mod:`autopilot.ground.supervisor`).

:func:`run_fleet` puts the two together for ``fleetpilot run`` and writes the outputs
(:mod:`autopilot.ground.report`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from autopilot.ground.fleet_identity import check_fleet, format_fleet_id, new_fleet_id
from autopilot.ground.ground_truth import leader_at_goal
from autopilot.ground.held_start import held_end_reached, held_sim_args
from autopilot.ground.lifeline import child_environment
from autopilot.ground.supervisor import Supervisor
from autopilot.ports import FleetPorts
from autopilot.scenario import Scenario

#: How long every vessel has to send its first heartbeat after the processes start, wall s.
HEARTBEAT_TIMEOUT_S = 60.0
#: How long every vessel has to report a position (GLOBAL_POSITION_INT) after its heartbeat, wall s.
POSITION_TIMEOUT_S = 30.0
#: SIGTERM, then this long for the processes to write their files and exit, then SIGKILL, wall s.
STOP_GRACE_S = 10.0
#: Period of the watch loop, wall s.
WATCH_PERIOD_S = 0.2
#: Added to the scenario's time limit for the default wall-clock timeout of a run, wall s.
WALL_TIMEOUT_MARGIN_S = 120.0
#: The launcher's ground station reads the fleet's telemetry at most this often, wall s: at
#: ``--speedup max`` the vessels stream a few thousand datagrams a second, and a wake for each
#: costs a core's switch to this process (a message is at most this late, well inside every
#: timeout of the ground station: 1.5 s and more).
GCS_WAKE_INTERVAL_S = 0.02


class FleetError(Exception):
    """The fleet could not be started or flown; ``str()`` is one line."""


@dataclass(frozen=True, kw_only=True)
class Outcome:
    """How a flight ended: ``completed`` (the leader reached its last waypoint and holds) and
    why it ended, in words."""

    completed: bool
    reason: str


# ------------------------------------------------------------------------------------------------
# The processes
# ------------------------------------------------------------------------------------------------
@dataclass(kw_only=True)
class _Child:
    name: str
    popen: subprocess.Popen
    log: TextIO
    critical: bool = True  # the fleet cannot go on without it (the MQTT bridge is not)
    argv: list[str] = field(default_factory=list)  # how it was started (a restart starts it so again)


@dataclass(kw_only=True)
class FleetProcesses:
    """The simulator and vessel processes of one fleet. Start with :meth:`start`; always stop
    with :meth:`stop` (or :meth:`kill_now`) in a ``finally``."""

    scenario_path: Path
    scenario: Scenario
    ports: FleetPorts
    out_dir: Path
    speedup: str = "max"
    mqtt_url: str | None = None  # also start the MQTT bridge (autopilot.ground.bridge), not critical
    fleet_id: int = 0  # given to every vessel (--fleet-id), reported in its AUTOPILOT_VERSION (0: none)
    #: the fleet's signing passphrase (None: unsigned): handed to every child in its
    #: environment (FLEETPILOT_SIGNING_PASSPHRASE), never on a command line that ps shows
    signing_passphrase: str | None = field(default=None, repr=False)
    hold: bool = False  # start the simulator held (autopilot.ground.held_start; fly_scenario releases it)
    children: list[_Child] = field(default_factory=list)

    def state_dir(self, sysid: int) -> Path:
        return self.out_dir / "state" / f"vessel-{sysid}"

    def commands(self) -> list[tuple[str, list[str]]]:
        """(name, argv) of every process, the simulator first, the MQTT bridge (if any) last."""
        base = [sys.executable, "-m", "autopilot"]
        scenario = str(self.scenario_path)
        port_base = str(self.ports.port_base)
        cmds = [("sim", base + ["sim", scenario, "--port-base", port_base, "--speedup", self.speedup,
                                "--out", str(self.out_dir)] + (held_sim_args(self.scenario) if self.hold else []))]
        identity = ["--fleet-id", format_fleet_id(self.fleet_id)] if self.fleet_id else []
        for v in self.scenario.vessels:
            cmds.append((f"vessel-{v.sysid}", base + [
                "vessel", scenario, "--sysid", str(v.sysid), "--port-base", port_base,
                "--state-dir", str(self.state_dir(v.sysid))] + identity))
        if self.mqtt_url is not None:
            from autopilot.ground.bridge import bridge_command

            cmds.append(("bridge", bridge_command(
                mqtt_url=self.mqtt_url, scenario_path=self.scenario_path, port_base=self.ports.port_base,
                sim_events_path=self.out_dir / "sim-events.jsonl")))
        return cmds

    def start(self) -> None:
        """Start every process (each in a new session: its own process group, away from the
        terminal's Ctrl-C, which this launcher handles). Each dies with the launcher
        (:mod:`autopilot.ground.lifeline`). A new fleet resumes no earlier flight: the vessels'
        first start has ``--fresh`` (a reused folder's flight record is not resumed), a restart
        (:meth:`respawn`) has not."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        for name, argv in self.commands():
            fresh = ("--fresh",) if name.startswith("vessel-") else ()
            self.children.append(self._spawn(name, argv, log_mode="w", first_start_args=fresh))

    def respawn(self, child: _Child) -> None:
        """Start a process that ended again, with the same command (its log appended to)."""
        child.log.close()
        again = self._spawn(child.name, child.argv, log_mode="a")
        child.popen, child.log = again.popen, again.log

    def _spawn(self, name: str, argv: list[str], *, log_mode: str, first_start_args: tuple[str, ...] = ()) -> _Child:
        """One child, its environment ours with the fleet's passphrase (if any) and our pid (its lifeline)."""
        log = open(self.out_dir / f"{name}.log", log_mode, encoding="utf-8")
        try:
            popen = subprocess.Popen([*argv, *first_start_args], stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                     start_new_session=True,
                                     env=child_environment(signing_environment(self.signing_passphrase)))
        except BaseException:
            log.close()
            raise
        return _Child(name=name, popen=popen, log=log, critical=name != "bridge", argv=argv)

    @property
    def pids(self) -> list[int]:
        return [c.popen.pid for c in self.children]

    def exited(self) -> list[tuple[str, int]]:
        """(name, exit status) of every critical process that has ended (a dead MQTT bridge
        does not end the run: the shore loses its feed, the boats go on; bridge.log says why)."""
        return [(c.name, c.popen.returncode) for c in self.children
                if c.critical and c.popen.poll() is not None]

    def log_tail(self, name: str, *, lines: int = 3) -> str:
        """The last lines of a process's log, joined on one line."""
        try:
            text = (self.out_dir / f"{name}.log").read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:])

    def _signal_all(self, sig: int) -> None:
        for c in self.children:
            if c.popen.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(c.popen.pid, sig)  # the group: whatever the child started too

    async def stop(self, *, grace_s: float = STOP_GRACE_S) -> None:
        """SIGTERM every process group, wait up to ``grace_s`` for all, SIGKILL the rest."""
        self._signal_all(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(c.popen.poll() is None for c in self.children):
            await asyncio.sleep(0.05)
        self.kill_now()

    def kill_now(self) -> None:
        """SIGKILL whatever still runs and reap everything (synchronous: for ``finally``)."""
        self._signal_all(signal.SIGKILL)
        for c in self.children:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.popen.wait(timeout=5.0)
            # the group may hold grandchildren after the leader died
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(c.popen.pid, signal.SIGKILL)
            c.log.close()


def signing_environment(signing_passphrase: str | None) -> dict[str, str]:
    """The children's environment: ours, with the fleet's passphrase in
    FLEETPILOT_SIGNING_PASSPHRASE (or without that variable for an unsigned fleet)."""
    from autopilot.mavlink.signing import PASSPHRASE_ENV

    env = dict(os.environ)
    env.pop(PASSPHRASE_ENV, None)
    if signing_passphrase is not None:
        env[PASSPHRASE_ENV] = signing_passphrase
    return env


# ------------------------------------------------------------------------------------------------
# The flight
# ------------------------------------------------------------------------------------------------
async def wait_for_positions(gcs, sysids, *, timeout_s: float) -> None:
    """Until every vessel has reported a position (its simulator state has arrived)."""
    from autopilot.ground.station import VesselNotFound

    try:
        async with asyncio.timeout(timeout_s):
            while any(gcs.vessels[s].lat_deg is None for s in sysids):
                await asyncio.sleep(0.05)
    except TimeoutError:
        missing = [s for s in sysids if gcs.vessels[s].lat_deg is None]
        raise VesselNotFound(f"vessel(s) {', '.join(map(str, missing))} report no position "
                             f"after {timeout_s:g} s (is the simulator running?)") from None


async def fly_scenario(
    gcs,
    scenario: Scenario,
    *,
    processes: FleetProcesses | None = None,
    timeout_s: float,
    on_tick: Callable[[], None] | None = None,
    on_note: Callable[[str], None] | None = None,
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S,
    supervisor: Supervisor | None = None,
    fleet_id: int | None = None,
    trajectory_path: Path | None = None,
) -> Outcome:
    """Fly the scenario's mission with the fleet ``gcs`` talks to (see the module's docstring);
    ``on_tick`` is called every watch period (progress), ``on_note`` with each step's line.
    Raises :class:`autopilot.ground.station.GcsError` when a step is refused or unanswered and
    :class:`FleetError` when a process dies before the mission starts.

    With ``fleet_id``, nothing is sent to a fleet whose vessels do not all report it
    (:func:`autopilot.ground.fleet_identity.check_fleet`). With ``supervisor``, a vessel process
    that dies once the mission runs is restarted (:mod:`autopilot.ground.supervisor`) and not
    counted lost while it comes back. With ``trajectory_path`` (the simulator's
    ``trajectory.csv``), the mission is complete only when the simulator's ground truth agrees:
    the leader within ``acceptance_radius_m`` of the last waypoint
    (:mod:`autopilot.ground.ground_truth`)."""
    from autopilot.ground import station as ground
    from autopilot.ground.missionfile import scenario_mission

    note = on_note or (lambda text: None)
    sysids = [v.sysid for v in scenario.vessels]
    leader = scenario.leader.sysid
    followers = [v.sysid for v in scenario.followers]
    started = time.monotonic()

    async def watched(aw, what: str):
        """``aw``, but fail at once if a process dies meanwhile."""
        task = asyncio.ensure_future(aw)
        try:
            while not task.done():
                _check_processes(processes, what)
                await asyncio.wait({task}, timeout=WATCH_PERIOD_S)
            return task.result()
        finally:
            task.cancel()

    await watched(gcs.wait_for_vessels(sysids, timeout_s=heartbeat_timeout_s), "waiting for heartbeats")
    await watched(wait_for_positions(gcs, sysids, timeout_s=POSITION_TIMEOUT_S), "waiting for positions")
    note(f"fleet up: {len(sysids)} vessel(s) heard in {time.monotonic() - started:.1f} s")
    if fleet_id is not None:
        await watched(check_fleet(gcs, sysids, fleet_id=fleet_id), "checking the fleet's identity")
    mission = scenario_mission(scenario)
    await watched(gcs.upload_mission(leader, mission), "uploading the mission")
    note(f"mission of {len(mission)} items accepted by leader {leader}")
    await watched(ground.arm_all(gcs, sysids), "arming")
    await watched(ground.start_fleet(gcs, leader=leader, followers=followers), "starting")
    note(f"started: leader {leader} AUTO" + (f", followers {', '.join(map(str, followers))} FOLLOW"
                                             if followers else ""))
    if processes is not None and processes.hold:  # the simulator's first step comes now
        await watched(gcs.release_simulator((processes.ports.host, processes.ports.sim_hil)), "releasing the simulator")

    last_seq = len(mission) - 1
    goal_xy_m = tuple(scenario.mission.waypoints_xy_m[-1])
    doubted = False  # said once: the leader claims completion, the ground truth does not agree
    while True:
        if on_tick is not None:
            on_tick()
        lead = gcs.vessels.get(leader)
        if ground.mission_complete(lead, last_seq=last_seq):  # a claim: the ground truth must agree
            at_goal, distance_m = (True, None) if trajectory_path is None else leader_at_goal(
                trajectory_path, sysid=leader, goal_xy_m=goal_xy_m, radius_m=scenario.mission.acceptance_radius_m)
            if at_goal and held_end_reached(processes):
                return Outcome(completed=True, reason="mission complete: the leader reached its last waypoint")
            if not at_goal and not doubted:
                doubted = True
                where = "no position" if distance_m is None else f"the leader {distance_m:.0f} m from it"
                note(f"the leader reports the mission complete, but the simulator has {where}: watching on")
        sim_times = [v.time_s for v in gcs.vessels.values() if v.time_s is not None]
        if sim_times and max(sim_times) > scenario.mission.time_limit_s and held_end_reached(processes):
            return Outcome(completed=False, reason=f"time limit: {scenario.mission.time_limit_s:g} s of "
                                                   "simulation time passed")
        if time.monotonic() - started > timeout_s:
            return Outcome(completed=False, reason=f"timed out after {timeout_s:g} s (wall)")
        if supervisor is not None:
            death = supervisor.check(time_s=max(sim_times, default=None))
            if death is not None:
                return Outcome(completed=False, reason=death.reason)
        elif processes is not None and processes.exited():
            name, status = processes.exited()[0]
            return Outcome(completed=False, reason=f"{name} exited with status {status}: "
                                                   f"{processes.log_tail(name)}")
        alive = set(gcs.alive())
        lost = [s for s in sysids if s not in alive and not (supervisor is not None and supervisor.restarting(s))]
        if lost:
            return Outcome(completed=False, reason=f"vessel(s) {', '.join(map(str, lost))} lost: no heartbeat "
                                                   f"for {gcs.params.vessel_lost_s:g} s")
        await gcs.wait_for_progress(timeout_s=WATCH_PERIOD_S)


def _check_processes(processes: FleetProcesses | None, what: str) -> None:
    if processes is None:
        return
    dead = processes.exited()
    if dead:
        name, status = dead[0]
        raise FleetError(f"{name} exited with status {status} while {what}: {processes.log_tail(name)}")


# ------------------------------------------------------------------------------------------------
# ``fleetpilot run``
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class RunOptions:
    scenario_path: Path
    scenario: Scenario
    out_dir: Path
    port_base: int = 0
    speedup: str = "max"
    timeout_s: float | None = None  # None: the scenario's time limit + WALL_TIMEOUT_MARGIN_S
    plots: bool = True
    mqtt_url: str | None = None  # publish the fleet to this MQTT broker (autopilot.ground.bridge)
    signing_passphrase: str | None = field(default=None, repr=False)  # None: an unsigned fleet


@dataclass(frozen=True, kw_only=True)
class RunResult:
    outcome: Outcome
    metrics: dict
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return self.outcome.completed and not self.metrics.get("collisions") and not self.interrupted


class EventRecorder:
    """The ground station's STATUSTEXTs to ``gcs-events.jsonl`` (one JSON object a line,
    flushed at once), passed on to ``then`` (the progress view)."""

    def __init__(self, path: Path, then: Callable | None = None) -> None:
        self._file: TextIO | None = open(path, "w", encoding="utf-8")
        self._then = then

    def __call__(self, event) -> None:
        if self._file is not None:
            self._file.write(json.dumps({"sysid": event.sysid, "t_s": event.time_s, "wall_s": event.wall_s,
                                         "severity": event.severity_name, "text": event.text}) + "\n")
            self._file.flush()
        if self._then is not None:
            self._then(event)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def check_route(scenario: Scenario) -> None:
    """Pre-start check: the leader's route exists, planned as the leader will plan it (its
    planner, safety distance, start and waypoints); raises FleetError ("no route: ...", exit 1,
    as ``fleetpilot plan`` says) when water does not reach a goal or a direct leg crosses land."""
    from autopilot.navigation.planner import NoRouteError, plan_mission_route

    mission = scenario.mission
    try:
        plan_mission_route(scenario.chart, start_xy_m=scenario.leader.xy_m, waypoints_xy_m=list(mission.waypoints_xy_m),
                           method=mission.planner, safety_distance_m=mission.safety_distance_m)
    except NoRouteError as exc:
        raise FleetError(f"{scenario.path}: no route: {exc}") from None


async def run_fleet(options: RunOptions, *, view=None, print_line: Callable[[str], None] = print) -> RunResult:
    """Start the fleet, fly the scenario, stop every process, write the outputs. ``view`` (a
    :class:`autopilot.cli.gcs.FleetView`, or anything with its methods) shows progress. Cancellation (Ctrl-C, SIGTERM) stops
    the fleet just the same and returns an interrupted result."""
    from autopilot.ground.progress import ViewGeometry
    from autopilot.ground.station import GcsError, GroundStation
    from autopilot.ground.missionfile import scenario_mission
    from autopilot.ground.report import GCS_EVENTS_FILE, write_report

    scenario = options.scenario
    ports = FleetPorts(port_base=options.port_base)
    out_dir = options.out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    timeout_s = options.timeout_s if options.timeout_s is not None else (
        scenario.mission.time_limit_s + WALL_TIMEOUT_MARGIN_S)
    for v in scenario.vessels:  # a tlog is appended to: start afresh in a reused folder
        (out_dir / f"vessel-{v.sysid}.tlog").unlink(missing_ok=True)
    recorder = EventRecorder(out_dir / GCS_EVENTS_FILE, then=view.event if view is not None else None)
    wall_start = time.monotonic()
    vessel_addrs = {v.sysid: (ports.host, ports.vessel_gcs(v.sysid)) for v in scenario.vessels}
    try:
        gcs = await GroundStation.open(local_addr=(ports.host, ports.gcs_output), vessel_addrs=vessel_addrs,
                                       tlog_dir=out_dir, on_event=recorder, wake_interval_s=GCS_WAKE_INTERVAL_S,
                                       signing_key=signing_key_of(options.signing_passphrase))
    except OSError as exc:
        recorder.close()
        raise FleetError(f"cannot listen on the ground-station port {ports.host}:{ports.gcs_output} "
                         f"({exc.strerror or exc}); is another fleet using port base {ports.port_base}?") from None
    if view is not None:
        view.set_geometry(ViewGeometry.of(leader=scenario.leader.sysid, mission=scenario_mission(scenario),
                                          scenario=scenario))
    fleet_id = new_fleet_id()
    processes = FleetProcesses(scenario_path=options.scenario_path, scenario=scenario, ports=ports,
                               out_dir=out_dir, speedup=options.speedup, mqtt_url=options.mqtt_url,
                               fleet_id=fleet_id, signing_passphrase=options.signing_passphrase, hold=True)
    note = view.note if view is not None else print_line
    supervisor = Supervisor(processes=processes, on_note=note)
    interrupted = False
    try:
        async with asyncio.TaskGroup() as tg:
            heartbeat = tg.create_task(gcs.heartbeat_loop(), name="gcs-heartbeat")
            try:
                processes.start()
                print_line(f"started the simulator and {len(scenario.vessels)} vessel process(es) "
                           f"(port base {ports.port_base}); logs in {out_dir}")
                outcome = await fly_scenario(
                    gcs, scenario, processes=processes, timeout_s=timeout_s,
                    on_tick=(lambda: view.update(gcs)) if view is not None else None,
                    on_note=note, supervisor=supervisor, fleet_id=fleet_id,
                    trajectory_path=out_dir / "trajectory.csv")
                if view is not None:
                    view.update(gcs, force=True)
            except (GcsError, FleetError) as exc:
                outcome = Outcome(completed=False, reason=str(exc))
            except asyncio.CancelledError:
                asyncio.current_task().uncancel()  # handled here: stop the fleet, write what there is
                interrupted = True
                outcome = Outcome(completed=False, reason="interrupted")
            finally:
                heartbeat.cancel()
                await _stop_uncancellable(processes)
    finally:
        processes.kill_now()
        await gcs.close()
        recorder.close()
    wall_time_s = time.monotonic() - wall_start
    metrics = write_report(scenario=scenario, out_dir=out_dir, completed=outcome.completed,
                           wall_time_s=wall_time_s, plots=options.plots and not interrupted,
                           restarts=[r.as_json() for r in supervisor.restarts])
    return RunResult(outcome=outcome, metrics=metrics, interrupted=interrupted)


async def _stop_uncancellable(processes: FleetProcesses) -> None:
    """Stop the processes even if this task is cancelled again meanwhile (a second Ctrl-C)."""
    stopping = asyncio.ensure_future(processes.stop())
    try:
        await asyncio.shield(stopping)
    except asyncio.CancelledError:
        processes.kill_now()
        raise


def signing_key_of(passphrase: str | None) -> bytes | None:
    from autopilot.mavlink.signing import key_of_passphrase

    return None if passphrase is None else key_of_passphrase(passphrase)


def speedup_arg(text: str) -> str:
    """``--speedup``: "max" or a positive finite number (kept as given, for the simulator)."""
    if text == "max":
        return text
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--speedup must be a positive number or 'max', got {text!r}") from None
    if not (value > 0.0 and math.isfinite(value)):
        raise ValueError(f"--speedup must be a positive number or 'max', got {text!r}")
    return text
