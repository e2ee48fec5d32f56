"""The lockstep's frames to the vessels, each step: one datagram per vessel with its radio
deliveries (whole frames of other vessels, as they were sent), then OBSTACLE_DISTANCE, then
HIL_STATE_QUATERNION, both encoded with :mod:`autopilot.mavlink.hil` (the simulator's hottest
encoding: framed from constructor arguments, no message objects)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.hil import hil_state_args, obstacle_distance_args
from autopilot.mavlink.link import MavEndpoint
from autopilot.state import NavState
from sim.lockstep_links import VesselLink
from sim.world import World


def send_frames(ep: MavEndpoint, world: World, links: Mapping[int, VesselLink], scans: Sequence[np.ndarray],
                navs: Mapping[int, NavState], *, deliveries: Mapping[int, list[bytes]] | None = None,
                skip: set[int] = frozenset()) -> None:
    """Each vessel with a known address its datagram (``scans`` in ``world.sysids`` order,
    ranges in metres); a vessel in ``skip`` (it answered this instant already) gets its
    deliveries alone, if any."""
    geo, range_m = world.geo, world.sensor.range_m
    for i, sysid in enumerate(world.sysids):
        addr = links[sysid].addr
        if addr is None:
            continue
        heard = deliveries.get(sysid) if deliveries else None
        if sysid in skip:
            if heard:
                ep.send_frames(heard, addr)
            continue
        nav = navs[sysid]
        ep.send_args_together([
            (mavlink.MAVLink_obstacle_distance_message, obstacle_distance_args(
                time_s=nav.time_s, distances_m=scans[i], max_range_m=range_m)),
            (mavlink.MAVLink_hil_state_quaternion_message, hil_state_args(
                time_s=nav.time_s, xy_m=nav.xy_m, heading_rad=nav.heading_rad, vel_xy_mps=nav.vel_xy_mps,
                yaw_rate_radps=nav.yaw_rate_radps, water_speed_mps=nav.water_speed_mps, geo=geo)),
        ], addr, prefix=heard)
