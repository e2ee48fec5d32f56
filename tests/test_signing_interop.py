"""A signed fleet flown with the real MAVProxy (headless, its commands on standard input):
with ``signing key PASS`` it changes mode, arms and reads parameters; without the key, or with
a wrong one, the vessel refuses its commands (the mode stays); ``signing setup PASS`` on an
unsigned vessel sets the key (SETUP_SIGNING), after which an unsigned client is refused.

The vessel's mode and armed state are read by a separate signed observer (pymavlink's own
signing), not from MAVProxy's prompt."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import textwrap
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.modes import Mode
from autopilot.mavlink.signing import PASSPHRASE_ENV, allow_unsigned, key_of_passphrase
from autopilot.ports import FleetPorts
from test_fleet import LEADER_ONLY

pytestmark = [pytest.mark.interop, pytest.mark.skipif(shutil.which("mavproxy.py") is None,
                                                      reason="MAVProxy is in the test extra")]

PASSPHRASE = "correct-horse-battery-staple"  # one word: MAVProxy takes the first word
SOLO = LEADER_ONLY  # one leader, "solo"
HOLD, GUIDED = int(Mode.HOLD), int(Mode.GUIDED)


class Fleet:
    """``fleetpilot up`` as a subprocess (in ``folder``); always :meth:`stop` it."""

    def __init__(self, folder: Path, ports: FleetPorts, *, passphrase: str | None) -> None:
        self.folder, self.ports = folder, ports
        scenario = folder / "solo.toml"
        scenario.write_text(textwrap.dedent(SOLO), encoding="utf-8")
        argv = [sys.executable, "-m", "autopilot", "up", str(scenario), "--port-base", str(ports.port_base),
                "--speedup", "2"]
        if passphrase is not None:
            (folder / "passphrase").write_text(passphrase + "\n", encoding="utf-8")
            argv += ["--signing-passphrase-file", str(folder / "passphrase")]
        env = {k: v for k, v in os.environ.items() if k != PASSPHRASE_ENV}
        self.proc = subprocess.Popen(argv, cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=env)
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "Ctrl-C stops the fleet" in line:
                return
        self.stop()
        raise AssertionError("fleetpilot up did not come up:\n" + "".join(lines))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()

    def state_file(self) -> Path:
        [path] = self.folder.glob("runs/solo-up-*/state/vessel-1/signing.json")
        return path


class MavProxy:
    """The real ``mavproxy.py``, headless, fed commands on stdin; its output kept line by line."""

    def __init__(self, folder: Path, master: str, *, startup: str | None = None) -> None:
        argv = ["mavproxy.py", f"--master={master}", "--source-system=255"]
        if startup is not None:
            argv.append(f"--cmd={startup}")
        self.proc = subprocess.Popen(argv, cwd=folder, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, *, timeout_s: float = 20.0, start: int = 0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.lines[start:]:
                if re.search(pattern, line):
                    return line
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {pattern!r}:\n" + "\n".join(self.lines[-40:]))

    def saw(self, pattern: str, *, start: int = 0) -> bool:
        return any(re.search(pattern, line) for line in self.lines[start:])

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=10)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=5)
        for pipe in (self.proc.stdin, self.proc.stdout):
            try:
                pipe.close()
            except BrokenPipeError:
                pass


def vessel_state(ports: FleetPorts, passphrase: str | None, *, timeout_s: float = 10.0) -> tuple[int, bool]:
    """(custom_mode, armed) from vessel 1's HEARTBEAT, as a signed (or unsigned) MAVLink 2
    client sees it (pymavlink's codec and its own signing on a plain UDP socket)."""
    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    if passphrase is not None:  # what pymavlink's mavutil setup_signing does
        mav.signing.secret_key = key_of_passphrase(passphrase)
        mav.signing.sign_outgoing = True
        mav.signing.allow_unsigned_callback = allow_unsigned
        mav.signing.link_id = 9
        mav.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.5)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            sock.sendto(mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav),
                        (ports.host, ports.vessel_gcs(1)))
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.type != mavlink.MAV_TYPE_GCS:
                    return msg.custom_mode, bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        raise AssertionError("no heartbeat from vessel 1")
    finally:
        sock.close()


@pytest.fixture
def start_fleet(tmp_path, fleet_ports):
    """``start_fleet(passphrase)``: a ``fleetpilot up`` of one vessel, signed with it (None:
    unsigned); stopped after the test."""
    fleets: list[Fleet] = []

    def start(passphrase: str | None) -> Fleet:
        fleets.append(Fleet(tmp_path, fleet_ports, passphrase=passphrase))
        return fleets[-1]

    try:
        yield start
    finally:
        for fleet in fleets:
            fleet.stop()


