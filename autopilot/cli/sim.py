"""``fleetpilot sim SCENARIO``: the software-in-the-loop simulator (sim/), HIL over UDP in lockstep.

Binds ``127.0.0.1:FleetPorts(port_base).sim_hil``, holds at t = 0 until every vessel's
autopilot has sent a HEARTBEAT, then steps: HIL_STATE_QUATERNION and OBSTACLE_DISTANCE out,
HIL_ACTUATOR_CONTROLS back. Writes ``trajectory.csv``, ``sim-events.jsonl`` and, on a clean
stop (SIGINT, SIGTERM or ``--duration-s``), ``sim-summary.json`` in ``--out``. Exit status 0
on a clean stop, 1 if the port cannot be bound, 2 on bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from autopilot.cli import EXIT_FAILED, EXIT_OK, BadInput
from autopilot.cli.passphrase import add_signing_option, signing_key


def _speedup(text: str) -> float | None:
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0 or 'max', got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0 or 'max', got {text!r}")
    return value


def _seconds(lo_open: bool):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
        if not math.isfinite(value) or value < 0 or (lo_open and value == 0):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} 0, got {text!r}")
        return value
    return parse


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("sim", help="run the software-in-the-loop simulator (HIL over UDP, lockstep)",
                              description="The software-in-the-loop simulator: HIL_STATE_QUATERNION and "
                                          "OBSTACLE_DISTANCE to each vessel's autopilot, HIL_ACTUATOR_CONTROLS back, "
                                          "in lockstep over UDP.")
    p.add_argument("scenario", metavar="SCENARIO", type=Path, help="scenario file (TOML)")
    p.add_argument("--port-base", type=int, default=0, metavar="N", help="shift every port by N (default 0)")
    p.add_argument("--speedup", type=_speedup, default=None, metavar="X|max",
                   help="pace steps to X times real time; max (default): as fast as the autopilots answer")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default runs/sim-<name>-<timestamp>/)")
    p.add_argument("--duration-s", type=_seconds(True), default=None, metavar="S",
                   help="stop after S seconds of simulation time (default: run until SIGINT/SIGTERM)")
    p.add_argument("--start-timeout-s", type=_seconds(False), default=30.0, metavar="S",
                   help="longest hold at t=0 for every vessel's first HEARTBEAT, wall s (default 30)")
    p.add_argument("--reply-timeout-s", type=_seconds(True), default=1.0, metavar="S",
                   help="longest wait for a step's HIL_ACTUATOR_CONTROLS, wall s (default 1)")
    p.add_argument("--record-interval-s", type=_seconds(True), default=1.0, metavar="S",
                   help="trajectory.csv row interval, simulation s (default 1)")
    p.add_argument("--range-noise-m", type=_seconds(False), default=0.0, metavar="M",
                   help="standard deviation of Gaussian range-sensor noise, m, seeded by the scenario's "
                        "sim.seed (default 0)")
    p.add_argument("--hold", action="store_true",
                   help="hold at t=0 (re-sending the t=0 frames) until a ground station sends COMMAND_LONG "
                        "MAV_CMD_DO_PAUSE_CONTINUE param1=1 to sysid 250 (fleetpilot run does, after its start sequence)")
    p.add_argument("--hold-at-end", action="store_true",
                   help="at --duration-s, or once the leader holds at its mission's last waypoint: record the "
                        "final instant, then hold there (no more steps) until SIGINT/SIGTERM, so that the run "
                        "ends on the same step every time")
    add_signing_option(p)
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    import asyncio
    import signal

    from autopilot.ports import FleetPorts
    from autopilot.scenario import load_scenario
    from sim.lockstep import LockstepParams, LockstepSimulator
    from sim.sensors import RangeSensorParams
    from sim.world import World
    from autopilot.vessel.params import params_for_vessel, slot_land_safe_m

    scenario = load_scenario(args.scenario)
    try:
        params = LockstepParams(
            port_base=args.port_base, speedup=args.speedup, duration_s=args.duration_s,
            start_timeout_s=args.start_timeout_s, reply_timeout_s=args.reply_timeout_s,
            record_interval_s=args.record_interval_s, signing_key=signing_key(args),
            hold_until_released=args.hold, hold_at_end=args.hold_at_end,
        )
        sensor = RangeSensorParams(range_m=scenario.sensing.range_m, noise_std_m=args.range_noise_m)
        land_safe_m = slot_land_safe_m(params_for_vessel(scenario))
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    out_dir = args.out or Path("runs") / f"sim-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    world = World(scenario, sensor_params=sensor, slot_land_safe_m=land_safe_m)

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await LockstepSimulator(world, params=params, out_dir=out_dir).run(stop)

    try:
        asyncio.run(run())
    except OSError as exc:  # the HIL port is taken (another fleet on this port base?)
        port = FleetPorts(port_base=params.port_base).sim_hil
        print(f"fleetpilot sim: cannot use UDP port {port}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK
