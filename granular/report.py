"""The reproduction report: report/index.html + PNG figures + findings table.

:func:`write_report` takes the state points of :func:`granular.reproduce.reproduce`
(each with its seed-combined :class:`granular.sampling.Results`) and writes

* Figs. 2-12 and Table I of Krouskop & Talbot, drawn by :mod:`granular.plots`;
* a table of the paper's qualitative findings, each checked against our
  numbers by a stated criterion (status "reproduced", "not reproduced", or
  "inconclusive" when the data cannot decide -- never dropped);
* the wall-stabiliser threshold study, per-run timings and a summary of
  every state point;
* ``findings.json`` and ``summary.json`` with the same numbers.

Every check uses the combined standard errors (see
:func:`granular.reproduce.combine_results`); "a > b" means a - b > 2 SE of
the difference.
"""

from __future__ import annotations

import html
import json
import math
import shutil
import traceback
from pathlib import Path

import numpy as np

__all__ = ["write_report", "write_timing_footer", "compute_findings", "monolayer_cover",
           "mean_height", "roll_centre", "FIGURES"]

UJ = 1e6
MM = 1e3
K_SIGMA = 2.0
PLACEHOLDER = "<!--GRANULAR-TOTAL-TIME-->"

FIGURES = {
    "fig02": "Fig. 2: velocity field of (a) component 1 and (b) component 2; n1 = 525, n2 = 270, "
             "d2/d1 = 0.8, m2/m1 = 0.512. Grey lines: stream function; red cross: roll centre.",
    "fig03": "Fig. 3: packing fraction maps eta(r, z) of (a) component 1 and (b) component 2 (conditions of Fig. 2).",
    "fig04": "Fig. 4: packing fraction against height for the three compositions of study A; "
             "inset ln eta with the Eq. 9 fit window.",
    "fig05": "Fig. 5: maps of T_x, T_y, T_z of component 1 (conditions of Fig. 2).",
    "fig06": "Fig. 6: T_x, T_y, T_z against height of (a) component 1 and (b) component 2 for the three compositions.",
    "fig07": "Fig. 7: mean energy change per collision against m2/m1: (a) wall and base, (b) intra- and "
             "inter-component pair collisions; lines: Eq. 7 with the measured temperatures.",
    "fig08": "Fig. 8: packing fraction against height for the five mass ratios (inset ln eta).",
    "fig09": "Fig. 9: T_z against height for the five mass ratios; horizontal lines: Eq. 9 temperature.",
    "fig10": "Fig. 10: mean energy change per collision against d2/d1 (as Fig. 7).",
    "fig11": "Fig. 11: packing fraction against height for the four size ratios (inset ln eta).",
    "fig12": "Fig. 12: T_z against height for the four size ratios; horizontal lines: Eq. 9 temperature.",
    "table1": "Table I: collision rates (s^-1 per particle) for the four size ratios.",
}


# --------------------------------------------------------------------------
# small numeric helpers
# --------------------------------------------------------------------------

