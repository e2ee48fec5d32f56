"""Fuzzed MAVLink for tests and benchmarks (issue 11): every message of the ``common`` dialect
with random, extreme and non-finite fields, sent to a fleet's every input.

- :func:`fuzz_message`: one message of a type (pymavlink's ``mavlink_map``), each field drawn by
  its wire type: integers uniform or at their extremes (0, -1, the type's min and max), floats
  uniform, huge (±3.4e38, ±1e308 for doubles), tiny, ±0, NaN or ±inf, strings of random bytes
  (printable or not), arrays of such; the sender's system id from :data:`FUZZ_SYSIDS` (never
  the ground side's 245-255, which the vessels trust without signing, see
  :mod:`autopilot.vessel.senders`) or the simulator's 250, any component.
- :func:`fuzz_frames`: a datagram of one to three such frames (MAVLink 2, occasionally 1),
  sometimes cut short or with a flipped byte.
- :class:`FuzzedFleet`: the in-process fleet (:class:`sim.inprocess.InProcessFleet`) with
  ``per_step`` fuzzed datagrams given to every core's ``receive`` on every link between steps,
  from stranger addresses (:data:`FUZZ_ADDRS`: a datagram over UDP cannot forge its source
  address); what the cores answer to those addresses is dropped (it would go back to the
  fuzzer), the rest goes on as usual. It counts what it sent (:attr:`FuzzedFleet.sent`).
- :func:`udp_ports_of`: the UDP ports a process has bound (``/proc``), to find a vessel's
  ephemeral simulator-link port from outside.

A fuzzed run of the fleet must fly as the plain run does: same completion, same formation.
"""

from __future__ import annotations

import math
import os
import random
import struct
from collections import Counter
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from sim.inprocess import InProcessFleet, Link

#: Every message of the common dialect, by name.
COMMON_MESSAGES: tuple[type, ...] = tuple(sorted(mavlink.mavlink_map.values(), key=lambda c: c.msgname))
#: Senders a fuzzer claims to be: anyone but the ground side (245-255), plus the simulator's 250.
FUZZ_SYSIDS: tuple[int, ...] = (*range(0, 245), 250)
#: Per link, the messages it takes and who would send them: half of the in-process fuzz claims
#: them (the simulator's identity, a fleet vessel's sysid), so that it reaches past the first checks.
_BY_NAME = {c.msgname: c for c in COMMON_MESSAGES}
TARGETED_MESSAGES = {
    Link.SIM: tuple(_BY_NAME[n] for n in ("HIL_STATE_QUATERNION", "OBSTACLE_DISTANCE", "HEARTBEAT")),
    Link.PEER: tuple(_BY_NAME[n] for n in ("GLOBAL_POSITION_INT", "MISSION_COUNT", "MISSION_ITEM_INT",
                                           "MISSION_CLEAR_ALL", "MISSION_ACK", "MISSION_REQUEST_INT")),
    Link.GCS: tuple(_BY_NAME[n] for n in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_COUNT",
                                          "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL",
                                          "MISSION_SET_CURRENT", "PARAM_SET", "PARAM_REQUEST_LIST", "HEARTBEAT")),
}
#: Where fuzzed datagrams come from in the in-process fleet (nobody's address in the fleet).
FUZZ_ADDRS: tuple[tuple[str, int], ...] = tuple(("127.0.0.1", 60_000 + i) for i in range(8))

_INT_RANGES = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
               "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
               "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
_FLOAT32_MAX = 3.4028234e38
_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-45, -1e-45, 1.0, -1.0)


