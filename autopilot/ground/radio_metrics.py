"""``metrics.json``'s ``radio``: the vessels' radio as the simulator counted it (``sim-summary.json``'s
``radio``, written by the simulator's radio model, UDP and in-process alike), with each
follower's worst peer age over the vessels it listens to.

The simulator's ``radio`` (sysids as strings): ``ideal`` (no ``[radio]`` table), ``settings``
(the table's values; null: unlimited), ``transmissions`` (frames each vessel put on the air),
``deliveries`` (frames each vessel received), ``losses`` (per vessel: ``range``, ``random``,
``burst`` as receiver, ``queue`` its own frames its transmit queue dropped) and
``worst_peer_age_s`` (receiver -> sender -> s: the longest time, over the run from the first
frame heard, between a step and the send time of the latest frame from that sender received;
null: never heard). Here ``worst_peer_age_s`` becomes follower -> s, the worst over the vessels
it listens to in ``formation.listens_to`` (null if it never heard one of them), and the whole
matrix is kept as ``worst_peer_age_matrix_s``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from autopilot.scenario import Scenario


def radio_metrics(summary_radio: Mapping[str, Any] | None, *, scenario: Scenario) -> dict[str, Any] | None:
    """``metrics.json``'s ``radio`` from ``sim-summary.json``'s (None: the simulator wrote none)."""
    if not isinstance(summary_radio, Mapping):
        return None
    matrix = summary_radio.get("worst_peer_age_s") or {}
    worst: dict[str, float | None] = {}
    for follower in scenario.followers:
        row = matrix.get(str(follower.sysid)) or {}
        ages = [row.get(str(s)) for s in scenario.formation.listens_to.get(follower.sysid, ())]
        worst[str(follower.sysid)] = None if not ages or any(a is None for a in ages) else max(ages)
    return {**summary_radio, "worst_peer_age_s": worst, "worst_peer_age_matrix_s": matrix}
