# Rough-sphere impact physics (header-only, inlined where cimported): the
# tangential part of a pair or boundary impulse (docs/theory.rst, "Rough
# spheres").  The normal part stays Eq. (1) / Eqs. (3), (4) of _impacts.pxd,
# applied first and unchanged, so beta = -1 (no tangential impulse) is the
# smooth update bit for bit.
#
# Conventions: n from sphere a to b (a pair) or out of the domain (a
# boundary); the contact point is x_a + r_a n.  I = q m r^2.
from libc.math cimport sqrt


cdef inline void cross(double* out, const double* a, const double* b) noexcept nogil:
    """out = a x b."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


cdef inline double pair_slip(double* gt, const double* va, const double* vb, const double* wa,
                             const double* wb, const double* n, double ra, double rb) noexcept nogil:
    """The tangential contact-point velocity g_t of a relative to b,
    g = va - vb + (ra wa + rb wb) x n, g_t = g - (g . n) n; returns |g_t|."""
    cdef double w[3]
    cdef double g[3]
    cdef double gn = 0.0, s = 0.0
    cdef int k
    for k in range(3):
        w[k] = ra * wa[k] + rb * wb[k]
    cross(g, w, n)
    for k in range(3):
        g[k] += va[k] - vb[k]
        gn += g[k] * n[k]
    for k in range(3):
        gt[k] = g[k] - gn * n[k]
        s += gt[k] * gt[k]
    return sqrt(s)


cdef inline double boundary_slip(double* gt, const double* v, const double* vw, const double* w,
                                 const double* n, double r) noexcept nogil:
    """g_t of a sphere at a boundary moving with vw, without spin:
    g = v - vw + r w x n."""
    cdef double zero[3]
    zero[0] = 0.0
    zero[1] = 0.0
    zero[2] = 0.0
    return pair_slip(gt, v, vw, w, zero, n, r, 0.0)


cdef inline double pair_tangential_mass(double ma, double mb, double qa, double qb) noexcept nogil:
    """m_t: 1/m_t = 1/ma + 1/mb + 1/(qa ma) + 1/(qb mb)."""
    return 1.0 / (1.0 / ma + 1.0 / mb + 1.0 / (qa * ma) + 1.0 / (qb * mb))


cdef inline double boundary_tangential_mass(double m, double q) noexcept nogil:
    """m_t of a sphere at a boundary of infinite mass: m q / (1 + q)."""
    return m * q / (1.0 + q)


cdef inline double spin_factor(double m, double r, double q) noexcept nogil:
    """r / I = 1 / (q m r): a tangential impulse J at the contact point turns
    the spin by (r / I) n x J."""
    return 1.0 / (q * m * r)


cdef inline void pair_tangential_kick(double* va, double* vb, double* wa, double* wb,
                                      const double* n, const double* gt, double ma, double mb,
                                      double sa, double sb, double mt, double beta) noexcept nogil:
    """pair_tangential_impulse with each sphere's r / I given (spin_factor).
    Written out per component (each component's arithmetic as a loop over k
    would do it): no loop for the compiler to vectorise behind run-time
    checks that the four arrays do not overlap."""
    cdef double f = -mt * (1.0 + beta)
    cdef double J0, J1, J2, x0, x1, x2
    if f == 0.0:
        return
    J0 = f * gt[0]
    J1 = f * gt[1]
    J2 = f * gt[2]
    x0 = n[1] * J2 - n[2] * J1          # n x J_t, as cross()
    x1 = n[2] * J0 - n[0] * J2
    x2 = n[0] * J1 - n[1] * J0
    va[0] += J0 / ma
    va[1] += J1 / ma
    va[2] += J2 / ma
    vb[0] -= J0 / mb
    vb[1] -= J1 / mb
    vb[2] -= J2 / mb
    wa[0] += sa * x0
    wa[1] += sa * x1
    wa[2] += sa * x2
    wb[0] += sb * x0
    wb[1] += sb * x1
    wb[2] += sb * x2


cdef inline void pair_tangential_impulse(double* va, double* vb, double* wa, double* wb,
                                         const double* n, const double* gt, double ma, double mb,
                                         double ra, double rb, double qa, double qb,
                                         double mt, double beta) noexcept nogil:
    """Apply J_t = -m_t (1 + beta) g_t to a (and -J_t to b): dv_a = J_t/ma,
    dv_b = -J_t/mb, dw = r/I n x J_t on both.  Nothing at beta = -1."""
    pair_tangential_kick(va, vb, wa, wb, n, gt, ma, mb, spin_factor(ma, ra, qa),
                         spin_factor(mb, rb, qb), mt, beta)


cdef inline void boundary_tangential_kick(double* v, double* w, const double* n, const double* gt,
                                          double m, double s, double mt, double beta) noexcept nogil:
    """boundary_tangential_impulse with the sphere's r / I given (spin_factor),
    written out per component as pair_tangential_kick."""
    cdef double f = -mt * (1.0 + beta)
    cdef double J0, J1, J2
    if f == 0.0:
        return
    J0 = f * gt[0]
    J1 = f * gt[1]
    J2 = f * gt[2]
    v[0] += J0 / m
    v[1] += J1 / m
    v[2] += J2 / m
    w[0] += s * (n[1] * J2 - n[2] * J1)
    w[1] += s * (n[2] * J0 - n[0] * J2)
    w[2] += s * (n[0] * J1 - n[1] * J0)


cdef inline void boundary_tangential_impulse(double* v, double* w, const double* n, const double* gt,
                                             double m, double r, double q, double mt,
                                             double beta) noexcept nogil:
    """J_t = -m_t (1 + beta) g_t on a sphere at a boundary (no spin of its own)."""
    boundary_tangential_kick(v, w, n, gt, m, spin_factor(m, r, q), mt, beta)


cdef inline double walton_beta(double mu, double beta0, double e, double gn, double gt,
                               double ratio) noexcept nogil:
    """Walton's beta = min(beta0, -1 + mu (1 + e) ratio |g_n| / |g_t|): sticking
    (beta0) while the impulse it needs lies within the Coulomb cone
    |J_t| <= mu |J_n|, sliding on the cone beyond.  In [-1, beta0] for
    mu >= 0, e >= 0, ratio > 0 (WaltonFriction's checked parameters)."""
    cdef double slide
    if gt <= 0.0:
        return beta0
    slide = -1.0 + mu * (1.0 + e) * ratio * (gn / gt)
    return slide if slide < beta0 else beta0
