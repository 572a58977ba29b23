"""The numbers the paper's findings are checked on, from seed-combined
:class:`granular.sampling.Results`: mean heights and height quantiles, the
roll centre, axis and wall velocities, the minimum of T_z(z), the maxima of
eta(z), Eq. 9 against T_z, and the comparison rule of every criterion
(:func:`gt`: "a > b" means a - b > 2 SE of the difference)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["UJ", "MM", "K_SIGMA", "as_float", "gt", "pm", "combined_se", "finite", "temperature", "energy_change",
           "monolayer_cover", "mean_height", "height_quantile", "roll_centre", "axis_wall_vz",
           "base_balance", "tz_profile_minimum", "equal_count_groups", "group_profile", "equal_count_profile",
           "tz_minimum", "count_maxima", "eq9_vs_tz"]

UJ = 1e6
MM = 1e3
K_SIGMA = 2.0


def as_float(x):
    """float(x), or nan where x is not a number."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x


def finite(*xs):
    """Whether every x is a finite number."""
    return all(math.isfinite(as_float(x)) for x in xs)


def combined_se(*ses):
    """The standard error of a sum or difference of independent estimates (a nan counts as 0)."""
    return math.sqrt(sum(as_float(s) ** 2 if math.isfinite(as_float(s)) else 0.0 for s in ses))


def gt(a, sa, b, sb, k=K_SIGMA):
    """a > b by more than k standard errors of the difference (None if undecidable)."""
    if not finite(a, b):
        return None
    return (a - b) > k * combined_se(sa, sb)


def pm(v, e, scale=1.0, unit="", digits=3):
    """``v ± e`` scaled, for the findings' numbers ("n/a" for a missing value)."""
    v = as_float(v)
    if not math.isfinite(v):
        return "n/a"
    s = f"{v * scale:.{digits}g}"
    e = as_float(e)
    if math.isfinite(e):
        s += f" ± {abs(e) * scale:.2g}"
    return s + (f" {unit}" if unit else "")


def temperature(res, a, k=3):
    """(mean, se) of T component k (0 x, 1 y, 2 z, 3 total) of species a."""
    return as_float(res.mean("T")[a, k]), as_float(res.stderr("T")[a, k])


def energy_change(res, kind, a, b=None):
    """(mean, se) energy change of species a per collision of ledger ``kind`` (with b for pairs)."""
    return res.energy_change(kind, a, b)


def monolayer_cover(n1, n2, d1, d2, radius):
    """(area fraction of the base covered by the projected discs, fraction of a
    hexagonal close-packed monolayer = that / 0.9069)."""
    area = math.pi * radius ** 2
    cover = (n1 * math.pi * d1 ** 2 / 4 + n2 * math.pi * d2 ** 2 / 4) / area
    return cover, cover / (math.pi / (2 * math.sqrt(3)))


def mean_height(res, a, z_floor=None):
    """(mean height, its se) of species a from the layer counts n_z (se from the
    per-bin errors, bins treated as independent)."""
    z = res.grid.z_centres
    n = np.nan_to_num(np.asarray(res.mean("n_z")[a], dtype=float))
    se = np.nan_to_num(np.asarray(res.stderr("n_z")[a], dtype=float))
    tot = n.sum()
    if tot <= 0:
        return float("nan"), float("nan")
    zm = float((z * n).sum() / tot)
    var = float((((z - zm) / tot) ** 2 * se ** 2).sum())
    return zm, math.sqrt(var)


def height_quantile(res, a, q=0.9):
    z_edges = res.grid.z_edges
    n = np.nan_to_num(np.asarray(res.mean("n_z")[a], dtype=float))
    c = np.cumsum(n)
    if c[-1] <= 0:
        return float("nan")
    c = c / c[-1]
    j = int(np.searchsorted(c, q))
    lo = c[j - 1] if j > 0 else 0.0
    frac = (q - lo) / max(c[j] - lo, 1e-300)
    return float(z_edges[j] + frac * (z_edges[j + 1] - z_edges[j]))