def _f(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x


def _fin(*xs):
    return all(math.isfinite(_f(x)) for x in xs)


def _se(*ses):
    return math.sqrt(sum(_f(s) ** 2 if math.isfinite(_f(s)) else 0.0 for s in ses))


def _gt(a, sa, b, sb, k=K_SIGMA):
    """a > b by more than k standard errors of the difference (None if undecidable)."""
    if not _fin(a, b):
        return None
    return (a - b) > k * _se(sa, sb)


def _pm(v, e, scale=1.0, unit="", digits=3):
    v = _f(v)
    if not math.isfinite(v):
        return "n/a"
    s = f"{v * scale:.{digits}g}"
    e = _f(e)
    if math.isfinite(e):
        s += f" ± {abs(e) * scale:.2g}"
    return s + (f" {unit}" if unit else "")


def _T(res, a, k=3):
    """(mean, se) of T component k (0 x, 1 y, 2 z, 3 total) of species a."""
    return _f(res.mean("T")[a, k]), _f(res.stderr("T")[a, k])


def _dE(res, kind, a, b=None):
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
    from .observables import roll_centre as _rc

    psi = np.array(res.mean("psi")[res.n_species if a is None else a], dtype=float)
    psi[-1, :] = np.nan
    g = res.grid
    zc = g.z_centres
    psi[:, zc < 0] = np.nan
    return _rc(psi, g)


def _axis_wall_vz(res, a, z_lo=0.0075, z_hi=0.06):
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


def _tz_profile_minimum(res, a, min_count=400.0):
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
    below = (Ts[jb] - Ts[j]) > K_SIGMA * _se(Es[jb], Es[j])
    above = (Ts[ja] - Ts[j]) > K_SIGMA * _se(Es[ja], Es[j])
    return {"ok": bool(below and above), "z_min": float(z[idx[j]]), "T_min": float(Ts[j]),
            "T_min_se": float(Es[j]), "T_above": float(Ts[ja]), "T_above_se": float(Es[ja]),
            "z_above": float(z[idx[ja]]),
            "text": f"min {Ts[j] * UJ:.3g} ± {Es[j] * UJ:.2g} uJ at z = {z[idx[j]] * MM:.1f} mm; "
                    f"rises to {Ts[ja] * UJ:.3g} ± {Es[ja] * UJ:.2g} uJ at {z[idx[ja]] * MM:.0f} mm"
                    f"{'' if above else ' (rise < 2 SE)'}"}


def _count_maxima(res, a, k_sigma=3.0, min_count=400.0):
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


def _eq9_vs_tz(res, a):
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
    tol = max(K_SIGMA * _se(fit.temperature_stderr, tz_se), 0.2 * abs(tz))
    ok = abs(diff) <= tol
    return {"ok": bool(ok), "T9": fit.temperature, "T9_se": fit.temperature_stderr, "Tz": tz, "Tz_se": tz_se,
            "ratio": fit.temperature / tz if tz else float("nan"),
            "text": f"Eq. 9 {fit.temperature * UJ:.3g} ± {fit.temperature_stderr * UJ:.2g} vs T_z "
                    f"{tz * UJ:.3g} ± {tz_se * UJ:.2g} uJ ({fit.window[0] * MM:.0f}-{fit.window[1] * MM:.0f} mm, "
                    f"ratio {fit.temperature / tz:.2f})"}


# --------------------------------------------------------------------------
# findings
# --------------------------------------------------------------------------

def _status(flags, max_undecided=0.2):
    """Any False -> "not reproduced"; else all decided True (undecidable
    cases, None, at most ``max_undecided`` of them) -> "reproduced"; else
    "inconclusive"."""
    flags = list(flags)
    if any(f is False for f in flags):
        return "not reproduced"
    n_none = sum(f is None for f in flags)
    if flags and n_none < len(flags) and n_none <= max_undecided * len(flags):
        return "reproduced"
    return "inconclusive"


def _finding(fid, section, claim, criterion, flags, numbers):
    return {"id": fid, "section": section, "finding": claim, "criterion": criterion,
            "status": _status(flags), "numbers": numbers}


def compute_findings(points):
    """List of finding dicts (id, section, finding, criterion, status, numbers)."""
    from .observables import BASE, PAIR, WALL

    by = {"A": [], "B": [], "C": []}
    for p in points:
        if p["point"].study in by and p["results"] is not None:
            by[p["point"].study].append(p)
    A = sorted(by["A"], key=lambda p: -p["point"].value)      # n1 = 525, 350, 175
    B = sorted(by["B"], key=lambda p: p["point"].value)       # m2/m1 ascending
    C = sorted(by["C"], key=lambda p: p["point"].value)       # d2/d1 ascending
    out = []

    def guard(fn):
        try:
            out.append(fn())
        except Exception as e:  # noqa: BLE001 - a failing check is reported, not hidden
            out.append(_finding(fn.__name__, "", fn.__doc__ or fn.__name__, "",
                                [None], f"check failed: {type(e).__name__}: {e}"))

    def f_t1_gt_t2():
        """A: T1 > T2 at every composition (Fig. 6)."""
        flags, nums = [], []
        for p in A:
            r = p["results"]
            (t1, s1), (t2, s2) = _T(r, 0), _T(r, 1)
            (z1, zs1), (z2, zs2) = _T(r, 0, 2), _T(r, 1, 2)
            flags.append(_gt(t1, s1, t2, s2))
            nums.append(f"{p['point'].label}: T1 = {_pm(t1, s1, UJ)}, T2 = {_pm(t2, s2, UJ)} uJ "
                        f"(T_z: {_pm(z1, zs1, UJ)} vs {_pm(z2, zs2, UJ)})")
        return _finding("T1>T2", "III A 3", "The temperatures of component 1 are greater than those of "
                        "component 2 in all the systems, particularly in the z-direction.",
                        "T1 - T2 > 2 SE (Eq. 6b, all particles) at each of the 3 compositions", flags,
                        "; ".join(nums))
    guard(f_t1_gt_t2)

    def f_anisotropy():
        """A: T_z > T_x ~ T_y."""
        flags, nums = [], []
        for p in A:
            r = p["results"]
            for a in range(r.n_species):
                (tx, sx), (ty, sy), (tz, sz) = _T(r, a, 0), _T(r, a, 1), _T(r, a, 2)
                big = max(tx, ty)
                f1 = _gt(tz, sz, big, sx if tx >= ty else sy)
                f2 = None if not _fin(tx, ty) else (abs(tx - ty) <= max(K_SIGMA * _se(sx, sy),
                                                                        0.05 * 0.5 * (tx + ty)))
                flags += [f1, f2]
                nums.append(f"{p['point'].label} comp {a + 1}: T_x {_pm(tx, sx, UJ)}, T_y {_pm(ty, sy, UJ)}, "
                            f"T_z {_pm(tz, sz, UJ)} uJ")
        return _finding("Tz>Tx~Ty", "III A 3", "The temperature in the z-direction is larger than in the "
                        "other two; T_x and T_y differ only slightly.",
                        "T_z - max(T_x, T_y) > 2 SE and |T_x - T_y| <= max(2 SE, 5 %), every A point and "
                        "component (whole-system averages)", flags, "; ".join(nums))
    guard(f_anisotropy)

    def _minimum(pts, fid, section, claim):
        flags, nums = [], []
        for p in pts:
            r = p["results"]
            for a in range(r.n_species):
                m = _tz_profile_minimum(r, a)
                flags.append(m["ok"])
                tag = {True: "yes", False: "NO", None: "?"}[m["ok"]]
                nums.append(f"{p['point'].label} comp {a + 1} [{tag}]: {m['text']}")
        return _finding(fid, section, claim,
                        "radially averaged T_z(z): lowest value strictly inside the bins holding >= 400 "
                        "particle-samples, with T_z higher by > 2 SE both below and above it; every point and "
                        "component", flags, "; ".join(nums))

    guard(lambda: _minimum(A, "Tz-minimum-A", "III A 3",
                           "T_z has a minimum as height increases (Fig. 6)."))
    guard(lambda: _minimum(B + [p for p in C if p["point"].value != 1.0], "Tz-minimum-BC", "III B 3, III C 3",
                           "A minimum of T_z with height for each system and component (Figs. 9, 12)."))

    def f_convection():
        """A: convection up the axis and down the wall; roll centre ~ (50, 40) mm."""
        p = A[0]
        r = p["results"]
        flags, nums = [], []
        for a in range(r.n_species):
            (ax, axs), (wl, wls) = _axis_wall_vz(r, a)
            flags += [_gt(ax, axs, 0.0, 0.0), _gt(0.0, 0.0, wl, wls)]
            rc = roll_centre(r, a)
            seeds = [roll_centre(s, a) for s in p["per_seed"]] if len(p["per_seed"]) > 1 else []
            near = None if not _fin(rc.r, rc.z) else (abs(rc.r - 0.05) <= 0.015 and abs(rc.z - 0.04) <= 0.015)
            flags.append(near)
            sd = (" (seeds: " + ", ".join(f"({s.r * MM:.0f}, {s.z * MM:.0f})" for s in seeds) + ")") if seeds else ""
            nums.append(f"comp {a + 1}: v_z axis {_pm(ax, axs, 1e3, 'mm/s')}, wall {_pm(wl, wls, 1e3, 'mm/s')}; "
                        f"roll centre r = {rc.r * MM:.0f} mm, z = {rc.z * MM:.0f} mm{sd}")
        return _finding("convection", "III A 1", "Both components rise in the centre and fall at the walls; "
                        "the centre of the convection roll is at r ~ 50 mm, z ~ 40 mm (Fig. 2).",
                        "count-weighted v_z over 7.5 < z < 60 mm: > 2 SE above 0 for r < R/4 and below 0 for "
                        "r > 0.9 R; roll centre (extremum of psi) within 15 mm of (50, 40) mm in r and z; "
                        "n1 = 525, n2 = 270", flags, "; ".join(nums))
    guard(f_convection)

    def f_heights():
        """A: component 2 reaches greater heights."""
        flags, nums = [], []
        for p in A:
            r = p["results"]
            (z1, s1), (z2, s2) = mean_height(r, 0), mean_height(r, 1)
            q1, q2 = height_quantile(r, 0), height_quantile(r, 1)
            zmax = [float(r.grid.z_centres[int(np.nanargmax(r.mean("eta_z")[a]))]) for a in range(2)]
            flags.append(_gt(z2, s2, z1, s1))
            nums.append(f"{p['point'].label}: mean z {_pm(z1, s1, MM)} vs {_pm(z2, s2, MM)} mm, 90 % below "
                        f"{q1 * MM:.1f} vs {q2 * MM:.1f} mm, max of eta at {zmax[0] * MM:.1f} / {zmax[1] * MM:.1f} mm")
        return _finding("heights", "III A 2", "While the maximum density occurs at the same point for both "
                        "components, component 2 obtains a greater height than component 1.",
                        "mean height of component 2 above that of component 1 by > 2 SE, all A points "
                        "(heights of the maxima of eta listed)", flags, "; ".join(nums))
    guard(f_heights)

    def f_a_decrease():
        """A: temperatures decrease as the fraction of component 1 decreases."""
        if len(A) < 2:
            return _finding("A-T-decrease", "III A 3", "", "", [None], "missing points")
        flags, nums = [], []
        for a in range(2):
            (t0, s0), (t1, s1) = _T(A[0]["results"], a), _T(A[-1]["results"], a)
            flags.append(_gt(t0, s0, t1, s1))
            nums.append(f"comp {a + 1}: " + ", ".join(f"{p['point'].label.split(',')[0]}: "
                                                      f"{_pm(*_T(p['results'], a), UJ)}" for p in A) + " uJ")
        return _finding("A-T-decrease", "III A 3", "The temperatures decrease as the relative proportion of the "
                        "larger particles is decreased.",
                        "T_a(n1 = 525) - T_a(n1 = 175) > 2 SE for both components", flags, "; ".join(nums))
    guard(f_a_decrease)

    def f_t1_min_mass():
        """B: T1 has a minimum against the mass ratio."""
        vals = [(p["point"].value,) + _T(p["results"], 0) for p in B]
        zvals = [(p["point"].value,) + _T(p["results"], 0, 2) for p in B]
        nums = ("T1: " + ", ".join(f"{m:g}: {_pm(t, s, UJ)}" for m, t, s in vals) + " uJ; T1_z: "
                + ", ".join(f"{m:g}: {_pm(t, s, UJ)}" for m, t, s in zvals) + " uJ")
        if len(vals) < 3:
            return _finding("T1-min-mass", "III B 3", "", "", [None], nums)
        T = np.array([v[1] for v in vals])
        j = int(np.nanargmin(T))
        flags = [0 < j < len(vals) - 1]
        if flags[0]:
            flags += [_gt(vals[0][1], vals[0][2], vals[j][1], vals[j][2]),
                      _gt(vals[-1][1], vals[-1][2], vals[j][1], vals[j][2])]
        nums += f"; lowest T1 at m2/m1 = {vals[j][0]:g}"
        return _finding("T1-min-mass", "III B 3", "The temperature of component 1 goes through a minimum as the "
                        "mass ratio decreases.",
                        "the lowest T1 (Eq. 6b) is at an interior mass ratio and > 2 SE below T1 at both "
                        "m2/m1 = 0.01 and 1", flags, nums)
    guard(f_t1_min_mass)

    def f_t2_mass():
        """B: T2 decreases as the mass ratio decreases."""
        vals = [(p["point"].value,) + _T(p["results"], 1) for p in B]
        nums = "T2: " + ", ".join(f"{m:g}: {_pm(t, s, UJ)}" for m, t, s in vals) + " uJ"
        flags = [_gt(vals[i + 1][1], vals[i + 1][2], vals[i][1], vals[i][2]) for i in range(len(vals) - 1)]
        return _finding("T2-mass", "III B 3", "The temperature of component 2 decreases as the mass ratio "
                        "decreases (approximately proportional to its mass).",
                        "T2 higher by > 2 SE at each larger mass ratio (4 steps)", flags, nums)
    guard(f_t2_mass)

    def f_de21_sign():
        """B: sign of <dE_2>_1 against the mass ratio."""
        nums, signs = [], {}
        for p in B:
            m, s = _dE(p["results"], PAIR, 1, 0)
            signs[p["point"].value] = (m, s)
            nums.append(f"{p['point'].value:g}: {_pm(m, s, UJ)}")
        gain = [_gt(m, s, 0.0, 0.0) for v, (m, s) in signs.items() if v <= 0.5]
        flags = [any(g is True for g in gain) if gain else None]
        if 1.0 in signs:
            flags.append(_gt(0.0, 0.0, *signs[1.0]))
        return _finding("dE21-sign", "III B 1", "Component 2 may lose or gain energy in collisions with "
                        "component 1 depending on the mass ratio: it gains around m2/m1 <~ 0.5 "
                        "(the paper: 0.5 in the conclusions, 0.125 and 0.01 in Sec. III B 2).",
                        "<dE_2>_1 > 0 by 2 SE at some m2/m1 <= 0.5, and < 0 by 2 SE at m2/m1 = 1",
                        flags, "<dE_2>_1 (uJ): " + ", ".join(nums))
    guard(f_de21_sign)

    def f_two_maxima():
        """B: two maxima of eta_2(z) for m2/m1 <= 0.25, one above."""
        flags, nums = [], []
        for p in B:
            n_max = _count_maxima(p["results"], 1)
            want = 2 if p["point"].value <= 0.25 else 1
            flags.append(None if n_max is None else (n_max >= 2) == (want == 2))
            nums.append(f"{p['point'].value:g}: {'?' if n_max is None else n_max} maxim"
                        f"{'um' if n_max == 1 else 'a'} (paper: {want})")
        return _finding("eta2-two-maxima", "III B 2", "For mass ratios of 0.25 and below, the packing fraction "
                        "of component 2 has two local maxima (one near the base, one rising with decreasing "
                        "mass ratio); a single maximum above.",
                        "two maxima = two heights whose 3-layer mean packing fraction exceeds that of a layer "
                        "between them by > 3 SE each (layers with >= 400 particle-samples)", flags,
                        "eta_2(z): " + ", ".join(nums))
    guard(f_two_maxima)

    def f_losses_mass():
        """B: component 1 loses in inter-component and both lose in intra-component collisions."""
        flags, nums = [], []
        for p in B:
            r = p["results"]
            d12, d11, d22 = _dE(r, PAIR, 0, 1), _dE(r, PAIR, 0, 0), _dE(r, PAIR, 1, 1)
            flags += [_gt(0.0, 0.0, *d12), _gt(0.0, 0.0, *d11), _gt(0.0, 0.0, *d22)]
            nums.append(f"{p['point'].value:g}: <dE1>2 {_pm(*d12, UJ)}, <dE1>1 {_pm(*d11, UJ)}, "
                        f"<dE2>2 {_pm(*d22, UJ)}")
        return _finding("losses-mass", "III B 1", "Component 1 loses energy in inter-component collisions at all "
                        "mass ratios; intra-component collisions are losses for both components.",
                        "each of <dE_1>_2, <dE_1>_1, <dE_2>_2 < 0 by 2 SE at every mass ratio", flags,
                        "(uJ) " + "; ".join(nums))
    guard(f_losses_mass)

    def f_boundaries():
        """All: the wall takes energy, the base gives energy."""
        flags, bad = [], []
        for p in A + B + C:
            r = p["results"]
            for a in range(r.n_species):
                w, b = _dE(r, WALL, a), _dE(r, BASE, a)
                fw, fb = _gt(0.0, 0.0, *w), _gt(*b, 0.0, 0.0)
                flags += [fw, fb]
                if fw is not True or fb is not True:
                    bad.append(f"{p['point'].study} {p['point'].label} comp {a + 1}: wall {_pm(*w, UJ)}, "
                               f"base {_pm(*b, UJ)} uJ")
        n = len(flags) // 2
        return _finding("boundaries", "III B 1, III C 1", "Both components lose energy on collision with the wall "
                        "and gain energy on collision with the base (Figs. 7a, 10a).",
                        "<dE>_wall < 0 and <dE>_base > 0 by 2 SE for every point and component",
                        flags, f"{n} (point, component) pairs; exceptions: " + ("; ".join(bad) or "none"))
    guard(f_boundaries)

    def f_size_temps():
        """C: both temperatures rise as the size ratio falls."""
        flags, nums = [], []
        for a in range(2):
            vals = [(p["point"].value,) + _T(p["results"], a) for p in C]      # ascending d
            if len(vals) >= 2:
                flags.append(_gt(vals[0][1], vals[0][2], vals[-1][1], vals[-1][2]))
                for i in range(len(vals) - 1):   # smaller d must not be colder by > 2 SE
                    flags.append(not _gt(vals[i + 1][1], vals[i + 1][2], vals[i][1], vals[i][2]))
            nums.append(f"T{a + 1}: " + ", ".join(f"{d:g}: {_pm(t, s, UJ)}" for d, t, s in vals) + " uJ")
        return _finding("size-temps", "III C 3", "The temperatures of both the large and the small particles "
                        "increase as the size ratio decreases.",
                        "T_a(0.1) - T_a(1.0) > 2 SE and no step to a smaller size ratio colder by > 2 SE, "
                        "both components", flags, "; ".join(nums))
    guard(f_size_temps)

    def f_de12_size():
        """C: component 1 gains energy from component 2 at small size ratio."""
        vals = [(p["point"].value,) + _dE(p["results"], PAIR, 0, 1) for p in C]
        small = [v for v in vals if v[0] == min(v[0] for v in vals)]
        flags = [_gt(small[0][1], small[0][2], 0.0, 0.0)] if small else [None]
        return _finding("dE12-size", "III C 1", "The inter-component collisions do not result in an energy loss "
                        "for component 1 at all size ratios: the smaller the size ratio, the more energy "
                        "component 1 gains per collision with component 2.",
                        "<dE_1>_2 > 0 by 2 SE at d2/d1 = 0.1", flags,
                        "<dE_1>_2 (uJ): " + ", ".join(f"{d:g}: {_pm(m, s, UJ)}" for d, m, s in vals))
    guard(f_de12_size)

    def f_rates_size():
        """C / Table I: pair rates fall and wall rates rise as the size ratio falls."""
        if len(C) < 2:
            return _finding("rates-size", "III C, IV", "", "", [None], "missing points")
        big, small = C[-1]["results"].table_i(), C[0]["results"].table_i()
        flags, nums = [], []
        for a in range(2):
            pb = big[a]["intra"] + big[a]["inter"]
            ps = small[a]["intra"] + small[a]["inter"]
            pbe = _se(big[a]["intra_stderr"], big[a]["inter_stderr"])
            pse = _se(small[a]["intra_stderr"], small[a]["inter_stderr"])
            flags += [_gt(pb, pbe, ps, pse), _gt(small[a]["wall"], small[a]["wall_stderr"],
                                                big[a]["wall"], big[a]["wall_stderr"])]
            nums.append(f"comp {a + 1}: pair {_pm(pb, pbe)} -> {_pm(ps, pse)} /s, wall "
                        f"{_pm(big[a]['wall'], big[a]['wall_stderr'])} -> {_pm(small[a]['wall'], small[a]['wall_stderr'])} /s")
        return _finding("rates-size", "III C 3, IV", "The particle-particle and particle-boundary collision rates "
                        "decrease and increase, respectively, as the size ratio decreases (Table I).",
                        "from d2/d1 = 1 to 0.1: pair rate per particle lower and wall rate higher, each by > 2 SE, "
                        "both components", flags, "; ".join(nums))
    guard(f_rates_size)

    def f_eq9():
        """Eq. 9 agrees with T_z at height (all but the smallest size ratio)."""
        flags, nums, small = [], [], []
        seen = set()
        for p in A + B + C:
            key = (p["point"].study, p["point"].value)
            r = p["results"]
            if id(r) in seen:
                continue
            seen.add(id(r))
            for a in range(r.n_species):
                e = _eq9_vs_tz(r, a)
                tag = {True: "agree", False: "DISAGREE", None: "?"}[e["ok"]]
                line = f"{key[0]} {p['point'].label} comp {a + 1} [{tag}]: {e['text']}"
                if p["point"].study == "C" and p["point"].value < 0.5:
                    small.append(line)
                else:
                    flags.append(e["ok"])
                    nums.append(line)
        n_ok = sum(f is True for f in flags)
        return _finding("eq9", "III B 3, III C 3", "The temperature from the decay of the packing fraction "
                        "(Eq. 9) coincides with T_z at large heights, for each system except the smallest "
                        "size ratio.",
                        "|T_Eq9 - T_z| <= max(2 SE, 20 %), T_z count-weighted over the Eq. 9 fit window; every "
                        "(point, component) except d2/d1 = 0.1 (listed separately: the paper reports "
                        "disagreement there)", flags,
                        f"{n_ok}/{len(flags)} agree; " + "; ".join(nums) + " || d2/d1 = 0.1: " + "; ".join(small))
    guard(f_eq9)

    def f_eq7_intra():
        """Eq. 7 is near-quantitative for intra-component collisions."""
        flags, nums = [], []
        for p in B + [q for q in C if q["point"].value >= 0.5 and q["point"].value != 1.0]:
            r = p["results"]
            for a in range(2):
                m, s = _dE(r, PAIR, a, a)
                th = r.eq7(a, a)
                ok = None if not _fin(m, th) else abs(m - th) <= max(0.3 * abs(th), K_SIGMA * _f(s))
                flags.append(ok)
                nums.append(f"{p['point'].study} {p['point'].label} <dE{a + 1}>{a + 1}: sim {_pm(m, s, UJ)}, "
                            f"Eq. 7 {th * UJ:.3g}")
        return _finding("eq7-intra", "III B 1, III C 1", "Eq. 7 with the measured temperatures is in near "
                        "quantitative agreement with the simulation for intra-component collisions.",
                        "|sim - Eq. 7| <= max(30 % of Eq. 7, 2 SE) for <dE_a>_a, studies B and C (d2/d1 >= 0.5)",
                        flags, "(uJ) " + "; ".join(nums))
    guard(f_eq7_intra)

    def f_mix_mass():
        """B: overall temperature decreases with the mass ratio."""
        vals = []
        for p in B:
            r = p["results"]
            n = r.counts.astype(float)
            T = np.array([_T(r, a)[0] for a in range(2)])
            S = np.array([_T(r, a)[1] for a in range(2)])
            vals.append((p["point"].value, float((n * T).sum() / n.sum()),
                         float(math.sqrt(((n * S) ** 2).sum()) / n.sum())))
        flags = [_gt(vals[-1][1], vals[-1][2], vals[0][1], vals[0][2])] if len(vals) > 1 else [None]
        return _finding("mix-mass", "IV", "As the mass ratio decreases, the overall temperature of the system "
                        "decreases.", "number-weighted mean of T1, T2 at m2/m1 = 1 above that at 0.01 by > 2 SE",
                        flags, "T_mix: " + ", ".join(f"{m:g}: {_pm(t, s, UJ)}" for m, t, s in vals) + " uJ")
    guard(f_mix_mass)
    return out


# --------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------

def _labels(pts, kind):
    if kind == "A":
        return [p["point"].label for p in pts]
    return [p["point"].label for p in pts]


_Z_FIELDS = ("eta_rz", "eta_z", "n_rz", "n_z", "T_rz", "T_z", "velocity", "T_fluct_rz", "T_fluct_z", "psi")


def trim_height(res, min_count=20.0):
    """A copy of ``res`` on a grid cut above the last layer holding >= ``min_count``
    particle-samples of any species (+2 layers): figures without an empty top."""
    import attrs

    from .observables import Estimate, Grid

    g = res.grid
    if "n_z" not in res:
        return res
    cnt = np.nan_to_num(np.asarray(res.mean("n_z"), dtype=float)).sum(axis=0) * res.n_samples
    idx = np.nonzero(cnt >= min_count)[0]
    k = int(idx[-1]) + 3 if len(idx) else g.z_bins
    if k >= g.z_bins:
        return res
    grid = Grid(g.radius, r_bins=g.r_bins, z_max=g.z_min + k * g.dz, z_bins=k, z_min=g.z_min) \
        if g.radius is not None else Grid.slab(g.area, z_max=g.z_min + k * g.dz, z_bins=k, z_min=g.z_min)
    fields = dict(res.fields)
    for name in _Z_FIELDS:
        if name in fields:
            e = fields[name]
            fields[name] = Estimate(np.asarray(e.mean)[..., :k], np.asarray(e.stderr)[..., :k])
    return attrs.evolve(res, grid=grid, fields=fields)


def _render_task(tmp, name, fn, args, kwargs):
    """Draw one figure into its own directory; returns (name, [paths])."""
    from . import plots

    d = Path(tmp) / name
    d.mkdir(parents=True, exist_ok=True)
    if fn == "summary_T":
        return name, [_summary_temperature_figure(*args, d / "f.png")]
    return name, list(getattr(plots, fn)(*args, d, **kwargs))


def _figure_tasks(points):
    def study(s, reverse=True):
        pts = [p for p in points if p["point"].study == s and p["results"] is not None]
        return sorted(pts, key=lambda p: p["point"].value, reverse=reverse)

    A, B, C, W = study("A"), study("B"), study("C"), study("W")
    res = lambda pts: [trim_height(p["results"]) for p in pts]  # noqa: E731
    lab = lambda pts: [p["point"].label for p in pts]  # noqa: E731
    t = []
    if A:
        a1 = trim_height(A[0]["results"])
        t += [("fig02", "plot_velocity_field", (a1,), {"name": "f.png"}),
              ("fig03", "plot_packing_maps", (a1,), {"name": "f.png"}),
              ("fig04", "overlay_packing_profiles", (res(A), lab(A)), {"name": "f.png"}),
              ("fig05", "plot_temperature_maps", (a1,), {"species": 0}),
              ("fig06", "overlay_temperature_profiles", (res(A), lab(A)),
               {"component": "all", "name": "f.png", "eq9": False})]
    if B:
        t += [("fig07", "overlay_energy_changes", (res(B), [p["point"].value for p in B]),
               {"xlabel": "m2/m1", "name": "f.png"}),
              ("fig08", "overlay_packing_profiles", (res(B), lab(B)), {"name": "f.png"}),
              ("fig09", "overlay_temperature_profiles", (res(B), lab(B)), {"component": "z", "name": "f.png"})]
    if C:
        t += [("fig10", "overlay_energy_changes", (res(C), [p["point"].value for p in C]),
               {"xlabel": "d2/d1", "name": "f.png"}),
              ("fig11", "overlay_packing_profiles", (res(C), lab(C)), {"name": "f.png"}),
              ("fig12", "overlay_temperature_profiles", (res(C), lab(C)), {"component": "z", "name": "f.png"}),
              ("table1", "overlay_collision_table", (res(C), [f"{p['point'].value:g}" for p in C]),
               {"name": "f.png", "row_title": "Size ratio"})]
    if W:
        t += [("wall_eta", "overlay_packing_profiles", (res(W), lab(W)), {"name": "f.png"}),
              ("wall_Tz", "overlay_temperature_profiles", (res(W), lab(W)), {"component": "z", "name": "f.png"})]
    if B and C:
        strip = lambda pts: [{"point": p["point"], "results": p["results"]} for p in pts]  # noqa: E731
        t.append(("summary_T", "summary_T", (strip(study("B", False)), strip(study("C", False))), {}))
    return t


def _make_figures(out, points, errors, processes=1):
    """Render every figure (in ``processes`` worker processes if > 1); returns {name: file}."""
    tmp = out / "_tmp_fig"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(exist_ok=True)
    tasks = _figure_tasks(points)
    made = {}

    def collect(name, paths):
        png = [Path(x) for x in paths if str(x).endswith(".png")]
        target = out / f"{name}.png"
        if png:
            shutil.move(str(png[0]), target)
            made[name] = target.name
        for extra in paths:
            if str(extra).endswith(".md") and Path(extra).exists():
                shutil.move(str(extra), out / f"{name}.md")

    def fail(name, e, tb):
        errors.append(f"{name}: {type(e).__name__}: {e}\n{tb}")

    if processes > 1 and len(tasks) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=min(processes, len(tasks)),
                                 mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_render_task, str(tmp), *task): task[0] for task in tasks}
            for fut, name in futs.items():
                try:
                    collect(*fut.result())
                except Exception as e:  # noqa: BLE001 - reported in the page
                    fail(name, e, "")
    else:
        for task in tasks:
            try:
                collect(*_render_task(str(tmp), *task))
            except Exception as e:  # noqa: BLE001
                fail(task[0], e, traceback.format_exc(limit=3))
    shutil.rmtree(tmp, ignore_errors=True)
    return made


