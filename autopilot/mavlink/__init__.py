"""The MAVLink wire: everything that knows MAVLink's bytes and units.

The UDP endpoint (:mod:`.link`), the frame codec (:mod:`.codec`), the tlog recorder
(:mod:`.tlog`), the simulator link's HIL conventions (:mod:`.hil`), the telemetry encoders
(:mod:`.telemetry`), GLOBAL_POSITION_INT (:mod:`.position`), the raw mission items
(:mod:`.mission_items`), the Rover mode table (:mod:`.modes`) and both sides of the mission
protocol (:mod:`.mission_server`, :mod:`.mission_client`), a frame relayed in a TUNNEL (:mod:`.tunnel`). Conversions between SI and
MAVLink's degE7, cm/s, cdeg and ms happen here and nowhere deeper. Imports only the
foundations (:mod:`autopilot.state`, :mod:`autopilot.geo`, :mod:`autopilot.units`) of this
project; the one exception, the mission server's waypoint check against the chart, is listed
in ``tests/test_architecture.py``.
"""
