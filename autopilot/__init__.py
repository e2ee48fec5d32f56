"""fleetpilot's vessel autopilot: one asyncio process per surface vessel.

Modules are named for the noun they own (ArduPilot style): ``scenario`` (typed configuration),
``chart`` (occupancy grid and distance to land), ``geo`` (local frame <-> WGS84), ``planner``
(FMM / FMS routes), and the vessel's guidance, formation, avoidance, controllers, modes, link,
mission and params.

Frames and units everywhere: the local frame has x east, y north, in metres, from the
scenario's ``world.origin``; courses and headings are radians clockwise from north; SI inside,
MAVLink's degE7, cm/s and cdeg only at the link.
"""

__version__ = "0.1.0"