def _summary_temperature_figure(B, C, path):
    from .plots import _figure, _save

    fig, axes = _figure(2)
    for ax, pts, xl in ((axes[0, 0], B, "m2/m1"), (axes[0, 1], C, "d2/d1")):
        for a, mk in ((0, "s"), (1, "o")):
            x = [p["point"].value for p in pts]
            T = [_T(p["results"], a) for p in pts]
            ax.errorbar(x, [t * UJ for t, _ in T], yerr=[np.nan_to_num(s) * UJ for _, s in T], marker=mk,
                        capsize=3, label=f"T{a + 1}", mfc="white" if a else None)
        ax.set_xscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel("T (uJ), Eq. 6b")
        ax.legend()
        ax.set_title("study B" if xl == "m2/m1" else "study C")
    return _save(fig, path.parent, path.name)


# --------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------

_CSS = """
body { font-family: sans-serif; max-width: 1200px; margin: 1em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 3px 6px; vertical-align: top; }
th { background: #e8eef5; }
td.reproduced { background: #d8f0d8; font-weight: bold; }
td.notreproduced { background: #f6d0d0; font-weight: bold; }
td.inconclusive { background: #f3ecc8; font-weight: bold; }
.warn { background: #fde2c0; border: 2px solid #e08a00; padding: 0.5em; font-weight: bold; }
figure { display: inline-block; margin: 0.5em; max-width: 100%; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; max-width: 900px; }
.small { font-size: 0.8em; }
"""


