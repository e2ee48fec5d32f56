"""fleetpilot: a MAVLink autopilot for a leader-follower formation of surface vessels.

The packages, bottom to top (a package imports only those above it in this list):

- foundations: :mod:`autopilot.units`, :mod:`autopilot.geo` (local frame <-> WGS84),
  :mod:`autopilot.state` (navigation state types), :mod:`autopilot.scenario` (typed
  configuration), :mod:`autopilot.ports` (the fleet's UDP ports);
- :mod:`autopilot.mavlink`: the wire (UDP endpoint, codec, tlog, HIL conventions, telemetry
  encoders, the Rover mode table, the mission protocol's two sides);
- :mod:`autopilot.navigation`: chart, planner, guidance, controllers, set-points, helm;
- :mod:`autopilot.formation`: slots and consensus, improved APF, peers, lookout, leader, follower;
- :mod:`autopilot.vessel`: the onboard vessel (sans-I/O core, its services, parameters, state
  directory, the asyncio process);
- :mod:`autopilot.ground`: ground station, launcher, MQTT bridge, mission files, reports;
- :mod:`autopilot.cli`: the ``fleetpilot`` command line.

The simulator (package ``sim``) uses the wire, the state types and the scenario's world.

Frames and units everywhere: the local frame has x east, y north, in metres, from the
scenario's ``world.origin``; courses and headings are radians clockwise from north; SI inside,
MAVLink's degE7, cm/s and cdeg only at the link.
"""

__version__ = "0.1.0"
