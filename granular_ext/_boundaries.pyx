# cython: language_level=3
"""Boundaries of the container: when a sphere hits them, and the contact geometry.

Each boundary answers two questions (DynamO's design): *when* (``c_predict``,
the absolute time of the next contact) and *what* (``c_contact``, the outward
unit normal and the boundary velocity at contact).  The collision law itself
(Eqs. 3 and 4 of Krouskop & Talbot, with the restitution of a
:class:`CollisionRule`) is applied by the event loop:

    v' = v - (1 + c) [(v - v_w) . n] n

Compiled boundaries override the cdef kernels; a plain-Python subclass
overrides :meth:`Boundary.predict` and :meth:`Boundary.contact` and runs on
the same loop through :func:`py_predict` / :func:`py_contact` (slower; the
simulation warns once when it is attached).
"""

import numpy as np
cimport numpy as cnp
from libc.math cimport sqrt, floor, sin, cos, fabs, INFINITY, M_PI, isfinite, fmax

from granular_ext._kinematics cimport first_contact

cnp.import_array()

KINDS = ("pair", "wall", "base", "wall_stabiliser", "base_stabiliser")
_KIND_OF_NAME = {name: k for k, name in enumerate(KINDS)}


def _reconstruct(cls, base, args, state):
    """Unpickle / copy a compiled object, or a Python subclass of one: build
    ``cls`` without its own __init__, initialise the compiled base from
    ``args`` and restore the subclass's instance dict."""
    obj = cls.__new__(cls)
    base.__init__(obj, *args)
    if state:
        obj.__dict__.update(state)
    return obj


def _kind_value(kind):
    if isinstance(kind, str):
        if kind not in ("wall", "base"):
            raise ValueError(f"kind = {kind!r} is invalid: a boundary's kind is 'wall' or 'base'")
        return _KIND_OF_NAME[kind]
    k = int(kind)
    if k not in (KIND_WALL, KIND_BASE):
        raise ValueError(f"kind = {kind!r} is invalid: a boundary's kind is 'wall' (1) or 'base' (2)")
    return k


cdef class Boundary:
    """Abstract boundary.  Subclass in Python (override :meth:`predict` and
    :meth:`contact`) or in Cython (override ``c_predict`` and ``c_contact``).

    ``kind`` is ``"wall"`` or ``"base"``; it selects the restitution
    coefficient (c_w or c_b of the species) and the ledger entry.
    """

    def __init__(self, kind="wall"):
        self.kind = _kind_value(kind)
        self.gx = self.gy = self.gz = 0.0
        self.has_gravity = False

    # -- configuration -------------------------------------------------------
    def attach(self, gravity):
        """Called by the simulation before the run with the gravity vector."""
        g = np.asarray(gravity, dtype=float)
        self.gx, self.gy, self.gz = float(g[0]), float(g[1]), float(g[2])
        self.has_gravity = bool(self.gx != 0.0 or self.gy != 0.0 or self.gz != 0.0)

    @property
    def gravity(self):
        return np.array([self.gx, self.gy, self.gz])

    @property
    def kind_name(self):
        return KINDS[self.kind]

    # -- the Python face (override these in a Python subclass) ---------------
    def predict(self, double t, position, velocity, double radius):
        """Absolute time >= t of the next contact, or ``inf``.

        May return ``(time, True)`` to ask for a re-prediction at ``time``
        (a safe lower bound) instead of a collision.
        """
        raise NotImplementedError(f"{type(self).__name__} must implement predict()")

    def contact(self, double t, position, velocity, double radius):
        """Return ``(normal, wall_velocity)`` at contact: the unit normal
        points out of the domain (from the sphere to the boundary)."""
        raise NotImplementedError(f"{type(self).__name__} must implement contact()")

    def inside(self, positions, radii):
        """Boolean array: which spheres lie on the domain side (default: all)."""
        return np.ones(len(np.asarray(radii)), dtype=bool)

    def may_touch(self, lo, hi, double radius):
        """Boolean array (M,): could a sphere of radius ``radius`` whose centre
        stays in the box ``[lo[m], hi[m]]`` ((M, 3) arrays; entries may be
        infinite) touch this boundary?

        The event loop predicts this boundary's contacts only for particles in
        cells where this is True: a sphere elsewhere must cross a cell face
        first, and is predicted again there.  A False must therefore be
        certain; True is always safe.  The default, True everywhere, never
        skips a prediction: override it with a conservative test to save them.
        """
        return np.ones(len(np.asarray(lo)), dtype=bool)

    # -- the compiled kernels (generic implementation = the Python path) ----
    cdef double c_predict(self, double t, const double* x, const double* v,
                          double radius, int* recheck) except? -2.0:
        return py_predict(self, t, x, v, radius, recheck)

    cdef int c_contact(self, double t, const double* x, const double* v,
                       double radius, double* n, double* vw) except -1:
        return py_contact(self, t, x, v, radius, n, vw)

    # helpers used by the Python faces of compiled subclasses
    def _predict_compiled(self, double t, position, velocity, double radius):
        cdef double x[3]
        cdef double v[3]
        cdef int re = 0
        for k in range(3):
            x[k] = position[k]
            v[k] = velocity[k]
        cdef double tc = self.c_predict(t, x, v, radius, &re)
        if re:
            return (tc, True)
        return tc

    def _contact_compiled(self, double t, position, velocity, double radius):
        cdef double x[3]
        cdef double v[3]
        cdef double n[3]
        cdef double vw[3]
        for k in range(3):
            x[k] = position[k]
            v[k] = velocity[k]
        self.c_contact(t, x, v, radius, n, vw)
        return np.array([n[0], n[1], n[2]]), np.array([vw[0], vw[1], vw[2]])

    def to_dict(self):
        raise NotImplementedError


