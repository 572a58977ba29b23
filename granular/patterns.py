"""Subharmonic standing-wave patterns of a vertically oscillated granular layer.

A layer ``depth`` particle diameters deep (N = H Lx Ly / d^2 spheres: H square
monolayers' worth) lies on a sinusoidal base in a laterally periodic box.  The
drive is set by the two numbers of the experiments (Melo, Umbanhowar &
Swinney, PRL 72, 172 (1994); PRL 75, 3838 (1995)):

    Gamma = A (2 pi f)^2 / g           (peak base acceleration / g)
    f*    = f sqrt(H / g)              (H = depth x d, the layer's depth)

Above an onset Gamma_c ~ 2.5 the flat layer gives way to standing waves that
repeat every two drive periods (the response at f / 2); their wavelength
follows the dispersion relation lambda / H = 1.0 + 1.1 f*^(-1.32)
(Umbanhowar & Swinney, Physica A 288, 344 (2000); :func:`experimental_wavelength`).

What the module measures, each on plain arrays so that synthetic fields test it:

* :func:`height_field` -- the top surface h(x, y) on a lateral grid: in each
  bin, a high quantile of the sphere tops (robust to a few ejected grains);
* :func:`structure_factor` / :func:`radial_profile` -- ``S(k) = |h_k|^2 / n`` of
  the mean-free field and its average over rings of width 2 pi / L;
* :func:`dominant_wavelength` -- lambda = 2 pi / k*, k* the power-weighted mean
  ``|k|`` of the ring of the peak and its two neighbours; the error bar is the
  standard error over frames (frames apart by four drive periods are taken as
  independent) combined with the spread of ``|k|`` in the peak;
* :func:`pattern_amplitude` / :func:`pattern_contrast` -- the order parameter
  (the amplitude of the stripes that carry the power of the band
  ``0.7 k* <= |k| <= 1.3 k*``) and the peak's height over the noise around it;
* :func:`pattern_symmetry` -- stripes, squares or hexagons: the angular
  harmonics m_2, m_4, m_6 of S(k) on the ring of k* (2-, 4-, 6-fold peaks);
* :func:`onset` -- Gamma_c from a fit of amplitude^2 = b + a max(0, Gamma - Gamma_c);
* :func:`subharmonic` -- the correlation of the field one and two periods
  apart (-1 and +1 for an f / 2 standing wave) and the temporal spectrum of
  the dominant mode's amplitude, whose peak is at f / 2.

:func:`run_layer` simulates one layer and strobes it; :func:`run_sweep` runs
many through dask.distributed, caching each finished layer as a ``.npz`` file.
"""

from __future__ import annotations

import hashlib
import json
import math
import time as _time
from pathlib import Path

import attrs
import numpy as np

from .errors import ValidationError

__all__ = ["G", "Layer", "LayerRun", "experimental_wavelength", "height_field", "structure_factor",
           "radial_profile", "dominant_wavelength", "Wavelength", "pattern_amplitude",
           "pattern_contrast", "onset", "onset_amplitude", "Onset", "subharmonic", "Subharmonic", "run_layer",
           "run_sweep", "layer_renderer", "DISPERSION", "CONTRAST_THRESHOLD", "pattern_symmetry",
           "classify_symmetry", "Symmetry", "SYMMETRY_THRESHOLD", "KINDS", "MIN_WAVELENGTHS"]

#: gravitational acceleration (m/s^2)
G = 9.81

#: lambda / H = a + b f*^(-c) (Umbanhowar & Swinney, Physica A 288, 344 (2000)),
#: with the quoted uncertainty of the exponent
DISPERSION = {"a": 1.0, "b": 1.1, "c": 1.32, "c_err": 0.03}

#: a pattern is present when its ring's S(k) exceeds the median of the rings
#: from k*/2 to 2 k* (its own three excluded) by this factor
CONTRAST_THRESHOLD = 5.0

#: half-width of the band of |k| around k* whose power is the pattern's
BAND = 0.3


def experimental_wavelength(fstar, exponent=None):
    """lambda / H of the experimental dispersion relation at ``fstar``."""
    c = DISPERSION["c"] if exponent is None else exponent
    return DISPERSION["a"] + DISPERSION["b"] * np.asarray(fstar, dtype=float) ** (-c)


def _positive(field, value, allowed="a finite number > 0"):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValidationError(field, value, allowed) from None
    if isinstance(value, bool) or not math.isfinite(v) or v <= 0:
        raise ValidationError(field, value, allowed)
    return v


