"""Benchmark of the route planner (a script, not a test): prints measured numbers side by side.

    python benchmarks/bench_planner.py            # 200^2, 1000^2 and 2000^2 cells
    python benchmarks/bench_planner.py 200 1000   # chosen sizes

One random-island world, 10 km square, rasterised at each size (cells of 50, 10 and 5 m), so
the same islands are on every grid; the leader goes from (0.5, 0.5) km to (9.5, 9.5) km with
the default safety distance. For each grid:

* ``fms plan``: the whole ``plan_route(method="fms")`` on a fresh chart (its first pass, the
  EDT, included), best of several runs;
* ``warm``: the same with the chart's distance-to-land already computed (a second leg, a
  replan);
* ``bare tt``: one bare ``skfmm.travel_time`` call on the same grid with the plan's own
  arguments for its second pass (the same speed map W, goal source and dx), best of as many
  runs, interleaved with the plan's so that both see the same machine load;
* ``ratio``: fms plan / bare tt (the target at 1000^2 is at most 1.2);
* ``tt W=1``: for scale, one travel_time call on the same grid with no land and W = 1 (every
  cell marched);
* ``dijkstra``: ``scipy.sparse.csgraph.dijkstra`` from the goal on the 8-connected grid of
  water cells (a diagonal only where both cells beside it are water), edge cost its length over
  the mean W of its two cells, the same objective as FMS; graph building and search timed
  together, then the path walked back through the predecessors;
* length and least clearance (``Chart.clearance_m`` along the polyline) of the FMS, FMM and
  Dijkstra routes;
* the FMS plan's peak memory per cell under tracemalloc (numpy's arrays; scikit-fmm's own
  C++ heap is not traced, so a line below the table measures how much that adds).

A second table compares the first pass: scipy's exact EDT (the planner's) against
``skfmm.distance``, timed alone and as the route each gives (length, clearance, and the largest
distance between the two dense paths). A third gives the safety-distance trade-off (length
against least clearance) on the paper-fms-route leg across the island chart.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import skfmm
from scipy import ndimage, sparse
from scipy.sparse import csgraph

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from autopilot.navigation import planner  # noqa: E402
from autopilot.navigation.route_reduction import reduce_route  # noqa: E402
from autopilot.navigation.chart import Chart  # noqa: E402

WORLD_M = 10_000.0
START_XY_M = (500.0, 500.0)
GOAL_XY_M = (9500.0, 9500.0)
SIZES = (200, 1000, 2000)


def island_world(n: int, *, seed: int = 7, count: int = 60) -> Chart:
    """The benchmark world at ``n`` x ``n`` cells: ``count`` star-shaped islands of 150-700 m
    mean radius from a fixed seed, kept 400 m off the start and the goal."""
    rng = np.random.default_rng(seed)
    cell_m = WORLD_M / n
    centres = (np.arange(n) + 0.5) * cell_m
    x, y = centres[None, :], centres[:, None]
    land = np.zeros((n, n), dtype=bool)
    for _ in range(count):
        cx, cy = rng.uniform(0.0, WORLD_M, 2)
        r0 = rng.uniform(150.0, 700.0)
        amp, phase = rng.uniform(0.0, 0.25, 3), rng.uniform(0.0, 2.0 * math.pi, 3)
        theta = np.arctan2(y - cy, x - cx)
        radius = r0 * (1.0 + sum(a * np.cos(k * theta + p) for k, a, p in zip((2, 3, 5), amp, phase)))
        land |= np.hypot(x - cx, y - cy) <= radius
    for px, py in (START_XY_M, GOAL_XY_M):
        land &= np.hypot(x - px, y - py) > 400.0
    return Chart(land=land, cell_m=cell_m)


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, result = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def second_pass_args(chart: Chart):
    """The arguments the plan gives skfmm.travel_time for its second pass."""
    w = planner.speed_map(chart, method="fms")
    phi = np.ones(chart.shape)
    phi[chart.cell_of(GOAL_XY_M)] = -1.0
    return phi, w


def dijkstra_route(chart: Chart) -> tuple[float, np.ndarray]:
    """(seconds, route xy) of Dijkstra from the goal over the 8-connected water grid, cost
    length / mean W per edge."""
    t0 = time.perf_counter()
    ny, nx = chart.shape
    w = planner.speed_map(chart, method="fms")
    water = w > 0.0
    idx = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, costs = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = (slice(0, ny - dy), slice(max(0, -dx), nx - max(0, dx)))
        b = (slice(dy, ny), slice(max(0, dx), nx + min(0, dx)))  # the neighbours (iy + dy, ix + dx)
        ok = water[a] & water[b]
        if dy and dx:  # no corner cutting: both cells beside the diagonal must be water
            ok &= water[(slice(0, ny - dy), b[1])] & water[(slice(dy, ny), a[1])]
        length = chart.cell_m * math.hypot(dy, dx)
        rows.append(idx[a][ok])
        cols.append(idx[b][ok])
        costs.append(length * 2.0 / (w[a][ok] + w[b][ok]))
    graph = sparse.csr_matrix((np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))),
                              shape=(ny * nx, ny * nx))
    giy, gix = chart.cell_of(GOAL_XY_M)
    _, pred = csgraph.dijkstra(graph, directed=False, indices=giy * nx + gix, return_predecessors=True)
    siy, six = chart.cell_of(START_XY_M)
    node, path = siy * nx + six, []
    while node >= 0:
        path.append(node)
        node = pred[node]
    seconds = time.perf_counter() - t0
    iy, ix = np.divmod(np.asarray(path), nx)
    xy = np.column_stack(((ix + 0.5) * chart.cell_m, (iy + 0.5) * chart.cell_m))
    xy[0], xy[-1] = START_XY_M, GOAL_XY_M
    return seconds, xy


def skfmm_untraced_bytes_per_cell(n: int) -> tuple[float, float]:
    """(peak RSS increase, tracemalloc peak) of one bare skfmm.travel_time call on an n^2 grid
    in a fresh process, bytes per cell: the gap is scikit-fmm's C++ working memory, which
    tracemalloc does not see."""
    # VmHWM (this process's peak RSS, kB) rather than getrusage's ru_maxrss, which a child
    # inherits from a larger parent
    code = (
        "import re, tracemalloc, numpy as np, skfmm; n = %d; "
        "hwm = lambda: int(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1)); "
        "w = np.ones((n, n)); phi = np.ones((n, n)); phi[n // 2, n // 2] = -1.0; r0 = hwm(); "
        "skfmm.travel_time(phi, w); r1 = hwm(); "
        "tracemalloc.start(); skfmm.travel_time(phi, w); peak = tracemalloc.get_traced_memory()[1]; "
        "print((r1 - r0) * 1024 / n / n, peak / n / n)"
    ) % n
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    rss, traced = (float(v) for v in out.stdout.split())
    return rss, traced


def main(sizes) -> None:
    print(f"planner benchmark: {WORLD_M / 1000:g} km random-island world, start {START_XY_M} m, goal {GOAL_XY_M} m, "
          f"default safety distance {planner.DEFAULT_SAFETY_DISTANCE_M:g} m")
    head = (f"{'cells':>10} {'cell m':>6} {'fms plan s':>10} {'warm s':>7} {'bare tt s':>9} {'ratio':>6} "
            f"{'tt W=1 s':>8} "
            f"{'dijkstra s':>10} | {'fms len m':>9} {'clr m':>6} | {'fmm len m':>9} {'clr m':>6} | "
            f"{'dijk len m':>10} {'clr m':>6} | {'peak B/cell':>11}")
    print(head)
    print("-" * len(head))
    edt_rows = []
    for n in sizes:
        repeats = 15 if n <= 1000 else 5
        template = island_world(n)
        phi, w = second_pass_args(template)
        ones = np.ones(template.shape)
        plan_s = warm_s = bare_s = open_s = math.inf
        route = None
        for _ in range(repeats):  # interleaved, so that all see the same machine load
            t0 = time.perf_counter()
            skfmm.travel_time(phi, w, dx=1.0)
            bare_s = min(bare_s, time.perf_counter() - t0)
            chart = Chart(land=template.land, cell_m=template.cell_m)  # fresh: no cached EDT
            t0 = time.perf_counter()
            route = planner.plan_route(chart, start_xy_m=START_XY_M, goal_xy_m=GOAL_XY_M)
            plan_s = min(plan_s, time.perf_counter() - t0)
            t0 = time.perf_counter()
            planner.plan_route(chart, start_xy_m=START_XY_M, goal_xy_m=GOAL_XY_M)  # its EDT is cached now
            warm_s = min(warm_s, time.perf_counter() - t0)
            t0 = time.perf_counter()
            skfmm.travel_time(phi, ones, dx=1.0)
            open_s = min(open_s, time.perf_counter() - t0)
        fmm = planner.plan_route(template, start_xy_m=START_XY_M, goal_xy_m=GOAL_XY_M, method="fmm")
        dijkstra_s, dijkstra_xy = dijkstra_route(template)

        tracemalloc.start()
        planner.plan_route(Chart(land=template.land, cell_m=template.cell_m), start_xy_m=START_XY_M,
                           goal_xy_m=GOAL_XY_M)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()

        print(f"{n:>5}^2    {template.cell_m:>6g} {plan_s:>10.3f} {warm_s:>7.3f} {bare_s:>9.3f} {plan_s / bare_s:>6.2f} "
              f"{open_s:>8.3f} "
              f"{dijkstra_s:>10.2f} | {route.length_m:>9.0f} {route.min_clearance_m:>6.0f} | "
              f"{fmm.length_m:>9.0f} {fmm.min_clearance_m:>6.0f} | "
              f"{planner.polyline_length_m(dijkstra_xy):>10.0f} {planner.min_clearance_m(template, dijkstra_xy):>6.0f} | "
              f"{peak / n**2:>11.1f}", flush=True)
        edt_rows.append(first_pass_comparison(template, repeats))

    rss, traced = skfmm_untraced_bytes_per_cell(2000)  # large enough for the RSS to see it
    print(f"peak B/cell is tracemalloc's (numpy's arrays); scikit-fmm's own C++ heap is not traced: one bare "
          f"travel_time at 2000^2 raises the peak RSS by {rss:.1f} B/cell against {traced:.1f} B/cell traced")
    print()
    print("first pass: scipy EDT (the planner's) against skfmm.distance, and the routes they give")
    head = (f"{'cells':>10} {'EDT s':>7} {'skfmm.distance s':>16} {'speed-up':>8} | {'EDT route m':>11} {'clr m':>6} | "
            f"{'skfmm route m':>13} {'clr m':>6} | {'max gap m':>9}")
    print(head)
    print("-" * len(head))
    for row in edt_rows:
        print(row)
    print()
    safety_trade_off()


def safety_trade_off() -> None:
    """Length against least clearance for several safety distances on the paper-fms-route leg
    across the island chart (missions/charts/paper-islands.png at 50 m a cell)."""
    from autopilot.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parent.parent / "missions" / "paper-fms-route.toml")
    start, goal = scenario.leader.xy_m, scenario.mission.waypoints_xy_m[-1]
    fmm = planner.plan_route(scenario.chart, start_xy_m=start, goal_xy_m=goal, method="fmm")
    print(f"safety distance trade-off: {scenario.name}, {start} -> {goal} m on the island chart (50 m cells)")
    head = f"{'planner':>8} {'d_sat m':>8} {'length m':>9} {'vs FMM':>7} {'min clearance m':>15} {'waypoints':>9}"
    print(head)
    print("-" * len(head))
    print(f"{'fmm':>8} {'-':>8} {fmm.length_m:>9.0f} {'':>7} {fmm.min_clearance_m:>15.0f} {len(fmm.waypoints_xy_m):>9}")
    for d_sat_m in (100.0, 200.0, 300.0, 400.0, 500.0, 750.0, 1000.0, 2000.0):
        r = planner.plan_route(scenario.chart, start_xy_m=start, goal_xy_m=goal, safety_distance_m=d_sat_m)
        print(f"{'fms':>8} {d_sat_m:>8.0f} {r.length_m:>9.0f} {100.0 * (r.length_m / fmm.length_m - 1.0):>+6.1f}% "
              f"{r.min_clearance_m:>15.0f} {len(r.waypoints_xy_m):>9}")


def first_pass_comparison(chart: Chart, repeats: int) -> str:
    n = chart.shape[0]
    edt_s, _ = best_of(lambda: ndimage.distance_transform_edt(~chart.land), repeats)
    phi = np.where(chart.land, -1.0, 1.0)  # zero contour on the faces between land and water
    fmm_s, dist = best_of(lambda: skfmm.distance(phi, dx=chart.cell_m), max(1, repeats // 2))
    # the planner's d is EDT - cell/2, which is what skfmm.distance measures from the cell faces
    d_sat_m = planner.DEFAULT_SAFETY_DISTANCE_M
    w_skfmm = np.clip(np.where(chart.land, 0.0, dist) / d_sat_m, 0.0, 1.0)
    w_skfmm[~chart.land] = np.maximum(w_skfmm[~chart.land], planner.W_FLOOR)
    edt_route = planner.plan_route(chart, start_xy_m=START_XY_M, goal_xy_m=GOAL_XY_M)
    # the same leg on the skfmm.distance speed map (the planner's own steps 3-4 and reduction)
    dense_uv = planner._plan_leg_uv(chart, w_skfmm, START_XY_M, GOAL_XY_M, "goal")
    wps = planner._to_xy(chart, reduce_route(chart, dense_uv))
    wps[0], wps[-1] = START_XY_M, GOAL_XY_M
    dense = planner._to_xy(chart, dense_uv)
    gap = _max_gap_m(edt_route.dense_xy_m, dense)
    return (f"{n:>5}^2    {edt_s:>7.3f} {fmm_s:>16.3f} {fmm_s / edt_s:>7.1f}x | {edt_route.length_m:>11.0f} "
            f"{edt_route.min_clearance_m:>6.0f} | {planner.polyline_length_m(wps):>13.0f} "
            f"{planner.min_clearance_m(chart, wps):>6.0f} | {gap:>9.1f}")


def _max_gap_m(a: np.ndarray, b: np.ndarray) -> float:
    """Hausdorff distance between two dense paths (sampled), metres."""
    from scipy.spatial import cKDTree

    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


if __name__ == "__main__":
    main(tuple(int(s) for s in sys.argv[1:]) or SIZES)
