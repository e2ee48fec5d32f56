"""Where each peer's messages come from (issue 11): a vessel's peer messages (its position, the
leader's route) are taken from the address its first message came from, so a stranger claiming
a peer's system id from another port is counted and dropped.

A peer restarted on another address is followed once the learned one has been silent for
``relearn_after_s`` (host seconds; the peer timeout, after which the peer is stale anyway). With
MAVLink 2 signing, a signed message may move the address at once (the ``signed`` hook).
"""

from __future__ import annotations

from autopilot.formation.peers import DEFAULT_PEER_TIMEOUT_S
from autopilot.mavlink.link import Address


class PeerAddresses:
    """The learned address of each peer sysid and when it last spoke from it (host s)."""

    def __init__(self, *, relearn_after_s: float = DEFAULT_PEER_TIMEOUT_S) -> None:
        self.relearn_after_s = relearn_after_s
        self._address: dict[int, Address] = {}
        self._heard_s: dict[int, float] = {}

    def admit(self, sysid: int, addr: Address, now: float, *, signed: bool = False) -> bool:
        """True (and ``addr`` learned for ``sysid``) if a message of ``sysid`` from ``addr`` is
        taken: the first, one from the learned address, a signed one, or one after the learned
        address has been silent for ``relearn_after_s``."""
        held = self._address.get(sysid)
        if held is None or held == addr or signed or now >= self._heard_s[sysid] + self.relearn_after_s:
            self._address[sysid], self._heard_s[sysid] = addr, now
            return True
        return False

    def address(self, sysid: int) -> Address | None:
        return self._address.get(sysid)
