# Pair prediction (header-only, inlined into _loop): the earliest two
# collisions of a particle with a block of candidates.
#
# Relative motion of two spheres under uniform gravity is linear, so a pair's
# collision is the stable quadratic root of |dr + dv tau| = sigma; touching
# and overlapping (by rounding) approaching pairs collide at once.
from libc.math cimport sqrt, fabs, fmax, INFINITY
from libc.stdint cimport uint64_t

from granular_ext._cells cimport CellGrid
from granular_ext._records cimport (Particle, Closed, Bed, Periodic, Layout, NL_SHIFT, NL_MASK, expect,
                                    ctz64)

# The first pass of a fold in straight flight, two candidates a step (one in
# each half of an SSE2 register, the x86-64 baseline; elsewhere one at a
# time): the gap and approach terms of each candidate k,
#     B[k] = dr . dv,  C[k] = |dr|^2 - sigma^2  (dr, dv: b - a at a's clock T),
# and bit k set for those approaching and touching or close enough to matter,
# (B < 0) & (C <= B H2).  Every lane does the scalar pass's operations in its
# order (no contraction: -ffp-contract=off), so the bits are the same.  The
# records are read at their fixed offsets (pair_terms_fits checks them):
# p at 0, v at 24, t at 48, radius_class at 60, 64 bytes a record; entries
# are (j << 5) | image code, the shifts 3 doubles a code (NULL: none).
cdef extern from *:
    """
    #include <stdint.h>
    #include <stddef.h>
    #if defined(__SSE2__)
    #include <emmintrin.h>
    #endif
    /* (entry e = (j << 5) | code, record j at byte 64 j = 2 (e & ~31)) */
    #define GRANULAR_REC(P, e) ((P) + (size_t)((unsigned)(e) & ~31u) * 2)
    #define GRANULAR_RC(b) (*(const uint16_t*)((b) + 60))
    #if defined(__SSE2__)
    /* (two lanes read as one load each: gcc copies a register between the
       halves of _mm_loadh_pd(_mm_load_sd(...)), not with _mm_set_pd) */
    #define GRANULAR_LD2(x0, x1) _mm_set_pd(*(const double*)(x1), *(const double*)(x0))
    /* candidates e0, e1 in the two lanes: B[0..1], C[0..1] and their 2 bits */
    static inline int granular_pair_terms2(const char* P, unsigned e0, unsigned e1,
            const double* shift, const double* rtab, __m128d Tv, __m128d AX, __m128d AY,
            __m128d AZ, __m128d UX, __m128d UY, __m128d UZ, __m128d AR, __m128d HH,
            double* B, double* C) {
        const char* b0 = GRANULAR_REC(P, e0);
        const char* b1 = GRANULAR_REC(P, e1);
        __m128d dt = _mm_sub_pd(Tv, GRANULAR_LD2(b0 + 48, b1 + 48));
        __m128d vx = GRANULAR_LD2(b0 + 24, b1 + 24);
        __m128d vy = GRANULAR_LD2(b0 + 32, b1 + 32);
        __m128d vz = GRANULAR_LD2(b0 + 40, b1 + 40);
        __m128d dx = _mm_add_pd(GRANULAR_LD2(b0, b1), _mm_mul_pd(vx, dt));
        __m128d dy = _mm_add_pd(GRANULAR_LD2(b0 + 8, b1 + 8), _mm_mul_pd(vy, dt));
        __m128d dz = _mm_add_pd(GRANULAR_LD2(b0 + 16, b1 + 16), _mm_mul_pd(vz, dt));
        __m128d sig = _mm_add_pd(AR, GRANULAR_LD2(rtab + GRANULAR_RC(b0), rtab + GRANULAR_RC(b1)));
        __m128d bk, ck, keep;
        if (shift) {
            const double* s0 = shift + 3 * (e0 & 31u);
            const double* s1 = shift + 3 * (e1 & 31u);
            dx = _mm_sub_pd(dx, _mm_sub_pd(AX, GRANULAR_LD2(s0, s1)));
            dy = _mm_sub_pd(dy, _mm_sub_pd(AY, GRANULAR_LD2(s0 + 1, s1 + 1)));
            dz = _mm_sub_pd(dz, _mm_sub_pd(AZ, GRANULAR_LD2(s0 + 2, s1 + 2)));
        } else {
            dx = _mm_sub_pd(dx, AX);
            dy = _mm_sub_pd(dy, AY);
            dz = _mm_sub_pd(dz, AZ);
        }
        vx = _mm_sub_pd(vx, UX);
        vy = _mm_sub_pd(vy, UY);
        vz = _mm_sub_pd(vz, UZ);
        bk = _mm_add_pd(_mm_add_pd(_mm_mul_pd(dx, vx), _mm_mul_pd(dy, vy)), _mm_mul_pd(dz, vz));
        ck = _mm_sub_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(dx, dx), _mm_mul_pd(dy, dy)),
                                   _mm_mul_pd(dz, dz)), _mm_mul_pd(sig, sig));
        keep = _mm_and_pd(_mm_cmplt_pd(bk, _mm_setzero_pd()), _mm_cmple_pd(ck, _mm_mul_pd(bk, HH)));
        _mm_storeu_pd(B, bk);
        _mm_storeu_pd(C, ck);
        return _mm_movemask_pd(keep);
    }
    #undef GRANULAR_LD2
    #endif
    static inline uint64_t granular_pair_terms(const char* P, const int* L, int m,
            const double* shift, const double* rtab, double T, const double* ap,
            const double* av, double ar, double H2, double* B, double* C) {
        uint64_t bits = 0;
        int k;
    #if defined(__SSE2__)
        const __m128d Tv = _mm_set1_pd(T), AR = _mm_set1_pd(ar), HH = _mm_set1_pd(H2);
        const __m128d AX = _mm_set1_pd(ap[0]), AY = _mm_set1_pd(ap[1]), AZ = _mm_set1_pd(ap[2]);
        const __m128d UX = _mm_set1_pd(av[0]), UY = _mm_set1_pd(av[1]), UZ = _mm_set1_pd(av[2]);
        for (k = 0; k + 1 < m; k += 2)
            bits |= (uint64_t)granular_pair_terms2(P, (unsigned)L[k], (unsigned)L[k + 1], shift, rtab,
                Tv, AX, AY, AZ, UX, UY, UZ, AR, HH, B + k, C + k) << k;
        if (m & 1)      /* an odd last alone, its copy in the second lane (in B[m], C[m]: m < 64) */
            bits |= (uint64_t)(granular_pair_terms2(P, (unsigned)L[k], (unsigned)L[k], shift, rtab,
                Tv, AX, AY, AZ, UX, UY, UZ, AR, HH, B + k, C + k) & 1) << k;
        return bits;
    #else
        for (k = 0; k < m; k++) {
            unsigned e = (unsigned)L[k];
            const char* b = GRANULAR_REC(P, e);
            const double* p = (const double*)b;
            double dt = T - p[6], dx, dy, dz, dvx, dvy, dvz, sig, bk, ck;
            dx = p[0] + p[3] * dt;
            dy = p[1] + p[4] * dt;
            dz = p[2] + p[5] * dt;
            if (shift) {
                const double* s = shift + 3 * (e & 31u);
                dx = dx - (ap[0] - s[0]);
                dy = dy - (ap[1] - s[1]);
                dz = dz - (ap[2] - s[2]);
            } else {
                dx = dx - ap[0];
                dy = dy - ap[1];
                dz = dz - ap[2];
            }
            dvx = p[3] - av[0];
            dvy = p[4] - av[1];
            dvz = p[5] - av[2];
            sig = ar + rtab[GRANULAR_RC(b)];
            bk = dx * dvx + dy * dvy + dz * dvz;
            ck = dx * dx + dy * dy + dz * dz - sig * sig;
            B[k] = bk;
            C[k] = ck;
            bits |= (uint64_t)((bk < 0.0) & (ck <= bk * H2)) << k;
        }
        return bits;
    #endif
    }
    #undef GRANULAR_REC
    #undef GRANULAR_RC
    """
    uint64_t pair_terms "granular_pair_terms" (const char* P, const int* L, int m, const double* shift,
                                               const double* rtab, double T, const double* ap,
                                               const double* av, double ar, double H2, double* B,
                                               double* C) noexcept nogil


