"""Friction and the pattern's symmetry: rough against smooth layers in square boxes.
===================================================================================

    python examples/patterns_friction.py compare      # rough vs smooth at one (f*, Gamma), square boxes
    python examples/patterns_friction.py onset        # Gamma_c of rough (and smooth) square layers
    python examples/patterns_friction.py square6      # Gamma_c of the strip study's smooth layer in a square box
    python examples/patterns_friction.py tc           # Gamma_c with the TC model's window cut to 2 us
    python examples/patterns_friction.py large        # one layer of >= 10^5 rough spheres, checkpointed
    python examples/patterns_friction.py figures      # docs/_static/patterns/ from the cached runs
    python examples/patterns_friction.py compare --small --workers 0 --out /tmp/pf   # seconds

Bizon, Shattuck, Swift, McCormick & Swinney (PRL 80, 57 (1998)) needed
Coulomb friction between the grains (and with the plate) for the squares and
hexagons of the experiments; a frictionless layer makes stripes.  Here the
spheres of granular.patterns.Layer are made rough with ``friction`` = mu
(Walton's friction law, tangential restitution ``beta0`` of sticking
contacts, solid spheres q = 2/5) over the same normal rule (restitution 0.7
in the TC model).  Each part runs its layers through dask (``--workers``
single-threaded processes, 0: here) and caches every finished layer in
``--cache``; ``large`` runs one layer in this process with engine checkpoints
every few periods, so an interrupted run continues where it stopped.

Every layer's numbers (wavelength with its error bar, order parameter,
contrast, C(T), C(2T), spectral peak, the angular harmonics m2, m4, m6 of
S(k) and the symmetry they give, collisions, CPU and wall seconds) go to
``--out``/friction_summary.json, one entry a part.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from granular import patterns as P

MU, BETA0 = 0.5, 0.35     # the friction quoted for Bizon et al.; 0.35 taken for their rotational restitution

PARTS = {
    # rough and smooth at the same points, square boxes of several wavelengths
    "compare": dict(depth=4.0, side=80.0, periods=30,
                    points=((0.3, 2.8), (0.4, 2.8)), frictions=(None, MU)),
    # Gamma_c of rough spheres (and of smooth ones in the same square box) at one f*
    "onset": dict(depth=4.0, side=48.0, periods=24,
                  points=tuple((0.4, g) for g in (1.7, 2.0, 2.3, 2.6, 2.9)), frictions=(MU, None)),
    # one layer of >= 10^5 rough spheres
    "large": dict(depth=4.0, side=200.0, periods=30, points=((0.4, 2.9),), frictions=(MU,)),
    # the strip study's layer (6 d deep, f* = 0.4) in a square box: the strip's width alone changed
    "square6": dict(depth=6.0, side=48.0, periods=24,
                    points=tuple((0.4, g) for g in (1.7, 2.0, 2.3, 2.6, 2.9)), frictions=(None,)),
    # the TC model's window cut from 10 us to 2 us (fewer impacts made elastic), smooth, as "onset"
    "tc": dict(depth=4.0, side=48.0, periods=24, contact_time=2e-6,
               points=tuple((0.4, g) for g in (1.7, 2.0, 2.3, 2.6, 2.9)), frictions=(None,)),
}
SMALL = {
    "compare": dict(depth=3.0, side=24.0, periods=8, points=((0.4, 2.8),), frictions=(None, MU)),
    "onset": dict(depth=3.0, side=16.0, periods=8, points=tuple((0.4, g) for g in (1.7, 2.3, 2.9, 3.2)),
                  frictions=(MU,)),
    "large": dict(depth=3.0, side=24.0, periods=8, points=((0.4, 2.8),), frictions=(MU,)),
    "square6": dict(depth=3.0, side=16.0, periods=8, points=tuple((0.4, g) for g in (1.7, 2.3, 2.9, 3.2)),
                    frictions=(None,)),
    "tc": dict(depth=3.0, side=16.0, periods=8, contact_time=2e-6,
               points=tuple((0.4, g) for g in (1.7, 2.3, 2.9, 3.2)), frictions=(None,)),
}


def part_layers(p):
    extra = {"contact_time": p["contact_time"]} if "contact_time" in p else {}
    return [P.Layer(depth=p["depth"], side=p["side"], gamma=g, fstar=f, friction=mu, **extra)
            for mu in p["frictions"] for f, g in p["points"]]


def analyse(run, tiles=1):
    layer, d = run.layer, run.layer.diameter
    L = layer.lengths_xy
    sat = run.saturated()
    w = P.dominant_wavelength(sat, L)
    half = run.heights[len(run.heights) // 2:]
    sub = P.subharmonic(half, run.samples_per_period, L)
    tiles = max(1, min(int(tiles), int(min(L) / (2 * w.wavelength))))   # tiles >= 2 wavelengths wide
    sym = P.pattern_symmetry(sat, L, tiles=tiles)
    return {"fstar": layer.fstar, "gamma": layer.gamma, "friction": layer.friction, "n": layer.n_particles,
            "side_d": layer.side, "depth_d": layer.depth,
            "lambda_d": w.wavelength / d, "lambda_err_d": w.error / d,
            "lambda_over_H": w.wavelength / layer.thickness, "lambda_over_H_err": w.error / layer.thickness,
            "lambda_exp_over_H": float(P.experimental_wavelength(layer.fstar)),
            "order_parameter_d": P.pattern_amplitude(sat, L) / d, "contrast": P.pattern_contrast(sat, L),
            "c1": sub.c1, "c2": sub.c2, "spectral_peak_f": sub.peak,
            "m2": sym.harmonics[2], "m4": sym.harmonics[4], "m6": sym.harmonics[6], "tiles": tiles,
            "symmetry": sym.kind, "collisions": run.collisions, "cpu_seconds": run.cpu_seconds,
            "wall_seconds": run.wall_seconds, "digest": layer.digest()}


def _update_summary(out, part, entry):
    path = out / "friction_summary.json"
    summary = json.loads(path.read_text()) if path.exists() else {}
    summary[part] = entry
    path.write_text(json.dumps(summary, indent=1))


def _onsets(rows):
    res = {}
    for mu in sorted({r["friction"] for r in rows}, key=lambda m: -1 if m is None else m):
        pts = sorted((r for r in rows if r["friction"] == mu), key=lambda r: r["gamma"])
        if len(pts) < 4:
            continue
        top = max(r["order_parameter_d"] for r in pts)
        last = next(i for i, r in enumerate(pts) if r["order_parameter_d"] >= 0.8 * top)
        fit = pts[:max(last + 1, 4)]
        o = P.onset([r["gamma"] for r in fit], [r["order_parameter_d"] for r in fit])
        res["smooth" if mu is None else f"mu={mu}"] = {
            "gamma_c": o.gamma_c, "low": o.low, "high": o.high, "slope": o.slope, "floor": o.floor,
            "fitted_gammas": [r["gamma"] for r in fit],
            "first_contrast_above": next((r["gamma"] for r in pts if r["contrast"] > P.CONTRAST_THRESHOLD),
                                         None)}
    return res


def _partial_run(layer, stem, final, m):
    """The periods a running (or stopped) large layer's checkpoint holds, as a LayerRun,
    and its spheres at the checkpoint for the top view."""
    from granular.checkpoint import load_checkpoint

    with np.load(f"{stem}.npz") as z:
        heights, times, spent = z["heights"], z["times"], json.loads(str(z["spent"]))
    sim = load_checkpoint(f"{stem}.h5")
    np.savez_compressed(final, positions=sim.positions, radii=sim.radii, species=sim.species,
                        base_height=sim.base_height, time=sim.time)
    k = len(heights) // m * m
    return P.LayerRun(layer, heights[:k].astype(float), times[:k], m, 0, 0.0, spent["collisions"],
                      spent["wall"], spent["cpu"])


def run_part(name, p, a, out):
    layers = part_layers(p)
    print(f"{name}: {len(layers)} layers of {layers[0].n_particles} spheres, {p['periods']} periods each",
          flush=True)
    t0 = time.perf_counter()
    if name == "large":
        layer = layers[0]
        cache = Path(a.cache)
        cache.mkdir(parents=True, exist_ok=True)
        stem = f"large-{layer.digest()}-p{p['periods']}"
        final = cache / f"{stem}-final.npz"
        done = cache / f"{stem}-run.npz"
        m = 4
        if done.exists():
            run = P.LayerRun.load(done)
        elif a.partial:
            run = _partial_run(layer, cache / stem, final, m)
        else:
            def keep_last(sim, k):
                if k == p["periods"] * m - 1:
                    np.savez_compressed(final, positions=sim.positions, radii=sim.radii, species=sim.species,
                                        base_height=sim.base_height, time=sim.time)
            run = P.run_layer(layer, p["periods"], samples_per_period=m, callback=keep_last,
                              checkpoint=cache / stem, checkpoint_every=2)
            run.save(done)
        runs = [run]
        tiles = 2
    else:
        runs = P.run_sweep(layers, p["periods"], workers=a.workers, cache_dir=a.cache, samples_per_period=4)
        tiles = 1
    rows = [dict(analyse(r, tiles=tiles), periods_done=len(r.strobe)) for r in runs]
    entry = {"parameters": {k: v for k, v in p.items()}, "mu": MU, "beta0": BETA0, "rows": rows,
             "cpu_seconds_total": sum(r["cpu_seconds"] for r in rows),
             "wall_seconds_this_call": time.perf_counter() - t0}
    if name in ("onset", "square6", "tc"):
        entry["onsets"] = _onsets(rows)
    _update_summary(out, name, entry)
    for r in rows:
        print(f"mu {r['friction']} f* {r['fstar']:.2f} Gamma {r['gamma']:.2f}: lambda/H {r['lambda_over_H']:.2f}"
              f" +- {r['lambda_over_H_err']:.2f} (exp {r['lambda_exp_over_H']:.2f}), "
              f"order {r['order_parameter_d']:.2f} d, contrast {r['contrast']:.1f}, C(T) {r['c1']:.2f}, "
              f"peak {r['spectral_peak_f']:.2f} f, m2/m4/m6 {r['m2']:.2f}/{r['m4']:.2f}/{r['m6']:.2f} "
              f"-> {r['symmetry']}, {r['cpu_seconds']:.0f} CPU s", flush=True)
    for k, o in entry.get("onsets", {}).items():
        print(f"{k}: Gamma_c = {o['gamma_c']:.2f} [{o['low']:.2f}, {o['high']:.2f}]", flush=True)
    return runs


def _cached_runs(cache, p, workers=0):
    """The cached runs of a part (run_sweep finds them in the cache and runs nothing)."""
    return P.run_sweep(part_layers(p), p["periods"], workers=0, cache_dir=cache, progress=False,
                       samples_per_period=4)


def _field_panels(fig, axes, run, row, title):
    """The last strobe's height field, log S(k) of the saturated strobes, S(theta) on the ring of k*."""
    import matplotlib.pyplot as plt

    layer, d = run.layer, run.layer.diameter
    L = layer.lengths_xy
    sat = run.saturated()
    h = sat[-1]
    dh = (h - h.mean()) / d
    lim = float(np.percentile(np.abs(dh), 95))
    axes[0].imshow(dh, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim,
                   extent=(0, L[0] / d, 0, L[1] / d))
    axes[0].set_title(f"{title}: h - <h> (d)", fontsize=8)
    axes[0].set_xlabel("x / d", fontsize=8)
    KX, KY, S = P.structure_factor(sat, L)
    Ss = np.fft.fftshift(S)
    kx, ky = np.fft.fftshift(KX[0]) * d, np.fft.fftshift(KY[:, 0]) * d
    axes[1].imshow(np.log10(Ss + Ss.max() * 1e-4), origin="lower", extent=(kx[0], kx[-1], ky[0], ky[-1]),
                   cmap="magma")
    axes[1].add_patch(plt.Circle((0, 0), 2 * np.pi / row["lambda_d"], fill=False, color="c", ls="--"))
    lim_k = 2.2 * 2 * np.pi / row["lambda_d"]
    axes[1].set_xlim(-lim_k, lim_k)
    axes[1].set_ylim(-lim_k, lim_k)
    axes[1].set_title(rf"log S(k); $\lambda = {row['lambda_d']:.1f} \pm {row['lambda_err_d']:.1f}\,d$", fontsize=8)
    axes[1].set_xlabel("$k_x d$", fontsize=8)
    sym = P.pattern_symmetry(sat, L, tiles=row["tiles"])
    axes[2].plot(np.degrees(sym.angles), sym.profile / sym.profile.max(), "-", lw=1)
    axes[2].set_xlim(0, 360)
    axes[2].set_xticks([0, 90, 180, 270, 360])
    axes[2].set_title(f"S on the ring: m2 {row['m2']:.2f}, m4 {row['m4']:.2f}, m6 {row['m6']:.2f} "
                      f"-> {row['symmetry']}", fontsize=8)
    axes[2].set_xlabel("angle of k (deg)", fontsize=8)
    for ax in axes:
        ax.tick_params(labelsize=7)


