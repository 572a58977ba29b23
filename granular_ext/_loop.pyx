# cython: language_level=3
"""The event loop: exact free flight, one event per particle, cells or lists, a winner tree.

Design (see docs/theory.rst):

* Every particle carries its own clock (delayed states): its position and
  velocity are stored at its local time t_i and advanced only when an event
  touches it, along the exact parabola x + v dt + g dt^2 / 2.  An event costs
  O(1) particle updates, never O(N).
* Each particle keeps its candidate events: its two earliest pair collisions
  (partner j and j's collision count at prediction, for invalidation), its
  earliest boundary contact, and its next cell crossing (or neighbour-list
  expiry).  The calendar is a 4-ary winner tree over particles keyed by the
  earliest: O(log N) per update.
* Relative motion of two spheres under uniform gravity is linear, so pair
  prediction is the stable quadratic root of |dr + dv tau| = sigma; touching
  and overlapping (by rounding) approaching pairs collide at once.
* Dilute scenes divide space in cells no smaller than the largest diameter: a
  prediction scans 27 cells after a collision and only the 9 newly adjacent
  ones after a crossing.  Dense scenes use Verlet lists with a shell instead.
* Collisions apply Eq. (1) for pairs and Eq. (3)/(4) for boundaries with the
  restitution of the CollisionRule; the paper's two stabilisers act after
  wall and base impacts; every impact is booked in the energy ledger.
"""

cimport cython
import ctypes

import numpy as np
cimport numpy as cnp
from cpython.ref cimport PyObject
from libc.math cimport sqrt, floor, fabs, fmax, nextafterf, INFINITY
from libc.stdint cimport int64_t, uint16_t, uint32_t, uint64_t

from granular_ext._kinematics cimport first_contact
from granular_ext._boundaries cimport (Boundary, py_predict, py_contact, KIND_PAIR,
                                       KIND_WALL, KIND_BASE, KIND_WALL_STABILISER,
                                       KIND_BASE_STABILISER, N_KINDS)
from granular_ext._rules cimport CollisionRule, call_restitution

cnp.import_array()

cdef extern from *:
    void prefetch "__builtin_prefetch" (const void* addr) noexcept nogil
    int ctz64 "__builtin_ctzll" (unsigned long long x) noexcept nogil
    long expect "__builtin_expect" (long x, long expected) noexcept nogil

# index (0..3) of the smallest of four keys, the first one on ties, as a
# tournament of selects the compiler can turn into conditional moves
cdef extern from *:
    """
    static inline int granular_argmin4(double k0, double k1, double k2, double k3) {
        int a = k1 < k0, b = k3 < k2;
        double ka = a ? k1 : k0, kb = b ? k3 : k2;
        int c = kb < ka;
        /* (c ? 2 + b : a) in integer bit operations: compilers turn the
           ternary into a branch, which the keys make unpredictable */
        return a ^ ((a ^ (2 + b)) & -c);
    }
    """
    int argmin4 "granular_argmin4" (double k0, double k1, double k2, double k3) noexcept nogil

# the same for three keys (a particle's three axis crossings)
cdef extern from *:
    """
    static inline int granular_argmin3(double k0, double k1, double k2) {
        int a = k1 < k0;
        double ka = a ? k1 : k0;
        int c = k2 < ka;
        return a ^ ((a ^ 2) & -c);
    }
    """
    int argmin3 "granular_argmin3" (double k0, double k1, double k2) noexcept nogil

# a particle's record: what a pair prediction reads of each candidate.  The
# candidate's collision count is here because the best candidates' counts are
# kept for invalidation: they come with the line the prediction reads anyway;
# so is the species, which a collision reads of both partners.
cdef struct Particle:
    double p[3]     # position at local time t
    double v[3]     # velocity at local time t
    double t        # local clock
    uint32_t nc     # collision count, low 32 bits (the high ones are in Engine.nch)
    uint16_t rc     # radius class: the radius is rtab[rc]
    uint16_t sp     # species

# a particle's candidate events, one cache line.  With neighbour lists it
# also holds the list centre (every prediction of the particle reads it): in
# single precision, relative to the grid's lower corner.  A centre is only a
# point the particle stays within shell/2 of, and every use reads the same
# rounded value, so the list's guarantee is exact (docs/theory.rst).
cdef struct Ev:
    double pt        # earliest pair collision time
    double pt2       # second earliest pair collision time
    double bt        # earliest boundary contact
    double ct        # next cell crossing / neighbour-list expiry
    float x0[3]      # neighbour-list centre - grid lower corner
    uint32_t pc      # partner's collision count when predicted (its low 32 bits)
    uint32_t pc2
    int pj           # partner (-1: none)
    int pj2
    short bk         # boundary index
    signed char bre  # boundary event is only a re-check
    signed char cd   # crossing direction (2 axis + up), -2 list expiry

# with neighbour lists, a particle's list centre (as in its Ev) and radius in
# single precision, apart: a rebuild's walk reads about 120 of them (16 bytes
# each) where it would read two lines (event record and particle) per member.
# The radius is rounded up, so the lists hold a superset of the pairs the
# exact radii select (for a radius like 0.5, exactly those pairs).
cdef struct Centre:
    float x[3]
    float r

# a walk over the particles of up to 27 cells, the cells' lists side by side
cdef struct CellWalk:
    int C[27]        # the next member of each unfinished cell list
    int CE[27]       # that cell's periodic image code
    int nact         # unfinished lists this round
    int q            # position in this round
    int k2           # lists carried to the next round

# a particle's cell record: what a cell crossing and a pair prediction's
# walk read of the particle besides its particle record and its candidate
# events (Ev).  The links of the cells' lists are apart (CellLink, 8 bytes):
# walks follow other particles' links, and 100 000 spheres' links stay in L2
# (0.8 MB).  A record is 12 bytes (coordinates below MAX_AXIS_CELLS), where
# it lives depends on the scene: with cells and without gravity it takes
# the place of the list centre in the particle's Ev (no list there), so an
# event reads one line less and 100 000 spheres need 1.6 MB less; with
# neighbour lists it is a 16-byte record apart; under gravity (axis_cache)
# each record is followed by each axis's next crossing (AxisCache), 64 bytes
# in all, one line.  The records' stride is 2**rsh bytes (Engine._rec, _axc).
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

CELLREC_DTYPE = np.dtype({"names": ["cc", "ci"], "formats": [("i2", 3), "i4"],
                          "offsets": [0, 8], "itemsize": 16})
CELLREC_AXIS_DTYPE = np.dtype({"names": ["cc", "ci", "ct", "cd"],
                               "formats": [("i2", 3), "i4", ("f8", 3), ("i1", 4)],
                               "offsets": [0, 8, 16, 40], "itemsize": 64})
# the cell record in the place of an Ev's list centre (cells, no gravity)
CELLREC_IN_EV_OFFSET = 32
CELLREC_IN_EV_DTYPE = np.dtype({"names": ["cc", "ci"], "formats": [("i2", 3), "i4"],
                                "offsets": [CELLREC_IN_EV_OFFSET, CELLREC_IN_EV_OFFSET + 8],
                                "itemsize": 64})
# cell coordinates are 16-bit (CellRec.cc)
MAX_AXIS_CELLS = 32767
CELLLINK_DTYPE = np.dtype([("nx", "i4"), ("pv", "i4")])
# under gravity each axis's crossings follow the cell record in its line
cdef enum:
    AXIS_CACHE_OFFSET = 16
assert CELLREC_AXIS_DTYPE.fields["ct"][1] == AXIS_CACHE_OFFSET

# one axis's part of a cell walk: up to 3 cell coordinates along the axis, as
# linear-index offsets (coordinate x stride) and periodic image code parts
# ((shift sign + 1) x 1, 3 or 9); precomputed per axis and coordinate
cdef struct AxisList:
    int n
    int off[3]
    int code[3]
    int pad

# the walks and the candidate pass come in three compiled copies (the fused
# type's members are tags: only their types matter): a container with a
# periodic axis keeps image codes per cell; in a closed one every code is
# CENTRE (no codes kept, no shifts added); the vibrated bed is closed, with
# gravity along z only (no gravity terms along x and y)
cdef struct Closed:
    char unused
cdef struct Bed:
    char unused
cdef struct Periodic:
    char unused
ctypedef fused Layout:
    Closed
    Bed
    Periodic

cdef enum:
    LAYOUT_CLOSED = 0
    LAYOUT_BED = 1
    LAYOUT_PERIODIC = 2

# a calendar node: key and particle side by side
cdef struct HEnt:
    double k
    int i
    int pad

EV_DTYPE = np.dtype([("pt", "f8"), ("pt2", "f8"), ("bt", "f8"), ("ct", "f8"), ("x0", "f4", 3),
                     ("pc", "u4"), ("pc2", "u4"), ("pj", "i4"), ("pj2", "i4"), ("bk", "i2"),
                     ("bre", "i1"), ("cd", "i1")])
# the record of states saved before the list centre moved into it (engine
# 0.1.0+loop8 and earlier; the centres were the state's "X0")
LEGACY_EV_DTYPE = np.dtype([("pt", "f8"), ("pt2", "f8"), ("bt", "f8"), ("ct", "f8"), ("pc", "i8"),
                            ("pc2", "i8"), ("pj", "i4"), ("pj2", "i4"), ("bk", "i4"),
                            ("bre", "i2"), ("cd", "i2")])
CALENDAR_DTYPE = np.dtype([("k", "f8"), ("i", "i4"), ("pad", "i4")])
assert EV_DTYPE.fields["x0"][1] == CELLREC_IN_EV_OFFSET and EV_DTYPE.itemsize == 64

# the most candidates a partner's walk may gather after a pair collision
# (_gather_pair); a walk with more (small spheres in cells sized by large
# ones) is predicted the usual way
cdef enum:
    GATHER_MAX = 128

# a particle's second candidate after its earliest was promoted in its place
# (a stale earliest, a valid second): the next is not known, unlike -1 (none
# before the boundary contact or list expiry).  A cell crossing then keeps
# only a new candidate earlier than the earliest: filling the unknown second
# with a later one would let a later promotion skip a candidate between them
# (a missed collision, found by a random soak: a cooling gas at packing 0.27
# overlapped by 0.4 % after 190 000 events)
cdef enum:
    PJ_UNKNOWN = -2

# a pair whose approach is at the rounding of its velocities is made to
# separate at this share of their speeds (_part): 8 machine epsilons, so that
# the separation is a few ulps, more than the rounding of a prediction's b
cdef double PART_EPS = 8.0 * 2.220446049250313e-16
# an impact whose restitution c leaves a separation c u below that is parted
# too: c = 0 (perfectly inelastic) leaves only rounding, which may be an
# approach of a few ulps, and the pair would meet again at once in an impact
# that reads as inelastic collapse.  Only c < C_PART can (at c >= C_PART a
# separation that low needs an approach below 2^-40 of the speeds, which is
# parted as slow), so the check is one comparison of c.  A boundary's slow
# re-impact with c < C_PART is parted and not taken for collapse.
cdef double C_PART = PART_EPS * 2.0 ** 40

# inelastic collapse, as it happens: an inelastic pair impact (c < 1) whose
# normal speed u is below 2^-40 (9.1e-13) of the partners' speeds, u^2 <
# COLLAPSE_EPS2 (|v_i|^2 + |v_j|^2).  Only a cluster whose relative
# velocities an endless sequence of inelastic impacts has worn down gets
# there (a random impact that slow: about 1e-24, estimated, not measured); left to run,
# the sequence would reach rounding (PART_EPS, 500 times lower), where its
# pairs are parted.  The run stops with a CollapseError instead, after the
# impact.  (A finite sequence can wear an approach down that far too, just
# above the critical restitution: three spheres in a line at c = 0.075,
# 4 % above 7 - 4 sqrt 3, end theirs at 4e-10 of their speeds.)
cdef double COLLAPSE_EPS2 = 2.0 ** -80

# event types
cdef enum:
    EV_PAIR = 0
    EV_BOUNDARY = 1
    EV_CELL = 2

# C constants (the hot loop must not touch Python objects), with Python aliases
cdef enum:
    ST_OK = 0
    ST_ZERO_TIME = 1
    ST_RATE = 2
    ST_INELASTIC = 3
    RING_SIZE = 256

STATUS_OK = ST_OK
STATUS_ZERO_TIME = ST_ZERO_TIME
STATUS_RATE = ST_RATE
STATUS_INELASTIC = ST_INELASTIC
RING = RING_SIZE


cdef inline void _compensated_add(double* le, double* lec, int idx, double dE) noexcept nogil:
    """le[idx] += dE, its rounding error kept in lec[idx] (Neumaier's sum)."""
    cdef double s = le[idx]
    cdef double t = s + dE
    if fabs(s) >= fabs(dE):
        lec[idx] += (s - t) + dE
    else:
        lec[idx] += (dE - t) + s
    le[idx] = t


def _cache_bytes(int level):
    """This machine's per-core cache of ``level`` (2: L2, 3: L3, shared) in
    bytes (Linux), else None."""
    import os
    if level == 2:
        try:
            size = os.sysconf("SC_LEVEL2_CACHE_SIZE")
            if size > 0:
                return int(size)
        except (ValueError, OSError, AttributeError):
            pass
    import glob
    for d in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*"):
        try:
            with open(d + "/level") as f:
                if f.read().strip() != str(level):
                    continue
            with open(d + "/size") as f:
                text = f.read().strip().upper()
            mult = {"K": 1024, "M": 1024 * 1024}.get(text[len(text) - 1:], 1)   # (no wraparound here)
            return int(text.rstrip("KM")) * mult
        except (OSError, ValueError):
            continue
    return None


