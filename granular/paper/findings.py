"""The paper's qualitative findings, each a small check registered with
:func:`finding` and run by :func:`compute_findings`.

A check takes the :class:`Studies` (the seed-combined results of studies A,
B and C, sorted) and returns a :class:`Check`: its sub-criteria's verdicts
(True, False, or None where the data cannot decide) and the numbers they
were decided on.  :func:`status` turns the verdicts into "reproduced",
"not reproduced" or "inconclusive"; a check that raises is reported as
inconclusive with its error, never dropped.  Every comparison uses the
combined standard errors (:func:`granular.paper.reproduce.combine_results`);
"a > b" means a - b > 2 SE of the difference (:func:`analysis.gt`).
"""

from __future__ import annotations

import math
from typing import Callable

import attrs
import numpy as np

from ..observables import BASE, PAIR, WALL
from .analysis import (K_SIGMA, MM, UJ, as_float, axis_wall_vz, combined_se, count_maxima, energy_change,
                       eq9_vs_tz, finite, gt, base_balance, height_quantile, mean_height, pm, roll_centre, temperature,
                       tz_minimum)
from .minimum import MINIMUM_DEPTH

__all__ = ["Check", "Finding", "FindingResult", "Studies", "finding", "FINDINGS", "status", "check_findings",
           "compute_findings"]


@attrs.frozen
class Check:
    """What a check found: one verdict per sub-criterion and the numbers behind them."""

    flags: tuple = attrs.field(converter=tuple)
    numbers: str
    headline: str = ""


@attrs.frozen
class Finding:
    """A registered finding: the paper's claim, where it stands, our criterion and its check."""

    id: str
    section: str
    claim: str
    criterion: str
    check: Callable = attrs.field(eq=False, repr=False)


@attrs.frozen
class FindingResult:
    """One finding checked: a plain record (a row of findings.json)."""

    id: str
    section: str
    finding: str
    criterion: str
    status: str
    numbers: str
    flags: tuple = attrs.field(converter=tuple, default=())
    headline: str = ""

    def to_dict(self):
        """The row of findings.json (the verdicts of the sub-criteria are in ``status``)."""
        return {"id": self.id, "section": self.section, "finding": self.finding, "criterion": self.criterion,
                "status": self.status, "headline": self.headline or _headline(self.flags),
                "numbers": self.numbers}


def _headline(flags):
    """A finding's one-line summary when its check gives none: how many sub-criteria held."""
    n_true = sum(f is True for f in flags)
    n_none = sum(f is None for f in flags)
    return f"{n_true} of {len(flags)} sub-criteria hold" + (f", {n_none} undecided" if n_none else "")


#: every finding, in the order of the report's table
FINDINGS: list[Finding] = []


def finding(id, section, claim, criterion):
    """Register the decorated ``check(studies) -> Check`` as the finding ``id``."""
    def register(check):
        if any(f.id == id for f in FINDINGS):
            raise ValueError(f"finding id = {id!r} is registered twice: each finding needs its own id")
        FINDINGS.append(Finding(id, section, claim, criterion, check))
        return check
    return register


@attrs.frozen
class Studies:
    """The state points of studies A (n1 descending), B (m2/m1 ascending),
    C (d2/d1 ascending) and the threshold study W (d2/d1, then the threshold,
    descending) that have results; each a dict with ``point``, ``results``
    (seed-combined) and ``per_seed``."""

    A: list
    B: list
    C: list
    W: list = attrs.field(factory=list)

    @classmethod
    def from_points(cls, points):
        by = {"A": [], "B": [], "C": [], "W": []}
        for p in points:
            if p["point"].study in by and p["results"] is not None:
                by[p["point"].study].append(p)
        return cls(A=sorted(by["A"], key=lambda p: -p["point"].value),
                   B=sorted(by["B"], key=lambda p: p["point"].value),
                   C=sorted(by["C"], key=lambda p: p["point"].value),
                   W=sorted(by["W"], key=lambda p: (-p["point"].size_ratio, -p["point"].value)))


def status(flags, max_undecided=0.2):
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


def check_findings(points, findings=None):
    """Every registered finding (or those given) checked on ``points``: a list of :class:`FindingResult`."""
    studies = Studies.from_points(points)
    out = []
    for f in FINDINGS if findings is None else findings:
        try:
            c = f.check(studies)
            flags, numbers, headline = c.flags, c.numbers, c.headline
        except Exception as e:  # noqa: BLE001 - a failing check is reported, not hidden
            flags, numbers, headline = (None,), f"check failed: {type(e).__name__}: {e}", "check failed"
        out.append(FindingResult(f.id, f.section, f.claim, f.criterion, status(flags), numbers, flags, headline))
    return out


