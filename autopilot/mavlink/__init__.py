"""The MAVLink wire: everything that knows MAVLink's bytes and units.

The UDP endpoint and its codec (:mod:`.link`), the tlog writer, the simulator link's HIL
conventions (:mod:`.hil`), the telemetry encoders (:mod:`.telemetry`), the Rover mode table
(:mod:`.modes`) and both sides of the mission protocol (:mod:`.mission_server`,
:mod:`.mission_client`). Conversions between SI and MAVLink's degE7, cm/s, cdeg and ms happen
here and nowhere deeper. Imports only :mod:`autopilot.state`, :mod:`autopilot.geo` and
:mod:`autopilot.units` of this project.
"""