def roll_centre(res, a=None):
    """Roll centre (r, z) of species a (None = mixture) from psi, ignoring the
    outermost ring (psi there is the net flux, removed or noise)."""
    from ..observables import roll_centre as _rc

    psi = np.array(res.mean("psi")[res.n_species if a is None else a], dtype=float)
    psi[-1, :] = np.nan
    g = res.grid
    zc = g.z_centres
    psi[:, zc < 0] = np.nan
    return _rc(psi, g)


def axis_wall_vz(res, a, z_lo=0.0075, z_hi=0.06):
    """Count-weighted mean v_z (m/s, se) near the axis (r < R/4) and at the
    wall (outermost 10 % of the radius), for z_lo < z < z_hi."""
    g = res.grid
    v = np.asarray(res.mean("velocity")[a, 2], dtype=float)
    e = np.asarray(res.stderr("velocity")[a, 2], dtype=float)
    n = np.nan_to_num(np.asarray(res.mean("n_rz")[a], dtype=float))
    rc, zc = g.r_centres, g.z_centres
    zsel = (zc > z_lo) & (zc < z_hi)
    out = []
    for rsel in (rc < 0.25 * g.radius, rc > 0.9 * g.radius):
        m = rsel[:, None] & zsel[None, :] & np.isfinite(v) & (n > 0)
        w = np.where(m, n, 0.0)
        W = w.sum()
        if W <= 0:
            out.append((float("nan"), float("nan")))
            continue
        mean = float((w * np.nan_to_num(v)).sum() / W)
        se = float(math.sqrt((w ** 2 * np.nan_to_num(e) ** 2).sum()) / W)
        out.append((mean, se))
    return out


def base_balance(res, a):
    """Why species a gains or loses energy at a symmetric saw-tooth base (speed
    +-V, restitution c_b): a sphere meeting it at speed u leaves, averaged over
    the two half-cycles weighted by the relative speed, with
    <dE> = m (1 + c_b) ((1 + 3 c_b) V^2 - (1 - c_b) u^2) / 2, a gain only below
    u* = V sqrt((1 + 3 c_b) / (1 - c_b)).  Returns a dict: ``dE`` and its se
    (the ledger), ``u_eff`` (the u giving the ledger's <dE>), ``u_star``, ``V``
    and ``u_layer`` (the flux-weighted rms speed sqrt(2 T_z / m) of the lowest
    layer above the base)."""
    from ..scene import Scene

    scene = Scene.from_toml_str(res.scene_toml)
    V = float(scene.base.peak_speed)
    cb = float(np.asarray(scene.restitution.base, dtype=float).ravel()[a])
    m = float(res.species[a].mass)
    from ..observables import BASE

    dE, se = res.energy_change(BASE, a)
    u2 = ((1 + 3 * cb) * V ** 2 - 2 * dE / (m * (1 + cb))) / (1 - cb)
    z = res.grid.z_centres
    Tz = np.asarray(res.mean("T_z")[a, 2], dtype=float)
    k = int(np.nonzero((z > 0) & np.isfinite(Tz))[0][0])
    return {"dE": dE, "dE_se": se, "V": V, "u_star": V * math.sqrt((1 + 3 * cb) / (1 - cb)),
            "u_eff": math.sqrt(u2) if u2 > 0 else float("nan"), "u_layer": math.sqrt(2 * Tz[k] / m)}