def _check_layer(layer):
    for name in ("gamma", "fstar", "depth", "side", "diameter", "contact_time"):
        _positive(name, getattr(layer, name))
    if not 0.0 < layer.restitution <= 1.0:
        raise ValidationError("restitution", layer.restitution, "a number in (0, 1]")
    if layer.depth < 1.0:
        raise ValidationError("depth", layer.depth, "a layer depth H >= 1 particle diameter")
    if layer.side < 4.0:
        raise ValidationError("side", layer.side, "a box side L >= 4 particle diameters")
    if layer.width is not None:
        _positive("width", layer.width)
        if layer.width < 4.0:
            raise ValidationError("width", layer.width, "a box width >= 4 particle diameters, or None")
    if layer.n_particles < 1:
        raise ValidationError("depth", layer.depth, "a layer of at least one sphere (H L^2 >= 1)")
    if layer.friction is not None:
        _positive("friction", layer.friction, "a Coulomb friction coefficient mu > 0, or None (smooth)")
        if isinstance(layer.beta0, bool) or not -1.0 <= float(layer.beta0) <= 1.0:
            raise ValidationError("beta0", layer.beta0, "a tangential restitution of sticking contacts in [-1, 1]")
        if not 0.0 < float(layer.inertia) <= 2.0 / 3.0:
            raise ValidationError("inertia", layer.inertia, "q = I / (m r^2) in (0, 2/3]")


@attrs.frozen
class Layer:
    """A layer on a sinusoidal base: depth H and box side L in diameters,
    Gamma and f* as in the module's docstring.  ``width`` (diameters) makes the
    box Lx = side by Ly = width (None: square).  The collision law is a constant
    restitution ``restitution`` (pairs and base, as Bougie et al. used 0.7)
    inside Luding & McNamara's TC model: an impact within ``contact_time`` of a
    participant's previous one is elastic, which keeps the dense layer from
    inelastic collapse when it lands on the base.

    ``friction`` = mu makes the spheres rough (:class:`granular.rough.RoughRule`
    over that normal rule): Walton's Coulomb friction with the tangential
    restitution ``beta0`` of sticking contacts, at pairs and the base, and
    moments of inertia q m r^2 (``inertia`` = q); mu = 0.5 is the value
    quoted for Bizon et al. (PRL 80, 57 (1998)), beta0 = 0.35 the default
    taken for their rotational restitution (not checked against the paper).
    None: smooth spheres."""

    depth: float
    side: float
    gamma: float
    fstar: float
    diameter: float = 1e-3
    restitution: float = 0.7
    contact_time: float = 1e-5
    seed: int = 0
    width: float | None = None
    friction: float | None = None
    beta0: float = 0.35
    inertia: float = 0.4

    def __attrs_post_init__(self):
        _check_layer(self)

    @property
    def lengths_xy(self):
        d = self.diameter
        return (self.side * d, (self.side if self.width is None else self.width) * d)

    @property
    def n_particles(self) -> int:
        w = self.side if self.width is None else self.width
        return int(round(self.depth * self.side * w))

    @property
    def thickness(self) -> float:
        """H in metres."""
        return self.depth * self.diameter

    @property
    def frequency(self) -> float:
        """f (Hz) = f* / sqrt(H / g)."""
        return self.fstar / math.sqrt(self.thickness / G)

    @property
    def amplitude(self) -> float:
        """A (m) = Gamma g / (2 pi f)^2."""
        return self.gamma * G / (2.0 * math.pi * self.frequency) ** 2

    @property
    def box_height(self) -> float:
        """Lz (m): the layer three times over, plus twice the base's stroke and
        the flight of a grain thrown at twice the base's peak speed."""
        v = 2.0 * 2.0 * math.pi * self.frequency * self.amplitude
        return 3.0 * self.thickness + 4.0 * self.amplitude + v * v / (2 * G) + 4 * self.diameter

    def to_dict(self):
        """The fields; a smooth layer leaves out those of friction (so its
        digest, the key of cached runs, is the one it had before friction)."""
        d = attrs.asdict(self)
        if self.friction is None:
            for k in ("friction", "beta0", "inertia"):
                d.pop(k)
        return d

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def scene(self):
        """The :class:`granular.Scene` of this layer (spheres placed on a lattice
        in the lower part of the box, slow random velocities)."""
        from .containers import Box
        from .drives import SinusoidalDrive
        from .rules import ConstantRestitution, TCModel
        from .scene import RandomInitial, Restitution, Scene, Species

        e = float(self.restitution)
        d = self.diameter
        Lx, Ly = self.lengths_xy
        Lz = self.box_height
        restitution = Restitution(pair=((e,),), wall=(e,), base=(e,))
        rule = TCModel(ConstantRestitution(restitution.pair, restitution.wall, restitution.base),
                       self.contact_time)
        if self.friction is not None:
            from .rough import RoughRule, WaltonFriction
            rule = RoughRule(rule, WaltonFriction(mu=float(self.friction), beta0=float(self.beta0)),
                             inertia=float(self.inertia))
        fill = self.amplitude + 1.6 * self.thickness + 2 * d
        return Scene(
            species=(Species("grain", diameter=d, count=self.n_particles, density=2500.0),),
            restitution=restitution,
            container=Box(lengths=(Lx, Ly, Lz), periodic=(True, True, False)),
            gravity=(0.0, 0.0, -G),
            base=SinusoidalDrive(self.amplitude, self.frequency),
            initial=RandomInitial(seed=int(self.seed), speed=0.05 * math.sqrt(G * d),
                                  fill_height=min(fill, Lz - 2 * d), placement="lattice"),
            rule=rule,
        )


