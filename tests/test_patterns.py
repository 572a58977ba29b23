"""granular.patterns: the height-field analysis on synthetic fields, the
parameters' refusals, and a small vibrated layer through the whole pipeline."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granular import ValidationError
from granular import patterns as P

L = (0.064, 0.064)
N = 32


def _grid(n=N, lengths=L):
    x = (np.arange(n) + 0.5) / n * lengths[0]
    y = (np.arange(n) + 0.5) / n * lengths[1]
    return np.meshgrid(x, y)


# ------------------------------------------------------------------ synthetic fields

@settings(max_examples=60, deadline=None)
@given(nx=st.integers(-6, 6), ny=st.integers(-6, 6), phase=st.floats(0, 2 * math.pi),
       amp=st.floats(1e-5, 1e-2), offset=st.floats(-1e-2, 1e-2))
def test_stripes_peak_at_their_wavevector(nx, ny, phase, amp, offset):
    if nx == 0 and ny == 0 or nx * nx + ny * ny > 36:
        return
    X, Y = _grid()
    kx, ky = 2 * np.pi * nx / L[0], 2 * np.pi * ny / L[1]
    h = offset + amp * np.cos(kx * X + ky * Y + phase)
    w = P.dominant_wavelength(h, L)
    k = math.hypot(kx, ky)
    assert w.k == pytest.approx(k, rel=1e-9)
    assert w.wavelength == pytest.approx(2 * math.pi / k, rel=1e-9)
    # a pure mode: no spread, no frame-to-frame scatter
    assert w.error <= 1e-9 * w.wavelength
    # the order parameter is the stripes' amplitude (rounding of the FFT ~ n eps |h|)
    assert P.pattern_amplitude(h, L) == pytest.approx(amp, rel=1e-6, abs=1e-9 * (abs(offset) + amp))


@settings(max_examples=30, deadline=None)
@given(n=st.integers(2, 6), amp=st.floats(1e-4, 1e-2))
def test_squares_peak_at_their_wavenumber_with_root_two_amplitude(n, amp):
    X, Y = _grid()
    k = 2 * np.pi * n / L[0]
    h = amp * (np.cos(k * X) + np.cos(k * Y))
    w = P.dominant_wavelength(h, L)
    assert w.wavelength == pytest.approx(L[0] / n, rel=1e-9)
    assert P.pattern_amplitude(h, L) == pytest.approx(math.sqrt(2) * amp, rel=1e-6)
    assert P.pattern_contrast(h, L) > 1e6


def test_noise_has_no_pattern_and_a_noisy_stripe_has_one(rng):
    noise = rng.normal(0.0, 1e-3, (24, N, N))
    assert P.pattern_contrast(noise, L) < P.CONTRAST_THRESHOLD
    X, _ = _grid()
    stripes = noise + 1e-3 * np.cos(2 * np.pi * 3 * X / L[0])
    assert P.pattern_contrast(stripes, L) > 4 * P.CONTRAST_THRESHOLD
    w = P.dominant_wavelength(stripes, L)
    assert abs(w.wavelength - L[0] / 3) < 3 * w.error + 1e-12
    assert w.error < 0.1 * w.wavelength


def test_a_wavelength_between_box_modes_is_interpolated_with_an_error_bar(rng):
    # 3.5 wavelengths across the box: no mode of the box matches; the weighted
    # k* falls between the modes 3 and 4 and the error bar covers the truth
    X, _ = _grid(64)
    frames = np.array([np.cos(2 * np.pi * 3.5 * X / L[0] + p) for p in rng.uniform(0, 6.3, 12)])
    w = P.dominant_wavelength(frames, L)
    assert L[0] / 4 < w.wavelength < L[0] / 3
    assert abs(w.wavelength - L[0] / 3.5) < 2 * w.error


def test_structure_factor_obeys_parseval(rng):
    h = rng.normal(0.0, 1.0, (N, N))
    _, _, S = P.structure_factor(h, L)
    assert S.sum() == pytest.approx(h.size * h.var(), rel=1e-12)


def test_height_field_takes_the_quantile_of_sphere_tops():
    # bin (0, 0): tops 1..10 mm -> 90 % quantile at index floor(0.9 * 9) = 8 -> 9 mm
    z = np.arange(1, 11) * 1e-3
    pos = np.column_stack([np.full(10, 0.001), np.full(10, 0.001), z])
    h = P.height_field(pos, 0.0, (0.004, 0.004), 2, base_height=0.0, quantile=0.9)
    assert h[0, 0] == pytest.approx(9e-3)
    assert h[0, 1] == h[1, 0] == h[1, 1] == 0.0      # empty bins at the base
    h = P.height_field(pos, 5e-4, (0.004, 0.004), 2, base_height=1e-3, quantile=1.0)
    assert h[0, 0] == pytest.approx(10e-3 + 5e-4 - 1e-3)


def test_subharmonic_test_tells_f_over_two_from_f(rng):
    X, _ = _grid()
    h = 1e-3 * np.cos(2 * np.pi * 4 * X / L[0])
    m, periods = 4, 32
    t = np.arange(m * periods) / m
    noise = rng.normal(0.0, 2e-4, (len(t), N, N))
    half = P.subharmonic(np.cos(np.pi * t)[:, None, None] * h + noise, m, L)
    assert half.c1 < -0.8 and half.c2 > 0.8 and half.peak == 0.5
    whole = P.subharmonic(np.cos(2 * np.pi * t)[:, None, None] * h + noise, m, L)
    assert whole.c1 > 0.8 and whole.peak == 1.0
    flat = P.subharmonic(noise, m, L)
    assert abs(flat.c1) < 0.2 and abs(flat.c2) < 0.2


@settings(max_examples=40, deadline=None)
@given(gc=st.floats(2.2, 3.2), slope=st.floats(1e-7, 1e-5), floor=st.floats(0, 1e-8))
def test_onset_fit_recovers_a_supercritical_bifurcation(gc, slope, floor):
    g = np.linspace(2.0, 3.5, 9)
    a = np.sqrt(floor + slope * np.maximum(0.0, g - gc))
    fit = P.onset(g, a)
    assert fit.low <= gc + 1e-3 and fit.high >= gc - 1e-3
    assert fit.gamma_c == pytest.approx(gc, abs=2e-3)


def test_onset_amplitude_is_the_fitted_law():
    # below onset the floor, above it floor + slope (Gamma - Gamma_c), never negative
    assert P.onset_amplitude([2.0, 3.0], 2.5, 4.0, 1.0) == pytest.approx([1.0, np.sqrt(3.0)])
    assert P.onset_amplitude([2.0], 2.5, 4.0, -1.0) == pytest.approx([0.0])


def test_dispersion_relation_is_the_experiments():
    assert P.experimental_wavelength(1.0) == pytest.approx(2.1)
    assert P.experimental_wavelength(0.4) == pytest.approx(1.0 + 1.1 * 0.4 ** -1.32)


# ------------------------------------------------------------------ refusals

@pytest.mark.parametrize("field, value", [("gamma", 0.0), ("gamma", -1.0), ("fstar", 0.0),
                                          ("fstar", float("nan")), ("depth", 0.5), ("side", 2.0),
                                          ("side", -8.0), ("restitution", 1.5)])
def test_bad_layer_parameters_are_refused_naming_the_field(field, value):
    kw = dict(depth=3.0, side=16.0, gamma=2.5, fstar=0.4)
    kw[field] = value
    with pytest.raises(ValidationError, match=rf"^{field} = "):
        P.Layer(**kw)


def test_layer_parameters_give_the_drive():
    layer = P.Layer(depth=4.0, side=20.0, gamma=2.5, fstar=0.5, diameter=1e-3)
    f = 0.5 / math.sqrt(4e-3 / P.G)
    assert layer.frequency == pytest.approx(f)
    assert layer.amplitude * (2 * math.pi * f) ** 2 / P.G == pytest.approx(2.5)
    assert layer.n_particles == 1600
    scene = layer.scene()
    assert scene.n_particles == 1600 and scene.container.periodic == (True, True, False)


# ------------------------------------------------------------------ a layer through the pipeline

@pytest.fixture(scope="module")
def strip_runs():
    """A strip 64 x 6 diameters, 6 deep, at f* = 0.5: well above onset
    (Gamma = 3.2, 16 periods) and below it (Gamma = 1.5, 4 periods)."""
    above = P.run_layer(P.Layer(depth=6, side=64, width=6, gamma=3.2, fstar=0.5), 16)
    below = P.run_layer(P.Layer(depth=6, side=64, width=6, gamma=1.5, fstar=0.5), 4)
    return above, below


def test_above_onset_a_subharmonic_wave_of_the_experiments_wavelength(strip_runs):
    run, _ = strip_runs
    layer = run.layer
    assert run.heights.shape == (16 * 4, 3, 32) and len(run.strobe) == 16
    # strobes one drive period apart: the phase of the drive is the same
    assert np.allclose(np.diff(run.times[::4]), 1.0 / layer.frequency, rtol=1e-9)
    sat = run.saturated()
    w = P.dominant_wavelength(sat, layer.lengths_xy)
    lam_exp = P.experimental_wavelength(layer.fstar) * layer.thickness
    assert abs(w.wavelength / lam_exp - 1.0) < 0.35
    sub = P.subharmonic(run.heights[len(run.heights) // 2:], 4, layer.lengths_xy)
    assert sub.peak == 0.5                     # the dominant mode oscillates at f / 2
    assert sub.c1 < -0.15 and sub.c2 > 0.1 and sub.c2 - sub.c1 > 0.4


def test_below_onset_the_layer_stays_flat(strip_runs):
    above, below = strip_runs
    L, d = below.layer.lengths_xy, below.layer.diameter
    flat = P.pattern_amplitude(below.saturated(), L)
    assert flat < 0.3 * d
    assert P.pattern_contrast(below.saturated(), L) < P.CONTRAST_THRESHOLD
    assert P.pattern_amplitude(above.saturated(), above.layer.lengths_xy) > 4 * flat


def test_sweep_runs_in_order_and_caches(tmp_path):
    layers = [P.Layer(depth=2, side=12, width=4, gamma=g, fstar=0.5) for g in (3.0, 2.0)]
    runs = P.run_sweep(layers, 2, workers=0, cache_dir=tmp_path, progress=False, samples_per_period=2)
    assert [r.layer.gamma for r in runs] == [3.0, 2.0]
    assert len(list(tmp_path.glob("layer-*.npz"))) == 2
    again = P.run_sweep(layers, 2, workers=0, cache_dir=tmp_path, progress=False, samples_per_period=2)
    assert all(np.array_equal(a.heights, b.heights.astype(np.float32)) for a, b in zip(again, runs))
    with pytest.raises(ValidationError, match=r"^workers = "):
        P.run_sweep(layers, 2, workers=-1)
    with pytest.raises(ValidationError, match=r"^periods = "):
        P.run_layer(layers[0], 0)


@pytest.mark.parametrize("argv, flag", [(["--gamma", "0", "--fstar", "0.4"], "--gamma"),
                                        (["--gamma", "3", "--fstar", "-1"], "--fstar"),
                                        (["--gamma", "3", "--fstar", "0.4", "--depth", "0.2"], "--depth"),
                                        (["--gamma", "3", "--fstar", "0.4", "--side", "2"], "--side"),
                                        (["--gamma", "3", "--fstar", "0.4", "--periods", "1"], "--periods"),
                                        (["--gamma", "3", "--fstar", "0.4", "--friction", "-0.5"], "--friction"),
                                        (["--gamma", "3", "--fstar", "0.4", "--friction", "0.5", "--beta0", "2"],
                                         "--beta0")])
def test_cli_refuses_bad_parameters_naming_the_flag(capsys, argv, flag):
    from granular import cli

    assert cli.main(["patterns"] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"granular: error: {flag} = ")


def test_cli_prints_the_patterns_numbers(capsys):
    import json

    from granular import cli

    assert cli.main(["patterns", "--gamma", "3", "--fstar", "0.5", "--side", "16", "--width", "4",
                     "--depth", "3", "--periods", "8"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n"] == 192 and out["lambda_exp_over_H"] == pytest.approx(P.experimental_wavelength(0.5))
    assert {"lambda_d", "order_parameter_d", "contrast", "c1", "c2", "spectral_peak_f", "m4", "symmetry"} <= set(out)


def test_examples_run_small(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, str(root / "examples/patterns_movie.py"), "--side", "16", "--depth", "3",
                    "--periods", "4", "--size", "64", "--out", str(tmp_path)], check=True, cwd=tmp_path)
    assert (tmp_path / "pattern.gif").stat().st_size > 0 and (tmp_path / "heights.npz").is_file()
    subprocess.run([sys.executable, str(root / "examples/patterns_sweep.py"), "--small", "--workers", "0",
                    "--out", str(tmp_path), "--square", str(tmp_path / "heights.npz")], check=True, cwd=tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["rows"]) == 5 and "0.5" in summary["onsets"]
    for name in ("dispersion", "amplitude", "subharmonic", "structure_factor"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0
    script = str(root / "examples/patterns_friction.py")
    for part in ("compare", "onset", "large", "figures"):
        subprocess.run([sys.executable, script, part, "--small", "--workers", "0", "--cache", str(tmp_path / "c"),
                        "--out", str(tmp_path), "--render-size", "64"], check=True, cwd=tmp_path)
    friction = json.loads((tmp_path / "friction_summary.json").read_text())
    assert {r["friction"] for r in friction["compare"]["rows"]} == {None, 0.5}
    assert "mu=0.5" in friction["onset"]["onsets"]
    for name in ("friction_compare", "onset_friction", "large_fields", "large_top"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0


def test_subharmonic_peak_is_exact_for_an_odd_number_of_periods(rng):
    X, _ = _grid()
    h = 1e-3 * np.cos(2 * np.pi * 2 * X / L[0])
    m, periods = 4, 15
    t = np.arange(m * periods + 2) / m           # and two samples of a sixteenth period
    res = P.subharmonic(np.cos(np.pi * t)[:, None, None] * h + rng.normal(0, 1e-4, (len(t), N, N)), m, L)
    assert res.peak == 0.5 and len(res.series) == 14 * m


# ------------------------------------------------------------------ symmetry: stripes, squares, hexagons

def _modes(modes, lengths, shape, phases=None):
    """sum of cos(k.x + phase) over the box modes ``modes`` ((p, q): k = 2 pi (p / Lx, q / Ly))."""
    ny, nx = shape
    x = (np.arange(nx) + 0.5) / nx * lengths[0]
    y = (np.arange(ny) + 0.5) / ny * lengths[1]
    X, Y = np.meshgrid(x, y)
    phases = np.zeros(len(modes)) if phases is None else phases
    return sum(np.cos(2 * np.pi * (p * X / lengths[0] + q * Y / lengths[1]) + ph)
               for (p, q), ph in zip(modes, phases))


_orientation = st.tuples(st.integers(-6, 6), st.integers(-6, 6)).filter(lambda m: 9 <= m[0] ** 2 + m[1] ** 2 <= 36)
_phase = st.floats(0, 2 * math.pi)


@settings(max_examples=40, deadline=None)
@given(mode=_orientation, phase=_phase, amp=st.floats(1e-4, 1e-2))
def test_stripes_of_any_orientation_are_stripes(mode, phase, amp):
    h = amp * _modes([mode], L, (N, N), [phase])
    s = P.pattern_symmetry(h, L)
    assert s.kind == "stripes"
    # two opposite peaks: every even harmonic is 1 (rounding of the FFT ~ n eps)
    assert all(m == pytest.approx(1.0, abs=1e-9) for m in s.harmonics.values())


@settings(max_examples=40, deadline=None)
@given(mode=_orientation, phases=st.tuples(_phase, _phase), ratio=st.floats(0.8, 1.0))
def test_squares_of_any_orientation_are_squares(mode, phases, ratio):
    p, q = mode
    h = _modes([(p, q)], L, (N, N), [phases[0]]) + ratio * _modes([(-q, p)], L, (N, N), [phases[1]])
    s = P.pattern_symmetry(h, L)
    assert s.kind == "squares"
    assert s.harmonics[4] == pytest.approx(1.0, abs=1e-9)
    # unequal amplitudes a, b (powers a^2, b^2 at 0 and 90 deg) leave m2 = m6 = (a^2 - b^2) / (a^2 + b^2)
    assert s.harmonics[2] == pytest.approx((1 - ratio ** 2) / (1 + ratio ** 2), abs=1e-9)
    assert s.harmonics[6] == pytest.approx(s.harmonics[2], abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(a=st.integers(2, 4), phases=st.tuples(_phase, _phase, _phase), noise=st.floats(0.0, 0.1))
def test_hexagons_are_hexagons(a, phases, noise):
    # k1 = (2a, 0) 2pi/Lx, k2,3 = (-a, +-b) with b / Ly = sqrt(3) a / Lx: three modes of one |k| at 120 deg
    b = 2 * a
    Lx = 0.064
    lengths = (Lx, b * Lx / (math.sqrt(3) * a))
    shape = (int(round(N * lengths[1] / Lx)), N)
    h = _modes([(2 * a, 0), (-a, b), (-a, -b)], lengths, shape, list(phases))
    h = h + noise * np.random.default_rng(a).normal(size=shape)
    s = P.pattern_symmetry(h, lengths)
    assert s.kind == "hexagons"
    assert s.harmonics[6] > 0.9 > 0.1 > max(s.harmonics[2], s.harmonics[4])


def test_noise_and_an_isotropic_ring_are_disordered(rng):
    noise = rng.normal(0.0, 1e-3, (12, N, N))
    assert P.pattern_symmetry(noise, L).kind == "disordered"
    # a labyrinth: the modes of one ring |k| = 5 (2 pi / L) at all their angles, random phases
    ring = [(p, q) for p in range(-5, 6) for q in range(-5, 6) if p * p + q * q == 25 and (q > 0 or (q == 0 and p > 0))]
    frames = [_modes(ring, L, (N, N), rng.uniform(0, 2 * math.pi, len(ring))) for _ in range(6)]
    s = P.pattern_symmetry(np.array(frames), L)
    assert s.kind == "disordered" and max(s.harmonics.values()) < P.SYMMETRY_THRESHOLD


def test_tiles_read_squares_in_domains_of_two_orientations():
    # a box 2L x 2L in four tiles L x L, a checkerboard of two square domains: along the axes,
    # modes (10, 0), (0, 10), and turned by 53 deg, (6, 8), (-8, 6) (the same |k|, 5 wavelengths a tile)
    n, box = 2 * N, (2 * L[0], 2 * L[1])
    axes = _modes([(10, 0), (0, 10)], box, (n, n))
    turned = _modes([(6, 8), (-8, 6)], box, (n, n))
    h = axes.copy()
    h[:N, N:] = turned[:N, N:]
    h[N:, :N] = turned[N:, :N]
    whole = P.pattern_symmetry(h, box)
    # the two orientations' 4-fold harmonics cancel in part (|1 + exp(4i 53.13 deg)| / 2 = 0.28, 0.25 here)
    assert whole.harmonics[4] < 0.4
    tiled = P.pattern_symmetry(h, box, tiles=2)
    assert tiled.kind == "squares" and tiled.harmonics[4] > 0.8


def test_a_box_of_two_wavelengths_is_too_small_to_read_a_symmetry():
    h = _modes([(2, 0), (0, 2)], L, (N, N))
    s = P.pattern_symmetry(h, L)
    assert s.harmonics[4] == pytest.approx(1.0) and s.kind == "unresolved"
    assert P.pattern_symmetry(_modes([(3, 0), (0, 3)], L, (N, N)), L).kind == "squares"


def test_classify_symmetry_takes_the_lowest_order_within_the_tie():
    assert P.classify_symmetry({2: 1.0, 4: 1.0, 6: 1.0}) == "stripes"
    assert P.classify_symmetry({2: 0.4, 4: 0.95, 6: 0.1}) == "squares"
    assert P.classify_symmetry({2: 0.0, 4: 0.02, 6: 0.9}) == "hexagons"
    assert P.classify_symmetry({2: 0.1, 4: 0.2, 6: 0.1}) == "disordered"


def test_bad_symmetry_parameters_are_refused():
    h = _modes([(4, 0)], L, (N, N))
    with pytest.raises(ValidationError, match=r"^tiles = "):
        P.pattern_symmetry(h, L, tiles=0)
    with pytest.raises(ValidationError, match=r"^tiles = "):
        P.pattern_symmetry(h, L, tiles=4)           # tiles a quarter of the box: one wavelength each
    with pytest.raises(ValidationError, match=r"^bins = "):
        P.pattern_symmetry(h, L, bins=4)


# ------------------------------------------------------------------ friction and checkpoints

def test_a_rough_layer_has_walton_friction_over_the_smooth_rule():
    from granular.rough import RoughRule, WaltonFriction
    from granular.rules import TCModel

    smooth = P.Layer(depth=3.0, side=16.0, gamma=2.5, fstar=0.4)
    rough = P.Layer(depth=3.0, side=16.0, gamma=2.5, fstar=0.4, friction=0.5)
    assert "friction" not in smooth.to_dict() and rough.to_dict()["friction"] == 0.5
    assert smooth.digest() != rough.digest()
    rule = rough.scene().rule
    assert isinstance(rule, RoughRule) and isinstance(rule.normal, TCModel)
    assert isinstance(rule.tangential, WaltonFriction)
    assert rule.tangential.mu == pytest.approx(0.5) and rule.tangential.beta0 == pytest.approx(0.35)
    assert not isinstance(smooth.scene().rule, RoughRule)


@pytest.mark.parametrize("field, value", [("friction", 0.0), ("friction", -0.5), ("friction", float("inf")),
                                          ("beta0", 1.5), ("inertia", 0.0), ("inertia", 0.9)])
def test_bad_friction_parameters_are_refused_naming_the_field(field, value):
    kw = dict(depth=3.0, side=16.0, gamma=2.5, fstar=0.4, friction=0.5)
    kw[field] = value
    with pytest.raises(ValidationError, match=rf"^{field} = "):
        P.Layer(**kw)


def test_an_interrupted_run_continues_from_its_checkpoint(tmp_path):
    layer = P.Layer(depth=2.0, side=8.0, gamma=2.8, fstar=0.4, friction=0.5)
    whole = P.run_layer(layer, 4, samples_per_period=2)

    class Stop(Exception):
        pass

    def stop(sim, k):
        if k == 5:                                   # after the checkpoint at 2 periods (sample 3)
            raise Stop

    stem = tmp_path / "layer"
    with pytest.raises(Stop):
        P.run_layer(layer, 4, samples_per_period=2, callback=stop, checkpoint=stem, checkpoint_every=2)
    assert (tmp_path / "layer.h5").is_file() and (tmp_path / "layer.npz").is_file()
    resumed = P.run_layer(layer, 4, samples_per_period=2, checkpoint=stem, checkpoint_every=2)
    assert np.array_equal(resumed.heights, whole.heights) and np.array_equal(resumed.times, whole.times)
    assert resumed.collisions == whole.collisions
    assert not (tmp_path / "layer.h5").exists()      # a finished run removes its checkpoint
    other = P.Layer(depth=2.0, side=8.0, gamma=2.9, fstar=0.4, friction=0.5)
    with pytest.raises(Stop):
        P.run_layer(layer, 4, samples_per_period=2, callback=stop, checkpoint=stem, checkpoint_every=2)
    with pytest.raises(ValidationError, match=r"^checkpoint = "):
        P.run_layer(other, 4, samples_per_period=2, checkpoint=stem)
