"""Random deployments of a ``kind = "deployments"`` study: where the K UEs and W IRSs of
deployment i stand.

Deployment i is drawn from ``numpy.random.default_rng([seed, i])`` alone, so adding
deployments (a larger ``count``) never changes the earlier ones, and its positions are part
of the case identity (they are the scenario's ``q_U`` and ``q_I``).  In the area
[0, area_m[0]] x [0, area_m[1]] [m]:

* the UEs are uniform;
* ``placement = "uniform"``: the IRSs are uniform too;
* ``placement = "near_ue"``: each IRS picks a UE at random and stands uniform in the disc of
  radius ``near_ue_radius_m`` around it, redrawn until it lies inside the area (the disc
  around a UE in the area always meets the area, so this ends).

Every other value (q_0, q_F, heights, M, ...) is the study's ``[scenario]``.  The study's
validation (pipeline/study/) checks each drawn deployment against the problem-size limits
and the physics; :func:`pipeline.study.cases.expand_study` turns each into its cases.  Pure numpy:
it knows only the fields of ``[deployments]`` and replaces two fields of the scenario.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: draws of one IRS position in the disc around its UE before the draw moves to the part of
#: the disc inside the area (:func:`_in_disc_and_area`): a disc no larger than the area lands
#: inside with probability >= 1/4 per draw, one far larger (radius 1e6 m in a 1 m area)
#: almost never
_NEAR_UE_TRIES = 1000


def positions(dep, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(q_U [K, 2], q_I [W, 2]) [m] of deployment ``i`` of ``dep`` (a
    :class:`pipeline.study.schema.Deployments`)."""
    rng = np.random.default_rng([int(dep.seed), int(i)])
    area = np.asarray(dep.area_m, dtype=float)
    q_U = rng.uniform(0.0, 1.0, size=(dep.K, 2)) * area
    if dep.placement == "uniform":
        q_I = rng.uniform(0.0, 1.0, size=(dep.W, 2)) * area
        return q_U, q_I
    q_I = np.empty((dep.W, 2))
    for w in range(dep.W):
        k = int(rng.integers(dep.K))
        for _ in range(_NEAR_UE_TRIES):
            r = dep.near_ue_radius_m * np.sqrt(rng.uniform())  # uniform in the disc
            phi = rng.uniform(0.0, 2.0 * np.pi)
            p = q_U[k] + r * np.array([np.cos(phi), np.sin(phi)])
            if np.all(p >= 0.0) and np.all(p <= area):
                q_I[w] = p
                break
        else:  # a disc much larger than the area: draw in the part of it inside the area
            q_I[w] = _in_disc_and_area(rng, q_U[k], dep.near_ue_radius_m, area)
    return q_U, q_I


def _in_disc_and_area(rng, c, r: float, area) -> np.ndarray:
    """A point uniform in the disc of radius ``r`` [m] around ``c`` intersected with the area
    [0, area[0]] x [0, area[1]] [m], by rejection from the smallest box holding both; the
    disc's centre lies in the area, so each draw is accepted with probability >= pi / 16."""
    lo, hi = np.maximum(c - r, 0.0), np.minimum(c + r, area)
    while True:
        p = lo + rng.uniform(0.0, 1.0, size=2) * (hi - lo)
        if np.hypot(*(p - c)) <= r:
            return p


def scenarios(study) -> list:
    """The scenario of every deployment of ``study``, in order: its ``[scenario]`` with the
    drawn ``q_U`` and ``q_I`` (tuples of (x, y) [m], like a study file gives them)."""
    dep = study.deployments
    out = []
    for i in range(dep.count):
        q_U, q_I = positions(dep, i)
        out.append(
            dataclasses.replace(
                study.scenario,
                q_U=tuple((float(x), float(y)) for x, y in q_U),
                q_I=tuple((float(x), float(y)) for x, y in q_I),
            )
        )
    return out
