"""``fleetpilot bridge``: the fleet's telemetry to an MQTT broker, shore commands back
(:mod:`autopilot.ground.bridge`). Runs until SIGINT/SIGTERM; exit 0 on a clean stop, 2 on bad input."""

from __future__ import annotations

import argparse
from pathlib import Path

from autopilot.cli import EXIT_OK, BadInput
from autopilot.cli.passphrase import add_signing_option


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bridge", help="publish the fleet's telemetry and events on MQTT and forward shore commands",
        description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", type=Path, metavar="SCENARIO",
                   help="talk to each of its vessels on its GCS port (127.0.0.1:14560+sysid+N); "
                        "without it, listen like a ground station on --connect")
    p.add_argument("--mqtt", required=True, metavar="URL", help="the broker, mqtt://HOST[:PORT] (port 1883 by default)")
    p.add_argument("--port-base", type=int, default=0, metavar="N", help="the fleet's port offset (default 0)")
    p.add_argument("--fleet", metavar="NAME", help="the fleet's name in topics (default: the scenario's name, else 'fleet')")
    p.add_argument("--connect", metavar="URL",
                   help="without SCENARIO: udpin:HOST:PORT or udpout:HOST:PORT (default udpin:0.0.0.0:14550+N)")
    p.add_argument("--sim-events", type=Path, metavar="FILE",
                   help="the simulator's sim-events.jsonl, tailed for collisions")
    p.add_argument("--state-queue-max", type=int, default=None, metavar="N",
                   help="state messages kept while the broker is away (oldest dropped first; default 600)")
    p.add_argument("--reconnect-max-s", type=float, default=None, metavar="S",
                   help="cap of the reconnection backoff after the broker goes away (default 10)")
    add_signing_option(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    import asyncio
    import logging
    import signal
    import sys

    from autopilot.ground.bridge import BridgeParams, BridgeSetup, check_fleet_name, parse_mqtt_url, run_bridge
    from autopilot.cli.passphrase import signing_key
    from autopilot.ports import FleetPorts
    from autopilot.scenario import load_scenario

    key = signing_key(args)
    try:
        host, port = parse_mqtt_url(args.mqtt)
    except ValueError as exc:
        raise BadInput(f"--mqtt: {exc}") from None
    if args.scenario is not None and args.connect is not None:
        raise BadInput("--connect is for a bridge without SCENARIO (with one, it talks to each vessel's GCS port)")
    if not 0 <= args.port_base <= 50_000:
        raise BadInput(f"--port-base must be in 0-50000, got {args.port_base}")
    if args.connect is not None:
        from autopilot.mavlink.link import parse_udp_url
        try:
            parse_udp_url(args.connect)
        except ValueError as exc:
            raise BadInput(f"--connect: {exc}") from None
    try:
        import aiomqtt  # noqa: F401  (only to say so now rather than after the fleet is up)
    except ModuleNotFoundError:
        raise BadInput("the MQTT bridge needs aiomqtt: python -m pip install 'fleetpilot[mqtt]'") from None
    scenario = load_scenario(args.scenario) if args.scenario is not None else None
    fleet = args.fleet or (scenario.name if scenario is not None else "fleet")
    try:
        check_fleet_name(fleet)
        overrides = {"state_queue_max": args.state_queue_max, "reconnect_max_s": args.reconnect_max_s}
        params = BridgeParams(**{k: v for k, v in overrides.items() if v is not None})
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    setup = BridgeSetup(mqtt_host=host, mqtt_port=port, fleet=fleet, scenario=scenario,
                        ports=FleetPorts(port_base=args.port_base), connect_url=args.connect,
                        sim_events_path=args.sim_events, signing_key=key)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="fleetpilot bridge: %(message)s")

    async def serve() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            await run_bridge(setup=setup, params=params, stop=stop)
        except OSError as exc:
            raise BadInput(f"cannot open the MAVLink socket: {exc.strerror or exc}") from None

    asyncio.run(serve())
    return EXIT_OK
