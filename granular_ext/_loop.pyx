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
* Collisions apply Eq. (1) for pairs and Eq. (3)/(4) for boundaries with the
  restitution of the CollisionRule; the paper's two stabilisers act after
  wall and base impacts; every impact is booked in the energy ledger.

This module holds the loop (Engine: the event dispatch, the predictions'
orchestration, construction and the accessors).  Its parts, each header-only
and inlined into this one translation unit: _records.pxd (the per-particle
records), _calendar.pxd (the winner tree), _cells.pxd (the cell grid, its
walks and crossings), _neighbours.pxd (Verlet lists), _pairs.pxd (pair
prediction), _impacts.pxd (impact and stabiliser physics), _ledger.pxd (the
energy ledger).  In Python: _dtypes.py (the records as NumPy dtypes),
_state.py (the state format), _tables.py (the tables built in NumPy),
_tuning.py (cache-size thresholds), _memory.py (aligned, huge-page arrays).
"""

cimport cython

import numpy as np
cimport numpy as cnp
from cpython.ref cimport PyObject
from libc.math cimport floor, INFINITY
from libc.stdint cimport int64_t, uint32_t, uint64_t

from granular_ext._boundaries cimport (Boundary, py_predict, py_contact, KIND_PAIR,
                                       KIND_WALL, KIND_BASE, KIND_WALL_STABILISER,
                                       KIND_BASE_STABILISER, N_KINDS)
from granular_ext._rules cimport CollisionRule, ConstantRestitution, call_restitution
from granular_ext._tangential cimport (RoughRule, TangentialLaw, ConstantTangential, WaltonFriction,
                                       call_beta)
from granular_ext._records cimport (Particle, Ev, Closed, Bed, Periodic, Layout, LAYOUT_CLOSED,
                                    LAYOUT_BED, LAYOUT_PERIODIC, NL_SHIFT, NL_MASK, CENTRE,
                                    PJ_UNKNOWN, prefetch, expect)
from granular_ext._calendar cimport (CalendarNode, Calendar, calendar_set, calendar_runner_up,
                                     calendar_prefetch_path)
from granular_ext._cells cimport (CellGrid, CellRec, CellLink, AxisList, CellWalk, cell_record,
                                  axis_crossings, cell_index, hash_layer, axis_neighbours, occupancy_mask27,
                                  occupancy_mask9, cell_link, cell_unlink, cell_insert, walk_start,
                                  walk_around, walk_near, walk_next, walk_bits, axis_update,
                                  crossing_from_axes, predict_crossing)
from granular_ext._neighbours cimport (Centre, NeighbourLists, list_row, prefetch_row,
                                       prefetch_listed, remove_entry, set_centre, set_centre_record,
                                       predict_escape, walk_reach)
from granular_ext._pairs cimport PairSearch, fold_candidates
from granular_ext._impacts cimport (C_PART, speed2, is_slow, pair_normal, normal_approach,
                                    pair_impulse, boundary_reflect, base_stabiliser,
                                    wall_stabiliser, part)
from granular_ext._ledger cimport Ledger, ledger_book, ledger_add_energy, ledger_add_rotation
from granular_ext._rough_impacts cimport (pair_slip, boundary_slip, pair_tangential_mass,
                                          boundary_tangential_mass, spin_factor, pair_tangential_kick,
                                          boundary_tangential_kick, walton_beta)

from granular_ext._dtypes import (EV_DTYPE, CALENDAR_DTYPE, CELLREC_DTYPE, CELLREC_AXIS_DTYPE,
                                  CELLREC_IN_EV_DTYPE, CELLLINK_DTYPE, MAX_AXIS_CELLS)
from granular_ext._memory import aligned
from granular_ext._tables import axis_tables, boundary_masks, occupancy_bitmaps, winner_tree
from granular_ext._state import (STATE_FORMAT, SPIN_STATE_ARRAYS, format_of, check_format, check_array,
                                 cell_records_to_state, cell_records_from_state, lists_to_state,
                                 lists_from_state)
from granular_ext._tuning import (PREFETCH_MIN_N, PREFETCH_MIN_N_LISTS, PREFETCH_MIN_N_CELLS,
                                  PREFETCH_MIN_N_CANDIDATES, reorder_interval)

cnp.import_array()

# the most candidates a partner's walk may gather after a pair collision
# (_gather_pair); a walk with more (small spheres in cells sized by large
# ones) is predicted the usual way
cdef enum:
    GATHER_MAX = 128

# the tangential law of a rough scene's impacts (Engine.rough_law): a compiled
# or Python law through call_beta, or a shipped law read directly (its
# parameters were range-checked at construction, and so is its beta)
cdef enum:
    ROUGH_ANY_LAW = 0
    ROUGH_CONSTANT = 1
    ROUGH_WALTON = 2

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

# a list entry is (partner << LIST_ENTRY_SHIFT) | image code (NL_SHIFT)
LIST_ENTRY_SHIFT = NL_SHIFT
# the most particles that packing an index and an image code in 32 bits allows
MAX_PARTICLES = (1 << (31 - NL_SHIFT)) - 1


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
    cdef object _particles, _species, _mass, _count_high, _user_index, _radius_of_class
    cdef Particle* particles
    cdef double* radius_of_class    # the radius of each radius class (Particle.radius_class)
    cdef int* user_index            # internal index -> the user's particle index
    cdef public int64_t reorder_every
    cdef int64_t next_reorder
    cdef double* mass
    cdef object _species_mass
    cdef double* species_mass       # mass of each species, where every particle has its species' mass
    cdef readonly bint mass_by_species  # (then the hot loop reads species_mass, not mass)
    cdef uint32_t* count_high       # each particle's collision count / 2^32 (the low bits: its record)
    cdef double gravity[3]
    cdef bint has_gravity
    cdef PairSearch pair_search     # (pointers to the above, for _pairs.fold_candidates)
    # the cell grid, and its arrays' owners
    cdef CellGrid grid
    cdef readonly int layout        # LAYOUT_*: which compiled copy of the walks runs
    cdef object _head, _records, _links, _axis_tables, _occupancy_x, _occupancy_y
    cdef object _boundary_near
    cdef unsigned char* boundary_near   # per cell: the boundaries a sphere in it may touch (a
                                        # byte: 31 360 cells of the bed in 31 kB, not 250 kB)
    cdef readonly bint cull_boundaries
    # candidate events and the calendar
    cdef object _events, _calendar_nodes, _leaf_keys
    cdef Ev* events
    cdef Calendar calendar
    # boundaries and rule
    cdef list bounds
    cdef object _boundary_in_python, _boundary_ptr_holder
    cdef PyObject** boundary_ptr
    cdef unsigned char* boundary_in_python
    cdef CollisionRule rule
    cdef bint rule_py
    # rough spheres (a rule whose needs_spin is true): angular velocities in
    # the internal order, (N, 3), and q of I = q m r^2 per species; a smooth
    # scene has none (spins NULL) and tests has_spin once per impact
    cdef readonly bint has_spin
    cdef RoughRule rough
    cdef object _spins, _inertia
    cdef double* spins
    cdef double* inertia
    # an exact RoughRule's impact runs inline here (rough_inline; a subclass
    # through its c_pair / c_boundary): its laws, the shipped tangential
    # laws read directly (rough_law: ROUGH_*), and, where every particle has
    # its species' mass and radius (rough_tables), the per-species factors
    # of _rough_tables
    cdef bint rough_inline, rough_normal_py, rough_law_py, rough_tables, rough_constant_normal
    cdef int rough_law, rough_ns
    cdef object _rough_restitution
    cdef double* rough_restitution    # an exact ConstantRestitution's: (S, S) pair, (S,) wall, (S,) base
    cdef CollisionRule rough_normal
    cdef TangentialLaw rough_tangential
    cdef ConstantTangential rough_constant
    cdef WaltonFriction rough_walton
    cdef object _rough_table
    cdef double* rough_pair_mt        # (ns, ns) m_t of a pair of species
    cdef double* rough_pair_ratio     # (ns, ns) m_n / m_t
    cdef double* rough_bound_mt       # (ns,) m_t at a boundary
    cdef double* rough_bound_ratio    # (ns,) m / m_t
    cdef double* rough_spin           # (ns,) r / I = 1 / (q m r)
    cdef double* rough_half_inertia   # (ns,) I / 2 = q m r^2 / 2 (the rotational energy's factor)
    # stabilisers
    cdef readonly double wall_speed, base_rest_speed
    # ledger: (row, species a, species b) -> count, energy (Neumaier sums)
    cdef object _ledger_count, _ledger_energy, _ledger_error, _ledger_rot, _ledger_rot_error
    cdef Ledger ledger
    # neighbour lists (Verlet lists with a shell, for dense scenes)
    cdef readonly bint use_nl
    cdef NeighbourLists lists
    cdef object _list_rows, _centre_records
    # large scenes (records beyond the L2 cache): prefetch the next event's records
    cdef public bint prefetch_next
    cdef bint prefetch_listed_on    # (larger list scenes still) both partners' candidates at the pop
    cdef int runner_up              # (large scenes) the runner-up of the event in hand, -1 if none
    cdef int gathered_i[GATHER_MAX + 1]     # (large periodic boxes with cells) both partners'
    cdef int gathered_j[GATHER_MAX + 1]     # candidates, gathered after a pair collision
    cdef int prefetched_a, prefetched_b     # (large scenes) particles whose candidates this event
                                            # has requested
    # counters
    cdef readonly int64_t n_list_builds
    cdef readonly int64_t n_events, n_pair, n_wall, n_base, n_cell, n_recheck
    cdef readonly int64_t n_stale, n_wall_stabiliser, n_base_stabiliser, n_graze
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
                 double shell=0.0, int n_ledger_rows=N_KINDS, spins=None, cell_span=None, progress=None):
        cdef int i, k
        # particle records (64 bytes each) aligned to cache lines
        nrec = len(radii)
        P = aligned((nrec, 8), np.float64)
        P[:, 0:3] = positions
        P[:, 3:6] = velocities
        self.N = P.shape[0]
        self._particles = P
        self._set_radii(np.asarray(radii, dtype=np.float64))
        self.S = n_species
        self.particles = <Particle*>cnp.PyArray_DATA(P)
        self._species = np.array(species, dtype=np.int32, copy=True)   # own copies: reordered
        self._set_species()
        self._mass = np.array(masses, dtype=np.float64, copy=True)
        self.mass = <double*>cnp.PyArray_DATA(self._mass)
        self._mass_table()
        self._count_high = aligned(self.N, np.uint32)
        self._user_index = np.arange(self.N, dtype=np.int32)
        self.user_index = <int*>cnp.PyArray_DATA(self._user_index)
        self.reorder_every = reorder_interval(self.N)
        self.next_reorder = self.reorder_every
        self.runner_up = -1
        self.prefetched_a = self.prefetched_b = -1
        self.count_high = <uint32_t*>cnp.PyArray_DATA(self._count_high)
        for k in range(3):
            if not 1 <= int(cell_n[k]) <= MAX_AXIS_CELLS:
                raise ValueError(f"cell_n[{k}] = {int(cell_n[k])}: cells per axis must be "
                                 f"1 to {MAX_AXIS_CELLS} (16-bit cell coordinates)")
        for k in range(3):
            self.gravity[k] = float(gravity[k])
            self.grid.n[k] = int(cell_n[k])
            self.grid.lo[k] = float(cell_lo[k])
            self.grid.size[k] = float(cell_size[k])
            self.grid.periodic[k] = bool(periodic[k])
            self.grid.box[k] = float(box[k])
            self.grid.span[k] = self.grid.n[k]
        if cell_span is not None:       # (an open top's z layers, hashed onto n[2])
            if not (self.grid.n[2] <= int(cell_span) <= MAX_AXIS_CELLS) or self.grid.periodic[2]:
                raise ValueError(f"cell_span = {int(cell_span)}: z layers of a non-periodic z axis, "
                                 f"from cell_n[2] = {self.grid.n[2]} to {MAX_AXIS_CELLS}")
            self.grid.span[2] = int(cell_span)
        self.grid.hashed = self.grid.span[2] > self.grid.n[2]
        self.has_gravity = self.gravity[0] != 0.0 or self.gravity[1] != 0.0 or self.gravity[2] != 0.0
        self.pair_search.particles = self.particles
        self.pair_search.gravity = self.gravity
        self.pair_search.has_gravity = self.has_gravity
        self.pair_search.grid = &self.grid
        self.grid.any_periodic = self.grid.periodic[0] or self.grid.periodic[1] or self.grid.periodic[2]
        if self.grid.any_periodic:
            self.layout = LAYOUT_PERIODIC
        elif self.gravity[0] == 0.0 and self.gravity[1] == 0.0 and self.gravity[2] != 0.0:
            self.layout = LAYOUT_BED
        else:
            self.layout = LAYOUT_CLOSED
        ncells = self.grid.n[0] * self.grid.n[1] * self.grid.n[2]
        self._head = np.full(ncells, -1, dtype=np.int32)
        self.grid.head = <int*>cnp.PyArray_DATA(self._head)
        self._links = aligned(self.N, CELLLINK_DTYPE)
        self._links["nx"] = -1
        self._links["pv"] = -1
        self.grid.links = <CellLink*>cnp.PyArray_DATA(self._links)
        self._build_tables()
        self._build_occupancy_tables(shell > 0.0)
        self._events = aligned(self.N, EV_DTYPE)
        for name in ("pt", "pt2", "bt", "ct"):
            self._events[name] = INFINITY
        for name in ("pj", "pj2", "bk", "cd"):
            self._events[name] = -1
        self.events = <Ev*>cnp.PyArray_DATA(self._events)
        # three entries of padding in front: nodes[1] starts a cache line, so the 4
        # children 4p+1..4p+4 of any node p share one line
        self.calendar.depth = 1                     # (at least one level above the leaves)
        while (1 << (2 * self.calendar.depth)) < max(self.N, 1):
            self.calendar.depth += 1
        self.calendar.first_leaf = ((1 << (2 * self.calendar.depth)) - 1) // 3
        # the nodes above the leaves (at least the root), and the leaves' keys
        # apart, 8 bytes each: four siblings are half a line
        self._calendar_nodes = aligned(self.calendar.first_leaf, CALENDAR_DTYPE, lead=3)
        self._calendar_nodes["key"] = INFINITY
        self._calendar_nodes["particle"] = -1
        self.calendar.nodes = <CalendarNode*>cnp.PyArray_DATA(self._calendar_nodes)
        self._leaf_keys = aligned(1 << (2 * self.calendar.depth), np.float64, fill=INFINITY)
        self.calendar.leaf_keys = <double*>cnp.PyArray_DATA(self._leaf_keys)
        self._build_calendar()
        self.bounds = list(boundaries)
        self.n_bounds = len(self.bounds)
        if self.n_bounds > 32767:
            raise ValueError(f"boundaries: {self.n_bounds} given, at most 32767 allowed")
        holder = np.zeros(max(1, self.n_bounds), dtype=np.intp)
        for k in range(self.n_bounds):
            holder[k] = <Py_ssize_t><PyObject*>self.bounds[k]
        self._boundary_ptr_holder = holder
        self.boundary_ptr = <PyObject**>cnp.PyArray_DATA(holder)
        self._boundary_in_python = np.zeros(max(1, self.n_bounds), dtype=np.uint8)
        for k in range(self.n_bounds):
            self._boundary_in_python[k] = 1 if bpython[k] else 0
        self.boundary_in_python = <unsigned char*>cnp.PyArray_DATA(self._boundary_in_python)
        self.rule = rule
        self.rule_py = rule_python
        self._set_rough(rule, spins)
        self.wall_speed = wall_speed
        self.base_rest_speed = base_rest_speed
        self._check_ledger_rows(n_ledger_rows)
        self.ledger.n_species = self.S
        self.ledger.n_rows = n_ledger_rows
        nl = n_ledger_rows * self.S * self.S
        self._ledger_count = np.zeros(nl, dtype=np.int64)
        self._ledger_energy = np.zeros(nl, dtype=np.float64)
        self._ledger_error = np.zeros(nl, dtype=np.float64)
        self.ledger.count = <int64_t*>cnp.PyArray_DATA(self._ledger_count)
        self.ledger.energy = <double*>cnp.PyArray_DATA(self._ledger_energy)
        self.ledger.error = <double*>cnp.PyArray_DATA(self._ledger_error)
        self._ledger_rot = np.zeros(nl, dtype=np.float64)
        self._ledger_rot_error = np.zeros(nl, dtype=np.float64)
        self.ledger.rot_energy = <double*>cnp.PyArray_DATA(self._ledger_rot)
        self.ledger.rot_error = <double*>cnp.PyArray_DATA(self._ledger_rot_error)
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
        self.lists.shell = shell
        self.lists.r_max = 0.0
        self.use_nl = shell > 0.0
        self.prefetch_next = self.N >= (PREFETCH_MIN_N_LISTS if self.use_nl else PREFETCH_MIN_N_CELLS)
        self.prefetch_listed_on = self.use_nl and self.N >= PREFETCH_MIN_N_CANDIDATES
        self.n_list_builds = 0
        self.lists.capacity = 0
        cdef int sc
        for sc in range(27):
            self.grid.image_shift[sc][0] = ((sc % 3) - 1) * self.grid.box[0]
            self.grid.image_shift[sc][1] = (((sc // 3) % 3) - 1) * self.grid.box[1]
            self.grid.image_shift[sc][2] = ((sc // 9) - 1) * self.grid.box[2]
        self.lists.row_words = 0
        if self.use_nl:
            self._centre_records = aligned((self.N, 4), np.float32)
            self.lists.centres = <Centre*>cnp.PyArray_DATA(self._centre_records)
            self._set_capacity(15)
            for i in range(self.N):
                self._wrap(i)
                self._set_centre(i)
        else:
            self._centre_records = np.zeros((0, 4), dtype=np.float32)
            self._list_rows = np.zeros((0, 0), dtype=np.int32)
        self.grid.axis_cache = self.has_gravity and not self.use_nl
        self._alloc_cell_records()
        self._boundary_near = self._boundary_masks(float(np.max(radii)) if self.N else 0.0)
        self.boundary_near = <unsigned char*>cnp.PyArray_DATA(self._boundary_near)
        if progress is not None:            # (progress(stage, done, total): the set-up's bar)
            progress("cell grid", 0, self.N)
        for i in range(self.N):
            cell_insert(&self.grid, &self.particles[i], i)
        # renumbered before the first predictions, so that their scans read
        # memory in cell order (the renumbering depends on the cells alone)
        self.reorder()
        if self.use_nl:
            for i in range(self.N):
                self._build_list(i, True)
        for i in range(self.N):
            self._predict_full(i)
            if progress is not None and (i & 0xFFFF) == 0:
                progress("first predictions", i, self.N)
        self._build_calendar()

    def _set_rough(self, CollisionRule rule, spins):
        """Spins and inertia factors if ``rule`` keeps spins (a RoughRule,
        attached to the scene's species): ``spins`` the initial angular
        velocities in the user's order (None: zero)."""
        self.has_spin = isinstance(rule, RoughRule) and bool(getattr(rule, "needs_spin", False))
        self.spins = NULL
        self.inertia = NULL
        self._spins = None
        self._inertia = None
        if not self.has_spin:
            if spins is not None:
                raise ValueError("spins: given, but the collision rule keeps no spins (not a RoughRule)")
            return
        self.rough = <RoughRule>rule
        q = np.asarray(rule.inertia, dtype=np.float64).reshape(-1)
        if q.shape[0] == 1:
            q = np.full(self.S, q[0])
        if q.shape[0] < self.S:
            raise ValueError(f"inertia: {q.shape[0]} values for {self.S} species")
        self._inertia = np.ascontiguousarray(q[:self.S])
        self.inertia = <double*>cnp.PyArray_DATA(self._inertia)
        self._spins = np.zeros((self.N, 3), dtype=np.float64)
        self.spins = <double*>cnp.PyArray_DATA(self._spins)
        if spins is not None:
            self.set_spins(spins)
        self.rough_inline = type(rule) is RoughRule
        self.rough_normal = self.rough.normal
        self.rough_normal_py = self.rough.normal_python
        self.rough_tangential = self.rough.tangential
        self.rough_law_py = self.rough.tangential_python
        self.rough_constant = None
        self.rough_walton = None
        self.rough_law = ROUGH_ANY_LAW
        if type(self.rough_tangential) is ConstantTangential:
            self.rough_law = ROUGH_CONSTANT
            self.rough_constant = <ConstantTangential>self.rough_tangential
        elif type(self.rough_tangential) is WaltonFriction:
            self.rough_law = ROUGH_WALTON
            self.rough_walton = <WaltonFriction>self.rough_tangential
        # (a ConstantRestitution's coefficients were range-checked when made)
        self.rough_constant_normal = type(self.rough_normal) is ConstantRestitution
        if self.rough_constant_normal:
            S = self.S
            self._rough_restitution = np.ascontiguousarray(np.concatenate(
                [np.asarray(rule.normal.pair, dtype=np.float64)[:S, :S].reshape(-1),
                 np.asarray(rule.normal.wall, dtype=np.float64)[:S],
                 np.asarray(rule.normal.base, dtype=np.float64)[:S]]))
            self.rough_restitution = <double*>cnp.PyArray_DATA(self._rough_restitution)
        self._rough_tables()

    def _rough_tables(self):
        """The rough impact's per-species factors (m_t, m_n / m_t, r / I,
        I / 2 of pairs and at boundaries), computed by the very expressions
        RoughRule.c_pair / c_boundary evaluate per impact, so a table's
        impact is theirs bit for bit; none (rough_tables false) unless every
        particle has its species' mass and radius."""
        cdef int a, b, ns
        cdef double ma, mb, qa, qb, mt, r
        cdef double[::1] t
        self.rough_tables = False
        if not self.has_spin:
            return
        ns = self.S
        radii = self._radius_of_class[self._record_halves()[:, 30]]
        rsp = np.zeros(ns, dtype=np.float64)
        sp = self._species
        if self.N and (sp.min() < 0 or sp.max() >= ns):
            return
        if self.N:
            rsp[sp[::-1]] = radii[::-1]        # (the first particle of each species)
        if not (self.mass_by_species and np.array_equal(rsp[sp], radii)):
            return
        self._rough_table = np.zeros(2 * ns * ns + 4 * ns, dtype=np.float64)
        t = self._rough_table
        self.rough_ns = ns
        self.rough_pair_mt = &t[0]
        self.rough_pair_ratio = &t[ns * ns]
        self.rough_bound_mt = &t[2 * ns * ns]
        self.rough_bound_ratio = &t[2 * ns * ns + ns]
        self.rough_spin = &t[2 * ns * ns + 2 * ns]
        self.rough_half_inertia = &t[2 * ns * ns + 3 * ns]
        for a in range(ns):
            ma = self.species_mass[a]
            qa = self.inertia[a]
            for b in range(ns):
                mb = self.species_mass[b]
                qb = self.inertia[b]
                mt = pair_tangential_mass(ma, mb, qa, qb)
                self.rough_pair_mt[a * ns + b] = mt
                self.rough_pair_ratio[a * ns + b] = (ma * mb / (ma + mb)) / mt
            mt = boundary_tangential_mass(ma, qa)
            self.rough_bound_mt[a] = mt
            self.rough_bound_ratio[a] = ma / mt
            r = rsp[a]
            self.rough_spin[a] = spin_factor(ma, r, qa)
            self.rough_half_inertia[a] = 0.5 * qa * ma * r * r
        self.rough_tables = True

    def set_spins(self, spins):
        """Set the angular velocities ((N, 3), the user's particle order)."""
        if not self.has_spin:
            raise ValueError("spins: the collision rule keeps no spins (not a RoughRule)")
        w = np.asarray(spins, dtype=np.float64)
        if w.shape != (self.N, 3):
            raise ValueError(f"spins: shape {w.shape}, expected ({self.N}, 3)")
        self._spins[...] = w[self._user_index]

    def spin_array(self):
        """(N, 3) angular velocities in the user's particle order (a copy;
        None if the scene keeps no spins).  They change only at impacts."""
        if not self.has_spin:
            return None
        out = np.empty((self.N, 3))
        out[self._user_index] = self._spins
        return out

    def inertia_factors(self):
        """q per species (I = q m r^2), None if the scene keeps no spins."""
        return None if not self.has_spin else np.array(self._inertia)

    def _check_ledger_rows(self, int n_rows):
        """Each boundary's ledger row must be its kind's (1 wall, 2 base) or
        one of the rows from N_KINDS on that the engine was given."""
        if n_rows < N_KINDS:
            raise ValueError(f"n_ledger_rows = {n_rows}: at least {N_KINDS} (the fixed rows "
                             "pair, wall, base, wall_stabiliser, base_stabiliser)")
        for b in self.bounds:
            row = (<Boundary>b).ledger_row
            if not (row == KIND_WALL or row == KIND_BASE or N_KINDS <= row < n_rows):
                raise ValueError(f"{type(b).__name__}.ledger_row = {row}: 1 (wall), 2 (base) or a "
                                 f"row of its own, {N_KINDS} to {n_rows - 1} (n_ledger_rows = {n_rows})")

    @property
    def n_ledger_rows(self):
        """Rows of the ledger: the N_KINDS fixed ones, then the boundaries' own."""
        return self.ledger.n_rows

    @property
    def bitwalk(self):
        """Whether the walks read the cells' occupancy bits (a closed container
        of at most 62 cells along x and y, with cells)."""
        return bool(self.grid.bitwalk)

    @property
    def cell_span(self):
        """The z layers a cell record may take (above cells_n[2]: hashed)."""
        return self.grid.span[2]

    @property
    def cell_hashed(self):
        """Whether z layers are hashed onto the head array's (an open top)."""
        return bool(self.grid.hashed)

    def cell_occupancy(self):
        """The number of particles in each occupied true cell (cell
        coordinates, hashed layers apart), as an array."""
        cc = np.asarray(self._records["cc"], dtype=np.int64).reshape(self.N, 3)
        key = cc[:, 0] + (1 << 16) * (cc[:, 1] + (1 << 16) * cc[:, 2])
        return np.unique(key, return_counts=True)[1]

    @property
    def axis_cache(self):
        """Whether each axis's next crossing is kept (cells under gravity)."""
        return bool(self.grid.axis_cache)

    @property
    def rec_in_ev(self):
        """Whether the cell records live in the Ev records (cells, no gravity)."""
        return bool(self.grid.records_in_events)

    @property
    def shell(self):
        """The neighbour lists' shell (0: cells)."""
        return self.lists.shell

    @property
    def K(self):
        """Entries each neighbour-list row can hold."""
        return self.lists.capacity

    def _build_tables(self):
        """The walks' per-axis neighbour tables (_tables.axis_tables)."""
        cdef AxisList* base
        cdef int k
        n = (self.grid.n[0], self.grid.n[1], self.grid.n[2])
        t, stride, first = axis_tables(n, (self.grid.periodic[0], self.grid.periodic[1],
                                           self.grid.periodic[2]), self.grid.span[2])
        self._axis_tables = t
        base = <AxisList*>cnp.PyArray_DATA(self._axis_tables)
        for k in range(3):
            self.grid.stride[k] = stride[k]
            self.grid.axis_tables[k] = base + 3 * <int>first[k]

    def _build_occupancy_tables(self, bint lists):
        """The occupancy bitmaps of a closed container's walks (bitwalk):
        each row of cells along x (and, for crossings along x, along y) is
        one 64-bit word with a zero bit and a zero row of padding on every
        side, so a walk gathers its 27 (or a crossing's 9) cells' bits from
        9 (or 3) words, shifts and masks, and visits only occupied cells, in
        the order of the table walk.  A dilute gas's cells are mostly empty
        (the vibrated bed: 2.3 candidates per event from 15 cells)."""
        cdef int nx = self.grid.n[0], ny = self.grid.n[1], nz = self.grid.n[2], dx, dy, dz
        self.grid.bitwalk = self._bitwalk_possible(lists)
        self.grid.row_stride_x = ny + 2
        self.grid.row_stride_y = nx + 2
        if self.grid.bitwalk:
            self._occupancy_x = aligned((nz + 2) * (ny + 2), np.uint64)
            self._occupancy_y = aligned((nz + 2) * (nx + 2), np.uint64)
        else:
            self._occupancy_x = np.zeros(1, dtype=np.uint64)
            self._occupancy_y = np.zeros(1, dtype=np.uint64)
        self.grid.occupancy_x = <uint64_t*>cnp.PyArray_DATA(self._occupancy_x)
        self.grid.occupancy_y = <uint64_t*>cnp.PyArray_DATA(self._occupancy_y)
        # the new layer at coordinate L along axis k: rows along y at x = L
        # (k = 0), along x at y = L (k = 1), along x at z = L (k = 2)
        cdef CellGrid* g = &self.grid
        cdef int k
        # per crossed axis: bitmap, its step per layer coordinate, the axis
        # picking the rows and its row step, the step between the three rows,
        # the axis of the rows' bits
        layers = ((1, 2, g.row_stride_y, g.row_stride_y, 1),
                  (1, 2, g.row_stride_x, g.row_stride_x, 0),
                  (g.row_stride_x, 1, 1, 1, 0))
        for k in range(3):
            g.layer_step[k], g.layer_row_axis[k], g.layer_row_step[k], g.layer_stride[k], \
                g.layer_bit_axis[k] = layers[k]
        g.layer_rows[0] = g.occupancy_y
        g.layer_rows[1] = g.occupancy_x
        g.layer_rows[2] = g.occupancy_x
        for dz in range(3):
            for dy in range(3):
                for dx in range(3):
                    self.grid.walk_offsets[9 * dz + 3 * dy + dx] = (dx - 1) + nx * ((dy - 1) + ny * (dz - 1))
        for dz in range(3):         # bit 3 a + b: a along the slower axis, b the faster
            for dy in range(3):
                self.grid.layer_offsets[0][3 * dz + dy] = nx * ((dy - 1) + ny * (dz - 1))     # x: (z, y)
                self.grid.layer_offsets[1][3 * dz + dy] = (dy - 1) + nx * ny * (dz - 1)       # y: (z, x)
                self.grid.layer_offsets[2][3 * dz + dy] = (dy - 1) + nx * (dz - 1)            # z: (y, x)

    def _build_occupancy(self):
        """Both bitmaps from the cell heads (after a restore or renumbering)."""
        if not self.grid.bitwalk:
            return
        bx, by = occupancy_bitmaps(self._head, (self.grid.n[0], self.grid.n[1], self.grid.n[2]))
        self._occupancy_x[...] = bx
        self._occupancy_y[...] = by

    def cell_coordinates(self):
        """Each particle's cell coordinates (true layers along a hashed z),
        (N, 3) in the user's order."""
        cc = np.asarray(self._records["cc"], dtype=np.int64).reshape(self.N, 3)
        out = np.empty_like(cc)
        out[self._user_index] = cc
        return out

    def walk_members(self, int user_i):
        """The particles (user indices, walk order) of the 27-cell walk
        around particle ``user_i``: the candidates of its predictions."""
        cdef CellWalk cw
        cdef Periodic periodic
        cdef int i, j, code
        periodic.unused = 0
        i = int(np.flatnonzero(self._user_index == user_i)[0])
        walk_around(&self.grid, &cw, i, periodic)
        out = []
        while True:
            j = walk_next(&self.grid, &cw, &code, periodic)
            if j < 0:
                return out
            out.append(self.user_index[j])

    def first_overlap(self, double tolerance):
        """The first pair (i, j), i < j in the user's order, closer than
        (1 - tolerance) times its contact distance (periodic axes wrapped), or
        None: each particle's 27-cell walk holds every sphere it can touch
        (cells no smaller than the largest diameter), so the set-up's check
        is linear in N."""
        cdef CellWalk cw
        cdef Periodic periodic
        cdef int i, j, code, bi = -1, bj = -1
        cdef double d2, s, dx, dy, dz
        cdef Particle* a
        cdef Particle* b
        periodic.unused = 0
        for i in range(self.N):
            a = &self.particles[i]
            walk_around(&self.grid, &cw, i, periodic)
            while True:
                j = walk_next(&self.grid, &cw, &code, periodic)
                if j < 0:
                    break
                if j == i:
                    continue
                b = &self.particles[j]
                dx = b.p[0] + self.grid.image_shift[code][0] - a.p[0]
                dy = b.p[1] + self.grid.image_shift[code][1] - a.p[1]
                dz = b.p[2] + self.grid.image_shift[code][2] - a.p[2]
                d2 = dx * dx + dy * dy + dz * dz
                s = (self.radius_of_class[a.radius_class] + self.radius_of_class[b.radius_class]) \
                    * (1.0 - tolerance)
                if d2 < s * s:
                    ui, uj = sorted((self.user_index[i], self.user_index[j]))
                    if bi < 0 or (ui, uj) < (bi, bj):
                        bi, bj = ui, uj
        return None if bi < 0 else (bi, bj)

    def check_occupancy(self):
        """Whether the occupancy bitmaps agree with the cell lists (tests)."""
        if not self.grid.bitwalk:
            return True
        bx, by = self._occupancy_x.copy(), self._occupancy_y.copy()
        self._build_occupancy()
        ok = np.array_equal(bx, self._occupancy_x) and np.array_equal(by, self._occupancy_y)
        self._occupancy_x[...] = bx
        self._occupancy_y[...] = by
        return bool(ok)

    def _boundary_masks(self, double rmax):
        """Per cell, the bit mask of the boundaries a sphere (radius <= rmax)
        whose centre is in the cell may touch, from each boundary's
        ``may_touch`` (cells padded by 1 %, the outer layers of a non-periodic
        axis reaching to infinity).  A sphere in a cell without a boundary's
        bit must cross a cell face before it can touch that boundary, so its
        contact is predicted only then (`_cross_cell`).  Off (every bit set)
        with neighbour lists (a particle strays from its cell between list
        builds) and with more than 8 boundaries (one byte per cell)."""
        ncells = self.grid.n[0] * self.grid.n[1] * self.grid.n[2]
        self.cull_boundaries = (not self.use_nl) and 0 < self.n_bounds <= 8 and ncells > 1
        if not self.cull_boundaries:
            return np.full(max(1, ncells), 255, dtype=np.uint8)
        cdef CellGrid* g = &self.grid
        return boundary_masks(self.bounds, (g.lo[0], g.lo[1], g.lo[2]), (g.size[0], g.size[1], g.size[2]),
                              (g.n[0], g.n[1], g.n[2]), (g.periodic[0], g.periodic[1], g.periodic[2]), rmax,
                              g.hashed)

    def set_bitwalk(self, bint on):
        """Walk the cells by their occupancy bits (the default where
        possible) or by the neighbour tables (tests: both give the same
        walks in the same order, so the same trajectory bit for bit)."""
        if on and not self._bitwalk_possible(self.use_nl):
            raise ValueError("bitwalk: only for a closed container (no periodic axis) of at most "
                             "62 cells along x and along y, without neighbour lists")
        if on and not self.grid.bitwalk:
            self._build_occupancy_tables(self.use_nl)
            self._build_occupancy()
        self.grid.bitwalk = on

    @property
    def prefetch_candidates(self):
        """Whether a pair event requests both partners' listed neighbours as
        soon as it is popped (neighbour lists only; on from
        PREFETCH_MIN_N_CANDIDATES spheres)."""
        return bool(self.prefetch_listed_on)

    @prefetch_candidates.setter
    def prefetch_candidates(self, bint on):
        if on and not self.use_nl:
            raise ValueError("prefetch_candidates = True: only with neighbour lists "
                             "(this engine uses cells)")
        self.prefetch_listed_on = on

    def _bitwalk_possible(self, bint lists):
        """A closed container of at most 62 cells along x and y, without
        neighbour lists (their builds walk with image codes), nor a hashed z
        axis (the bitmaps' padding rows stand for the layers beyond the grid)."""
        return (not self.grid.any_periodic) and (not lists) and self.grid.n[0] + 2 <= 64 \
            and self.grid.n[1] + 2 <= 64 and not self.grid.hashed

    def _record_words(self):
        """The particle records as (N, 16) 32-bit words (a view): word 14 is
        the low half of the collision count (Particle.count_low), word 15 holds the
        radius class and the species (see _record_halves)."""
        return self._particles.view(np.uint32).reshape(self.N, 16)

    def _record_halves(self):
        """The particle records as (N, 32) 16-bit words (a view): word 30 is
        the radius class (Particle.radius_class), word 31 the species (Particle.species)."""
        return self._particles.view(np.uint16).reshape(self.N, 32)

    def _set_radii(self, radii):
        """Every particle's radius class and the classes' radii (each
        distinct radius a class: one for a monodisperse scene)."""
        rtab, rc = np.unique(radii, return_inverse=True)
        if rtab.size > 65536:
            raise ValueError(f"radii: {rtab.size} distinct radii; at most 65 536 are allowed")
        self._radius_of_class = np.ascontiguousarray(rtab if rtab.size else np.zeros(1), dtype=np.float64)
        self.radius_of_class = <double*>cnp.PyArray_DATA(self._radius_of_class)
        self.pair_search.radius_of_class = self.radius_of_class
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
        in its record, the high ones in count_high."""
        counts = np.asarray(counts, dtype=np.int64)
        self._record_words()[:, 14] = (counts & 0xFFFFFFFF).astype(np.uint32)
        self._count_high[...] = (counts >> 32).astype(np.uint32)

    def _counts(self):
        """(N,) every particle's collision count, internal order."""
        low = self._record_words()[:, 14].astype(np.int64)
        return (self._count_high.astype(np.int64) << 32) | low

    def _centres(self):
        """Debug: the rebuilds' centre records, (N, 4) single precision:
        the list centre (as in the event records) and the radius rounded up."""
        return np.array(self._centre_records, copy=True)

    def _radii_internal(self):
        """(N,) every particle's radius, internal order."""
        return self._radius_of_class[self._record_halves()[:, 30]]

    def set_boundary_culling(self, bint on):
        """Switch the per-cell culling of boundary predictions on (the
        default) or off, and predict every particle again (diagnostics and
        tests: the two must give the same events, to rounding)."""
        cdef int i
        if on:
            rmax = float(np.max(self._radius_of_class)) if self.N else 0.0
            self._boundary_near = self._boundary_masks(rmax)
        else:
            self._boundary_near = np.full(self._boundary_near.shape[0], 255, dtype=np.uint8)
            self.cull_boundaries = False
        self.boundary_near = <unsigned char*>cnp.PyArray_DATA(self._boundary_near)
        for i in range(self.N):
            self._predict_full(i)

    def boundary_mask(self):
        """The per-cell boundary bit masks (a copy; cell index
        cx + nx (cy + ny cz))."""
        return np.array(self._boundary_near, copy=True)

    # -------------------------------------------------------------- calendar
    def _calendar_from_events(self):
        """The winner tree that the particles' candidate events define (new
        arrays: the nodes above the leaves, and the leaves' keys)."""
        return winner_tree(self._events, self.calendar.first_leaf, self.calendar.depth)

    def _build_calendar(self):
        """The whole winner tree from the candidate events: a pure function of
        the keys, so a restored or renumbered state gets exactly the tree it
        had."""
        H, LF = self._calendar_from_events()
        self._calendar_nodes[...] = H
        self._leaf_keys[...] = LF

    cdef inline void _schedule(self, int i) noexcept:
        """Key i's calendar leaf by its earliest candidate event."""
        cdef double key = self.events[i].pt
        if self.events[i].bt < key:
            key = self.events[i].bt
        if self.events[i].ct < key:
            key = self.events[i].ct
        calendar_set(&self.calendar, i, key)

    # ---------------------------------------------------------------- motion
    cdef inline void _advance(self, int i, double T) noexcept:
        cdef Particle* q = &self.particles[i]
        cdef double dt = T - q.t
        if dt != 0.0:
            if self.has_gravity:
                q.p[0] += (q.v[0] + 0.5 * self.gravity[0] * dt) * dt
                q.p[1] += (q.v[1] + 0.5 * self.gravity[1] * dt) * dt
                q.p[2] += (q.v[2] + 0.5 * self.gravity[2] * dt) * dt
                q.v[0] += self.gravity[0] * dt
                q.v[1] += self.gravity[1] * dt
                q.v[2] += self.gravity[2] * dt
            else:
                q.p[0] += q.v[0] * dt
                q.p[1] += q.v[1] * dt
                q.p[2] += q.v[2] * dt
        q.t = T

    def _alloc_cell_records(self):
        """The cell records: in the Ev records' list-centre place with cells
        and without gravity, else 16 bytes each apart, or 64 with the axes'
        crossings under gravity (axis_cache).  (After the Ev records.)"""
        self.grid.records_in_events = not self.grid.axis_cache and not self.use_nl
        if self.grid.axis_cache:
            self._records = aligned(self.N, CELLREC_AXIS_DTYPE)
            self._records["ct"] = INFINITY
            self._records["cd"] = -1
            self.grid.record_shift = 6
        elif self.grid.records_in_events:
            self._records = self._events.view(CELLREC_IN_EV_DTYPE)     # (a view: its fields at an offset)
            self.grid.records = <CellRec*>(<char*>&self.events[0].x0[0])     # (CELLREC_IN_EV_OFFSET)
            self.grid.record_shift = 6
            return
        else:
            self._records = aligned(self.N, CELLREC_DTYPE)
            self.grid.record_shift = 4
        self.grid.records = <CellRec*>cnp.PyArray_DATA(self._records)

    # ------------------------------------------------------------ prediction
    cdef inline int _scan_cells(self, int i, AxisList* X, AxisList* Y, AxisList* Z, double* best,
                         int* partner, double* best2, int* partner2) noexcept:
        """Earliest two pair collisions of i with the particles of the cells
        X x Y x Z: gather the candidates (with their image codes), then
        evaluate them in blocks (see _pairs.fold_candidates).  Returns whether any cell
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
        walk_start(&self.grid, &cw, X, Y, Z, mode)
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
        walk_bits(&self.grid, &cw, mask, base, OFF)
        if self.layout == LAYOUT_BED:
            self._scan_walk(i, &cw, best, partner, best2, partner2, bed)
        else:
            self._scan_walk(i, &cw, best, partner, best2, partner2, closed)

    cdef inline void _fold(self, int i, const int* L, int m, double* best, int* partner,
                           double* best2, int* partner2, Layout mode) noexcept:
        """Fold the candidates L[0..m) into i's two earliest pair collisions."""
        fold_candidates(&self.pair_search, i, L, m, best, partner, best2, partner2, mode)

    cdef inline void _set_centre(self, int i) noexcept:
        """i's list centre at its position."""
        set_centre(&self.lists, &self.events[i], &self.particles[i], i, self.grid.lo,
                   self.radius_of_class[self.particles[i].radius_class])

    cdef inline void _scan_walk(self, int i, CellWalk* cw, double* best, int* partner,
                                double* best2, int* partner2, Layout mode) noexcept:
        """Fold the particles of a started walk (but i) into i's two earliest
        pair collisions, in blocks of 64 (see _pairs.fold_candidates)."""
        cdef int L[64]
        cdef int j, code, m = 0
        while True:
            j = walk_next(&self.grid, cw, &code, mode)
            if j < 0:
                break
            prefetch(&self.particles[j])
            L[m] = (j << NL_SHIFT) | code
            m += (j != i)           # (i itself is overwritten: no branch)
            if m == 64:
                self._fold(i, L, m, best, partner, best2, partner2, mode)
                m = 0
        if m:
            self._fold(i, L, m, best, partner, best2, partner2, mode)

    cdef int _predict_boundaries(self, int i) except -1:
        cdef Particle* q = &self.particles[i]
        cdef double best = INFINITY, tc
        cdef int k, re, best_k = -1, best_re = 0
        cdef Boundary b
        cdef unsigned int near = 0xFF       # (more than 8 boundaries: no culling)
        if self.cull_boundaries:
            near = self.boundary_near[cell_record(&self.grid, i).ci]
        for k in range(self.n_bounds):
            if k < 8 and not ((near >> k) & 1):
                continue        # out of reach until i crosses into a cell where it is not
            b = <Boundary>self.boundary_ptr[k]
            re = 0
            if self.boundary_in_python[k]:
                tc = py_predict(b, q.t, q.p, q.v, self.radius_of_class[q.radius_class], &re)
            else:
                tc = b.c_predict(q.t, q.p, q.v, self.radius_of_class[q.radius_class], &re)
            if tc < best:
                best = tc
                best_k = k
                best_re = re
        self.events[i].bt = best
        self.events[i].bk = best_k
        self.events[i].bre = best_re
        return 0

    cdef inline double _pair_horizon(self, int i) noexcept:
        """The time from which i's pair candidates cannot matter: its
        boundary contact, which re-predicts it in full.  A re-check does not
        (it re-predicts the boundaries alone), so behind one the search has
        no horizon: a candidate dropped there would be lost."""
        return self.events[i].bt if not self.events[i].bre else INFINITY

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
            predict_escape(&self.lists, &self.particles[i], &self.events[i], self.grid.lo, self.gravity,
                           self.has_gravity)
            if self.events[i].ct < best:
                best = self.events[i].ct
            best2 = best
            self._scan_list(i, &best, &partner, &best2, &partner2)
        else:
            predict_crossing(&self.grid, &self.particles[i], &self.events[i], i, self.gravity)
            best2 = best
            if self.grid.bitwalk:
                mask = occupancy_mask27(&self.grid, i)
                if mask:
                    self._scan_bits(i, mask, cell_record(&self.grid, i).ci, self.grid.walk_offsets,
                                    &best, &partner, &best2, &partner2)
            else:
                self._scan_cells(i, axis_neighbours(&self.grid, 0, cell_record(&self.grid, i).cc[0], 0),
                                 axis_neighbours(&self.grid, 1, cell_record(&self.grid, i).cc[1], 0),
                                 axis_neighbours(&self.grid, 2, cell_record(&self.grid, i).cc[2], 0),
                                 &best, &partner, &best2, &partner2)
        self._store_pairs(i, best, partner, best2, partner2)
        return 0

    cdef inline void _store_pairs(self, int i, double best, int partner, double best2,
                                  int partner2) noexcept:
        """Keep i's two earliest pair collisions found, with the partners'
        collision counts (for invalidation), and reschedule i."""
        self.events[i].pt = best if partner >= 0 else INFINITY
        self.events[i].pj = partner
        self.events[i].pc = self.particles[partner].count_low if partner >= 0 else 0
        self.events[i].pt2 = best2 if partner2 >= 0 else INFINITY
        self.events[i].pj2 = partner2
        self.events[i].pc2 = self.particles[partner2].count_low if partner2 >= 0 else 0
        self._schedule(i)

    cdef int _gather_pair(self, int i, int j, int* mi) noexcept:
        """At a pair collision in a large periodic box with cells, before
        the impact is computed (the walks read only the cells): walk both
        partners' 27 cells side by side (their link loads independent),
        gathering the candidates into gathered_i and gathered_j and requesting each record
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
        walk_around(&self.grid, &cwi, i, periodic)
        walk_around(&self.grid, &cwj, j, periodic)
        mi[0] = -1
        while more_i or more_j:
            if more_i:
                a = walk_next(&self.grid, &cwi, &code, periodic)
                if a < 0:
                    more_i = 0
                else:
                    prefetch(&self.particles[a])
                    self.gathered_i[m] = (a << NL_SHIFT) | code
                    m += (a != i)           # (i itself is overwritten: no branch)
                    if m == GATHER_MAX:
                        return -1
            if more_j:
                a = walk_next(&self.grid, &cwj, &code, periodic)
                if a < 0:
                    more_j = 0
                else:
                    prefetch(&self.particles[a])
                    self.gathered_j[n] = (a << NL_SHIFT) | code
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
        predict_crossing(&self.grid, &self.particles[i], &self.events[i], i, self.gravity)
        best2 = best
        while k < m:
            c = m - k if m - k < 64 else 64
            self._fold(i, L + k, c, &best, &partner, &best2, &partner2, periodic)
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
        cdef int kk = min(self.lists.capacity, W - 1)
        new = aligned((self.N, W), np.int32, -1)
        new[:, 0] = 0
        if self.lists.row_words > 0:
            new[:, :kk + 1] = self._list_rows[:, :kk + 1]
        self._list_rows = new
        self.lists.rows = <int*>cnp.PyArray_DATA(self._list_rows)
        self.lists.row_words = W
        self.lists.capacity = W - 1

    cdef inline void _wrap(self, int i) noexcept:
        cdef int k
        cdef double f
        for k in range(3):
            if self.grid.periodic[k]:
                f = floor(self.particles[i].p[k] / self.grid.box[k])
                if f != 0.0:
                    self.particles[i].p[k] -= f * self.grid.box[k]

    cdef inline void _prefetch_hint_partner(self) noexcept:
        """Mid-event, large scenes: the runner-up's candidate events have
        arrived (they were requested at the event's start); start loading what
        its pair collision would read first: the partner's records and list."""
        cdef int h = self.runner_up, j
        cdef Ev* e = &self.events[h]
        if e.pt <= e.bt and e.pt <= e.ct:
            j = e.pj
            prefetch(&self.particles[j])
            prefetch(&self.events[j])
            if self.use_nl:
                prefetch_row(&self.lists, j)
                if self.prefetch_listed_on:
                    prefetch_listed(&self.lists, self.particles, h)
            else:
                prefetch(&cell_record(&self.grid, j).cc[0])

    cdef inline void _add_entry(self, int i, int entry) noexcept:
        cdef int n = self.lists.rows[i * self.lists.row_words]
        if n >= self.lists.capacity:
            self._set_capacity(self.lists.capacity + max(4, self.lists.capacity // 4))
        self.lists.rows[i * self.lists.row_words + 1 + n] = entry
        self.lists.rows[i * self.lists.row_words] = n + 1

    cdef void _build_list(self, int i, bint only_higher) noexcept:
        """Find the partners of i's list centre in the cells around it within
        the lists' reach and enter the pair in both lists (at start-up only
        pairs j > i)."""
        cdef int j, code, k
        cdef Centre* ci = &self.lists.centres[i]
        cdef Centre* cj
        cdef double dx, dy, dz, reach, ri = ci.r
        cdef double x[3]
        cdef double extent[3]
        cdef CellWalk cw
        cdef Periodic codes     # (the tables' codes: CENTRE throughout in a closed container)
        codes.unused = 0
        for k in range(3):
            x[k] = ci.x[k]
            extent[k] = self.grid.span[k] * self.grid.size[k]
        walk_near(&self.grid, &cw, i, x, walk_reach(&self.lists, ci, extent), codes)
        while True:
            j = walk_next(&self.grid, &cw, &code, codes)
            if j < 0:
                break
            if j != i and (not only_higher or j > i):
                cj = &self.lists.centres[j]          # (in double: exact differences)
                dx = <double>ci.x[0] - <double>cj.x[0] - self.grid.image_shift[code][0]
                dy = <double>ci.x[1] - <double>cj.x[1] - self.grid.image_shift[code][1]
                dz = <double>ci.x[2] - <double>cj.x[2] - self.grid.image_shift[code][2]
                reach = ri + <double>cj.r + self.lists.shell
                if dx * dx + dy * dy + dz * dz < reach * reach:
                    self._add_entry(i, (j << NL_SHIFT) | code)
                    self._add_entry(j, (i << NL_SHIFT) | (26 - code))

    cdef int _rebuild(self, int i, double T) except -1:
        """Particle i has moved shell/2 from its list centre: recentre it."""
        cdef int k
        cdef int* row = &self.lists.rows[i * self.lists.row_words]
        self._advance(i, T)
        self._wrap(i)
        for k in range(1, row[0] + 1):
            remove_entry(&self.lists, row[k] >> NL_SHIFT, i)
        row[0] = 0
        cell_unlink(&self.grid, i)
        self._set_centre(i)
        cell_insert(&self.grid, &self.particles[i], i)
        self._build_list(i, False)
        self.n_list_builds += 1
        self._predict_full(i)
        return 0

    cdef void _scan_list(self, int i, double* best, int* partner, double* best2,
                         int* partner2) noexcept:
        """Earliest two pair collisions of i with its listed neighbours: the
        list row is evaluated in place, 64 entries at a time."""
        cdef int* row = &self.lists.rows[i * self.lists.row_words]
        cdef int n = row[0], k, m, start = 0
        cdef Periodic codes     # (the entries carry their codes)
        codes.unused = 0
        row += 1                # (the entries follow the count)
        if self.prefetch_next and i != self.prefetched_a and i != self.prefetched_b:
            # large scenes: start loading every candidate's record first
            # (unless the event's start has requested them)
            for k in range(n):
                prefetch(&self.particles[row[k] >> NL_SHIFT])
        while start < n:
            m = n - start
            if m > 64:
                m = 64
            self._fold(i, row + start, m, best, partner, best2, partner2, codes)
            start += m

    cdef int _collide_pair(self, int i, int j, double T) except -1:
        """The pair collision of i and j at T (Eq. (1)), booked in the ledger;
        both are predicted again."""
        cdef Particle* a = &self.particles[i]
        cdef Particle* b = &self.particles[j]
        cdef double n[3]
        cdef double u, c, mi, mj, e0i, e0j, e1i, e1j
        cdef int si, sj, gi = -1, gj = -1, status = ST_OK
        cdef bint slow
        # large periodic boxes with cells: walk both partners' cells first, so
        # that their candidates' records load while the impact is computed
        if (self.prefetch_next and not self.use_nl and not self.grid.bitwalk
                and self.layout == LAYOUT_PERIODIC):
            gj = self._gather_pair(i, j, &gi)
        # (a partner whose previous event was at this instant: a simultaneous
        # contact, resolved along the normal only, see _rough_pair)
        cdef bint simultaneous = a.t == T or b.t == T
        self._advance(i, T)
        self._advance(j, T)
        pair_normal(n, a.p, b.p, self.grid.periodic, self.grid.box)
        u = normal_approach(a.v, b.v, n)
        si = a.species
        sj = b.species
        if self.mass_by_species:
            mi = self.species_mass[si]
            mj = self.species_mass[sj]
        else:
            mi = self.mass[i]
            mj = self.mass[j]
        e0i = speed2(a.v)
        e0j = speed2(b.v)
        slow = is_slow(u, e0i + e0j)
        if u > 0.0:
            if expect(self.has_spin, 0) and not simultaneous:
                c = self._rough_pair(i, j, si, sj, n, u, mi, mj, T)
            else:
                c = call_restitution(self.rule, self.rule_py, KIND_PAIR, self.user_index[i],
                                     self.user_index[j], si, sj, u, T)
                pair_impulse(a.v, b.v, n, mi, mj, c, u)
            if expect(slow, 0) and c < 1.0:
                status = ST_INELASTIC          # (the impact is still made)
            if expect(slow, 0) or expect(c < C_PART, 0):
                part(a.v, b.v, n, mj / (mi + mj), mi / (mi + mj), e0i + e0j)
            e1i = speed2(a.v)
            e1j = speed2(b.v)
            ledger_book(&self.ledger, KIND_PAIR, si, sj, 0.5 * mi * (e1i - e0i))
            ledger_book(&self.ledger, KIND_PAIR, sj, si, 0.5 * mj * (e1j - e0j))
            self.n_pair += 1
        else:
            self.n_graze += 1
            if slow:
                part(a.v, b.v, n, mj / (mi + mj), mi / (mi + mj), e0i + e0j)
                e1i = speed2(a.v)
                e1j = speed2(b.v)
                # (a graze is no impact: its few ulps of energy are booked uncounted)
                ledger_add_energy(&self.ledger, KIND_PAIR, si, sj, 0.5 * mi * (e1i - e0i))
                ledger_add_energy(&self.ledger, KIND_PAIR, sj, si, 0.5 * mj * (e1j - e0j))
        self._count_collision(i)
        self._count_collision(j)
        if gj >= 0:
            self._predict_gathered(i, self.gathered_i, gi)
        else:
            self._predict_full(i)
        if self.prefetch_next and self.runner_up >= 0:
            self._prefetch_hint_partner()
        if gj >= 0:
            self._predict_gathered(j, self.gathered_j, gj)
        else:
            self._predict_full(j)
        return status

    cdef inline double _rough_pair(self, int i, int j, int si, int sj, const double* n, double u, double mi,
                            double mj, double T) except? -2.0:
        """A rough pair impact approaching at u > 0 (RoughRule.c_pair's:
        Eq. (1), then the tangential impulse on velocities and spins), its
        rotational energy change booked; returns the normal restitution.

        Not for a simultaneous contact (a partner's previous event at the
        same instant): the loop resolves contacts one after another, and a
        sphere touching two bodies at once (the base and the wall in their
        corner) would then be sent from one into the other by the tangential
        impulses, which couple the two normals, at zero time without end (a
        fixed point of the two impacts' map, the moving base feeding it);
        such a contact takes the normal impulse only (the smooth impact:
        normal impulses along orthogonal normals commute, and the sphere
        leaves both)."""
        cdef Particle* a = &self.particles[i]
        cdef Particle* b = &self.particles[j]
        cdef double* wa = &self.spins[3 * i]
        cdef double* wb = &self.spins[3 * j]
        cdef double ra = self.radius_of_class[a.radius_class], rb = self.radius_of_class[b.radius_class]
        cdef double w0a = speed2(wa), w0b = speed2(wb), c, s, mt, ratio, sa, sb, ha, hb
        cdef double gt[3]
        cdef int ui = self.user_index[i], uj = self.user_index[j], k
        if not self.rough_inline:
            c = self.rough.c_pair(ui, uj, si, sj, a.v, b.v, wa, wb, n, mi, mj, ra, rb, T)
            ha = 0.5 * self.inertia[si] * mi * ra * ra
            hb = 0.5 * self.inertia[sj] * mj * rb * rb
        else:
            if self.rough_constant_normal:
                c = self._constant_restitution(KIND_PAIR, si, sj)
            else:
                c = call_restitution(self.rough_normal, self.rough_normal_py, KIND_PAIR, ui, uj, si, sj, u, T)
            pair_impulse(a.v, b.v, n, mi, mj, c, u)
            # g_t is unchanged by the normal impulse (it acts along n only)
            s = pair_slip(gt, a.v, b.v, wa, wb, n, ra, rb)
            if self.rough_tables:
                k = si * self.rough_ns + sj
                mt = self.rough_pair_mt[k]
                ratio = self.rough_pair_ratio[k]
                sa = self.rough_spin[si]
                sb = self.rough_spin[sj]
                ha = self.rough_half_inertia[si]
                hb = self.rough_half_inertia[sj]
            else:
                mt = pair_tangential_mass(mi, mj, self.inertia[si], self.inertia[sj])
                ratio = (mi * mj / (mi + mj)) / mt
                sa = spin_factor(mi, ra, self.inertia[si])
                sb = spin_factor(mj, rb, self.inertia[sj])
                ha = 0.5 * self.inertia[si] * mi * ra * ra
                hb = 0.5 * self.inertia[sj] * mj * rb * rb
            pair_tangential_kick(a.v, b.v, wa, wb, n, gt, mi, mj, sa, sb, mt,
                                 self._rough_beta(KIND_PAIR, ui, uj, si, sj, c, u, s, ratio))
        ledger_add_rotation(&self.ledger, KIND_PAIR, si, sj, ha * (speed2(wa) - w0a))
        ledger_add_rotation(&self.ledger, KIND_PAIR, sj, si, hb * (speed2(wb) - w0b))
        return c

    cdef inline double _constant_restitution(self, int kind, int si, int sj) noexcept:
        """ConstantRestitution.c_restitution from the engine's copy of its table."""
        if kind == KIND_PAIR:
            return self.rough_restitution[si * self.S + sj]
        if kind == KIND_WALL:
            return self.rough_restitution[self.S * self.S + si]
        return self.rough_restitution[self.S * self.S + self.S + si]

    cdef inline double _rough_beta(self, int kind, int ui, int uj, int si, int sj, double c, double u,
                                   double s, double ratio) except? -2.0:
        """The tangential restitution of a rough impact (the law's c_beta or
        beta; a shipped law's read here)."""
        if self.rough_law == ROUGH_CONSTANT:
            return self.rough_constant._beta[kind]
        if self.rough_law == ROUGH_WALTON:
            return walton_beta(self.rough_walton._mu[kind], self.rough_walton._beta0[kind], c, u, s, ratio)
        return call_beta(self.rough_tangential, self.rough_law_py, kind, ui, uj, si, sj, c, u, s, ratio)

    cdef inline double _rough_boundary(self, int i, int kind, int row, int si, const double* n, const double* vw,
                                double u, double mi, double T) except? -2.0:
        """A rough boundary impact approaching at u > 0 (RoughRule.c_boundary's:
        Eqs. (3)/(4), then the tangential impulse), its rotational energy
        change booked under ``row``; returns the normal restitution (not for
        a simultaneous contact: see _rough_pair)."""
        cdef Particle* q = &self.particles[i]
        cdef double* w = &self.spins[3 * i]
        cdef double r = self.radius_of_class[q.radius_class]
        cdef double w0 = speed2(w), c, s, mt, ratio, sw, h
        cdef double gt[3]
        cdef int ui = self.user_index[i]
        if not self.rough_inline:
            c = self.rough.c_boundary(kind, ui, si, q.v, w, vw, n, mi, r, T)
            h = 0.5 * self.inertia[si] * mi * r * r
        else:
            if self.rough_constant_normal:
                c = self._constant_restitution(kind, si, si)
            else:
                c = call_restitution(self.rough_normal, self.rough_normal_py, kind, ui, -1, si, si, u, T)
            boundary_reflect(q.v, n, c, u)
            s = boundary_slip(gt, q.v, vw, w, n, r)
            if self.rough_tables:
                mt = self.rough_bound_mt[si]
                ratio = self.rough_bound_ratio[si]
                sw = self.rough_spin[si]
                h = self.rough_half_inertia[si]
            else:
                mt = boundary_tangential_mass(mi, self.inertia[si])
                ratio = mi / mt
                sw = spin_factor(mi, r, self.inertia[si])
                h = 0.5 * self.inertia[si] * mi * r * r
            boundary_tangential_kick(q.v, w, n, gt, mi, sw, mt,
                                     self._rough_beta(kind, ui, -1, si, si, c, u, s, ratio))
        ledger_add_rotation(&self.ledger, row, si, si, h * (speed2(w) - w0))
        return c

    cdef inline void _count_collision(self, int i) noexcept:
        """One more collision of i (its count's low 32 bits in its record)."""
        self.particles[i].count_low += 1
        if self.particles[i].count_low == 0:
            self.count_high[i] += 1

    cdef int _collide_boundary(self, int i, int kb, double T) except -1:
        """The contact of i with boundary kb at T: Eqs. (3)/(4) with the
        boundary kind's restitution, or a stabiliser (Sec. II); the impact
        is booked under the boundary's ledger row, a stabiliser's under its
        own row (3 or 4)."""
        cdef Particle* q = &self.particles[i]
        cdef Boundary b = <Boundary>self.boundary_ptr[kb]
        cdef double n[3]
        cdef double vw[3]
        cdef double u, c, e0, e1, e2, ew, mi
        cdef int si = q.species, kind = b.kind, row = b.ledger_row, status = ST_OK
        cdef bint slow
        cdef bint simultaneous = q.t == T     # (see _rough_pair)
        self._advance(i, T)
        if self.boundary_in_python[kb]:
            py_contact(b, T, q.p, q.v, self.radius_of_class[q.radius_class], n, vw)
        else:
            b.c_contact(T, q.p, q.v, self.radius_of_class[q.radius_class], n, vw)
        u = normal_approach(q.v, vw, n)
        mi = self.species_mass[si] if self.mass_by_species else self.mass[i]
        e0 = speed2(q.v)
        ew = e0 + vw[0] * vw[0] + vw[1] * vw[1] + vw[2] * vw[2]
        slow = is_slow(u, ew)
        if kind == KIND_BASE and self.base_rest_speed > 0.0 and u < self.base_rest_speed:
            base_stabiliser(q.v, n, vw, u, self.base_rest_speed)
            e1 = speed2(q.v)
            ledger_book(&self.ledger, KIND_BASE_STABILISER, si, si, 0.5 * mi * (e1 - e0))
            self.n_base_stabiliser += 1
        elif u > 0.0:
            if expect(self.has_spin, 0) and not simultaneous:
                c = self._rough_boundary(i, kind, row, si, n, vw, u, mi, T)
            else:
                c = call_restitution(self.rule, self.rule_py, kind, self.user_index[i], -1, si, si, u, T)
                boundary_reflect(q.v, n, c, u)
            if expect(slow, 0) and c < 1.0 and not (kind == KIND_WALL and self.wall_speed > 0.0) \
                    and c >= C_PART:
                # a wall or base collapse with no stabiliser to end it: a
                # sphere sliding along an inelastic wall, or riding a base,
                # at an approach worn down to rounding (the impact is made)
                status = ST_INELASTIC
            if expect(slow, 0):
                part(q.v, vw, n, 1.0, 0.0, ew)
            e1 = speed2(q.v)
            ledger_book(&self.ledger, row, si, si, 0.5 * mi * (e1 - e0))
            if kind == KIND_WALL:
                self.n_wall += 1
                if self.wall_speed > 0.0 and wall_stabiliser(q.v, vw, n, self.wall_speed):
                    e2 = speed2(q.v)
                    ledger_book(&self.ledger, KIND_WALL_STABILISER, si, si, 0.5 * mi * (e2 - e1))
                    self.n_wall_stabiliser += 1
            else:
                self.n_base += 1
        else:
            self.n_graze += 1
            if slow:
                part(q.v, vw, n, 1.0, 0.0, ew)
                e1 = speed2(q.v)
                ledger_add_energy(&self.ledger, row, si, si, 0.5 * mi * (e1 - e0))   # (uncounted: no impact)
        self._count_collision(i)
        self._predict_full(i)
        return status

    cdef int _cross_cell(self, int i, double T) except -1:
        cdef AxisList* A[3]
        cdef int partner, partner2, old
        cdef double best, best2
        cdef int dirc = self.events[i].cd
        cdef int k = dirc >> 1
        cdef int up = dirc & 1
        cdef int c, kk, layer
        cdef bint found
        cdef uint64_t mask
        cdef unsigned int near_before = 0
        if self.cull_boundaries:
            near_before = self.boundary_near[cell_record(&self.grid, i).ci]
        self._advance(i, T)
        cell_unlink(&self.grid, i)
        old = cell_record(&self.grid, i).cc[k]
        c = old + (1 if up else -1)
        if c >= self.grid.span[k]:
            c = 0
            self.particles[i].p[k] -= self.grid.box[k]
        elif c < 0:
            c = self.grid.n[k] - 1
            self.particles[i].p[k] += self.grid.box[k]
        cell_record(&self.grid, i).cc[k] = c
        if self.grid.hashed and k == 2:
            cell_record(&self.grid, i).ci += (hash_layer(&self.grid, c) - hash_layer(&self.grid, old)) \
                * self.grid.stride[2]
        else:
            cell_record(&self.grid, i).ci += (c - old) * self.grid.stride[k]
        cell_link(&self.grid, i)
        self.n_cell += 1
        if self.cull_boundaries and (self.boundary_near[cell_record(&self.grid, i).ci] & ~near_before):
            self._predict_boundaries(i)     # a boundary has come within reach
        # only the layer of cells that has just become adjacent is new: merge
        # its particles into the two earliest candidates
        best, partner = self.events[i].pt, self.events[i].pj
        best2, partner2 = self.events[i].pt2, self.events[i].pj2
        if partner2 == PJ_UNKNOWN:
            # (after a promotion: the stored earliest is known, what follows
            # it is not, so only a candidate earlier than it may be kept)
            best2 = best
        if self.grid.bitwalk:
            layer = 2 * c - old         # (a closed axis: no wrap; outside the grid: padding)
            mask = occupancy_mask9(&self.grid, i, k, layer)
            found = mask != 0
            if found:
                self._scan_bits(i, mask, cell_record(&self.grid, i).ci + (c - old) * self.grid.stride[k],
                                &self.grid.layer_offsets[k][0], &best, &partner, &best2, &partner2)
        else:
            for kk in range(3):
                A[kk] = axis_neighbours(&self.grid, kk, cell_record(&self.grid, i).cc[kk], 0)
            A[k] = axis_neighbours(&self.grid, k, c, 2 if up else 1)
            found = A[k].n and self._scan_cells(i, A[0], A[1], A[2], &best, &partner, &best2,
                                                &partner2)
        if partner2 == PJ_UNKNOWN:
            best2 = INFINITY
        if found:
            if partner != self.events[i].pj or best != self.events[i].pt:
                if partner2 == self.events[i].pj and best2 == self.events[i].pt:
                    self.events[i].pc2 = self.events[i].pc        # the old earliest became second
                elif partner2 >= 0:
                    self.events[i].pc2 = self.particles[partner2].count_low
                self.events[i].pt = best
                self.events[i].pj = partner
                self.events[i].pc = self.particles[partner].count_low
            elif partner2 != self.events[i].pj2 or best2 != self.events[i].pt2:
                self.events[i].pc2 = self.particles[partner2].count_low
            self.events[i].pt2 = best2
            self.events[i].pj2 = partner2
        if self.grid.axis_cache:
            # the other axes' crossings are unchanged: same parabola
            axis_update(&self.grid, &self.particles[i], i, k, self.gravity[k])
            crossing_from_axes(&self.grid, &self.events[i], i)
        else:
            predict_crossing(&self.grid, &self.particles[i], &self.events[i], i, self.gravity)
        self._schedule(i)
        return 0

    cdef int _step(self) except -1:
        """Process the earliest event.  Returns a STATUS code."""
        cdef int i = self.calendar.nodes[0].particle
        cdef double T = self.calendar.nodes[0].key
        cdef int j, nxt
        # large scenes: start loading the next event's records (most likely
        # the runner-up) and this particle's path in the calendar while this
        # event is processed
        if self.prefetch_next:
            self.prefetched_a = self.prefetched_b = -1
            calendar_prefetch_path(&self.calendar, i)
            nxt = calendar_runner_up(&self.calendar)
            self.runner_up = nxt
            if nxt >= 0:
                prefetch(&self.events[nxt])
                prefetch(&self.particles[nxt])
                if self.use_nl:
                    prefetch_row(&self.lists, nxt)
                else:
                    prefetch(&cell_record(&self.grid, nxt).cc[0])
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
        self.ring[self.ring_pos] = i       # (internal: user_index[i] would be one more load)
        self.ring_pos = (self.ring_pos + 1) & (RING_SIZE - 1)
        if self.events[i].pt <= self.events[i].bt and self.events[i].pt <= self.events[i].ct:
            j = self.events[i].pj
            prefetch(&self.particles[j])
            if self.prefetch_next:
                # large scenes: everything the collision and both re-predictions read
                calendar_prefetch_path(&self.calendar, j)
                prefetch(&self.events[j])
                if not self.mass_by_species:
                    prefetch(&self.mass[i])
                    prefetch(&self.mass[j])
                prefetch(&self.user_index[i])     # (the user's indices, for the collision rule)
                prefetch(&self.user_index[j])
                if self.use_nl:
                    prefetch_row(&self.lists, j)
                    if self.prefetch_listed_on:
                        # i is re-predicted (after its collision, or at once
                        # if the event is stale): its row came with the hint
                        prefetch_listed(&self.lists, self.particles, i)
                        self.prefetched_a = i
                else:
                    prefetch(&cell_record(&self.grid, j).cc[0])
            elif self.use_nl:
                prefetch(&self.lists.rows[i * self.lists.row_words])      # the first line of both lists
                prefetch(&self.lists.rows[j * self.lists.row_words])
            if self.particles[j].count_low != self.events[i].pc:
                self.n_stale += 1
                j = self.events[i].pj2
                if j >= 0 and self.particles[j].count_low == self.events[i].pc2:
                    # the second candidate is still valid and no other can be earlier
                    self.events[i].pt = self.events[i].pt2
                    self.events[i].pj = j
                    self.events[i].pc = self.events[i].pc2
                    self.events[i].pt2 = INFINITY
                    self.events[i].pj2 = PJ_UNKNOWN     # (not -1: none, but not known)
                    self._schedule(i)
                elif j == -1:
                    # no other candidate before the horizon: every sphere that
                    # has moved otherwise since holds its own pair with i, so
                    # there is nothing to search for (docs/theory.rst)
                    self.events[i].pt = INFINITY
                    self.events[i].pj = -1
                    self._schedule(i)
                else:
                    self._predict_full(i)
            else:
                if self.prefetch_listed_on:
                    # both partners are re-predicted: request the second's
                    # candidates now, so that their loads overlap the first's
                    prefetch_listed(&self.lists, self.particles, j)
                    self.prefetched_b = j
                return self._collide_pair(i, j, T)
        elif self.events[i].bt <= self.events[i].ct:
            if self.events[i].bre:
                self.n_recheck += 1
                self._advance(i, T)
                self._predict_boundaries(i)
                self._schedule(i)
            else:
                return self._collide_boundary(i, self.events[i].bk, T)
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
            if self.calendar.nodes[0].key > t_end:
                self.t_now = t_end
                break
            if self.calendar.nodes[0].key == INFINITY:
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
        P = self._particles
        dt = (T - P[:, 6])[:, None]
        g = np.array([self.gravity[0], self.gravity[1], self.gravity[2]])
        out = np.empty((self.N, 3))
        out[self._user_index] = P[:, 0:3] + P[:, 3:6] * dt + 0.5 * g * dt * dt
        for k in range(3):
            if self.grid.periodic[k]:          # periodic images back into the box
                out[:, k] = np.mod(out[:, k], self.grid.box[k])
                out[out[:, k] >= self.grid.box[k], k] = 0.0
        return out

    def velocities(self, double T=-1.0):
        if T < 0:
            T = self.t_now
        P = self._particles
        dt = (T - P[:, 6])[:, None]
        g = np.array([self.gravity[0], self.gravity[1], self.gravity[2]])
        out = np.empty((self.N, 3))
        out[self._user_index] = P[:, 3:6] + g * dt
        return out

    def ledger_arrays(self):
        """(count, energy), each (n_ledger_rows, S, S): rows 0-4 the fixed
        kinds, the others the boundaries' own (Boundary.ledger_row)."""
        R, S = self.ledger.n_rows, self.S
        count = np.array(self._ledger_count).reshape(R, S, S)
        energy = (np.array(self._ledger_energy) + np.array(self._ledger_error)).reshape(R, S, S)
        return count, energy

    def rotation_ledger(self):
        """(n_ledger_rows, S, S): the rotational energy changes booked (zero
        in a smooth scene); ledger_arrays' energies are the translational ones."""
        R, S = self.ledger.n_rows, self.S
        return (np.array(self._ledger_rot) + np.array(self._ledger_rot_error)).reshape(R, S, S)

    def counters(self):
        return {
            "events": int(self.n_events), "pair": int(self.n_pair), "wall": int(self.n_wall),
            "base": int(self.n_base), "cell": int(self.n_cell), "recheck": int(self.n_recheck),
            "stale": int(self.n_stale), "neighbour_list": int(self.n_list_builds),
            "wall_stabiliser": int(self.n_wall_stabiliser),
            "base_stabiliser": int(self.n_base_stabiliser), "graze": int(self.n_graze),
            "collisions": int(self.n_pair + self.n_wall + self.n_base),
        }

    def recent_particles(self):
        """Particles (the user's indices) of the last (up to 256) events, oldest first."""
        out = [self.ring[(self.ring_pos + k) & (RING_SIZE - 1)] for k in range(RING_SIZE)]
        return [int(self._user_index[p]) for p in out if p >= 0]

    def _ring_user(self):
        r = np.array([self.ring[k] for k in range(RING_SIZE)], dtype=np.int32)
        return np.where(r >= 0, self._user_index[np.maximum(r, 0)], -1).astype(np.int32)

    def particle_collision_counts(self):
        out = np.empty(self.N, dtype=np.int64)
        out[self._user_index] = self._counts()
        return out

    def reorder(self):
        """Renumber the particles internally in cell order, for memory
        locality of the pair scans (the user's indices are unchanged)."""
        cdef int i, N = self.N
        cdef CellRec* r
        # Morton (Z-order) key of the cell: particles near in space end up near
        # in memory along all three axes, not just along x
        key = np.empty(N, dtype=np.uint64)
        cdef uint64_t[::1] kv = key
        for i in range(N):
            r = cell_record(&self.grid, i)
            kv[i] = (_spread3(<uint64_t>r.cc[0]) | (_spread3(<uint64_t>r.cc[1]) << 1)
                     | (_spread3(<uint64_t>r.cc[2]) << 2))
        order = np.argsort(key, kind="stable").astype(np.int32)
        ident = np.arange(N, dtype=np.int32)
        if np.array_equal(order, ident):
            return
        old2new = np.empty(N, dtype=np.int32)
        old2new[order] = ident
        for i in range(RING_SIZE):
            if self.ring[i] >= 0:
                self.ring[i] = old2new[self.ring[i]]
        words = self._particles.view(np.uint64)     # (the records' counts and classes are integers)
        words[...] = words[order]
        for arr in (self._species, self._mass, self._count_high, self._events, self._user_index):
            arr[...] = arr[order]
        if self.has_spin:
            self._spins[...] = self._spins[order]
        if not self.grid.records_in_events:              # (else they came with E)
            self._records[...] = self._records[order]   # (the cell-list links are rebuilt below)
        for arr in (self._events["pj"], self._events["pj2"]):
            m = arr >= 0
            arr[m] = old2new[arr[m]]
        if self.use_nl:
            self._centre_records[...] = self._centre_records[order]
            self._list_rows[...] = self._list_rows[order]
            L = self._list_rows[:, 1:]             # (column 0: the counts)
            m = L >= 0
            L[m] = (old2new[L[m] >> NL_SHIFT] << NL_SHIFT) | (L[m] & NL_MASK)
        self._update_ci()
        self._build_calendar()
        self._head[...] = -1
        for i in range(N):
            cell_link(&self.grid, i)
        self._build_occupancy()

    def _mass_table(self):
        """Each species' mass, if every particle has its species' mass (the
        scenes' rule): a collision then reads two entries of a small table
        instead of two particles' entries of the mass array."""
        S = max(self.S, int(self._species.max()) + 1 if self.N else 1)
        msp = np.zeros(S, dtype=np.float64)
        if self.N:
            msp[self._species[::-1]] = self._mass[::-1]     # (the first particle of each)
        self._species_mass = msp
        self.species_mass = <double*>cnp.PyArray_DATA(self._species_mass)
        self.mass_by_species = bool(np.array_equal(msp[self._species], self._mass))

    def _update_ci(self):
        """The linear cell index of every particle from its cell coordinates."""
        cc3 = self._records["cc"].astype(np.int32)
        self._records["ci"] = cc3[:, 0] + self.grid.n[0] * (cc3[:, 1]
                                                         + self.grid.n[1] * (cc3[:, 2] % self.grid.n[2]))

    cdef dict _arrays(self):
        """The state arrays that are the loop's own arrays, as they are."""
        d = {"P": self._particles, "species": self._species, "mass": self._mass,
             "perm": self._user_index, "head": self._head, "E": self._events,
             "lc": self._ledger_count, "le": self._ledger_energy, "lec": self._ledger_error,
             "lr": self._ledger_rot, "lrc": self._ledger_rot_error}
        if self.has_spin:
            d["W"] = self._spins            # (the internal order, like P)
        return d

    def get_state(self):
        """Every array and scalar of the loop (state format STATE_FORMAT,
        _state.py): restoring it continues the run bit for bit."""
        st = {name: np.array(arr) for name, arr in self._arrays().items()}
        st["state_format"] = np.array(STATE_FORMAT, dtype=np.int32)
        st["P"][:, 7] = self._radii_internal()     # (a state's P holds the radius there)
        if self.grid.records_in_events:
            st["E"]["x0"] = 0.0     # (there: the cell records, kept apart in the state)
        st["ncoll"] = self._counts()
        st.update(cell_records_to_state(self._links, self._records, self.grid.axis_cache, self.N))
        st["scalars_f"] = np.array([self.t_now, self.win_start_time, self.last_T, self.rate_ref])
        st["scalars_i"] = np.array([self.n_events, self.n_pair, self.n_wall, self.n_base,
                                    self.n_cell, self.n_recheck, self.n_stale, self.n_wall_stabiliser,
                                    self.n_base_stabiliser, self.n_graze, self.zero_run,
                                    self.win_start_events, self.ring_pos, self.next_reorder,
                                    self.reorder_every, self.n_list_builds], dtype=np.int64)
        st["ring"] = self._ring_user()      # (the user's indices)
        st.update(lists_to_state(self._list_rows, self.use_nl))
        return st

    def set_state(self, st):
        """Continue from a state of get_state() (of this format: a ValueError
        naming the first array of another shape or dtype)."""
        cdef int i, k
        check_format(st)
        lists = lists_from_state(st, self.N, self.use_nl)
        for name, dst in self._arrays().items():
            if name not in st and name in SPIN_STATE_ARRAYS and format_of(st) < 3:
                dst[...] = 0.0              # (format 2: no spins, no rotational sums)
                continue
            dst[...] = check_array(name, st[name], dst.shape, dst.dtype)
        # (after E: the cell records may live in it)
        cell_records_from_state(st, self._links, self._records, self.grid.axis_cache, self.N)
        self._set_radii(np.array(self._particles[:, 7]))    # (the state's radii)
        self._set_species()
        self._set_counts(check_array("ncoll", st["ncoll"], (self.N,), np.int64))
        f = st["scalars_f"]
        self.t_now, self.win_start_time, self.last_T, self.rate_ref = (float(x) for x in f)
        (self.n_events, self.n_pair, self.n_wall, self.n_base, self.n_cell, self.n_recheck,
         self.n_stale, self.n_wall_stabiliser, self.n_base_stabiliser, self.n_graze, self.zero_run,
         self.win_start_events, ring_pos, self.next_reorder,
         self.reorder_every, self.n_list_builds) = (int(x) for x in st["scalars_i"])
        self.ring_pos = ring_pos
        inv = np.empty(self.N, dtype=np.int64)
        inv[self._user_index] = np.arange(self.N)
        for k in range(RING_SIZE):
            u = int(st["ring"][k])
            self.ring[k] = int(inv[u]) if u >= 0 else -1
        self._mass_table()
        self._rough_tables()        # (the state's masses and radii)
        self._update_ci()
        self._build_occupancy()
        if lists is not None:
            nn, entries, K = lists
            self._set_capacity(K)
            rows = self._list_rows
            rows[:, 0] = nn
            rows[:, 1:K + 1] = entries
            rows[:, K + 1:] = -1
            for i in range(self.N):
                set_centre_record(&self.lists, &self.events[i], i,
                                  self.radius_of_class[self.particles[i].radius_class])
        # the calendar is a function of E
        self._build_calendar()

    def _gathered(self, int i, int j):
        """(tests) The candidates _gather_pair gathers for the user's
        particles i and j (user indices, each partner excluded, in folding
        order), or None once a walk finds GATHER_MAX (128) candidates.  Only
        for a periodic box with cells."""
        cdef int gi = -1, gj, k
        if self.use_nl or self.grid.bitwalk or self.layout != LAYOUT_PERIODIC:
            raise ValueError("_gathered: only for a periodic box with cells (no neighbour lists)")
        for name, v in (("i", i), ("j", j)):
            if not 0 <= v < self.N:
                raise ValueError(f"_gathered: {name} = {v} is not a particle index (0 to {self.N - 1})")
        inv = np.empty(self.N, dtype=np.int64)
        inv[self._user_index] = np.arange(self.N)
        gj = self._gather_pair(<int>inv[i], <int>inv[j], &gi)
        if gj < 0:
            return None
        return ([int(self._user_index[self.gathered_i[k] >> NL_SHIFT]) for k in range(gi)],
                [int(self._user_index[self.gathered_j[k] >> NL_SHIFT]) for k in range(gj)])

    def check_calendar(self):
        """Debug: whether the tree kept up by the event loop's updates is the
        one its candidate events define (every leaf keyed by its particle's
        earliest candidate, every node the leftmost earliest of its children)."""
        H, LF = self._calendar_from_events()
        return bool(np.array_equal(self._calendar_nodes, H) and np.array_equal(self._leaf_keys, LF))
