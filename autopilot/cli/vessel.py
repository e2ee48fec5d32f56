"""``fleetpilot vessel SCENARIO --sysid N``: run one vessel's autopilot process (autopilot.vessel.process).

The launcher (``fleetpilot run`` / ``up``) starts one per vessel; it can also be started by hand
next to ``fleetpilot sim`` to fly a vessel from QGroundControl, MAVProxy or MAVSDK. Runs until
SIGINT/SIGTERM, then closes its sockets and exits 0.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from autopilot.cli import BadInput
from autopilot.cli.passphrase import add_signing_option, signing_key


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("vessel", help="run one vessel's autopilot process",
                              description=__doc__.splitlines()[0])
    p.add_argument("scenario", type=Path, help="scenario file (TOML)")
    p.add_argument("--sysid", type=int, required=True, help="the vessel's MAVLink system id (in the scenario)")
    p.add_argument("--port-base", type=int, default=0, help="shift every port of the fleet by N (default 0)")
    p.add_argument("--state-dir", type=Path, default=None,
                   help="where mission.json and params.json live (default runs/state/<scenario>-p<port-base>/vessel-<sysid>)")
    p.add_argument("--tlog", type=Path, default=None, help="record the ground-station link's MAVLink traffic here")
    p.add_argument("--fleet-id", default=None, metavar="HEX",
                   help="the launcher's fleet identity (1-16 hex digits), reported in AUTOPILOT_VERSION's uid")
    p.add_argument("--fresh", action="store_true",
                   help="a new flight: do not resume the flight record of the state directory (mode, armed, item)")
    from autopilot.ports import PEER_LINKS

    p.add_argument("--peer-link", choices=PEER_LINKS, default=PEER_LINKS[0],
                   help="where messages to the other vessels go: 'sim', the simulator's radio on the simulator "
                        "link (default), or 'udp', straight to their peer ports")
    add_signing_option(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    import asyncio

    from autopilot.ports import FleetPorts
    from autopilot.scenario import load_scenario
    from autopilot.vessel.process import VesselOptions, default_state_dir, run_vessel

    scenario = load_scenario(args.scenario)
    key = signing_key(args)
    try:
        scenario.vessel(args.sysid)
    except KeyError:
        raise BadInput(f"{args.scenario}: --sysid {args.sysid}: no vessel with this sysid "
                       f"(the scenario has {', '.join(str(v.sysid) for v in scenario.vessels)})") from None
    if not 0 <= args.port_base <= 50_000:
        raise BadInput(f"--port-base {args.port_base}: must be in 0..50000")
    # the parameters are checked now, so a bad [params] table is one line and exit 2
    from autopilot.vessel.params import params_for_vessel
    params_for_vessel(scenario)
    from autopilot.ground.fleet_identity import parse_fleet_id
    try:
        fleet_id = 0 if args.fleet_id is None else parse_fleet_id(args.fleet_id)
    except ValueError as exc:
        raise BadInput(f"--fleet-id: {exc}") from None
    ports = FleetPorts(port_base=args.port_base)
    state_dir = args.state_dir or default_state_dir(scenario, sysid=args.sysid, port_base=args.port_base)
    options = VesselOptions(scenario=scenario, sysid=args.sysid, ports=ports, state_dir=state_dir,
                            tlog_path=args.tlog, fleet_id=fleet_id, resume=not args.fresh, signing_key=key,
                            peer_link=args.peer_link)
    try:
        return asyncio.run(run_vessel(options))
    except OSError as exc:
        if exc.errno in (98, 99):  # EADDRINUSE, EADDRNOTAVAIL
            raise BadInput(f"cannot bind the vessel's ports (port base {args.port_base}): {exc.strerror}") from None
        raise