def figures(out, cache, parts, render_size=900):
    """friction_compare.png, onset_friction.png and the large layer's large_top.png / large_fields.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary = json.loads((out / "friction_summary.json").read_text())
    if "compare" in summary:
        p = parts["compare"]
        runs = _cached_runs(cache, p)
        rows = summary["compare"]["rows"]
        fig, ax = plt.subplots(len(runs), 3, figsize=(11, 3.1 * len(runs)), squeeze=False)
        for i, (run, row) in enumerate(zip(runs, rows)):
            mu = "smooth" if row["friction"] is None else f"rough mu = {row['friction']}"
            _field_panels(fig, ax[i], run, row, rf"{mu}, $f^* = {row['fstar']}$, $\Gamma = {row['gamma']}$")
        fig.tight_layout()
        fig.savefig(out / "friction_compare.png", dpi=90)
        plt.close(fig)
    if "onset" in summary or "square6" in summary:
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        series = []
        if "onset" in summary:
            for key, label in (("mu=0.5", "rough, square 48 d, H = 4 d"), ("smooth", "smooth, square 48 d, H = 4 d")):
                mu = None if key == "smooth" else MU
                series.append((label, [r for r in summary["onset"]["rows"] if r["friction"] == mu],
                               summary["onset"]["onsets"].get(key)))
        if "square6" in summary:
            series.append(("smooth, square 48 d, H = 6 d", summary["square6"]["rows"],
                           summary["square6"]["onsets"].get("smooth")))
        if "tc" in summary:
            series.append(("smooth, square 48 d, H = 4 d, TC 2 us", summary["tc"]["rows"],
                           summary["tc"]["onsets"].get("smooth")))
        strip = out / "summary.json"
        if strip.exists():
            s3 = json.loads(strip.read_text())
            series.append(("smooth, strip 160 x 8 d, H = 6 d", [r for r in s3["rows"] if r["fstar"] == 0.4],
                           s3["onsets"].get("0.4")))
        for i, (label, pts, o) in enumerate(series):
            pts = sorted(pts, key=lambda r: r["gamma"])
            g = np.array([r["gamma"] for r in pts])
            lab = label if o is None else rf"{label}: $\Gamma_c$ = {o['gamma_c']:.2f}"
            ax.plot(g, [r["order_parameter_d"] for r in pts], "o", color=f"C{i}", label=lab, ms=4)
            if o is not None:
                gg = np.linspace(min(o["fitted_gammas"]), max(o["fitted_gammas"]), 200)
                ax.plot(gg, P.onset_amplitude(gg, o["gamma_c"], o["slope"], o["floor"]),
                        "-", color=f"C{i}", lw=1)
                ax.axvspan(o["low"], o["high"], color=f"C{i}", alpha=0.12)
        ax.axvline(2.5, color="k", ls=":", lw=1, label=r"experiment $\Gamma_c \approx 2.5$")
        ax.set_xlabel(r"$\Gamma$ ($f^* = 0.4$)")
        ax.set_ylabel("order parameter / d")
        ax.legend(fontsize=6.5)
        fig.tight_layout()
        fig.savefig(out / "onset_friction.png", dpi=110)
        plt.close(fig)
    if "large" in summary:
        p = parts["large"]
        layer = part_layers(p)[0]
        stem = f"large-{layer.digest()}-p{p['periods']}"
        done = cache / f"{stem}-run.npz"
        run = P.LayerRun.load(done) if done.exists() else _partial_run(layer, cache / stem,
                                                                     cache / f"{stem}-final.npz", 4)
        row = summary["large"]["rows"][0]
        fig, ax = plt.subplots(1, 3, figsize=(11, 3.4))
        _field_panels(fig, ax, run, row, f"N = {row['n']}, rough")
        fig.tight_layout()
        fig.savefig(out / "large_fields.png", dpi=90)
        plt.close(fig)
        final = cache / f"{stem}-final.npz"
        if final.exists():
            from granular.render import write_png
            z = np.load(final)
            r = P.layer_renderer(layer, size=(render_size, render_size), sphere_resolution=6, antialias=None)
            img = r.render(z["positions"], z["radii"], z["species"], base_height=float(z["base_height"]))
            r.close()
            write_png(img, out / "large_top.png")


def main(argv=None):
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("part", choices=sorted(PARTS) + ["figures"])
    ap.add_argument("--small", action="store_true", help="tiny layers (seconds)")
    ap.add_argument("--workers", type=int, default=1, help="dask worker processes (0: run here)")
    ap.add_argument("--cache", default="/tmp/patterns_friction_cache", help="folder of the finished layers")
    ap.add_argument("--out", default="docs/_static/patterns", help="folder of friction_summary.json, figures")
    ap.add_argument("--partial", action="store_true",
                    help="large: analyse the periods its checkpoint holds (the run unfinished)")
    ap.add_argument("--render-size", type=int, default=900, help="pixels a side of the large layer's top view")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = SMALL if a.small else PARTS
    if a.part == "figures":
        figures(out, Path(a.cache), parts, a.render_size)
        return
    run_part(a.part, parts[a.part], a, out)


if __name__ == "__main__":
    main()