cdef double py_predict(Boundary b, double t, const double* x, const double* v,
                       double radius, int* recheck) except? -2.0:
    """Call a Python subclass's predict() (the slow, generic path)."""
    res = b.predict(t, np.array([x[0], x[1], x[2]]), np.array([v[0], v[1], v[2]]), radius)
    recheck[0] = 0
    if isinstance(res, tuple):
        tc = float(res[0])
        recheck[0] = 1 if res[1] else 0
    else:
        tc = float(res)
    if tc != tc:
        raise ValueError(f"{type(b).__name__}.predict returned NaN at t = {t!r}")
    if tc < t:
        raise ValueError(f"{type(b).__name__}.predict returned {tc!r}, earlier than the current time {t!r}")
    return tc


cdef int py_contact(Boundary b, double t, const double* x, const double* v,
                    double radius, double* n, double* vw) except -1:
    """Call a Python subclass's contact() (the slow, generic path)."""
    normal, wall_velocity = b.contact(t, np.array([x[0], x[1], x[2]]),
                                      np.array([v[0], v[1], v[2]]), radius)
    cdef double nn = 0.0
    for k in range(3):
        n[k] = float(normal[k])
        vw[k] = float(wall_velocity[k])
        nn += n[k] * n[k]
    if not (fabs(nn - 1.0) < 1e-9):
        raise ValueError(f"{type(b).__name__}.contact returned a normal of length {sqrt(nn)!r}, not 1")
    return 0


cdef class CompiledBoundary(Boundary):
    """Base of boundaries written in Cython: its Python faces ``predict`` and
    ``contact`` call the subclass's ``c_predict`` / ``c_contact`` kernels, so
    tests and Python code see exactly what the event loop sees."""

    def predict(self, double t, position, velocity, double radius):
        return self._predict_compiled(t, position, velocity, radius)

    def contact(self, double t, position, velocity, double radius):
        return self._contact_compiled(t, position, velocity, radius)


