# The cell grid (header-only, inlined into _loop): each particle's cell
# record, the cells' linked lists, the occupancy bitmaps of a closed
# container, the walks over up to 27 cells, and the cell-crossing predictions.
#
# Dilute scenes divide space in cells no smaller than the largest diameter:
# a prediction scans the 27 cells around a particle after a collision and
# only the 9 newly adjacent ones after a crossing (docs/theory.rst).
from libc.math cimport floor, fmax, INFINITY
from libc.stdint cimport uint64_t

from granular_ext._kinematics cimport first_contact
from granular_ext._records cimport (Particle, Ev, Closed, Bed, Periodic, Layout, CENTRE, ctz64,
                                    argmin3)

# a particle's cell record: what a cell crossing and a pair prediction's walk
# read of the particle besides its particle record and its candidate events
# (Ev).  The links of the cells' lists are apart (CellLink, 8 bytes): walks
# follow other particles' links, and 100 000 spheres' links stay in L2
# (0.8 MB).  A record is 12 bytes (coordinates below MAX_AXIS_CELLS); where it
# lives depends on the scene: with cells and without gravity it takes the
# place of the list centre in the particle's Ev (no list there), so an event
# reads one line less and 100 000 spheres need 1.6 MB less; with neighbour
# lists it is a 16-byte record apart; under gravity (axis_cache) each record
# is followed by each axis's next crossing (AxisCache), 64 bytes in all, one
# line.  The records' stride is 2**record_shift bytes (cell_record).
cdef struct CellRec:
    short cc[3]      # cell coordinates
    short pad
    int ci           # linear cell index (derived from cc)

cdef struct AxisCache:
    double ct[3]     # each axis's next crossing time
    signed char cd[4]   # each axis's crossing direction code (2 axis + up, -1 none)
    int pad

cdef struct CellLink:
    int nx           # next and previous particle in the cell's list (-1: none)
    int pv

# under gravity each axis's crossings follow the cell record in its line
cdef enum:
    AXIS_CACHE_OFFSET = 16

# one axis's part of a cell walk: up to 3 cell coordinates along the axis, as
# linear-index offsets (coordinate x stride) and periodic image code parts
# ((shift sign + 1) x 1, 3 or 9); precomputed per axis and coordinate
cdef struct AxisList:
    int n
    int off[3]
    int code[3]
    int pad

# a walk over the particles of up to 27 cells, the cells' lists side by side
cdef struct CellWalk:
    int C[27]        # the next member of each unfinished cell list
    int CE[27]       # that cell's periodic image code
    int nact         # unfinished lists this round
    int q            # position in this round
    int k2           # lists carried to the next round

cdef struct CellGrid:
    int n[3]                # cells per axis (the head array's extent)
    # coordinates per axis a cell record may take: n, except along an open
    # top's z (hashed), where layer c's head is layer c mod n[2] (hash_layer)
    int span[3]
    bint hashed             # span[2] > n[2]
    double lo[3]            # the grid's lower corner
    double size[3]          # a cell's edge along each axis
    double box[3]           # the container's lengths (the periodic images' shifts)
    bint periodic[3]
    bint any_periodic       # (else every image code is CENTRE)
    int stride[3]           # linear-index step per axis
    double image_shift[27][3]   # the shift of each periodic image code
    int* head               # per cell: its list's first particle (-1: empty)
    CellLink* links         # per particle: its neighbours in its cell's list
    CellRec* records        # per particle: its cell (see cell_record)
    int record_shift        # log2 of the records' stride in bytes (4, or 6 in Ev or under gravity)
    bint records_in_events  # the records are in the Ev records (cells, no gravity)
    bint axis_cache         # each axis's crossing kept after the record (gravity, cells)
    # per axis k and coordinate c: the 3 neighbour coordinates, the layer
    # below and the layer above (axis_tables[k][3 c + 0, 1, 2])
    AxisList* axis_tables[3]
    # occupancy bitmaps (bitwalk: a closed container of at most 62 cells
    # along x and y): per (z, y) row, bit x + 1 set for an occupied cell
    # (occupancy_x); per (z, x) row, bit y + 1 (occupancy_y); a zero bit and a
    # zero row of padding on every side
    bint bitwalk
    uint64_t* occupancy_x
    uint64_t* occupancy_y
    int row_stride_x        # ny + 2
    int row_stride_y        # nx + 2
    int walk_offsets[27]    # cell offsets of a full walk's bits, by bit
    int layer_offsets[3][9] # and of a crossing's new layer normal to each axis
    # per crossed axis k, where the three rows of the new layer are
    # (occupancy_mask9, by tables: the crossed axis is random)
    uint64_t* layer_rows[3]     # the bitmap holding them
    int layer_step[3]           # its row step per coordinate of the layer
    int layer_row_axis[3]       # the axis whose coordinate picks the rows
    int layer_row_step[3]       # the row step per coordinate along that axis
    int layer_stride[3]         # the step between the layer's three rows
    int layer_bit_axis[3]       # the axis along which the rows' bits run


