"""The onboard vessel: the autopilot of one boat.

The sans-I/O core (MAVLink services, failsafes, the pilot), its parameter table and state
directory, and the thin asyncio process that owns its sockets, tasks and clock.
"""
