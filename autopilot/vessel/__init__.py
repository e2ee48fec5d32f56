"""The onboard vessel: the autopilot of one boat.

- :mod:`.core`: the sans-I/O vessel core (``VesselCore``: messages and times in, what to send
  out), composed of its services, one per protocol or concern:
  :mod:`.commands` (COMMAND_LONG/INT, SET_MODE, MISSION_SET_CURRENT), :mod:`.parameters` (the
  parameter protocol), :mod:`.missions` (the mission protocol and the stored mission),
  :mod:`.streams` (telemetry streams, their schedule, the ground-station addresses),
  :mod:`.route_delivery` (the leader's route to the followers, in versions, with :mod:`.backoff`),
  :mod:`.relay` (the leader's traffic relayed by followers), :mod:`.failsafe`;
  :mod:`.output` (what the core returns: transmits per link, plan jobs, log lines);
- :mod:`.pilot` (the pilot: lookout, formation role, helm), :mod:`.params` (the typed
  parameter table), :mod:`.persist` (the state directory);
- :mod:`.process`: the thin asyncio adapter (sockets, tasks, the planner's thread, signals,
  the clock), which ``fleetpilot vessel`` runs.
"""
