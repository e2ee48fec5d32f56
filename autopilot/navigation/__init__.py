"""Navigation: the chart, the FMM/FMS route planner (:mod:`.planner`, with the descent of the
arrival time in :mod:`.descent` and the route's reduction to waypoints in
:mod:`.route_reduction`), LOS guidance, the heading and speed controllers, set-points and the
helm (modes, mission progress, controllers). Pure laws and synchronous state machines: no
sockets, no clock.
"""
