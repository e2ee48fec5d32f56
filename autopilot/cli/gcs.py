"""``fleetpilot gcs ACTION``: the ground station on the command line.

    fleetpilot gcs upload FILE [--sysid N] [--connect URL]   # a .plan or .waypoints mission
    fleetpilot gcs download FILE [--sysid N]                 # the vessel's mission, to a file
    fleetpilot gcs clear [--sysid N]
    fleetpilot gcs arm [--sysid N]        # every vessel heard, or just N
    fleetpilot gcs start [--sysid N]      # leader N (default 1) AUTO + MISSION_START, the others FOLLOW
    fleetpilot gcs hold [--sysid N]
    fleetpilot gcs status                 # one table of the fleet
    fleetpilot gcs watch [--scenario FILE] [--timeout-s S]   # live view until the mission ends

``--connect`` takes pymavlink-style URLs: ``udpin:0.0.0.0:14550`` (the default: listen where
the fleet streams) or ``udpout:127.0.0.1:14561`` (talk to one vessel's port). Exit status: 0
done (MAV_MISSION_ACCEPTED / MAV_RESULT_ACCEPTED, the mission completed), 1 refused, timed out
or no vessel, 2 bad input (one line).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, TextIO

from autopilot.cli import EXIT_FAILED, EXIT_OK, BadInput
from autopilot.cli.passphrase import add_signing_option, signing_key

if TYPE_CHECKING:
    from autopilot.ground.progress import FleetSnapshot, FollowerRow, ViewGeometry

DEFAULT_CONNECT = "udpin:0.0.0.0:14550"
DEFAULT_LEADER_SYSID = 1
#: how long the view waits between redraws, wall seconds
VIEW_PERIOD_S = 1.0
PROGRESS_BAR_CHARS = 30


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("gcs", help="ground station: upload a mission, arm, start, hold, watch",
                                   description=__doc__.splitlines()[0])
    common = argparse.ArgumentParser(add_help=False)
    add_signing_option(common)
    common.add_argument("--connect", default=DEFAULT_CONNECT, metavar="URL",
                        help=f"udpin:HOST:PORT or udpout:HOST:PORT (default {DEFAULT_CONNECT})")
    common.add_argument("--wait-s", type=float, default=5.0, metavar="S",
                        help="how long to wait for the vessels' heartbeats (default 5)")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION", parser_class=type(parser))

    def action(name: str, help_text: str, *, sysid_help: str | None) -> argparse.ArgumentParser:
        p = actions.add_parser(name, parents=[common], help=help_text, description=help_text)
        if sysid_help is not None:
            p.add_argument("--sysid", type=int, default=None, metavar="N", help=sysid_help)
        return p

    p = action("upload", "upload a mission (QGC .plan or QGC WPL 110 .waypoints)", sysid_help="vessel (default 1)")
    p.add_argument("file", metavar="FILE")
    p = action("download", "download a vessel's mission to FILE (.plan or .waypoints)", sysid_help="vessel (default 1)")
    p.add_argument("file", metavar="FILE")
    action("clear", "clear a vessel's mission", sysid_help="vessel (default 1)")
    action("arm", "arm every vessel heard (or one)", sysid_help="only this vessel")
    action("disarm", "disarm every vessel heard (or one)", sysid_help="only this vessel")
    action("start", "start the mission: the leader AUTO + MISSION_START, every other vessel FOLLOW",
           sysid_help="the leader (default 1)")
    action("hold", "every vessel heard (or one) to HOLD", sysid_help="only this vessel")
    action("status", "one table of the fleet", sysid_help=None)
    p = action("watch", "live view until the mission ends: the leader's progress, slot errors, events",
               sysid_help="the leader (default 1)")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="the scenario the fleet runs: the formation's slots, for the slot errors")
    p.add_argument("--timeout-s", type=float, default=None, metavar="S", help="give up after S wall seconds")
    parser.set_defaults(handler=main)


@dataclass(frozen=True, kw_only=True)
class Connection:
    """Where the ground station's socket binds (udpin) or sends (udpout)."""

    local_addr: tuple[str, int] | None
    remote_addr: tuple[str, int] | None
    url: str


