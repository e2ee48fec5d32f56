"""A real MQTT broker for tests: Debian's mosquitto on a free loopback port.

:class:`Mosquitto` writes a config file (``listener PORT 127.0.0.1``, ``allow_anonymous true``,
``persistence false``), starts ``/usr/sbin/mosquitto -c FILE``, waits until the port accepts
TCP connections, and stops (SIGTERM, then SIGKILL) or restarts it on the same port. Tests skip
with a clear reason only when the binary is absent (:func:`mosquitto_binary`).
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from pathlib import Path

DEBIAN_PATH = Path("/usr/sbin/mosquitto")


def mosquitto_binary() -> Path | None:
    """The mosquitto executable (Debian's path, else on PATH), or None."""
    if DEBIAN_PATH.is_file():
        return DEBIAN_PATH
    found = shutil.which("mosquitto")
    return Path(found) if found else None


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Mosquitto:
    """One broker process; ``url`` is ``mqtt://127.0.0.1:PORT``; its log is ``log_path``."""

    def __init__(self, *, binary: Path, work_dir: Path, port: int | None = None) -> None:
        self.binary = binary
        self.port = port or free_tcp_port()
        self.work_dir = work_dir
        self.config_path = work_dir / "mosquitto.conf"
        self.log_path = work_dir / "mosquitto.log"
        self._proc: subprocess.Popen | None = None
        work_dir.mkdir(parents=True, exist_ok=True)
        self.config_path.write_text(
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\npersistence false\n", encoding="utf-8")

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self, *, timeout_s: float = 10.0) -> None:
        """Start the broker and return once it accepts connections; raises RuntimeError with
        its log if it exits or does not listen within ``timeout_s``."""
        assert not self.running, "already running"
        log = open(self.log_path, "ab")
        try:
            self._proc = subprocess.Popen([str(self.binary), "-c", str(self.config_path)],
                                          stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        finally:
            log.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited with {self._proc.returncode}: {self.log_text()}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"mosquitto did not listen on {self.port} within {timeout_s:g} s: {self.log_text()}")

    def stop(self, *, timeout_s: float = 5.0) -> None:
        """Stop the broker (SIGTERM, SIGKILL after ``timeout_s``); no-op if not running."""
        proc, self._proc = self._proc, None
        if proc is None or proc.poll() is not None:
            return
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)

    def restart(self, *, timeout_s: float = 10.0) -> None:
        self.stop()
        self.start(timeout_s=timeout_s)

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")[-2000:]
        except FileNotFoundError:
            return "(no log)"
