"""The homogeneous cooling state of rough spheres in the first Sonine approximation.

The Maxwellian theory (:func:`granular.rough.homogeneous_cooling`) averages
the impact over a two-temperature Maxwellian.  The cooling state is not
Maxwellian: its velocity and spin distributions have fourth cumulants and
the two are correlated.  The first Sonine approximation (Santos, Kremer &
dos Santos, Phys. Fluids 23, 030604 (2011); Vega Reyes, Santos & Kremer,
PRE 89, 020202 (2014)) writes the distribution of the reduced velocity
c = v / sqrt(2 T_tr / m) and spin w = omega / sqrt(2 T_rot / I) as

    f(c, w) = pi^-3 exp(-c^2 - w^2) [1 + a20 S2(c^2) + a02 S2(w^2) + a11 S1(c^2) S1(w^2)],
    S1(x) = 3/2 - x,   S2(x) = x^2/2 - 5x/2 + 15/8,

so that <c^4> = (15/4)(1 + a20), <w^4> = (15/4)(1 + a02) and
<c^2 w^2> = (9/4)(1 + a11).  The cooling state is the (R, a20, a02, a11)
at which the reduced moments c^2, w^2, c^4, w^4, c^2 w^2 are stationary:

    N[c^2] = N[w^2],                      (equal cooling rates)
    N[c^4]     = 5 N[c^2] (1 + a20),
    N[w^4]     = 5 N[w^2] (1 + a02),
    N[c^2 w^2] = (3/2) (N[c^2] + N[w^2]) (1 + a11),

where N[psi] is the collisional change of psi of one particle per unit time
(in units of n sigma^2 sqrt(2 T_tr / m)), linear in the cumulants; the
products of cumulants are dropped (the linear scheme).

The collisional moments are computed here, not copied: with the normal
along z (the distribution is isotropic), the impact of docs/theory.rst makes
the post-impact reduced velocity and spin linear in the twelve Gaussian
variables (centre-of-mass and relative velocity, both spins), with
coefficients in s = sqrt(R / q).  Every N[psi] is then the Gaussian average of
a polynomial times g_z Theta(g_z), which is exact in closed form, monomial by
monomial (:func:`collisional_moments`).  At a = 0 they give the Maxwellian
theory's A, B, C; at beta = -1 the smooth spheres' a2 of van Noije & Ernst
(Granular Matter 1, 57 (1998)).
"""

from __future__ import annotations

import math
from functools import lru_cache

import attrs
import numpy as np

__all__ = ["SonineState", "collisional_moments", "sonine_cooling", "smooth_a2"]

#: the moments psi of one particle whose collisional change the theory needs
MOMENTS = ("1", "c2", "w2", "c4", "w4", "c2w2")
#: the distribution's terms: the Maxwellian and the three Sonine corrections
TERMS = ("M", "a20", "a02", "a11")

# variables of the polynomials: G (0-2), g (3-5), w1 (6-8), w2 (9-11); index 12 is the power of s
_NV = 12
_VAR = (0.25,) * 3 + (1.0,) * 3 + (0.5,) * 6      # variances under exp(-c1^2 - c2^2 - w1^2 - w2^2)
_GZ = 5


def _mono(i, coef=1.0, s=0):
    e = [0] * (_NV + 1)
    if i is not None:
        e[i] = 1
    e[_NV] = s
    return {tuple(e): coef}


def _add(*ps):
    out = {}
    for p in ps:
        for k, v in p.items():
            out[k] = out.get(k, 0.0) + v
    return {k: v for k, v in out.items() if v != 0.0}


def _scale(p, c):
    return {k: v * c for k, v in p.items()} if c != 0.0 else {}


def _mul(p, r):
    out = {}
    for k1, v1 in p.items():
        for k2, v2 in r.items():
            k = tuple(a + b for a, b in zip(k1, k2))
            out[k] = out.get(k, 0.0) + v1 * v2
    return {k: v for k, v in out.items() if v != 0.0}


