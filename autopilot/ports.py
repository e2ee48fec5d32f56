"""The fleet's UDP ports on loopback (README.md, "Ports").

Everything shifts by ``port_base`` so several fleets run side by side on one machine. Ports
the public interface fixes: the ground-station output 14550 and each vessel's ground-station port
14560 + sysid. Ports the project chose: the simulator's HIL endpoint 14500 and each vessel's
peer port 15000 + sysid (peers are the other vessels of the formation).
"""

from __future__ import annotations

import random
import socket
from collections.abc import Iterable
from dataclasses import dataclass

HOST = "127.0.0.1"
GCS_OUTPUT_PORT = 14550
VESSEL_GCS_PORT_BASE = 14560
SIM_HIL_PORT = 14500
VESSEL_PEER_PORT_BASE = 15000


#: Where a vessel's messages to its fleet-mates go (``fleetpilot vessel --peer-link``): "sim", the
#: simulator's radio on the simulator link (the default); "udp", straight to their peer ports.
PEER_LINKS = ("sim", "udp")


@dataclass(frozen=True, kw_only=True)
class FleetPorts:
    """All the ports of one fleet, shifted by ``port_base``."""

    port_base: int = 0
    host: str = HOST

    @property
    def gcs_output(self) -> int:
        """Where every vessel streams for a ground station (QGC, MAVProxy, fleetpilot gcs)."""
        return GCS_OUTPUT_PORT + self.port_base

    @property
    def sim_hil(self) -> int:
        """The simulator's HIL endpoint, to which every autopilot sends."""
        return SIM_HIL_PORT + self.port_base

    def vessel_gcs(self, sysid: int) -> int:
        """The vessel's ground-station / API port; it answers whoever sends to it."""
        return VESSEL_GCS_PORT_BASE + self.port_base + sysid

    def vessel_peer(self, sysid: int) -> int:
        """The vessel's peer port: other vessels send their state here."""
        return VESSEL_PEER_PORT_BASE + self.port_base + sysid


def busy_ports(ports: FleetPorts, *, sysids: Iterable[int] = range(1, 61)) -> list[tuple[int, str]]:
    """(port, what it is) of every port of ``ports`` (ground-station output, simulator, and each
    of ``sysids``' ground-station and peer ports) that cannot be bound on loopback now."""
    wanted = [(ports.gcs_output, "the ground-station output"), (ports.sim_hil, "the simulator")]
    for s in sysids:
        wanted += [(ports.vessel_gcs(s), f"vessel {s}'s ground-station port"),
                   (ports.vessel_peer(s), f"vessel {s}'s peer port")]
    busy = []
    for port, what in wanted:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind((ports.host, port))
            except OSError:
                busy.append((port, what))
    return busy


def ports_free(ports: FleetPorts, *, sysids: range = range(1, 61)) -> bool:
    """Whether every port of ``ports`` (see :func:`busy_ports`) can be bound on loopback now."""
    return not busy_ports(ports, sysids=sysids)


def ephemeral_port_low(path: str = "/proc/sys/net/ipv4/ip_local_port_range") -> int:
    """The lowest port the kernel hands out to sockets bound to port 0 (the first number of Linux's
    ``ip_local_port_range``; 32768, the kernel's and IANA's usual floor, where it cannot be read)."""
    try:
        with open(path, encoding="ascii") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_fleet_ports(*, sysids: range = range(1, 61), attempts: int = 200) -> FleetPorts:
    """A ``FleetPorts`` at a random base (a multiple of 100 from 1000 up) whose ports are all free
    now and all below the kernel's ephemeral range (:func:`ephemeral_port_low`): a port in that
    range that is free when checked can be taken a moment later by any socket the system binds to
    port 0 (the fleet's own clients among them), and the vessel that wanted it would not start.
    Random so that fleets started at the same time by different programs rarely pick the same
    base. Raises ``RuntimeError`` if none is found."""
    rng = random.Random()
    top = ephemeral_port_low() - (VESSEL_PEER_PORT_BASE + max(sysids, default=0) + 1)
    if top < 1000:
        raise RuntimeError(f"no port base keeps the fleet's ports below the ephemeral range ({top + 1000})")
    for _ in range(attempts):
        ports = FleetPorts(port_base=rng.randrange(1000, top + 1, 100))
        if ports_free(ports, sysids=sysids):
            return ports
    raise RuntimeError("no free range of UDP ports on loopback")