def parse_connect(url: str) -> Connection:
    from autopilot.mavlink.link import parse_udp_url

    try:
        mode, addr = parse_udp_url(url)
    except ValueError as exc:
        raise BadInput(f"--connect: {exc}") from None
    if mode == "udpin":
        return Connection(local_addr=addr, remote_addr=None, url=url)
    return Connection(local_addr=None, remote_addr=addr, url=url)


def main(args: argparse.Namespace) -> int:
    from autopilot.ground.missionfile import read_mission_file, renumbered

    # everything the user gave is checked before a socket is opened
    connection = parse_connect(args.connect)
    args.signing_key = signing_key(args)
    if not (args.wait_s > 0 and math.isfinite(args.wait_s)):
        raise BadInput(f"--wait-s must be a positive number of seconds, got {args.wait_s:g}")
    sysid = getattr(args, "sysid", None)
    if sysid is not None and not 1 <= sysid <= 255:
        raise BadInput(f"--sysid must be 1-255, got {sysid}")
    mission = None
    if args.action == "upload":
        mission = renumbered(read_mission_file(args.file))
    if args.action == "download" and not args.file.endswith((".plan", ".waypoints", ".txt")):
        raise BadInput(f"{args.file}: name the file .plan or .waypoints")
    scenario = None
    if args.action == "watch":
        if args.timeout_s is not None and not args.timeout_s > 0:
            raise BadInput(f"--timeout-s must be positive, got {args.timeout_s:g}")
        if args.scenario is not None:
            from autopilot.scenario import load_scenario

            scenario = load_scenario(args.scenario)
    return asyncio.run(_run(args, connection=connection, mission=mission, scenario=scenario))


async def _run(args: argparse.Namespace, *, connection: Connection, mission, scenario) -> int:
    from autopilot.ground.station import GcsError, GroundStation

    prog = f"fleetpilot gcs {args.action}"
    view = FleetView(stream=sys.stdout, live=sys.stdout.isatty()) if args.action == "watch" else None
    try:
        gcs = await GroundStation.open(local_addr=connection.local_addr, remote_addr=connection.remote_addr,
                                       on_event=view.event if view is not None else None,
                                       signing_key=args.signing_key)
    except OSError as exc:
        hint = " (is another ground station listening there?)" if connection.local_addr else ""
        print(f"{prog}: cannot open {connection.url}: {exc.strerror or exc}{hint}", file=sys.stderr)
        return EXIT_FAILED
    try:
        async with asyncio.TaskGroup() as tg:
            heartbeat = tg.create_task(gcs.heartbeat_loop(), name="gcs-heartbeat")
            try:
                return await _action(gcs, args, mission=mission, scenario=scenario, view=view)
            except GcsError as exc:
                print(f"{prog}: {exc}", file=sys.stderr)
                return EXIT_FAILED
            finally:
                heartbeat.cancel()
    finally:
        await gcs.close()