def _e(x):
    return html.escape(str(x))


def _row(cells, th=False, cls=None):
    tag = "th" if th else "td"
    out = []
    for i, c in enumerate(cells):
        k = f' class="{cls[i]}"' if cls and cls[i] else ""
        out.append(f"<{tag}{k}>{c}</{tag}>")
    return "<tr>" + "".join(out) + "</tr>"


def _first_line(settings):
    p = settings["protocol"]
    if settings.get("scale", 1.0) != 1.0 or settings.get("scale_particles", 1.0) != 1.0:
        return (f'<p class="warn">TEST-SIZE RUN: protocol scaled by {settings["scale"]:g} '
                f'(equilibrate {p.equilibrate:g}, sample {p.sample:g} every {p.sample_every:g} collisions per '
                f'particle), particle numbers scaled by {settings["scale_particles"]:g}, '
                f'{settings["seeds"]} seed(s). These numbers do not test the paper.</p>')
    if settings.get("quick"):
        return (f'<p class="warn">QUICK RUN (--quick): equilibrate {p.equilibrate:g} and sample '
                f'{p.sample:g} collisions per particle (every {p.sample_every:g}), {settings["seeds"]} seed; '
                f'not the paper\'s protocol (5000 + 24000). Expect large error bars.</p>')
    return (f'<p>Paper protocol: equilibrate {p.equilibrate:g}, sample {p.sample:g} collisions per particle '
            f'every {p.sample_every:g}; {settings["seeds"]} seed(s) per state point, combined.</p>')


