# CollisionRule: the extension point for restitution laws (see _rules.pyx).

cdef class CollisionRule:
    cdef public int n_species
    # Restitution coefficient for an impact of kind KIND_PAIR / KIND_WALL /
    # KIND_BASE between particle i (species si) and particle j (species sj;
    # j = -1 and sj = si for a boundary) at normal approach speed vn > 0 at
    # time t.  Called exactly once per impact.
    cdef double c_restitution(self, int kind, int i, int j, int si, int sj,
                              double vn, double t) except? -1.0

cdef class ConstantRestitution(CollisionRule):
    cdef double[:, ::1] _pair
    cdef double[::1] _wall
    cdef double[::1] _base

cdef class ViscoelasticRestitution(CollisionRule):
    cdef double[:, ::1] _pair
    cdef double[::1] _wall
    cdef double[::1] _base

cdef class TCModel(CollisionRule):
    cdef public CollisionRule inner
    cdef public double contact_time
    cdef bint inner_python
    cdef double[::1] last

cdef class ElasticBelow(CollisionRule):
    cdef public CollisionRule inner
    cdef public double speed
    cdef bint inner_python

cdef double py_restitution(CollisionRule rule, int kind, int i, int j, int si, int sj,
                           double vn, double t) except? -1.0
cdef double call_restitution(CollisionRule rule, bint python, int kind, int i, int j,
                             int si, int sj, double vn, double t) except? -1.0
