"""The lost-leader failsafe of a follower (issue 12): what it does when the leader's state is
too old, decided by a pure function on the vessel's clock.

A follower in FOLLOW whose latest leader state (its own report, or relayed: either keeps the
leader's stamp) is older than ``FS_LDR_TIMEOUT``,

    age_s = now_s - leader's stamp > timeout_s,

takes ``FS_LDR_ACTION`` once and says so in one STATUSTEXT (:class:`autopilot.formation.events.LeaderLost`):

| FS_LDR_ACTION | action | mode | STATUSTEXT |
|---|---|---|---|
| 0 | carry on along the leader's last known route at its last speed (the follower's route dead reckoning, :func:`autopilot.formation.consensus.propagate_along_route`), its slot kept about that estimate | FOLLOW | ``Leader lost: continuing on its route t=<s>`` |
| 1 | keep station where it is | HOLD | ``Leader lost: holding t=<s>`` |
| 2 | return to launch | RTL | ``Leader lost: RTL t=<s>`` |

When the leader is heard again (age <= timeout) the failsafe ends with one STATUSTEXT
(``Leader regained t=<s>``, :class:`autopilot.formation.events.LeaderRegained`) and a vessel
that the failsafe put in HOLD or RTL, and is still in that mode, goes back to FOLLOW (a mode
the operator chose meanwhile is left alone). A leader never heard is not lost: FOLLOW already
keeps station and says "leader never heard". Only a follower in FOLLOW trips the failsafe.

Times are the vessel's clock (simulation seconds while the simulator runs), like the peer
table's ages, so the failsafe fires at the same simulation time at any ``--speedup``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from autopilot.formation.events import LeaderLost, LeaderRegained, LostLeaderAction
from autopilot.scenario import ParamValues

__all__ = ["LOST_LEADER_PARAM_NAMES", "LostLeaderAction", "LostLeaderParams", "LostLeaderState",
           "lost_leader_decision"]


@dataclass(frozen=True, kw_only=True)
class LostLeaderParams:
    """The failsafe's settings: ``timeout_s`` the leader state's greatest age before it is lost,
    vessel-clock s (5 s: 25 missed reports at 5 Hz, past the peer timeout's 3 s, so the formation
    first tries its fallbacks); ``action`` a :class:`LostLeaderAction` (0: carry on, the safe
    default at sea: a V that stops dead while the leader sails on scatters)."""

    timeout_s: float = 5.0
    action: int = int(LostLeaderAction.CONTINUE)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0.0):
            raise ValueError(f"timeout_s must be positive and finite, got {self.timeout_s!r}")
        if self.action not in {a.value for a in LostLeaderAction}:
            raise ValueError(f"action must be one of {[a.value for a in LostLeaderAction]}, got {self.action!r}")

    @classmethod
    def from_params(cls, params: ParamValues) -> "LostLeaderParams":
        """From the vessel's parameters (:data:`LOST_LEADER_PARAM_NAMES`)."""
        return cls(timeout_s=float(params["FS_LDR_TIMEOUT"]), action=int(params["FS_LDR_ACTION"]))


#: LostLeaderParams field -> the vessel parameter (autopilot.vessel.params) it is built from.
LOST_LEADER_PARAM_NAMES: Mapping[str, str] = MappingProxyType({
    "timeout_s": "FS_LDR_TIMEOUT",
    "action": "FS_LDR_ACTION",
})


@dataclass(frozen=True, kw_only=True)
class LostLeaderState:
    """``action`` the action taken while the leader is lost; None while it is not."""

    action: LostLeaderAction | None = None

    @property
    def lost(self) -> bool:
        return self.action is not None


def lost_leader_decision(
    state: LostLeaderState, *, leader_age_s: float, following: bool, now_s: float, params: LostLeaderParams,
) -> tuple[LostLeaderState, LeaderLost | LeaderRegained | None]:
    """One step of the failsafe (see the module's docstring): the new state and the event to
    announce, if any. ``leader_age_s`` = ``now_s`` - the leader's latest stamp (inf: never heard);
    ``following``: the vessel is in FOLLOW now."""
    if not state.lost:
        if following and math.isfinite(leader_age_s) and leader_age_s > params.timeout_s:
            action = LostLeaderAction(params.action)
            return LostLeaderState(action=action), LeaderLost(t_s=now_s, age_s=leader_age_s, action=action)
        return state, None
    if leader_age_s <= params.timeout_s:
        return LostLeaderState(), LeaderRegained(t_s=now_s, action=state.action)
    return state, None