def tz_profile_minimum(res, a, min_count=400.0):
    """Look for a minimum of T_z(z) (radial average) of species a.

    Reliable bins: z > 0 and at least ``min_count`` particles summed over the
    samples.  A minimum: the lowest reliable bin is neither the first nor the
    last, and T_z rises from it by > 2 SE both below (to the largest T_z
    below) and above (to the largest T_z above).  Returns a dict.
    """
    g = res.grid
    z = g.z_centres
    T = np.asarray(res.mean("T_z")[a, 2], dtype=float)
    E = np.asarray(res.stderr("T_z")[a, 2], dtype=float)
    cnt = np.nan_to_num(np.asarray(res.mean("n_z")[a], dtype=float)) * res.n_samples
    ok = (z > 0) & (cnt >= min_count) & np.isfinite(T)
    idx = np.nonzero(ok)[0]
    if len(idx) < 5:
        return {"ok": None, "text": f"only {len(idx)} reliable bins"}
    # keep the contiguous run of reliable bins from the bottom
    run = [idx[0]]
    for i in idx[1:]:
        if i == run[-1] + 1:
            run.append(i)
        else:
            break
    idx = np.array(run)
    Ts, Es = T[idx], np.nan_to_num(E[idx])
    j = int(np.argmin(Ts))
    if j == 0 or j == len(idx) - 1:
        return {"ok": False, "z_min": float(z[idx[j]]), "T_min": float(Ts[j]),
                "text": f"lowest T_z at the {'bottom' if j == 0 else 'top'} of the reliable range "
                        f"(z = {z[idx[j]] * MM:.1f} mm, up to {z[idx[-1]] * MM:.0f} mm)"}
    jb = int(np.argmax(Ts[:j]))
    ja = j + 1 + int(np.argmax(Ts[j + 1:]))
    below = (Ts[jb] - Ts[j]) > K_SIGMA * combined_se(Es[jb], Es[j])
    above = (Ts[ja] - Ts[j]) > K_SIGMA * combined_se(Es[ja], Es[j])
    return {"ok": bool(below and above), "z_min": float(z[idx[j]]), "T_min": float(Ts[j]),
            "T_min_se": float(Es[j]), "T_above": float(Ts[ja]), "T_above_se": float(Es[ja]),
            "z_above": float(z[idx[ja]]),
            "text": f"min {Ts[j] * UJ:.3g} ± {Es[j] * UJ:.2g} µJ at z = {z[idx[j]] * MM:.1f} mm; "
                    f"rises to {Ts[ja] * UJ:.3g} ± {Es[ja] * UJ:.2g} µJ at {z[idx[ja]] * MM:.0f} mm"
                    f"{'' if above else ' (rise < 2 SE)'}"}


def equal_count_groups(res, a, groups=40):
    """The grid's z layers (index arrays) of ``groups`` groups of about equal
    particle counts of species a (layers with z > 0, samples and a T_z)."""
    z = res.grid.z_centres
    T = np.asarray(res.mean("T_z")[a, 2], dtype=float)
    n = np.nan_to_num(np.asarray(res.mean("n_z")[a], dtype=float))
    idx = np.nonzero((z > 0) & np.isfinite(T) & (n > 0))[0]
    total = n[idx].sum()
    if total <= 0:
        return []
    edges = np.searchsorted(np.cumsum(n[idx]) / total, np.arange(1, groups) / groups, side="left") + 1
    return [idx[sel] for sel in np.split(np.arange(len(idx)), np.unique(edges)) if len(sel)]


def group_profile(res, a, layers, component=2, se_scale=1.0):
    """T (component ``component``) of species a in the groups of ``layers``
    (:func:`equal_count_groups`, on ``res``'s grid or one sharing its bottom
    and layer width): (z, T, se, share), the count-weighted mean height, T,
    its standard error (layers treated as independent; times ``se_scale``)
    and the group's share of the samples; NaN where ``res`` has none."""
    z = res.grid.z_centres
    T = np.asarray(res.mean("T_z")[a, component], dtype=float)
    E = np.nan_to_num(np.asarray(res.stderr("T_z")[a, component], dtype=float)) * se_scale
    n = np.nan_to_num(np.asarray(res.mean("n_z")[a], dtype=float))
    ok = (z > 0) & np.isfinite(T) & (n > 0)
    total = n[ok].sum()
    out = []
    for sel in layers:
        sel = sel[sel < len(z)]
        sel = sel[ok[sel]]
        W = n[sel].sum()
        if W <= 0:
            out.append((np.nan,) * 4)
            continue
        w = n[sel]
        out.append(((w * z[sel]).sum() / W, (w * T[sel]).sum() / W, math.sqrt((w ** 2 * E[sel] ** 2).sum()) / W,
                    W / total))
    return tuple(np.array(c, dtype=float) for c in zip(*out)) if out else (np.array([]),) * 4


