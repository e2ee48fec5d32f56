"""The ground side: the ground station, the fleet launcher, the MQTT bridge, mission files,
and the run's report and figures. Talks to vessels only over MAVLink; never imports
:mod:`autopilot.vessel`.
"""
