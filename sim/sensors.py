"""The vessels' range sensor: 72 north-aligned sectors of 5 degrees (autopilot.mavlink.hil's
OBSTACLE_DISTANCE convention), seeing the scenario's obstacles, land and the other vessels.

Sector ``i`` is centred on bearing ``i * 5`` degrees clockwise from north and spans +-2.5 deg;
it returns the range from the vessel's centre (where the sensor sits) to the nearest return
within its span, ``inf`` when there is none within ``range_m``.

- **Circles** (obstacles of ``collision_radius_m``, other vessels' hull circles): exact. For a
  circle of radius rho whose centre is at distance D and bearing beta, a ray at offset alpha
  from beta hits it when |sin alpha| <= rho / D, at D cos(alpha) - sqrt(rho^2 - D^2 sin^2 alpha),
  which grows with |alpha|; so a sector's nearest return is at the offset inside its span that
  is closest to beta. An observer inside a circle sees 0 in every sector.
- **Land** (chart cells; off the chart counts as land, a coast at the chart's edge): rays at
  every sector's centre and edges (144 rays 2.5 deg apart) are sampled every
  ``land_sample_step_cells`` cells against the grid in one vectorised gather; the first land
  sample's cell then gives the exact entry distance into that cell's square (slab method). A
  ray can miss a land cell only by clipping its corner by less than a sample step. Observers
  whose distance-to-land (the chart's Euclidean distance field) and distance to the chart's
  edge both exceed the range skip the march: the usual case in open water costs one lookup.
- Optional Gaussian range noise (seeded by the caller's generator), default none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.navigation.chart import Chart
from autopilot.mavlink.hil import SECTOR_COUNT, SECTOR_INCREMENT_DEG



def sector_bearings_rad() -> np.ndarray:
    """Bearings of the sector centres, radians clockwise from north: ``i * 5 deg``."""
    return np.radians(np.arange(SECTOR_COUNT) * SECTOR_INCREMENT_DEG)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a




@dataclass(frozen=True, kw_only=True)
class RangeSensorParams:
    """The range sensor. ``range_m`` is the scenario's ``sensing.range_m``."""

    #: maximum range, m (the paper's influence distance, 200 m, by default)
    range_m: float = 200.0
    #: standard deviation of additive Gaussian noise on each finite return, m (0: none)
    noise_std_m: float = 0.0
    #: sample spacing along a land ray, in chart cells (smaller: fewer clipped corners, slower)
    land_sample_step_cells: float = 0.25

    def __post_init__(self) -> None:
        if not (math.isfinite(self.range_m) and self.range_m > 0.0):
            raise ValueError(f"RangeSensorParams.range_m must be positive, got {self.range_m!r}")
        if not (math.isfinite(self.noise_std_m) and self.noise_std_m >= 0.0):
            raise ValueError(f"RangeSensorParams.noise_std_m must be >= 0, got {self.noise_std_m!r}")
        if not 0.01 <= self.land_sample_step_cells <= 1.0:
            raise ValueError("RangeSensorParams.land_sample_step_cells must be in [0.01, 1], "
                             f"got {self.land_sample_step_cells!r}")


def circle_ranges_m(
    observers_xy_m: np.ndarray,
    centres_xy_m: np.ndarray,
    radii_m: np.ndarray,
    *,
    range_m: float,
    exclude: np.ndarray | None = None,
) -> np.ndarray:
    """Per-sector ranges (N x 72, metres, ``inf`` for no return) from N observers (N x 2, local
    x east / y north) to M circles (centres M x 2, radii M). ``exclude`` (N x M, bool) masks
    pairs an observer must not see (itself)."""
    obs = np.asarray(observers_xy_m, dtype=float).reshape(-1, 2)
    out = np.full((len(obs), SECTOR_COUNT), np.inf)
    cen = np.asarray(centres_xy_m, dtype=float).reshape(-1, 2)
    if len(cen) == 0 or len(obs) == 0:
        return out
    rad = np.asarray(radii_m, dtype=float).reshape(-1)
    dx = cen[None, :, 0] - obs[:, None, 0]
    dy = cen[None, :, 1] - obs[:, None, 1]
    dist = np.hypot(dx, dy)
    seen = dist - rad[None, :] <= range_m
    if exclude is not None:
        seen &= ~exclude
    ii, jj = np.nonzero(seen)
    if len(ii) == 0:
        return out
    d, rho = dist[ii, jj], rad[jj]
    inside = d <= rho
    # each pair touches only the sectors within its angular half-width gamma of its bearing beta:
    # compute those (a window of W sectors per pair), not all 72
    beta_deg = np.degrees(np.arctan2(dx[ii, jj], dy[ii, jj]))
    gamma_rad = np.arcsin(np.minimum(rho / np.where(inside, rho, d), 1.0))
    half_deg = np.degrees(gamma_rad) + SECTOR_INCREMENT_DEG / 2.0
    first = np.ceil((beta_deg - half_deg) / SECTOR_INCREMENT_DEG).astype(np.int64)
    count = np.floor((beta_deg + half_deg) / SECTOR_INCREMENT_DEG).astype(np.int64) - first + 1
    first[inside], count[inside] = 0, SECTOR_COUNT
    count = np.minimum(count, SECTOR_COUNT)
    window = np.arange(int(count.max()))
    sector = first[:, None] + window[None, :]  # (P, W), not yet wrapped
    valid = window[None, :] < count[:, None]
    # offset from beta to the nearest bearing of each sector's span, radians
    alpha_deg = np.abs((sector * SECTOR_INCREMENT_DEG - beta_deg[:, None] + 180.0) % 360.0 - 180.0)
    a_near = np.radians(np.maximum(alpha_deg - SECTOR_INCREMENT_DEG / 2.0, 0.0))
    chord = np.sqrt(np.maximum(rho[:, None] ** 2 - (d[:, None] * np.sin(a_near)) ** 2, 0.0))
    ranges = np.where(a_near <= gamma_rad[:, None], d[:, None] * np.cos(a_near) - chord, np.inf)
    ranges[inside] = 0.0
    ranges[ranges > range_m] = np.inf
    flat = out.reshape(-1)  # a view: scatter the window's minima into (observer, sector)
    np.minimum.at(flat, (ii[:, None] * SECTOR_COUNT + sector % SECTOR_COUNT)[valid], ranges[valid])
    return out


