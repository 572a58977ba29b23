"""Faraday patterns of a vibrated granular layer: onset, wavelength, f / 2.
========================================================================

    python examples/patterns_sweep.py                      # the study of docs/guide/patterns.rst
    python examples/patterns_sweep.py --small --workers 0 --out /tmp/pat   # seconds

Frictionless inelastic spheres (restitution 0.7, TC model) in layers 6
diameters deep on a sinusoidal base (granular.patterns): a sweep of Gamma
at one f*, and a few (f*, Gamma) points more for the dispersion relation
(``FULL``; ``--small``: ``SMALL``).  Every layer runs its drive periods
through dask (``--workers`` single-threaded processes; 0 runs them here),
each finished layer cached in ``--cache``.  The second half of each run (the
saturated pattern) is analysed: the dominant wavelength from the strobed
height field's S(k), the order parameter, the peak's contrast and the fields
one and two periods apart.  Gamma_c is the fit of
amplitude^2 = b + a max(0, Gamma - Gamma_c), and lambda(f*) is compared with
the experiments' lambda / H = 1.0 + 1.1 f*^(-1.32 +- 0.03).

The layers are strips ``--side`` long and ``--width`` wide (periodic both
ways): the stripes of a frictionless layer line up across the strip, and the
strip holds many wavelengths at a fraction of a square box's spheres.

Writes into ``--out``: ``summary.json`` (every number, with CPU and wall
seconds), ``dispersion.png``, ``amplitude.png``, ``subharmonic.png`` and, when
``--square`` names the ``heights.npz`` of examples/patterns_movie.py,
``structure_factor.png``.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from granular import patterns as P

FULL = dict(depth=6.0, side=160.0, width=8.0, periods=30, swept=0.4,
            gammas=(1.7, 2.0, 2.3, 2.6, 2.9, 3.2, 3.5),
            extra=((0.3, 2.6), (0.3, 3.2), (0.5, 2.6), (0.5, 3.2), (0.6, 3.2), (0.6, 3.6)))
SMALL = dict(depth=4.0, side=32.0, width=4.0, periods=8, swept=0.5,
             gammas=(2.0, 2.6, 3.2, 3.5), extra=((0.6, 3.2),))


def study_layers(p):
    """The layers of the study: a Gamma sweep at f* = ``swept``, then the
    (f*, Gamma) points of ``extra`` for the dispersion relation."""
    points = [(p["swept"], g) for g in p["gammas"]] + list(p["extra"])
    return [P.Layer(depth=p["depth"], side=p["side"], width=p["width"], gamma=g, fstar=f) for f, g in points]


def analyse(run):
    layer, d = run.layer, run.layer.diameter
    L = layer.lengths_xy
    sat = run.saturated()
    w = P.dominant_wavelength(sat, L)
    half = run.heights[len(run.heights) // 2:]
    sub = P.subharmonic(half, run.samples_per_period, L)
    return {"fstar": layer.fstar, "gamma": layer.gamma, "n": layer.n_particles,
            "frequency_hz": layer.frequency, "amplitude_mm": layer.amplitude * 1e3,
            "lambda_d": w.wavelength / d, "lambda_err_d": w.error / d,
            "lambda_over_H": w.wavelength / layer.thickness, "lambda_over_H_err": w.error / layer.thickness,
            "lambda_exp_over_H": float(P.experimental_wavelength(layer.fstar)),
            "order_parameter_d": P.pattern_amplitude(sat, L) / d,
            "contrast": P.pattern_contrast(sat, L), "c1": sub.c1, "c2": sub.c2,
            "spectral_peak_f": sub.peak, "collisions": run.collisions,
            "cpu_seconds": run.cpu_seconds, "wall_seconds": run.wall_seconds}


def figures(out, rows, onsets, runs, square=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # lambda(f*) against the dispersion relation: every layer, filled where a pattern stands out
    fig, ax = plt.subplots(figsize=(5, 3.6))
    fs = np.linspace(0.25, 0.7, 200)
    ax.plot(fs, P.experimental_wavelength(fs), "k-", label=r"experiment $1.0 + 1.1 f^{*-1.32}$")
    ax.fill_between(fs, P.experimental_wavelength(fs, 1.29), P.experimental_wavelength(fs, 1.35),
                    color="0.8", label=r"exponent $1.32 \pm 0.03$")
    norm = matplotlib.colors.Normalize(min(r["gamma"] for r in rows), max(r["gamma"] for r in rows))
    for r in rows:
        on = r["contrast"] > P.CONTRAST_THRESHOLD
        c = plt.cm.viridis(norm(r["gamma"]))
        ax.errorbar(r["fstar"], r["lambda_over_H"], yerr=r["lambda_over_H_err"], fmt="o", capsize=3,
                    color=c, mfc=c if on else "white")
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="viridis"), ax=ax, label=r"$\Gamma$")
    ax.plot([], [], "o", color="0.3", label="pattern (contrast > 5)")
    ax.plot([], [], "o", color="0.3", mfc="white", label="no clear pattern")
    ax.set_xlabel(r"$f^* = f\sqrt{H/g}$")
    ax.set_ylabel(r"$\lambda / H$")
    ax.set_ylim(0, 12)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "dispersion.png", dpi=110)
    plt.close(fig)

    # order parameter against Gamma, with the onset fits
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for i, (f, o) in enumerate(sorted(onsets.items())):
        pts = sorted((r for r in rows if r["fstar"] == f), key=lambda r: r["gamma"])
        g = np.array([r["gamma"] for r in pts])
        ax.plot(g, [r["order_parameter_d"] for r in pts], "o", color=f"C{i}", label=f"$f^* = {f}$")
        gg = np.linspace(min(o["fitted_gammas"]), max(o["fitted_gammas"]), 200)
        ax.plot(gg, P.onset_amplitude(gg, o["gamma_c"], o["slope"], o["floor"]),
                "-", color=f"C{i}", lw=1)
        ax.axvspan(o["low"], o["high"], color=f"C{i}", alpha=0.15)
    ax.axvline(2.5, color="k", ls=":", lw=1, label=r"experiment $\Gamma_c \approx 2.5$")
    ax.set_xlabel(r"$\Gamma = A(2\pi f)^2/g$")
    ax.set_ylabel("order parameter / d")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "amplitude.png", dpi=110)
    plt.close(fig)

    # f / 2: the dominant mode through the last periods and its spectrum
    pick = runs[int(np.argmax([r["contrast"] for r in rows]))]     # the clearest pattern
    half = pick.heights[len(pick.heights) // 2:]
    sub = P.subharmonic(half, pick.samples_per_period, pick.layer.lengths_xy)
    n = len(sub.series)
    t = np.arange(n) / pick.samples_per_period
    a = sub.series * np.exp(-1j * np.angle(sub.series[np.argmax(np.abs(sub.series))]))
    fig, (ax0, ax1, ax2) = plt.subplots(1, 3, figsize=(12, 3.4))
    hx = pick.heights.mean(axis=1)                   # the strip's h(x, t), averaged across it
    d = pick.layer.diameter
    ax0.imshow((hx - hx.mean(axis=1, keepdims=True)) / d, aspect="auto", origin="lower", cmap="RdBu_r",
               extent=(0, pick.layer.lengths_xy[0] / d, 0, len(hx) / pick.samples_per_period))
    ax0.set_xlabel("x / d")
    ax0.set_ylabel("t / T")
    ax0.set_title("h(x, t) - <h>", fontsize=9)
    t = t + len(pick.heights) // 2 / pick.samples_per_period
    ax1.plot(t, a.real / np.abs(a).max(), ".-", lw=1)
    ax1.plot(t[::pick.samples_per_period], (a.real / np.abs(a).max())[::pick.samples_per_period], "o",
             color="C3", label="strobe (drive phase 0)")
    ax1.set_xlabel("t / T (drive periods)")
    ax1.set_ylabel(r"Re $h_{k^*}(t)$ (normalised)")
    ax1.legend(fontsize=8)
    ax2.semilogy(sub.freqs, sub.power / sub.power.max(), "o-", ms=3)
    ax2.axvline(0.5, color="C3", ls=":", label="f / 2")
    ax2.set_xlabel("frequency / f")
    ax2.set_ylabel("power of the dominant mode")
    ax2.legend(fontsize=8)
    fig.suptitle(rf"$f^* = {pick.layer.fstar}$, $\Gamma = {pick.layer.gamma}$: "
                 rf"$C(T) = {sub.c1:.2f}$, $C(2T) = {sub.c2:.2f}$", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "subharmonic.png", dpi=110)
    plt.close(fig)

    if square is not None:
        z = np.load(square)
        h, L, m = z["heights"].astype(float), tuple(z["lengths"]), int(z["samples_per_period"])
        d = json.loads(str(z["layer"]))["diameter"]
        strobe = h[::m]
        sat = strobe[len(strobe) // 2:]
        KX, KY, S = P.structure_factor(sat, L)
        w = P.dominant_wavelength(sat, L)
        band = np.abs(np.hypot(KX, KY) - w.k) <= 0.5 * w.k     # 0.5 k* to 1.5 k*

        def passed(h):
            return np.fft.ifft2(np.where(band, np.fft.fft2(h - h.mean()), 0)).real

        fig, ax = plt.subplots(1, 4, figsize=(14, 3.5))
        ext = np.array(L) / d
        for j, (field, title) in enumerate(((strobe[-2], "h / d, period n"),
                                            (passed(strobe[-2]), "band-passed, period n"),
                                            (passed(strobe[-1]), "band-passed, period n + 1"))):
            dh = (field - field.mean()) / d
            lim = float(np.percentile(np.abs(dh), 95))      # a few grains thrown high saturate
            ax[j].imshow(dh, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim,
                         extent=(0, ext[0], 0, ext[1]))
            ax[j].set_title(title, fontsize=9)
            ax[j].set_xlabel("x / d")
        Ss = np.fft.fftshift(S)
        kx, ky = np.fft.fftshift(KX[0]) * d, np.fft.fftshift(KY[:, 0]) * d
        ax[3].imshow(np.log10(Ss + Ss.max() * 1e-4), origin="lower",
                     extent=(kx[0], kx[-1], ky[0], ky[-1]), cmap="magma")
        ax[3].add_patch(plt.Circle((0, 0), w.k * d, fill=False, color="c", ls="--"))
        ax[3].set_title(rf"log S(k); $\lambda = {w.wavelength / d:.1f} \pm {w.error / d:.1f}\,d$", fontsize=9)
        ax[3].set_xlabel("$k_x d$")
        ax[3].set_ylabel("$k_y d$")
        ax[3].set_xlim(-1, 1)
        ax[3].set_ylim(-1, 1)
        fig.tight_layout()
        fig.savefig(out / "structure_factor.png", dpi=100)
        plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--small", action="store_true", help="a few small layers (seconds)")
    ap.add_argument("--workers", type=int, default=1, help="dask worker processes (0: run here)")
    ap.add_argument("--cache", default=None, help="folder of the finished layers (.npz)")
    ap.add_argument("--out", default="docs/_static/patterns", help="folder of the figures and summary.json")
    ap.add_argument("--square", default=None, help="heights.npz of examples/patterns_movie.py")
    ap.add_argument("--no-plots", action="store_true")
    a = ap.parse_args(argv)

    p = SMALL if a.small else FULL
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    layers = study_layers(p)
    print(f"{len(layers)} layers of {layers[0].n_particles} spheres, {p['periods']} periods each")
    t0 = time.perf_counter()
    runs = P.run_sweep(layers, p["periods"], workers=a.workers, cache_dir=a.cache, samples_per_period=4)
    wall = time.perf_counter() - t0
    rows = [analyse(r) for r in runs]
    onsets = {}
    for f in (p["swept"],):
        pts = sorted((r for r in rows if r["fstar"] == f), key=lambda r: r["gamma"])
        # the fit takes the rise, not the saturation: Gamma up to the first whose order
        # parameter reaches 80 % of the largest (at least four points)
        top = max(r["order_parameter_d"] for r in pts)
        last = next(i for i, r in enumerate(pts) if r["order_parameter_d"] >= 0.8 * top)
        fit = pts[:max(last + 1, 4)]
        o = P.onset([r["gamma"] for r in fit], [r["order_parameter_d"] for r in fit])
        onsets[f] = {"gamma_c": o.gamma_c, "low": o.low, "high": o.high, "slope": o.slope, "floor": o.floor,
                     "fitted_gammas": [r["gamma"] for r in fit],
                     "first_contrast_above": next((r["gamma"] for r in sorted(pts, key=lambda r: r["gamma"])
                                                   if r["contrast"] > P.CONTRAST_THRESHOLD), None)}
    summary = {"parameters": {k: v for k, v in p.items()},
               "restitution": layers[0].restitution, "contact_time_s": layers[0].contact_time,
               "rows": rows, "onsets": {str(k): v for k, v in onsets.items()},
               "cpu_seconds_total": sum(r["cpu_seconds"] for r in rows), "wall_seconds_this_call": wall}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    for r in rows:
        print(f"f* {r['fstar']:.2f} Gamma {r['gamma']:.2f}: lambda/H {r['lambda_over_H']:.2f} "
              f"+- {r['lambda_over_H_err']:.2f} (exp {r['lambda_exp_over_H']:.2f}), "
              f"order {r['order_parameter_d']:.2f} d, contrast {r['contrast']:.1f}, C(T) {r['c1']:.2f}, "
              f"C(2T) {r['c2']:.2f}, peak {r['spectral_peak_f']:.2f} f, {r['cpu_seconds']:.0f} CPU s")
    for f, o in onsets.items():
        print(f"f* {f}: Gamma_c = {o['gamma_c']:.2f} [{o['low']:.2f}, {o['high']:.2f}]; "
              f"first Gamma with contrast > {P.CONTRAST_THRESHOLD:g}: {o['first_contrast_above']}")
    if not a.no_plots:
        figures(out, rows, onsets, runs, a.square)


if __name__ == "__main__":
    main()