def equal_count_profile(res, a, groups=40, component=2, se_scale=1.0):
    """T (component ``component``) of species a against height in layers merged
    into ``groups`` groups of about equal particle counts (z > 0): fine where
    the bed is dense, wide in its dilute top.  Returns (z, T, se, share): the
    count-weighted mean height, T (count-weighted over the group's layers), its
    standard error (layers treated as independent) and the group's share of the
    particle samples on the grid; ``se_scale`` multiplies the standard errors)."""
    return group_profile(res, a, equal_count_groups(res, a, groups), component, se_scale)


def _same_layers(res, other):
    """Whether ``other``'s grid has ``res``'s bottom, layer width and radial bins
    (grids fitted to each seed differ only in their tops)."""
    g, h = res.grid, other.grid
    n = min(len(g.z_edges), len(h.z_edges))
    return (g.r_bins == h.r_bins and n >= 2 and np.allclose(g.z_edges[:n], h.z_edges[:n], rtol=0, atol=1e-12))


def tz_minimum(res, a, groups=40, se_scale=1.0, per_seed=(), depth=None, alpha=None):
    """Decide whether T_z of species a has a minimum with height: the weighted
    line fits of :func:`granular.paper.minimum.minimum_test` on layers of equal
    counts (:func:`equal_count_profile`) over a grid that covers the bed.

    ``per_seed``: the seeds' own results combined into ``res`` (their scatter
    bounds the fits' errors from below); ``se_scale`` multiplies the standard
    errors (1 / sqrt(n): the decision n such runs would reach together);
    ``depth``, ``alpha``: the test's (None: :data:`.minimum.MINIMUM_DEPTH`,
    :data:`.minimum.MINIMUM_ALPHA`).  Returns the test's dict with ``ok`` (True resolved, False excluded, None
    undecided) and ``text``."""
    from .minimum import MIN_GROUPS_ABOVE, MIN_GROUPS_BELOW, MINIMUM_ALPHA, MINIMUM_DEPTH, minimum_test

    depth = MINIMUM_DEPTH if depth is None else float(depth)
    alpha = MINIMUM_ALPHA if alpha is None else float(alpha)

    layers = equal_count_groups(res, a, groups)
    z, T, E, share = group_profile(res, a, layers, se_scale=se_scale)
    good = np.isfinite(T) & (E > 0) if len(z) else np.zeros(0, bool)
    if good.sum() < MIN_GROUPS_ABOVE + MIN_GROUPS_BELOW - 1:
        return {"ok": None, "text": f"only {int(good.sum())} layer groups with an error"}
    layers = [l for l, g in zip(layers, good) if g]
    z, T, E, share = z[good], T[good], E[good], share[good]
    seeds = [group_profile(r, a, layers, se_scale=se_scale)[1:3] for r in per_seed if _same_layers(res, r)]
    m = minimum_test(z, T, E, seeds if len(seeds) >= 2 else (), depth=depth, alpha=alpha)
    out_top = as_float(res.outside_grid[a, 1]) if res.outside_grid is not None else float("nan")
    cover = (f"{len(z)} groups of equal counts up to {z[-1] * MM:.0f} mm, the top group holding "
             f"{100 * share[-1]:.1f} %; {100 * out_top:.2g} % above the grid")
    zse = f"{m['z_min_se'] * MM:.0f}" if m["z_min_se"] * MM >= 0.5 else "< 1"
    rise = (f"lowest at z = {m['z_min'] * MM:.0f} ± {zse} mm (T_z {m['T_min'] * UJ:.3g} ± {m['T_min_se'] * UJ:.2g} "
            f"µJ), from there to the top ({m['z_top'] * MM:.0f} mm) a rise of {m['rise'] * UJ:.3g} ± "
            f"{m['rise_se'] * UJ:.2g} µJ ({100 * m['rise'] / abs(m['T_min']):.2g} %); strongest rise from "
            f"{m['z_split'] * MM:.0f} mm: t = {m['t_up']:.2f} {'>' if m['t_up'] > m['critical'] else '<'} "
            f"{m['critical']:.2f}, falling into it t = {m['t_dn']:.3g}")
    bound = (f"rise + 2 SE at most {100 * m['bound']:.3g} % of the lowest T_z ({m['lowest'] * UJ:.3g} µJ) over every "
             f"span to the top (largest from {m['z_bound'] * MM:.0f} mm), "
             f"{'<' if m['bound'] < depth else '>'} {100 * depth:g} %")
    if m["ok"] is False and m["bound"] >= depth:
        bound = f"no fall into any split: fall + 2 SE at most {100 * m['fall_bound']:.2g} % of the lowest T_z"
    m["text"] = f"{rise}; {bound}; {cover}"
    return m


