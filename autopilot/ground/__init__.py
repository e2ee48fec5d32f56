"""The ground side: the ground station (:mod:`.station`, with what it knows of each vessel in
:mod:`.vessel_telemetry`, its mission transfers in :mod:`.mission_transfers` and its errors in
:mod:`.errors`), the live view's figures of progress (:mod:`.progress`), the fleet launcher
(:mod:`.launcher`), the MQTT bridge (:mod:`.bridge`, with :mod:`.mqtt_sessions`,
:mod:`.mqtt_topics`, :mod:`.shore_commands`, :mod:`.outbox`, :mod:`.sim_events`), mission files
(:mod:`.missionfile`), and the run's report and figures (:mod:`.report`, :mod:`.figures`).
Talks to vessels only over MAVLink; never imports :mod:`autopilot.vessel`.
"""