# a particle's hot records take about 300 bytes; from this many particles on
# they no longer fit in a core's L2 cache and the loop renumbers them in cell
# order (8192 where the cache size is unknown)
BYTES_PER_PARTICLE = 300
L2_CACHE_BYTES = _cache_bytes(2)
PREFETCH_MIN_N = max(1024, L2_CACHE_BYTES // BYTES_PER_PARTICLE) if L2_CACHE_BYTES else 8192
# the prefetching of the next event's records pays from somewhat larger
# scenes, later for cell walks than for neighbour lists: measured with it on
# and off side by side (2026-12-17, 512 kB L2), the crossover was at about
# 2 500 spheres with lists (packing 0.5) and 5 000 with cells (0.1 and 0.3),
# i.e. at about L2 / 200 and L2 / 100 bytes
PREFETCH_BYTES_LISTS = 200
PREFETCH_BYTES_CELLS = 100
PREFETCH_MIN_N_LISTS = max(1024, L2_CACHE_BYTES // PREFETCH_BYTES_LISTS) if L2_CACHE_BYTES else 8192
PREFETCH_MIN_N_CELLS = max(1024, L2_CACHE_BYTES // PREFETCH_BYTES_CELLS) if L2_CACHE_BYTES else 8192

# requesting both partners' candidates at the start of a pair event (and the
# runner-up's mid-collision) pays only once the records outgrow what the
# core gets of the shared L3: measured on and off side by side (2026-12-17,
# 32 MB L3, a busy machine; benchmarks/tuning.py candidates, cost on / off),
# with lists 1.06 at 10 000 spheres, 0.92 at 30 000, 0.90 at 100 000.  So
# from L3 / 4 / 300 bytes (27 962 for 32 MB; 30 000 where the L3 size is
# unknown).  With cells, walking the second partner's cells once more to
# request its members measured 1.05, 1.07 and 0.95, then 1.03 and 1.01 at
# 100 000: not kept.
L3_CACHE_BYTES = _cache_bytes(3)
PREFETCH_MIN_N_CANDIDATES = (max(PREFETCH_MIN_N_LISTS, L3_CACHE_BYTES // 4 // BYTES_PER_PARTICLE)
                             if L3_CACHE_BYTES else 30000)

# a neighbour-list (or candidate) entry packs the partner j and the code 0..26
# of its periodic image: (j << NL_SHIFT) | code, decoded by a shift and a mask
cdef enum:
    NL_SHIFT = 5
    NL_MASK = 31
    CENTRE = 13     # the code of no shift (1 + 3 + 9)

# the most particles that packing allows
MAX_PARTICLES = (1 << (31 - NL_SHIFT)) - 1


HUGE_PAGE = 1 << 21


def _find_madvise():
    """libc's madvise on Linux, else None."""
    import sys
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None).madvise
    except (OSError, AttributeError):
        return None


_madvise = _find_madvise()
MADV_HUGEPAGE = 14


def _advise_huge_pages(buf):
    """Ask Linux to back ``buf`` with 2 MB pages (transparent huge pages in
    "madvise" mode): big scenes then miss the TLB far less.  A no-op where
    madvise is unavailable."""
    if _madvise is None:
        return
    start = buf.ctypes.data
    lo = (start + 4095) & ~4095
    hi = (start + buf.nbytes) & ~4095
    if hi > lo:
        _madvise(ctypes.c_void_p(lo), ctypes.c_size_t(hi - lo), MADV_HUGEPAGE)


def _aligned(shape, dtype, fill=0, int lead=0):
    """An array of ``shape`` preceded by ``lead`` padding elements, the first
    padding element (element 0 when lead = 0) starting a 64-byte cache line
    (a view into a slightly larger buffer): hot records never straddle two
    lines.
    Arrays of 512 kB or more start on a 2 MB boundary and ask for huge pages
    before their memory is first touched."""
    dtype = np.dtype(dtype)
    n = int(np.prod(shape))
    nbytes = (n + lead) * dtype.itemsize
    if nbytes >= HUGE_PAGE // 4:
        align = HUGE_PAGE
        buf = np.empty(-(-nbytes // HUGE_PAGE) * HUGE_PAGE + HUGE_PAGE, dtype=np.uint8)
        _advise_huge_pages(buf)
    else:
        align = 64
        buf = np.empty(nbytes + align, dtype=np.uint8)
    off = (-buf.ctypes.data) % align
    arr = buf[off:off + nbytes].view(dtype)
    arr[...] = fill
    return arr[lead:].reshape(shape)


def _from_legacy_events(E):
    """A legacy state's candidate events in this build's record (the list
    centres are filled in when the lists are recentred)."""
    out = np.zeros(E.shape, dtype=EV_DTYPE)
    for name in LEGACY_EV_DTYPE.names:
        out[name] = E[name] if name not in ("pc", "pc2") else E[name] & 0xFFFFFFFF
    return out


def _repack_list_entries(nl, shift):
    """List entries of a saved state in this build's packing.  ``shift`` is the
    state's NL_SHIFT; None for states from before it was saved, whose entries
    were j * 27 + code."""
    if shift == NL_SHIFT:
        return nl
    if shift is None:
        j, code = nl // 27, nl % 27
    else:
        j, code = nl >> shift, nl & ((1 << shift) - 1)
    return np.where(nl >= 0, (j << NL_SHIFT) | code, nl).astype(nl.dtype)


cdef inline uint64_t _spread3(uint64_t x) noexcept nogil:
    """The low 21 bits of x spread to every third bit (bit b to bit 3 b)."""
    x &= 0x1fffffULL
    x = (x | (x << 32)) & 0x1f00000000ffffULL
    x = (x | (x << 16)) & 0x1f0000ff0000ffULL
    x = (x | (x << 8)) & 0x100f00f00f00f00fULL
    x = (x | (x << 4)) & 0x10c30c30c30c30c3ULL
    x = (x | (x << 2)) & 0x1249249249249249ULL
    return x


@cython.final
cdef class Engine:
    """Compiled event loop (internal: use granular.Simulation)."""

    cdef readonly int N, S, n_bounds
    cdef readonly double t_now
    # particles
    cdef object _P, _species, _mass, _nch, _perm, _rtab
    cdef double* rtab     # the radius of each radius class (Particle.rc)
    cdef int* perm        # internal index -> the user's particle index
    cdef public int64_t reorder_every
    cdef int64_t next_reorder
    cdef Particle* P
    cdef double* m
    cdef object _msp
    cdef double* msp      # mass of each species, where every particle has its species' mass
    cdef readonly bint mass_by_species  # (then the hot loop reads msp[P[i].sp], not m[i])
    cdef uint32_t* nch    # each particle's collision count / 2^32 (the low bits are in its record)
    cdef double g[3]
    cdef bint has_g
    # cells
    cdef int nc[3]
    cdef double clo[3]
    cdef double cl[3]
    cdef double box[3]
    cdef bint per[3]
    cdef bint any_per     # some axis is periodic (else every image code is CENTRE)
    cdef readonly int layout    # LAYOUT_*: which compiled copy of the walks runs
    cdef object _head, _R
    cdef CellRec* R       # per particle: cell (and under gravity the axes' crossings), see _rec
    cdef int rsh          # log2 of the cell records' stride in bytes (4, or 6 in Ev or under gravity)
    cdef readonly bint rec_in_ev  # the cell records are in the Ev records (cells, no gravity)
    cdef object _LK
    cdef CellLink* LK     # per particle: cell-list links
    cdef int* head
    cdef object _nbt
    cdef int stride[3]
    # per axis k and coordinate c: the 3 neighbour coordinates, the layer
    # below and the layer above (AxisList NBa[k][3 c + 0, 1, 2], in _nbt)
    cdef AxisList* NBa[3]
    cdef readonly bint bitwalk  # closed container, at most 62 cells along x and y:
    cdef object _BX, _BY        # walks read the cells' occupancy bits
    cdef uint64_t* BX     # per (z, y) row (padded by one on each side): bit x + 1 = occupied
    cdef uint64_t* BY     # per (z, x) row: bit y + 1
    cdef int bxs, bys     # row strides (ny + 2, nx + 2)
    cdef int OFF27[27]    # cell offsets of a full walk's bits, by bit
    cdef int OFF9[3][9]   # and of a crossing's new layer normal to each axis
    cdef uint64_t* mrow[3]  # per axis k, the three rows of a crossing's new layer:
    cdef int mlay[3]
    cdef int moc[3]
    cdef int moth[3]
    cdef int mst[3]
    cdef int msh[3]         # (see _mask9)
    cdef readonly bint axis_cache
    cdef object _bmask
    cdef unsigned char* bmask   # per cell: the boundaries a sphere in it may touch (a byte:
                                # 31 360 cells of the bed in 31 kB, not 250 kB)
    cdef readonly bint cull_boundaries
    # candidate events and the calendar
    cdef object _E, _H, _LF
    cdef double* LF       # the calendar's leaves: particle i's key is LF[i] (its index is i)
    cdef Ev* E
    # the calendar: a 4-ary winner tree (node p's children 4p + 1 .. 4p + 4,
    # each node the earliest of its children, the leftmost on ties); particle
    # i is leaf TB + i, padded to a complete tree with infinite keys
    cdef HEnt* H
    cdef int TB, TD
    # boundaries and rule
    cdef list bounds
    cdef object _bpy
    cdef PyObject** bptr
    cdef object _bptr_holder
    cdef unsigned char* bpy
    cdef CollisionRule rule
    cdef bint rule_py
    # stabilisers
    cdef readonly double wall_speed, base_rest_speed
    # ledger: (kind, species a, species b) -> count, energy (Neumaier sums)
    cdef object _lc, _le, _lec
    cdef int64_t* lc
    cdef double* le
    cdef double* lec
    # counters
    # neighbour lists (Verlet lists with a shell, for dense scenes): each particle
    # lists the particles whose list centres X0 are closer than sigma + shell;
    # it rebuilds its list when it has moved shell/2 from its centre
    cdef readonly bint use_nl
    # large scenes (records beyond the L2 cache): prefetch the next event's records
    cdef public bint prefetch_next
    cdef bint pf_cands    # (larger list scenes still) both partners' candidates at the pop
    cdef int hint         # (large scenes) the runner-up of the event in hand, -1 if none
    cdef int LI[GATHER_MAX + 1]   # (large periodic boxes with cells) both partners' candidates,
    cdef int LJ[GATHER_MAX + 1]   # gathered after a pair collision (_gather_pair)
    cdef int pf_a, pf_b   # (large scenes) particles whose candidates this event has requested
    cdef readonly double shell
    cdef readonly int K
    cdef object _nl, _C
    cdef Centre* C        # (lists) per particle: list centre and radius, for the rebuilds' walks
    cdef int* nl          # rows of W words: the count, then entries (j << NL_SHIFT) | image code
    cdef int W            # row stride, a multiple of 8 words (K = W - 1 entries)
    cdef double shv[27][3]
    cdef readonly int64_t n_nlist
    cdef readonly int64_t n_events, n_pair, n_wall, n_base, n_cell, n_recheck
    cdef readonly int64_t n_stale, n_wstab, n_bstab, n_graze
    # collapse detection
    cdef public int64_t zero_run_limit, window_events
    cdef public double rate_factor
    cdef int64_t zero_run, win_start_events
    cdef double win_start_time, last_T
    cdef double rate_ref
    cdef int ring[256]
    cdef int ring_pos

    def __init__(self, positions, velocities, radii, species, masses, gravity,
                 list boundaries, CollisionRule rule, bint rule_python, bpython,
                 cell_lo, cell_size, cell_n, periodic, box,
                 double wall_speed, double base_rest_speed, int n_species,
                 double shell=0.0):
        cdef int i, k
        # particle records (64 bytes each) aligned to cache lines
        nrec = len(radii)
        P = _aligned((nrec, 8), np.float64)
        P[:, 0:3] = positions
        P[:, 3:6] = velocities
        self.N = P.shape[0]
        self._P = P
        self._set_radii(np.asarray(radii, dtype=np.float64))
        self.S = n_species
        self.P = <Particle*>cnp.PyArray_DATA(P)
        self._species = np.array(species, dtype=np.int32, copy=True)   # own copies: reordered
        self._set_species()
        self._mass = np.array(masses, dtype=np.float64, copy=True)
        self.m = <double*>cnp.PyArray_DATA(self._mass)
        self._mass_table()
        self._nch = _aligned(self.N, np.uint32)
        self._perm = np.arange(self.N, dtype=np.int32)
        self.perm = <int*>cnp.PyArray_DATA(self._perm)
        # renumbering pays only once the records outgrow the core's L2 cache
        # (below that it cost 4 % of the paper scene's instructions, for no
        # measurable locality gain)
        self.reorder_every = 50 * self.N + 10000 if self.N >= PREFETCH_MIN_N else (1 << 62)
        self.next_reorder = self.reorder_every
        self.hint = -1
        self.pf_a = self.pf_b = -1
        self.nch = <uint32_t*>cnp.PyArray_DATA(self._nch)
        for k in range(3):
            if not 1 <= int(cell_n[k]) <= MAX_AXIS_CELLS:
                raise ValueError(f"cell_n[{k}] = {int(cell_n[k])}: cells per axis must be "
                                 f"1 to {MAX_AXIS_CELLS} (16-bit cell coordinates)")
        for k in range(3):
            self.g[k] = float(gravity[k])
            self.nc[k] = int(cell_n[k])
            self.clo[k] = float(cell_lo[k])
            self.cl[k] = float(cell_size[k])
            self.per[k] = bool(periodic[k])
            self.box[k] = float(box[k])
        self.has_g = self.g[0] != 0.0 or self.g[1] != 0.0 or self.g[2] != 0.0
        self.any_per = self.per[0] or self.per[1] or self.per[2]
        if self.any_per:
            self.layout = LAYOUT_PERIODIC
        elif self.g[0] == 0.0 and self.g[1] == 0.0 and self.g[2] != 0.0:
            self.layout = LAYOUT_BED
        else:
            self.layout = LAYOUT_CLOSED
        ncells = self.nc[0] * self.nc[1] * self.nc[2]
        self._head = np.full(ncells, -1, dtype=np.int32)
        self.head = <int*>cnp.PyArray_DATA(self._head)
        self._LK = _aligned(self.N, CELLLINK_DTYPE)
        self._LK["nx"] = -1
        self._LK["pv"] = -1
        self.LK = <CellLink*>cnp.PyArray_DATA(self._LK)
        self._build_tables()
        self._build_occupancy_tables(shell > 0.0)
        self._E = _aligned(self.N, EV_DTYPE)
        for name in ("pt", "pt2", "bt", "ct"):
            self._E[name] = INFINITY
        for name in ("pj", "pj2", "bk", "cd"):
            self._E[name] = -1
        self.E = <Ev*>cnp.PyArray_DATA(self._E)
        # three entries of padding in front: H[1] starts a cache line, so the 4
        # children 4p+1..4p+4 of any node p share one line
        self.TD = 1                     # (at least one level above the leaves)
        while (1 << (2 * self.TD)) < max(self.N, 1):
            self.TD += 1
        self.TB = ((1 << (2 * self.TD)) - 1) // 3
        # the nodes above the leaves (at least the root), and the leaves' keys
        # apart, 8 bytes each: four siblings are half a line
        self._H = _aligned(self.TB, CALENDAR_DTYPE, lead=3)
        self._H["k"] = INFINITY
        self._H["i"] = -1
        self.H = <HEnt*>cnp.PyArray_DATA(self._H)
        self._LF = _aligned(1 << (2 * self.TD), np.float64, fill=INFINITY)
        self.LF = <double*>cnp.PyArray_DATA(self._LF)
        self._build_calendar()
        self.bounds = list(boundaries)
        self.n_bounds = len(self.bounds)
        if self.n_bounds > 32767:
            raise ValueError(f"boundaries: {self.n_bounds} given, at most 32767 allowed")
        holder = np.zeros(max(1, self.n_bounds), dtype=np.intp)
        for k in range(self.n_bounds):
            holder[k] = <Py_ssize_t><PyObject*>self.bounds[k]
        self._bptr_holder = holder
        self.bptr = <PyObject**>cnp.PyArray_DATA(holder)
        self._bpy = np.zeros(max(1, self.n_bounds), dtype=np.uint8)
        for k in range(self.n_bounds):
            self._bpy[k] = 1 if bpython[k] else 0
        self.bpy = <unsigned char*>cnp.PyArray_DATA(self._bpy)
        self.rule = rule
        self.rule_py = rule_python
        self.wall_speed = wall_speed
        self.base_rest_speed = base_rest_speed
        nl = N_KINDS * self.S * self.S
        self._lc = np.zeros(nl, dtype=np.int64)
        self._le = np.zeros(nl, dtype=np.float64)
        self._lec = np.zeros(nl, dtype=np.float64)
        self.lc = <int64_t*>cnp.PyArray_DATA(self._lc)
        self.le = <double*>cnp.PyArray_DATA(self._le)
        self.lec = <double*>cnp.PyArray_DATA(self._lec)
        self.t_now = 0.0
        self.zero_run_limit = 10 * self.N + 10000
        self.window_events = 50 * self.N + 100000
        self.rate_factor = 1e6
        self.rate_ref = 0.0
        self.win_start_events = 0
        self.win_start_time = 0.0
        self.last_T = -INFINITY
        self.zero_run = 0
        self.ring_pos = 0
        for i in range(RING_SIZE):
            self.ring[i] = -1
        self.shell = shell
        self.use_nl = shell > 0.0
        self.prefetch_next = self.N >= (PREFETCH_MIN_N_LISTS if self.use_nl else PREFETCH_MIN_N_CELLS)
        self.pf_cands = self.use_nl and self.N >= PREFETCH_MIN_N_CANDIDATES
        self.n_nlist = 0
        self.K = 0
        cdef int sc
        for sc in range(27):
            self.shv[sc][0] = ((sc % 3) - 1) * self.box[0]
            self.shv[sc][1] = (((sc // 3) % 3) - 1) * self.box[1]
            self.shv[sc][2] = ((sc // 9) - 1) * self.box[2]
        self.W = 0
        if self.use_nl:
            self._C = _aligned((self.N, 4), np.float32)
            self.C = <Centre*>cnp.PyArray_DATA(self._C)
            self._set_capacity(15)
            for i in range(self.N):
                self._wrap(i)
                self._set_centre(i)
        else:
            self._C = np.zeros((0, 4), dtype=np.float32)
            self._nl = np.zeros((0, 0), dtype=np.int32)
        self.axis_cache = self.has_g and not self.use_nl
        self._alloc_cell_records()
        self._bmask = self._boundary_masks(float(np.max(radii)) if self.N else 0.0)
        self.bmask = <unsigned char*>cnp.PyArray_DATA(self._bmask)
        for i in range(self.N):
            self._insert_cell(i)
        if self.use_nl:
            for i in range(self.N):
                self._build_list(i, True)
        for i in range(self.N):
            self._predict_full(i)
        self.reorder()

    def _build_tables(self):
        """The per-axis neighbour tables of the cell walks (AxisList): for
        every axis k and cell coordinate c, the coordinates c - 1, c, c + 1
        that exist (wrapped on a periodic axis, with the image code of the
        wrap), and the layers c - 1 and c + 1 alone (a crossing's new layer)."""
        cdef AxisList* base
        self.stride[0] = 1
        self.stride[1] = self.nc[0]
        self.stride[2] = self.nc[0] * self.nc[1]
        axb = (0, self.nc[0], self.nc[0] + self.nc[1])     # each axis's first row
        t = np.zeros((self.nc[0] + self.nc[1] + self.nc[2], 3, 8), dtype=np.int32)
        for k in range(3):
            nk, st, mul, per = self.nc[k], self.stride[k], (1, 3, 9)[k], self.per[k]
            for c in range(nk):
                row = t[axb[k] + c]
                for d in (-1, 0, 1):
                    j = c + d
                    part = 1
                    if j < 0:
                        if not per:
                            continue
                        j += nk
                        part = 0
                    elif j >= nk:
                        if not per:
                            continue
                        j -= nk
                        part = 2
                    n = row[0, 0]
                    row[0, 1 + n] = j * st
                    row[0, 4 + n] = part * mul
                    row[0, 0] = n + 1
                    if d != 0:
                        L = 1 if d < 0 else 2
                        row[L, 0] = 1
                        row[L, 1] = j * st
                        row[L, 4] = part * mul
        self._nbt = t
        base = <AxisList*>cnp.PyArray_DATA(self._nbt)
        for k in range(3):
            self.NBa[k] = base + 3 * <int>axb[k]

    def _build_occupancy_tables(self, bint lists):
        """The occupancy bitmaps of a closed container's walks (bitwalk):
        each row of cells along x (and, for crossings along x, along y) is
        one 64-bit word with a zero bit and a zero row of padding on every
        side, so a walk gathers its 27 (or a crossing's 9) cells' bits from
        9 (or 3) words, shifts and masks, and visits only occupied cells, in
        the order of the table walk.  A dilute gas's cells are mostly empty
        (the vibrated bed: 2.3 candidates per event from 15 cells)."""
        cdef int nx = self.nc[0], ny = self.nc[1], nz = self.nc[2], dx, dy, dz
        self.bitwalk = self._bitwalk_possible(lists)
        self.bxs = ny + 2
        self.bys = nx + 2
        if self.bitwalk:
            self._BX = _aligned((nz + 2) * (ny + 2), np.uint64)
            self._BY = _aligned((nz + 2) * (nx + 2), np.uint64)
        else:
            self._BX = np.zeros(1, dtype=np.uint64)
            self._BY = np.zeros(1, dtype=np.uint64)
        self.BX = <uint64_t*>cnp.PyArray_DATA(self._BX)
        self.BY = <uint64_t*>cnp.PyArray_DATA(self._BY)
        # the new layer at coordinate L along axis k: rows along y at x = L
        # (k = 0), along x at y = L (k = 1), along x at z = L (k = 2)
        self.mrow[0], self.mlay[0], self.moc[0], self.moth[0], self.mst[0], self.msh[0] = \
            self.BY, 1, 2, self.bys, self.bys, 1
        self.mrow[1], self.mlay[1], self.moc[1], self.moth[1], self.mst[1], self.msh[1] = \
            self.BX, 1, 2, self.bxs, self.bxs, 0
        self.mrow[2], self.mlay[2], self.moc[2], self.moth[2], self.mst[2], self.msh[2] = \
            self.BX, self.bxs, 1, 1, 1, 0
        for dz in range(3):
            for dy in range(3):
                for dx in range(3):
                    self.OFF27[9 * dz + 3 * dy + dx] = (dx - 1) + nx * ((dy - 1) + ny * (dz - 1))
        for dz in range(3):         # bit 3 a + b: a along the slower axis, b the faster
            for dy in range(3):
                self.OFF9[0][3 * dz + dy] = nx * ((dy - 1) + ny * (dz - 1))     # x: (z, y)
                self.OFF9[1][3 * dz + dy] = (dy - 1) + nx * ny * (dz - 1)       # y: (z, x)
                self.OFF9[2][3 * dz + dy] = (dy - 1) + nx * (dz - 1)            # z: (y, x)

    def _build_occupancy(self):
        """Both bitmaps from the cell heads (after a restore or renumbering)."""
        if not self.bitwalk:
            return
        nx, ny, nz = self.nc[0], self.nc[1], self.nc[2]
        occ = (self._head >= 0).reshape(nz, ny, nx).astype(np.uint64)
        bx = np.zeros((nz + 2, ny + 2), dtype=np.uint64)
        by = np.zeros((nz + 2, nx + 2), dtype=np.uint64)
        bx[1:-1, 1:-1] = (occ << (np.arange(nx, dtype=np.uint64) + np.uint64(1))).sum(axis=2, dtype=np.uint64)
        by[1:-1, 1:-1] = (occ << (np.arange(ny, dtype=np.uint64)[:, None] + np.uint64(1))).sum(axis=1, dtype=np.uint64)
        self._BX[...] = bx.ravel()
        self._BY[...] = by.ravel()

    def check_occupancy(self):
        """Whether the occupancy bitmaps agree with the cell lists (tests)."""
        if not self.bitwalk:
            return True
        bx, by = self._BX.copy(), self._BY.copy()
        self._build_occupancy()
        ok = np.array_equal(bx, self._BX) and np.array_equal(by, self._BY)
        self._BX[...] = bx
        self._BY[...] = by
        return bool(ok)

    cdef inline void _occupancy_set(self, int i) noexcept:
        cdef short* c = &self._rec(i).cc[0]
        self.BX[(c[2] + 1) * self.bxs + c[1] + 1] |= (<uint64_t>1) << (c[0] + 1)
        self.BY[(c[2] + 1) * self.bys + c[0] + 1] |= (<uint64_t>1) << (c[1] + 1)

    cdef inline void _occupancy_clear(self, int i) noexcept:
        """Clear i's cell's bits if the cell is now empty (without a branch)."""
        cdef short* c = &self._rec(i).cc[0]
        cdef uint64_t empty = self.head[self._rec(i).ci] < 0
        self.BX[(c[2] + 1) * self.bxs + c[1] + 1] &= ~(empty << (c[0] + 1))
        self.BY[(c[2] + 1) * self.bys + c[0] + 1] &= ~(empty << (c[1] + 1))

    cdef inline uint64_t _mask27(self, int i) noexcept:
        """The occupancy bits of the 27 cells around i's, bit 9 dz + 3 dy + dx."""
        cdef short* c = &self._rec(i).cc[0]
        cdef uint64_t* r = self.BX + c[2] * self.bxs + c[1]     # row (z - 1, y - 1)
        cdef int sh = c[0], s = self.bxs
        return (((r[0] >> sh) & 7) | (((r[1] >> sh) & 7) << 3) | (((r[2] >> sh) & 7) << 6)
                | (((r[s] >> sh) & 7) << 9) | (((r[s + 1] >> sh) & 7) << 12)
                | (((r[s + 2] >> sh) & 7) << 15) | (((r[2 * s] >> sh) & 7) << 18)
                | (((r[2 * s + 1] >> sh) & 7) << 21) | (((r[2 * s + 2] >> sh) & 7) << 24))

    cdef inline uint64_t _mask9(self, int i, int k, int layer) noexcept:
        """The occupancy bits of the 9 cells of the layer at coordinate layer
        along axis k, around i's cell along the other two (bit 3 a + b, see
        OFF9); 0 if layer is outside the grid (the padding)."""
        cdef short* c = &self._rec(i).cc[0]
        # (by tables, not branches: the crossed axis is random)
        cdef uint64_t* r = self.mrow[k] + (layer + 1) * self.mlay[k] + c[self.moc[k]] * self.moth[k]
        cdef int s = self.mst[k], sh = c[self.msh[k]]
        return ((r[0] >> sh) & 7) | (((r[s] >> sh) & 7) << 3) | (((r[2 * s] >> sh) & 7) << 6)

    cdef inline AxisList* _nb(self, int k, int c, int which) noexcept:
        """Axis k's neighbour list at coordinate c: 0 all three, 1 the layer
        below, 2 the layer above."""
        return self.NBa[k] + (3 * <Py_ssize_t>c + which)

    def _boundary_masks(self, double rmax):
        """Per cell, the bit mask of the boundaries a sphere (radius <= rmax)
        whose centre is in the cell may touch, from each boundary's
        ``may_touch`` (cells padded by 1 %, the outer layers of a non-periodic
        axis reaching to infinity).  A sphere in a cell without a boundary's
        bit must cross a cell face before it can touch that boundary, so its
        contact is predicted only then (`_cross_cell`).  Off (every bit set)
        with neighbour lists (a particle strays from its cell between list
        builds) and with more than 8 boundaries (one byte per cell)."""
        ncells = self.nc[0] * self.nc[1] * self.nc[2]
        self.cull_boundaries = (not self.use_nl) and 0 < self.n_bounds <= 8 and ncells > 1
        if not self.cull_boundaries:
            return np.full(max(1, ncells), 255, dtype=np.uint8)
        idx = np.arange(ncells)
        c = (idx % self.nc[0], (idx // self.nc[0]) % self.nc[1], idx // (self.nc[0] * self.nc[1]))
        lo = np.empty((ncells, 3))
        hi = np.empty((ncells, 3))
        for k in range(3):
            pad = 0.01 * self.cl[k]
            lo[:, k] = self.clo[k] + c[k] * self.cl[k] - pad
            hi[:, k] = self.clo[k] + (c[k] + 1.0) * self.cl[k] + pad
            if not self.per[k]:
                lo[c[k] == 0, k] = -INFINITY
                hi[c[k] == self.nc[k] - 1, k] = INFINITY
        mask = np.zeros(ncells, dtype=np.uint8)
        for kb, b in enumerate(self.bounds):
            near = np.asarray(b.may_touch(lo, hi, rmax), dtype=bool).reshape(-1)
            if near.shape != (ncells,):
                raise ValueError(f"{type(b).__name__}.may_touch returned shape {near.shape}: "
                                 f"one boolean per box, ({ncells},), is required")
            mask[near] |= np.uint8(1 << kb)
        return mask

    def set_bitwalk(self, bint on):
        """Walk the cells by their occupancy bits (the default where
        possible) or by the neighbour tables (tests: both give the same
        walks in the same order, so the same trajectory bit for bit)."""
        if on and not self._bitwalk_possible(self.use_nl):
            raise ValueError("bitwalk: only for a closed container (no periodic axis) of at most "
                             "62 cells along x and along y, without neighbour lists")
        if on and not self.bitwalk:
            self._build_occupancy_tables(self.use_nl)
            self._build_occupancy()
        self.bitwalk = on

    @property
    def prefetch_candidates(self):
        """Whether a pair event requests both partners' listed neighbours as
        soon as it is popped (neighbour lists only; on from
        PREFETCH_MIN_N_CANDIDATES spheres)."""
        return bool(self.pf_cands)

    @prefetch_candidates.setter
    def prefetch_candidates(self, bint on):
        if on and not self.use_nl:
            raise ValueError("prefetch_candidates = True: only with neighbour lists "
                             "(this engine uses cells)")
        self.pf_cands = on

    def _bitwalk_possible(self, bint lists):
        """A closed container of at most 62 cells along x and y, without
        neighbour lists (their builds walk with image codes)."""
        return (not self.any_per) and (not lists) and self.nc[0] + 2 <= 64 \
            and self.nc[1] + 2 <= 64

    def _record_words(self):
        """The particle records as (N, 16) 32-bit words (a view): word 14 is
        the low half of the collision count (Particle.nc), word 15 holds the
        radius class and the species (see _record_halves)."""
        return self._P.view(np.uint32).reshape(self.N, 16)

    def _record_halves(self):
        """The particle records as (N, 32) 16-bit words (a view): word 30 is
        the radius class (Particle.rc), word 31 the species (Particle.sp)."""
        return self._P.view(np.uint16).reshape(self.N, 32)

    def _set_radii(self, radii):
        """Every particle's radius class and the classes' radii (each
        distinct radius a class: one for a monodisperse scene)."""
        rtab, rc = np.unique(radii, return_inverse=True)
        if rtab.size > 65536:
            raise ValueError(f"radii: {rtab.size} distinct radii; at most 65 536 are allowed")
        self._rtab = np.ascontiguousarray(rtab if rtab.size else np.zeros(1), dtype=np.float64)
        self.rtab = <double*>cnp.PyArray_DATA(self._rtab)
        self._record_halves()[:, 30] = rc.astype(np.uint16)

    def _set_species(self):
        """Every particle record's species, from the species array."""
        sp = self._species
        if self.N and (sp.min() < 0 or sp.max() > 65535):
            raise ValueError(f"species: values from {sp.min()} to {sp.max()}; "
                             "each must be from 0 to 65 535")
        self._record_halves()[:, 31] = sp.astype(np.uint16)

    def _set_counts(self, counts):
        """Every particle's collision count (internal order): the low 32 bits
        in its record, the high ones in nch."""
        counts = np.asarray(counts, dtype=np.int64)
        self._record_words()[:, 14] = (counts & 0xFFFFFFFF).astype(np.uint32)
        self._nch[...] = (counts >> 32).astype(np.uint32)

    def _counts(self):
        """(N,) every particle's collision count, internal order."""
        low = self._record_words()[:, 14].astype(np.int64)
        return (self._nch.astype(np.int64) << 32) | low

    def _centres(self):
        """Debug: the rebuilds' centre records, (N, 4) single precision:
        the list centre (as in the event records) and the radius rounded up."""
        return np.array(self._C, copy=True)

    def _radii_internal(self):
        """(N,) every particle's radius, internal order."""
        return self._rtab[self._record_halves()[:, 30]]

    def set_boundary_culling(self, bint on):
        """Switch the per-cell culling of boundary predictions on (the
        default) or off, and predict every particle again (diagnostics and
        tests: the two must give the same events, to rounding)."""
        cdef int i
        if on:
            self._bmask = self._boundary_masks(float(np.max(self._rtab)) if self.N else 0.0)
        else:
            self._bmask = np.full(self._bmask.shape[0], 255, dtype=np.uint8)
            self.cull_boundaries = False
        self.bmask = <unsigned char*>cnp.PyArray_DATA(self._bmask)
        for i in range(self.N):
            self._predict_full(i)

    def boundary_mask(self):
        """The per-cell boundary bit masks (a copy; cell index
        cx + nx (cy + ny cz))."""
        return np.array(self._bmask, copy=True)

    # -------------------------------------------------------------- calendar
    def _calendar_from_events(self):
        """The winner tree that the particles' candidate events define (new
        arrays: the nodes above the leaves, and the leaves' keys): each leaf
        keyed by its particle's earliest candidate, each node the leftmost
        earliest of its four children."""
        E = self._E
        n = 1 << (2 * self.TD)
        LF = np.full(n, INFINITY)
        if self.N:
            LF[:self.N] = np.minimum(np.minimum(E["pt"], E["bt"]), E["ct"])
        # (the whole tree with the leaves as nodes, then the leaves cut off)
        H = np.zeros(self.TB + n, dtype=CALENDAR_DTYPE)
        H["k"][self.TB:] = LF
        H["i"][self.TB:] = np.arange(n, dtype=np.int32)
        H["i"][self.TB + self.N:] = -1
        lo = self.TB
        while n > 1:
            kids = H[lo:lo + n].reshape(n // 4, 4)
            w = np.argmin(kids["k"], axis=1)           # the first on ties, as argmin4
            up = (lo - 1) // 4
            H[up:up + n // 4] = kids[np.arange(n // 4), w]
            lo, n = up, n // 4
        return H[:self.TB], LF

    def _build_calendar(self):
        """The whole winner tree from the candidate events: a pure function of
        the keys, so a restored or renumbered state gets exactly the tree it
        had."""
        H, LF = self._calendar_from_events()
        self._H[...] = H
        self._LF[...] = LF

    cdef inline void _schedule(self, int i) noexcept:
        """Key i's leaf by its earliest candidate event and replay the
        matches on its path to the root (O(log N), branch-free, every level:
        an early exit where a node's winner is unchanged saved no
        instructions, docs/theory.rst)."""
        cdef HEnt* H = self.H
        cdef HEnt* g
        cdef double key = self.E[i].pt
        cdef Py_ssize_t pos, parent     # (pointer-sized: no sign extensions)
        if self.E[i].bt < key:
            key = self.E[i].bt
        if self.E[i].ct < key:
            key = self.E[i].ct
        cdef double* lf
        cdef int w
        self.LF[i] = key
        # the leaves' match: four keys, their particles the group's indices
        lf = self.LF + (i & ~3)
        w = argmin4(lf[0], lf[1], lf[2], lf[3])
        pos = ((self.TB - 1) >> 2) + (i >> 2)
        H[pos].k = lf[w]
        H[pos].i = (i & ~3) + w
        while pos > 0:
            parent = (pos - 1) >> 2
            g = H + 4 * parent + 1      # the four siblings, one cache line
            H[parent] = g[argmin4(g[0].k, g[1].k, g[2].k, g[3].k)]
            pos = parent

    cdef inline int _runner_up(self) noexcept:
        """The particle of the earliest node beside the winner's path in the
        tree's top two levels: the next event's particle unless that one is
        in the same sixteenth of the tree as the winner (-1 if none)."""
        cdef HEnt* H = self.H
        cdef double best = INFINITY
        cdef double* lf
        cdef int p = 0, d, c, w, first, nxt = -1
        for d in range(2):
            if d >= self.TD:
                break
            first = 4 * p + 1
            if d == self.TD - 1:        # (a small tree: these children are leaves)
                lf = self.LF + (first - self.TB)
                w = argmin4(lf[0], lf[1], lf[2], lf[3])
                for c in range(4):
                    if c != w and lf[c] < best:
                        best = lf[c]
                        nxt = first - self.TB + c
                break
            w = first + argmin4(H[first].k, H[first + 1].k, H[first + 2].k, H[first + 3].k)
            for c in range(first, first + 4):
                if c != w and H[c].k < best:
                    best = H[c].k
                    nxt = H[c].i
            p = w
        return nxt

    cdef inline void _prefetch_path(self, int i) noexcept:
        """Start loading the groups of i's path below the cached top of the
        tree (large scenes: its update comes at the end of the event)."""
        cdef int pos, d
        prefetch(&self.LF[i])
        pos = ((self.TB - 1) >> 2) + (i >> 2)
        for d in range(5):
            if pos <= 0:
                break
            prefetch(&self.H[4 * ((pos - 1) >> 2) + 1])
            pos = (pos - 1) >> 2

    # ---------------------------------------------------------------- motion
    cdef inline void _advance(self, int i, double T) noexcept:
        cdef Particle* q = &self.P[i]
        cdef double dt = T - q.t
        if dt != 0.0:
            if self.has_g:
                q.p[0] += (q.v[0] + 0.5 * self.g[0] * dt) * dt
                q.p[1] += (q.v[1] + 0.5 * self.g[1] * dt) * dt
                q.p[2] += (q.v[2] + 0.5 * self.g[2] * dt) * dt
                q.v[0] += self.g[0] * dt
                q.v[1] += self.g[1] * dt
                q.v[2] += self.g[2] * dt
            else:
                q.p[0] += q.v[0] * dt
                q.p[1] += q.v[1] * dt
                q.p[2] += q.v[2] * dt
        q.t = T

    # ----------------------------------------------------------------- cells
    cdef inline int _cell_index(self, int cx, int cy, int cz) noexcept:
        return cx + self.nc[0] * (cy + self.nc[1] * cz)

    cdef void _insert_cell(self, int i) noexcept:
        cdef int k, c
        cdef double f
        for k in range(3):
            f = floor((self.P[i].p[k] - self.clo[k]) / self.cl[k])
            if f < 0.0:
                c = 0
            elif f >= self.nc[k]:
                c = self.nc[k] - 1
            else:
                c = <int>f
            self._rec(i).cc[k] = c
        self._rec(i).ci = self._cell_index(self._rec(i).cc[0], self._rec(i).cc[1], self._rec(i).cc[2])
        self._link(i)

    def _alloc_cell_records(self):
        """The cell records: in the Ev records' list-centre place with cells
        and without gravity, else 16 bytes each apart, or 64 with the axes'
        crossings under gravity (axis_cache).  (After the Ev records.)"""
        self.rec_in_ev = not self.axis_cache and not self.use_nl
        if self.axis_cache:
            self._R = _aligned(self.N, CELLREC_AXIS_DTYPE)
            self._R["ct"] = INFINITY
            self._R["cd"] = -1
            self.rsh = 6
        elif self.rec_in_ev:
            self._R = self._E.view(CELLREC_IN_EV_DTYPE)     # (a view: its fields at an offset)
            self.R = <CellRec*>(<char*>&self.E[0].x0[0])     # (CELLREC_IN_EV_OFFSET)
            self.rsh = 6
            return
        else:
            self._R = _aligned(self.N, CELLREC_DTYPE)
            self.rsh = 4
        self.R = <CellRec*>cnp.PyArray_DATA(self._R)

    cdef inline CellRec* _rec(self, int i) noexcept:
        """i's cell record."""
        return <CellRec*>(<char*>self.R + (<Py_ssize_t>i << self.rsh))

    cdef inline AxisCache* _axc(self, int i) noexcept:
        """i's axes' crossings, which follow its cell record (axis_cache only)."""
        return <AxisCache*>(<char*>self.R + (<Py_ssize_t>i << 6) + AXIS_CACHE_OFFSET)

    cdef inline void _link(self, int i) noexcept:
        cdef int c = self._rec(i).ci
        cdef int h = self.head[c]
        self.LK[i].nx = h
        self.LK[i].pv = -1
        if h >= 0:
            self.LK[h].pv = i
        self.head[c] = i
        if self.bitwalk:
            self._occupancy_set(i)

    cdef inline void _unlink(self, int i) noexcept:
        cdef int nx = self.LK[i].nx
        cdef int pv = self.LK[i].pv
        if pv >= 0:
            self.LK[pv].nx = nx
        else:
            self.head[self._rec(i).ci] = nx
        if nx >= 0:
            self.LK[nx].pv = pv
        if self.bitwalk:
            self._occupancy_clear(i)

    cdef void _predict_crossing(self, int i) noexcept:
        """i's next cell crossing (E[i].ct, cd).  Under gravity each axis's
        crossing is kept (AxisCache ct, cd), so that a crossing re-predicts only the
        axis it crossed (_cross_cell); in straight flight (no gravity: no
        cache) the three axes cost a division each."""
        cdef double best = INFINITY, tau
        cdef int k, d, best_dir = -1
        if self.axis_cache:
            for k in range(3):
                self._axis_update(i, k)
            self._crossing_from_axes(i)
            return
        for k in range(3):
            tau = self._flat_crossing(i, k, &d)
            if tau < best:
                best = tau
                best_dir = d
        self.E[i].ct = self.P[i].t + best
        self.E[i].cd = best_dir

    cdef inline double _flat_crossing(self, int i, int k, int* dirk) noexcept:
        """Straight flight along axis k: time until i crosses the face ahead
        (relative, at least 0), INFINITY if none; dirk = 2k (down) or 2k + 1
        (up), -1 if none."""
        cdef Particle* q = &self.P[i]
        cdef int c = self._rec(i).cc[k]
        cdef double lo = self.clo[k] + c * self.cl[k], x = q.p[k], v = q.v[k], tau
        dirk[0] = -1
        if v > 0.0 and (c < self.nc[k] - 1 or self.per[k]):
            tau = (lo + self.cl[k] - x) / v
            dirk[0] = 2 * k + 1
        elif v < 0.0 and (c > 0 or self.per[k]):
            tau = (x - lo) / (-v)
            dirk[0] = 2 * k
        else:
            return INFINITY
        return tau if tau > 0.0 else 0.0

    cdef inline void _axis_update(self, int i, int k) noexcept:
        """i's stored crossing along axis k (AxisCache ct, cd), predicted again."""
        cdef signed char d
        cdef double t = self._axis_crossing(i, k, &d)
        cdef AxisCache* a = self._axc(i)
        a.ct[k] = t
        a.cd[k] = d

    cdef inline double _axis_crossing(self, int i, int k, signed char* dirk) noexcept:
        """Absolute time of i's next crossing of a face normal to axis k,
        INFINITY if none; dirk = 2k (down) or 2k + 1 (up), -1 if none."""
        cdef Particle* q = &self.P[i]
        cdef double best = INFINITY, tau, a, v, x, lo
        cdef int c = self._rec(i).cc[k], d = -1
        cdef bint inner_hi = c < self.nc[k] - 1 or self.per[k]
        cdef bint inner_lo = c > 0 or self.per[k]
        dirk[0] = -1
        if not (inner_hi or inner_lo):
            return INFINITY
        lo = self.clo[k] + c * self.cl[k]
        x = q.p[k]
        v = q.v[k]
        a = 0.5 * self.g[k]
        if a == 0.0:
            best = self._flat_crossing(i, k, &d)
        else:
            # A sphere on a face, moving out but turned back by gravity within
            # less than the clock's resolution, does not cross it (it would
            # flip between the two cells at one instant for ever).
            if inner_hi and (v > 0.0 or a > 0.0) and not (
                    x >= lo + self.cl[k] and v > 0.0 and a < 0.0 and q.t - v / a == q.t):
                tau = first_contact(lo + self.cl[k] - x, -v, -a)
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

    cdef inline void _crossing_from_axes(self, int i) noexcept:
        """E[i].ct, cd: the earliest of the stored per-axis crossings (the
        first axis on ties)."""
        cdef double* ct = &self._axc(i).ct[0]
        cdef int k = argmin3(ct[0], ct[1], ct[2])      # (no branch: the axes are random)
        self.E[i].ct = ct[k]
        self.E[i].cd = self._axc(i).cd[k]

    # ------------------------------------------------------------ prediction
    cdef inline void _walk_start(self, CellWalk* cw, AxisList* X, AxisList* Y,
                                 AxisList* Z, Layout mode) noexcept:
        """Start a walk over the cells X x Y x Z (per-axis lists of the
        neighbour tables).  The cells' lists are walked side by side, one
        member of each per round, so that their loads are independent
        (memory-level parallelism).  Only the Periodic layout keeps image
        codes; in the others all are CENTRE."""
        cdef int u, w, z, j, cz = 0, cy = 0
        cdef Py_ssize_t n = 0, base_z       # (a local count: the stores below
        cdef int* row                       # cannot alias it)
        cdef int* head = self.head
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

    cdef inline void _walk_around(self, CellWalk* cw, int i, Layout mode) noexcept:
        """Start a walk over the 27 cells around i's cell."""
        cdef CellRec* r = self._rec(i)
        self._walk_start(cw, self._nb(0, r.cc[0], 0), self._nb(1, r.cc[1], 0),
                         self._nb(2, r.cc[2], 0), mode)

    cdef inline int _walk_next(self, CellWalk* cw, int* code, Layout mode) noexcept:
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
        nj = self.LK[j].nx
        cw.C[cw.k2] = nj
        if Layout is Periodic:
            cw.CE[cw.k2] = code[0]
        cw.k2 += (nj >= 0)
        return j

    cdef inline int _scan_cells(self, int i, AxisList* X, AxisList* Y, AxisList* Z, double* best,
                         int* partner, double* best2, int* partner2) noexcept:
        """Earliest two pair collisions of i with the particles of the cells
        X x Y x Z: gather the candidates (with their image codes), then
        evaluate them in blocks (see _candidates).  Returns whether any cell
        held a particle (a dilute gas's new layer of cells is often empty).
        The walk and the candidate pass are compiled for each Layout."""
        cdef Periodic periodic
        cdef Bed bed
        cdef Closed closed
        periodic.unused = bed.unused = closed.unused = 0
        if self.layout == LAYOUT_BED:
            return self._scan_cells_as(i, X, Y, Z, best, partner, best2, partner2, bed)
        if self.layout == LAYOUT_PERIODIC:
            return self._scan_cells_as(i, X, Y, Z, best, partner, best2, partner2, periodic)
        return self._scan_cells_as(i, X, Y, Z, best, partner, best2, partner2, closed)

    cdef inline int _scan_cells_as(self, int i, AxisList* X, AxisList* Y, AxisList* Z,
                                   double* best, int* partner, double* best2, int* partner2,
                                   Layout mode) noexcept:
        cdef CellWalk cw
        self._walk_start(&cw, X, Y, Z, mode)
        if cw.nact == 0:
            return 0
        self._scan_walk(i, &cw, best, partner, best2, partner2, mode)
        return 1

    cdef inline void _scan_bits(self, int i, uint64_t mask, int base, const int* OFF,
                                double* best, int* partner, double* best2,
                                int* partner2) noexcept:
        """_scan_cells for bitwalk: the occupied cells base + OFF[b] of the
        set bits b of mask (not 0)."""
        cdef Bed bed
        cdef Closed closed
        cdef CellWalk cw
        bed.unused = closed.unused = 0
        self._walk_bits(&cw, mask, base, OFF)
        if self.layout == LAYOUT_BED:
            self._scan_walk(i, &cw, best, partner, best2, partner2, bed)
        else:
            self._scan_walk(i, &cw, best, partner, best2, partner2, closed)

    cdef inline void _walk_bits(self, CellWalk* cw, uint64_t mask, int base,
                                const int* OFF) noexcept:
        """Start a walk over the occupied cells base + OFF[b], b the set bits
        of mask in increasing order (the order of the table walk)."""
        cdef Py_ssize_t n = 0
        cdef int* head = self.head + base
        while mask:
            cw.C[n] = head[OFF[ctz64(mask)]]
            n += 1
            mask &= mask - 1
        cw.nact = <int>n
        cw.q = 0
        cw.k2 = 0

    cdef inline void _scan_walk(self, int i, CellWalk* cw, double* best, int* partner,
                                double* best2, int* partner2, Layout mode) noexcept:
        """Fold the particles of a started walk (but i) into i's two earliest
        pair collisions, in blocks of 64 (see _candidates)."""
        cdef int L[64]
        cdef int j, code, m = 0
        while True:
            j = self._walk_next(cw, &code, mode)
            if j < 0:
                break
            prefetch(&self.P[j])
            L[m] = (j << NL_SHIFT) | code
            m += (j != i)           # (i itself is overwritten: no branch)
            if m == 64:
                self._candidates(i, L, m, best, partner, best2, partner2, mode)
                m = 0
        if m:
            self._candidates(i, L, m, best, partner, best2, partner2, mode)

    cdef int _predict_boundaries(self, int i) except -1:
        cdef Particle* q = &self.P[i]
        cdef double best = INFINITY, tc
        cdef int k, re, best_k = -1, best_re = 0
        cdef Boundary b
        cdef unsigned int near = 0xFF       # (more than 8 boundaries: no culling)
        if self.cull_boundaries:
            near = self.bmask[self._rec(i).ci]
        for k in range(self.n_bounds):
            if k < 8 and not ((near >> k) & 1):
                continue        # out of reach until i crosses into a cell where it is not
            b = <Boundary>self.bptr[k]
            re = 0
            if self.bpy[k]:
                tc = py_predict(b, q.t, q.p, q.v, self.rtab[q.rc], &re)
            else:
                tc = b.c_predict(q.t, q.p, q.v, self.rtab[q.rc], &re)
            if tc < best:
                best = tc
                best_k = k
                best_re = re
        self.E[i].bt = best
        self.E[i].bk = best_k
        self.E[i].bre = best_re
        return 0

    cdef inline double _pair_horizon(self, int i) noexcept:
        """The time from which i's pair candidates cannot matter: its
        boundary contact, which re-predicts it in full.  A re-check does not
        (it re-predicts the boundaries alone), so behind one the search has
        no horizon: a candidate dropped there would be lost."""
        return self.E[i].bt if not self.E[i].bre else INFINITY

    cdef int _predict_full(self, int i) except -1:
        """All candidate events of particle i from the current time (i is
        advanced to it)."""
        cdef int partner = -1, partner2 = -1
        cdef double best = INFINITY, best2 = INFINITY
        cdef uint64_t mask
        self._advance(i, self.t_now)
        if self.n_bounds:
            self._predict_boundaries(i)     # (without boundaries bt stays infinite)
        # Pair candidates later than an event that triggers a full
        # re-prediction anyway cannot matter: start the search there (it skips
        # most roots).  That is a boundary contact, and in neighbour-list
        # mode also the list's expiry; a cell crossing is not (it rescans only
        # the new layer and relies on the stored candidates), and neither is
        # a boundary's re-check (it re-predicts the boundaries alone).
        best = self._pair_horizon(i)
        if self.use_nl:
            self._predict_escape(i)
            if self.E[i].ct < best:
                best = self.E[i].ct
            best2 = best
            self._scan_list(i, &best, &partner, &best2, &partner2)
        else:
            self._predict_crossing(i)
            best2 = best
            if self.bitwalk:
                mask = self._mask27(i)
                if mask:
                    self._scan_bits(i, mask, self._rec(i).ci, self.OFF27, &best, &partner, &best2,
                                    &partner2)
            else:
                self._scan_cells(i, self._nb(0, self._rec(i).cc[0], 0),
                                 self._nb(1, self._rec(i).cc[1], 0),
                                 self._nb(2, self._rec(i).cc[2], 0),
                                 &best, &partner, &best2, &partner2)
        self._store_pairs(i, best, partner, best2, partner2)
        return 0

    cdef inline void _store_pairs(self, int i, double best, int partner, double best2,
                                  int partner2) noexcept:
        """Keep i's two earliest pair collisions found, with the partners'
        collision counts (for invalidation), and reschedule i."""
        self.E[i].pt = best if partner >= 0 else INFINITY
        self.E[i].pj = partner
        self.E[i].pc = self.P[partner].nc if partner >= 0 else 0
        self.E[i].pt2 = best2 if partner2 >= 0 else INFINITY
        self.E[i].pj2 = partner2
        self.E[i].pc2 = self.P[partner2].nc if partner2 >= 0 else 0
        self._schedule(i)

    cdef int _gather_pair(self, int i, int j, int* mi) noexcept:
        """At a pair collision in a large periodic box with cells, before
        the impact is computed (the walks read only the cells): walk both
        partners' 27 cells side by side (their link loads independent),
        gathering the candidates into LI and LJ and requesting each record
        as it is found, so that the records arrive while the impact is
        computed and i is predicted.
        Returns j's count and puts i's in mi (each partner itself excluded);
        -1 in both once either walk finds GATHER_MAX candidates.  The lists
        hold the candidates in the order _scan_walk would fold them.  (The
        two partners' steps are written out: folded into one inline helper
        taking the walk, list and count by pointer, this ran 3 % slower.)"""
        cdef Periodic periodic
        cdef CellWalk cwi, cwj
        cdef int a, code, m = 0, n = 0, more_i = 1, more_j = 1
        periodic.unused = 0
        self._walk_around(&cwi, i, periodic)
        self._walk_around(&cwj, j, periodic)
        mi[0] = -1
        while more_i or more_j:
            if more_i:
                a = self._walk_next(&cwi, &code, periodic)
                if a < 0:
                    more_i = 0
                else:
                    prefetch(&self.P[a])
                    self.LI[m] = (a << NL_SHIFT) | code
                    m += (a != i)           # (i itself is overwritten: no branch)
                    if m == GATHER_MAX:
                        return -1
            if more_j:
                a = self._walk_next(&cwj, &code, periodic)
                if a < 0:
                    more_j = 0
                else:
                    prefetch(&self.P[a])
                    self.LJ[n] = (a << NL_SHIFT) | code
                    n += (a != j)
                    if n == GATHER_MAX:
                        return -1
        mi[0] = m
        return n

    cdef int _predict_gathered(self, int i, const int* L, int m) except -1:
        """_predict_full for the periodic box's cells with i's candidates
        gathered beforehand (_gather_pair): the same predictions, folded in
        the same blocks of 64 as _scan_walk folds them, so the same bits."""
        cdef Periodic periodic
        cdef int partner = -1, partner2 = -1, k = 0, c
        cdef double best, best2
        periodic.unused = 0
        self._advance(i, self.t_now)
        if self.n_bounds:
            self._predict_boundaries(i)
        best = self._pair_horizon(i)
        self._predict_crossing(i)
        best2 = best
        while k < m:
            c = m - k if m - k < 64 else 64
            self._candidates(i, L + k, c, &best, &partner, &best2, &partner2, periodic)
            k += c
        self._store_pairs(i, best, partner, best2, partner2)
        return 0

    # -------------------------------------------------------- neighbour lists
    cdef void _set_capacity(self, int K) noexcept:
        """Rows of at least K entries, the counts and entries kept.  A row is
        its count and its entries, W words in all, W a multiple of 8 (32
        bytes): a list of up to 23 entries is then read from at most two
        cache lines, count included.  (Only a restored state shrinks them,
        and its rows replace these at once: a state may have fewer entries
        per row than this engine's own first lists needed.)"""
        cdef int W = (K + 8) // 8 * 8
        cdef int kk = min(self.K, W - 1)
        new = _aligned((self.N, W), np.int32, -1)
        new[:, 0] = 0
        if self.W > 0:
            new[:, :kk + 1] = self._nl[:, :kk + 1]
        self._nl = new
        self.nl = <int*>cnp.PyArray_DATA(self._nl)
        self.W = W
        self.K = W - 1

    cdef inline void _wrap(self, int i) noexcept:
        cdef int k
        cdef double f
        for k in range(3):
            if self.per[k]:
                f = floor(self.P[i].p[k] / self.box[k])
                if f != 0.0:
                    self.P[i].p[k] -= f * self.box[k]

    cdef inline void _prefetch_row(self, int i) noexcept:
        """Start loading i's neighbour list (every line of its row, count included)."""
        cdef int off
        cdef int* row = &self.nl[i * self.W]
        for off in range(0, self.W, 16):
            prefetch(row + off)
        prefetch(row + self.W - 1)

    cdef inline void _prefetch_candidates(self, int i) noexcept:
        """Start loading the records of i's listed neighbours."""
        cdef int* row = &self.nl[i * self.W]
        cdef int k, n = row[0]
        for k in range(1, n + 1):
            prefetch(&self.P[row[k] >> NL_SHIFT])

    cdef inline void _prefetch_hint_partner(self) noexcept:
        """Mid-event, large scenes: the runner-up's candidate events have
        arrived (they were requested at the event's start); start loading what
        its pair collision would read first: the partner's records and list."""
        cdef int h = self.hint, j
        cdef Ev* e = &self.E[h]
        if e.pt <= e.bt and e.pt <= e.ct:
            j = e.pj
            prefetch(&self.P[j])
            prefetch(&self.E[j])
            if self.use_nl:
                self._prefetch_row(j)
                if self.pf_cands:
                    self._prefetch_candidates(h)
            else:
                prefetch(&self._rec(j).cc[0])

    cdef inline void _add_entry(self, int i, int entry) noexcept:
        cdef int n = self.nl[i * self.W]
        if n >= self.K:
            self._set_capacity(self.K + max(4, self.K // 4))
        self.nl[i * self.W + 1 + n] = entry
        self.nl[i * self.W] = n + 1

    cdef void _build_list(self, int i, bint only_higher) noexcept:
        """Find the partners of i's list centre in the 27 cells around it and
        enter the pair in both lists (at start-up only pairs j > i)."""
        cdef int j, code
        cdef Centre* ci = &self.C[i]
        cdef Centre* cj
        cdef double dx, dy, dz, reach, ri = ci.r
        cdef CellWalk cw
        cdef Periodic codes     # (the tables' codes: CENTRE throughout in a closed container)
        codes.unused = 0
        self._walk_around(&cw, i, codes)
        while True:
            j = self._walk_next(&cw, &code, codes)
            if j < 0:
                break
            if j != i and (not only_higher or j > i):
                cj = &self.C[j]          # (in double: exact differences)
                dx = <double>ci.x[0] - <double>cj.x[0] - self.shv[code][0]
                dy = <double>ci.x[1] - <double>cj.x[1] - self.shv[code][1]
                dz = <double>ci.x[2] - <double>cj.x[2] - self.shv[code][2]
                reach = ri + <double>cj.r + self.shell
                if dx * dx + dy * dy + dz * dz < reach * reach:
                    self._add_entry(i, (j << NL_SHIFT) | code)
                    self._add_entry(j, (i << NL_SHIFT) | (26 - code))

    cdef inline void _set_centre(self, int i) noexcept:
        """i's list centre: its position, rounded to single precision relative
        to the grid's lower corner."""
        cdef int k
        for k in range(3):
            self.E[i].x0[k] = <float>(self.P[i].p[k] - self.clo[k])
        self._set_centre_record(i)

    cdef inline void _set_centre_record(self, int i) noexcept:
        """i's Centre from its Ev's list centre and its radius (rounded up)."""
        cdef int k
        cdef double ri = self.rtab[self.P[i].rc]
        cdef float r = <float>ri
        for k in range(3):
            self.C[i].x[k] = self.E[i].x0[k]
        if <double>r < ri:
            r = nextafterf(r, INFINITY)
        self.C[i].r = r

    cdef void _remove_entry(self, int j, int i) noexcept:
        cdef int* row = &self.nl[j * self.W]
        cdef int k, n = row[0]
        for k in range(1, n + 1):
            if row[k] >> NL_SHIFT == i:
                row[k] = row[n]
                row[0] = n - 1
                return

    cdef int _rebuild(self, int i, double T) except -1:
        """Particle i has moved shell/2 from its list centre: recentre it."""
        cdef int k
        cdef int* row = &self.nl[i * self.W]
        self._advance(i, T)
        self._wrap(i)
        for k in range(1, row[0] + 1):
            self._remove_entry(row[k] >> NL_SHIFT, i)
        row[0] = 0
        self._unlink(i)
        self._set_centre(i)
        self._insert_cell(i)
        self._build_list(i, False)
        self.n_nlist += 1
        self._predict_full(i)
        return 0

    cdef void _scan_list(self, int i, double* best, int* partner, double* best2,
                         int* partner2) noexcept:
        """Earliest two pair collisions of i with its listed neighbours: the
        list row is evaluated in place, 64 entries at a time."""
        cdef int* row = &self.nl[i * self.W]
        cdef int n = row[0], k, m, start = 0
        cdef Periodic codes     # (the entries carry their codes)
        codes.unused = 0
        row += 1                # (the entries follow the count)
        if self.prefetch_next and i != self.pf_a and i != self.pf_b:
            # large scenes: start loading every candidate's record first
            # (unless the event's start has requested them)
            for k in range(n):
                prefetch(&self.P[row[k] >> NL_SHIFT])
        while start < n:
            m = n - start
            if m > 64:
                m = 64
            self._candidates(i, row + start, m, best, partner, best2, partner2, codes)
            start += m

    cdef inline void _candidates(self, int i, const int* L, int m, double* best, int* partner,
                                 double* best2, int* partner2, Layout mode) noexcept:
        """Fold the candidates L[k] = (j << NL_SHIFT) | periodic image code
        (at most 64) into the two earliest pair collisions of i.

        One branch-free pass computes the gap and approach terms of every
        candidate (independent loads the CPU can overlap) and keeps, without
        branching, those approaching and touching or close enough to beat the
        second earliest time found so far (tau >= c / (-2 b), since
        sqrt(b^2 - a c) <= -b).  The root is solved only for those."""
        cdef Particle* P = self.P
        cdef Particle* a = &P[i]
        cdef Particle* b
        cdef int k, e, j, q, cnt = 0, pbest = partner[0], p2 = partner2[0]
        cdef double T = a.t, tb = best[0], tb2 = best2[0], tc, dt, sig, disc
        cdef double dx, dy, dz, dvx, dvy, dvz, bk, ck, ak
        cdef double ax = a.p[0], ay = a.p[1], az = a.p[2]
        cdef double avx = a.v[0], avy = a.v[1], avz = a.v[2], ar = self.rtab[a.rc]
        cdef double* rtab = self.rtab
        cdef double gx = self.g[0], gy = self.g[1], gz = self.g[2]
        # for bk < 0, bk H2 = -2 bk H >= 0, so ck <= bk H2 keeps every candidate with
        # (ck <= 0) | (ck < -2 bk H) (and ck = -2 bk H > 0, which the root pass rejects)
        cdef double H2 = -2.0 * (tb2 - T)
        cdef bint has_g = self.has_g
        cdef double B[64]
        cdef double C[64]
        cdef int S[64]
        # (two copies of the pass: a scene without gravity pays nothing for it;
        # within the gravity pass the bed pays nothing for gravity along x and
        # y, and a closed container nothing for image shifts)
        if has_g:           # (always so in the Bed layout)
            for k in range(m):
                e = L[k]
                b = &P[e >> NL_SHIFT]
                e = e & NL_MASK
                dt = T - b.t
                if Layout is Bed:   # (g_x = g_y = 0: the same values as below)
                    dx = ax - (b.p[0] + b.v[0] * dt)
                    dy = ay - (b.p[1] + b.v[1] * dt)
                    dz = az - (b.p[2] + (b.v[2] + 0.5 * gz * dt) * dt)
                    dvx = avx - b.v[0]
                    dvy = avy - b.v[1]
                elif Layout is Periodic:
                    dx = ax - self.shv[e][0] - (b.p[0] + (b.v[0] + 0.5 * gx * dt) * dt)
                    dy = ay - self.shv[e][1] - (b.p[1] + (b.v[1] + 0.5 * gy * dt) * dt)
                    dz = az - self.shv[e][2] - (b.p[2] + (b.v[2] + 0.5 * gz * dt) * dt)
                    dvx = avx - (b.v[0] + gx * dt)
                    dvy = avy - (b.v[1] + gy * dt)
                else:       # (x - 0.0 is x: the same rounding as with the shift)
                    dx = ax - (b.p[0] + (b.v[0] + 0.5 * gx * dt) * dt)
                    dy = ay - (b.p[1] + (b.v[1] + 0.5 * gy * dt) * dt)
                    dz = az - (b.p[2] + (b.v[2] + 0.5 * gz * dt) * dt)
                    dvx = avx - (b.v[0] + gx * dt)
                    dvy = avy - (b.v[1] + gy * dt)
                dvz = avz - (b.v[2] + gz * dt)
                sig = ar + rtab[b.rc]
                bk = dx * dvx + dy * dvy + dz * dvz
                ck = dx * dx + dy * dy + dz * dz - sig * sig
                B[cnt] = bk
                C[cnt] = ck
                S[cnt] = k
                cnt += (bk < 0.0) & (ck <= bk * H2)
        else:
            for k in range(m):
                e = L[k]
                b = &P[e >> NL_SHIFT]
                e = e & NL_MASK
                dt = T - b.t
                # the separation and relative velocity negated (b - a: exactly
                # -(a - b) in IEEE arithmetic, and their products unchanged),
                # which saves the register copies of a's coordinates
                if Layout is Periodic:
                    dx = (b.p[0] + b.v[0] * dt) - (ax - self.shv[e][0])
                    dy = (b.p[1] + b.v[1] * dt) - (ay - self.shv[e][1])
                    dz = (b.p[2] + b.v[2] * dt) - (az - self.shv[e][2])
                else:
                    dx = (b.p[0] + b.v[0] * dt) - ax
                    dy = (b.p[1] + b.v[1] * dt) - ay
                    dz = (b.p[2] + b.v[2] * dt) - az
                dvx = b.v[0] - avx
                dvy = b.v[1] - avy
                dvz = b.v[2] - avz
                sig = ar + rtab[b.rc]
                bk = dx * dvx + dy * dvy + dz * dvz
                ck = dx * dx + dy * dy + dz * dz - sig * sig
                B[cnt] = bk
                C[cnt] = ck
                S[cnt] = k
                cnt += (bk < 0.0) & (ck <= bk * H2)
        for q in range(cnt):
            j = L[S[q]] >> NL_SHIFT
            bk = B[q]
            ck = C[q]
            if ck <= 0.0:
                tc = T                 # touching or overlapping by rounding, approaching
            else:
                if ck >= -2.0 * bk * (tb2 - T):
                    continue           # certainly not among the two earliest
                b = &P[j]
                dt = T - b.t
                if Layout is Bed:
                    dvx = avx - b.v[0]
                    dvy = avy - b.v[1]
                    dvz = avz - (b.v[2] + gz * dt)
                elif has_g:
                    dvx = avx - (b.v[0] + gx * dt)
                    dvy = avy - (b.v[1] + gy * dt)
                    dvz = avz - (b.v[2] + gz * dt)
                else:
                    dvx = avx - b.v[0]
                    dvy = avy - b.v[1]
                    dvz = avz - b.v[2]
                ak = dvx * dvx + dvy * dvy + dvz * dvz
                if expect(ak < 1e-200, 0):
                    # |dv| below about 1e-100: ak and the discriminant lose
                    # their digits to underflow (a relative speed of 1e-165
                    # missed its collision), so solve for tau |dv|_max instead
                    tc = self._slow_root(bk, ck, dvx, dvy, dvz)
                    if tc == INFINITY:
                        continue
                    tc = T + tc
                else:
                    disc = bk * bk - ak * ck
                    if disc <= 0.0:
                        continue           # a miss (or a graze within rounding)
                    tc = T + ck / (-bk + sqrt(disc))
            if tc < tb2:
                if tc < tb:
                    tb2 = tb
                    p2 = pbest
                    tb = tc
                    pbest = j
                else:
                    tb2 = tc
                    p2 = j
        best[0] = tb
        partner[0] = pbest
        best2[0] = tb2
        partner2[0] = p2

    cdef double _slow_root(self, double bk, double ck, double dvx, double dvy,
                           double dvz) noexcept:
        """The pair root ck / (-bk + sqrt(bk^2 - ak ck)) of an approaching pair
        (bk < 0, ck > 0) whose relative velocity is so slow that its square
        underflows: with the velocity scaled by its largest component s, the
        root in s tau; INFINITY for a miss or beyond the largest double."""
        cdef double sv = fmax(fabs(dvx), fmax(fabs(dvy), fabs(dvz)))
        cdef double ux = dvx / sv, uy = dvy / sv, uz = dvz / sv
        cdef double b = bk / sv, a = ux * ux + uy * uy + uz * uz
        cdef double disc = b * b - a * ck
        if disc <= 0.0:
            return INFINITY
        return (ck / (-b + sqrt(disc))) / sv

    cdef void _predict_escape(self, int i) noexcept:
        """Earliest time at which i may be shell/2 from its list centre: a safe
        lower bound from |D| <= |D0| + |v| tau + |g| tau^2 / 2."""
        cdef Particle* q = &self.P[i]
        cdef double d0 = 0.0, v2 = 0.0, d, g = 0.0, tau, bd
        cdef int k
        cdef float* x0 = self.E[i].x0
        for k in range(3):
            d = (q.p[k] - self.clo[k]) - <double>x0[k]
            d0 += d * d
            v2 += q.v[k] * q.v[k]
        if expect(v2 < 1e-200, 0):
            self._predict_escape_slow(i, d0)
            return
        if self.has_g:
            g = sqrt(self.g[0] * self.g[0] + self.g[1] * self.g[1] + self.g[2] * self.g[2])
            tau = first_contact(0.5 * self.shell - sqrt(d0), -sqrt(v2), -0.5 * g)
        else:
            # straight flight: exact exit of the sphere |D0 + v tau| = shell / 2
            bd = 0.0
            for k in range(3):
                bd += ((q.p[k] - self.clo[k]) - <double>x0[k]) * q.v[k]
            tau = first_contact(0.25 * self.shell * self.shell - d0, -2.0 * bd, -v2)
        self.E[i].ct = q.t + tau
        self.E[i].cd = -2

    cdef void _predict_escape_slow(self, int i, double d0) noexcept:
        """_predict_escape for |v| below about 1e-100, where |v|^2 underflows:
        with v scaled by its largest component sv (straight flight: the exit
        solved for tau sv; under gravity |v| = sv |v / sv|)."""
        cdef Particle* q = &self.P[i]
        cdef double sv, v2 = 0.0, g, tau, bd = 0.0
        cdef double u[3]
        cdef int k
        cdef float* x0 = self.E[i].x0
        sv = fmax(fabs(q.v[0]), fmax(fabs(q.v[1]), fabs(q.v[2])))
        if sv == 0.0:
            sv = 1.0
        for k in range(3):
            u[k] = q.v[k] / sv
            v2 += u[k] * u[k]
        if self.has_g:
            g = sqrt(self.g[0] * self.g[0] + self.g[1] * self.g[1] + self.g[2] * self.g[2])
            tau = first_contact(0.5 * self.shell - sqrt(d0), -sv * sqrt(v2), -0.5 * g)
        else:
            for k in range(3):
                bd += ((q.p[k] - self.clo[k]) - <double>x0[k]) * u[k]
            tau = first_contact(0.25 * self.shell * self.shell - d0, -2.0 * bd, -v2) / sv
        self.E[i].ct = q.t + tau
        self.E[i].cd = -2

    # ---------------------------------------------------------------- ledger
    cdef inline void _book(self, int kind, int a, int b, double dE) noexcept:
        cdef int idx = (kind * self.S + a) * self.S + b
        _compensated_add(self.le, self.lec, idx, dE)
        self.lc[idx] += 1

    cdef void _book_energy(self, int kind, int a, int b, double dE) noexcept:
        """Add dE to the ledger, counting no impact (a parted graze)."""
        _compensated_add(self.le, self.lec, (kind * self.S + a) * self.S + b, dE)

    # ---------------------------------------------------------------- events
    cdef void _part(self, double* va, double* vb, const double* n, double sa, double sb,
                    double e0) noexcept:
        """Make two bodies touching along n whose approach (va - vb) . n is at
        the rounding of their velocities separate at PART_EPS sqrt(e0) (e0:
        the sum of their squared speeds), the extra normal impulse shared
        sa : sb (a pair: as the masses share an impact's; a boundary: 1 : 0,
        vb its velocity).

        An impact that slow changes no velocity (it is below half an ulp) or
        leaves an approach of a few ulps, so the two would be predicted at
        the same instant again and again: a random soak's elastic lattice
        stopped as a "collapse" (a pair approaching at 1e-20 m/s beside
        velocities of 1e-2 m/s), and so did a sphere touching a cylinder wall
        and moving along it.  An axis-aligned flat wall or a static base
        reflects the normal component exactly and never needs it; a curved,
        tilted or moving boundary mixes components and can.  The energy
        changes by a few ulps of it (booked), the momentum by rounding."""
        cdef double u = 0.0, need, fa, fb
        cdef int k
        for k in range(3):
            u += (va[k] - vb[k]) * n[k]
        need = u + PART_EPS * sqrt(e0)
        if need > 0.0:
            fa = sa * need
            fb = sb * need
            for k in range(3):
                va[k] -= fa * n[k]
                vb[k] += fb * n[k]

    cdef int _collide_pair(self, int i, int j, double T) except -1:
        cdef Particle* a = &self.P[i]
        cdef Particle* b = &self.P[j]
        cdef double n[3]
        cdef double d = 0.0, u = 0.0, c, mi, mj, fi, fj, e0i, e0j, e1i, e1j
        cdef int k, si, sj, gi = -1, gj = -1, status = ST_OK
        cdef bint slow
        # large periodic boxes with cells: walk both partners' cells first, so
        # that their candidates' records load while the impact is computed
        if (self.prefetch_next and not self.use_nl and not self.bitwalk
                and self.layout == LAYOUT_PERIODIC):
            gj = self._gather_pair(i, j, &gi)
        self._advance(i, T)
        self._advance(j, T)
        for k in range(3):
            n[k] = b.p[k] - a.p[k]
            if self.per[k]:
                n[k] -= self.box[k] * floor(n[k] / self.box[k] + 0.5)
            d += n[k] * n[k]
        d = sqrt(d)
        for k in range(3):
            n[k] /= d
            u += (a.v[k] - b.v[k]) * n[k]
        si = a.sp
        sj = b.sp
        if self.mass_by_species:
            mi = self.msp[si]
            mj = self.msp[sj]
        else:
            mi = self.m[i]
            mj = self.m[j]
        e0i = a.v[0] * a.v[0] + a.v[1] * a.v[1] + a.v[2] * a.v[2]
        e0j = b.v[0] * b.v[0] + b.v[1] * b.v[1] + b.v[2] * b.v[2]
        slow = u * u < COLLAPSE_EPS2 * (e0i + e0j)
        if u > 0.0:
            c = call_restitution(self.rule, self.rule_py, KIND_PAIR, self.perm[i], self.perm[j],
                                 si, sj, u, T)
            if expect(slow, 0) and c < 1.0:
                status = ST_INELASTIC          # (the impact is still made)
            fi = mj / (mi + mj) * (1.0 + c) * u      # Eq. (1a)
            fj = mi / (mi + mj) * (1.0 + c) * u      # Eq. (1b)
            for k in range(3):
                a.v[k] -= fi * n[k]
                b.v[k] += fj * n[k]
            if expect(slow, 0) or expect(c < C_PART, 0):
                self._part(a.v, b.v, n, mj / (mi + mj), mi / (mi + mj), e0i + e0j)
            e1i = a.v[0] * a.v[0] + a.v[1] * a.v[1] + a.v[2] * a.v[2]
            e1j = b.v[0] * b.v[0] + b.v[1] * b.v[1] + b.v[2] * b.v[2]
            self._book(KIND_PAIR, si, sj, 0.5 * mi * (e1i - e0i))
            self._book(KIND_PAIR, sj, si, 0.5 * mj * (e1j - e0j))
            self.n_pair += 1
        else:
            self.n_graze += 1
            if slow:
                self._part(a.v, b.v, n, mj / (mi + mj), mi / (mi + mj), e0i + e0j)
                e1i = a.v[0] * a.v[0] + a.v[1] * a.v[1] + a.v[2] * a.v[2]
                e1j = b.v[0] * b.v[0] + b.v[1] * b.v[1] + b.v[2] * b.v[2]
                # (a graze is no impact: its few ulps of energy are booked uncounted)
                self._book_energy(KIND_PAIR, si, sj, 0.5 * mi * (e1i - e0i))
                self._book_energy(KIND_PAIR, sj, si, 0.5 * mj * (e1j - e0j))
        self.P[i].nc += 1
        self.P[j].nc += 1
        if self.P[i].nc == 0:
            self.nch[i] += 1
        if self.P[j].nc == 0:
            self.nch[j] += 1
        if gj >= 0:
            self._predict_gathered(i, self.LI, gi)
        else:
            self._predict_full(i)
        if self.prefetch_next and self.hint >= 0:
            self._prefetch_hint_partner()
        if gj >= 0:
            self._predict_gathered(j, self.LJ, gj)
        else:
            self._predict_full(j)
        return status

    cdef int _collide_boundary(self, int i, int kb, double T) except -1:
        cdef Particle* q = &self.P[i]
        cdef Boundary b = <Boundary>self.bptr[kb]
        cdef double n[3]
        cdef double vw[3]
        cdef double u = 0.0, c, e0, e1, e2, ew, s, sep, mi
        cdef int k, si = q.sp, kind = b.kind, status = ST_OK
        cdef bint slow
        self._advance(i, T)
        if self.bpy[kb]:
            py_contact(b, T, q.p, q.v, self.rtab[q.rc], n, vw)
        else:
            b.c_contact(T, q.p, q.v, self.rtab[q.rc], n, vw)
        for k in range(3):
            u += (q.v[k] - vw[k]) * n[k]
        mi = self.msp[si] if self.mass_by_species else self.m[i]
        e0 = q.v[0] * q.v[0] + q.v[1] * q.v[1] + q.v[2] * q.v[2]
        ew = e0 + vw[0] * vw[0] + vw[1] * vw[1] + vw[2] * vw[2]
        slow = u * u < COLLAPSE_EPS2 * ew
        if kind == KIND_BASE and self.base_rest_speed > 0.0 and u < self.base_rest_speed:
            # stabiliser: the sphere moves with the base -> send it off the base
            # with the base's own speed relative to it (at least the threshold)
            sep = fabs(vw[0] * n[0] + vw[1] * n[1] + vw[2] * n[2])
            if sep < self.base_rest_speed:
                sep = self.base_rest_speed
            for k in range(3):
                q.v[k] -= (u + sep) * n[k]
            e1 = q.v[0] * q.v[0] + q.v[1] * q.v[1] + q.v[2] * q.v[2]
            self._book(KIND_BASE_STABILISER, si, si, 0.5 * mi * (e1 - e0))
            self.n_bstab += 1
        elif u > 0.0:
            c = call_restitution(self.rule, self.rule_py, kind, self.perm[i], -1, si, si, u, T)
            if expect(slow, 0) and c < 1.0 and not (kind == KIND_WALL and self.wall_speed > 0.0) \
                    and c >= C_PART:
                # a wall or base collapse with no stabiliser to end it: a
                # sphere sliding along an inelastic wall, or riding a base,
                # at an approach worn down to rounding (the impact is made)
                status = ST_INELASTIC
            for k in range(3):
                q.v[k] -= (1.0 + c) * u * n[k]          # Eqs. (3), (4)
            if expect(slow, 0):
                self._part(q.v, vw, n, 1.0, 0.0, ew)
            e1 = q.v[0] * q.v[0] + q.v[1] * q.v[1] + q.v[2] * q.v[2]
            self._book(kind, si, si, 0.5 * mi * (e1 - e0))
            if kind == KIND_WALL:
                self.n_wall += 1
                if self.wall_speed > 0.0:
                    s = 0.0
                    for k in range(3):
                        s -= (q.v[k] - vw[k]) * n[k]
                    if s < self.wall_speed:
                        # stabiliser: inward impulse up to the threshold speed
                        for k in range(3):
                            q.v[k] -= (self.wall_speed - s) * n[k]
                        e2 = q.v[0] * q.v[0] + q.v[1] * q.v[1] + q.v[2] * q.v[2]
                        self._book(KIND_WALL_STABILISER, si, si, 0.5 * mi * (e2 - e1))
                        self.n_wstab += 1
            else:
                self.n_base += 1
        else:
            self.n_graze += 1
            if slow:
                self._part(q.v, vw, n, 1.0, 0.0, ew)
                e1 = q.v[0] * q.v[0] + q.v[1] * q.v[1] + q.v[2] * q.v[2]
                self._book_energy(kind, si, si, 0.5 * mi * (e1 - e0))   # (uncounted: no impact)
        self.P[i].nc += 1
        if self.P[i].nc == 0:
            self.nch[i] += 1
        self._predict_full(i)
        return status

    cdef int _cross_cell(self, int i, double T) except -1:
        cdef AxisList* A[3]
        cdef int partner, partner2, old
        cdef double best, best2
        cdef int dirc = self.E[i].cd
        cdef int k = dirc >> 1
        cdef int up = dirc & 1
        cdef int c, kk, layer
        cdef bint found
        cdef uint64_t mask
        cdef unsigned int near_before = 0
        if self.cull_boundaries:
            near_before = self.bmask[self._rec(i).ci]
        self._advance(i, T)
        self._unlink(i)
        old = self._rec(i).cc[k]
        c = old + (1 if up else -1)
        if c >= self.nc[k]:
            c = 0
            self.P[i].p[k] -= self.box[k]
        elif c < 0:
            c = self.nc[k] - 1
            self.P[i].p[k] += self.box[k]
        self._rec(i).cc[k] = c
        self._rec(i).ci += (c - old) * self.stride[k]
        self._link(i)
        self.n_cell += 1
        if self.cull_boundaries and (self.bmask[self._rec(i).ci] & ~near_before):
            self._predict_boundaries(i)     # a boundary has come within reach
        # only the layer of cells that has just become adjacent is new: merge
        # its particles into the two earliest candidates
        best, partner = self.E[i].pt, self.E[i].pj
        best2, partner2 = self.E[i].pt2, self.E[i].pj2
        if partner2 == PJ_UNKNOWN:
            # (after a promotion: the stored earliest is known, what follows
            # it is not, so only a candidate earlier than it may be kept)
            best2 = best
        if self.bitwalk:
            layer = 2 * c - old         # (a closed axis: no wrap; outside the grid: padding)
            mask = self._mask9(i, k, layer)
            found = mask != 0
            if found:
                self._scan_bits(i, mask, self._rec(i).ci + (c - old) * self.stride[k], &self.OFF9[k][0],
                                &best, &partner, &best2, &partner2)
        else:
            for kk in range(3):
                A[kk] = self._nb(kk, self._rec(i).cc[kk], 0)
            A[k] = self._nb(k, c, 2 if up else 1)
            found = A[k].n and self._scan_cells(i, A[0], A[1], A[2], &best, &partner, &best2,
                                                &partner2)
        if partner2 == PJ_UNKNOWN:
            best2 = INFINITY
        if found:
            if partner != self.E[i].pj or best != self.E[i].pt:
                if partner2 == self.E[i].pj and best2 == self.E[i].pt:
                    self.E[i].pc2 = self.E[i].pc        # the old earliest became second
                elif partner2 >= 0:
                    self.E[i].pc2 = self.P[partner2].nc
                self.E[i].pt = best
                self.E[i].pj = partner
                self.E[i].pc = self.P[partner].nc
            elif partner2 != self.E[i].pj2 or best2 != self.E[i].pt2:
                self.E[i].pc2 = self.P[partner2].nc
            self.E[i].pt2 = best2
            self.E[i].pj2 = partner2
        if self.axis_cache:
            # the other axes' crossings are unchanged: same parabola
            self._axis_update(i, k)
            self._crossing_from_axes(i)
        else:
            self._predict_crossing(i)
        self._schedule(i)
        return 0

    cdef int _step(self) except -1:
        """Process the earliest event.  Returns a STATUS code."""
        cdef int i = self.H[0].i
        cdef double T = self.H[0].k
        cdef int j, nxt
        # large scenes: start loading the next event's records (most likely
        # the runner-up) and this particle's path in the calendar while this
        # event is processed
        if self.prefetch_next:
            self.pf_a = self.pf_b = -1
            self._prefetch_path(i)
            nxt = self._runner_up()
            self.hint = nxt
            if nxt >= 0:
                prefetch(&self.E[nxt])
                prefetch(&self.P[nxt])
                if self.use_nl:
                    self._prefetch_row(nxt)
                else:
                    prefetch(&self._rec(nxt).cc[0])
        if T < self.t_now:
            T = self.t_now
        # collapse detection: runs of zero-time events
        if T == self.last_T:
            self.zero_run += 1
            if self.zero_run > self.zero_run_limit:
                return ST_ZERO_TIME
        else:
            self.zero_run = 0
        self.last_T = T
        self.t_now = T
        self.n_events += 1
        self.ring[self.ring_pos] = i       # (internal: perm[i] would be one more load)
        self.ring_pos = (self.ring_pos + 1) & (RING_SIZE - 1)
        if self.E[i].pt <= self.E[i].bt and self.E[i].pt <= self.E[i].ct:
            j = self.E[i].pj
            prefetch(&self.P[j])
            if self.prefetch_next:
                # large scenes: everything the collision and both re-predictions read
                self._prefetch_path(j)
                prefetch(&self.E[j])
                if not self.mass_by_species:
                    prefetch(&self.m[i])
                    prefetch(&self.m[j])
                prefetch(&self.perm[i])     # (the user's indices, for the collision rule)
                prefetch(&self.perm[j])
                if self.use_nl:
                    self._prefetch_row(j)
                    if self.pf_cands:
                        # i is re-predicted (after its collision, or at once
                        # if the event is stale): its row came with the hint
                        self._prefetch_candidates(i)
                        self.pf_a = i
                else:
                    prefetch(&self._rec(j).cc[0])
            elif self.use_nl:
                prefetch(&self.nl[i * self.W])      # the first line of both lists
                prefetch(&self.nl[j * self.W])
            if self.P[j].nc != self.E[i].pc:
                self.n_stale += 1
                j = self.E[i].pj2
                if j >= 0 and self.P[j].nc == self.E[i].pc2:
                    # the second candidate is still valid and no other can be earlier
                    self.E[i].pt = self.E[i].pt2
                    self.E[i].pj = j
                    self.E[i].pc = self.E[i].pc2
                    self.E[i].pt2 = INFINITY
                    self.E[i].pj2 = PJ_UNKNOWN     # (not -1: none, but not known)
                    self._schedule(i)
                elif j == -1:
                    # no other candidate before the horizon: every sphere that
                    # has moved otherwise since holds its own pair with i, so
                    # there is nothing to search for (docs/theory.rst)
                    self.E[i].pt = INFINITY
                    self.E[i].pj = -1
                    self._schedule(i)
                else:
                    self._predict_full(i)
            else:
                if self.pf_cands:
                    # both partners are re-predicted: request the second's
                    # candidates now, so that their loads overlap the first's
                    self._prefetch_candidates(j)
                    self.pf_b = j
                return self._collide_pair(i, j, T)
        elif self.E[i].bt <= self.E[i].ct:
            if self.E[i].bre:
                self.n_recheck += 1
                self._advance(i, T)
                self._predict_boundaries(i)
                self._schedule(i)
            else:
                return self._collide_boundary(i, self.E[i].bk, T)
        elif self.use_nl:
            self._rebuild(i, T)
        else:
            self._cross_cell(i, T)
        return ST_OK

    def run(self, int64_t max_events=-1, double t_end=INFINITY, int64_t max_collisions=-1):
        """Process events until max_events more events, simulated time t_end,
        or max_collisions more collisions (pair, wall and base impacts; each
        pair collision counts twice: once per participant) are reached.
        Returns (status, events processed)."""
        cdef int64_t e0 = self.n_events
        cdef int64_t c0 = 2 * self.n_pair + self.n_wall + self.n_base
        cdef int64_t ev_limit = e0 + max_events if max_events >= 0 else -1
        cdef int64_t c_limit = c0 + max_collisions if max_collisions >= 0 else -1
        cdef int status = ST_OK
        cdef double span, rate
        if self.N == 0:
            if t_end != INFINITY:
                self.t_now = t_end
            return ST_OK, 0
        while True:
            if ev_limit >= 0 and self.n_events >= ev_limit:
                break
            if c_limit >= 0 and 2 * self.n_pair + self.n_wall + self.n_base >= c_limit:
                break
            if self.H[0].k > t_end:
                self.t_now = t_end
                break
            if self.H[0].k == INFINITY:
                break
            status = self._step()
            if status != ST_OK:
                break
            if self.n_events >= self.next_reorder:
                self.reorder()
                self.next_reorder = self.n_events + self.reorder_every
            if self.n_events - self.win_start_events >= self.window_events:
                span = self.t_now - self.win_start_time
                rate = (self.n_events - self.win_start_events) / span if span > 0 else INFINITY
                if self.rate_ref > 0.0 and rate > self.rate_factor * self.rate_ref:
                    status = ST_RATE
                    break
                if self.rate_ref == 0.0 or rate < self.rate_ref:
                    self.rate_ref = rate
                self.win_start_events = self.n_events
                self.win_start_time = self.t_now
        return status, self.n_events - e0

    def seed_rate_reference(self, double rate):
        """Take ``rate`` (events per simulated second) as the lowest event
        rate so far if it is lower: the rate rule then also stops a run whose
        first windows are already rate_factor times faster (a sphere resting
        on a vibrating base from t = 0, no stabiliser)."""
        if rate > 0.0 and (self.rate_ref == 0.0 or rate < self.rate_ref):
            self.rate_ref = rate

    # ------------------------------------------------------------ accessors
    def positions(self, double T=-1.0):
        """(N, 3) positions at time T (default: now), without touching the state."""
        if T < 0:
            T = self.t_now
        P = self._P
        dt = (T - P[:, 6])[:, None]
        g = np.array([self.g[0], self.g[1], self.g[2]])
        out = np.empty((self.N, 3))
        out[self._perm] = P[:, 0:3] + P[:, 3:6] * dt + 0.5 * g * dt * dt
        for k in range(3):
            if self.per[k]:          # periodic images back into the box
                out[:, k] = np.mod(out[:, k], self.box[k])
                out[out[:, k] >= self.box[k], k] = 0.0
        return out

    def velocities(self, double T=-1.0):
        if T < 0:
            T = self.t_now
        P = self._P
        dt = (T - P[:, 6])[:, None]
        g = np.array([self.g[0], self.g[1], self.g[2]])
        out = np.empty((self.N, 3))
        out[self._perm] = P[:, 3:6] + g * dt
        return out

    def ledger_arrays(self):
        S = self.S
        count = np.array(self._lc).reshape(N_KINDS, S, S)
        energy = (np.array(self._le) + np.array(self._lec)).reshape(N_KINDS, S, S)
        return count, energy

    def counters(self):
        return {
            "events": int(self.n_events), "pair": int(self.n_pair), "wall": int(self.n_wall),
            "base": int(self.n_base), "cell": int(self.n_cell), "recheck": int(self.n_recheck),
            "stale": int(self.n_stale), "neighbour_list": int(self.n_nlist),
            "wall_stabiliser": int(self.n_wstab),
            "base_stabiliser": int(self.n_bstab), "graze": int(self.n_graze),
            "collisions": int(self.n_pair + self.n_wall + self.n_base),
        }

    def recent_particles(self):
        """Particles (the user's indices) of the last (up to 256) events, oldest first."""
        out = [self.ring[(self.ring_pos + k) & (RING_SIZE - 1)] for k in range(RING_SIZE)]
        return [int(self._perm[p]) for p in out if p >= 0]

    def _ring_user(self):
        r = np.array([self.ring[k] for k in range(RING_SIZE)], dtype=np.int32)
        return np.where(r >= 0, self._perm[np.maximum(r, 0)], -1).astype(np.int32)

    def particle_collision_counts(self):
        out = np.empty(self.N, dtype=np.int64)
        out[self._perm] = self._counts()
        return out

    def reorder(self):
        """Renumber the particles internally in cell order, for memory
        locality of the pair scans (the user's indices are unchanged)."""
        cdef int i, N = self.N
        # Morton (Z-order) key of the cell: particles near in space end up near
        # in memory along all three axes, not just along x
        key = np.empty(N, dtype=np.uint64)
        cdef uint64_t[::1] kv = key
        for i in range(N):
            kv[i] = (_spread3(<uint64_t>self._rec(i).cc[0]) | (_spread3(<uint64_t>self._rec(i).cc[1]) << 1)
                     | (_spread3(<uint64_t>self._rec(i).cc[2]) << 2))
        order = np.argsort(key, kind="stable").astype(np.int32)
        ident = np.arange(N, dtype=np.int32)
        if np.array_equal(order, ident):
            return
        old2new = np.empty(N, dtype=np.int32)
        old2new[order] = ident
        for i in range(RING_SIZE):
            if self.ring[i] >= 0:
                self.ring[i] = old2new[self.ring[i]]
        words = self._P.view(np.uint64)     # (the records' counts and classes are integers)
        words[...] = words[order]
        for arr in (self._species, self._mass, self._nch, self._E, self._perm):
            arr[...] = arr[order]
        if not self.rec_in_ev:              # (else they came with E)
            self._R[...] = self._R[order]   # (the cell-list links are rebuilt below)
        for arr in (self._E["pj"], self._E["pj2"]):
            m = arr >= 0
            arr[m] = old2new[arr[m]]
        if self.use_nl:
            self._C[...] = self._C[order]
            self._nl[...] = self._nl[order]
            L = self._nl[:, 1:]             # (column 0: the counts)
            m = L >= 0
            L[m] = (old2new[L[m] >> NL_SHIFT] << NL_SHIFT) | (L[m] & NL_MASK)
        self._update_ci()
        self._build_calendar()
        self._head[...] = -1
        for i in range(N):
            self._link(i)
        self._build_occupancy()

    def _mass_table(self):
        """Each species' mass, if every particle has its species' mass (the
        scenes' rule): a collision then reads two entries of a small table
        instead of two particles' entries of the mass array."""
        S = max(self.S, int(self._species.max()) + 1 if self.N else 1)
        msp = np.zeros(S, dtype=np.float64)
        if self.N:
            msp[self._species[::-1]] = self._mass[::-1]     # (the first particle of each)
        self._msp = msp
        self.msp = <double*>cnp.PyArray_DATA(self._msp)
        self.mass_by_species = bool(np.array_equal(msp[self._species], self._mass))

    def _update_ci(self):
        """The linear cell index of every particle from its cell coordinates."""
        cc3 = self._R["cc"].astype(np.int32)
        self._R["ci"] = cc3[:, 0] + self.nc[0] * (cc3[:, 1] + self.nc[1] * cc3[:, 2])

    cdef dict _arrays(self):
        return {"P": self._P, "species": self._species, "mass": self._mass, "perm": self._perm,
                "head": self._head, "E": self._E, "lc": self._lc,
                "le": self._le, "lec": self._lec}

    def _record_state(self):
        """The cell records in the state's format (separate arrays, as
        before the records were packed): cnext, cprev, cc (3 N), CT and CD
        (4 slots per particle under gravity, else 4 in all)."""
        cdef int N = self.N
        R = self._R
        st = {"cnext": np.array(self._LK["nx"]), "cprev": np.array(self._LK["pv"]),
              "cc": np.array(R["cc"], dtype=np.int32).reshape(-1)}
        if self.axis_cache:
            ct = np.full((N, 4), INFINITY)
            ct[:, :3] = R["ct"]
            st["CT"] = ct.reshape(-1)
            st["CD"] = np.array(R["cd"]).reshape(-1)
        else:
            st["CT"] = np.full(4, INFINITY)
            st["CD"] = np.full(4, -1, dtype=np.int8)
        return st

    def _load_record_state(self, st):
        cdef int N = self.N
        expect = {"cnext": ((N,), np.int32), "cprev": ((N,), np.int32), "cc": ((3 * N,), np.int32),
                  "CT": ((4 * N if self.axis_cache else 4,), np.float64),
                  "CD": ((4 * N if self.axis_cache else 4,), np.int8)}
        for name, (shape, dtype) in expect.items():
            if name in ("CT", "CD") and name not in st:
                continue            # a state from before the per-axis cache: rebuilt
            src = np.asarray(st[name])
            if src.shape != shape or src.dtype != dtype:
                raise ValueError(f"state array {name!r} has shape {src.shape} / {src.dtype}, "
                                 f"expected {shape} / {np.dtype(dtype)}")
        R = self._R
        self._LK["nx"] = st["cnext"]
        self._LK["pv"] = st["cprev"]
        R["cc"] = np.asarray(st["cc"]).reshape(N, 3)
        if self.axis_cache and "CT" in st:
            R["ct"] = np.asarray(st["CT"]).reshape(N, 4)[:, :3]
        if self.axis_cache and "CD" in st:
            R["cd"] = np.asarray(st["CD"]).reshape(N, 4)

    def get_state(self):
        """Every array and scalar of the loop: restoring it continues the run
        bit for bit."""
        st = {name: np.array(arr) for name, arr in self._arrays().items()}
        st["P"][:, 7] = self._radii_internal()     # (a state's P holds the radius there)
        if self.rec_in_ev:
            st["E"]["x0"] = 0.0     # (there: the cell records, kept apart in the state)
        st["ncoll"] = self._counts()
        st.update(self._record_state())
        st["scalars_f"] = np.array([self.t_now, self.win_start_time, self.last_T, self.rate_ref])
        st["scalars_i"] = np.array([self.n_events, self.n_pair, self.n_wall, self.n_base,
                                    self.n_cell, self.n_recheck, self.n_stale, self.n_wstab,
                                    self.n_bstab, self.n_graze, self.zero_run,
                                    self.win_start_events, self.ring_pos, self.next_reorder,
                                    self.reorder_every, self.n_nlist], dtype=np.int64)
        st["ring"] = self._ring_user()      # (the user's indices, as before)
        # the lists in the state's format: (N K,) entries and (N,) counts apart
        if self.use_nl:
            st["nl"] = np.array(self._nl[:, 1:]).reshape(-1)
            st["nn"] = np.array(self._nl[:, 0])
        else:
            st["nl"], st["nn"] = np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32)
        st["nl_shift"] = np.array(NL_SHIFT, dtype=np.int32)
        # a second candidate of -1 means none before the horizon (engine
        # 0.1.0+loop14 on; before, also unknown after a promotion)
        st["pj2_none"] = np.array(1, dtype=np.int8)
        return st

    def set_state(self, st):
        cdef int i, k
        legacy = np.asarray(st["E"]).dtype == LEGACY_EV_DTYPE
        if legacy:
            st = dict(st, E=_from_legacy_events(np.asarray(st["E"])))
        self._load_lists(st)
        for name, dst in self._arrays().items():
            src = np.asarray(st[name])
            if src.shape != dst.shape or src.dtype != dst.dtype:
                raise ValueError(f"state array {name!r} has shape {src.shape} / {src.dtype}, "
                                 f"expected {dst.shape} / {dst.dtype}")
            dst[...] = src
        self._load_record_state(st)     # (after E: the cell records may live in it)
        if "pj2_none" not in st:
            # an earlier engine's -1 may be an unknown second (after a
            # promotion), which a stale earliest must not take for none
            self._E["pj2"][self._E["pj2"] == -1] = PJ_UNKNOWN
        self._set_radii(np.array(self._P[:, 7]))    # (the state's radii)
        self._set_species()
        ncoll = np.asarray(st["ncoll"])
        if ncoll.shape != (self.N,) or ncoll.dtype != np.int64:
            raise ValueError(f"state array 'ncoll' has shape {ncoll.shape} / {ncoll.dtype}, "
                             f"expected {(self.N,)} / int64")
        self._set_counts(ncoll)
        f = st["scalars_f"]
        self.t_now, self.win_start_time, self.last_T, self.rate_ref = (float(x) for x in f)
        (self.n_events, self.n_pair, self.n_wall, self.n_base, self.n_cell, self.n_recheck,
         self.n_stale, self.n_wstab, self.n_bstab, self.n_graze, self.zero_run,
         self.win_start_events, ring_pos, self.next_reorder,
         self.reorder_every, self.n_nlist) = (int(x) for x in st["scalars_i"])
        self.ring_pos = ring_pos
        inv = np.empty(self.N, dtype=np.int64)
        inv[self._perm] = np.arange(self.N)
        for k in range(RING_SIZE):
            u = int(st["ring"][k])
            self.ring[k] = int(inv[u]) if u >= 0 else -1
        self._mass_table()
        self._update_ci()
        self._build_occupancy()
        if self.use_nl:
            if legacy:
                self._recentre_lists()
            else:
                for i in range(self.N):
                    self._set_centre_record(i)
        if self.axis_cache and "CT" not in st:
            # each axis's crossing from the stored state (E keeps the stored
            # earliest one, so the calendar stays as it was)
            for i in range(self.N):
                for k in range(3):
                    self._axis_update(i, k)
        # the calendar is a function of E (states before the winner tree
        # stored a heap, "H" and "hp": it is not needed)
        self._build_calendar()

    def _load_lists(self, st):
        """The state's lists ("nl": N K entries, K its own; "nn": N counts)
        in rows of this engine, K entries or a few more."""
        cdef int N = self.N
        nl, nn = np.asarray(st["nl"]), np.asarray(st["nn"])
        if not self.use_nl:
            for name, a in (("nl", nl), ("nn", nn)):
                if a.shape != (0,) or a.dtype != np.int32:
                    raise ValueError(f"state array {name!r} has shape {a.shape} / {a.dtype}, "
                                     "expected (0,) / int32 (no neighbour lists)")
            return
        if nn.shape != (N,) or nn.dtype != np.int32:
            raise ValueError(f"state array 'nn' has shape {nn.shape} / {nn.dtype}, "
                             f"expected {(N,)} / int32")
        if nl.ndim != 1 or nl.dtype != np.int32 or (N == 0 and nl.size) or (N and (
                nl.size % N or nn.max() > nl.size // N or nn.min() < 0)):
            raise ValueError(f"state array 'nl' has shape {nl.shape} / {nl.dtype}, expected "
                             f"(N K,) / int32 with N = {N} and K at least the largest count "
                             f"in 'nn' ({nn.max() if N else 0})")
        if N == 0:
            return
        K = nl.size // N
        nl = _repack_list_entries(nl, int(st["nl_shift"]) if "nl_shift" in st else None)
        self._set_capacity(K)
        rows = self._nl
        rows[:, 0] = nn
        rows[:, 1:K + 1] = nl.reshape(N, K)
        rows[:, K + 1:] = -1

    def _recentre_lists(self):
        """Every list built afresh, centred on its particle's present position
        (a state from before the centres were rounded: its centres are not
        this build's), and every particle's candidates predicted again."""
        cdef int i
        self._nl[:, 0] = 0
        for i in range(self.N):
            self._advance(i, self.t_now)
            self._wrap(i)
            self._set_centre(i)
        self._head[...] = -1
        for i in range(self.N):
            self._insert_cell(i)
        for i in range(self.N):
            self._build_list(i, True)
        for i in range(self.N):
            self._predict_full(i)

    def _gathered(self, int i, int j):
        """(tests) The candidates _gather_pair gathers for the user's
        particles i and j (user indices, each partner excluded, in folding
        order), or None once a walk finds GATHER_MAX (128) candidates.  Only
        for a periodic box with cells."""
        cdef int gi = -1, gj, k
        if self.use_nl or self.bitwalk or self.layout != LAYOUT_PERIODIC:
            raise ValueError("_gathered: only for a periodic box with cells (no neighbour lists)")
        for name, v in (("i", i), ("j", j)):
            if not 0 <= v < self.N:
                raise ValueError(f"_gathered: {name} = {v} is not a particle index (0 to {self.N - 1})")
        inv = np.empty(self.N, dtype=np.int64)
        inv[self._perm] = np.arange(self.N)
        gj = self._gather_pair(<int>inv[i], <int>inv[j], &gi)
        if gj < 0:
            return None
        return ([int(self._perm[self.LI[k] >> NL_SHIFT]) for k in range(gi)],
                [int(self._perm[self.LJ[k] >> NL_SHIFT]) for k in range(gj)])

    def check_calendar(self):
        """Debug: whether the tree kept up by the event loop's updates is the
        one its candidate events define (every leaf keyed by its particle's
        earliest candidate, every node the leftmost earliest of its children)."""
        H, LF = self._calendar_from_events()
        return bool(np.array_equal(self._H, H) and np.array_equal(self._LF, LF))
