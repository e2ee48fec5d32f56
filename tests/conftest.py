"""Shared fixtures: free loopback port ranges, the missions folder, scenario writers."""

from __future__ import annotations

import socket
import textwrap
from pathlib import Path

import pytest

from autopilot.ports import FleetPorts

REPO = Path(__file__).resolve().parent.parent
MISSIONS = REPO / "missions"


def _ports_free(ports: FleetPorts, sysids: range) -> bool:
    wanted = [ports.gcs_output, ports.sim_hil] + [ports.vessel_gcs(s) for s in sysids]
    wanted += [ports.vessel_peer(s) for s in sysids]
    socks = []
    try:
        for port in wanted:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


@pytest.fixture
def fleet_ports() -> FleetPorts:
    """A ``FleetPorts`` whose every port (sysids 1-60) is free on loopback now."""
    import random

    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(10_000, 40_000, 100)  # keeps 14500+base..15255+base below 55_300
        ports = FleetPorts(port_base=base)
        if _ports_free(ports, range(1, 61)):
            return ports
    raise RuntimeError("no free range of UDP ports on loopback")


@pytest.fixture
def missions_dir() -> Path:
    return MISSIONS


@pytest.fixture
def write_scenario(tmp_path: Path):
    """Write a scenario TOML (dedented) into a temporary folder and return its path."""

    def write(text: str, name: str = "scenario.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text), encoding="utf-8")
        return path

    return write
