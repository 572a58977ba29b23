"""``granular patterns``: one vibrated layer, strobed, and its pattern's numbers.

Runs a :class:`granular.patterns.Layer` for ``--periods`` drive periods and
prints one JSON object: the wavelength (in diameters and over H, beside the
experiments' dispersion relation), the order parameter, the contrast of the
S(k) peak, the angular harmonics m2, m4, m6 of S(k) and the symmetry they
give (stripes, squares, hexagons or disordered), the correlations one and two periods apart and the spectral peak
of the dominant mode (0.5: the response at f / 2).  The second half of the
run is analysed.  ``--friction`` mu makes the spheres rough (Walton's friction
law, ``--beta0``).  Sweeps and figures: examples/patterns_sweep.py and
examples/patterns_friction.py.
"""

from __future__ import annotations

import json

__all__ = ["add_parser", "run"]

_FLAGS = {"depth": "--depth", "side": "--side", "width": "--width", "gamma": "--gamma",
          "fstar": "--fstar", "restitution": "--restitution", "periods": "--periods",
          "samples_per_period": "--samples-per-period", "diameter": "--diameter", "friction": "--friction",
          "beta0": "--beta0"}


def add_parser(sub):
    p = sub.add_parser("patterns", help="standing waves of a vibrated layer: wavelength, onset, f / 2")
    p.add_argument("--depth", type=float, default=6.0, help="layer depth H in diameters (default 6)")
    p.add_argument("--side", type=float, default=64.0, help="box side L in diameters (default 64)")
    p.add_argument("--width", type=float, default=None, help="box width in diameters (default: square)")
    p.add_argument("--gamma", type=float, required=True, help="Gamma = A (2 pi f)^2 / g")
    p.add_argument("--fstar", type=float, required=True, help="f* = f sqrt(H / g)")
    p.add_argument("--restitution", type=float, default=0.7, help="pair and base restitution (default 0.7)")
    p.add_argument("--diameter", type=float, default=1e-3, help="sphere diameter, m (default 1e-3)")
    p.add_argument("--periods", type=int, default=30, help="drive periods to run (default 30)")
    p.add_argument("--samples-per-period", type=int, default=4, help="height fields a period (default 4)")
    p.add_argument("--friction", type=float, default=None,
                   help="Coulomb friction mu of rough spheres (default: smooth spheres)")
    p.add_argument("--beta0", type=float, default=0.35,
                   help="tangential restitution of sticking contacts, with --friction (default 0.35)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)
    return p


def run(args):
    from .. import patterns as P
    from ..errors import ValidationError

    try:
        layer = P.Layer(depth=args.depth, side=args.side, width=args.width, gamma=args.gamma,
                        fstar=args.fstar, restitution=args.restitution, diameter=args.diameter,
                        seed=args.seed, friction=args.friction, beta0=args.beta0)
        if args.periods < 2:
            raise ValidationError("periods", args.periods, "a whole number >= 2 (the second half is analysed)")
        res = P.run_layer(layer, args.periods, samples_per_period=args.samples_per_period)
    except ValidationError as e:
        raise e.renamed(_FLAGS.get(e.field, e.field)) from None
    d, L = layer.diameter, layer.lengths_xy
    sat = res.saturated()
    w = P.dominant_wavelength(sat, L)
    out = {"n": layer.n_particles, "frequency_hz": layer.frequency, "amplitude_m": layer.amplitude,
           "lambda_d": w.wavelength / d, "lambda_err_d": w.error / d,
           "lambda_over_H": w.wavelength / layer.thickness,
           "lambda_exp_over_H": float(P.experimental_wavelength(layer.fstar)),
           "order_parameter_d": P.pattern_amplitude(sat, L) / d, "contrast": P.pattern_contrast(sat, L),
           "collisions": res.collisions, "cpu_seconds": round(res.cpu_seconds, 3)}
    sym = P.pattern_symmetry(sat, L)
    out.update(m2=sym.harmonics[2], m4=sym.harmonics[4], m6=sym.harmonics[6], symmetry=sym.kind)
    if len(res.heights) // 2 >= 4 * res.samples_per_period:
        sub = P.subharmonic(res.heights[len(res.heights) // 2:], res.samples_per_period, L)
        out.update(c1=sub.c1, c2=sub.c2, spectral_peak_f=sub.peak)
    print(json.dumps(out))
    return 0