cdef class CylinderWall(CompiledBoundary):
    """Side wall of a vertical cylinder of radius R (axis z), Eq. (3).

    Free flight in x-y is linear (gravity must be along z), so the contact time
    solves ``|rho + u tau|^2 = (R - r)^2`` with the stable quadratic root.
    """

    def __init__(self, double radius):
        Boundary.__init__(self, "wall")
        if not (radius > 0.0 and isfinite(radius)):
            raise ValueError(f"radius = {radius!r} is invalid: must be a positive finite length")
        self.radius = radius

    def attach(self, gravity):
        Boundary.attach(self, gravity)
        if self.gx != 0.0 or self.gy != 0.0:
            raise ValueError(f"gravity = {tuple(gravity)!r} is invalid for a CylinderWall: "
                             "gravity must be along the cylinder axis z")

    def may_touch(self, lo, hi, double radius):
        """True where the box's farthest point from the axis is within one
        radius of the wall: rho_max + r >= R."""
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        fx = np.maximum(np.abs(lo[:, 0]), np.abs(hi[:, 0]))
        fy = np.maximum(np.abs(lo[:, 1]), np.abs(hi[:, 1]))
        return np.hypot(fx, fy) + radius >= self.radius

    cdef double c_predict(self, double t, const double* x, const double* v,
                          double radius, int* recheck) except? -2.0:
        cdef double ux = v[0], uy = v[1], s = 0.0
        cdef double a = ux * ux + uy * uy
        cdef double b, c, Rr, tau
        recheck[0] = 0
        if ux == 0.0 and uy == 0.0:
            return INFINITY
        if a < 1e-200:
            # |u| below about 1e-100: |u|^2 and the discriminant lose their
            # digits to underflow (a radial speed of 4e-162 gave a contact
            # now, on the axis): solve for tau |u|_max, with u scaled to it
            s = fmax(fabs(ux), fabs(uy))
            ux = ux / s
            uy = uy / s
            a = ux * ux + uy * uy
        Rr = self.radius - radius
        b = x[0] * ux + x[1] * uy
        c = x[0] * x[0] + x[1] * x[1] - Rr * Rr
        # gap g(tau) = (R-r)^2 - |rho(tau)|^2 = -c - 2 b tau - a tau^2
        tau = first_contact(-c, -2.0 * b, -a)
        if s > 0.0:
            tau = tau / s           # (beyond the largest double: never)
        return t + tau

    cdef int c_contact(self, double t, const double* x, const double* v,
                       double radius, double* n, double* vw) except -1:
        cdef double rho = sqrt(x[0] * x[0] + x[1] * x[1])
        if rho > 0.0:
            n[0] = x[0] / rho
            n[1] = x[1] / rho
        else:
            n[0] = 1.0
            n[1] = 0.0
        n[2] = 0.0
        vw[0] = vw[1] = vw[2] = 0.0
        return 0

    def inside(self, positions, radii):
        p = np.asarray(positions, dtype=float)
        return np.hypot(p[:, 0], p[:, 1]) <= self.radius - np.asarray(radii) + 1e-12 * self.radius

    def to_dict(self):
        return {"radius": self.radius}

    @classmethod
    def from_dict(cls, d):
        return cls(d["radius"])

    def __reduce__(self):
        return (_reconstruct, (type(self), CylinderWall, (self.radius,), getattr(self, '__dict__', None)))

    def __repr__(self):
        return f"CylinderWall(radius={self.radius!r})"


