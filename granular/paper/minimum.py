"""Whether a profile T(z) has a minimum with height (findings 3-4), decided on
all its points by weighted straight-line fits.

For every split group j, one weighted least-squares line is fitted to the
groups from j to the top and one to the groups from the bottom to j.  A
weighted least-squares slope is a positively weighted mean of the slopes of
all pairs of points, so its expected value is <= 0 wherever T does not
rise: a significantly positive upper slope means that T rises above z_j,
whatever the profile's shape.  A slope's standard error is the larger of the
fit's (from the groups' errors, treated as independent) and, with two or
more seeds, the seed-to-seed standard error of the same fit.

* **resolved**: at some split, T rises to the top (upper slope over its
  error t_up > c) and falls into the split from below (t_dn > c).  The
  splits are scanned, so c is not 2 but the (1 - alpha) point of the largest
  t_up of a flat profile with the same errors (Monte Carlo): on a profile
  that does not rise above some height, a minimum is claimed with
  probability <= alpha.
* **excluded**: T does not rise, from any split to the top, by more than
  ``depth`` times its lowest value at K_SIGMA SE (the rise of the upper line
  over its span plus K_SIGMA of its error stays below), or symmetrically does
  not fall into any split from the bottom.  Every span is tested, so the
  claim holds with probability >= 1 - Phi(-K_SIGMA) for the span where a
  rise would be.
* **undecided**: neither.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..errors import ValidationError

__all__ = ["MINIMUM_ALPHA", "MINIMUM_DEPTH", "MIN_GROUPS_ABOVE", "MIN_GROUPS_BELOW", "NULL_DRAWS", "line_fits",
           "flat_critical_value", "minimum_test"]

#: the largest chance of claiming a minimum on a profile that does not rise (one-sided, the splits scanned)
MINIMUM_ALPHA = 0.025
#: the rise (or fall) of T, relative to its lowest value, below which the profile counts as having no
#: minimum: twice the standard error of one layer group of the paper's protocol (0.6-1 %), so a smaller rise
#: could not show in figures drawn from such statistics (the paper calls its minima "obvious")
MINIMUM_DEPTH = 0.02
#: the fewest groups a fitted line spans above and below a split
MIN_GROUPS_ABOVE = 4
MIN_GROUPS_BELOW = 3
#: Monte Carlo draws of the flat profile for the critical value (its 97.5 % point to about +-0.03)
NULL_DRAWS = 4000


def _design(z, E, lo, hi):
    """The weights a of the weighted slope s = sum a_i T_i over groups lo..hi-1 and its error."""
    w = np.zeros(len(z))
    zz, ww = z[lo:hi], 1.0 / E[lo:hi] ** 2
    zb = float((ww * zz).sum() / ww.sum())
    sxx = float((ww * (zz - zb) ** 2).sum())
    w[lo:hi] = ww * (zz - zb) / sxx
    return w, 1.0 / math.sqrt(sxx)


def line_fits(z, T, E, seeds=(), min_above=MIN_GROUPS_ABOVE, min_below=MIN_GROUPS_BELOW):
    """Per split j: the upper line's slope and error (groups j..top), the
    lower line's (groups 0..j), as arrays over the splits ``j``.  Returns a dict
    with ``j``, ``up``, ``up_se``, ``dn``, ``dn_se``, ``up_fit`` (the
    upper slopes' model errors, before the seeds) and the weight matrices
    ``A_up``, ``A_dn`` (slope = A @ T)."""
    G = len(z)
    js = np.arange(min_below - 1, G - min_above + 1)
    A_up, A_dn, e_up, e_dn = [], [], [], []
    for j in js:
        a, e = _design(z, E, j, G)
        A_up.append(a), e_up.append(e)
        a, e = _design(z, E, 0, j + 1)
        A_dn.append(a), e_dn.append(e)
    A_up, A_dn = np.array(A_up).reshape(len(js), G), np.array(A_dn).reshape(len(js), G)
    fit_up, fit_dn = np.array(e_up), np.array(e_dn)
    up_se, dn_se = fit_up.copy(), fit_dn.copy()
    seeds = [(np.asarray(t, dtype=float), np.asarray(e, dtype=float)) for t, e in seeds]
    for k, j in enumerate(js):
        for rows, (lo, hi) in ((up_se, (j, G)), (dn_se, (0, j + 1))):
            vals = []
            for t, e in seeds:
                ts, es = t[lo:hi], e[lo:hi]
                if len(ts) < 2 or not (np.all(np.isfinite(ts)) and np.all(np.isfinite(es)) and np.all(es > 0)):
                    continue
                a, _ = _design(z[lo:hi], es, 0, hi - lo)
                vals.append(float(a @ ts))
            if len(vals) >= 2:
                rows[k] = max(rows[k], float(np.std(vals, ddof=1)) / math.sqrt(len(vals)))
    return {"j": js, "up": A_up @ T, "up_se": up_se, "dn": A_dn @ T, "dn_se": dn_se, "up_fit": fit_up,
            "A_up": A_up, "A_dn": A_dn}


def flat_critical_value(z, E, alpha=MINIMUM_ALPHA, draws=NULL_DRAWS, min_above=MIN_GROUPS_ABOVE,
                        min_below=MIN_GROUPS_BELOW):
    """The (1 - alpha) point of max_j t_up(j) for a flat profile at heights z
    with the groups' errors E (the fits' model errors), by Monte Carlo with a
    fixed seed: the same value every call.  It depends on z and on E only up
    to a common factor of E, and is remembered for them."""
    z, E = np.asarray(z, dtype=float), np.asarray(E, dtype=float)
    return _critical(z.tobytes(), (E / E.max()).tobytes(), float(alpha), int(draws), int(min_above), int(min_below))


@functools.lru_cache(maxsize=512)
def _critical(zb, eb, alpha, draws, min_above, min_below):
    z, E = np.frombuffer(zb), np.frombuffer(eb)
    fits = line_fits(z, np.zeros_like(z), E, (), min_above, min_below)
    noise = np.random.default_rng(0).normal(size=(draws, len(E))) * E
    t = (noise @ fits["A_up"].T) / fits["up_fit"]
    return float(np.quantile(t.max(axis=1), 1.0 - alpha))


def minimum_test(z, T, E, seeds=(), depth=MINIMUM_DEPTH, alpha=MINIMUM_ALPHA, k_sigma=2.0,
                 min_above=MIN_GROUPS_ABOVE, min_below=MIN_GROUPS_BELOW, draws=NULL_DRAWS):
    """Decide whether T(z) (groups at heights z, errors E; ``seeds``: the same
    groups' (T, E) of each seed, NaN where a seed has none) has a minimum
    (see the module).  Returns a dict: ``ok`` (True resolved, False excluded,
    None undecided), ``critical`` (c); ``t_up``, ``t_dn`` at the split of
    the strongest evidence (``z_split``); the minimum's position ``z_min``
    (the lowest point of the profile smoothed over 5 groups; ``z_min_se``
    from profiles redrawn from the errors), ``T_min`` there, ``rise`` (the
    upper line's rise from it to the top) and ``rise_se``; ``bound``: the largest rise + k_sigma SE over the spans to
    the top, relative to the lowest T (``fall_bound`` the same for falls from
    the bottom); ``z_top``."""
    z, T, E = (np.asarray(x, dtype=float) for x in (z, T, E))
    if not (z.shape == T.shape == E.shape and z.ndim == 1):
        raise ValidationError("z, T, E", f"shapes {z.shape}, {T.shape}, {E.shape}", "three 1-d arrays of one length")
    if len(z) < min_above + min_below - 1:
        raise ValidationError("z", f"{len(z)} groups", f"at least {min_above + min_below - 1} groups")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(T)) and np.all(np.isfinite(E)) and np.all(E > 0)):
        raise ValidationError("T, E", "a non-finite value or an error <= 0", "finite T and errors > 0")
    if np.any(np.diff(z) <= 0):
        raise ValidationError("z", "not increasing", "group heights in increasing order")
    fits = line_fits(z, T, E, seeds, min_above, min_below)
    c = flat_critical_value(z, E, alpha, draws, min_above, min_below)
    t_up, t_dn = fits["up"] / fits["up_se"], -fits["dn"] / fits["dn_se"]
    js = fits["j"]
    span_up, span_dn = z[-1] - z[js], z[js] - z[0]
    t_min = float(np.min(T))
    scale = abs(t_min) if t_min != 0 else float(np.max(np.abs(T)))
    ub = (fits["up"] * span_up + k_sigma * fits["up_se"] * span_up) / scale
    fb = (-fits["dn"] * span_dn + k_sigma * fits["dn_se"] * span_dn) / scale
    k = int(np.argmax(np.minimum(t_up, t_dn)))
    resolved = bool(t_up[k] > c and t_dn[k] > c)
    excluded = (not resolved) and bool(np.max(ub) < depth or np.max(fb) < depth)
    # the minimum's position: the lowest point of the profile smoothed over 5 groups, among the splits;
    # its SE the spread of that over profiles redrawn from the groups' errors
    redrawn = T + np.random.default_rng(1).normal(size=(400, len(T))) * E
    at = js[np.argmin(_smoothed(redrawn, E)[:, js], axis=1)]
    i = int(np.argmin(_smoothed(T[None], E)[0, js]))
    j = int(js[i])
    return {"ok": True if resolved else False if excluded else None, "critical": c,
            "t_up": float(t_up[k]), "t_dn": float(t_dn[k]), "z_split": float(z[js[k]]),
            "z_min": float(z[j]), "z_min_se": float(np.std(z[at])), "T_min": float(T[j]), "T_min_se": float(E[j]),
            "rise": float(fits["up"][i] * span_up[i]), "rise_se": float(fits["up_se"][i] * span_up[i]),
            "lowest": t_min, "bound": float(np.max(ub)), "z_bound": float(z[js[int(np.argmax(ub))]]),
            "fall_bound": float(np.max(fb)), "z_top": float(z[-1])}


def _smoothed(T, E, width=5):
    """Rows of T averaged over ``width`` neighbouring groups (weights 1 / E^2; fewer at the ends)."""
    w = 1.0 / E ** 2
    i = np.arange(len(E))
    band = (np.abs(i[:, None] - i[None, :]) <= width // 2) * w[None, :]
    return (T @ band.T) / band.sum(axis=1)
