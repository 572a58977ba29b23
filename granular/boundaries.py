"""Boundaries: the side wall, the vibrating bases and flat walls (Eqs. 3, 4).

:class:`Boundary` is the extension point.  Subclass it in plain Python by
overriding ``predict(t, position, velocity, radius)`` (absolute time of the
next contact, ``inf`` if none, or ``(time, True)`` for a safe re-check time)
and ``contact(t, position, velocity, radius)`` (outward unit normal and the
boundary velocity); or in Cython against ``granular_ext/_boundaries.pxd``,
overriding ``c_predict`` / ``c_contact``, for full speed.  Gravity is set on
the boundary by ``attach(gravity)`` (``self.gravity``, ``self.gz``...).
An optional ``may_touch(lo, hi, radius)`` tells which cells of the grid a
sphere can touch the boundary from; the event loop predicts the boundary's
contacts only there (the built-in boundaries all have one).
Boundaries compare equal (and hash) by class and ``to_dict()``.
"""

import math

from granular_ext._boundaries import (  # noqa: F401
    KINDS, Boundary, CompiledBoundary, CylinderWall, PlaneWall, SawtoothBase, SinusoidalBase,
    VibratingBase)

__all__ = ["Boundary", "CompiledBoundary", "CylinderWall", "PlaneWall", "SawtoothBase", "SinusoidalBase", "VibratingBase", "KINDS",
           "first_contact"]


def first_contact(c: float, b: float, a: float) -> float:
    """Smallest tau >= 0 with c + b tau + a tau^2 = 0 while the gap closes (inf if never).

    c: the gap now (<= 0: touching, or overlapping by rounding), b: its rate,
    a: half its second derivative.  The plain-Python twin of the compiled kernel
    in granular_ext/_kinematics.pxd (same branches, same rounding), for
    Python boundaries that should agree bit for bit with compiled ones.
    """
    if c <= 0.0:
        if b < 0.0:
            return 0.0                      # touching and approaching: now
        if a < 0.0:
            return 0.0 if b == 0.0 else -b / a   # separating, brought back by gravity
        return math.inf
    if a == 0.0:
        return -c / b if b < 0.0 else math.inf
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return math.inf
    if b < 0.0:
        q = 0.5 * (-b + math.sqrt(disc))    # no cancellation: the first root is c / q
        return c / q
    if a < 0.0:
        return (b + math.sqrt(disc)) / (-2.0 * a)
    return math.inf
