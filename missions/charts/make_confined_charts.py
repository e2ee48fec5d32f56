"""Draw the two confined-water charts of issue 13 (black = land, white = water):

- ``confined-strait.png`` (580 x 200 px at 20 m a pixel: 11.6 x 4 km, its lower-left corner at
  (-1000, -2000) m): open water, a funnel, a winding passage 460 m wide (a headland on its
  south shore narrows it to 370 m), a neck 280 m wide and 800 m long, a funnel out and open
  water again; the strait runs west to east along a centreline y = c(x).
- ``harbour-entrance.png`` (300 x 480 px at 15 m a pixel: 4.5 x 7.2 km, its lower-left corner
  at (-2250, -5400) m): a coast to the north, a harbour basin 2 x 1.6 km closed to the sea by
  two breakwaters that leave an entrance 300 m wide on the basin's axis x = 0, between two
  jetties 200 m long (the entrance is a short channel), and a pier in the basin's north-east
  corner.

Deterministic: every shape is a fixed function of the position (Gaussian bends of the
centreline, cosine ramps of the widths, a fixed sum of harmonics for the coasts), so the
pictures depend on no random generator and no library version. Geometry in the scenarios'
local frame (x east, y north, metres); ``land_mask()`` functions return ``[row, col]`` with row 0
the top (north) row of the image, as the PNG is stored.

    python missions/charts/make_confined_charts.py   # rewrites both PNGs next to this script
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

# ------------------------------------------------------------------------------------------------
# The strait
# ------------------------------------------------------------------------------------------------
STRAIT_CELL_M = 20.0
STRAIT_ORIGIN_XY_M = (-1400.0, -2000.0)
STRAIT_SIZE_PX = (600, 200)  # (width, height)
#: half-width of the open water either side of the centreline, m (the bays reach the chart's
#: north and south edges, where a strip of coast is left)
OPEN_HALF_M = 1850.0
#: the strait's sections along x, m: (x where the section's half-width is reached, half-width m);
#: between two entries the half-width follows a cosine ramp, so the shores are smooth
STRAIT_HALF_WIDTHS_M = (
    (600.0, OPEN_HALF_M),    # open water at the start (the fleet starts at x = 0)
    (1200.0, 260.0),         # the funnel in; the passage: 520 m
    (4200.0, 260.0),
    (4500.0, 140.0),         # the neck: 280 m
    (5300.0, 140.0),
    (5700.0, OPEN_HALF_M),   # the funnel out; open water to the goal
)
#: the centreline's bends: (x m, offset m, sigma m) of Gaussian bumps y = a * exp(-((x - x0) / sigma)^2)
STRAIT_BENDS = ((2100.0, 220.0, 600.0), (3500.0, -220.0, 600.0))
#: a headland on the passage's south (starboard) shore: (x m, depth m, half-length m)
STRAIT_HEADLAND = (2800.0, 80.0, 250.0)
#: small harmonics on the shores (wavelength m, amplitude m, phase rad), north and south differ
NORTH_SHORE_RIPPLE = ((730.0, 12.0, 0.3), (310.0, 6.0, 1.7))
SOUTH_SHORE_RIPPLE = ((610.0, 12.0, 2.2), (270.0, 6.0, 0.9))


def _cosine_ramp(x: np.ndarray, table: tuple[tuple[float, float], ...]) -> np.ndarray:
    """Piecewise: constant before the first and after the last entry, a half-cosine between
    neighbouring entries (value and slope continuous at the ends of each ramp)."""
    xs = np.array([t[0] for t in table])
    vs = np.array([t[1] for t in table])
    out = np.full_like(x, vs[0], dtype=float)
    for (x0, v0), (x1, v1) in zip(zip(xs[:-1], vs[:-1]), zip(xs[1:], vs[1:])):
        inside = (x >= x0) & (x < x1)
        u = (x[inside] - x0) / (x1 - x0)
        out[inside] = v0 + (v1 - v0) * 0.5 * (1.0 - np.cos(np.pi * u))
    out[x >= xs[-1]] = vs[-1]
    return out


def strait_centreline_y_m(x_m: np.ndarray) -> np.ndarray:
    """The strait's centreline y = c(x), m: straight (y = 0) in the open water, bent in the
    passage (two opposite bends: radius 750 m at the least, up to 24 deg off the axis) and gently
    in the neck (radius 2.4 km at the least)."""
    x = np.asarray(x_m, dtype=float)
    return sum(a * np.exp(-(((x - x0) / s) ** 2)) for x0, a, s in STRAIT_BENDS)


def strait_half_widths_m(x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(north, south) half-widths of the water either side of the centreline at ``x_m``, m,
    measured along the centreline's normal."""
    x = np.asarray(x_m, dtype=float)
    half = _cosine_ramp(x, STRAIT_HALF_WIDTHS_M)
    # the ripples fade out in the open water, where they would only dent the chart's edges
    fade = np.clip((OPEN_HALF_M - half) / (OPEN_HALF_M - 260.0), 0.0, 1.0)
    north = half + fade * sum(a * np.sin(2 * np.pi * x / lam + ph) for lam, a, ph in NORTH_SHORE_RIPPLE)
    south = half + fade * sum(a * np.sin(2 * np.pi * x / lam + ph) for lam, a, ph in SOUTH_SHORE_RIPPLE)
    hx, depth, half_len = STRAIT_HEADLAND
    bump = np.where(np.abs(x - hx) < half_len, 0.5 * (1.0 + np.cos(np.pi * (x - hx) / half_len)), 0.0)
    return north, south - depth * bump


