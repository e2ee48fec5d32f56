"""The nautical chart as an occupancy grid: land and water cells, their mapping to the local
metric frame and to WGS84, and the distance-to-land field.

Grid convention: arrays are indexed ``[iy, ix]`` with ``iy = 0`` the southernmost row and
``ix = 0`` the westernmost column (the PNG is flipped on load, since image row 0 is north).
Cell ``(iy, ix)`` covers ``x in [x0 + ix*c, x0 + (ix+1)*c)``, ``y in [y0 + iy*c, y0 + (iy+1)*c)``
with ``(x0, y0) = origin_xy_m`` the chart's lower-left corner and ``c = cell_m``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.geo import GeoOrigin

#: Pixels darker than this (0-255 grey level) are land: the chart convention is black = land.
LAND_GREY_LEVEL_MAX = 127


class ChartError(ValueError):
    """A chart image that cannot be used (missing, not an image, empty)."""


@dataclass(frozen=True, kw_only=True, eq=False)
class Chart:
    """An occupancy grid in the local frame (x east, y north, metres).

    ``land`` is a boolean array ``[iy, ix]``; True is land. Immutable: the array is made
    read-only on construction.
    """

    land: np.ndarray
    cell_m: float
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    geo: GeoOrigin = field(default_factory=lambda: GeoOrigin(lat_deg=0.0, lon_deg=0.0))

    def __post_init__(self) -> None:
        land = np.ascontiguousarray(self.land, dtype=bool)
        if land.ndim != 2 or min(land.shape) < 2:
            raise ChartError(f"a chart needs a 2-D grid of at least 2 x 2 cells, got shape {land.shape}")
        if not (self.cell_m > 0.0 and math.isfinite(self.cell_m)):
            raise ChartError(f"cell size must be positive, got {self.cell_m} m")
        land.setflags(write=False)
        object.__setattr__(self, "land", land)
        object.__setattr__(self, "origin_xy_m", (float(self.origin_xy_m[0]), float(self.origin_xy_m[1])))

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_png(
        cls, path: Path, *, cell_m: float, origin_xy_m: tuple[float, float], geo: GeoOrigin
    ) -> "Chart":
        """Load a chart image; any pixel darker than mid-grey is land (black = land)."""
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as image:
                grey = np.asarray(image.convert("L"))
        except FileNotFoundError:
            raise ChartError(f"chart file {path} does not exist") from None
        except (UnidentifiedImageError, OSError) as exc:
            raise ChartError(f"chart file {path} is not a readable image ({exc})") from None
        land = np.flipud(grey <= LAND_GREY_LEVEL_MAX)
        return cls(land=land, cell_m=cell_m, origin_xy_m=origin_xy_m, geo=geo)

    @staticmethod
    def png_size(path: Path) -> tuple[int, int]:
        """A chart image's (width, height) in cells, from its header (nothing decoded); raises
        ChartError as :meth:`from_png` does, and for an image too large to decode."""
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as image:
                return image.size
        except FileNotFoundError:
            raise ChartError(f"chart file {path} does not exist") from None
        except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as exc:
            raise ChartError(f"chart file {path} is not a readable image or too large ({exc})") from None

    @classmethod
    def open_water(
        cls,
        *,
        min_xy_m: tuple[float, float],
        max_xy_m: tuple[float, float],
        cell_m: float,
        geo: GeoOrigin,
    ) -> "Chart":
        """An all-water chart covering the box ``min_xy_m``..``max_xy_m`` (for scenarios with
        no chart file)."""
        nx = max(2, int(math.ceil((max_xy_m[0] - min_xy_m[0]) / cell_m)))
        ny = max(2, int(math.ceil((max_xy_m[1] - min_xy_m[1]) / cell_m)))
        return cls(land=np.zeros((ny, nx), dtype=bool), cell_m=cell_m, origin_xy_m=min_xy_m, geo=geo)

    def with_land_discs(self, centres_xy_m: np.ndarray, radii_m: np.ndarray) -> "Chart":
        """A copy with discs of land added (e.g. obstacles a sensor found, for re-planning)."""
        land = self.land.copy()
        yy, xx = self.cell_centres_m()
        for (cx, cy), r in zip(np.asarray(centres_xy_m, float).reshape(-1, 2), np.ravel(radii_m)):
            land |= (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        return Chart(land=land, cell_m=self.cell_m, origin_xy_m=self.origin_xy_m, geo=self.geo)

    # -- geometry -----------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) in cells."""
        return self.land.shape  # type: ignore[return-value]

    @property
    def extent_xy_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the chart's outer edges, metres."""
        ny, nx = self.shape
        x0, y0 = self.origin_xy_m
        return (x0, x0 + nx * self.cell_m, y0, y0 + ny * self.cell_m)

    def cell_centres_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Broadcastable (y, x) arrays of cell-centre coordinates: shapes (ny, 1) and (1, nx)."""
        ny, nx = self.shape
        x0, y0 = self.origin_xy_m
        ys = y0 + (np.arange(ny) + 0.5) * self.cell_m
        xs = x0 + (np.arange(nx) + 0.5) * self.cell_m
        return ys[:, None], xs[None, :]

    def cell_of(self, xy_m: tuple[float, float]) -> tuple[int, int]:
        """(iy, ix) of the cell holding a local point (may be outside the grid)."""
        x0, y0 = self.origin_xy_m
        return (
            int(math.floor((xy_m[1] - y0) / self.cell_m)),
            int(math.floor((xy_m[0] - x0) / self.cell_m)),
        )

    def centre_of(self, iy: int, ix: int) -> tuple[float, float]:
        """Local (x, y) in metres of a cell's centre."""
        x0, y0 = self.origin_xy_m
        return (x0 + (ix + 0.5) * self.cell_m, y0 + (iy + 0.5) * self.cell_m)

    def contains(self, xy_m: tuple[float, float]) -> bool:
        """True if the point lies on the chart (inside its outer edges)."""
        x_min, x_max, y_min, y_max = self.extent_xy_m
        return x_min <= xy_m[0] < x_max and y_min <= xy_m[1] < y_max

    def is_land(self, xy_m: tuple[float, float]) -> bool:
        """True if the point is on a land cell. Off the chart is not land: ask ``contains``."""
        if not self.contains(xy_m):
            return False
        iy, ix = self.cell_of(xy_m)
        return bool(self.land[iy, ix])

    def latlon_of(self, xy_m: tuple[float, float]) -> tuple[float, float]:
        """WGS84 (lat, lon) in degrees of a local point."""
        return self.geo.to_latlon_deg(xy_m[0], xy_m[1])

    def local_of(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Local (x east, y north) in metres of a WGS84 position."""
        return self.geo.to_local_m(lat_deg, lon_deg)

    # -- distance to land ---------------------------------------------------------------------
    @functools.cached_property
    def distance_to_land_m(self) -> np.ndarray:
        """Exact Euclidean distance from each cell centre to the nearest land cell centre,
        metres (0 on land, +inf everywhere on a chart with no land). Read-only."""
        if not self.land.any():
            dist = np.full(self.shape, np.inf)
        else:
            from scipy import ndimage  # here, not at import: 0.4 s of every fleet process's start-up

            dist = ndimage.distance_transform_edt(~self.land) * self.cell_m
        dist.setflags(write=False)
        return dist

    @functools.cached_property
    def _coast_tree(self) -> "spatial.cKDTree | None":  # noqa: F821 (imported when first needed)
        """KD-tree of the centres of land cells that touch water (the coastline)."""
        if not self.land.any():
            return None
        from scipy import ndimage, spatial

        coast = self.land & ~ndimage.binary_erosion(self.land, border_value=1)
        iy, ix = np.nonzero(coast)
        x0, y0 = self.origin_xy_m
        pts = np.column_stack((x0 + (ix + 0.5) * self.cell_m, y0 + (iy + 0.5) * self.cell_m))
        return spatial.cKDTree(pts)

    def clearance_m(self, points_xy_m: np.ndarray) -> np.ndarray:
        """Distance from each point (N x 2, local metres) to the nearest land cell's square,
        metres; 0 for a point on land, +inf on a chart with no land."""
        pts = np.asarray(points_xy_m, dtype=float).reshape(-1, 2)
        tree = self._coast_tree
        if tree is None:
            return np.full(len(pts), np.inf)
        k = min(8, tree.n)
        _, idx = tree.query(pts, k=k)
        idx = np.asarray(idx).reshape(len(pts), k)
        centres = tree.data[idx]  # (N, k, 2)
        half = 0.5 * self.cell_m
        gap = np.maximum(np.abs(pts[:, None, :] - centres) - half, 0.0)
        dist = np.sqrt((gap**2).sum(axis=2)).min(axis=1)
        on_land = np.array([self.is_land((p[0], p[1])) for p in pts], dtype=bool)
        dist[on_land] = 0.0
        return dist
