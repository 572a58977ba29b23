# cython: language_level=3
"""Rough spheres: tangential laws and the rough collision rule.

A rough impact (docs/theory.rst, "Rough spheres") has a normal part, Eq. (1)
or Eqs. (3)/(4) with the restitution e of any :class:`CollisionRule`, and a
tangential part: the contact point's tangential velocity g_t leaves as
-beta g_t, with the impulse J_t = -m_t (1 + beta) g_t acting on the spins
too.  A tangential law decides beta in [-1, 1] (it may depend on the kind, the
species, e, the normal and tangential contact speeds and the mass ratio
m_n / m_t that Walton's friction needs).  Compiled laws override the cdef
kernel ``c_beta``; a plain-Python subclass overrides :meth:`TangentialLaw.beta`.

:class:`RoughRule` couples a normal rule, a tangential law and the moments of
inertia I = q m r^2 per species; its ``c_pair`` / ``c_boundary`` apply a whole
impact, and ``pair_impact`` / ``boundary_impact`` are their Python face.
"""

import numbers

import numpy as np

from granular_ext._boundaries cimport KIND_PAIR, KIND_WALL, KIND_BASE
from granular_ext._boundaries import (_reconstruct, _invalid, _is_real, _number, _params, _value_eq,
                                      _value_ne, _value_hash)
from granular_ext._rules cimport CollisionRule, call_restitution
from granular_ext._rules import overrides_in_python, _inner_state, _set_inner_state
from granular_ext._impacts cimport pair_impulse, boundary_reflect, normal_approach
from granular_ext._rough_impacts cimport (pair_slip, boundary_slip, pair_tangential_mass,
                                          boundary_tangential_mass, pair_tangential_impulse,
                                          boundary_tangential_impulse, walton_beta)

_BETA = "a tangential restitution in [-1, 1] (-1 smooth, +1 perfectly rough)"
_MU = "a Coulomb friction coefficient >= 0"
_Q = "a moment-of-inertia factor q in (0, 1] (I = q m r^2; 2/5 a solid sphere, 2/3 a hollow one)"
_KINDS = ("pair", "wall", "base")


cdef class TangentialLaw:
    """Abstract tangential law of rough spheres.  Subclass in Python
    (override :meth:`beta`) or in Cython against ``granular_ext/_tangential.pxd``
    (override ``c_beta``)."""

    def __init__(self):
        self.n_species = 0

    def attach(self, int n_particles, int n_species):
        """Called before the run (allocate per-particle state)."""
        self.n_species = n_species

    def beta(self, int kind, int i, int j, int species_i, int species_j, double restitution,
             double normal_speed, double tangential_speed, double mass_ratio):
        """Tangential restitution in [-1, 1] of one impact (see module doc)."""
        raise NotImplementedError(f"{type(self).__name__} must implement beta()")

    cdef double c_beta(self, int kind, int i, int j, int si, int sj, double e,
                       double gn, double gt, double ratio) except? -2.0:
        return _py_beta(self, kind, i, j, si, sj, e, gn, gt, ratio)

    def to_dict(self):
        raise NotImplementedError

    def species_table(self):
        """``(name, values, S)`` of a per-species table, or None."""
        return None

    def __eq__(self, other):
        return _value_eq(self, other)

    def __ne__(self, other):
        return _value_ne(self, other)

    def __hash__(self):
        return _value_hash(self)


cdef double _py_beta(TangentialLaw law, int kind, int i, int j, int si, int sj, double e,
                     double gn, double gt, double ratio) except? -2.0:
    """A Python subclass's beta(), checked: a real number in [-1, 1]."""
    res = law.beta(kind, i, j, si, sj, e, gn, gt, ratio)
    if not _is_real(res):
        from granular.errors import ExtensionError
        raise ExtensionError(f"{type(law).__name__}.beta returned {res!r} of type "
                             f"{type(res).__name__}: a tangential restitution must be a real number in [-1, 1]")
    b = float(res)
    if not (-1.0 <= b <= 1.0):
        raise ValueError(f"{type(law).__name__}.beta returned {b!r}: "
                         "a tangential restitution must lie in [-1, 1]")
    return b