def _int(rng: random.Random, lo: int, hi: int) -> int:
    r = rng.random()
    if r < 0.3:
        return rng.choice((lo, hi, 0, min(hi, 1), max(lo, -1) if lo < 0 else hi // 2))
    return rng.randint(lo, hi)


def _float(rng: random.Random, *, double: bool) -> float:
    r = rng.random()
    big = 1e308 if double else _FLOAT32_MAX
    if r < 0.35:
        return rng.choice(_SPECIAL_FLOATS + (big, -big))
    if r < 0.6:
        return rng.uniform(-big, big)
    return rng.uniform(-1e4, 1e4)


def _field(rng: random.Random, wire_type: str, length: int):
    if wire_type == "char":
        n = rng.randint(0, length)
        if rng.random() < 0.5:
            return "".join(rng.choice("ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789 ") for _ in range(n)).encode()
        return bytes(rng.randrange(256) for _ in range(n))
    one = ((lambda: _float(rng, double=wire_type == "double")) if wire_type in ("float", "double")
           else (lambda: _int(rng, *_INT_RANGES[wire_type])))
    return [one() for _ in range(length)] if length else one()


def fuzz_message(rng: random.Random, cls: type) -> mavlink.MAVLink_message:
    """One ``cls`` message with every field fuzzed (see the module's docstring)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    values = [_field(rng, t, lengths[name]) for name, t in zip(cls.fieldnames, cls.fieldtypes)]
    return cls(*values)


def fuzz_frames(rng: random.Random, *, messages: tuple[type, ...] = COMMON_MESSAGES,
                sysids: tuple[int, ...] = FUZZ_SYSIDS, compids: tuple[int, ...] = tuple(range(256)),
                ) -> tuple[bytes, list[str]]:
    """A datagram of 1-3 fuzzed frames (and the message types in it), sometimes damaged."""
    data, names = b"", []
    for _ in range(rng.choice((1, 1, 1, 2, 3))):
        cls = rng.choice(messages)
        mav = mavlink.MAVLink(None, srcSystem=rng.choice(sysids), srcComponent=rng.choice(compids))
        if rng.random() < 0.1:
            mav.WIRE_PROTOCOL_VERSION = "1.0"
        try:
            data += bytes(fuzz_message(rng, cls).pack(mav))
        except (struct.error, OverflowError, ValueError, TypeError):  # not every draw encodes (e.g. a MAVLink 1 msgid > 255)
            continue
        names.append(cls.msgname)
    r = rng.random()
    if data and r < 0.05:
        data = data[:rng.randrange(len(data))]
    elif data and r < 0.1:
        i = rng.randrange(len(data))
        data = data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:]
    return data, names


def parse(data: bytes) -> list[mavlink.MAVLink_message]:
    """What a receiving endpoint makes of a datagram (pymavlink's robust parser; bad frames
    skipped, as the link counts and drops them)."""
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    try:
        msgs = mav.parse_buffer(data) or []
    except Exception:  # pymavlink raises many types on damaged input; the link drops it too  # noqa: BLE001
        return []
    return [m for m in msgs if m.get_type() != "BAD_DATA"]


class FuzzedFleet(InProcessFleet):
    """The in-process fleet with ``per_step`` fuzzed datagrams to every core on every link each
    step from ``start_s`` of simulation time on (see the module's docstring)."""

    def __init__(self, scenario, *, seed: int, per_step: int = 1, start_s: float = 1.0, **kwargs) -> None:
        super().__init__(scenario, **kwargs)
        self.rng = random.Random(seed)
        self.per_step, self.start_s = per_step, start_s
        #: datagrams sent, and messages by type
        self.sent = 0
        self.sent_by_type: Counter[str] = Counter()
        self.undecodable = 0

    def _timers(self) -> None:
        super()._timers()
        if self._now < self.start_s:
            return
        fleet = tuple(self.sysids)
        claims = {Link.SIM: dict(sysids=(250,), compids=(1,)), Link.PEER: dict(sysids=fleet, compids=(1,)),
                  Link.GCS: dict(sysids=FUZZ_SYSIDS, compids=(0, 1, 190))}
        for sysid, core in self.cores.items():
            for link in Link:
                for _ in range(self.per_step):
                    targeted = self.rng.random() < 0.5
                    data, names = (fuzz_frames(self.rng, messages=TARGETED_MESSAGES[link], **claims[link]) if targeted
                                   else fuzz_frames(self.rng))
                    self.sent += 1
                    self.sent_by_type.update(names)
                    source = self.rng.choice(FUZZ_ADDRS)
                    msgs = parse(data)
                    self.undecodable += not msgs
                    for msg in msgs:
                        out = core.receive(link, msg, source, self._now)
                        out.transmits[:] = [t for t in out.transmits if t.to not in FUZZ_ADDRS]
                        self._route(sysid, out)
        self._deliver_all()


def udp_ports_of(pid: int) -> list[int]:
    """The local UDP ports process ``pid`` has sockets bound on (Linux ``/proc``; [] if gone)."""
    try:
        inodes = set()
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
        ports = []
        for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                ports.append(int(cols[1].split(":")[1], 16))
        return sorted(ports)
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return []