def compute_findings(points):
    """List of finding dicts (id, section, finding, criterion, status, numbers): the rows of findings.json."""
    return [r.to_dict() for r in check_findings(points)]


# --------------------------------------------------------------------------
# study A: composition
# --------------------------------------------------------------------------

@finding("T1>T2", "III A 3", "The temperatures of component 1 are greater than those of component 2 in all "
         "the systems, particularly in the z-direction.",
         "T1 - T2 > 2 SE (Eq. 6b, all particles) at each of the 3 compositions")
def t1_above_t2(s):
    flags, nums = [], []
    for p in s.A:
        r = p["results"]
        (t1, s1), (t2, s2) = temperature(r, 0), temperature(r, 1)
        (z1, zs1), (z2, zs2) = temperature(r, 0, 2), temperature(r, 1, 2)
        flags.append(gt(t1, s1, t2, s2))
        nums.append(f"{p['point'].label}: T1 = {pm(t1, s1, UJ)}, T2 = {pm(t2, s2, UJ)} µJ "
                    f"(T_z: {pm(z1, zs1, UJ)} vs {pm(z2, zs2, UJ)})")
    return Check(flags, "; ".join(nums))


@finding("Tz>Tx~Ty", "III A 3", "The temperature in the z-direction is larger than in the other two; T_x and "
         "T_y differ only slightly.",
         "T_z - max(T_x, T_y) > 2 SE and |T_x - T_y| <= max(2 SE, 5 %), every A point and component "
         "(whole-system averages)")
def anisotropy(s):
    flags, nums = [], []
    for p in s.A:
        r = p["results"]
        for a in range(r.n_species):
            (tx, sx), (ty, sy), (tz, sz) = temperature(r, a, 0), temperature(r, a, 1), temperature(r, a, 2)
            big = max(tx, ty)
            f1 = gt(tz, sz, big, sx if tx >= ty else sy)
            f2 = None if not finite(tx, ty) else (abs(tx - ty) <= max(K_SIGMA * combined_se(sx, sy),
                                                                       0.05 * 0.5 * (tx + ty)))
            flags += [f1, f2]
            nums.append(f"{p['point'].label} comp {a + 1}: T_x {pm(tx, sx, UJ)}, T_y {pm(ty, sy, UJ)}, "
                        f"T_z {pm(tz, sz, UJ)} µJ")
    return Check(flags, "; ".join(nums))


_MINIMUM_CRITERION = ("radially averaged T_z(z) in 40 layer groups of equal counts on a grid fitted to the "
                      "bed (< 1 % of every species above it); at every split, weighted straight lines through the "
                      "groups above and below it (slope errors: the larger of the fit's and the seeds' scatter). "
                      "Resolved = at some split T_z rises to the top and falls into it from below, each slope "
                      "beyond c SE, c (about 2.6-2.7) the 97.5 % point of the largest rise of a flat profile with "
                      "the same errors, so a profile that does not rise is claimed at most 2.5 % of the time; "
                      f"excluded = over every span from a split to the top, the rise + 2 SE stays below "
                      f"{100 * MINIMUM_DEPTH:g} % of the lowest T_z (twice a group's 0.6-1 % error: a smaller "
                      "rise would not show in the paper's figures); "
                      "every point and component")


def _tz_minima(pts):
    flags, nums, undecided = [], [], []
    for p in pts:
        r = p["results"]
        for a in range(r.n_species):
            m = tz_minimum(r, a, per_seed=p.get("per_seed") or ())
            flags.append(m["ok"])
            tag = {True: "yes", False: "NO", None: "?"}[m["ok"]]
            if m["ok"] is None:
                undecided.append(f"{p['point'].label} comp {a + 1}")
            nums.append(f"{p['point'].label} comp {a + 1} [{tag}]: {m['text']}")
    n_yes, n_no = sum(f is True for f in flags), sum(f is False for f in flags)
    head = (f"minimum resolved in {n_yes} of {len(flags)} profiles, excluded in {n_no} (no rise above "
            f"{100 * MINIMUM_DEPTH:g} % at 2 SE), undecided in {len(flags) - n_yes - n_no}"
            + (": " + ", ".join(undecided) if undecided else ""))
    return Check(flags, "; ".join(nums), head)