cdef double call_beta(TangentialLaw law, bint python, int kind, int i, int j, int si, int sj,
                      double e, double gn, double gt, double ratio) except? -2.0:
    cdef double b
    if python:
        return _py_beta(law, kind, i, j, si, sj, e, gn, gt, ratio)
    b = law.c_beta(kind, i, j, si, sj, e, gn, gt, ratio)
    if not (-1.0 <= b <= 1.0):          # (NaN too) a compiled law is checked like a Python one
        raise ValueError(f"{type(law).__name__}.c_beta returned {b!r}: "
                         "a tangential restitution must lie in [-1, 1]")
    return b


def _check_kind(owner, int kind):
    if kind not in (KIND_PAIR, KIND_WALL, KIND_BASE):
        raise _invalid(owner, "kind", kind, "0 (pair), 1 (wall) or 2 (base)")


def _per_kind(owner, pair, wall, base, ok, allowed):
    """(pair, wall, base) as floats; wall and base default to pair."""
    p = _number(owner, "pair", pair, ok, allowed)
    w = p if wall is None else _number(owner, "wall", wall, ok, allowed)
    b = p if base is None else _number(owner, "base", base, ok, allowed)
    return p, w, b


cdef class ConstantTangential(TangentialLaw):
    """A constant tangential restitution beta per kind of impact (pair, wall,
    base; wall and base default to the pair's): -1 smooth, 0 the contact
    point stops sliding, +1 perfectly rough."""

    def __init__(self, pair, wall=None, base=None):
        TangentialLaw.__init__(self)
        p, w, b = _per_kind(type(self).__name__, pair, wall, base,
                            lambda x: -1.0 <= x <= 1.0, _BETA)
        self._beta[0], self._beta[1], self._beta[2] = p, w, b

    cdef double c_beta(self, int kind, int i, int j, int si, int sj, double e,
                       double gn, double gt, double ratio) except? -2.0:
        return self._beta[kind]

    def beta(self, int kind, int i, int j, int species_i, int species_j, double restitution,
             double normal_speed, double tangential_speed, double mass_ratio):
        _check_kind(type(self).__name__ + ".beta", kind)
        return self._beta[kind]

    @property
    def pair(self):
        return self._beta[0]

    @property
    def wall(self):
        return self._beta[1]

    @property
    def base(self):
        return self._beta[2]

    def to_dict(self):
        return {"pair": self._beta[0], "wall": self._beta[1], "base": self._beta[2]}

    @classmethod
    def from_dict(cls, d):
        d = _params(cls, d, {"pair": _BETA}, ("wall", "base"))
        return cls(d["pair"], d.get("wall"), d.get("base"))

    def __reduce__(self):
        return (_reconstruct, (type(self), ConstantTangential, (self._beta[0], self._beta[1], self._beta[2]),
                               getattr(self, '__dict__', None)))

    def __repr__(self):
        return f"ConstantTangential(pair={self._beta[0]!r}, wall={self._beta[1]!r}, base={self._beta[2]!r})"


