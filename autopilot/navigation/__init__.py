"""Navigation: the chart, the FMM/FMS route planner, LOS guidance, the heading and speed
controllers, set-points and the helm (modes, mission progress, controllers). Pure laws and
synchronous state machines: no sockets, no clock.
"""