cdef class PlaneWall(CompiledBoundary):
    """A flat immobile hard wall: the domain is where (x - p) . n >= r.

    ``normal`` points into the domain.  Under gravity the gap is a parabola in
    time; the first closing root is taken with the stable formula.
    """

    def __init__(self, point, normal, kind="wall"):
        Boundary.__init__(self, kind)
        p = np.asarray(point, dtype=float)
        nv = np.asarray(normal, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"point = {point!r} is invalid: must be 3 finite coordinates")
        ln = float(np.linalg.norm(nv)) if nv.shape == (3,) else 0.0
        if not (ln > 0.0 and np.isfinite(ln)):
            raise ValueError(f"normal = {normal!r} is invalid: must be a non-zero finite 3-vector")
        nv = nv / ln
        self.px, self.py, self.pz = p
        self.nx, self.ny, self.nz = nv

    def may_touch(self, lo, hi, double radius):
        """True where the box's point nearest the plane is within one radius of
        it: min over the box of (x - p) . n <= r."""
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        h = np.full(len(lo), -(self.px * self.nx + self.py * self.ny + self.pz * self.nz))
        for k, nk in enumerate((self.nx, self.ny, self.nz)):
            if nk > 0.0:
                h = h + lo[:, k] * nk
            elif nk < 0.0:
                h = h + hi[:, k] * nk
        return ~(h > radius)          # (an infinite box side gives -inf: True)

    cdef double c_predict(self, double t, const double* x, const double* v,
                          double radius, int* recheck) except? -2.0:
        cdef double h = ((x[0] - self.px) * self.nx + (x[1] - self.py) * self.ny
                         + (x[2] - self.pz) * self.nz - radius)
        cdef double w = v[0] * self.nx + v[1] * self.ny + v[2] * self.nz
        cdef double a = 0.0
        recheck[0] = 0
        if self.has_gravity:
            a = 0.5 * (self.gx * self.nx + self.gy * self.ny + self.gz * self.nz)
        return t + first_contact(h, w, a)

    cdef int c_contact(self, double t, const double* x, const double* v,
                       double radius, double* n, double* vw) except -1:
        n[0] = -self.nx
        n[1] = -self.ny
        n[2] = -self.nz
        vw[0] = vw[1] = vw[2] = 0.0
        return 0

    def inside(self, positions, radii):
        p = np.asarray(positions, dtype=float) - np.array([self.px, self.py, self.pz])
        return p @ np.array([self.nx, self.ny, self.nz]) >= np.asarray(radii) - 1e-12

    @property
    def point(self):
        return np.array([self.px, self.py, self.pz])

    @property
    def normal(self):
        return np.array([self.nx, self.ny, self.nz])

    def height(self, double t):
        return self.pz

    def velocity(self, double t):
        return 0.0

    def to_dict(self):
        return {"point": [self.px, self.py, self.pz], "normal": [self.nx, self.ny, self.nz],
                "kind": KINDS[self.kind]}

    @classmethod
    def from_dict(cls, d):
        return cls(d["point"], d["normal"], d.get("kind", "wall"))

    def __reduce__(self):
        return (_reconstruct, (type(self), PlaneWall, (self.point, self.normal, KINDS[self.kind]), getattr(self, '__dict__', None)))

    def __repr__(self):
        return f"PlaneWall(point={list(self.point)!r}, normal={list(self.normal)!r}, kind={KINDS[self.kind]!r})"


cdef class VibratingBase(CompiledBoundary):
    """A flat base at height z_b(t) moving along z (abstract): subclasses give
    the height and velocity; contact geometry and the Python faces are shared.
    Impacts follow Eq. (4) with the base velocity at the instant of impact."""

    def __init__(self, double amplitude, double frequency, double phase=0.0):
        Boundary.__init__(self, "base")
        if not (amplitude >= 0.0 and isfinite(amplitude)):
            raise ValueError(f"amplitude = {amplitude!r} is invalid: must be a finite length >= 0")
        if not (frequency > 0.0 and isfinite(frequency)):
            raise ValueError(f"frequency = {frequency!r} is invalid: must be a positive finite frequency")
        if not (isfinite(phase)):
            raise ValueError(f"phase = {phase!r} is invalid: must be finite")
        self.amplitude = amplitude
        self.frequency = frequency
        self.phase = phase - floor(phase)

    cdef double _height(self, double t) noexcept:
        return 0.0

    cdef double _velocity(self, double t) noexcept:
        return 0.0

    def height(self, double t):
        return self._height(t)

    def velocity(self, double t):
        return self._velocity(t)

    cdef int c_contact(self, double t, const double* x, const double* v,
                       double radius, double* n, double* vw) except -1:
        n[0] = 0.0
        n[1] = 0.0
        n[2] = -1.0
        vw[0] = vw[1] = 0.0
        vw[2] = self._velocity(t)
        return 0

    def inside(self, positions, radii):
        p = np.asarray(positions, dtype=float)
        return p[:, 2] - np.asarray(radii) >= self.amplitude - 1e-12

    def may_touch(self, lo, hi, double radius):
        """True where the box reaches down to one radius above the base's
        highest point: z_min - r <= A (the height stays within [-A, A], as in
        both subclasses here; a subclass that moves otherwise overrides this)."""
        return ~(np.asarray(lo, dtype=float)[:, 2] - radius > self.amplitude)