cdef class WaltonFriction(TangentialLaw):
    """Walton's three-parameter model (with the normal restitution e of the
    rule's normal law): Coulomb friction ``mu`` and the tangential restitution
    ``beta0`` of a sticking contact, the stick/slide switch decided by the
    contact-point velocity (docs/theory.rst, "Rough spheres").  ``wall`` and
    ``base`` give (mu, beta0) of those impacts; they default to the pair's."""

    def __init__(self, mu, beta0, wall=None, base=None):
        TangentialLaw.__init__(self)
        owner = type(self).__name__
        self._mu[0] = _number(owner, "mu", mu, lambda x: x >= 0.0, _MU)
        self._beta0[0] = _number(owner, "beta0", beta0, lambda x: -1.0 <= x <= 1.0, _BETA)
        for k, name, given in ((1, "wall", wall), (2, "base", base)):
            if given is None:
                self._mu[k], self._beta0[k] = self._mu[0], self._beta0[0]
                continue
            if isinstance(given, (str, bytes)) or not hasattr(given, "__len__") or len(given) != 2:
                raise _invalid(owner, name, given, "a pair (mu, beta0) or None (the pair impacts' values)")
            self._mu[k] = _number(owner, f"{name}[0]", given[0], lambda x: x >= 0.0, _MU)
            self._beta0[k] = _number(owner, f"{name}[1]", given[1], lambda x: -1.0 <= x <= 1.0, _BETA)

    cdef double c_beta(self, int kind, int i, int j, int si, int sj, double e,
                       double gn, double gt, double ratio) except? -2.0:
        return walton_beta(self._mu[kind], self._beta0[kind], e, gn, gt, ratio)

    def beta(self, int kind, int i, int j, int species_i, int species_j, double restitution,
             double normal_speed, double tangential_speed, double mass_ratio):
        _check_kind(type(self).__name__ + ".beta", kind)
        return walton_beta(self._mu[kind], self._beta0[kind], restitution, normal_speed,
                           tangential_speed, mass_ratio)

    @property
    def mu(self):
        return self._mu[0]

    @property
    def beta0(self):
        return self._beta0[0]

    @property
    def wall(self):
        return (self._mu[1], self._beta0[1])

    @property
    def base(self):
        return (self._mu[2], self._beta0[2])

    def to_dict(self):
        return {"mu": self._mu[0], "beta0": self._beta0[0], "wall": list(self.wall),
                "base": list(self.base)}

    @classmethod
    def from_dict(cls, d):
        d = _params(cls, d, {"mu": _MU, "beta0": _BETA}, ("wall", "base"))
        return cls(d["mu"], d["beta0"], d.get("wall"), d.get("base"))

    def __reduce__(self):
        return (_reconstruct, (type(self), WaltonFriction, (self._mu[0], self._beta0[0], self.wall, self.base),
                               getattr(self, '__dict__', None)))

    def __repr__(self):
        return (f"WaltonFriction(mu={self._mu[0]!r}, beta0={self._beta0[0]!r}, wall={self.wall!r}, "
                f"base={self.base!r})")


def _inertia(owner, inertia):
    """q per species as a float array (a scalar: one value for every species)."""
    if isinstance(inertia, (str, bytes, bool, np.bool_)):
        raise _invalid(owner, "inertia", inertia, _Q)
    if isinstance(inertia, numbers.Real):
        return np.array([_number(owner, "inertia", inertia, lambda x: 0.0 < x <= 1.0, _Q)])
    try:
        values = list(inertia)
    except TypeError:
        raise _invalid(owner, "inertia", inertia, _Q + ", or one such value per species") from None
    if not values:
        raise _invalid(owner, "inertia", inertia, _Q + ", or one such value per species")
    return np.array([_number(owner, f"inertia[{k}]", q, lambda x: 0.0 < x <= 1.0, _Q)
                     for k, q in enumerate(values)])