def test_mavproxy_with_the_key_changes_mode_arms_and_reads_parameters(start_fleet, tmp_path):
    ports = start_fleet(PASSPHRASE).ports
    mp = MavProxy(tmp_path, f"udpout:{ports.host}:{ports.vessel_gcs(1)}", startup=f"signing key {PASSPHRASE}")
    try:
        mp.wait_for("Setup signing key")
        mp.wait_for("Detected vehicle 1:1")
        mp.send("mode GUIDED")
        mp.wait_for("DO_SET_MODE: ACCEPTED")
        mp.send("arm throttle")
        mp.wait_for("COMPONENT_ARM_DISARM: ACCEPTED")
        mp.wait_for(r"Received \d+ parameters", timeout_s=60)
        mark = len(mp.lines)
        mp.send("param show CRUISE_SPEED")
        assert re.search(r"CRUISE_SPEED\s+[\d.]+", mp.wait_for("CRUISE_SPEED", start=mark))
    finally:
        mp.close()
    assert vessel_state(ports, PASSPHRASE) == (GUIDED, True)
    with pytest.raises(AssertionError, match="no heartbeat"):
        vessel_state(ports, None, timeout_s=3.0)


@pytest.mark.parametrize("startup", [None, "signing key not-the-passphrase"], ids=["no-key", "wrong-key"])
def test_mavproxy_without_the_key_is_refused(start_fleet, tmp_path, startup):
    ports = start_fleet(PASSPHRASE).ports
    assert vessel_state(ports, PASSPHRASE) == (HOLD, False)
    # it listens where every vessel streams: it hears the signed telemetry (MAVProxy accepts
    # unsigned and unknown signatures by default) and answers the vessel's address
    mp = MavProxy(tmp_path, f"udpin:{ports.host}:{ports.gcs_output}", startup=startup)
    try:
        mp.wait_for("Detected vehicle 1:1")
        mark = len(mp.lines)
        mp.send("mode GUIDED")
        mp.send("arm throttle")
        time.sleep(4.0)  # MAVProxy's command retries come and go
        assert not mp.saw("COMMAND_ACK", start=mark), mp.lines[mark:]
    finally:
        mp.close()
    assert vessel_state(ports, PASSPHRASE) == (HOLD, False)


def test_mavproxy_signing_setup_sets_the_key_then_unsigned_clients_are_refused(start_fleet, tmp_path):
    fleet = start_fleet(None)
    ports = fleet.ports
    assert vessel_state(ports, None) == (HOLD, False)  # unsigned: anyone is heard
    mp = MavProxy(tmp_path, f"udpout:{ports.host}:{ports.vessel_gcs(1)}")
    try:
        mp.wait_for("Detected vehicle 1:1")
        mp.send(f"signing setup {PASSPHRASE}")
        mp.wait_for("Sent secret_key")
        mp.wait_for("Signing key set")  # the vessel's STATUSTEXT, signed, accepted by MAVProxy
        mp.send("mode GUIDED")
        mp.wait_for("DO_SET_MODE: ACCEPTED")
    finally:
        mp.close()
    assert vessel_state(ports, PASSPHRASE) == (GUIDED, False)
    with pytest.raises(AssertionError, match="no heartbeat"):
        vessel_state(ports, None, timeout_s=3.0)  # refused: the vessel does not even hear it
    unsigned = MavProxy(tmp_path, f"udpin:{ports.host}:{ports.gcs_output}")
    try:
        unsigned.wait_for("Detected vehicle 1:1")
        mark = len(unsigned.lines)
        unsigned.send("mode HOLD")
        time.sleep(3.0)
        assert not unsigned.saw("COMMAND_ACK", start=mark)
    finally:
        unsigned.close()
    assert vessel_state(ports, PASSPHRASE) == (GUIDED, False)
    assert key_of_passphrase(PASSPHRASE).hex() in fleet.state_file().read_text(encoding="utf-8")


def test_fleetpilot_gcs_signs_with_the_key_and_without_it_is_refused_in_one_line(start_fleet, tmp_path):
    """The probe "commands from anyone": DISARM and HOLD without the key get no answer."""
    ports = start_fleet(PASSPHRASE).ports
    connect = ["--connect", f"udpin:{ports.host}:{ports.gcs_output}"]

    def gcs(action: str, passphrase: str | None) -> subprocess.CompletedProcess:
        env = {k: v for k, v in os.environ.items() if k != PASSPHRASE_ENV}
        if passphrase is not None:
            env[PASSPHRASE_ENV] = passphrase
        return subprocess.run([sys.executable, "-m", "autopilot", "gcs", action, *connect], capture_output=True,
                              text=True, timeout=60, cwd=tmp_path, env=env)

    for action in ("arm", "hold"):
        refused = gcs(action, None)
        assert refused.returncode == 1 and refused.stderr.count("\n") == 1, refused.stderr
        assert "no COMMAND_ACK" in refused.stderr
    assert gcs("arm", PASSPHRASE).returncode == 0
    for action in ("disarm", "hold"):
        refused = gcs(action, "not-the-passphrase")
        assert refused.returncode == 1 and refused.stderr.count("\n") == 1, refused.stderr
    assert vessel_state(ports, PASSPHRASE) == (HOLD, True)
