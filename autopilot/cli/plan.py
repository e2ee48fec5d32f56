"""``fleetpilot plan SCENARIO``: plan the leader's route on the scenario's chart and draw it.

    fleetpilot plan SCENARIO [--method fms|fmm] [--out DIR] [--json]

The route runs from the leader's start through every mission waypoint, with the scenario's
safety distance (``[mission] safety_distance_m``). Writes ``DIR/plan.png`` (default
``runs/plan-<name>/``): the paper's figures 11-15 in one picture (chart, FMM arrival time and
route, FMS speed map W, FMS arrival time and route), and ``DIR/plan.json``; prints the
picture's path, or with ``--json`` one JSON object on stdout: ``method``, ``length_m``,
``min_clearance_m`` (null on a chart without land), ``plan_time_s``, ``waypoints`` ([x, y]
local metres), ``safety_distance_m``, ``picture`` and ``compare`` (the other planners' figures).

Exit status: 0 planned; 1 no route (water does not connect a waypoint, or a direct leg
crosses land); 2 bad input (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from autopilot.cli import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, BadInput

METHOD_CHOICES = ("fms", "fmm")


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plan", help="plan the leader's route and draw chart, speed map, arrival time and path",
                              description=__doc__.splitlines()[0])
    p.add_argument("scenario", type=Path, metavar="SCENARIO", help="scenario file (TOML)")
    p.add_argument("--method", choices=METHOD_CHOICES, default=None,
                   help="planner (default: the scenario's [mission] planner)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder for plan.png and plan.json (default runs/plan-<scenario>/)")
    p.add_argument("--json", action="store_true", help="print the plan as one JSON object")
    p.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from autopilot.navigation import planner
    from autopilot.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.out if args.out is not None else Path("runs") / f"plan-{scenario.name}"
    if out.exists() and not out.is_dir():
        raise BadInput(f"--out {out}: exists and is not a folder")
    method = args.method or scenario.mission.planner
    start = scenario.leader.xy_m
    waypoints = scenario.mission.waypoints_xy_m
    d_sat_m = scenario.mission.safety_distance_m
    if d_sat_m is None:
        d_sat_m = planner.DEFAULT_SAFETY_DISTANCE_M

    routes = {}
    try:
        for m in dict.fromkeys((method, "fmm", "fms")):  # the asked-for method first, then the comparison
            routes[m] = planner.plan_mission_route(scenario.chart, start_xy_m=start, waypoints_xy_m=waypoints,
                                                   method=m, safety_distance_m=d_sat_m)
        fields = {m: planner.plan_fields(scenario.chart, goal_xy_m=waypoints[-1], method=m, safety_distance_m=d_sat_m)
                  for m in ("fmm", "fms")}
    except planner.PlanInputError as exc:
        print(f"fleetpilot plan: {args.scenario}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except planner.NoRouteError as exc:
        print(f"fleetpilot plan: {args.scenario}: no route: {exc}", file=sys.stderr)
        return EXIT_FAILED

    from autopilot.ground.figures import plan_picture

    route = routes[method]
    picture = plan_picture(
        out / "plan.png", chart=scenario.chart, start_xy_m=start, waypoints_xy_m=waypoints,
        fmm_fields=fields["fmm"], fms_fields=fields["fms"], routes=routes,
        obstacles_xy_m=[o.xy_m for o in scenario.obstacles],
        obstacle_radii_m=[o.collision_radius_m for o in scenario.obstacles],
        title=f"{scenario.name}: leader's route ({method.upper()}, safety distance {d_sat_m:g} m)",
    )
    report = {
        "scenario": scenario.name,
        **_route_summary(route),
        "waypoints": [[round(float(x), 3), round(float(y), 3)] for x, y in route.waypoints_xy_m],
        "safety_distance_m": d_sat_m,
        "picture": str(picture),
        "compare": {m: _route_summary(r) for m, r in routes.items() if m != method},
    }
    text = json.dumps(report, indent=2)
    (out / "plan.json").write_text(text + "\n", encoding="utf-8")
    if args.json:
        print(text)
        return EXIT_OK
    for m, r in routes.items():
        clearance = ("no land on the chart" if not math.isfinite(r.min_clearance_m)
                     else f"min clearance {r.min_clearance_m:.0f} m")
        note = "" if m == method else "  (for comparison)"
        print(f"{scenario.name}: {m.upper()} route {r.length_m / 1000.0:.2f} km, {clearance}, "
              f"{len(r.waypoints_xy_m)} waypoints, planned in {r.plan_time_s:.3f} s{note}")
    print(f"picture: {picture}")
    return EXIT_OK


def _route_summary(route) -> dict:
    return {
        "method": route.method,
        "length_m": round(route.length_m, 3),
        "min_clearance_m": round(route.min_clearance_m, 3) if math.isfinite(route.min_clearance_m) else None,
        "plan_time_s": round(route.plan_time_s, 6),
        "waypoint_count": len(route.waypoints_xy_m),
    }