def count_maxima(res, a, k_sigma=3.0, min_count=400.0):
    """1 or 2: whether eta_a(z) (3-layer running mean) has two significant maxima."""
    eta = np.asarray(res.mean("eta_z")[a], dtype=float)
    se = np.nan_to_num(np.asarray(res.stderr("eta_z")[a], dtype=float))
    cnt = np.nan_to_num(np.asarray(res.mean("n_z")[a], dtype=float)) * res.n_samples
    ok = np.isfinite(eta) & (cnt >= min_count)
    idx = np.nonzero(ok)[0]
    if len(idx) < 5:
        return None
    e = np.where(ok, eta, np.nan)
    sm = np.convolve(np.nan_to_num(e), np.ones(3) / 3, mode="same")
    ss = np.sqrt(np.convolve(se ** 2, np.ones(3), mode="same")) / 3
    good = ok & np.roll(ok, 1) & np.roll(ok, -1)
    ids = np.nonzero(good)[0]
    for ii, i in enumerate(ids):
        for j in ids[ii + 2:]:
            between = [k for k in ids if i < k < j]
            if not between:
                continue
            kmin = min(between, key=lambda k: sm[k])
            if (sm[i] - sm[kmin] > k_sigma * math.hypot(ss[i], ss[kmin])
                    and sm[j] - sm[kmin] > k_sigma * math.hypot(ss[j], ss[kmin])):
                return 2
    return 1


def eq9_vs_tz(res, a):
    """Eq. 9 temperature vs the count-weighted T_z over the fit window."""
    fit = res.eq9(a)
    if not fit.ok:
        return {"ok": None, "text": f"no Eq. 9 fit ({fit.reason})"}
    g = res.grid
    z = g.z_centres
    sel = (z >= fit.window[0] - 1e-12) & (z <= fit.window[1] + 1e-12)
    T = np.asarray(res.mean("T_z")[a, 2], dtype=float)[sel]
    E = np.nan_to_num(np.asarray(res.stderr("T_z")[a, 2], dtype=float)[sel])
    n = np.nan_to_num(np.asarray(res.mean("n_z")[a], dtype=float)[sel])
    m = np.isfinite(T) & (n > 0)
    if not m.any():
        return {"ok": None, "text": "no T_z in the window"}
    w = n[m] / n[m].sum()
    tz = float((w * T[m]).sum())
    tz_se = float(math.sqrt((w ** 2 * E[m] ** 2).sum()))
    diff = fit.temperature - tz
    tol = max(K_SIGMA * combined_se(fit.temperature_stderr, tz_se), 0.2 * abs(tz))
    ok = abs(diff) <= tol
    return {"ok": bool(ok), "T9": fit.temperature, "T9_se": fit.temperature_stderr, "Tz": tz, "Tz_se": tz_se,
            "ratio": fit.temperature / tz if tz else float("nan"),
            "text": f"Eq. 9 {fit.temperature * UJ:.3g} ± {fit.temperature_stderr * UJ:.2g} vs T_z "
                    f"{tz * UJ:.3g} ± {tz_se * UJ:.2g} µJ ({fit.window[0] * MM:.0f}-{fit.window[1] * MM:.0f} mm, "
                    f"ratio {fit.temperature / tz:.2f})"}
