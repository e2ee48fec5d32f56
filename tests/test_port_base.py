"""One fleet per port base and no orphans: a launcher locks its base and checks every port of it
before it starts anything (a second launcher is one line and exit 2, and the first fleet's
vessels hear nothing from it); the launcher talks only to vessels that report its fleet id;
every process of a fleet dies with its launcher, even on SIGKILL."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import time
from types import SimpleNamespace

import pytest

from autopilot.ground.fleet_identity import ForeignFleet, check_fleet, format_fleet_id, parse_fleet_id
from autopilot.ground.fleet_lock import PortBaseBusy, claim_port_base
from autopilot.ports import FleetPorts
from test_fleet import (
    LEADER_AND_FOLLOWER, bound_ports, fleetpilot, kill_leftovers, processes_mentioning, stop, wait_for_line,
)


def test_a_claimed_base_cannot_be_claimed_again_and_a_taken_port_is_named(fleet_ports):
    with claim_port_base(fleet_ports, [1, 2]):
        with pytest.raises(PortBaseBusy, match=rf"^port base {fleet_ports.port_base} is in use by another fleet "
                                               rf"\(pid {os.getpid()}\)$"):
            claim_port_base(fleet_ports, [1, 2])
    with claim_port_base(fleet_ports, [1, 2]):  # released: free again
        pass
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", fleet_ports.vessel_peer(2)))
        with pytest.raises(PortBaseBusy, match=f"port {fleet_ports.vessel_peer(2)} \\(vessel 2's peer port\\)"):
            claim_port_base(fleet_ports, [1, 2])
    with claim_port_base(fleet_ports, [1, 2]):  # a refused claim holds nothing
        pass


def test_fleet_ids_are_hex_and_a_foreign_vessel_is_refused():
    assert parse_fleet_id(format_fleet_id(0x00AB_CDEF_0123_4567)) == 0x00AB_CDEF_0123_4567
    for bad in ("", "xyz", "1" * 17, "-1"):
        with pytest.raises(ValueError):
            parse_fleet_id(bad)

    class Station:  # answers REQUEST_MESSAGE AUTOPILOT_VERSION with each vessel's uid
        def __init__(self, uids):
            self.uids = uids

        async def request_message(self, sysid, message_id, reply_type, *, timeout_s):
            assert (message_id, reply_type) == (148, "AUTOPILOT_VERSION")
            return SimpleNamespace(uid=self.uids[sysid])

    asyncio.run(check_fleet(Station({1: 7, 2: 7}), [1, 2], fleet_id=7))
    with pytest.raises(ForeignFleet, match="vessel 2 belongs to another fleet"):
        asyncio.run(check_fleet(Station({1: 7, 2: 8}), [1, 2], fleet_id=7))


@pytest.mark.e2e
def test_a_second_run_on_the_base_of_a_running_fleet_is_exit_2_and_touches_nothing(write_scenario, tmp_path,
                                                                                   fleet_ports):
    path = write_scenario(LEADER_AND_FOLLOWER)
    first_out, second_out = tmp_path / "first", tmp_path / "second"
    first = subprocess.Popen(fleetpilot("run", path, "--out", first_out, "--port-base", fleet_ports.port_base,
                                        "--speedup", "1", "--no-plots"),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    try:
        wait_for_line(first, "started: leader 1 AUTO", timeout_s=120, seen=seen)
        second = subprocess.run(fleetpilot("run", path, "--out", second_out, "--port-base", fleet_ports.port_base),
                                capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stdout + second.stderr
        assert second.stderr.strip() == (f"fleetpilot run: port base {fleet_ports.port_base} is in use by another "
                                         f"fleet (pid {first.pid})")
        assert not second_out.exists() and processes_mentioning(str(second_out)) == []
        up = subprocess.run(fleetpilot("up", path, "--port-base", fleet_ports.port_base),
                            capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert up.returncode == 2 and "is in use by another fleet" in up.stderr
        time.sleep(1.0)
        assert first.poll() is None  # the first fleet flies on
        for sysid in (1, 2):  # armed and started once: by their own launcher only
            log = (first_out / f"vessel-{sysid}.log").read_text()
            assert log.count(": Armed") == 1, log
        assert (first_out / "vessel-1.log").read_text().count("Planning DIRECT route") == 1
    finally:
        stop(first)
        first.stdout.close()
        kill_leftovers(str(first_out))


@pytest.mark.e2e
def test_a_launcher_killed_with_sigkill_leaves_no_process_and_no_port(write_scenario, tmp_path, fleet_ports):
    path = write_scenario(LEADER_AND_FOLLOWER)
    out = tmp_path / "out"
    proc = subprocess.Popen(fleetpilot("run", path, "--out", out, "--port-base", fleet_ports.port_base,
                                       "--speedup", "1", "--no-plots"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[str] = []
    try:
        wait_for_line(proc, "started: leader 1 AUTO", timeout_s=120, seen=seen)
        assert len([c for _, c in processes_mentioning(str(out)) if " -m autopilot run " not in c]) == 3
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and (processes_mentioning(str(out))
                                               or bound_ports(fleet_ports, [1, 2])):
            time.sleep(0.1)
        assert processes_mentioning(str(out)) == []
        assert bound_ports(fleet_ports, [1, 2]) == []
        with claim_port_base(fleet_ports, [1, 2]):  # and the base is free for the next fleet
            pass
    finally:
        stop(proc)
        proc.stdout.close()
        kill_leftovers(str(out))