cdef inline CellRec* cell_record(CellGrid* g, int i) noexcept:
    """i's cell record."""
    return <CellRec*>(<char*>g.records + (<Py_ssize_t>i << g.record_shift))


cdef inline AxisCache* axis_crossings(CellGrid* g, int i) noexcept:
    """i's axes' crossings, which follow its cell record (axis_cache only)."""
    return <AxisCache*>(<char*>g.records + (<Py_ssize_t>i << 6) + AXIS_CACHE_OFFSET)


cdef inline int cell_index(CellGrid* g, int cx, int cy, int cz) noexcept:
    return cx + g.n[0] * (cy + g.n[1] * cz)


cdef inline int hash_layer(CellGrid* g, int cz) noexcept:
    """The head layer of true layer cz (cz mod n[2] on a hashed z axis).

    The hashed axis keeps every walk complete: layer c's walk reads the heads
    of layers (c - 1, c, c + 1) mod n[2], which hold all members of the true
    layers c - 1, c, c + 1 (and perhaps members of layers n[2] further on,
    extra candidates whose predicted collisions are real ones), and a
    crossing of a face between layers is an event at every true layer below
    span[2] - 1, as on any inner face."""
    return cz % g.n[2] if g.hashed else cz


cdef inline AxisList* axis_neighbours(CellGrid* g, int k, int c, int which) noexcept:
    """Axis k's neighbour list at coordinate c: 0 all three, 1 the layer
    below, 2 the layer above."""
    return g.axis_tables[k] + (3 * <Py_ssize_t>c + which)


# ------------------------------------------------------------ occupancy bits
cdef inline void occupancy_set(CellGrid* g, int i) noexcept:
    cdef short* c = &cell_record(g, i).cc[0]
    g.occupancy_x[(c[2] + 1) * g.row_stride_x + c[1] + 1] |= (<uint64_t>1) << (c[0] + 1)
    g.occupancy_y[(c[2] + 1) * g.row_stride_y + c[0] + 1] |= (<uint64_t>1) << (c[1] + 1)


cdef inline void occupancy_clear(CellGrid* g, int i) noexcept:
    """Clear i's cell's bits if the cell is now empty (without a branch)."""
    cdef short* c = &cell_record(g, i).cc[0]
    cdef uint64_t empty = g.head[cell_record(g, i).ci] < 0
    g.occupancy_x[(c[2] + 1) * g.row_stride_x + c[1] + 1] &= ~(empty << (c[0] + 1))
    g.occupancy_y[(c[2] + 1) * g.row_stride_y + c[0] + 1] &= ~(empty << (c[1] + 1))


cdef inline uint64_t occupancy_mask27(CellGrid* g, int i) noexcept:
    """The occupancy bits of the 27 cells around i's, bit 9 dz + 3 dy + dx."""
    cdef short* c = &cell_record(g, i).cc[0]
    cdef uint64_t* r = g.occupancy_x + c[2] * g.row_stride_x + c[1]     # row (z - 1, y - 1)
    cdef int sh = c[0], s = g.row_stride_x
    return (((r[0] >> sh) & 7) | (((r[1] >> sh) & 7) << 3) | (((r[2] >> sh) & 7) << 6)
            | (((r[s] >> sh) & 7) << 9) | (((r[s + 1] >> sh) & 7) << 12)
            | (((r[s + 2] >> sh) & 7) << 15) | (((r[2 * s] >> sh) & 7) << 18)
            | (((r[2 * s + 1] >> sh) & 7) << 21) | (((r[2 * s + 2] >> sh) & 7) << 24))