def _setup_html(points):
    A = [p for p in points if p["point"].study == "A"]
    covers = []
    for p in A:
        k = p["point"].kwargs
        c, hexf = monolayer_cover(k["n1"], k["n2"], 5e-3, 5e-3 * k["size_ratio"], 0.0725)
        covers.append(f"{p['point'].label}: {100 * c:.0f} % of the base area ({100 * hexf:.0f} % of a "
                      f"hexagonal close-packed monolayer)")
    return (
        "<h2>Set-up</h2><p>145 mm cylinder, symmetric saw-tooth base at 50 Hz with amplitude 1.74 mm, "
        "g = 9.81 m/s<sup>2</sup>, c = 0.91, c<sub>w</sub> = 0.68, c<sub>b</sub> = 0.88; wall stabiliser "
        "1e-3 m/s, base-rest stabiliser 1e-4 m/s (granular defaults). Component 1: glass, "
        "2500 kg/m<sup>3</sup>, <b>d1 = 5 mm. The paper does not state d1</b>; we chose 5 mm because it gives "
        "a near-monolayer cover of the base at all three study-A compositions, as the paper requires: "
        + "; ".join(_e(c) for c in covers) + ". Component 2: d2 = (d2/d1) d1, m2 = (m2/m1) m1.</p>"
        "<p>Study A: d2/d1 = 0.8, m2/m1 = 0.512, (n1, n2) = (525, 270), (350, 540), (175, 810). "
        "Study B: d2/d1 = 1, n1 = n2 = 525, m2/m1 = 0.01, 0.125, 0.25, 0.5, 1. Study C: m2/m1 = 1, "
        "n1 = n2 = 525, d2/d1 = 1, 0.8, 0.5, 0.1. B at m2/m1 = 1 and C at d2/d1 = 1 are the same scene "
        "(same digest): it ran once and appears in both studies.</p>"
        "<p>Error bars are one standard error: for each run the blocked-jackknife error of the sampled "
        "time series (granular.observables); seeds combined with the larger of the combined run errors and "
        "the seed-to-seed standard error. &ldquo;a &gt; b&rdquo; in the criteria means a - b &gt; 2 SE of "
        "the difference. A check is &ldquo;reproduced&rdquo; when no sub-criterion fails and at most 20 % of them "
        "cannot be decided (marked ? in the numbers, e.g. no Eq. 9 fit); any failing sub-criterion makes it "
        "&ldquo;not reproduced&rdquo;. Temperatures in uJ (k<sub>B</sub> = 1).</p>")


