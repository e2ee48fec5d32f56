"""The bounds of a scenario (issue 11): every number's range and every grid's size.

A scenario is read before anything starts, so whatever it asks for must fit the machine: the
chart's grid (the leader's planner peaks at about :data:`PLANNER_BYTES_PER_CELL` per cell, and
every vessel holds a copy of the chart and its distance field) and the simulator's range sensor
(rays of samples every quarter cell out to ``sensing.range_m``, over the chart padded by the
range). :func:`grid_problem` says, in one line, when they do not; the loader
(:mod:`autopilot.scenario`) raises it as a :class:`~autopilot.scenario.ScenarioError` (exit 2).

The ranges are the README's "Scenario files" table; metres, seconds, knots and degrees as the
keys name them.
"""

from __future__ import annotations

import math

#: Largest |x| or |y| of any point (starts, waypoints, obstacles, the chart's origin), m: the
#: local tangent plane is not meant for more.
MAX_COORD_M = 500_000.0
#: Smallest and largest chart cell, m.
MIN_CELL_M, MAX_CELL_M = 1.0, 1000.0
#: Most cells of a chart (4000 x 4000).
MAX_CHART_CELLS = 16_000_000
#: The planner's peak memory per chart cell, bytes (``benchmarks/bench_planner.py``: 49), with margin.
PLANNER_BYTES_PER_CELL = 64
#: Most memory a chart may cost the planner, bytes (1 GiB).
MAX_CHART_BYTES = 1 << 30
#: Most chart cells the range sensor may reach (sensing.range_m / chart_cell_m).
MAX_SENSOR_RANGE_CELLS = 400
#: The sensor's range, m.
MAX_SENSOR_RANGE_M = 5000.0
#: Obstacles' radii, formation distances, acceptance radius, FMS safety distance: at most, m.
MAX_DISTANCE_M = 100_000.0
#: Most obstacles and most mission waypoints (the mission protocol's 500 items, home included).
MAX_OBSTACLES = 1000
MAX_WAYPOINTS = 499
#: Vessels' MAVLink system ids: 250 is the simulator's and 255 the ground stations'.
MIN_SYSID, MAX_SYSID = 1, 249
#: Speeds (start and cruise), knots; current, m/s per component.
MAX_SPEED_KN = 60.0
MAX_CURRENT_MPS = 10.0
#: A run's time limit, s (a week of simulation time).
MAX_TIME_LIMIT_S = 7 * 24 * 3600.0
#: The simulator's seed: a 63-bit integer.
MAX_SEED = 2**63 - 1


def grid_problem(*, nx: int, ny: int, cell_m: float, range_m: float) -> str | None:
    """None if a chart of ``nx`` x ``ny`` cells of ``cell_m`` metres and a sensor reaching
    ``range_m`` fit the limits above, else the problem in one line."""
    cells = nx * ny
    if cells > MAX_CHART_CELLS:
        return f"the chart would be {nx} x {ny} = {cells:.3g} cells, at most {MAX_CHART_CELLS:.3g} fit"
    if cells * PLANNER_BYTES_PER_CELL > MAX_CHART_BYTES:
        return (f"the chart's {cells:.3g} cells need about {cells * PLANNER_BYTES_PER_CELL / 2**30:.1f} GiB "
                f"to plan, at most {MAX_CHART_BYTES / 2**30:g} GiB")
    reach = range_m / cell_m
    if reach > MAX_SENSOR_RANGE_CELLS:
        return (f"sensing.range_m {range_m:g} m is {reach:.3g} cells of {cell_m:g} m, "
                f"at most {MAX_SENSOR_RANGE_CELLS} cells")
    pad = int(reach) + 3
    padded = (nx + 2 * pad) * (ny + 2 * pad)
    if padded > 2 * MAX_CHART_CELLS:
        return f"the sensor's padded chart would be {padded:.3g} cells, at most {2 * MAX_CHART_CELLS:.3g}"
    return None


#: The radio (the [radio] table, :class:`autopilot.scenario.RadioSpec`): its range, m (absent:
#: unlimited); latency and jitter, s; burst duration and interval, s; bandwidth, bits/s (absent:
#: unlimited); transmit queue, bytes; loss, a probability below 1.
MAX_RADIO_RANGE_M = 1_000_000.0
MAX_RADIO_DELAY_S = 60.0
MAX_RADIO_BURST_S = 86_400.0
MAX_RADIO_BANDWIDTH_BPS = 1e9
MAX_RADIO_QUEUE_BYTES = 2**31 - 1


def radio_problem(*, range_m: float, loss: float, latency_s: float, jitter_s: float, burst_mean_s: float,
                  burst_interval_s: float, bandwidth_bps: float, queue_bytes: int | None,
                  seed: int) -> tuple[str, str] | None:
    """None if the radio's settings are in their ranges and go together, else (key, problem)."""
    def within(v: float, hi: float, *, positive: bool = False, unlimited: bool = False) -> bool:
        return (unlimited and v == math.inf) or ((v > 0 if positive else v >= 0) and v <= hi)

    checks = (
        ("range_m", within(range_m, MAX_RADIO_RANGE_M, positive=True, unlimited=True),
         f"must be > 0 and at most {MAX_RADIO_RANGE_M:g} m (absent: unlimited)", range_m),
        ("loss", 0.0 <= loss < 1.0, "must be in [0, 1): a probability, 1 would lose everything", loss),
        ("latency_s", within(latency_s, MAX_RADIO_DELAY_S), f"must be in [0, {MAX_RADIO_DELAY_S:g}] s", latency_s),
        ("jitter_s", within(jitter_s, MAX_RADIO_DELAY_S), f"must be in [0, {MAX_RADIO_DELAY_S:g}] s", jitter_s),
        ("burst_mean_s", within(burst_mean_s, MAX_RADIO_BURST_S), f"must be in [0, {MAX_RADIO_BURST_S:g}] s",
         burst_mean_s),
        ("burst_interval_s", within(burst_interval_s, MAX_RADIO_BURST_S, positive=True),
         f"must be > 0 and at most {MAX_RADIO_BURST_S:g} s", burst_interval_s),
        ("bandwidth_bps", within(bandwidth_bps, MAX_RADIO_BANDWIDTH_BPS, positive=True, unlimited=True),
         f"must be > 0 and at most {MAX_RADIO_BANDWIDTH_BPS:g} bits/s (absent: unlimited)", bandwidth_bps),
        ("queue_bytes", queue_bytes is None or 0 <= queue_bytes <= MAX_RADIO_QUEUE_BYTES,
         f"must be in [0, {MAX_RADIO_QUEUE_BYTES}] bytes", queue_bytes),
        ("queue_bytes", queue_bytes is None or bandwidth_bps < math.inf,
         "needs bandwidth_bps: with unlimited bandwidth nothing ever waits in the queue", queue_bytes),
        ("seed", 0 <= seed <= MAX_SEED, f"must be in [0, {MAX_SEED}]", seed),
    )
    for key, ok, problem, value in checks:
        if not ok:
            return key, f"{problem}, got {value:g}" if isinstance(value, float) else f"{problem}, got {value}"
    return None