@dataclass(frozen=True, kw_only=True, eq=False)
class ChartFix:
    """Points located on a chart (arrays of N): their cells (clipped to the grid), whether they
    are on the chart, blocked (land or off the chart), their distance to the chart's edge
    (negative off it) and the distance field's value at their cell (centre to the nearest land
    cell's centre, ``inf`` with no land)."""

    xy_m: np.ndarray
    iy: np.ndarray
    ix: np.ndarray
    on_chart: np.ndarray
    blocked: np.ndarray
    edge_distance_m: np.ndarray
    land_distance_m: np.ndarray


class LandScanner:
    """Land (and the chart's edge) seen by the range sensor, for one chart and range.

    Precomputes the 144 ray directions, the sample offsets along them and the grid padded with
    blocked cells; immutable after construction."""

    RAYS_PER_SECTOR_CENTRE_AND_EDGE = 2  # rays at 0 and 2.5 deg past each sector centre

    def __init__(self, chart: Chart, *, range_m: float, sample_step_cells: float = 0.25) -> None:
        self.chart = chart
        self.range_m = float(range_m)
        ray_count = SECTOR_COUNT * self.RAYS_PER_SECTOR_CENTRE_AND_EDGE
        bearings = np.arange(ray_count) * (2.0 * math.pi / ray_count)
        self._dir_x = np.sin(bearings)  # east component of each ray
        self._dir_y = np.cos(bearings)  # north component
        step_m = sample_step_cells * chart.cell_m
        self._samples_m = np.arange(1, int(math.ceil(self.range_m / step_m)) + 1) * step_m
        # sample offsets from the observer in cells, (rays, samples)
        self._off_x_cells = self._dir_x[:, None] * self._samples_m[None, :] / chart.cell_m
        self._off_y_cells = self._dir_y[:, None] * self._samples_m[None, :] / chart.cell_m
        # the grid padded with blocked cells, wider than the range: a sample from an observer on
        # the chart always indexes it without clipping, and off the chart reads as land
        self._pad_cells = int(math.ceil(self.range_m / chart.cell_m)) + 2
        self._blocked_padded = np.pad(chart.land, self._pad_cells, constant_values=True)
        # a point with more than this centre-to-centre distance to land sees no land in range
        self._far_m = self.range_m + math.sqrt(2.0) * chart.cell_m
        for a in (self._dir_x, self._dir_y, self._samples_m, self._off_x_cells, self._off_y_cells,
                  self._blocked_padded):
            _read_only(a)

    def cells_of(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices (iy, ix), clipped to the grid, and whether each point is on the chart."""
        ny, nx = self.chart.shape
        x0, y0 = self.chart.origin_xy_m
        ix = np.floor((x_m - x0) / self.chart.cell_m).astype(np.int64)
        iy = np.floor((y_m - y0) / self.chart.cell_m).astype(np.int64)
        on_chart = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        return np.minimum(np.maximum(iy, 0), ny - 1), np.minimum(np.maximum(ix, 0), nx - 1), on_chart

    def locate(self, xy_m: np.ndarray) -> "ChartFix":
        """Where points (N x 2) are on the chart: computed once, used by the sensor, the
        collision check and the clearance."""
        pts = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        iy, ix, on_chart = self.cells_of(pts[:, 0], pts[:, 1])
        x_min, x_max, y_min, y_max = self.chart.extent_xy_m
        edge = np.minimum(np.minimum(pts[:, 0] - x_min, x_max - pts[:, 0]),
                          np.minimum(pts[:, 1] - y_min, y_max - pts[:, 1]))
        return ChartFix(
            xy_m=pts, iy=iy, ix=ix, on_chart=on_chart,
            blocked=~on_chart | self.chart.land[iy, ix],
            edge_distance_m=edge,
            land_distance_m=self.chart.distance_to_land_m[iy, ix],
        )

    def ranges_m(self, observers_xy_m: np.ndarray, *, fix: "ChartFix | None" = None) -> np.ndarray:
        """Per-sector range to land or the chart's edge (N x 72, metres, ``inf`` for none);
        ``fix`` is :meth:`locate` of the same points, if already at hand."""
        fix = fix if fix is not None else self.locate(observers_xy_m)
        obs = fix.xy_m
        out = np.full((len(obs), SECTOR_COUNT), np.inf)
        may_see = fix.blocked | (fix.land_distance_m <= self._far_m) | (fix.edge_distance_m <= self.range_m)
        if not may_see.any():
            return out
        out[fix.blocked] = 0.0
        todo = np.nonzero(may_see & ~fix.blocked)[0]
        if len(todo) == 0:
            return out
        x0, y0 = self.chart.origin_xy_m
        pad, cell_m = self._pad_cells, self.chart.cell_m
        # observer positions in padded-grid cell units, then every sample's cell: (n, rays, samples)
        fx = ((obs[todo, 0] - x0) / cell_m + pad)[:, None, None]
        fy = ((obs[todo, 1] - y0) / cell_m + pad)[:, None, None]
        # padded coordinates are positive, so truncation is floor; one flat gather (5x faster
        # than 2-D fancy indexing and np.floor on these sizes)
        width = self._blocked_padded.shape[1]
        flat_index = (fy + self._off_y_cells[None]).astype(np.int32)
        flat_index *= width
        flat_index += (fx + self._off_x_cells[None]).astype(np.int32)
        hit = self._blocked_padded.reshape(-1).take(flat_index)
        first = np.argmax(hit, axis=2)  # first land sample of each ray (0 if none)
        any_hit = np.take_along_axis(hit, first[..., None], axis=2)[..., 0]
        ray_m = np.full(first.shape, np.inf)
        n_i, ray_i = np.nonzero(any_hit)
        if len(n_i):
            k = first[n_i, ray_i]
            ny, nx = self.chart.shape
            padded_iy, padded_ix = np.divmod(flat_index[n_i, ray_i, k], width)
            cell_ix, cell_iy = padded_ix - pad, padded_iy - pad
            ray_m[n_i, ray_i] = self._entry_m(
                ox=obs[todo[n_i], 0], oy=obs[todo[n_i], 1],
                dx=self._dir_x[ray_i], dy=self._dir_y[ray_i], cell_iy=cell_iy, cell_ix=cell_ix,
                on_chart=(cell_ix >= 0) & (cell_ix < nx) & (cell_iy >= 0) & (cell_iy < ny),
                lo_m=np.where(k > 0, self._samples_m[np.maximum(k - 1, 0)], 0.0), hi_m=self._samples_m[k],
            )
        ray_m[ray_m > self.range_m] = np.inf
        centre, edge = ray_m[:, 0::2], ray_m[:, 1::2]  # ray 2i at sector i's centre, 2i+1 at its edge
        out[todo] = np.minimum(centre, np.minimum(edge, np.roll(edge, 1, axis=1)))
        return out

    def _entry_m(self, *, ox, oy, dx, dy, cell_iy, cell_ix, on_chart, lo_m, hi_m) -> np.ndarray:
        """Where each ray enters the land it was found in: the cell's square (slab method) on
        the chart, the chart's boundary off it; kept within the bracketing samples."""
        c = self.chart.cell_m
        x0, y0 = self.chart.origin_xy_m
        x_min, x_max, y_min, y_max = self.chart.extent_xy_m
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_x, inv_y = 1.0 / dx, 1.0 / dy
            # entry into the square [cx0, cx0 + c] x [cy0, cy0 + c]
            cx0, cy0 = x0 + cell_ix * c, y0 + cell_iy * c
            tx = np.minimum((cx0 - ox) * inv_x, (cx0 + c - ox) * inv_x)
            ty = np.minimum((cy0 - oy) * inv_y, (cy0 + c - oy) * inv_y)
            enter = np.maximum(np.where(np.isnan(tx), -np.inf, tx), np.where(np.isnan(ty), -np.inf, ty))
            # exit from the chart's box
            ex = np.where(dx > 0, (x_max - ox) * inv_x, np.where(dx < 0, (x_min - ox) * inv_x, np.inf))
            ey = np.where(dy > 0, (y_max - oy) * inv_y, np.where(dy < 0, (y_min - oy) * inv_y, np.inf))
        t = np.where(on_chart, enter, np.minimum(ex, ey))
        return np.minimum(np.maximum(t, lo_m), hi_m)


def add_range_noise_m(
    ranges_m: np.ndarray, *, noise_std_m: float, range_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Gaussian noise on every finite return (clipped at 0; pushed past ``range_m`` becomes
    ``inf``). Draws one value per element whatever the ranges, so a seeded generator gives the
    same sequence whatever the vessels see."""
    if noise_std_m <= 0.0:
        return ranges_m
    noisy = np.maximum(ranges_m + rng.normal(0.0, noise_std_m, ranges_m.shape), 0.0)
    noisy[noisy > range_m] = np.inf
    return noisy
