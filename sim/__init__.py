"""fleetpilot's software-in-the-loop simulator: vessel motion, sensors and ground truth.

The simulator emulates the vessels' hulls and sensors and speaks to each autopilot process
over MAVLink UDP, HIL style (PX4's simulator interface): it sends HIL_STATE_QUATERNION and
OBSTACLE_DISTANCE and steps in lockstep on HIL_ACTUATOR_CONTROLS (:mod:`sim.lockstep`). Of
:mod:`autopilot` it uses the wire (:mod:`autopilot.mavlink`), the foundations (state, scenario,
geo, ports, units) and the chart's and the formation slots' geometry; the one exception is
:mod:`sim.inprocess`, the same lockstep with the vessels' cores and the ground station's part in
this one process instead of processes (for tests and benchmarks).
"""
