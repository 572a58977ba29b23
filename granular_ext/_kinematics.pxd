# Shared kinematic primitives (header-only, inlined into every extension).
#
# Every event prediction of granular reduces to the first time at which a gap
# function h(tau) = c + b tau + a tau^2 reaches zero while decreasing (contact
# while approaching).  first_contact() gives it with the numerically stable
# root formulas, and handles touching (c <= 0) states explicitly.
from libc.math cimport sqrt, INFINITY

cdef inline double first_contact(double c, double b, double a) noexcept nogil:
    """Smallest tau >= 0 with c + b tau + a tau^2 = 0 and the gap closing.

    c: gap now (>= 0 normally, <= 0 means touching or a rounding overlap),
    b: rate of change of the gap now, a: half its (constant) second derivative.
    Returns INFINITY when the gap never closes.
    """
    cdef double disc, q
    if c <= 0.0:
        # touching / overlapping by rounding: collide now if approaching,
        # otherwise the gap opens and (if a < 0) closes again after -b/a.
        if b < 0.0:
            return 0.0
        if a < 0.0:
            if b == 0.0:
                return 0.0
            return -b / a
        return INFINITY
    if a == 0.0:
        if b < 0.0:
            return -c / b
        return INFINITY
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return INFINITY
    if b < 0.0:
        # q = (-b + sqrt(disc)) / 2 > 0: the root c/q is the first one
        q = 0.5 * (-b + sqrt(disc))
        return c / q
    if a < 0.0:
        return (b + sqrt(disc)) / (-2.0 * a)
    return INFINITY
