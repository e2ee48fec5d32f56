"""``fleetpilot up SCENARIO``: start the simulated fleet for a ground station; no mission.

Keeps the fleet running (real time by default) until SIGINT/SIGTERM, for QGroundControl,
MAVProxy, MAVSDK or ``fleetpilot gcs`` to fly. Prints every vessel's MAVLink endpoint.

    fleetpilot up SCENARIO [--speedup X|max] [--port-base N] [--mqtt URL]

A vessel process that dies is restarted (3 times at most) and resumes what it was doing; the
simulator's death, or a vessel's after its restarts, ends the fleet.

Exit status: 0 on a clean stop; 1 if the fleet could not start or a process died for good; 2 bad
input or a port base in use.
"""

from __future__ import annotations

import argparse
import asyncio
import sys

from autopilot.cli import EXIT_FAILED, EXIT_OK
from autopilot.cli.run import (add_fleet_arguments, check_fleet_arguments, check_out_dir, check_route_or_fail,
                               claim_port_base, default_out_dir, run_until_signal)

#: how long the vessels have to answer the launcher's probe, wall s
UP_HEARTBEAT_TIMEOUT_S = 60.0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("up", help="start the simulated fleet for a ground station (no mission)",
                              description=__doc__.splitlines()[0])
    add_fleet_arguments(p, speedup_default="1")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    scenario = check_fleet_arguments(args)
    out = default_out_dir(scenario.name, suffix="-up")
    with claim_port_base(args, scenario):  # first: a busy base is one line and nothing is made
        check_out_dir(out)
        if not check_route_or_fail(scenario, prog="fleetpilot up"):
            return EXIT_FAILED
        status, _ = asyncio.run(run_until_signal(lambda: _up(args, scenario, out)))
    return status


async def _up(args: argparse.Namespace, scenario, out) -> int:
    from autopilot.ground.fleet_identity import check_fleet, new_fleet_id
    from autopilot.ground.launcher import FleetProcesses, signing_key_of
    from autopilot.ground.station import GcsError, GroundStation
    from autopilot.ground.supervisor import Supervisor
    from autopilot.ports import FleetPorts

    ports = FleetPorts(port_base=args.port_base)
    fleet_id = new_fleet_id()
    processes = FleetProcesses(scenario_path=args.scenario, scenario=scenario, ports=ports, out_dir=out,
                               speedup=args.speedup, mqtt_url=args.mqtt, fleet_id=fleet_id,
                               signing_passphrase=args.signing_passphrase)
    supervisor = Supervisor(processes=processes)
    sysids = [v.sysid for v in scenario.vessels]
    try:
        processes.start()
        # a probe from an ephemeral port: the ground-station output stays free for the user's GCS
        probe = await GroundStation.open(vessel_addrs={s: (ports.host, ports.vessel_gcs(s)) for s in sysids},
                                         signing_key=signing_key_of(args.signing_passphrase))
        try:
            async with asyncio.TaskGroup() as tg:
                heartbeat = tg.create_task(probe.heartbeat_loop(), name="probe-heartbeat")
                try:
                    waiting = asyncio.ensure_future(probe.wait_for_vessels(sysids, timeout_s=UP_HEARTBEAT_TIMEOUT_S))
                    while not waiting.done():
                        if processes.exited():
                            waiting.cancel()
                            name, status = processes.exited()[0]
                            print(f"fleetpilot up: {name} exited with status {status}: {processes.log_tail(name)}",
                                  file=sys.stderr)
                            return EXIT_FAILED
                        await asyncio.wait({waiting}, timeout=0.2)
                    waiting.result()
                    await check_fleet(probe, sysids, fleet_id=fleet_id)  # only the vessels started here
                finally:
                    heartbeat.cancel()
        except GcsError as exc:
            print(f"fleetpilot up: {exc}", file=sys.stderr)
            return EXIT_FAILED
        finally:
            await probe.close()
        print(format_endpoints(scenario, ports, speedup=args.speedup, out=out, mqtt_url=args.mqtt), flush=True)
        try:
            while (death := supervisor.check(time_s=None)) is None:  # a dead vessel is restarted
                await asyncio.sleep(0.2)
        except asyncio.CancelledError:
            asyncio.current_task().uncancel()
            print("fleetpilot up: stopping the fleet", flush=True)
            return EXIT_OK
        print(f"fleetpilot up: {death.reason}", file=sys.stderr)
        return EXIT_FAILED
    except asyncio.CancelledError:
        asyncio.current_task().uncancel()
        return EXIT_OK
    finally:
        await processes.stop()


def format_endpoints(scenario, ports, *, speedup: str, out, mqtt_url: str | None = None) -> str:
    lines = [f"fleet up: {scenario.name}, {len(scenario.vessels)} vessel(s), speedup {speedup}, "
             f"port base {ports.port_base}",
             f"  ground-station output (every vessel streams here): udpin:0.0.0.0:{ports.gcs_output}"]
    for v in scenario.vessels:
        lines.append(f"  vessel {v.sysid} ({v.role}): udpout:{ports.host}:{ports.vessel_gcs(v.sysid)}")
    if mqtt_url is not None:
        lines.append(f"  MQTT: the bridge publishes fleetpilot/{scenario.name}/... to {mqtt_url}")
    lines.append(f"  logs and simulator outputs: {out}")
    lines.append(f"  e.g. fleetpilot gcs upload MISSION --connect udpin:0.0.0.0:{ports.gcs_output}; "
                 "Ctrl-C stops the fleet")
    return "\n".join(lines)
