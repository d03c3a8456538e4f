"""The safe radius of a no-fly zone (docs/design.md section 9)."""

from __future__ import annotations

import math


def no_fly_safe_radius(r: float, Delta_max: float) -> float:
    """r_safe = sqrt(r^2 + (Delta_max / 2)^2) [m]: the distance from a no-fly zone's centre
    that the cvxpy backend asks of every trajectory point, so that a chord of length <=
    Delta_max [m] between two such points stays outside the circle of radius r [m]
    (docs/design.md section 9)."""
    return math.hypot(r, Delta_max / 2.0)
