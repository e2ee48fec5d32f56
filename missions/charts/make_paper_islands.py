"""Draw ``paper-islands.png``: a 200 x 200 chart of irregular islands in the spirit of the paper's
figure 11 (black = land, white = water). A route from the lower-left corner to the upper-right
one has to weave between them.

Deterministic: every island is a star-shaped blob whose radius is a fixed sum of harmonics of
the polar angle, so the picture depends on no random generator and no library version.

    python missions/charts/make_paper_islands.py      # rewrites paper-islands.png next to it
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

SIZE_PX = 200
#: (centre x, centre y, mean radius) in pixels, y up; then (amplitude, phase) of harmonics 2, 3, 5
ISLANDS = (
    ((58.0, 52.0, 21.0), ((0.18, 0.4), (0.10, 1.9), (0.05, 0.7))),
    ((104.0, 100.0, 24.0), ((0.22, 2.1), (0.12, 0.3), (0.06, 2.8))),
    ((152.0, 150.0, 19.0), ((0.15, 1.0), (0.14, 2.5), (0.05, 0.2))),
    ((42.0, 122.0, 17.0), ((0.20, 2.9), (0.08, 1.1), (0.07, 1.7))),
    ((124.0, 42.0, 16.0), ((0.16, 0.9), (0.12, 2.2), (0.06, 0.4))),
    ((168.0, 86.0, 14.0), ((0.25, 1.6), (0.09, 0.6), (0.05, 2.4))),
    ((96.0, 162.0, 15.0), ((0.14, 0.2), (0.15, 1.4), (0.06, 3.0))),
    ((28.0, 178.0, 8.0), ((0.20, 1.2), (0.10, 0.5), (0.04, 1.0))),
    ((176.0, 22.0, 9.0), ((0.18, 2.4), (0.10, 2.0), (0.05, 0.1))),
    ((78.0, 78.0, 5.0), ((0.15, 0.8), (0.10, 1.5), (0.05, 2.2))),
    ((140.0, 118.0, 6.0), ((0.20, 0.3), (0.10, 2.7), (0.05, 1.3))),
)


def land_mask() -> np.ndarray:
    """The land mask ``[row, col]`` with row 0 the top (north) row of the image."""
    ys, xs = np.mgrid[0:SIZE_PX, 0:SIZE_PX] + 0.5
    ys = SIZE_PX - ys  # y up
    land = np.zeros((SIZE_PX, SIZE_PX), dtype=bool)
    for (cx, cy, r0), harmonics in ISLANDS:
        theta = np.arctan2(ys - cy, xs - cx)
        radius = r0 * (1.0 + sum(a * np.cos(k * theta + phase)
                                 for k, (a, phase) in zip((2, 3, 5), harmonics)))
        land |= np.hypot(xs - cx, ys - cy) <= radius
    return land


def main() -> None:
    out = Path(__file__).with_name("paper-islands.png")
    grey = np.where(land_mask(), 0, 255).astype(np.uint8)
    Image.fromarray(grey).save(out, optimize=True)
    print(f"{out}: {SIZE_PX} x {SIZE_PX} px, {int((grey == 0).sum())} land pixels")


if __name__ == "__main__":
    main()
