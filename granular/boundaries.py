"""Boundaries: the side wall, the vibrating bases and flat walls (Eqs. 3, 4).

:class:`Boundary` is the extension point.  Subclass it in plain Python by
overriding ``predict(t, position, velocity, radius)`` (absolute time of the
next contact, ``inf`` if none, or ``(time, True)`` for a safe re-check time)
and ``contact(t, position, velocity, radius)`` (outward unit normal and the
boundary velocity); or in Cython against ``granular_ext/_boundaries.pxd``,
overriding ``c_predict`` / ``c_contact``, for full speed.  Gravity is set on
the boundary by ``attach(gravity)`` (``self.gravity``, ``self.gz``...).
"""

from granular_ext._boundaries import (  # noqa: F401
    KINDS, Boundary, CylinderWall, PlaneWall, SawtoothBase, SinusoidalBase, VibratingBase)

__all__ = ["Boundary", "CylinderWall", "PlaneWall", "SawtoothBase", "SinusoidalBase", "VibratingBase", "KINDS"]
