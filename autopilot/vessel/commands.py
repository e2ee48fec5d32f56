"""The vessel's commands from the ground station: COMMAND_LONG / COMMAND_INT (answered with a
COMMAND_ACK to the sender, then, for the commands that ask for a message, that message),
SET_MODE (acknowledged as ArduPilot does, with a COMMAND_ACK for message id 11) and
MISSION_SET_CURRENT.

| command | what it does | refused (MAV_RESULT) |
|---|---|---|
| COMPONENT_ARM_DISARM (400) | p1 1 arm, 0 disarm; p2 21196 forces arming | no simulator state: FAILED (PreArm text); p1 not 0/1: DENIED |
| DO_SET_MODE (176) | p1 base mode (CUSTOM_MODE_ENABLED), p2 Rover mode | not custom: UNSUPPORTED; a mode not flown, or the helm refuses: DENIED |
| MISSION_START (300) | AUTO from item p1 (or the current one; item 1 after a completed mission) | no mission: DENIED |
| DO_SET_MISSION_CURRENT (224) | the item AUTO heads for (p1, at least 1) | not an item: DENIED |
| NAV_RETURN_TO_LAUNCH (20) | RTL | as DO_SET_MODE |
| REQUEST_MESSAGE (512) | p1 the message id (of :data:`autopilot.vessel.streams.REQUESTABLE`) after the ACK | unknown id: UNSUPPORTED; no position yet: DENIED |
| SET_MESSAGE_INTERVAL (511) | accepted; the streams' rates are fixed | |
| GET_HOME_POSITION (410) | HOME_POSITION after the ACK | |
| REQUEST_AUTOPILOT_CAPABILITIES (520) | AUTOPILOT_VERSION after the ACK | |

Anything else: UNSUPPORTED. Parameters that must be whole numbers and are not (or are not
finite) are DENIED.

**Who may command** (after ArduPilot's ``SYSID_MYGCS``; :mod:`autopilot.vessel.senders`): a command
that changes what the vessel does (every command above but the read-only REQUEST_MESSAGE,
SET_MESSAGE_INTERVAL, GET_HOME_POSITION and REQUEST_AUTOPILOT_CAPABILITIES), SET_MODE and
MISSION_SET_CURRENT are taken only from the parameter ``SYSID_MYGCS`` (default 255) or from the
ground side's system ids (245-255: 255 QGroundControl, MAVProxy, ``fleetpilot
gcs`` and the launcher's ground station; 245 the MQTT bridge). Anyone else gets
MAV_RESULT_DENIED and a STATUSTEXT (once per sender). A ground station with another id sets
``SYSID_MYGCS`` to it (from an accepted one, or in the scenario's ``[params]``). The same rule
guards the vessel's other writes: mission uploads and clears (``CommandSenders`` is the
mission server's ``accept_from``: MAV_MISSION_DENIED) and PARAM_SET (the value in force is
sent back, unchanged).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink import telemetry
from autopilot.mavlink.link import Address
from autopilot.mavlink.modes import Mode, mode_name
from autopilot.vessel.output import CoreOutput, Link, To
from autopilot.vessel.parameters import for_vessel
from autopilot.vessel.senders import READ_ONLY_COMMANDS, sender_may_command
from autopilot.vessel.streams import REQUESTABLE

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming past the pre-arm checks.
FORCE_ARM_MAGIC = 21196
#: The command messages this service takes.
COMMAND_MESSAGES = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_SET_CURRENT"})

Params4 = tuple[float, float, float, float]
#: a command's result, and the message to send right after its COMMAND_ACK (if any)
Outcome = tuple[int, mavlink.MAVLink_message | None]


def finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def as_int(value: float) -> int | None:
    """A command parameter as an integer, or None when it is not a finite whole number."""
    if not finite(value) or abs(value) > 2**31 or value != round(value):
        return None
    return int(value)


class CommandService:
    """Commands, mode and current-item changes; acts on the core's helm."""

    def __init__(self, core: "VesselCore") -> None:
        self.core = core
        #: senders refused (each reported once)
        self.refused_senders: set[int] = set()
        self._handlers: dict[int, Callable[[CoreOutput, Params4, float], Outcome]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._set_mode_command,
            mavlink.MAV_CMD_MISSION_START: self._mission_start,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_current_command,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda out, p, now: (
                self.set_mode(out, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.RTL, now), None),
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: lambda out, p, now: (mavlink.MAV_RESULT_ACCEPTED, None),
            mavlink.MAV_CMD_GET_HOME_POSITION: lambda out, p, now: (
                mavlink.MAV_RESULT_ACCEPTED, self.core.telemetry.home_position(now)),
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda out, p, now: (
                mavlink.MAV_RESULT_ACCEPTED, telemetry.autopilot_version(sysid=self.core.sysid, uid=self.core.fleet_id)),
        }

    def handle(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address, now: float) -> None:
        """A message of :data:`COMMAND_MESSAGES` from the ground station at ``addr``."""
        mtype = msg.get_type()
        sysid = self.core.sysid
        src = msg.get_srcSystem()
        trusted = sender_may_command(src, mygcs_sysid=int(self.core.params["SYSID_MYGCS"]))
        if mtype == "SET_MODE":
            if msg.target_system == sysid:
                result = self.set_mode(out, msg.base_mode, msg.custom_mode, now) if trusted else self.refuse(out, src)
                out.send(Link.GCS, mavlink.MAVLink_command_ack_message(
                    mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), addr)
        elif mtype == "MISSION_SET_CURRENT":
            if msg.target_system in (0, sysid):
                if trusted:
                    self.set_current(out, msg.seq, now)
                else:
                    self.refuse(out, src)
        elif for_vessel(msg, sysid):
            command = int(msg.command)
            handler = self._handlers.get(command)
            if handler is not None and not trusted and command not in READ_ONLY_COMMANDS:
                result, follow_up = self.refuse(out, src), None
            else:
                result, follow_up = (mavlink.MAV_RESULT_UNSUPPORTED, None) if handler is None else handler(
                    out, (msg.param1, msg.param2, msg.param3, msg.param4), now)
            out.send(Link.GCS, mavlink.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), addr)
            if follow_up is not None:
                out.send(Link.GCS, follow_up, addr)

    def refuse(self, out: CoreOutput, src_sysid: int) -> int:
        """MAV_RESULT_DENIED for a sender that may not command; a STATUSTEXT the first time."""
        if src_sysid not in self.refused_senders:
            self.refused_senders.add(src_sysid)
            self.core.announce(out, mavlink.MAV_SEVERITY_WARNING,
                               f"Command refused from system {src_sysid}: not a ground station (SYSID_MYGCS "
                               f"{int(self.core.params['SYSID_MYGCS'])}, or 245-255)")
        return mavlink.MAV_RESULT_DENIED

    # -- mode and mission item -------------------------------------------------------------------
    def set_mode(self, out: CoreOutput, base_mode: int, custom_mode: int, now: float) -> int:
        core = self.core
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            core.announce(out, mavlink.MAV_SEVERITY_WARNING, "Set mode refused: only custom (Rover) modes")
            return mavlink.MAV_RESULT_UNSUPPORTED
        try:
            mode = Mode(custom_mode)
        except ValueError:
            core.announce(out, mavlink.MAV_SEVERITY_WARNING, f"Set mode refused: {mode_name(custom_mode)} unsupported")
            return mavlink.MAV_RESULT_DENIED
        reason = core.helm.set_mode(mode)
        if reason is not None:
            core.announce(out, mavlink.MAV_SEVERITY_WARNING, reason)
            return mavlink.MAV_RESULT_DENIED
        if mode == Mode.FOLLOW and core.pilot.follower is None:
            core.announce(out, mavlink.MAV_SEVERITY_NOTICE, "FOLLOW: the leader follows nobody: keeping station")
        core.handle_helm_events(out, core.helm.take_events(), now)
        core.send_heartbeats(out)
        return mavlink.MAV_RESULT_ACCEPTED

    def set_current(self, out: CoreOutput, seq: int, now: float) -> bool:
        core = self.core
        seq = max(1, seq)  # item 0 is home, not a target: start from item 1
        reason = core.helm.set_current(seq)
        if reason is not None:
            core.announce(out, mavlink.MAV_SEVERITY_WARNING, f"Set current refused: {reason}")
            return False
        core.handle_helm_events(out, core.helm.take_events(), now)
        out.send(Link.GCS, core.telemetry.mission_current(), To.GROUND_STATIONS)
        return True

    # -- the commands ----------------------------------------------------------------------------
    def _arm(self, out: CoreOutput, p: Params4, now: float) -> Outcome:
        core, helm = self.core, self.core.helm
        arm = as_int(p[0])
        if arm not in (0, 1):
            return mavlink.MAV_RESULT_DENIED, None
        if arm == 0:
            if helm.armed:
                helm.set_armed(False)
                core.announce(out, mavlink.MAV_SEVERITY_INFO, "Disarmed")
                out.send(Link.GCS, core.telemetry.heartbeat(), To.GROUND_STATIONS)
            return mavlink.MAV_RESULT_ACCEPTED, None
        if helm.armed:
            return mavlink.MAV_RESULT_ACCEPTED, None
        forced = finite(p[1]) and p[1] == FORCE_ARM_MAGIC
        if not forced and not core.failsafes.sim_live(now):
            core.announce(out, mavlink.MAV_SEVERITY_CRITICAL, "PreArm: no position (no simulator state)")
            return mavlink.MAV_RESULT_FAILED, None
        helm.set_armed(True)
        core.announce(out, mavlink.MAV_SEVERITY_INFO, "Armed" + (" (forced)" if forced else ""))
        out.send(Link.GCS, core.telemetry.heartbeat(), To.GROUND_STATIONS)
        return mavlink.MAV_RESULT_ACCEPTED, None

    def _set_mode_command(self, out: CoreOutput, p: Params4, now: float) -> Outcome:
        base, custom = as_int(p[0]), as_int(p[1])
        if base is None or custom is None:
            return mavlink.MAV_RESULT_DENIED, None
        return self.set_mode(out, base, custom, now), None

    def _mission_start(self, out: CoreOutput, p: Params4, now: float) -> Outcome:
        helm = self.core.helm
        if not helm.waypoints_xy_m:
            self.core.announce(out, mavlink.MAV_SEVERITY_WARNING, "Mission start refused: no mission")
            return mavlink.MAV_RESULT_DENIED, None
        first = as_int(p[0]) or 0
        if 1 <= first <= len(helm.waypoints_xy_m) and first != helm.current_seq:
            helm.set_current(first)
        if helm.mission_complete:
            helm.set_current(1)
        return self.set_mode(out, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.AUTO, now), None

    def _set_current_command(self, out: CoreOutput, p: Params4, now: float) -> Outcome:
        seq = as_int(p[0])
        if seq is None:
            return mavlink.MAV_RESULT_DENIED, None
        return (mavlink.MAV_RESULT_ACCEPTED if self.set_current(out, seq, now) else mavlink.MAV_RESULT_DENIED), None

    def _request_message(self, out: CoreOutput, p: Params4, now: float) -> Outcome:
        msg_id = as_int(p[0])
        name = REQUESTABLE.get(msg_id) if msg_id is not None else None
        if name is None:
            return mavlink.MAV_RESULT_UNSUPPORTED, None
        msg = self.core.telemetry.message(name, time_s=self.core.vessel_time_s(now), now=now)
        if msg is None:
            return mavlink.MAV_RESULT_DENIED, None  # no position yet
        return mavlink.MAV_RESULT_ACCEPTED, msg