@finding("Tz-minimum-A", "III A 3", "T_z has a minimum as height increases (Fig. 6).", _MINIMUM_CRITERION)
def tz_minimum_a(s):
    return _tz_minima(s.A)


@finding("Tz-minimum-BC", "III B 3, III C 3",
         "A minimum of T_z with height for each system and component (Figs. 9, 12).", _MINIMUM_CRITERION)
def tz_minimum_bc(s):
    # (C at d2/d1 = 1 is B at m2/m1 = 1: counted once)
    return _tz_minima(s.B + [p for p in s.C if p["point"].value != 1.0])


@finding("convection", "III A 1", "Both components rise in the centre and fall at the walls; the centre of "
         "the convection roll is at r ~ 50 mm, z ~ 40 mm (Fig. 2).",
         "count-weighted v_z over 7.5 < z < 60 mm: > 2 SE above 0 for r < R/4 and below 0 for r > 0.9 R; roll "
         "centre (extremum of psi) within 15 mm of (50, 40) mm in r and z; n1 = 525, n2 = 270")
def convection(s):
    p = s.A[0]
    r = p["results"]
    flags, nums = [], []
    for a in range(r.n_species):
        (ax, axs), (wl, wls) = axis_wall_vz(r, a)
        flags += [gt(ax, axs, 0.0, 0.0), gt(0.0, 0.0, wl, wls)]
        rc = roll_centre(r, a)
        seeds = [roll_centre(x, a) for x in p["per_seed"]] if len(p["per_seed"]) > 1 else []
        near = None if not finite(rc.r, rc.z) else (abs(rc.r - 0.05) <= 0.015 and abs(rc.z - 0.04) <= 0.015)
        flags.append(near)
        sd = (" (seeds: " + ", ".join(f"({x.r * MM:.0f}, {x.z * MM:.0f})" for x in seeds) + ")") if seeds else ""
        nums.append(f"comp {a + 1}: v_z axis {pm(ax, axs, 1e3, 'mm/s')}, wall {pm(wl, wls, 1e3, 'mm/s')}; "
                    f"roll centre r = {rc.r * MM:.0f} mm, z = {rc.z * MM:.0f} mm{sd}")
    return Check(flags, "; ".join(nums))


@finding("heights", "III A 2", "While the maximum density occurs at the same point for both components, "
         "component 2 obtains a greater height than component 1.",
         "mean height of component 2 above that of component 1 by > 2 SE, all A points (heights of the "
         "maxima of eta listed)")
def heights(s):
    flags, nums = [], []
    for p in s.A:
        r = p["results"]
        (z1, s1), (z2, s2) = mean_height(r, 0), mean_height(r, 1)
        q1, q2 = height_quantile(r, 0), height_quantile(r, 1)
        zmax = [float(r.grid.z_centres[int(np.nanargmax(r.mean("eta_z")[a]))]) for a in range(2)]
        flags.append(gt(z2, s2, z1, s1))
        nums.append(f"{p['point'].label}: mean z {pm(z1, s1, MM)} vs {pm(z2, s2, MM)} mm, 90 % below "
                    f"{q1 * MM:.1f} vs {q2 * MM:.1f} mm, max of eta at {zmax[0] * MM:.1f} / {zmax[1] * MM:.1f} mm")
    return Check(flags, "; ".join(nums))


@finding("A-T-decrease", "III A 3", "The temperatures decrease as the relative proportion of the larger "
         "particles is decreased.", "T_a(n1 = 525) - T_a(n1 = 175) > 2 SE for both components")
def a_temperatures_decrease(s):
    if len(s.A) < 2:
        return Check([None], "missing points")
    flags, nums = [], []
    for a in range(2):
        (t0, s0), (t1, s1) = temperature(s.A[0]["results"], a), temperature(s.A[-1]["results"], a)
        flags.append(gt(t0, s0, t1, s1))
        nums.append(f"comp {a + 1}: " + ", ".join(f"{p['point'].label.split(',')[0]}: "
                                                  f"{pm(*temperature(p['results'], a), UJ)}" for p in s.A) + " µJ")
    return Check(flags, "; ".join(nums))


# --------------------------------------------------------------------------
# study B: mass ratio
# --------------------------------------------------------------------------

