"""A follower's knowledge of the formation's shape that the leader commands (issue 13): the
scale and the column blend as they came over the radio (NAMED_VALUE_FLOAT ``FORM_SCL`` and
``FORM_COL``, :mod:`autopilot.vessel.shape_link`), each dated by the leader's stamp, and their
rates by differencing successive samples over the stamps,

    rate_k = (value_k - value_(k-1)) / (t_k - t_(k-1)),   0 when t_k - t_(k-1) > RATE_MAX_GAP_S,

1/s. :meth:`ShapeTrack.at` is the shape at a time: each value carried on at its rate from its
stamp for at most :data:`EXTRAPOLATE_MAX_S` (so the slots move smoothly between the 1 Hz
samples), clamped to its range, its rate 0 once its sample is older than
:data:`RATE_MAX_GAP_S`. Nothing heard yet: the open-water V
(:data:`autopilot.formation.slots.OPEN_WATER`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.formation.slots import OPEN_WATER, FormationShape

#: A sample this much older than the next gives no rate (s, the sender's clock) ...
RATE_MAX_GAP_S = 3.0
#: ... and a value is carried on at its rate for at most this long after its stamp, s.
EXTRAPOLATE_MAX_S = 1.5
#: The least scale a follower takes (FormationShape wants scale > 0; FORM_SCL_MIN >= 0.2).
SCALE_FLOOR = 0.05


@dataclass(frozen=True, kw_only=True)
class ShapeSample:
    """One commanded value (scale or column), its sender's stamp (s) and its rate (1/s)."""

    value: float
    time_s: float
    rate_per_s: float = 0.0

    def then(self, *, value: float, time_s: float) -> "ShapeSample":
        """The next sample; an older or repeated stamp changes nothing."""
        dt = time_s - self.time_s
        if not dt > 0.0:
            return self
        return ShapeSample(value=value, time_s=time_s, rate_per_s=(value - self.value) / dt if dt <= RATE_MAX_GAP_S
                           else 0.0)

    def at(self, now_s: float, *, low: float, high: float) -> tuple[float, float]:
        """(value, rate) at ``now_s``, carried on and clamped to [low, high]."""
        age = now_s - self.time_s
        if age > RATE_MAX_GAP_S:
            return min(max(self.value, low), high), 0.0
        value = self.value + self.rate_per_s * min(max(age, 0.0), EXTRAPOLATE_MAX_S)
        if value <= low or value >= high:
            return min(max(value, low), high), 0.0
        return value, self.rate_per_s


@dataclass(kw_only=True)
class ShapeTrack:
    """The leader's commanded scale and column as heard (see the module's docstring)."""

    scale: ShapeSample | None = None
    column: ShapeSample | None = None

    def heard(self, *, scale: float | None = None, column: float | None = None, time_s: float) -> bool:
        """A sample of the scale or the column (one of them) stamped ``time_s`` (the leader's
        clock, s); False (and nothing kept) for a value out of its range or not finite."""
        value = scale if scale is not None else column
        if value is None or not math.isfinite(value) or not math.isfinite(time_s):
            return False
        if scale is not None:
            if not 0.0 < scale <= 1.0:
                return False
            self.scale = ShapeSample(value=scale, time_s=time_s) if self.scale is None \
                else self.scale.then(value=scale, time_s=time_s)
        else:
            if not 0.0 <= value <= 1.0:
                return False
            self.column = ShapeSample(value=value, time_s=time_s) if self.column is None \
                else self.column.then(value=value, time_s=time_s)
        return True

    def at(self, now_s: float) -> FormationShape:
        """The commanded shape at ``now_s`` (this vessel's clock, s; the fleet's common time)."""
        if self.scale is None and self.column is None:
            return OPEN_WATER
        scale, scale_rate = (1.0, 0.0) if self.scale is None else self.scale.at(now_s, low=SCALE_FLOOR, high=1.0)
        column, column_rate = (0.0, 0.0) if self.column is None else self.column.at(now_s, low=0.0, high=1.0)
        return FormationShape(scale=scale, column=column, scale_rate_per_s=scale_rate, column_rate_per_s=column_rate)