def _findings_html(findings):
    n = {s: sum(f["status"] == s for f in findings) for s in ("reproduced", "not reproduced", "inconclusive")}
    rows = [_row(["#", "Paper (section)", "Finding", "Criterion", "Status", "Our numbers"], th=True)]
    for i, f in enumerate(findings, 1):
        cls = f["status"].replace(" ", "")
        rows.append(_row([str(i), _e(f["section"]), _e(f["finding"]), _e(f["criterion"]), _e(f["status"]),
                          f'<span class="small">{_e(f["numbers"])}</span>'],
                         cls=[None, None, None, None, cls, None]))
    return (f"<h2>Findings of the paper checked against our numbers</h2><p>{n['reproduced']} reproduced, "
            f"{n['not reproduced']} not reproduced, {n['inconclusive']} inconclusive (of {len(findings)}).</p>"
            "<table>" + "".join(rows) + "</table>")


def _table1_html(points):
    C = sorted([p for p in points if p["point"].study == "C" and p["results"] is not None],
               key=lambda p: -p["point"].value)
    if not C:
        return ""
    head1 = "<tr><th rowspan=2>Size ratio</th><th colspan=4>Component 1</th><th colspan=4>Component 2</th></tr>"
    cols = ["intra-component", "inter-component", "Wall", "Base"]
    head2 = _row(cols * 2, th=True)
    rows = []
    for p in C:
        tab = p["results"].table_i()
        cells = [f"{p['point'].value:g}"]
        for a in range(2):
            for k in ("intra", "inter", "wall", "base"):
                cells.append(_pm(tab[a][k], tab[a][k + "_stderr"], digits=4))
        rows.append(_row(cells))
    stab = []
    for p in C:
        tab = p["results"].table_i()
        stab.append(f"{p['point'].value:g}: " + ", ".join(
            f"comp {a + 1} {tab[a]['wall_stabiliser']:.4g}/s ({100 * tab[a]['wall_stabiliser'] / max(tab[a]['wall'], 1e-300):.0f} % of wall hits)"
            for a in range(2)))
    return ("<h2>Table I: collision rates (s<sup>-1</sup> per particle)</h2>"
            "<p>The paper's numbers are withheld from our copy; ours:</p><table>" + head1 + head2 + "".join(rows)
            + "</table><p class=small>Wall-stabiliser kicks (rate, share of wall impacts): " + _e("; ".join(stab))
            + "</p>")


