"""granular: event-driven molecular dynamics of inelastic hard spheres.

Reproduces and extends Krouskop & Talbot, "Studies of mass and size effects in
three-dimensional vibrofluidized granular mixtures": a binary mixture of
inelastic hard spheres in a vertical cylinder under gravity, driven by a
vibrating base, simulated event by event on a compiled Cython loop.
"""

__version__ = "0.1.0"

from .errors import CollapseError, CorruptFileError, GranularError, ValidationError  # noqa: F401