@finding("T1-min-mass", "III B 3", "The temperature of component 1 goes through a minimum as the mass ratio "
         "decreases.",
         "the lowest T1 (Eq. 6b) is at an interior mass ratio and > 2 SE below T1 at both m2/m1 = 0.01 and 1")
def t1_minimum_in_mass(s):
    vals = [(p["point"].value,) + temperature(p["results"], 0) for p in s.B]
    zvals = [(p["point"].value,) + temperature(p["results"], 0, 2) for p in s.B]
    nums = ("T1: " + ", ".join(f"{m:g}: {pm(t, e, UJ)}" for m, t, e in vals) + " µJ; T1_z: "
            + ", ".join(f"{m:g}: {pm(t, e, UJ)}" for m, t, e in zvals) + " µJ")
    if len(vals) < 3:
        return Check([None], nums)
    T = np.array([v[1] for v in vals])
    j = int(np.nanargmin(T))
    flags = [0 < j < len(vals) - 1]
    if flags[0]:
        flags += [gt(vals[0][1], vals[0][2], vals[j][1], vals[j][2]),
                  gt(vals[-1][1], vals[-1][2], vals[j][1], vals[j][2])]
    return Check(flags, nums + f"; lowest T1 at m2/m1 = {vals[j][0]:g}")


@finding("T2-mass", "III B 3", "The temperature of component 2 decreases as the mass ratio decreases "
         "(approximately proportional to its mass).", "T2 higher by > 2 SE at each larger mass ratio (4 steps)")
def t2_falls_with_mass(s):
    vals = [(p["point"].value,) + temperature(p["results"], 1) for p in s.B]
    flags = [gt(vals[i + 1][1], vals[i + 1][2], vals[i][1], vals[i][2]) for i in range(len(vals) - 1)]
    return Check(flags, "T2: " + ", ".join(f"{m:g}: {pm(t, e, UJ)}" for m, t, e in vals) + " µJ")


@finding("dE21-sign", "III B 1", "Component 2 may lose or gain energy in collisions with component 1 "
         "depending on the mass ratio: it gains around m2/m1 <~ 0.5 (the paper: 0.5 in the conclusions, 0.125 "
         "and 0.01 in Sec. III B 2).", "<dE_2>_1 > 0 by 2 SE at some m2/m1 <= 0.5, and < 0 by 2 SE at m2/m1 = 1")
def de21_sign(s):
    nums, signs = [], {}
    for p in s.B:
        m, e = energy_change(p["results"], PAIR, 1, 0)
        signs[p["point"].value] = (m, e)
        nums.append(f"{p['point'].value:g}: {pm(m, e, UJ)}")
    gain = [gt(m, e, 0.0, 0.0) for v, (m, e) in signs.items() if v <= 0.5]
    flags = [any(g is True for g in gain) if gain else None]
    if 1.0 in signs:
        flags.append(gt(0.0, 0.0, *signs[1.0]))
    return Check(flags, "<dE_2>_1 (µJ): " + ", ".join(nums))


@finding("eta2-two-maxima", "III B 2", "For mass ratios of 0.25 and below, the packing fraction of component 2 "
         "has two local maxima (one near the base, one rising with decreasing mass ratio); a single maximum "
         "above.",
         "two maxima = two heights whose 3-layer mean packing fraction exceeds that of a layer between them "
         "by > 3 SE each (layers with >= 400 particle-samples)")
def eta2_two_maxima(s):
    flags, nums = [], []
    for p in s.B:
        n_max = count_maxima(p["results"], 1)
        want = 2 if p["point"].value <= 0.25 else 1
        flags.append(None if n_max is None else (n_max >= 2) == (want == 2))
        nums.append(f"{p['point'].value:g}: {'?' if n_max is None else n_max} maxim"
                    f"{'um' if n_max == 1 else 'a'} (paper: {want})")
    return Check(flags, "eta_2(z): " + ", ".join(nums))


@finding("losses-mass", "III B 1", "Component 1 loses energy in inter-component collisions at all mass "
         "ratios; intra-component collisions are losses for both components.",
         "each of <dE_1>_2, <dE_1>_1, <dE_2>_2 < 0 by 2 SE at every mass ratio")
