"""Collision laws: the restitution coefficient of every impact (Eqs. 1-4).

:class:`CollisionRule` is the extension point.  Subclass it in plain Python
by overriding ``restitution(kind, i, j, species_i, species_j, normal_speed,
time) -> c`` (kind: 0 pair, 1 wall, 2 base; j = -1 for a boundary), or in
Cython against ``granular_ext/_rules.pxd`` overriding ``c_restitution``.
A rule with per-species tables returns them from ``species_table()``, so a
:class:`granular.Scene` with more species is rejected when it is built.
Rules compare equal (and hash) by class and ``to_dict()``.

Built in: :class:`ConstantRestitution` (the paper), :class:`ViscoelasticRestitution`
(velocity dependent), :class:`TCModel` (Luding & McNamara) and
:class:`ElasticBelow` (a restitution threshold).
"""

from granular_ext._rules import (  # noqa: F401
    CollisionRule, ConstantRestitution, ElasticBelow, TCModel, ViscoelasticRestitution,
    overrides_in_python)

__all__ = ["CollisionRule", "ConstantRestitution", "ViscoelasticRestitution", "TCModel",
           "ElasticBelow", "overrides_in_python"]
