"""What the lockstep simulator knows of each vessel's autopilot process: :class:`VesselLink`
(its address, liveness, lateness counters, mode, hold notices) and the rule that may move a
link to a new address (:func:`may_move_link`, a restarted process)."""

from __future__ import annotations

from dataclasses import dataclass, field

from autopilot.mavlink.link import Address
from sim.lockstep_hold import HoldNotices


@dataclass(kw_only=True)
class VesselLink:
    """What the simulator knows of one vessel's autopilot process."""

    sysid: int
    addr: Address | None = None
    heartbeat_seen: bool = False
    dead: bool = False
    consecutive_misses: int = 0
    late_replies: int = 0
    #: controls stamped with an earlier step's time (a reply that came after its step's timeout)
    stale_controls: int = 0
    #: controls stamped with a time the simulator has not sent
    future_controls: int = 0
    mode: str = "UNKNOWN"
    #: it has reported AUTO (a leader's mission under way)
    was_auto: bool = False
    #: messages claiming this sysid from another address while the link was not dead (dropped)
    foreign_address_messages: int = 0
    #: its hold notices (a step it holds while it plans)
    holds: HoldNotices = field(default_factory=HoldNotices)

    @property
    def live(self) -> bool:
        """Waited for each step: heard from, and not given up on."""
        return self.addr is not None and not self.dead


def may_move_link(link: VesselLink, addr: Address) -> bool:
    """A message from ``addr`` may (re)set the vessel's link address: the first one, the link's
    own, or a new one once the vessel is dead by the reply-timeout rule (a restarted process)."""
    return link.addr is None or link.addr == addr or link.dead