def pair_losses_in_mass(s):
    flags, nums = [], []
    for p in s.B:
        r = p["results"]
        d12, d11, d22 = energy_change(r, PAIR, 0, 1), energy_change(r, PAIR, 0, 0), energy_change(r, PAIR, 1, 1)
        flags += [gt(0.0, 0.0, *d12), gt(0.0, 0.0, *d11), gt(0.0, 0.0, *d22)]
        nums.append(f"{p['point'].value:g}: <dE1>2 {pm(*d12, UJ)}, <dE1>1 {pm(*d11, UJ)}, "
                    f"<dE2>2 {pm(*d22, UJ)}")
    return Check(flags, "(µJ) " + "; ".join(nums))


@finding("boundaries", "III B 1, III C 1", "Both components lose energy on collision with the wall and gain "
         "energy on collision with the base (Figs. 7a, 10a).",
         "<dE>_wall < 0 and <dE>_base > 0 by 2 SE for every point and component")
def boundaries(s):
    flags, bad = [], []
    for p in s.A + s.B + s.C:
        r = p["results"]
        for a in range(r.n_species):
            w, b = energy_change(r, WALL, a), energy_change(r, BASE, a)
            fw, fb = gt(0.0, 0.0, *w), gt(*b, 0.0, 0.0)
            flags += [fw, fb]
            if fw is not True or fb is not True:
                bad.append(f"{p['point'].study} {p['point'].label} comp {a + 1}: wall {pm(*w, UJ)}, "
                           f"base {pm(*b, UJ)} µJ")
    n = len(flags) // 2
    why = []
    for p in s.B[:1]:            # (the lightest spheres: the exception, explained from the ledger)
        for a in range(2):
            b = base_balance(p["results"], a)
            why.append(f"comp {a + 1}: <dE>_base {pm(b['dE'], b['dE_se'], UJ)} µJ, effective impact speed "
                       f"{b['u_eff']:.3g} m/s (lowest layer sqrt(2 T_z/m) {b['u_layer']:.3g} m/s) vs the "
                       f"gain limit u* = {b['u_star']:.3g} m/s (base speed {b['V']:.3g} m/s): "
                       f"{'faster, a loss' if b['u_eff'] > b['u_star'] else 'slower, a gain'}")
    n_ok = sum(1 for i in range(0, len(flags), 2) if flags[i] is True and flags[i + 1] is True)
    head = (f"{n_ok} of {n} (point, component) pairs; exceptions: " + (", ".join(x.split(":")[0] for x in bad)
                                                                      or "none"))
    return Check(flags, f"{n} (point, component) pairs; exceptions: " + ("; ".join(bad) or "none")
                 + (f". At m2/m1 = {s.B[0]['point'].value:g} (from the ledger): " + "; ".join(why)
                    + ". A sphere meeting the saw-tooth base faster than u* leaves it, on average, with less "
                      "energy than it came with" if why else ""), head)


# --------------------------------------------------------------------------
# study C: size ratio
# --------------------------------------------------------------------------

@finding("size-temps", "III C 3", "The temperatures of both the large and the small particles increase as the "
         "size ratio decreases.",
         "T_a(0.1) - T_a(1.0) > 2 SE and no step to a smaller size ratio colder by > 2 SE, both components")
def temperatures_rise_as_size_falls(s):
    flags, nums = [], []
    for a in range(2):
        vals = [(p["point"].value,) + temperature(p["results"], a) for p in s.C]      # ascending d
        if len(vals) >= 2:
            flags.append(gt(vals[0][1], vals[0][2], vals[-1][1], vals[-1][2]))
            for i in range(len(vals) - 1):   # smaller d must not be colder by > 2 SE
                flags.append(not gt(vals[i + 1][1], vals[i + 1][2], vals[i][1], vals[i][2]))
        nums.append(f"T{a + 1}: " + ", ".join(f"{d:g}: {pm(t, e, UJ)}" for d, t, e in vals) + " µJ")
    return Check(flags, "; ".join(nums))


@finding("dE12-size", "III C 1", "The inter-component collisions do not result in an energy loss for "
         "component 1 at all size ratios: the smaller the size ratio, the more energy component 1 gains per "
         "collision with component 2.", "<dE_1>_2 > 0 by 2 SE at d2/d1 = 0.1")
def de12_at_small_size(s):
    vals = [(p["point"].value,) + energy_change(p["results"], PAIR, 0, 1) for p in s.C]
    small = [v for v in vals if v[0] == min(v[0] for v in vals)]
    flags = [gt(small[0][1], small[0][2], 0.0, 0.0)] if small else [None]
    return Check(flags, "<dE_1>_2 (µJ): " + ", ".join(f"{d:g}: {pm(m, e, UJ)}" for d, m, e in vals))