cdef inline bint pair_terms_fits(Particle* P) noexcept:
    """The records are where pair_terms reads them (a constant the compiler
    folds: the scalar pass runs otherwise)."""
    return (sizeof(Particle) == 64 and NL_SHIFT == 5
            and <char*>&P.p[0] - <char*>P == 0 and <char*>&P.v[0] - <char*>P == 24
            and <char*>&P.t - <char*>P == 48 and <char*>&P.radius_class - <char*>P == 60)


# what a pair prediction reads besides the candidates' records: one pointer
# to pass (the search runs out of line, called from every walk)
cdef struct PairSearch:
    Particle* particles
    const double* radius_of_class   # the radius of each radius class
    const double* gravity           # (3)
    bint has_gravity
    const CellGrid* grid            # (the periodic images' shifts)


cdef inline void fold_candidates(const PairSearch* ps, int i, const int* L, int m,
                                 double* best, int* partner, double* best2, int* partner2,
                                 Layout mode) noexcept:
    """Fold the candidates L[k] = (j << NL_SHIFT) | periodic image code
    (at most 64) into the two earliest pair collisions of i.

    One branch-free pass computes the gap and approach terms of every
    candidate (independent loads the CPU can overlap; in straight flight two
    candidates a step, pair_terms) and marks, without branching, those
    approaching and touching or close enough to beat the second earliest
    time found so far (tau >= c / (-2 b), since sqrt(b^2 - a c) <= -b).
    The root is solved only for those, in the candidates' order."""
    cdef Particle* P = ps.particles
    cdef const double* rtab = ps.radius_of_class
    cdef const CellGrid* grid = ps.grid
    cdef bint has_g = ps.has_gravity
    cdef Particle* a = &P[i]
    cdef Particle* b
    cdef int k, e, j, pbest = partner[0], p2 = partner2[0]
    cdef uint64_t keep = 0
    cdef double T = a.t, tb = best[0], tb2 = best2[0], tc, dt, sig, disc
    cdef double dx, dy, dz, dvx, dvy, dvz, bk, ck, ak
    cdef double ax = a.p[0], ay = a.p[1], az = a.p[2]
    cdef double avx = a.v[0], avy = a.v[1], avz = a.v[2], ar = rtab[a.radius_class]
    cdef double gx = ps.gravity[0], gy = ps.gravity[1], gz = ps.gravity[2]
    # for bk < 0, bk H2 = -2 bk H >= 0, so ck <= bk H2 keeps every candidate with
    # (ck <= 0) | (ck < -2 bk H) (and ck = -2 bk H > 0, which the root pass rejects)
    cdef double H2 = -2.0 * (tb2 - T)
    cdef double B[64]       # (pair_terms stores lanes in pairs, one past an odd m: still < 64)
    cdef double C[64]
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
                dx = ax - grid.image_shift[e][0] - (b.p[0] + (b.v[0] + 0.5 * gx * dt) * dt)
                dy = ay - grid.image_shift[e][1] - (b.p[1] + (b.v[1] + 0.5 * gy * dt) * dt)
                dz = az - grid.image_shift[e][2] - (b.p[2] + (b.v[2] + 0.5 * gz * dt) * dt)
                dvx = avx - (b.v[0] + gx * dt)
                dvy = avy - (b.v[1] + gy * dt)
            else:       # (x - 0.0 is x: the same rounding as with the shift)
                dx = ax - (b.p[0] + (b.v[0] + 0.5 * gx * dt) * dt)
                dy = ay - (b.p[1] + (b.v[1] + 0.5 * gy * dt) * dt)
                dz = az - (b.p[2] + (b.v[2] + 0.5 * gz * dt) * dt)
                dvx = avx - (b.v[0] + gx * dt)
                dvy = avy - (b.v[1] + gy * dt)
            dvz = avz - (b.v[2] + gz * dt)
            sig = ar + rtab[b.radius_class]
            bk = dx * dvx + dy * dvy + dz * dvz
            ck = dx * dx + dy * dy + dz * dz - sig * sig
            B[k] = bk
            C[k] = ck
            keep |= (<uint64_t>((bk < 0.0) & (ck <= bk * H2))) << k
    elif pair_terms_fits(P):
        # the separation and relative velocity negated (b - a: exactly
        # -(a - b) in IEEE arithmetic, and their products unchanged)
        if Layout is Periodic:
            keep = pair_terms(<const char*>P, L, m, &grid.image_shift[0][0], rtab, T, a.p, a.v, ar, H2,
                              B, C)
        else:
            keep = pair_terms(<const char*>P, L, m, NULL, rtab, T, a.p, a.v, ar, H2, B, C)
    else:
        for k in range(m):
            e = L[k]
            b = &P[e >> NL_SHIFT]
            e = e & NL_MASK
            dt = T - b.t
            if Layout is Periodic:
                dx = (b.p[0] + b.v[0] * dt) - (ax - grid.image_shift[e][0])
                dy = (b.p[1] + b.v[1] * dt) - (ay - grid.image_shift[e][1])
                dz = (b.p[2] + b.v[2] * dt) - (az - grid.image_shift[e][2])
            else:
                dx = (b.p[0] + b.v[0] * dt) - ax
                dy = (b.p[1] + b.v[1] * dt) - ay
                dz = (b.p[2] + b.v[2] * dt) - az
            dvx = b.v[0] - avx
            dvy = b.v[1] - avy
            dvz = b.v[2] - avz
            sig = ar + rtab[b.radius_class]
            bk = dx * dvx + dy * dvy + dz * dvz
            ck = dx * dx + dy * dy + dz * dz - sig * sig
            B[k] = bk
            C[k] = ck
            keep |= (<uint64_t>((bk < 0.0) & (ck <= bk * H2))) << k
    while keep:
        k = ctz64(keep)
        keep &= keep - 1
        j = L[k] >> NL_SHIFT
        bk = B[k]
        ck = C[k]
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
                tc = slow_root(bk, ck, dvx, dvy, dvz)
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

cdef inline double slow_root(double bk, double ck, double dvx, double dvy,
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
