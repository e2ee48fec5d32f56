"""The formation: slots and the consensus law on the leader-follower graph
(:mod:`.consensus`), the improved artificial potential field (:mod:`.apf`), the peer table
(:mod:`.peers`), the lookout (what the sensor shows without the fleet-mates), and the leader's
and followers' parts (:mod:`.leader`, :mod:`.follower`). Pure laws and synchronous state
machines: no sockets, no clock.
"""