@finding("rates-size", "III C 3, IV", "The particle-particle and particle-boundary collision rates decrease and "
         "increase, respectively, as the size ratio decreases (Table I).",
         "from d2/d1 = 1 to 0.1: pair rate per particle lower and wall rate higher, each by > 2 SE, both "
         "components")
def rates_with_size(s):
    if len(s.C) < 2:
        return Check([None], "missing points")
    big, small = s.C[-1]["results"].table_i(), s.C[0]["results"].table_i()
    flags, nums = [], []
    for a in range(2):
        pb = big[a]["intra"] + big[a]["inter"]
        ps = small[a]["intra"] + small[a]["inter"]
        pbe = combined_se(big[a]["intra_stderr"], big[a]["inter_stderr"])
        pse = combined_se(small[a]["intra_stderr"], small[a]["inter_stderr"])
        flags += [gt(pb, pbe, ps, pse), gt(small[a]["wall"], small[a]["wall_stderr"],
                                           big[a]["wall"], big[a]["wall_stderr"])]
        nums.append(f"comp {a + 1}: pair {pm(pb, pbe)} -> {pm(ps, pse)} /s, wall "
                    f"{pm(big[a]['wall'], big[a]['wall_stderr'])} -> {pm(small[a]['wall'], small[a]['wall_stderr'])} /s")
    return Check(flags, "; ".join(nums))


# --------------------------------------------------------------------------
# Table I beside the paper's, and the wall stabiliser's threshold
# --------------------------------------------------------------------------

#: the largest |converted / paper - 1| of a pair or base entry of Table I that counts as reproduced
TABLE_I_TOLERANCE = {1.0: 0.03, 0.8: 0.03, 0.5: 0.03, 0.1: 0.10}
#: the largest |converted / paper - 1| of a wall entry at the best common threshold
WALL_TOLERANCE = 0.30


@finding("table1", "Table I", "Collision rates of the four kinds at the four size ratios (Table I), read as "
         "totals over the n_a = 525 particles of a component per sqrt(d1/g), an intra-component collision "
         "counted once.",
         "every intra-, inter-component and base entry converted to that convention within 3 % of the paper's "
         "at d2/d1 = 1, 0.8, 0.5 and within 10 % at 0.1 (few small-sphere pair collisions); the wall column, "
         "which depends on the stabiliser's threshold, is the next finding")
def table_one(s):
    from .table1 import PAIR_BASE, compare

    flags, nums, ratios, walls = [], [], [], []
    for p in sorted(s.C, key=lambda p: -p["point"].value):
        d = p["point"].value
        tol = TABLE_I_TOLERANCE.get(round(d, 6), 0.03)
        for a, rows in enumerate(compare(p["results"], d)):
            for x in rows:
                if not finite(x["paper"]):
                    continue
                txt = f"{x['ratio']:.3f} ± {x['ratio_se']:.2g}"
                if x["column"] in PAIR_BASE:
                    flags.append(abs(x["ratio"] - 1) <= tol if finite(x["ratio"]) else None)
                    ratios.append(x["ratio"])
                    nums.append(f"{d:g} comp {a + 1} {x['column']}: {x['converted']:.4g} vs {x['paper']:g} ({txt})")
                else:
                    walls.append(f"{d:g} comp {a + 1}: {x['ratio']:.2f}")
    if not flags:
        return Check([None], "no study C point")
    r = np.array(ratios)
    head = (f"{sum(f is True for f in flags)} of {len(flags)} pair and base entries within tolerance; ratios "
            f"{r.min():.3f}-{r.max():.3f} (median |ratio - 1| {100 * float(np.median(abs(r - 1))):.1f} %); "
            f"wall column at our 1e-3 m/s: ratios {', '.join(w.split(': ')[1] for w in walls)}")
    return Check(flags, "converted vs paper (ratio ± SE): " + "; ".join(nums) + ". Wall ratios at the default "
                 "threshold: " + "; ".join(walls), head)


@finding("table1-wall", "Table I, II", "The wall column of Table I, with a wall stabiliser whose threshold "
         "\"was set such that the injected energy does not discernibly influence the simulation output\".",
         "the threshold study: at one threshold (log-log interpolation between the studied ones) every wall "
         f"entry within {100 * WALL_TOLERANCE:.0f} % of the paper's")