def _sq(vec):
    return _add(*(_mul(x, x) for x in vec))


@lru_cache(maxsize=None)
def _gauss(k, var):
    """E[x^k] of a centred Gaussian of variance var."""
    return 0.0 if k % 2 else math.prod(range(k - 1, 0, -2)) * var ** (k // 2)


@lru_cache(maxsize=None)
def _half(k):
    """E[x^k Theta(x)] of a standard Gaussian."""
    return 2.0 ** (0.5 * k - 1.0) * math.gamma(0.5 * (k + 1)) / math.sqrt(math.pi)


def _arrays(p):
    keys = list(p)
    return np.array(keys, dtype=np.int64).reshape(-1, _NV + 1), np.array([p[k] for k in keys], dtype=float)


def _average(p, r):
    """{power of s: E[g_z Theta(g_z) p r]} over the Gaussian variables, from
    the two factors' monomials pair by pair (the product is never expanded)."""
    (ep, cp), (er, cr) = _arrays(p), _arrays(r)
    top = int(ep[:, :_NV].max(initial=0) + er[:, :_NV].max(initial=0)) + 1
    total = np.outer(cp, cr)
    for i in range(_NV):
        table = np.array([_half(k + 1) if i == _GZ else _gauss(k, _VAR[i]) for k in range(top)])
        total = total * table[ep[:, i][:, None] + er[:, i][None, :]]
    power = ep[:, _NV][:, None] + er[:, _NV][None, :]
    out = {}
    for k in np.unique(power):
        x = float(np.sum(total[power == k]))
        if x != 0.0:
            out[int(k)] = x
    return out


def _sonine2(x2):
    return _add(_scale(_mul(x2, x2), 0.5), _scale(x2, -2.5), _mono(None, 15.0 / 8.0))


def _sonine1(x2):
    return _add(_mono(None, 1.5), _scale(x2, -1.0))


def _checked(e, beta, q):
    """(e, beta, q) as floats, or a ValidationError naming the first bad one."""
    from .errors import ValidationError

    out = []
    for name, v, ok, allowed in (("e", e, lambda x: 0.0 <= x <= 1.0, "0 <= e <= 1"),
                                 ("beta", beta, lambda x: -1.0 <= x <= 1.0, "-1 <= beta <= 1"),
                                 ("q", q, lambda x: 0.0 < x <= 1.0, "0 < q <= 1")):
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ValidationError(name, v, f"a real number, {allowed}") from None
        if not ok(x):
            raise ValidationError(name, v, allowed)
        out.append(x)
    return tuple(out)


def collisional_moments(e, beta, q=0.4):
    """N[psi] of each psi in MOMENTS and each term in TERMS, as Laurent
    polynomials in s = sqrt(R / q): {(psi, term): {power: coefficient}}.
    N[psi] = sum over terms of (1, a20, a02, a11) times the polynomial at s;
    psi = "1" is the collision frequency (the number of collisions)."""
    return _collisional_moments(*_checked(e, beta, q))


@lru_cache(maxsize=64)
def _collisional_moments(e, beta, q):
    """N[psi] of each psi in MOMENTS and each term in TERMS, as Laurent
    polynomials in s = sqrt(R / q), for checked floats."""
    eta = q * (1.0 + beta) / (2.0 * (1.0 + q))
    G = [_mono(k) for k in range(3)]
    g = [_mono(3 + k) for k in range(3)]
    w1 = [_mono(6 + k) for k in range(3)]
    w2 = [_mono(9 + k) for k in range(3)]
    c1 = [_add(G[k], _scale(g[k], 0.5)) for k in range(3)]
    c2 = [_add(G[k], _scale(g[k], -0.5)) for k in range(3)]
    # the contact point's reduced slip g_t + s (w1 + w2) x z, and the reduced
    # impulse j = J / (m sqrt(2 T_tr / m)) = -(1 + e)/2 g_z z - eta slip
    sw = [_add(_mono(6 + k, 1.0, 1), _mono(9 + k, 1.0, 1)) for k in range(3)]
    slip = [_add(g[0], sw[1]), _add(g[1], _scale(sw[0], -1.0))]
    j = [_scale(slip[0], -eta), _scale(slip[1], -eta), _scale(g[2], -0.5 * (1.0 + e))]
    c1p = [_add(c1[k], j[k]) for k in range(3)]
    # spin: w1' = w1 + z x j / (q s) (reduced), z x j = (-j_y, j_x, 0)
    zxj = [_scale(j[1], -1.0), j[0]]
    w1p = [_add(w1[k], {kk[:_NV] + (kk[_NV] - 1,): v / q for kk, v in zxj[k].items()}) for k in range(2)]
    w1p.append(w1[2])
    c2_0, w2_0, c2_1, w2_1 = _sq(c1), _sq(w1), _sq(c1p), _sq(w1p)
    one = _mono(None)
    change = {"1": one, "c2": _add(c2_1, _scale(c2_0, -1.0)), "w2": _add(w2_1, _scale(w2_0, -1.0)),
              "c4": _add(_mul(c2_1, c2_1), _scale(_mul(c2_0, c2_0), -1.0)),
              "w4": _add(_mul(w2_1, w2_1), _scale(_mul(w2_0, w2_0), -1.0)),
              "c2w2": _add(_mul(c2_1, w2_1), _scale(_mul(c2_0, w2_0), -1.0))}
    cc2, ww2 = _sq(c2), _sq(w2)
    weight = {"M": one, "a20": _add(_sonine2(c2_0), _sonine2(cc2)),
              "a02": _add(_sonine2(w2_0), _sonine2(ww2)),
              "a11": _add(_mul(_sonine1(c2_0), _sonine1(w2_0)), _mul(_sonine1(cc2), _sonine1(ww2)))}
    return {(psi, t): _average(change[psi], weight[t]) for psi in MOMENTS for t in TERMS}


def _at(poly, s):
    return sum(v * s ** k for k, v in poly.items())


def _rates(e, beta, q, R):
    """N[psi] at R as an array (psi, term) over MOMENTS x TERMS."""
    coll = _collisional_moments(e, beta, q)
    s = math.sqrt(R / q)
    return np.array([[_at(coll[(p, t)], s) for t in TERMS] for p in MOMENTS])


def _cumulants(N):
    """(a20, a02, a11) solving the three cumulant equations, linear scheme."""
    i = {p: k for k, p in enumerate(MOMENTS)}
    rows = [N[i["c4"]] - 5.0 * N[i["c2"]], N[i["w4"]] - 5.0 * N[i["w2"]],
            N[i["c2w2"]] - 1.5 * (N[i["c2"]] + N[i["w2"]])]
    lhs = np.array([r[1:] for r in rows])
    lhs[0, 0] -= 5.0 * N[i["c2"], 0]
    lhs[1, 1] -= 5.0 * N[i["w2"], 0]
    lhs[2, 2] -= 1.5 * (N[i["c2"], 0] + N[i["w2"], 0])
    return np.linalg.solve(lhs, -np.array([r[0] for r in rows]))


def _balance(e, beta, q, R):
    """N[c^2] - N[w^2] at R with the cumulants that R implies, the cumulants,
    and N at them; a balance of nan where the cumulants' equations are
    singular."""
    N = _rates(e, beta, q, R)
    try:
        a = _cumulants(N)
    except np.linalg.LinAlgError:
        return float("nan"), np.full(3, np.nan), np.full(len(MOMENTS), np.nan)
    x = np.concatenate(([1.0], a))
    return float((N[1] - N[2]) @ x), a, N @ x


def _root(f, a, b, fa):
    """Bisection of f on [a, b] (f(a) = fa, f(b) of the other sign) to rounding."""
    for _ in range(200):
        m = 0.5 * (a + b)
        if m in (a, b):
            break
        fm = f(m)
        if fa * fm <= 0.0:
            b = m
        else:
            a, fa = m, fm
    return 0.5 * (a + b)


def smooth_a2(e):
    """The fourth cumulant of smooth inelastic hard spheres' cooling state in
    3D, linear scheme (van Noije & Ernst 1998):
    a2 = 16 (1 - e)(1 - 2 e^2) / (81 - 17 e + 30 e^2 (1 - e))."""
    return 16.0 * (1.0 - e) * (1.0 - 2.0 * e * e) / (81.0 - 17.0 * e + 30.0 * e * e * (1.0 - e))


@attrs.frozen
class SonineState:
    """The first Sonine approximation's homogeneous cooling state: ``R`` =
    T_rot / T_tr, the cumulants ``a20``, ``a02``, ``a11``, the cooling rate
    per collision ``gamma`` (both temperatures) and ``frequency``, the
    collision frequency over the Maxwellian one at the same T_tr
    (1 - a20/16)."""

    e: float
    beta: float
    q: float
    R: float
    a20: float
    a02: float
    a11: float
    gamma: float
    frequency: float


def sonine_cooling(e, beta, q=0.4):
    """The homogeneous cooling state of equal rough spheres (3D) in the first
    Sonine approximation, linear scheme (module docstring).  R is the root of
    the equal-cooling condition nearest above the Maxwellian R.  Smooth
    spheres (beta = -1) have R = 0 and a02 = a11 = 0 (the spins never
    change) and a20 from the translational equation alone."""
    from . import rough

    e, beta, q = _checked(e, beta, q)
    i = {p: k for k, p in enumerate(MOMENTS)}
    if beta == -1.0:
        N = _rates(e, beta, q, q)                      # s = 1: the spins do not enter
        c4, c2 = N[i["c4"]], N[i["c2"]]
        a20 = -(c4[0] - 5.0 * c2[0]) / (c4[1] - 5.0 * c2[1] - 5.0 * c2[0])
        x = np.array([1.0, a20, 0.0, 0.0])
        gamma = -2.0 / 3.0 * float(c2 @ x) / float(N[i["1"]] @ x)
        return SonineState(e, beta, q, 0.0, float(a20), 0.0, 0.0, gamma, float(N[i["1"]] @ x / N[i["1"], 0]))
    R0 = rough.homogeneous_cooling(e, beta, q)[0]
    f = lambda R: _balance(e, beta, q, R)[0]  # noqa: E731
    lo, hi = 0.5 * R0, 2.0 * R0
    grid = np.geomspace(lo, hi, 81)
    vals = [f(R) for R in grid]
    roots = []
    for k in range(len(grid) - 1):                     # sign changes; a pole (the cumulants'
        if np.isfinite(vals[k]) and np.isfinite(vals[k + 1]) and vals[k] * vals[k + 1] <= 0.0:
            R = grid[k] if vals[k] == 0.0 else _root(f, grid[k], grid[k + 1], vals[k])
            _, _, N = _balance(e, beta, q, R)          # equations singular) is no root
            if abs(N[1] - N[2]) <= 1e-9 * (abs(N[1]) + abs(N[2]) + abs(N[0])):   # N[0]: the frequency
                roots.append(R)
    if not roots:
        raise ArithmeticError(f"sonine_cooling(e={e}, beta={beta}, q={q}): no root of the balance in "
                              f"[{lo:.4g}, {hi:.4g}] (the linear scheme fails here)")
    R = min(roots, key=lambda R: abs(R - R0))
    _, cum, N = _balance(e, beta, q, R)
    gamma = -2.0 / 3.0 * N[i["c2"]] / N[i["1"]]
    freq = N[i["1"]] / _rates(e, beta, q, R)[i["1"], 0]
    return SonineState(e, beta, q, float(R), float(cum[0]), float(cum[1]), float(cum[2]), float(gamma),
                       float(freq))
