"""``fleetpilot run SCENARIO``: fly a scenario with the simulated fleet and write its outputs.

Starts the simulator and one autopilot per vessel, flies the scenario's mission from the ground
station over MAVLink (autopilot.ground.launcher), stops everything, writes the outputs (autopilot.ground.report).

    fleetpilot run SCENARIO [--out DIR] [--speedup X|max] [--timeout-s S] [--no-plots] [--port-base N]
                   [--mqtt URL]

Exit status: 0 the mission completed with no collision; 1 it failed, timed out, had a collision
or was interrupted, or the leader has no route (checked before anything starts); 2 bad input
(one line, nothing started: a bad scenario, a grid too large, an unwritable `--out`, a port base in
use).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import signal
import sys
import time
from pathlib import Path

from autopilot.cli import EXIT_FAILED, EXIT_OK, BadInput
from autopilot.cli.passphrase import add_signing_option, signing_passphrase

#: ``--port-base`` range: every port of the fleet (14500..15255 + N) stays below 65536
PORT_BASE_MAX = 50_000


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="fly a scenario with the simulated fleet and write the outputs",
                              description=__doc__.splitlines()[0])
    add_fleet_arguments(p, speedup_default="max")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default runs/<scenario>-<timestamp>/)")
    p.add_argument("--timeout-s", type=float, default=None, metavar="S",
                   help="give up after S wall seconds (default: the scenario's time limit + 120 s)")
    p.add_argument("--no-plots", action="store_true", help="skip trajectory.png and formation-error.png")
    p.set_defaults(handler=main)


def add_fleet_arguments(p: argparse.ArgumentParser, *, speedup_default: str) -> None:
    """SCENARIO, --speedup and --port-base, shared with ``fleetpilot up``."""
    p.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario file (TOML)")
    p.add_argument("--speedup", default=speedup_default, metavar="X",
                   help=f"simulation speed: X times real time, or 'max' (lockstep, default {speedup_default})")
    p.add_argument("--port-base", type=int, default=0, metavar="N", help="shift every port of the fleet by N")
    p.add_argument("--mqtt", default=None, metavar="URL",
                   help="also publish the fleet to an MQTT broker, e.g. mqtt://127.0.0.1:1883 (fleetpilot bridge)")
    add_signing_option(p)


def check_fleet_arguments(args: argparse.Namespace):
    """Load and check everything the fleet's processes will be given (raises ScenarioError /
    BadInput: one line, exit 2, before anything starts); returns the scenario. The signing
    passphrase (None: unsigned) is left in ``args.signing_passphrase``."""
    from autopilot.ground.launcher import speedup_arg
    from autopilot.vessel.params import params_for_vessel
    from autopilot.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    args.signing_passphrase = signing_passphrase(args)
    params_for_vessel(scenario)  # the vessels' parameters: a bad [params] table is bad input too
    try:
        speedup_arg(args.speedup)
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    if not 0 <= args.port_base <= PORT_BASE_MAX:
        raise BadInput(f"--port-base {args.port_base}: must be in 0..{PORT_BASE_MAX}")
    if args.mqtt is not None:
        from autopilot.ground.bridge import bridge_command

        try:
            bridge_command(mqtt_url=args.mqtt)
        except ValueError as exc:
            raise BadInput(f"--mqtt: {exc}") from None
    return scenario


def claim_port_base(args: argparse.Namespace, scenario):
    """Lock the port base for this launcher's lifetime and check every port of it the fleet
    uses (autopilot.ground.fleet_lock); a busy base is BadInput (one line, exit 2). Returns the
    lock (a context manager)."""
    from autopilot.ground.fleet_lock import PortBaseBusy
    from autopilot.ground.fleet_lock import claim_port_base as claim
    from autopilot.ports import FleetPorts

    try:
        return claim(FleetPorts(port_base=args.port_base), [v.sysid for v in scenario.vessels])
    except PortBaseBusy as exc:
        raise BadInput(str(exc)) from None


def default_out_dir(scenario_name: str, *, suffix: str = "") -> Path:
    return Path("runs") / f"{scenario_name}{suffix}-{time.strftime('%Y%m%d-%H%M%S')}"


def check_out_dir(out: Path) -> None:
    """The output folder exists (made here) and is writable, else one line (exit 2)."""
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {out}: cannot be made ({exc.strerror or exc})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise BadInput(f"--out {out}: is not writable")


def check_route_or_fail(scenario, *, prog: str) -> bool:
    """The launcher's pre-start route check; False (the reason on stderr, exit 1) if there is none."""
    from autopilot.ground.launcher import FleetError, check_route

    try:
        check_route(scenario)
    except FleetError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return False
    return True


