"""The formation: the slots' geometry (:mod:`.slots`), the consensus law on the
leader-follower graph and its fallbacks (:mod:`.consensus`), the improved artificial potential
field (:mod:`.apf`) with its avoidance episode (:mod:`.avoidance`) and obstacle points
(:mod:`.obstacles`), the laws' input checks (:mod:`.vectors`), the formation's typed events
for STATUSTEXT (:mod:`.events`), the peer table (:mod:`.peers`), the lookout (what the sensor
shows without the fleet-mates) and the leader's and followers' parts (:mod:`.leader`,
:mod:`.follower`); in confined water the free widths either side of the leader's route
(:mod:`.channel`), the leader's shape schedule (:mod:`.shape_schedule`) and a follower's copy of
the commanded shape (:mod:`.shape_track`). Pure laws and synchronous state machines: no
sockets, no clock.
"""