async def _action(gcs, args: argparse.Namespace, *, mission, scenario, view: "FleetView | None") -> int:
    from autopilot.ground import station as ground

    sysid = getattr(args, "sysid", None)
    if args.action in ("upload", "download", "clear"):
        target = sysid or DEFAULT_LEADER_SYSID
        await gcs.wait_for_vessels([target], timeout_s=args.wait_s)
        if args.action == "upload":
            await gcs.upload_mission(target, mission)
            print(f"vessel {target}: mission of {len(mission)} items accepted (item 0 home)")
        elif args.action == "download":
            from autopilot.ground.missionfile import write_mission_file

            items = await gcs.download_mission(target)
            write_mission_file(args.file, items)
            print(f"vessel {target}: {len(items)} items written to {args.file}")
        else:
            await gcs.clear_mission(target)
            print(f"vessel {target}: mission cleared")
        return EXIT_OK

    if args.action in ("arm", "disarm", "hold") and sysid is not None:
        targets = [sysid]
        await gcs.wait_for_vessels(targets, timeout_s=args.wait_s)
    else:
        targets = await gcs.discover(timeout_s=args.wait_s)
    if args.action == "arm":
        await ground.arm_all(gcs, targets)
        print(f"armed: {', '.join(map(str, targets))}")
    elif args.action == "disarm":
        await ground.arm_all(gcs, targets, arm=False)
        print(f"disarmed: {', '.join(map(str, targets))}")
    elif args.action == "hold":
        await ground.hold_all(gcs, targets)
        print(f"HOLD: {', '.join(map(str, targets))}")
    elif args.action == "start":
        leader = sysid or DEFAULT_LEADER_SYSID
        if leader not in targets:
            await gcs.wait_for_vessels([leader], timeout_s=args.wait_s)
        followers = [s for s in targets if s != leader]
        await ground.start_fleet(gcs, leader=leader, followers=followers)
        print(f"started: leader {leader} AUTO" + (f", followers {', '.join(map(str, followers))} FOLLOW"
                                                   if followers else ""))
    elif args.action == "status":
        print(format_status_table(gcs))
    elif args.action == "watch":
        return await watch(gcs, view, leader=sysid or DEFAULT_LEADER_SYSID, scenario=scenario,
                           timeout_s=args.timeout_s)
    return EXIT_OK


async def watch(gcs, view: "FleetView", *, leader: int, scenario, timeout_s: float | None) -> int:
    """The live view until the mission ends (0), the leader is lost or ``timeout_s`` passes (1)."""
    from autopilot.ground.progress import ViewGeometry
    from autopilot.ground.station import GcsError, mission_complete

    if leader not in gcs.vessels:
        await gcs.wait_for_vessels([leader], timeout_s=gcs.params.vessel_lost_s)
    try:
        mission = await gcs.download_mission(leader)
    except GcsError as exc:
        view.note(f"no route to show: {exc}")
        mission = ()
    view.set_geometry(ViewGeometry.of(leader=leader, mission=mission, scenario=scenario))
    last_seq = len(mission) - 1
    start = time.monotonic()
    while True:
        view.update(gcs)
        if last_seq >= 1 and mission_complete(gcs.vessels.get(leader), last_seq=last_seq):
            view.finish(gcs, "mission complete")
            return EXIT_OK
        if leader not in gcs.alive():
            view.finish(gcs, f"leader {leader} lost: no heartbeat for {gcs.params.vessel_lost_s:g} s")
            return EXIT_FAILED
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            view.finish(gcs, f"timed out after {timeout_s:g} s")
            return EXIT_FAILED
        await asyncio.sleep(VIEW_PERIOD_S)


# ------------------------------------------------------------------------------------------------
# The view: shared by ``gcs watch``, ``gcs status`` and ``fleetpilot run``'s progress
# ------------------------------------------------------------------------------------------------
def progress_bar(fraction: float | None, *, width: int = PROGRESS_BAR_CHARS) -> str:
    """``[#########-----]`` for a fraction in [0, 1] (clamped); blanks when unknown."""
    if fraction is None or not math.isfinite(fraction):
        return "[" + "?" * width + "]"
    filled = int(round(max(0.0, min(1.0, fraction)) * width))
    return "[" + "#" * filled + "-" * (width - filled) + "]"


