# Neighbour lists (header-only, inlined into _loop): Verlet lists with a
# shell, for dense scenes.  Each particle lists the particles whose list
# centres are closer than sigma + shell; it rebuilds its list when it may
# have moved shell/2 from its centre (docs/theory.rst).
from libc.math cimport sqrt, fabs, fmax, nextafterf, INFINITY

from granular_ext._kinematics cimport first_contact
from granular_ext._records cimport Particle, Ev, NL_SHIFT, expect, prefetch

# a particle's list centre (as in its Ev) and radius in single precision,
# apart: a rebuild's walk reads about 120 of them (16 bytes each) where it
# would read two lines (event record and particle) per member.  The radius is
# rounded up, so the lists hold a superset of the pairs the exact radii
# select (for a radius like 0.5, exactly those pairs).
cdef struct Centre:
    float x[3]
    float r

cdef struct NeighbourLists:
    int* rows           # rows of row_words words: the count, then entries (j << NL_SHIFT) | image code
    int row_words       # a multiple of 8 words (capacity = row_words - 1 entries)
    int capacity
    Centre* centres     # per particle: list centre and radius, for the rebuilds' walks
    double shell
    float r_max         # the largest radius a Centre has held (the rebuilds' walks' reach)


cdef inline int* list_row(NeighbourLists* nl, int i) noexcept:
    """i's row: its count, then its entries."""
    return &nl.rows[i * nl.row_words]


cdef inline void prefetch_row(NeighbourLists* nl, int i) noexcept:
    """Start loading i's list (every line of its row, count included)."""
    cdef int off
    cdef int* row = list_row(nl, i)
    for off in range(0, nl.row_words, 16):
        prefetch(row + off)
    prefetch(row + nl.row_words - 1)


cdef inline void prefetch_listed(NeighbourLists* nl, const Particle* P, int i) noexcept:
    """Start loading the records of i's listed neighbours."""
    cdef int* row = list_row(nl, i)
    cdef int k, n = row[0]
    for k in range(1, n + 1):
        prefetch(&P[row[k] >> NL_SHIFT])


cdef inline void remove_entry(NeighbourLists* nl, int j, int i) noexcept:
    """Take i out of j's list (the last entry takes its place)."""
    cdef int* row = list_row(nl, j)
    cdef int k, n = row[0]
    for k in range(1, n + 1):
        if row[k] >> NL_SHIFT == i:
            row[k] = row[n]
            row[0] = n - 1
            return


cdef inline void set_centre(NeighbourLists* nl, Ev* e, const Particle* q, int i, const double* lo,
                            double radius) noexcept:
    """i's list centre: its position, rounded to single precision relative to
    the grid's lower corner ``lo``."""
    cdef int k
    for k in range(3):
        e.x0[k] = <float>(q.p[k] - lo[k])
    set_centre_record(nl, e, i, radius)


cdef inline void set_centre_record(NeighbourLists* nl, const Ev* e, int i, double radius) noexcept:
    """i's Centre from its Ev's list centre and its radius (rounded up)."""
    cdef int k
    cdef float r = <float>radius
    for k in range(3):
        nl.centres[i].x[k] = e.x0[k]
    if <double>r < radius:
        r = nextafterf(r, INFINITY)
    nl.centres[i].r = r
    if r > nl.r_max:
        nl.r_max = r


cdef inline double walk_reach(const NeighbourLists* nl, const Centre* c, const double* extent) noexcept:
    """How far from c's centre a rebuild's walk must look: its radius, the
    largest radius and the shell, plus 1e-6 of the grid's largest extent
    (the single-precision centres are within 6e-8 of it of the positions
    that placed their particles in cells)."""
    return (<double>c.r + <double>nl.r_max + nl.shell
            + 1e-6 * fmax(extent[0], fmax(extent[1], extent[2])))


cdef inline void predict_escape(NeighbourLists* nl, const Particle* q, Ev* e, const double* lo,
                                const double* gravity, bint has_gravity) noexcept:
    """The earliest time at which the particle (record q, events e) may be
    shell/2 from its list centre: a safe lower bound from
    |D| <= |D0| + |v| tau + |g| tau^2 / 2 (e.ct; cd = -2, a list expiry)."""
    cdef double d0 = 0.0, v2 = 0.0, d, g = 0.0, tau, bd
    cdef int k
    cdef const float* x0 = e.x0
    for k in range(3):
        d = (q.p[k] - lo[k]) - <double>x0[k]
        d0 += d * d
        v2 += q.v[k] * q.v[k]
    if expect(v2 < 1e-200, 0):
        predict_escape_slow(nl, q, e, lo, gravity, has_gravity, d0)
        return
    if has_gravity:
        g = sqrt(gravity[0] * gravity[0] + gravity[1] * gravity[1] + gravity[2] * gravity[2])
        tau = first_contact(0.5 * nl.shell - sqrt(d0), -sqrt(v2), -0.5 * g)
    else:
        # straight flight: exact exit of the sphere |D0 + v tau| = shell / 2
        bd = 0.0
        for k in range(3):
            bd += ((q.p[k] - lo[k]) - <double>x0[k]) * q.v[k]
        tau = first_contact(0.25 * nl.shell * nl.shell - d0, -2.0 * bd, -v2)
    e.ct = q.t + tau
    e.cd = -2


cdef inline void predict_escape_slow(NeighbourLists* nl, const Particle* q, Ev* e, const double* lo,
                                     const double* gravity, bint has_gravity, double d0) noexcept:
    """predict_escape for |v| below about 1e-100, where |v|^2 underflows:
    with v scaled by its largest component sv (straight flight: the exit
    solved for tau sv; under gravity |v| = sv |v / sv|)."""
    cdef double sv, v2 = 0.0, g, tau, bd = 0.0
    cdef double u[3]
    cdef int k
    cdef const float* x0 = e.x0
    sv = fmax(fabs(q.v[0]), fmax(fabs(q.v[1]), fabs(q.v[2])))
    if sv == 0.0:
        sv = 1.0
    for k in range(3):
        u[k] = q.v[k] / sv
        v2 += u[k] * u[k]
    if has_gravity:
        g = sqrt(gravity[0] * gravity[0] + gravity[1] * gravity[1] + gravity[2] * gravity[2])
        tau = first_contact(0.5 * nl.shell - sqrt(d0), -sv * sqrt(v2), -0.5 * g)
    else:
        for k in range(3):
            bd += ((q.p[k] - lo[k]) - <double>x0[k]) * u[k]
        tau = first_contact(0.25 * nl.shell * nl.shell - d0, -2.0 * bd, -v2) / sv
    e.ct = q.t + tau
    e.cd = -2