cdef class SawtoothBase(VibratingBase):
    """The paper's vibrating base: a symmetric saw-tooth of amplitude A and
    frequency nu (Sec. II).  The base height moves linearly between -A and +A
    at speed 4 A nu; at phase 0 it is at -A moving up.  Impacts follow Eq. (4)
    with the base velocity at the instant of impact.

    Prediction is closed form segment by segment: within a half period the
    gap h = z - r - z_b is a parabola, so first_contact() gives the root; if
    it lies beyond the segment the next segment is tried.  A sphere higher than
    A + r at the start of a segment is first brought down to that height in
    one step.
    """

    def __init__(self, double amplitude, double frequency, double phase=0.0):
        VibratingBase.__init__(self, amplitude, frequency, phase)
        self.period = 1.0 / frequency
        self.speed = 4.0 * amplitude * frequency

    cdef double _height(self, double t) noexcept:
        cdef double s = t * self.frequency + self.phase
        s -= floor(s)
        if s < 0.5:
            return -self.amplitude + 4.0 * self.amplitude * s
        return self.amplitude - 4.0 * self.amplitude * (s - 0.5)

    cdef long _segment(self, double t, double* te) noexcept:
        # index of the half period holding t (even: rising) and its end time;
        # the same rounding decides the segment for prediction and contact
        cdef long seg = <long>floor(2.0 * (t * self.frequency + self.phase))
        te[0] = ((seg + 1) * 0.5 - self.phase) * self.period
        if te[0] <= t:
            seg += 1
            te[0] = ((seg + 1) * 0.5 - self.phase) * self.period
        return seg

    cdef double _velocity(self, double t) noexcept:
        cdef double te
        return self.speed if (self._segment(t, &te) % 2 == 0) else -self.speed

    cdef double c_predict(self, double t, const double* x, const double* v,
                          double radius, int* recheck) except? -2.0:
        cdef double A = self.amplitude
        cdef double h = x[2] - radius       # height of the sphere's bottom
        cdef double vz = v[2]
        cdef double a = 0.5 * self.gz
        cdef double t0 = t, tau, te, zb, u, dt, hh, w
        cdef long seg
        cdef int it
        recheck[0] = 0
        for it in range(100000):
            dt = t0 - t
            hh = h + vz * dt + a * dt * dt      # the bottom's height at t0
            if hh > A:
                # above the base's stroke: descend to its top first
                tau = first_contact(hh - A, vz + 2.0 * a * dt, a)
                if tau == INFINITY:
                    return INFINITY
                t0 = t0 + tau
                dt = t0 - t
                hh = h + vz * dt + a * dt * dt
            seg = self._segment(t0, &te)
            u = self.speed if (seg % 2 == 0) else -self.speed
            zb = self._height(t0)
            hh = hh - zb                        # the gap to the base at t0
            w = vz + 2.0 * a * dt - u
            tau = first_contact(hh, w, a)
            if t0 + tau <= te:
                return t0 + tau
            if a == 0.0 and hh > 2.0 * A and w >= 0.0:
                return INFINITY
            t0 = te
        recheck[0] = 1
        return t0

    def to_dict(self):
        return {"amplitude": self.amplitude, "frequency": self.frequency, "phase": self.phase}

    @classmethod
    def from_dict(cls, d):
        return cls(d["amplitude"], d["frequency"], d.get("phase", 0.0))

    def __reduce__(self):
        return (_reconstruct, (type(self), SawtoothBase, (self.amplitude, self.frequency, self.phase), getattr(self, '__dict__', None)))

    def __repr__(self):
        return (f"SawtoothBase(amplitude={self.amplitude!r}, frequency={self.frequency!r}, "
                f"phase={self.phase!r})")