cdef inline uint64_t occupancy_mask9(CellGrid* g, int i, int k, int layer) noexcept:
    """The occupancy bits of the 9 cells of the layer at coordinate layer
    along axis k, around i's cell along the other two (bit 3 a + b, see
    layer_offsets); 0 if layer is outside the grid (the padding)."""
    cdef short* c = &cell_record(g, i).cc[0]
    cdef uint64_t* r = (g.layer_rows[k] + (layer + 1) * g.layer_step[k]
                        + c[g.layer_row_axis[k]] * g.layer_row_step[k])
    cdef int s = g.layer_stride[k], sh = c[g.layer_bit_axis[k]]
    return ((r[0] >> sh) & 7) | (((r[s] >> sh) & 7) << 3) | (((r[2 * s] >> sh) & 7) << 6)


# ----------------------------------------------------------------- cell lists
cdef inline void cell_link(CellGrid* g, int i) noexcept:
    """Put i at the head of its cell's list."""
    cdef int c = cell_record(g, i).ci
    cdef int h = g.head[c]
    g.links[i].nx = h
    g.links[i].pv = -1
    if h >= 0:
        g.links[h].pv = i
    g.head[c] = i
    if g.bitwalk:
        occupancy_set(g, i)


cdef inline void cell_unlink(CellGrid* g, int i) noexcept:
    """Take i out of its cell's list."""
    cdef int nx = g.links[i].nx
    cdef int pv = g.links[i].pv
    if pv >= 0:
        g.links[pv].nx = nx
    else:
        g.head[cell_record(g, i).ci] = nx
    if nx >= 0:
        g.links[nx].pv = pv
    if g.bitwalk:
        occupancy_clear(g, i)


cdef inline void cell_insert(CellGrid* g, const Particle* q, int i) noexcept:
    """Find the cell of particle i (record q) from its position (clamped to
    the grid's span) and link it there."""
    cdef int k, c
    cdef double f
    for k in range(3):
        f = floor((q.p[k] - g.lo[k]) / g.size[k])
        if f < 0.0:
            c = 0
        elif f >= g.span[k]:
            c = g.span[k] - 1
        else:
            c = <int>f
        cell_record(g, i).cc[k] = c
    cell_record(g, i).ci = cell_index(g, cell_record(g, i).cc[0], cell_record(g, i).cc[1],
                                      hash_layer(g, cell_record(g, i).cc[2]))
    cell_link(g, i)


# ---------------------------------------------------------------------- walks
cdef inline void walk_start(CellGrid* g, CellWalk* cw, AxisList* X, AxisList* Y,
                            AxisList* Z, Layout mode) noexcept:
    """Start a walk over the cells X x Y x Z (per-axis lists of the
    neighbour tables).  The cells' lists are walked side by side, one member
    of each per round, so that their loads are independent (memory-level
    parallelism).  Only the Periodic layout keeps image codes; in the others
    all are CENTRE."""
    cdef int u, w, z, j, cz = 0, cy = 0
    cdef Py_ssize_t n = 0, base_z       # (a local count: the stores below
    cdef int* row                       # cannot alias it)
    cdef int* head = g.head
    for z in range(Z.n):
        base_z = Z.off[z]
        if Layout is Periodic:
            cz = Z.code[z]
        for w in range(Y.n):
            row = head + base_z + Y.off[w]
            if Layout is Periodic:
                cy = cz + Y.code[w]
            for u in range(X.n):
                j = row[X.off[u]]
                cw.C[n] = j
                if Layout is Periodic:
                    cw.CE[n] = cy + X.code[u]
                n += (j >= 0)
    cw.nact = <int>n
    cw.q = 0
    cw.k2 = 0


