"""Gradient descent of the arrival time ``T`` of fast marching (paper sec. II.B step 4), from the
start to the goal, in the planner's grid units (cell ``[iy, ix]`` centred at ``(u, v) = (ix, iy)``;
see :mod:`autopilot.navigation.planner`).

The descent follows ``-grad T`` of the bilinear interpolant of ``T`` between cell centres and
stays inside the *safe region*: the squares between four reached water cell centres and the
segments between two 4-adjacent ones, every point of which is at least half a cell from land.
"""

from __future__ import annotations

import math

import numpy as np

#: A descent step is taken only if T falls by at least this fraction of its length (free water
#: falls by the full length or more, since |grad T| = 1 / W >= 1): this bounds the step count.
MIN_DECREASE_FRACTION = 0.1


def descend(t_cells: np.ndarray, valid: np.ndarray, start_uv, goal_uv, step: float) -> np.ndarray:
    """Gradient descent of ``T`` (sec. II.B step 4) from ``start_uv`` to ``goal_uv``, grid units.

    Moves in the safe region only (module docstring): a point is either a reached water cell
    centre or lies in a closed *open quad*, the square between four reached cell centres. Each
    move is one of
      1. a step of ``step`` cells along ``-grad T`` of the bilinear interpolant of the quad
         (sub-cell accuracy), kept if it ends in an open quad reachable without leaving open
         quads and lowers T by at least ``MIN_DECREASE_FRACTION * step``;
      2. else the same step along one axis only (sliding along the region's edge);
      3. else a discrete step to the lowest-T cell centre among the corners of the open quads
         holding the point and, at a centre, its reached 4-neighbours.
    T falls along the path (strictly between two visits of a centre), so no centre is visited
    twice and the step count is bounded; exceeding the bound would be a bug and raises.
    Returns the dense path (N x 2), first the start, last the goal.
    """
    ny, nx = t_cells.shape
    tv = memoryview(np.ascontiguousarray(t_cells, dtype=np.float64).reshape(-1))
    ok = memoryview(np.ascontiguousarray(valid, dtype=bool).reshape(-1))
    gu_goal, gv_goal = float(goal_uv[0]), float(goal_uv[1])
    gi, gj = int(math.floor(gu_goal + 0.5)), int(math.floor(gv_goal + 0.5))
    floor = math.floor

    def quad_open(i: int, j: int) -> bool:
        if i < 0 or j < 0 or i >= nx - 1 or j >= ny - 1:
            return False
        k = j * nx + i
        return ok[k] and ok[k + 1] and ok[k + nx] and ok[k + nx + 1]

    def bilinear(i: int, j: int, fu: float, fv: float) -> float:
        k = j * nx + i
        t00, t10, t01, t11 = tv[k], tv[k + 1], tv[k + nx], tv[k + nx + 1]
        return (t00 * (1.0 - fu) + t10 * fu) * (1.0 - fv) + (t01 * (1.0 - fu) + t11 * fu) * fv

    def quads_holding(u: float, v: float) -> list[tuple[int, int]]:
        i0, j0 = floor(u), floor(v)
        cands = [(i0, j0)]
        if u == i0:
            cands.append((i0 - 1, j0))
        if v == j0:
            cands.append((i0, j0 - 1))
            if u == i0:
                cands.append((i0 - 1, j0 - 1))
        return [q for q in cands if quad_open(*q)]

    def value_if_reachable(i: int, j: int, qu: float, qv: float) -> float | None:
        """T at q if q lies in an open quad and the segment from quad (i, j) to it stays in
        open quads (same, 4-adjacent, or diagonal with both side quads open)."""
        qi, qj = floor(qu), floor(qv)
        di, dj = qi - i, qj - j
        if di < -1 or di > 1 or dj < -1 or dj > 1 or not quad_open(qi, qj):
            return None
        if di and dj and not (quad_open(i + di, j) and quad_open(i, j + dj)):
            return None
        return bilinear(qi, qj, qu - qi, qv - qj)

    def value_at(u: float, v: float) -> float:
        quads = quads_holding(u, v)
        if quads:
            i, j = quads[0]
            return bilinear(i, j, u - i, v - j)
        return tv[int(v) * nx + int(u)]  # a cell centre

    def goal_in_quad_of(u: float, v: float) -> bool:
        """True if an open quad holding the point holds the goal too (the last segment stays in it)."""
        return any(i <= gu_goal <= i + 1 and j <= gv_goal <= j + 1 for i, j in quads_holding(u, v))

    def general_move(u: float, v: float, t_here: float) -> tuple[float, float, float] | None:
        """Moves 1-3 from any point of the safe region: (T, u, v) of the next point."""
        quads = quads_holding(u, v)
        best = None  # (T, u, v)
        grad = None
        for i, j in quads:  # 1. gradient step
            fu, fv = u - i, v - j
            k = j * nx + i
            t00, t10, t01, t11 = tv[k], tv[k + 1], tv[k + nx], tv[k + nx + 1]
            gu = (1.0 - fv) * (t10 - t00) + fv * (t11 - t01)
            gv = (1.0 - fu) * (t01 - t00) + fu * (t11 - t10)
            gn = math.hypot(gu, gv)
            if gn == 0.0:
                continue
            if grad is None:
                grad = (i, j, gu, gv)
            qu, qv = u - step * gu / gn, v - step * gv / gn
            tq = value_if_reachable(i, j, qu, qv)
            if tq is not None and tq <= t_here - min_drop and (best is None or tq < best[0]):
                best = (tq, qu, qv)
        if best is None and grad is not None:  # 2. slide along one axis
            i, j, gu, gv = grad
            axes = ((-math.copysign(step, gu), 0.0), (0.0, -math.copysign(step, gv)))
            for du, dv in (axes if abs(gu) >= abs(gv) else axes[::-1]):
                tq = value_if_reachable(i, j, u + du, v + dv)
                if tq is not None and tq <= t_here - min_drop:
                    return (tq, u + du, v + dv)
        if best is None:  # 3. discrete steepest descent between cell centres
            at_centre = u == floor(u) and v == floor(v)
            targets = [(i + a, j + b) for i, j in quads for a in (0, 1) for b in (0, 1)]
            if at_centre:
                ci, cj = int(u), int(v)
                targets += [(ci + a, cj + b) for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))
                            if 0 <= ci + a < nx and 0 <= cj + b < ny and ok[(cj + b) * nx + ci + a]]
            for ti, tj in targets:
                tq = tv[tj * nx + ti]
                if (tq < t_here or (tq == t_here and not at_centre)) and (best is None or tq < best[0]):
                    best = (tq, float(ti), float(tj))
        return best

    us, vs = [float(start_uv[0])], [float(start_uv[1])]
    u, v = us[0], vs[0]
    if not quads_holding(u, v):  # the start lies outside the safe region: go to its cell centre
        u, v = float(floor(u + 0.5)), float(floor(v + 0.5))
        us.append(u)
        vs.append(v)
    t_here = value_at(u, v)
    min_drop = MIN_DECREASE_FRACTION * step
    max_moves = int(10.0 * max(t_here, 1.0) / (MIN_DECREASE_FRACTION * step)) + nx * ny + 10
    qi_cached = qj_cached = -1
    t00 = t10 = t01 = t11 = 0.0
    for _ in range(max_moves):
        if abs(u - gu_goal) <= 0.5 and abs(v - gv_goal) <= 0.5:
            break  # in the goal's cell: the last segment stays in that square
        i, j = floor(u), floor(v)
        fu, fv = u - i, v - j
        if fu > 0.0 and fv > 0.0:
            # fast path: inside one open quad (the only one holding the point); its corner
            # values stay cached while the path crosses it
            if i <= gu_goal <= i + 1 and j <= gv_goal <= j + 1:
                break
            if i != qi_cached or j != qj_cached:
                qi_cached, qj_cached = i, j
                k = j * nx + i
                t00, t10, t01, t11 = tv[k], tv[k + 1], tv[k + nx], tv[k + nx + 1]
            gu = (1.0 - fv) * (t10 - t00) + fv * (t11 - t01)
            gv = (1.0 - fu) * (t01 - t00) + fu * (t11 - t10)
            gn = math.hypot(gu, gv)
            if gn > 0.0:
                qu, qv = u - step * gu / gn, v - step * gv / gn
                qu_f, qv_f = qu - i, qv - j
                if 0.0 <= qu_f < 1.0 and 0.0 <= qv_f < 1.0:
                    tq = (t00 * (1.0 - qu_f) + t10 * qu_f) * (1.0 - qv_f) + (t01 * (1.0 - qu_f) + t11 * qu_f) * qv_f
                else:
                    tq = value_if_reachable(i, j, qu, qv)
                if tq is not None and tq <= t_here - min_drop:
                    t_here, u, v = tq, qu, qv
                    us.append(u)
                    vs.append(v)
                    continue
        elif goal_in_quad_of(u, v):
            break
        best = general_move(u, v, t_here)
        if best is None:
            raise RuntimeError(f"gradient descent stuck at grid ({u:.3f}, {v:.3f}) with T = {t_here:.4g}")
        t_here, u, v = best
        us.append(u)
        vs.append(v)
    else:
        raise RuntimeError(f"gradient descent did not reach the goal in {max_moves} moves")
    us.append(gu_goal)
    vs.append(gv_goal)
    return np.column_stack((us, vs))
