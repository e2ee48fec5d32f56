"""The formation laws' inputs checked once, the same way everywhere: a position or velocity in
the local frame as a finite (east, north) pair, a set of them as an N x 2 array, obstacle
radii, and positive finite gains and distances (each raises ValueError naming the argument);
and a vector's direction."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


def require(ok: bool, message: str) -> None:
    """ValueError(``message``) unless ``ok``."""
    if not ok:
        raise ValueError(message)


def require_positive(name: str, value: float) -> None:
    """``value`` is a positive finite number (not a bool)."""
    require(not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0,
            f"{name} must be a positive finite number, got {value!r}")


def as_xy(value: ArrayLike, name: str) -> np.ndarray:
    """``value`` as a finite (east, north) pair, shape (2,)."""
    arr = np.asarray(value, dtype=float)
    # element-wise math.isfinite: a tenth of np.all(np.isfinite(...))'s cost on two numbers
    if arr.shape != (2,) or not (math.isfinite(arr[0]) and math.isfinite(arr[1])):
        raise ValueError(f"{name} must be a finite (east, north) pair, got {value!r}")
    return arr


def as_points(value: ArrayLike, name: str) -> np.ndarray:
    """``value`` as N finite (east, north) points, shape (N, 2) (N may be 0)."""
    arr = np.asarray(value, dtype=float)
    arr = arr.reshape(-1, 2) if arr.size else np.zeros((0, 2))
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must hold finite (east, north) points")
    return arr


def as_radii(value: ArrayLike | None, n: int) -> np.ndarray:
    """Obstacle radii (m, finite, >= 0) for ``n`` obstacles, shape (n,): zeros for None, a scalar broadcast."""
    if value is None:
        return np.zeros(n)
    r = np.broadcast_to(np.asarray(value, dtype=float), (n,)) if n else np.zeros(0)
    if not (np.isfinite(r).all() and (r >= 0.0).all()):
        raise ValueError("obstacle radii must be finite and >= 0")
    return r


def unit_or(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``v`` over its length, or ``fallback`` for a (nearly) zero ``v``."""
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 1e-12 else fallback