def strait_land_mask() -> np.ndarray:
    """The strait's land mask ``[row, col]``, row 0 the north edge: a cell is land when its
    centre lies farther from the centreline (along the normal at the nearest centreline point)
    than the half-width on its side there."""
    width_px, height_px = STRAIT_SIZE_PX
    x0, y0 = STRAIT_ORIGIN_XY_M
    xs = x0 + (np.arange(width_px) + 0.5) * STRAIT_CELL_M
    ys = y0 + (height_px - np.arange(height_px) - 0.5) * STRAIT_CELL_M  # row 0 north
    # the centreline, sampled every 5 m well beyond the chart's ends (so every cell's nearest
    # point is an interior one)
    sx = np.arange(x0 - 2500.0, x0 + width_px * STRAIT_CELL_M + 2500.0, 5.0)
    sy = strait_centreline_y_m(sx)
    tx, ty = np.gradient(sx), np.gradient(sy)
    norm = np.hypot(tx, ty)
    tx, ty = tx / norm, ty / norm
    north, south = strait_half_widths_m(sx)
    land = np.zeros((height_px, width_px), dtype=bool)
    for row, y in enumerate(ys):
        dx = xs[:, None] - sx[None, :]
        dy = y - sy[None, :]
        nearest = np.argmin(dx * dx + dy * dy, axis=1)
        k = np.arange(width_px)
        lateral = tx[nearest] * dy[0, nearest] - ty[nearest] * dx[k, nearest]  # > 0: to the north (port, eastbound)
        land[row] = (lateral > north[nearest]) | (-lateral > south[nearest])
    return land


# ------------------------------------------------------------------------------------------------
# The harbour
# ------------------------------------------------------------------------------------------------
HARBOUR_CELL_M = 15.0
HARBOUR_ORIGIN_XY_M = (-2250.0, -5400.0)
HARBOUR_SIZE_PX = (300, 480)
#: the basin: x from -BASIN_HALF_WIDTH_M to +BASIN_HALF_WIDTH_M, y from BREAKWATER_Y_M to QUAY_Y_M
BASIN_HALF_WIDTH_M = 1000.0
BREAKWATER_Y_M = 0.0
QUAY_Y_M = 1600.0
#: the breakwaters' thickness, the entrance between them (on x = 0), m, and the jetties that
#: make the entrance a channel: from the breakwaters' inner ends this far out to sea, m
BREAKWATER_THICKNESS_M = 45.0
ENTRANCE_WIDTH_M = 300.0
JETTY_LENGTH_M = 200.0
#: the pier: (x m, width m, length m from the quay southwards)
PIER = (600.0, 45.0, 350.0)
#: the coast outside the harbour: y = COAST_Y_M + harmonics of x (wavelength m, amplitude m, phase)
COAST_Y_M = 1300.0
COAST_RIPPLE = ((1900.0, 120.0, 0.4), (830.0, 45.0, 2.0), (370.0, 15.0, 1.1))


def harbour_land_mask() -> np.ndarray:
    """The harbour's land mask ``[row, col]``, row 0 the north edge: the coast (north of an
    irregular line outside the basin, the straight quay inside it), the two breakwaters (an arm
    from the coast down each side of the basin, then along y = BREAKWATER_Y_M towards the axis,
    then a jetty out to sea either side of the entrance, with a round head) and the pier."""
    width_px, height_px = HARBOUR_SIZE_PX
    x0, y0 = HARBOUR_ORIGIN_XY_M
    xs = x0 + (np.arange(width_px) + 0.5) * HARBOUR_CELL_M
    ys = y0 + (height_px - np.arange(height_px) - 0.5) * HARBOUR_CELL_M
    x, y = np.meshgrid(xs, ys)
    coast = COAST_Y_M + sum(a * np.sin(2 * np.pi * x / lam + ph) for lam, a, ph in COAST_RIPPLE)
    outside = np.abs(x) > BASIN_HALF_WIDTH_M + BREAKWATER_THICKNESS_M
    land = np.where(outside, y >= coast, y >= QUAY_Y_M)
    t = BREAKWATER_THICKNESS_M
    w = BASIN_HALF_WIDTH_M
    jetty_x = ENTRANCE_WIDTH_M / 2.0 + t / 2.0  # a jetty's axis; its inner face leaves the entrance
    arms = (np.abs(x) >= w) & (np.abs(x) <= w + t) & (y >= BREAKWATER_Y_M - t / 2.0)
    along = (np.abs(x) >= jetty_x) & (np.abs(x) <= w + t) & (np.abs(y - BREAKWATER_Y_M) <= t / 2.0)
    jetties = ((np.abs(np.abs(x) - jetty_x) <= t / 2.0) & (y >= BREAKWATER_Y_M - JETTY_LENGTH_M)
               & (y <= BREAKWATER_Y_M + t / 2.0))
    heads = np.hypot(np.abs(x) - jetty_x, y - (BREAKWATER_Y_M - JETTY_LENGTH_M)) <= t / 2.0
    px, pw, plen = PIER
    pier = (np.abs(x - px) <= pw / 2.0) & (y >= QUAY_Y_M - plen)
    return land | arms | along | jetties | heads | pier


# ------------------------------------------------------------------------------------------------
def _save(mask: np.ndarray, name: str) -> None:
    out = Path(__file__).with_name(name)
    grey = np.where(mask, 0, 255).astype(np.uint8)
    Image.fromarray(grey).save(out, optimize=True)
    print(f"{out}: {mask.shape[1]} x {mask.shape[0]} px, {int(mask.sum())} land pixels")


def main() -> None:
    _save(strait_land_mask(), "confined-strait.png")
    _save(harbour_land_mask(), "harbour-entrance.png")


if __name__ == "__main__":
    main()