def _figures_html(made):
    out = ["<h2>Figures 2-12</h2>"]
    for key, cap in FIGURES.items():
        if key in made:
            out.append(f'<figure><img src="{made[key]}" alt="{key}"><figcaption>{_e(cap)}</figcaption></figure>')
        else:
            out.append(f"<p><b>{_e(key)} missing</b> ({_e(cap)})</p>")
    if "summary_T" in made:
        out.append(f'<figure><img src="{made["summary_T"]}" alt="summary"><figcaption>Overall temperatures '
                   f'(Eq. 6b) against the mass ratio (study B) and the size ratio (study C).</figcaption></figure>')
    return "".join(out)


def _run_stats(pr):
    r = pr.results
    c = r.counters if r is not None else {}
    return {"label": pr.job.label, "cached": pr.cached,
            "wall_seconds": float(r.meta.get("job_wall_seconds", float("nan"))) if r is not None else float("nan"),
            "events": c.get("events", float("nan")), "events_per_s": c.get("events_per_s", float("nan")),
            "collisions_per_particle": float(r.meta.get("collisions_per_particle", float("nan"))) if r else float("nan"),
            "simulated_seconds": c.get("simulated_time", float("nan")), "file": pr.path.name, "error": pr.error,
            "warnings": list(r.meta.get("warnings") or ()) if r is not None else []}


def _wall_html(points, settings, made):
    W = sorted([p for p in points if p["point"].study == "W" and p["results"] is not None],
               key=lambda p: -p["point"].value)
    if not W:
        return ""
    from .observables import BASE, PAIR, WALL

    wp = settings.get("wall_protocol")
    ref = next((p for p in W if p["point"].value == 1e-3), W[0])["results"]
    head = ["wall_speed (m/s)", "wall s", "events", "events/s", "simulated s", "coll/particle per sim s",
            "stabiliser share of wall hits (comp 2)", "T1 (uJ)", "T2 (uJ)", "T1_z", "T2_z",
            "rates comp 1: pair / wall / base (1/s)", "rates comp 2: pair / wall / base (1/s)",
            "<dE2>wall (uJ)", "<dE1>2 (uJ)", "Eq. 9 T1 / T2 (uJ)", "T1, T2 vs 1e-3 (SE)"]
    rows = [_row([_e(h) for h in head], th=True)]
    for p in W:
        r = p["results"]
        st = _run_stats(p["runs"][0])
        tab = r.table_i()
        cpp_rate = st["collisions_per_particle"] / r.counters.get("simulated_time", float("nan"))
        share = tab[1]["wall_stabiliser"] / max(tab[1]["wall"], 1e-300)
        devs = []
        for a in range(2):
            t, s = _T(r, a)
            t0, s0 = _T(ref, a)
            devs.append(f"{(t - t0) / max(_se(s, s0), 1e-300):+.1f}" if r is not ref else "ref")
        e9 = [r.eq9(a) for a in range(2)]
        rows.append(_row([
            f"{p['point'].value:g}", f"{st['wall_seconds']:.1f}", f"{st['events']:.3g}",
            f"{st['events_per_s']:.3g}", f"{r.counters.get('simulated_time', float('nan')):.3g}",
            f"{cpp_rate:.4g}", f"{100 * share:.1f} %", _pm(*_T(r, 0), UJ), _pm(*_T(r, 1), UJ),
            _pm(*_T(r, 0, 2), UJ), _pm(*_T(r, 1, 2), UJ),
            " / ".join(f"{tab[0][k]:.4g}" for k in ("intra", "wall", "base")) + f" (inter {tab[0]['inter']:.4g})",
            " / ".join(f"{tab[1][k]:.4g}" for k in ("intra", "wall", "base")) + f" (inter {tab[1]['inter']:.4g})",
            _pm(*_dE(r, WALL, 1), UJ), _pm(*_dE(r, PAIR, 0, 1), UJ),
            " / ".join(f"{f.temperature * UJ:.3g}" if f.ok else "n/a" for f in e9), ", ".join(devs)]))
    proto = ""
    if wp is not None:
        eq, _ = wp.phase("equilibrate")
        sa, _ = wp.phase("sample")
        ev, _ = wp.phase("sample_every")
        proto = (f"equilibrate {eq:g} s, sample {sa:g} s every {ev:g} s of simulated time (equal physical time for "
                 "every threshold, one seed)")
    figs = "".join(f'<figure><img src="{made[k]}" alt="{k}"><figcaption>{cap}</figcaption></figure>'
                   for k, cap in (("wall_eta", "Packing fraction profiles at the three wall thresholds."),
                                  ("wall_Tz", "T_z profiles at the three wall thresholds.")) if k in made)
    return ("<h2>Wall-collapse threshold study (d2/d1 = 0.1, m2/m1 = 1)</h2>"
            f"<p>Stabilisers(wall_speed=...) tops the radial speed after a wall impact up to the threshold. "
            f"Protocol: {_e(proto)}. Base_rest_speed 1e-4 m/s throughout. Timings are on a shared 2-core "
            "machine (noisy).</p><table>" + "".join(rows) + "</table>" + figs)


