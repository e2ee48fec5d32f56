"""Exponential backoff of the leader's route pushes (:mod:`autopilot.vessel.route_delivery`):
after the n-th failed attempt in a row to deliver a route version to a follower, the next one
starts

    delay_s(n) = min(max_s, base_s * 2^(n - 1))      (n >= 1)

after the failure: base_s, 2 base_s, 4 base_s, ... up to max_s, and then every max_s until the
follower has acknowledged (a newer route, or the follower's own request, starts one at once).
Seconds of the clock the route service runs on (the vessel's clock).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType


@dataclass(frozen=True, kw_only=True)
class Backoff:
    """``base_s``: the delay after the first failure, s; ``max_s``: the cap, s (>= base_s)."""

    base_s: float = 5.0
    max_s: float = 60.0

    def __post_init__(self) -> None:
        if not 0.0 < self.base_s <= self.max_s:
            raise ValueError(f"base_s ({self.base_s:g}) must be > 0 and at most max_s ({self.max_s:g})")

    def delay_s(self, failures: int) -> float:
        """The wait after ``failures`` (>= 1) failed attempts in a row, s (the module's equation)."""
        if failures < 1:
            raise ValueError(f"failures must be >= 1, got {failures}")
        # 2^(n-1) overflows nothing: the exponent is capped where the cap is reached anyway
        return min(self.max_s, self.base_s * 2.0 ** min(failures - 1, 60))

    @classmethod
    def from_params(cls, params: Mapping[str, float]) -> "Backoff":
        """From the vessel parameters in force (:data:`BACKOFF_PARAM_NAMES`)."""
        return cls(**{f: float(params[name]) for f, name in BACKOFF_PARAM_NAMES.items()})


#: Backoff field -> the vessel parameter (autopilot.vessel.params) it is built from.
BACKOFF_PARAM_NAMES: Mapping[str, str] = MappingProxyType({
    "base_s": "RTE_RETRY_S",
    "max_s": "RTE_RETRY_MAX_S",
})
