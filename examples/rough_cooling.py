"""Homogeneous cooling of rough spheres against kinetic theory.
============================================================

A dilute gas of rough spheres (packing fraction 0.02, Enskog chi = 1.052)
in a periodic box cools from the Maxwellian theory's cooling state: the
ratio R = T_rot / T_tr, the cooling rates per collision of both
temperatures and the fourth cumulants a20, a02, a11, in the engine and on
the Boltzmann equation (DSMC, molecular chaos exactly), against the
Maxwellian theory of Huthmann & Zippelius (1997) and Luding et al. (1998)
(granular.rough.homogeneous_cooling) and the first Sonine approximation
(granular.sonine.sonine_cooling).  Prints the tables of docs/theory.rst
("Rough spheres"): values, and deviations in % (mean ± standard error over
independent seeds).

    PYTHONPATH=. python examples/rough_cooling.py            # 4000 spheres x 8 seeds, DSMC 1e5 x 3 seeds
    PYTHONPATH=. python examples/rough_cooling.py --small    # CI
"""

import argparse

import numpy as np

from granular import cooling, rough, sonine

POINTS = ((0.9, -0.5), (0.9, 0.0), (0.9, 0.5), (0.8, 1.0), (0.8, -0.5), (0.7, 0.0))


def _cell(values, scale=100.0, fmt="+.2f"):
    """mean ± standard error of the mean over the seeds (— without runs)."""
    v = scale * np.asarray(values, dtype=float)
    if not len(v):
        return "—"
    out = format(v.mean(), fmt)
    return out + (f" ± {v.std(ddof=1) / np.sqrt(len(v)):{fmt[1:]}}" if len(v) > 1 else "")


def main(argv=None):
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--n", type=int, default=4000, help="spheres in the engine")
    ap.add_argument("--seeds", type=int, default=8, help="engine seeds")
    ap.add_argument("--dsmc", type=int, default=100_000, help="particles of the DSMC")
    ap.add_argument("--dsmc-seeds", type=int, default=3, help="DSMC seeds (0: no DSMC)")
    ap.add_argument("--collisions", type=float, default=60.0, help="collisions per particle of a run")
    ap.add_argument("--start", type=float, default=20.0, help="collisions per particle before the fits")
    ap.add_argument("--step", type=float, default=0.0025, help="DSMC collisions per particle per round")
    ap.add_argument("--small", action="store_true", help="1000 spheres, DSMC 2e4, one seed, 20 collisions (CI)")
    a = ap.parse_args(argv)
    if a.small:
        a.n, a.seeds, a.dsmc, a.dsmc_seeds, a.collisions, a.start, a.step = 1000, 1, 20_000, 1, 20.0, 5.0, 0.01
    print(f"engine: {a.n} spheres, packing 0.02, {a.seeds} seed(s); DSMC: {a.dsmc} particles, "
          f"{a.dsmc_seeds} seed(s), step {a.step}; {a.collisions:g} collisions per particle, fits from "
          f"{a.start:g}, R and cumulants over the last third")
    runs = {}
    for e, beta in POINTS:
        kw = dict(collisions=a.collisions, start=a.start, samples=int(a.collisions))
        eng = [cooling.measure_cooling(e, beta, n=a.n, seed=s, **kw) for s in range(a.seeds)]
        bol = [cooling.boltzmann_cooling(e, beta, n=a.dsmc, seed=s, step=a.step, **kw) for s in range(a.dsmc_seeds)]
        runs[(e, beta)] = eng, bol
    head = ["e", "beta", "R Maxwell", "R Sonine", "R engine", "R DSMC", "gamma Maxwell", "gamma Sonine",
            "gamma_tr engine", "gamma_rot engine", "gamma_tr DSMC", "gamma_rot DSMC"]
    print("\nvalues\n| " + " | ".join(head) + " |\n" + "|---" * len(head) + "|")
    for (e, beta), (eng, bol) in runs.items():
        R, gamma = rough.homogeneous_cooling(e, beta)
        son = sonine.sonine_cooling(e, beta)
        row = [f"{e:g}", f"{beta:g}", f"{R:.4f}", f"{son.R:.4f}",
               _cell([m.R for m in eng], 1, "+.4f"), _cell([m.R for m in bol], 1, "+.4f"), f"{gamma:.4f}",
               f"{son.gamma:.4f}"] + [_cell([getattr(m, k) for m in runs_], 1, "+.4f")
                                      for runs_ in (eng, bol) for k in ("gamma_tr", "gamma_rot")]
        print("| " + " | ".join(row) + " |")
    for theory in ("maxwell", "sonine"):
        head = ["e", "beta", "R engine", "R DSMC", "gamma_tr engine", "gamma_rot engine", "gamma_tr DSMC",
                "gamma_rot DSMC", "nu / nu_theory - 1 (engine)"]
        print(f"\ndeviations from the {theory} theory, %\n| " + " | ".join(head) + " |\n"
              + "|---" * len(head) + "|")
        for (e, beta), (eng, bol) in runs.items():
            de, db = [m.deviations(theory) for m in eng], [m.deviations(theory) for m in bol]
            row = [f"{e:g}", f"{beta:g}"] + [_cell([d[k] for d in ds]) for ds, k in
                                             ((de, "R"), (db, "R"), (de, "gamma_tr"), (de, "gamma_rot"),
                                              (db, "gamma_tr"), (db, "gamma_rot"), (de, "enskog"))]
            print("| " + " | ".join(row) + " |")
    head = ["e", "beta", "a20 Sonine", "a20 engine", "a20 DSMC", "a02 Sonine", "a02 engine", "a02 DSMC",
            "a11 Sonine", "a11 engine", "a11 DSMC"]
    print("\ncumulants\n| " + " | ".join(head) + " |\n" + "|---" * len(head) + "|")
    rows = []
    for (e, beta), (eng, bol) in runs.items():
        son = sonine.sonine_cooling(e, beta)
        row = [f"{e:g}", f"{beta:g}"]
        for k in ("a20", "a02", "a11"):
            row += [f"{getattr(son, k):+.4f}", _cell([getattr(m, k) for m in eng], 1, "+.4f"),
                    _cell([getattr(m, k) for m in bol], 1, "+.4f")]
        rows.append(row)
        print("| " + " | ".join(row) + " |", flush=True)
    return runs


if __name__ == "__main__":
    main()