cdef inline void walk_around(CellGrid* g, CellWalk* cw, int i, Layout mode) noexcept:
    """Start a walk over the 27 cells around i's cell."""
    cdef CellRec* r = cell_record(g, i)
    walk_start(g, cw, axis_neighbours(g, 0, r.cc[0], 0), axis_neighbours(g, 1, r.cc[1], 0),
               axis_neighbours(g, 2, r.cc[2], 0), mode)


cdef inline void walk_near(CellGrid* g, CellWalk* cw, int i, const double* x, double reach,
                           Layout mode) noexcept:
    """Start a walk over those of the 27 cells around i's cell that come
    within ``reach`` of the point x (relative to the grid's lower corner; i's
    list centre).  A cell's members lie in it (clamped ones beyond the grid's
    outer faces, farther still), so a cell whose nearest point is farther
    holds no member within reach; the walk visits the others' members in the
    order of walk_around's, less the skipped cells' (one member of each cell
    a round).  ``reach`` must allow for the rounding of the centres."""
    cdef CellRec* r = cell_record(g, i)
    cdef AxisList* A[3]
    cdef double D[3][3]     # per axis, each listed cell's squared distance from x along it
    cdef int k, u, w, z, j, c, d, cz = 0, cy = 0
    cdef double lo, s, dzy, reach2 = reach * reach
    cdef Py_ssize_t n = 0, base_z
    cdef int* row
    cdef int* head = g.head
    for k in range(3):
        c = r.cc[k]
        A[k] = axis_neighbours(g, k, c, 0)
        # the listed coordinates are c - 1 (where it exists: a periodic axis
        # or c > 0), c, c + 1, in that order
        d = -1 if (g.periodic[k] or c > 0) else 0
        lo = c * g.size[k]
        for u in range(A[k].n):
            if d + u < 0:
                s = x[k] - lo
            elif d + u > 0:
                s = (lo + g.size[k]) - x[k]
            else:
                s = 0.0
            s = fmax(s, 0.0)
            D[k][u] = s * s
    for z in range(A[2].n):
        base_z = A[2].off[z]
        if Layout is Periodic:
            cz = A[2].code[z]
        for w in range(A[1].n):
            dzy = D[2][z] + D[1][w]
            if dzy > reach2:
                continue
            row = head + base_z + A[1].off[w]
            if Layout is Periodic:
                cy = cz + A[1].code[w]
            for u in range(A[0].n):
                if dzy + D[0][u] > reach2:
                    continue
                j = row[A[0].off[u]]
                cw.C[n] = j
                if Layout is Periodic:
                    cw.CE[n] = cy + A[0].code[u]
                n += (j >= 0)
    cw.nact = <int>n
    cw.q = 0
    cw.k2 = 0


cdef inline int walk_next(CellGrid* g, CellWalk* cw, int* code, Layout mode) noexcept:
    """The next particle of the walk (its image code in code, CENTRE
    without periodic axes), -1 at the end."""
    cdef int j, nj
    while cw.q >= cw.nact:
        if cw.k2 == 0:
            return -1
        cw.nact = cw.k2
        cw.q = 0
        cw.k2 = 0
    j = cw.C[cw.q]
    if Layout is Periodic:
        code[0] = cw.CE[cw.q]
    else:
        code[0] = CENTRE
    cw.q += 1
    nj = g.links[j].nx
    cw.C[cw.k2] = nj
    if Layout is Periodic:
        cw.CE[cw.k2] = code[0]
    cw.k2 += (nj >= 0)
    return j


cdef inline void walk_bits(CellGrid* g, CellWalk* cw, uint64_t mask, int base,
                           const int* offsets) noexcept:
    """Start a walk over the occupied cells base + offsets[b], b the set
    bits of mask in increasing order (the order of the table walk)."""
    cdef Py_ssize_t n = 0
    cdef int* head = g.head + base
    while mask:
        cw.C[n] = head[offsets[ctz64(mask)]]
        n += 1
        mask &= mask - 1
    cw.nact = <int>n
    cw.q = 0
    cw.k2 = 0