cdef class SinusoidalBase(VibratingBase):
    """A base moving as z_b = A sin(2 pi (nu t + phase)), Eq. (4) at impact.

    The contact time is transcendental.  It is found by conservative
    second-order advancement: over a step delta the gap obeys
    h(t + delta) >= h + w delta - (G/2) delta^2 with w the gap rate and
    ``G = A (2 pi nu)^2 + |g_z|`` a bound on the gap's curvature, so stepping to
    the root of that bound never passes a contact.  The contact is declared
    when the gap is below ``tolerance`` (metres) while closing; the sphere is
    then never below the base and at most ``tolerance`` above it.  After
    ``max_iterations`` steps a "recheck" event is scheduled at the safe time
    reached, so the prediction never misses a collision and never stalls.
    """

    def __init__(self, double amplitude, double frequency, double phase=0.0,
                 double tolerance=1e-10, int max_iterations=64):
        VibratingBase.__init__(self, amplitude, frequency, phase)
        if not (tolerance > 0.0 and isfinite(tolerance)):
            raise ValueError(f"tolerance = {tolerance!r} is invalid: must be a positive length")
        if max_iterations < 1:
            raise ValueError(f"max_iterations = {max_iterations!r} is invalid: must be >= 1")
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.omega = 2.0 * M_PI * frequency

    cdef double _height(self, double t) noexcept:
        return self.amplitude * sin(self.omega * t + 2.0 * M_PI * self.phase)

    cdef double _velocity(self, double t) noexcept:
        return self.amplitude * self.omega * cos(self.omega * t + 2.0 * M_PI * self.phase)

    cdef double c_predict(self, double t, const double* x, const double* v,
                          double radius, int* recheck) except? -2.0:
        cdef double A = self.amplitude
        cdef double h0 = x[2] - radius
        cdef double vz = v[2]
        cdef double a = 0.5 * self.gz
        cdef double G = A * self.omega * self.omega - self.gz   # gz <= 0 normally
        cdef double t0 = t, tau, dt, h, w, delta
        cdef int it
        recheck[0] = 0
        if G < 0.0:
            G = 0.0
        if h0 > A:
            tau = first_contact(h0 - A, vz, a)
            if tau == INFINITY:
                return INFINITY
            t0 = t + tau
        for it in range(self.max_iterations):
            dt = t0 - t
            h = h0 + vz * dt + a * dt * dt - self._height(t0)
            w = vz + 2.0 * a * dt - self._velocity(t0)
            if h <= self.tolerance:
                if w < 0.0 or (w == 0.0 and G > 0.0):
                    return t0
                if h < 0.0:
                    h = 0.0
            delta = first_contact(h, w, -0.5 * G)
            if delta == INFINITY:
                return INFINITY
            if delta <= 0.0:
                return t0
            t0 = t0 + delta
        recheck[0] = 1
        return t0

    def to_dict(self):
        return {"amplitude": self.amplitude, "frequency": self.frequency, "phase": self.phase,
                "tolerance": self.tolerance, "max_iterations": self.max_iterations}

    @classmethod
    def from_dict(cls, d):
        return cls(d["amplitude"], d["frequency"], d.get("phase", 0.0),
                   d.get("tolerance", 1e-10), d.get("max_iterations", 64))

    def __reduce__(self):
        return (_reconstruct, (type(self), SinusoidalBase,
                               (self.amplitude, self.frequency, self.phase, self.tolerance,
                                self.max_iterations), getattr(self, '__dict__', None)))

    def __repr__(self):
        return (f"SinusoidalBase(amplitude={self.amplitude!r}, frequency={self.frequency!r}, "
                f"phase={self.phase!r}, tolerance={self.tolerance!r})")