def _points_html(points):
    head = ["Study", "Point", "seeds", "T1 (uJ)", "T2 (uJ)", "Eq. 9 T1 / T2 (uJ)", "roll centre (r, z) mm",
            "runs: wall s / events per s / coll per particle / simulated s / file"]
    rows = [_row(head, th=True)]
    notes = []
    for p in points:
        r = p["results"]
        if r is None:
            rows.append(_row([p["point"].study, _e(p["point"].label), "0", "FAILED", "", "", "",
                              _e("; ".join(str(x.error) for x in p["runs"]))]))
            continue
        e9 = [r.eq9(a) for a in range(r.n_species)]
        rc = roll_centre(r, None) if "psi" in r else None
        runs = []
        for pr in p["runs"]:
            st = _run_stats(pr)
            runs.append(f"{st['wall_seconds']:.1f} / {st['events_per_s']:.3g} / {st['collisions_per_particle']:.0f} / "
                        f"{st['simulated_seconds']:.3g} / {st['file']}{' (cached)' if st['cached'] else ''}"
                        + (f" ERROR {st['error']}" if st["error"] else "")
                        + (f" ({len(st['warnings'])} warning{'s' * (len(st['warnings']) > 1)}, below)"
                           if st["warnings"] else ""))
            notes.extend((st["label"], w) for w in st["warnings"])
        rows.append(_row([p["point"].study, _e(p["point"].label), str(len(p["per_seed"])),
                          _pm(*_T(r, 0), UJ), _pm(*_T(r, 1), UJ),
                          " / ".join(_pm(f.temperature, f.temperature_stderr, UJ) if f.ok else "n/a" for f in e9),
                          f"({rc.r * MM:.0f}, {rc.z * MM:.0f})" if rc is not None and _fin(rc.r) else "n/a",
                          "<br>".join(_e(x) for x in runs)]))
    warn = ""
    if notes:
        warn = ("<h3>Warnings of the runs</h3><ul>"
                + "".join(f"<li>{_e(label)}: {_e(w)}</li>" for label, w in notes) + "</ul>")
    return "<h2>State points</h2><table>" + "".join(rows) + "</table>" + warn


def _timing_html(points, timing):
    runs = [pr for p in points for pr in p["runs"]]
    seen, walls = set(), []
    for pr in runs:
        if pr.path in seen or pr.results is None:
            continue
        seen.add(pr.path)
        walls.append((_run_stats(pr)["wall_seconds"], pr))
    total_run = sum(w for w, _ in walls if math.isfinite(w))
    ev = sum(float(pr.results.counters.get("events", 0)) for _, pr in walls)
    longest = sorted(walls, key=lambda t: -t[0])[:3]
    by_study = {}
    for w, pr in walls:
        st = pr.job.tags.get("study", "?")
        by_study[st] = by_study.get(st, 0.0) + (w if math.isfinite(w) else 0.0)
    share = ", ".join(f"{k} {v:.0f} s" for k, v in sorted(by_study.items()))
    return ("<h2>Timing</h2><p>" + PLACEHOLDER + f"Sweep: {timing['sweep_seconds']:.1f} s wall for "
            f"{timing['n_jobs']} jobs ({timing['n_distinct']} distinct runs: {timing['n_run']} run now, "
            f"{timing['n_cached']} from the cache, {timing['n_failed']} failed) on {_e(timing['where'])}; "
            f"this machine has {timing['cpu_count']} cores, shared with other work, so timings are noisy "
            f"(load average {timing.get('loadavg_start')} at the start, {timing.get('loadavg_end')} at the end "
            f"of the sweep; 1, 5, 15 min). "
            f"Sum of the runs' own wall times: {total_run:.0f} s ({ev:.3g} events, "
            f"{ev / max(total_run, 1e-9):.3g} events/s per worker). Longest runs: "
            + "; ".join(f"{_e(pr.job.label)} {w:.1f} s" for w, pr in longest)
            + f". Run time by study (sum over runs): {_e(share)}.</p>")


def write_report(out_dir, points, timing, settings, processes=1):
    """Write index.html, the figures, findings.json and summary.json into ``out_dir``
    (figures drawn in ``processes`` processes)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    errors = []
    findings = compute_findings(points)
    made = _make_figures(out, points, errors, processes=processes)
    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>granular: Krouskop &amp; Talbot "
             "reproduction</title><style>" + _CSS + "</style></head><body>",
             _first_line(settings),
             "<h1>Reproduction of Krouskop &amp; Talbot, vibrofluidized binary granular mixtures</h1>",
             _setup_html(points), _findings_html(findings), _timing_html(points, timing),
             _figures_html(made), _table1_html(points), _wall_html(points, settings, made), _points_html(points)]
    if errors:
        parts.append("<h2>Figure errors</h2><pre>" + _e("\n".join(errors)) + "</pre>")
    parts.append("</body></html>")
    index = out / "index.html"
    from .io import temporary_path

    tmp = temporary_path(index)
    tmp.write_text("\n".join(parts), encoding="utf-8")
    tmp.replace(index)
    (out / "findings.json").write_text(json.dumps(findings, indent=1), encoding="utf-8")
    summary = []
    for p in points:
        r = p["results"]
        row = {"study": p["point"].study, "value": p["point"].value, "label": p["point"].label,
               "runs": [_run_stats(pr) for pr in p["runs"]]}
        if r is not None:
            row["T"] = np.asarray(r.mean("T")).tolist()
            row["T_stderr"] = np.asarray(r.stderr("T")).tolist()
        summary.append(row)
    (out / "summary.json").write_text(json.dumps({"settings": {k: (v.to_dict() if hasattr(v, "to_dict") else v)
                                                               for k, v in settings.items()},
                                                  "timing": timing, "points": summary}, indent=1, default=str),
                                      encoding="utf-8")
    return {"index": index, "findings": findings, "figures": made, "errors": errors}


def write_timing_footer(index, timing):
    """Put the final total wall time (including the report) into index.html."""
    p = Path(index)
    text = p.read_text(encoding="utf-8")
    text = text.replace(PLACEHOLDER, f"<b>Total wall time of this reproduction: {timing['total_seconds']:.1f} s</b> "
                                     f"(including the report). ", 1)
    p.write_text(text, encoding="utf-8")