# ------------------------------------------------------------------ crossings
cdef inline double flat_crossing(CellGrid* g, const Particle* q, int c, int k, int* dirk) noexcept:
    """Straight flight along axis k of a particle (record q) in cell
    coordinate c: time until it crosses the face ahead (relative, at least
    0), INFINITY if none; dirk = 2k (down) or 2k + 1 (up), -1 if none."""
    cdef double lo = g.lo[k] + c * g.size[k], x = q.p[k], v = q.v[k], tau
    dirk[0] = -1
    if v > 0.0 and (c < g.span[k] - 1 or g.periodic[k]):
        tau = (lo + g.size[k] - x) / v
        dirk[0] = 2 * k + 1
    elif v < 0.0 and (c > 0 or g.periodic[k]):
        tau = (x - lo) / (-v)
        dirk[0] = 2 * k
    else:
        return INFINITY
    return tau if tau > 0.0 else 0.0


cdef inline double axis_crossing(CellGrid* g, const Particle* q, int c, int k, double gk,
                                 signed char* dirk) noexcept:
    """Absolute time of the next crossing of a face normal to axis k by a
    particle (record q) in cell coordinate c under gravity gk along k,
    INFINITY if none; dirk = 2k (down) or 2k + 1 (up), -1 if none."""
    cdef double best = INFINITY, tau, a, v, x, lo
    cdef int d = -1
    cdef bint inner_hi = c < g.span[k] - 1 or g.periodic[k]
    cdef bint inner_lo = c > 0 or g.periodic[k]
    dirk[0] = -1
    if not (inner_hi or inner_lo):
        return INFINITY
    lo = g.lo[k] + c * g.size[k]
    x = q.p[k]
    v = q.v[k]
    a = 0.5 * gk
    if a == 0.0:
        best = flat_crossing(g, q, c, k, &d)
    else:
        # A sphere on a face, moving out but turned back by gravity within
        # less than the clock's resolution, does not cross it (it would flip
        # between the two cells at one instant for ever).
        if inner_hi and (v > 0.0 or a > 0.0) and not (
                x >= lo + g.size[k] and v > 0.0 and a < 0.0 and q.t - v / a == q.t):
            tau = first_contact(lo + g.size[k] - x, -v, -a)
            if tau < best:
                best = tau
                d = 2 * k + 1
        if inner_lo and (v < 0.0 or a < 0.0) and not (
                x <= lo and v < 0.0 and a > 0.0 and q.t - v / a == q.t):
            tau = first_contact(x - lo, v, a)
            if tau < best:
                best = tau
                d = 2 * k
    if d < 0:
        return INFINITY
    dirk[0] = d
    return q.t + best


cdef inline void axis_update(CellGrid* g, const Particle* q, int i, int k, double gk) noexcept:
    """i's stored crossing along axis k (AxisCache ct, cd), predicted again."""
    cdef signed char d
    cdef double t = axis_crossing(g, q, cell_record(g, i).cc[k], k, gk, &d)
    cdef AxisCache* a = axis_crossings(g, i)
    a.ct[k] = t
    a.cd[k] = d


cdef inline void crossing_from_axes(CellGrid* g, Ev* e, int i) noexcept:
    """e's next crossing (ct, cd): the earliest of i's stored per-axis
    crossings (the first axis on ties)."""
    cdef double* ct = &axis_crossings(g, i).ct[0]
    cdef int k = argmin3(ct[0], ct[1], ct[2])      # (no branch: the axes are random)
    e.ct = ct[k]
    e.cd = axis_crossings(g, i).cd[k]


cdef inline void predict_crossing(CellGrid* g, const Particle* q, Ev* e, int i,
                                  const double* gravity) noexcept:
    """i's next cell crossing (e.ct, cd).  Under gravity each axis's crossing
    is kept (AxisCache ct, cd), so that a crossing re-predicts only the axis
    it crossed; in straight flight (no gravity: no cache) the three axes
    cost a division each."""
    cdef double best = INFINITY, tau
    cdef int k, d, best_dir = -1
    if g.axis_cache:
        for k in range(3):
            axis_update(g, q, i, k, gravity[k])
        crossing_from_axes(g, e, i)
        return
    for k in range(3):
        tau = flat_crossing(g, q, cell_record(g, i).cc[k], k, &d)
        if tau < best:
            best = tau
            best_dir = d
    e.ct = q.t + best
    e.cd = best_dir