def table_one_wall(s):
    from .table1 import best_threshold, matching_threshold, wall_column_by_threshold

    if not s.W:
        return Check([None], "no threshold study (--no-wall-study)", "not run")
    col = wall_column_by_threshold(s.W)
    nums = []
    for d in sorted(col, reverse=True):
        for a, (ts, vs, es, paper) in sorted(col[d].items()):
            t = matching_threshold(ts, vs, paper)
            nums.append(f"{d:g} comp {a + 1}: paper {paper:g} met at "
                        + (f"{t:.2g} m/s" if finite(t) else "no studied threshold")
                        + " (" + ", ".join(f"{x:g}: {v:.4g}" for x, v in sorted(zip(ts, vs), reverse=True)) + ")")
    t, ratios = best_threshold(col)
    flags = [abs(r - 1) <= WALL_TOLERANCE for r in ratios.values()] if ratios else [None]
    head = (f"best common threshold {t:.2g} m/s: wall ratios "
            + ", ".join(f"{r:.2f}" for r in ratios.values()) if ratios else "no common threshold in range")
    return Check(flags, "per entry, the threshold meeting the paper (our converted rates at each threshold): "
                 + "; ".join(nums) + (f". Best common threshold {t:.3g} m/s: " + ", ".join(
                     f"{d:g} comp {a + 1} {r:.2f}" for (d, a), r in ratios.items()) if ratios else ""), head)


#: observables that the paper says the stabiliser must not discernibly change, with the tolerance
STABILISER_TOLERANCE = 0.02


def threshold_observables(r):
    """The observables of the threshold study, {name: (value, SE)}: T and T_z,
    the intra, inter, base and wall rates, and <dE> at the base, the wall and
    with the other component, per component."""
    tab = r.table_i()
    out = {}
    for a in range(r.n_species):
        out[f"T{a + 1}"] = temperature(r, a)
        out[f"T{a + 1}_z"] = temperature(r, a, 2)
        for k in ("intra", "inter", "base", "wall"):
            out[f"{k} rate {a + 1}"] = (tab[a][k], tab[a][k + "_stderr"])
        out[f"<dE{a + 1}>base"] = energy_change(r, BASE, a)
        out[f"<dE{a + 1}>wall"] = energy_change(r, WALL, a)
        out[f"<dE{a + 1}>{2 - a}"] = energy_change(r, PAIR, a, 1 - a)
    return out


def threshold_effects(W):
    """Per observable, its change over the threshold study relative to the 1e-3
    m/s value of the same size ratio, at the point where it is most significant
    beyond :data:`STABILISER_TOLERANCE` (else where largest): {name: (|relative
    change|, |change| / SE, where)}; T, T_z, pair, base and wall rates, energy
    changes at the wall, base and in pairs."""
    ref = {p["point"].size_ratio: p["results"] for p in W if abs(p["point"].value - 1e-3) < 1e-12}
    values = threshold_observables
    worst = {}
    for p in W:
        d = p["point"].size_ratio
        if d not in ref or p["results"] is ref[d]:
            continue
        v0, v = values(ref[d]), values(p["results"])
        for k, (x, e) in v.items():
            x0, e0 = v0[k]
            if not finite(x, x0) or x0 == 0:
                continue
            rel = abs(x / x0 - 1)
            z = abs(x - x0) / max(combined_se(e, e0), 1e-300)
            # (the most significant change beyond the tolerance, else the largest)
            key = (rel > STABILISER_TOLERANCE and z > K_SIGMA,
                   z if rel > STABILISER_TOLERANCE and "wall" not in k else rel)
            if k not in worst or key > worst[k][3]:
                worst[k] = (rel, z, f"d2/d1 = {d:g}, {p['point'].value:g} m/s", key)
    return {k: w[:3] for k, w in worst.items()}


@finding("stabiliser-influence", "II", "The wall stabiliser's threshold was set such that the injected energy "
         "does not discernibly influence the simulation output.",
         f"over the threshold study (1e-3 to 1e-6 m/s): T and T_z of both components, their pair and base "
         f"rates and energy changes within {100 * STABILISER_TOLERANCE:.0f} % or 2 SE of the 1e-3 m/s values "
         f"of the same size ratio (the wall rates and <dE>_wall listed: they move)")
