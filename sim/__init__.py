"""fleetpilot's software-in-the-loop simulator: vessel motion, sensors and ground truth.

The simulator emulates the vessels' hulls and sensors and speaks to each autopilot process
over MAVLink UDP, HIL style (PX4's simulator interface): it sends HIL_STATE_QUATERNION and
OBSTACLE_DISTANCE and steps in lockstep on HIL_ACTUATOR_CONTROLS.
"""