def format_snapshot(snap: FleetSnapshot, *, tolerance_m: float | None, one_line: bool) -> str:
    """The view's text: a block (leader line, one line per follower) or a single line."""
    t = "t=     - s" if snap.time_s is None else f"t={snap.time_s:6.0f} s"
    fraction = (snap.along_m / snap.route_m) if snap.along_m is not None and snap.route_m else None
    if snap.along_m is not None and snap.route_m:
        dist = f"{fraction * 100:3.0f}% {snap.along_m:6.0f}/{snap.route_m:.0f} m"
    else:
        dist = "route unknown"
    armed = "armed" if snap.leader_armed else "disarmed"
    head = f"{t}  leader {snap.leader} {snap.leader_mode:<6} {armed:<8} {progress_bar(fraction)} {dist}  wp {snap.waypoint}"

    def follower(row: FollowerRow) -> str:
        err = "   - m" if row.slot_error_m is None else f"{row.slot_error_m:4.0f} m"
        ok = ""
        if row.slot_error_m is not None and tolerance_m is not None:
            ok = " in slot" if row.slot_error_m <= tolerance_m else ""
        return f"{row.sysid}: {row.mode} {err}{ok}{' AVOID' if row.avoiding else ''}"

    if one_line:
        return "  |  ".join([head] + [follower(r) for r in snap.followers])
    lines = [head] + [f"    vessel {follower(r)}" for r in snap.followers]
    return "\n".join(lines)


def format_event(event) -> str:
    t = "     -" if event.time_s is None else f"{event.time_s:6.1f}"
    return f"  t={t} s  vessel {event.sysid}  {event.severity_name:<8} {event.text}"


def format_status_table(gcs) -> str:
    """The one-shot fleet table of ``gcs status``."""
    now = time.monotonic()
    lines = [f"{'sysid':>5}  {'mode':<9} {'armed':<5} {'lat_deg':>11} {'lon_deg':>12} {'speed_mps':>9} "
             f"{'course_deg':>10} {'mission':>7} {'time_s':>8} {'heard_s':>7}"]
    for sysid in sorted(gcs.vessels):
        v = gcs.vessels[sysid]

        def num(value, fmt):
            return "-" if value is None else format(value, fmt)

        course = None if v.course_rad is None else math.degrees(v.course_rad) % 360.0
        mission = "-" if v.mission_seq is None else f"{v.mission_seq}/{v.mission_total}"
        lines.append(f"{sysid:>5}  {v.mode:<9} {'yes' if v.armed else 'no':<5} {num(v.lat_deg, '11.7f'):>11} "
                     f"{num(v.lon_deg, '12.7f'):>12} {num(v.speed_mps, '9.2f'):>9} {num(course, '10.1f'):>10} "
                     f"{mission:>7} {num(v.time_s, '8.1f'):>8} {v.age_s(now):7.1f}")
    return "\n".join(lines)


class FleetView:
    """Prints the fleet: in a terminal (``live``) a block redrawn in place with the events
    scrolling above it; elsewhere one line per ``period_s`` and each event as it comes."""

    def __init__(self, *, stream: TextIO, live: bool, period_s: float = VIEW_PERIOD_S) -> None:
        self.stream = stream
        self.live = live
        self.period_s = period_s
        self.geometry: ViewGeometry | None = None
        self._drawn_lines = 0
        self._last_print_s = -math.inf

    def set_geometry(self, geometry: ViewGeometry) -> None:
        self.geometry = geometry

    def _clear_block(self) -> None:
        if self.live and self._drawn_lines:
            self.stream.write(f"\x1b[{self._drawn_lines}F\x1b[J")
            self._drawn_lines = 0

    def note(self, text: str) -> None:
        self._clear_block()
        print(text, file=self.stream, flush=True)

    def event(self, event) -> None:
        self.note(format_event(event))

    def update(self, gcs, *, force: bool = False) -> None:
        if self.geometry is None:
            return
        now = time.monotonic()
        if not (force or self.live or now - self._last_print_s >= self.period_s):
            return
        self._last_print_s = now
        from autopilot.ground.progress import snapshot

        text = format_snapshot(snapshot(gcs, self.geometry), tolerance_m=self.geometry.tolerance_m,
                               one_line=not self.live)
        self._clear_block()
        print(text, file=self.stream, flush=True)
        if self.live:
            self._drawn_lines = text.count("\n") + 1

    def finish(self, gcs, message: str) -> None:
        self.update(gcs, force=True)
        self._drawn_lines = 0
        print(message, file=self.stream, flush=True)