cdef class RoughRule(CollisionRule):
    """Rough spheres: the normal restitution from ``normal`` (any
    CollisionRule: constant, viscoelastic, TC, ...), the tangential
    restitution from ``tangential`` (a TangentialLaw), moments of inertia
    I = q m r^2 with ``inertia`` = q (one value, or one per species; 2/5 by
    default, a solid sphere).  As a CollisionRule it answers the normal
    coefficient; ``needs_spin`` tells the simulation the particles carry spin."""

    needs_spin = True

    def __init__(self, normal, tangential, inertia=0.4):
        CollisionRule.__init__(self)
        owner = type(self).__name__
        from granular.scene import _type_name
        if not isinstance(normal, CollisionRule):
            raise _invalid(owner, "normal", normal, "a granular.CollisionRule instance",
                           f"got an instance of {_type_name(normal)}")
        if isinstance(normal, RoughRule):
            raise _invalid(owner, "normal", normal, "a normal (smooth) CollisionRule, not another RoughRule")
        if not isinstance(tangential, TangentialLaw):
            raise _invalid(owner, "tangential", tangential, "a granular.rough.TangentialLaw instance",
                           f"got an instance of {_type_name(tangential)}")
        self.normal = normal
        self.tangential = tangential
        self._q = _inertia(owner, inertia)
        self.normal_python = overrides_in_python(normal, ("restitution",))
        self.tangential_python = overrides_in_python(tangential, ("beta",))

    def attach(self, int n_particles, int n_species):
        if self._q.shape[0] != 1 and self._q.shape[0] < n_species:
            raise _invalid(type(self).__name__, "inertia", np.asarray(self._q).tolist(),
                           f"one value, or one per species ({n_species})")
        if self._q.shape[0] == 1 and n_species > 1:
            self._q = np.full(n_species, self._q[0])
        self.normal.attach(n_particles, n_species)
        self.tangential.attach(n_particles, n_species)
        self.normal_python = overrides_in_python(self.normal, ("restitution",))
        self.tangential_python = overrides_in_python(self.tangential, ("beta",))
        self.n_species = n_species

    @property
    def inertia(self):
        """q per species (one value until attached to a scene of more species)."""
        return np.asarray(self._q).copy()

    cdef double c_restitution(self, int kind, int i, int j, int si, int sj,
                              double vn, double t) except? -1.0:
        return call_restitution(self.normal, self.normal_python, kind, i, j, si, sj, vn, t)

    def restitution(self, int kind, int i, int j, int species_i, int species_j,
                    double normal_speed, double time):
        return self.normal.restitution(kind, i, j, species_i, species_j, normal_speed, time)

    cdef double c_pair(self, int i, int j, int si, int sj, double* va, double* vb, double* wa,
                       double* wb, const double* n, double ma, double mb, double ra, double rb,
                       double t) except? -2.0:
        """A whole pair impact (the normal part Eq. (1), then the tangential
        part); returns the normal restitution (-1 for a graze: nothing done)."""
        cdef double u = normal_approach(va, vb, n)
        cdef double gt[3]
        cdef double c, s, mt, beta
        if not u > 0.0:
            return -1.0
        c = call_restitution(self.normal, self.normal_python, KIND_PAIR, i, j, si, sj, u, t)
        pair_impulse(va, vb, n, ma, mb, c, u)
        # g_t is unchanged by the normal impulse (it acts along n only), so it
        # is read after it, from the velocities the tangential part updates
        s = pair_slip(gt, va, vb, wa, wb, n, ra, rb)
        cdef double qa = self._q_of(si), qb = self._q_of(sj)
        mt = pair_tangential_mass(ma, mb, qa, qb)
        beta = call_beta(self.tangential, self.tangential_python, KIND_PAIR, i, j, si, sj, c, u, s,
                         (ma * mb / (ma + mb)) / mt)
        pair_tangential_impulse(va, vb, wa, wb, n, gt, ma, mb, ra, rb, qa, qb, mt, beta)
        return c

    cdef double c_boundary(self, int kind, int i, int si, double* v, double* w, const double* vw,
                           const double* n, double m, double r, double t) except? -2.0:
        """A whole boundary impact (Eqs. (3)/(4), then the tangential part)."""
        cdef double rel[3]
        cdef double gt[3]
        cdef double u = 0.0, c, s, mt, beta, q = self._q_of(si)
        cdef int k
        for k in range(3):
            rel[k] = v[k] - vw[k]
            u += rel[k] * n[k]
        if not u > 0.0:
            return -1.0
        c = call_restitution(self.normal, self.normal_python, kind, i, -1, si, si, u, t)
        boundary_reflect(v, n, c, u)
        s = boundary_slip(gt, v, vw, w, n, r)
        mt = boundary_tangential_mass(m, q)
        beta = call_beta(self.tangential, self.tangential_python, kind, i, -1, si, si, c, u, s, m / mt)
        boundary_tangential_impulse(v, w, n, gt, m, r, q, mt, beta)
        return c

    def pair_impact(self, int i, int j, int species_i, int species_j, va, vb, wa, wb, n,
                    double ma, double mb, double ra, double rb, double time=0.0):
        """The compiled pair impact on copies: (va', vb', wa', wb', c), c = -1
        for a graze (the engine's kernel, for tests and the reference kernel)."""
        cdef double[::1] a = np.array(va, dtype=np.float64), b = np.array(vb, dtype=np.float64)
        cdef double[::1] x = np.array(wa, dtype=np.float64), y = np.array(wb, dtype=np.float64)
        cdef double[::1] nn = np.array(n, dtype=np.float64)
        self._face(species_i, species_j)
        c = self.c_pair(i, j, species_i, species_j, &a[0], &b[0], &x[0], &y[0], &nn[0], ma, mb, ra, rb, time)
        return np.asarray(a), np.asarray(b), np.asarray(x), np.asarray(y), c

    def boundary_impact(self, int kind, int i, int species, v, w, vw, n, double m, double r,
                        double time=0.0):
        """The compiled boundary impact on copies: (v', w', c)."""
        cdef double[::1] a = np.array(v, dtype=np.float64), x = np.array(w, dtype=np.float64)
        cdef double[::1] ww = np.array(vw, dtype=np.float64), nn = np.array(n, dtype=np.float64)
        if kind not in (KIND_WALL, KIND_BASE):
            raise _invalid(type(self).__name__ + ".boundary_impact", "kind", kind, "1 (wall) or 2 (base)")
        self._face(species, species)
        c = self.c_boundary(kind, i, species, &a[0], &x[0], &ww[0], &nn[0], m, r, time)
        return np.asarray(a), np.asarray(x), c

    cdef double _q_of(self, int s) noexcept:
        """q of species s (one value: every species)."""
        return self._q[0] if self._q.shape[0] == 1 else self._q[s]

    def _face(self, int si, int sj):
        S = self._q.shape[0]
        if S == 1 and self.n_species == 0:        # one q, not attached: any species
            return
        for name, s in (("species_i", si), ("species_j", sj)):
            if not (0 <= s < S):
                raise _invalid(type(self).__name__, name, s,
                               f"a species index from 0 to {S - 1} (the rule's inertia table)")

    def get_state(self):
        """The normal rule's state (keys ``inner.<key>``; empty if it keeps none)."""
        return _inner_state(self.normal)

    def set_state(self, state):
        _set_inner_state(self.normal, state)

    def species_table(self):
        t = self.normal.species_table()
        if t is not None:
            return (f"normal.{t[0]}", t[1], t[2])
        if self._q.shape[0] > 1:
            return ("inertia", np.asarray(self._q).tolist(), self._q.shape[0])
        return None

    def to_dict(self):
        q = np.asarray(self._q).tolist()
        return {"normal": _table(self.normal), "tangential": _table(self.tangential),
                "inertia": q[0] if len(q) == 1 else q}

    @classmethod
    def from_dict(cls, d):
        d = _params(cls, d, {"normal": "the normal rule's table (class = 'module.QualName', ...)",
                             "tangential": "the tangential law's table (class = 'module.QualName', ...)"},
                    ("inertia",))
        return cls(_sub(cls.__name__, "normal", d["normal"]),
                   _sub(cls.__name__, "tangential", d["tangential"]), d.get("inertia", 0.4))

    def __reduce__(self):
        return (_reconstruct, (type(self), RoughRule, (self.normal, self.tangential, self.inertia),
                               getattr(self, '__dict__', None)))

    def __repr__(self):
        return f"RoughRule(normal={self.normal!r}, tangential={self.tangential!r}, inertia={self.inertia.tolist()!r})"


def _table(obj):
    """A nested extension object as ``{"class": path, **params}``."""
    return {"class": f"{type(obj).__module__}.{type(obj).__qualname__}", **obj.to_dict()}


def _sub(owner, field, d):
    """A nested extension object from its ``{"class": path, ...}`` table
    (errors name ``owner.field``)."""
    from granular.errors import ValidationError
    from granular.scene import _ext_from_dict, _hint
    try:
        return _ext_from_dict(d, field)
    except ValidationError as e:
        raise _invalid(owner, getattr(e, "rel", e.field), e.value, e.allowed, _hint(e)) from None
