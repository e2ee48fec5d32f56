"""Units and physical constants: SI inside the whole project; the few non-SI units users and
scenario files speak (knots, degrees) are converted with these, at the edges.

MAVLink's own wire units (degE7, cm/s, cdeg, ms) are converted only in :mod:`autopilot.mavlink`.
"""

from __future__ import annotations

#: One international knot in m/s (1852 m per hour).
KNOT_MPS = 1852.0 / 3600.0
