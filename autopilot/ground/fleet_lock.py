"""One fleet per port base: the launcher's lock on its base, held for its lifetime.

:func:`claim_port_base` first takes an exclusive ``fcntl.flock`` on
``<temp dir>/fleetpilot-port-base-<N>.lock`` (the holder's pid written in it), then checks that
every port of the base the fleet will use can be bound now (:func:`autopilot.ports.busy_ports`).
A base held by another launcher, or any port of it taken, raises :class:`PortBaseBusy` with one
line saying which. The kernel releases the lock when the holder exits however it ends (even on
SIGKILL), so a stale lock file never blocks a base; the file descriptor is not inherited by the
fleet's processes.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from autopilot.ports import FleetPorts, busy_ports


class PortBaseBusy(Exception):
    """The port base is in use; ``str()`` is one line."""


def lock_path(port_base: int) -> Path:
    return Path(tempfile.gettempdir()) / f"fleetpilot-port-base-{port_base}.lock"


@dataclass
class PortBaseLock:
    """A held lock on a port base; :meth:`release` (idempotent) gives it up."""

    port_base: int
    fd: int | None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor drops the flock
            self.fd = None

    def __enter__(self) -> "PortBaseLock":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def claim_port_base(ports: FleetPorts, sysids: Iterable[int]) -> PortBaseLock:
    """Lock ``ports.port_base`` and check its ports for ``sysids``; raises :class:`PortBaseBusy`."""
    path = lock_path(ports.port_base)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise PortBaseBusy(f"port base {ports.port_base}: cannot open its lock file {path}: {exc.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode("ascii", errors="replace").strip() or "?"
        os.close(fd)
        raise PortBaseBusy(f"port base {ports.port_base} is in use by another fleet (pid {holder})") from None
    lock = PortBaseLock(port_base=ports.port_base, fd=fd)
    busy = busy_ports(ports, sysids=sysids)
    if busy:
        lock.release()
        port, what = busy[0]
        raise PortBaseBusy(f"port base {ports.port_base}: port {port} ({what}) is in use by another fleet or program")
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
    return lock