# ----------------------------------------------------------------------------- fields

def height_field(positions, radii, lengths_xy, bins, base_height=0.0, quantile=0.9):
    """h(x, y) (m above the base), shape (ny, nx): in each lateral bin the
    ``quantile`` of the sphere tops z + r; an empty bin is at the base (0)."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radii, dtype=float), (len(pos),))
    nx, ny = (int(bins), int(bins)) if np.isscalar(bins) else (int(bins[0]), int(bins[1]))
    if nx < 2 or ny < 2:
        raise ValidationError("bins", bins, "at least 2 bins per lateral axis")
    if not 0.0 <= quantile <= 1.0:
        raise ValidationError("quantile", quantile, "a number in [0, 1]")
    Lx, Ly = (float(v) for v in lengths_xy)
    ix = np.clip((pos[:, 0] / Lx * nx).astype(np.int64), 0, nx - 1)
    iy = np.clip((pos[:, 1] / Ly * ny).astype(np.int64), 0, ny - 1)
    cell = iy * nx + ix
    top = pos[:, 2] + r - float(base_height)
    order = np.lexsort((top, cell))
    counts = np.bincount(cell, minlength=nx * ny)
    start = np.concatenate(([0], np.cumsum(counts)[:-1]))
    h = np.zeros(nx * ny)
    full = counts > 0
    pick = start[full] + np.floor(quantile * (counts[full] - 1)).astype(np.int64)
    h[full] = top[order][pick]
    return h.reshape(ny, nx)


def _wavenumbers(shape, lengths_xy):
    ny, nx = shape
    Lx, Ly = lengths_xy
    kx = 2 * np.pi * np.fft.fftfreq(nx, d=Lx / nx)
    ky = 2 * np.pi * np.fft.fftfreq(ny, d=Ly / ny)
    KX, KY = np.meshgrid(kx, ky)
    return KX, KY


def structure_factor(h, lengths_xy):
    """(KX, KY, S): ``S(k) = |sum h exp(-i k.x)|^2 / n`` of the field minus its mean
    (FFT order); a stack (T, ny, nx) is averaged over its frames.  By Parseval
    the sum of S over k is n var(h)."""
    h = np.asarray(h, dtype=float)
    stack = h if h.ndim == 3 else h[None]
    n = stack.shape[1] * stack.shape[2]
    f = np.fft.fft2(stack - stack.mean(axis=(1, 2), keepdims=True))
    S = (np.abs(f) ** 2).mean(axis=0) / n
    KX, KY = _wavenumbers(stack.shape[1:], lengths_xy)
    return KX, KY, S


def radial_profile(KX, KY, S, dk):
    """(k, S(k), counts): S averaged over rings of width ``dk`` centred on
    k = dk, 2 dk, ... (k = 0 left out)."""
    kk = np.hypot(KX, KY).ravel()
    ring = np.rint(kk / dk).astype(np.int64)
    m = ring.max() + 1
    counts = np.bincount(ring, minlength=m)
    sums = np.bincount(ring, weights=np.asarray(S).ravel(), minlength=m)
    keep = counts[1:] > 0
    k = (np.arange(1, m) * dk)[keep]
    return k, sums[1:][keep] / counts[1:][keep], counts[1:][keep]


def _dk(lengths_xy):
    return 2 * np.pi / max(lengths_xy)


def _peak_ring(KX, KY, S, lengths_xy, k_max=None):
    k, Sk, _ = radial_profile(KX, KY, S, _dk(lengths_xy))
    ok = np.ones_like(k, dtype=bool) if k_max is None else k <= k_max
    i = int(np.argmax(np.where(ok, Sk, -np.inf)))
    return k, Sk, i


def _k_star(KX, KY, S, lengths_xy, k_max=None):
    """Power-weighted mean ``|k|`` and its spread over the peak ring and its neighbours."""
    k, Sk, i = _peak_ring(KX, KY, S, lengths_xy, k_max)
    dk = _dk(lengths_xy)
    kk = np.hypot(KX, KY)
    sel = (np.abs(kk - k[i]) <= 1.5 * dk) & (kk > 0)
    w = S[sel]
    km = float((w * kk[sel]).sum() / w.sum()) if w.sum() > 0 else float(k[i])
    spread = float(np.sqrt((w * (kk[sel] - km) ** 2).sum() / w.sum())) if w.sum() > 0 else dk
    return km, spread


@attrs.frozen
class Wavelength:
    """lambda = 2 pi / k* (m) with its error bar, k* (1/m) and the number of frames used."""

    wavelength: float
    error: float
    k: float
    frames: int


def dominant_wavelength(frames, lengths_xy, k_max=None, independent_every=4):
    """:class:`Wavelength` of a stack of height fields (T, ny, nx) or one field.

    k* of the frame-averaged S; the error combines the standard error of the
    per-frame lambda (frames ``independent_every`` apart counted as independent)
    and the power-weighted spread of ``|k|`` in the peak, divided by the root of
    the number of independent frames."""
    frames = np.asarray(frames, dtype=float)
    stack = frames if frames.ndim == 3 else frames[None]
    KX, KY, S = structure_factor(stack, lengths_xy)
    km, spread = _k_star(KX, KY, S, lengths_xy, k_max)
    lam = 2 * np.pi / km
    per = []
    for h in stack:
        _, _, s1 = structure_factor(h, lengths_xy)
        per.append(2 * np.pi / _k_star(KX, KY, s1, lengths_xy, k_max)[0])
    n_ind = max(1, len(stack) // max(1, int(independent_every)))
    se_frames = float(np.std(per, ddof=1) / math.sqrt(n_ind)) if len(per) > 1 else 0.0
    se_peak = lam * spread / km / math.sqrt(n_ind)
    return Wavelength(float(lam), float(math.hypot(se_frames, se_peak)), float(km), len(stack))


def _band(KX, KY, k_star):
    kk = np.hypot(KX, KY)
    return (kk >= (1 - BAND) * k_star) & (kk <= (1 + BAND) * k_star)


def pattern_amplitude(frames, lengths_xy, k_star=None, k_max=None):
    """The order parameter (m): sqrt(2) x the rms of the field's part in the
    band (1 -/+ 0.3) k*, averaged over the frames' power -- a stripe pattern
    a cos(k x) gives a, a square one a (cos kx + cos ky) gives sqrt(2) a."""
    frames = np.asarray(frames, dtype=float)
    stack = frames if frames.ndim == 3 else frames[None]
    KX, KY, S = structure_factor(stack, lengths_xy)
    if k_star is None:
        k_star, _ = _k_star(KX, KY, S, lengths_xy, k_max)
    n = S.size
    power = S[_band(KX, KY, k_star)].sum() / n      # band variance (Parseval)
    return float(math.sqrt(2.0 * power))


def pattern_contrast(frames, lengths_xy, k_max=None):
    """S(k*) of the peak ring over the median of the rings from k*/2 to 2 k*
    (the peak's three rings left out): above :data:`CONTRAST_THRESHOLD` a
    pattern stands out of the flat layer's noise."""
    frames = np.asarray(frames, dtype=float)
    KX, KY, S = structure_factor(frames, lengths_xy)
    k, Sk, i = _peak_ring(KX, KY, S, lengths_xy, k_max)
    near = (k >= 0.5 * k[i]) & (k <= 2.0 * k[i]) & (np.abs(np.arange(len(k)) - i) > 1)
    if not near.any():
        near = np.abs(np.arange(len(k)) - i) > 1
    bg = float(np.median(Sk[near])) if near.any() else 0.0
    return float(Sk[i] / bg) if bg > 0 else math.inf


#: the symmetry of a pattern is read only when its strongest angular harmonic
#: is at least this (an isotropic ring of S(k), a labyrinth, has all near 0)
SYMMETRY_THRESHOLD = 0.3

#: the symmetry is read only when the box (or tile) holds at least this many
#: wavelengths: on fewer box modes the ring of k* has too few directions
MIN_WAVELENGTHS = 3.0

#: the kinds :func:`pattern_symmetry` tells apart, by the order n of the
#: angular harmonic of S(k) on the ring of k* that carries them
KINDS = {2: "stripes", 4: "squares", 6: "hexagons"}


@attrs.frozen
class Symmetry:
    """The angular order of a pattern: ``harmonics`` {n: m_n} for n = 2, 4, 6,
    m_n = |sum S(theta) exp(i n theta)| / sum S(theta) over the band of k* (1 for
    a pattern with n-fold symmetric peaks, 0 for an isotropic ring), averaged
    over frames (and tiles); ``kind`` one of :data:`KINDS`' values,
    "disordered" or "unresolved"; ``angles`` (rad) and ``profile`` the frame-averaged S in
    ``bins`` angular bins of the band (the figure's curve)."""

    harmonics: dict
    kind: str
    k: float
    angles: np.ndarray = attrs.field(eq=False)
    profile: np.ndarray = attrs.field(eq=False)


def _angular(S, KX, KY, k_star, bins):
    """(angles of the band's box modes, their S, the angular bins' centres and
    the mean S per bin; empty bins left out)."""
    kk = np.hypot(KX, KY)
    band = _band(KX, KY, k_star) & (kk > 0)
    theta = np.mod(np.arctan2(KY[band], KX[band]), 2 * np.pi)
    b = np.minimum((theta / (2 * np.pi) * bins).astype(np.int64), bins - 1)
    counts = np.bincount(b, minlength=bins)
    sums = np.bincount(b, weights=S[band], minlength=bins)
    full = counts > 0
    centres = (np.arange(bins) + 0.5) * 2 * np.pi / bins
    return theta, S[band], centres[full], sums[full] / counts[full]


def _harmonics(theta, weight, *_):
    total = weight.sum()
    if not total > 0:
        return {n: 0.0 for n in KINDS}
    return {n: float(abs((weight * np.exp(1j * n * theta)).sum()) / total) for n in KINDS}


def classify_symmetry(harmonics, threshold=None, tie=0.05):
    """The kind of pattern of angular harmonics {2: m2, 4: m4, 6: m6}: the
    lowest n whose m_n is within ``tie`` of the largest (a sharp stripe
    pattern has m2 = m4 = m6 = 1, squares m2 = m6 = 0, hexagons m2 = m4 = 0),
    or "disordered" when the largest is below ``threshold``
    (:data:`SYMMETRY_THRESHOLD`)."""
    threshold = SYMMETRY_THRESHOLD if threshold is None else float(threshold)
    top = max(harmonics.values())
    if top < threshold:
        return "disordered"
    return KINDS[min(n for n, m in harmonics.items() if m >= top - tie)]


def pattern_symmetry(frames, lengths_xy, k_star=None, k_max=None, tiles=1, bins=36):
    """:class:`Symmetry` of a stack of height fields (T, ny, nx) or one field.

    In each frame the power S(k) of the box modes in the band (1 -/+ 0.3) k*
    gives the angular harmonics m_2, m_4, m_6 at the modes' exact angles
    (the box's square lattice of modes alone gives a flat ring m_4 <= 0.03
    from k* = 4 (2 pi / L) on, up to 0.18 on fewer modes); their
    means over frames classify the pattern (:func:`classify_symmetry`); a
    field whose S(k) peak does not stand out (:func:`pattern_contrast` at most
    :data:`CONTRAST_THRESHOLD`) is "disordered" whatever its harmonics, and
    one whose box (or tile) holds fewer than :data:`MIN_WAVELENGTHS`
    wavelengths "unresolved".
    With ``tiles`` > 1 each frame is cut into tiles x tiles windows (a Hann
    taper each), whose harmonics are averaged: domains of one symmetry but
    different orientations then do not wash each other out as they do in the
    whole box's S(k).  k* defaults to that of the frame-averaged S."""
    frames = np.asarray(frames, dtype=float)
    stack = frames if frames.ndim == 3 else frames[None]
    tiles = int(tiles)
    if tiles < 1:
        raise ValidationError("tiles", tiles, "a whole number >= 1")
    if int(bins) < 12:
        raise ValidationError("bins", bins, "at least 12 angular bins")
    KX, KY, S = structure_factor(stack, lengths_xy)
    if k_star is None:
        k_star, _ = _k_star(KX, KY, S, lengths_xy, k_max)
    _, _, angles, profile = _angular(S, KX, KY, k_star, int(bins))
    ny, nx = stack.shape[1:]
    wy, wx = ny // tiles, nx // tiles
    sub = (lengths_xy[0] * wx / nx, lengths_xy[1] * wy / ny)
    if tiles > 1:
        if min(wx, wy) < 4:
            raise ValidationError("tiles", tiles, f"at most {min(nx, ny) // 4} tiles a side for this grid")
        if 2 * np.pi / k_star > 0.5 * min(sub):
            raise ValidationError("tiles", tiles, "tiles at least two wavelengths wide")
        taper = np.outer(np.hanning(wy), np.hanning(wx))
    KXw, KYw = _wavenumbers((wy, wx), sub)
    acc = {n: [] for n in KINDS}
    for h in stack:
        for ty in range(tiles):
            for tx in range(tiles):
                w = h[ty * wy:(ty + 1) * wy, tx * wx:(tx + 1) * wx]
                w = w - w.mean()
                if tiles > 1:
                    w = w * taper
                Sw = np.abs(np.fft.fft2(w)) ** 2
                m = _harmonics(*_angular(Sw, KXw, KYw, k_star, int(bins)))
                for n in KINDS:
                    acc[n].append(m[n])
    harmonics = {n: float(np.mean(v)) for n, v in acc.items()}
    kind = classify_symmetry(harmonics)
    if pattern_contrast(stack, lengths_xy, k_max) <= CONTRAST_THRESHOLD:
        kind = "disordered"
    elif k_star * max(sub) / (2 * np.pi) < MIN_WAVELENGTHS:
        kind = "unresolved"
    return Symmetry(harmonics, kind, float(k_star), angles, profile)


@attrs.frozen
class Onset:
    """Gamma_c of the fit amplitude^2 = b + a max(0, Gamma - Gamma_c), with the
    range of Gamma_c whose residual stays within the F criterion (``low``,
    ``high``), slope ``a`` and noise floor ``b``."""

    gamma_c: float
    low: float
    high: float
    slope: float
    floor: float


def onset(gammas, amplitudes, f_crit=4.0, grid=2001):
    """:class:`Onset` of the amplitudes (m) measured at ``gammas``.

    For each trial Gamma_c (a fine grid over the measured range) b and a >= 0
    are a linear least-squares fit; the best trial is Gamma_c, and the range
    is the trials with residual <= min (1 + f_crit / (n - 3)) (an F test of
    one parameter, f_crit = 4 ~ 95 %)."""
    g = np.asarray(gammas, dtype=float)
    y = np.asarray(amplitudes, dtype=float) ** 2
    if g.shape != y.shape or g.ndim != 1 or len(g) < 4:
        raise ValidationError("gammas", list(np.atleast_1d(gammas)), "at least 4 points, one amplitude each")
    order = np.argsort(g)
    g, y = g[order], y[order]
    trials = np.linspace(g[0], g[-1], int(grid))
    ssr = np.empty_like(trials)
    fits = []
    for j, gc in enumerate(trials):
        x = np.maximum(0.0, g - gc)
        A = np.column_stack([np.ones_like(x), x])
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        if coef[1] < 0:
            coef = np.array([y.mean(), 0.0])
        ssr[j] = float(((A @ coef - y) ** 2).sum())
        fits.append(coef)
    j = int(np.argmin(ssr))
    limit = ssr[j] * (1.0 + f_crit / max(1, len(g) - 3))
    within = trials[ssr <= limit]
    b, a = fits[j]
    return Onset(float(trials[j]), float(within.min()), float(within.max()), float(a), float(b))


def onset_amplitude(gammas, gamma_c, slope, floor):
    """The amplitude (the units of :func:`onset`'s input) of the onset fit at
    ``gammas``: sqrt(max(0, floor + slope max(0, Gamma - gamma_c)))."""
    g = np.asarray(gammas, dtype=float)
    return np.sqrt(np.maximum(0.0, floor + slope * np.maximum(0.0, g - gamma_c)))


@attrs.frozen
class Subharmonic:
    """The period-doubling test: ``c1``, ``c2`` the mean correlation of the
    strobed field one and two drive periods apart (-1, +1 for an f/2 wave; 0
    for noise), and the temporal spectrum (``freqs`` in units of f,
    ``power``) of the dominant mode's amplitude, ``peak`` its highest
    non-zero frequency (0.5 for the response at f / 2)."""

    c1: float
    c2: float
    peak: float
    freqs: np.ndarray = attrs.field(eq=False)
    power: np.ndarray = attrs.field(eq=False)
    series: np.ndarray = attrs.field(eq=False)


def _corr(a, b):
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else 0.0


def subharmonic(heights, samples_per_period, lengths_xy, k_max=None):
    """:class:`Subharmonic` of fields sampled ``samples_per_period`` times a
    drive period (T, ny, nx); the strobe is every ``samples_per_period``-th.
    The whole periods are analysed, less the first if they are odd, so that f / 2 falls on
    a frequency of the discrete spectrum."""
    h = np.asarray(heights, dtype=float)
    m = int(samples_per_period)
    if m < 1 or h.ndim != 3 or len(h) < 4 * m:
        raise ValidationError("heights", h.shape, "(T, ny, nx) with T >= 4 periods of samples")
    periods = len(h) // m
    h = h[(periods % 2) * m:periods * m]           # whole, even periods: f / 2 is a bin of the spectrum
    strobe = h[::m]
    c1 = float(np.mean([_corr(strobe[i], strobe[i + 1]) for i in range(len(strobe) - 1)]))
    c2 = float(np.mean([_corr(strobe[i], strobe[i + 2]) for i in range(len(strobe) - 2)]))
    KX, KY, S = structure_factor(strobe, lengths_xy)
    k, Sk, i = _peak_ring(KX, KY, S, lengths_xy, k_max)
    kk = np.hypot(KX, KY)
    ring = (np.abs(kk - k[i]) <= 0.5 * _dk(lengths_xy)) & (kk > 0)
    S_ring = np.where(ring, S, -1.0)
    iy, ix = np.unravel_index(int(np.argmax(S_ring)), S.shape)
    f = np.fft.fft2(h - h.mean(axis=(1, 2), keepdims=True))
    series = f[:, iy, ix]
    spec = np.abs(np.fft.fft(series - series.mean())) ** 2
    freqs = np.fft.fftfreq(len(series), d=1.0 / m)   # in units of the drive frequency
    pos = freqs > 0
    peak = float(freqs[pos][np.argmax(spec[pos])]) if pos.any() else 0.0
    return Subharmonic(c1, c2, peak, freqs[pos], spec[pos], series)


# ----------------------------------------------------------------------------- runs

@attrs.frozen
class LayerRun:
    """A strobed run of a :class:`Layer`: ``heights`` (T, ny, nx) sampled
    ``samples_per_period`` times a period from the end of ``settle`` periods on
    (the first of each period at the drive phase ``phase``), the sample
    ``times``, the collision count and the wall and CPU seconds of the run."""

    layer: Layer
    heights: np.ndarray = attrs.field(eq=False)
    times: np.ndarray = attrs.field(eq=False)
    samples_per_period: int
    settle: int
    phase: float
    collisions: int
    wall_seconds: float
    cpu_seconds: float

    @property
    def strobe(self):
        """The fields at the drive phase, one a period (T / m, ny, nx)."""
        return self.heights[::self.samples_per_period]

    def saturated(self, fraction=0.5):
        """The strobed fields of the last ``fraction`` of the run."""
        s = self.strobe
        return s[int(len(s) * (1 - fraction)):]

    def save(self, path):
        path = Path(path)
        tmp = path.with_name(f".{path.name}.tmp.npz")
        np.savez_compressed(tmp, heights=self.heights.astype(np.float32), times=self.times,
                            meta=json.dumps({"layer": self.layer.to_dict(),
                                             "samples_per_period": self.samples_per_period,
                                             "settle": self.settle, "phase": self.phase,
                                             "collisions": self.collisions,
                                             "wall_seconds": self.wall_seconds,
                                             "cpu_seconds": self.cpu_seconds}))
        tmp.replace(path)

    @classmethod
    def load(cls, path):
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            return cls(Layer(**meta.pop("layer")), z["heights"].astype(float), z["times"], **meta)


def run_layer(layer, periods, *, settle=0, samples_per_period=4, phase=0.0, bin_size=2.0,
              quantile=0.9, callback=None, checkpoint=None, checkpoint_every=4):
    """Simulate ``layer`` for ``settle`` + ``periods`` drive periods and return
    a :class:`LayerRun` of the last ``periods`` (``bin_size`` in diameters:
    the lateral grid of the height field).  ``callback(sim, k)`` is called at
    every sample k (movies).

    With ``checkpoint`` (a path stem) the engine state and the fields so far
    are written to ``<stem>.h5`` and ``<stem>.npz`` every ``checkpoint_every``
    periods, and a run whose checkpoint is there continues from it (the
    result is the same as that of an uninterrupted run; its CPU and wall
    seconds are summed over the sittings); a finished run removes them."""
    from .simulation import Simulation

    if not isinstance(layer, Layer):
        raise ValidationError("layer", type(layer).__name__, "a granular.patterns.Layer")
    periods = int(periods)
    if periods < 1:
        raise ValidationError("periods", periods, "a whole number >= 1")
    if int(settle) < 0:
        raise ValidationError("settle", settle, "a whole number >= 0")
    m = int(samples_per_period)
    if m < 1:
        raise ValidationError("samples_per_period", samples_per_period, "a whole number >= 1")
    if not 0.0 <= phase < 1.0:
        raise ValidationError("phase", phase, "a fraction of a period in [0, 1)")
    _positive("bin_size", bin_size)
    if isinstance(checkpoint_every, bool) or int(checkpoint_every) < 1:
        raise ValidationError("checkpoint_every", checkpoint_every, "a whole number of periods >= 1")
    Lx, Ly = layer.lengths_xy
    bins = (max(2, int(round(Lx / (bin_size * layer.diameter)))),
            max(2, int(round(Ly / (bin_size * layer.diameter)))))
    wall0, cpu0 = _time.perf_counter(), _time.process_time()
    heights, times = [], []
    spent = {"collisions": 0, "wall": 0.0, "cpu": 0.0}
    stem = None if checkpoint is None else Path(checkpoint)
    resumed = stem is not None and _has_checkpoint(stem, layer)
    if resumed:
        from .checkpoint import load_checkpoint
        sim = load_checkpoint(_file(stem, ".h5"))
        with np.load(_file(stem, ".npz")) as z:
            heights = list(z["heights"])
            times = list(z["times"])
            spent = json.loads(str(z["spent"]))
    else:
        sim = Simulation(layer.scene())
    T = 1.0 / layer.frequency
    c0 = sim.counters["collisions"]
    n_samples = periods * m
    for k in range(len(heights), n_samples):
        t = (int(settle) + phase + k / m) * T
        if t > sim.time:
            sim.run(time=t - sim.time)
        heights.append(height_field(sim.positions, sim.radii, (Lx, Ly), bins, sim.base_height, quantile))
        times.append(sim.time)
        if callback is not None:
            callback(sim, k)
        if stem is not None and (k + 1) % (m * int(checkpoint_every)) == 0 and k + 1 < n_samples:
            _save_checkpoint(stem, layer, sim, heights, times, {
                "collisions": spent["collisions"] + int(sim.counters["collisions"] - c0),
                "wall": spent["wall"] + _time.perf_counter() - wall0,
                "cpu": spent["cpu"] + _time.process_time() - cpu0})
    run = LayerRun(layer, np.asarray(heights), np.asarray(times), m, int(settle), float(phase),
                   spent["collisions"] + int(sim.counters["collisions"] - c0),
                   spent["wall"] + _time.perf_counter() - wall0,
                   spent["cpu"] + _time.process_time() - cpu0)
    if stem is not None:
        for suffix in (".h5", ".npz"):
            _file(stem, suffix).unlink(missing_ok=True)
    return run


def _file(stem, suffix):
    return stem.parent / (stem.name + suffix)


def _has_checkpoint(stem, layer):
    npz, h5 = _file(stem, ".npz"), _file(stem, ".h5")
    if not (npz.exists() and h5.exists()):
        return False
    with np.load(npz) as z:
        if str(z["layer"]) != layer.digest():
            raise ValidationError("checkpoint", str(stem), f"a checkpoint of this layer ({layer.digest()}), "
                                  f"not of layer {z['layer']}")
    return True


def _save_checkpoint(stem, layer, sim, heights, times, spent):
    from .checkpoint import save_checkpoint
    stem.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(_file(stem, ".h5"), sim)
    tmp = stem.with_name(f".{stem.name}.tmp.npz")
    np.savez(tmp, heights=np.asarray(heights), times=np.asarray(times), spent=json.dumps(spent),
             layer=layer.digest())
    tmp.replace(_file(stem, ".npz"))


def _run_cached(args):
    layer_dict, kwargs, cache = args
    layer = Layer(**layer_dict)
    path = None
    if cache is not None:
        path = Path(cache) / f"layer-{layer.digest()}-{_kwargs_key(kwargs)}.npz"
        if path.exists():
            return LayerRun.load(path)
    run = run_layer(layer, **kwargs)
    if path is not None:
        run.save(path)
    return run


def _kwargs_key(kwargs):
    return hashlib.sha256(json.dumps(kwargs, sort_keys=True).encode()).hexdigest()[:8]


def run_sweep(layers, periods, *, workers=1, cache_dir=None, progress=True, **kwargs):
    """:class:`LayerRun` of every layer (in order), each run by
    :func:`run_layer` (``periods`` and ``kwargs``) on a dask.distributed
    LocalCluster of ``workers`` single-threaded processes (``workers=0``: in
    this process).  With ``cache_dir`` a finished layer is written there as it
    comes back and found there the next time."""
    layers = list(layers)
    for i, layer in enumerate(layers):
        if not isinstance(layer, Layer):
            raise ValidationError(f"layers[{i}]", type(layer).__name__, "a granular.patterns.Layer")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValidationError("workers", workers, "a whole number >= 0 (0: in this process)")
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
        cache_dir = str(cache_dir)
    kwargs = dict(kwargs, periods=int(periods))
    calls = [(layer.to_dict(), kwargs, cache_dir) for layer in layers]
    if workers == 0:
        out = []
        for i, c in enumerate(calls):
            out.append(_run_cached(c))
            if progress:
                print(f"  layer {i + 1}/{len(calls)} done", flush=True)
        return out
    from dask.distributed import Client, LocalCluster, as_completed

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        futures = [client.submit(_run_cached, c, pure=False) for c in calls]
        index = {f.key: i for i, f in enumerate(futures)}
        out = [None] * len(futures)
        for done, fut in enumerate(as_completed(futures), 1):
            out[index[fut.key]] = fut.result()
            if progress:
                print(f"  layer {done}/{len(futures)} done", flush=True)
    return out


def layer_renderer(layer, size=(480, 480), color_by="height", height_range=None, **options):
    """A :class:`granular.render.Renderer` looking straight down on ``layer``,
    coloured by sphere height over the range of the surface, 0.6 H to 1.6 H
    above the base's mid position, unless ``height_range`` (m) is given."""
    from .render import Renderer

    Lx, Ly = layer.lengths_xy
    if height_range is None:
        height_range = (0.6 * layer.thickness, 1.6 * layer.thickness)
    return Renderer(box=(Lx, Ly, layer.box_height), size=size, camera="top", color_by=color_by,
                    height_range=height_range, show_base=False, container_style="outline",
                    scale_bar=False, **options)
