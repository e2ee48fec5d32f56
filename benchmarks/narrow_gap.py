"""The narrow-gap trap of the improved APF, counted over random obstacle sets.

    PYTHONPATH=$PWD python benchmarks/narrow_gap.py [--cases 300] [--seed 13] [--merge-gap M] [--show]

Each case is one of the avoidance property test's kind (``tests/test_avoidance.py``,
``test_the_ship_never_enters_a_collision_radius``): one to three round obstacles, centres
x in [-150, 150] m, y in [350, 900] m, radii 10-80 m, the point-mass ship of that test
(``sail_point_mass``) from (0, 0) to a fixed goal at (0, 1400) m for at most 600 s. A case
*fails* when the ship has not reached the goal (within 1 m, out of avoidance) by then; the
failures are listed with the narrowest gap between two obstacles' edges (a gap narrower than
the two repulsion poles, 2 * APF margin plus what the field needs to let a ship through, is
the trap). Prints the counts, and the collisions (least clearance <= 0), which must stay 0.
``--merge-gap 0`` is the APF before the fix (no two obstacles taken as one).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from autopilot.formation.apf import ApfParams
from tests.test_avoidance import sail_point_mass

GOAL_XY_M = (0.0, 1400.0)


def random_cases(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` obstacle sets (centres K x 2, radii K), the property test's ranges."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k = int(rng.integers(1, 4))
        xy = np.column_stack((rng.uniform(-150.0, 150.0, k), rng.uniform(350.0, 900.0, k)))
        out.append((xy, rng.uniform(10.0, 80.0, k)))
    return out


def narrowest_gap_m(xy: np.ndarray, radii: np.ndarray) -> float:
    """Least edge-to-edge distance between two obstacles (inf for one), m."""
    gaps = [math.dist(xy[i], xy[j]) - radii[i] - radii[j] for i in range(len(xy)) for j in range(i)]
    return min(gaps, default=math.inf)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=300)
    parser.add_argument("--seed", type=int, default=13)
    parser.add_argument("--merge-gap", type=float, default=ApfParams().merge_gap_m,
                        help="ApfParams.merge_gap_m, m (0: no merging, the APF before the fix)")
    parser.add_argument("--show", action="store_true", help="list every failing case")
    args = parser.parse_args()
    params = ApfParams(merge_gap_m=args.merge_gap)
    t0 = time.perf_counter()
    failed, collided = [], []
    for n, (xy, radii) in enumerate(random_cases(args.cases, args.seed)):
        track, _, least = sail_point_mass(params, obstacles=xy, radii=radii, goal=GOAL_XY_M,
                                          duration_s=600.0, step_s=0.5, stop_at_goal=True)
        if math.dist(track[-1], GOAL_XY_M) >= 1.0:
            failed.append((n, xy, radii, track[-1]))
        if least <= 0.0:
            collided.append(n)
    print(f"{args.cases} cases (seed {args.seed}), merge gap {args.merge_gap:g} m: {len(failed)} never reach the goal, "
          f"{len(collided)} collide; {time.perf_counter() - t0:.0f} s")
    if args.show:
        for n, xy, radii, end in failed:
            obstacles = ", ".join(f"({x:.0f}, {y:.0f}) r {r:.0f}" for (x, y), r in zip(xy, radii))
            print(f"  case {n}: ends at ({end[0]:.0f}, {end[1]:.0f}); narrowest gap "
                  f"{narrowest_gap_m(xy, radii):.0f} m; {obstacles}")


if __name__ == "__main__":
    main()