async def run_until_signal(coro_factory):
    """Run ``coro_factory()`` with SIGINT and SIGTERM cancelling it (so it stops the fleet);
    returns its result and the signals received."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    received: list[int] = []

    def on_signal(signum: int) -> None:
        received.append(signum)
        task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal, sig)
    try:
        return await coro_factory(), received
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def main(args: argparse.Namespace) -> int:
    from autopilot.cli.gcs import FleetView
    from autopilot.ground.launcher import FleetError, RunOptions, run_fleet

    scenario = check_fleet_arguments(args)
    if args.timeout_s is not None and not (args.timeout_s > 0 and math.isfinite(args.timeout_s)):
        raise BadInput(f"--timeout-s must be a positive number of seconds, got {args.timeout_s:g}")
    out = args.out or default_out_dir(scenario.name)
    with claim_port_base(args, scenario):  # first: a busy base is one line and nothing is made
        check_out_dir(out)
        if not check_route_or_fail(scenario, prog="fleetpilot run"):
            return EXIT_FAILED
        options = RunOptions(scenario_path=args.scenario, scenario=scenario, out_dir=out, port_base=args.port_base,
                             speedup=args.speedup, timeout_s=args.timeout_s, plots=not args.no_plots,
                             mqtt_url=args.mqtt, signing_passphrase=args.signing_passphrase)
        view = FleetView(stream=sys.stdout, live=sys.stdout.isatty(), period_s=5.0)
        print(f"fleetpilot run: {scenario.name}: {len(scenario.vessels)} vessel(s), speedup {args.speedup}, "
              f"outputs in {out}", flush=True)
        try:
            result, _ = asyncio.run(run_until_signal(lambda: run_fleet(options, view=view)))
        except FleetError as exc:
            print(f"fleetpilot run: {exc}", file=sys.stderr)
            return EXIT_FAILED
    print(format_summary(result, out), flush=True)
    return EXIT_OK if result.ok else EXIT_FAILED


def format_summary(result, out: Path) -> str:
    """The run's last lines: how it ended and the main metrics."""
    m = result.metrics
    verdict = "COMPLETED" if result.ok else "FAILED"

    def metres(v):
        return "-" if v is None else f"{v:.0f} m"

    rtf = m.get("realtime_factor")
    collisions = m.get("collisions") or []
    coll = "none" if not collisions else ", ".join(f"{c['sysid']} with {c['with']} at {c['t_s']:.0f} s"
                                                   for c in collisions)
    conv = m.get("formation_converged_s")
    avoid = m.get("avoidance") or []
    lines = [
        f"{verdict}: {result.outcome.reason}",
        f"  simulated {m['sim_time_s']:.0f} s in {m['wall_time_s']:.1f} s wall"
        + (f" ({rtf:.1f}x real time)" if rtf else ""),
        f"  collisions: {coll}",
        f"  min obstacle clearance {metres(m['min_obstacle_clearance_m'])}, "
        f"min vessel separation {metres(m['min_vessel_separation_m'])}"
        + (f", min land clearance {m['min_land_clearance_m']:.1f} m (hull's edge)"
           if m.get("min_land_clearance_m") is not None else ""),
        f"  formation converged: {'never' if conv is None else f'{conv:.0f} s ({conv / 60:.1f} min)'}; "
        f"avoidance episodes: {len(avoid)}"
        + (f" ({', '.join(str(a['sysid']) for a in avoid)})" if avoid else ""),
        f"  outputs: {out}",
    ]
    return "\n".join(lines)