def stabiliser_influence(s):
    if not s.W:
        return Check([None], "no threshold study (--no-wall-study)", "not run")
    worst = threshold_effects(s.W)
    flags, moved, still, wall = [], [], [], []
    for k, (rel, z, where) in sorted(worst.items()):
        line = f"{k}: {100 * rel:.2g} % ({z:.1f} SE, {where})"
        if "wall" in k:
            wall.append(line)
            continue
        ok = rel <= STABILISER_TOLERANCE or z <= K_SIGMA
        flags.append(ok)
        (still if ok else moved).append(line)
    head = (f"{len(still)} of {len(flags)} observables unchanged; moved: "
            + (", ".join(x.split(":")[0] for x in moved) or "none") + "; the wall rates by up to "
            + f"{1 + max((worst[k][0] for k in worst if 'rate' in k and 'wall' in k), default=float('nan')):.3g} times")
    return Check(flags, "largest change against 1e-3 m/s: moved: " + ("; ".join(moved) or "none")
                 + ". Unchanged: " + "; ".join(still) + ". Wall: " + "; ".join(wall), head)


# --------------------------------------------------------------------------
# Eq. 9 and Eq. 7 against the simulation; the mixture
# --------------------------------------------------------------------------

@finding("eq9", "III B 3, III C 3", "The temperature from the decay of the packing fraction (Eq. 9) coincides "
         "with T_z at large heights, for each system except the smallest size ratio.",
         "|T_Eq9 - T_z| <= max(2 SE, 20 %), T_z count-weighted over the Eq. 9 fit window; every (point, "
         "component) except d2/d1 = 0.1 (listed separately: the paper reports disagreement there)")
def eq9_agrees_with_tz(s):
    flags, nums, small = [], [], []
    seen = set()
    for p in s.A + s.B + s.C:
        r = p["results"]
        if id(r) in seen:           # (the point shared by B and C once)
            continue
        seen.add(id(r))
        for a in range(r.n_species):
            e = eq9_vs_tz(r, a)
            tag = {True: "agree", False: "DISAGREE", None: "?"}[e["ok"]]
            line = f"{p['point'].study} {p['point'].label} comp {a + 1} [{tag}]: {e['text']}"
            if p["point"].study == "C" and p["point"].value < 0.5:
                small.append(line)
            else:
                flags.append(e["ok"])
                nums.append(line)
    n_ok = sum(f is True for f in flags)
    return Check(flags, f"{n_ok}/{len(flags)} agree; " + "; ".join(nums) + " || d2/d1 = 0.1: " + "; ".join(small))


@finding("eq7-intra", "III B 1, III C 1", "Eq. 7 with the measured temperatures is in near quantitative "
         "agreement with the simulation for intra-component collisions.",
         "|sim - Eq. 7| <= max(30 % of Eq. 7, 2 SE) for <dE_a>_a, studies B and C (d2/d1 >= 0.5)")
def eq7_intra(s):
    flags, nums = [], []
    for p in s.B + [q for q in s.C if q["point"].value >= 0.5 and q["point"].value != 1.0]:
        r = p["results"]
        for a in range(2):
            m, e = energy_change(r, PAIR, a, a)
            th = r.eq7(a, a)
            ok = None if not finite(m, th) else abs(m - th) <= max(0.3 * abs(th), K_SIGMA * as_float(e))
            flags.append(ok)
            nums.append(f"{p['point'].study} {p['point'].label} <dE{a + 1}>{a + 1}: sim {pm(m, e, UJ)}, "
                        f"Eq. 7 {th * UJ:.3g}")
    return Check(flags, "(µJ) " + "; ".join(nums))


@finding("mix-mass", "IV", "As the mass ratio decreases, the overall temperature of the system decreases.",
         "number-weighted mean of T1, T2 at m2/m1 = 1 above that at 0.01 by > 2 SE")
def mixture_temperature_with_mass(s):
    vals = []
    for p in s.B:
        r = p["results"]
        n = r.counts.astype(float)
        T = np.array([temperature(r, a)[0] for a in range(2)])
        S = np.array([temperature(r, a)[1] for a in range(2)])
        vals.append((p["point"].value, float((n * T).sum() / n.sum()),
                     float(math.sqrt(((n * S) ** 2).sum()) / n.sum())))
    flags = [gt(vals[-1][1], vals[-1][2], vals[0][1], vals[0][2])] if len(vals) > 1 else [None]
    return Check(flags, "T_mix: " + ", ".join(f"{m:g}: {pm(t, e, UJ)}" for m, t, e in vals) + " µJ")
