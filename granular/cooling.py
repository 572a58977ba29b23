"""The homogeneous cooling of rough spheres, measured against kinetic theory.

A gas of equal rough spheres (constant normal restitution e, tangential
restitution beta, I = q m r^2) in a periodic box without gravity cools
homogeneously.  Counting time in collisions per particle, tau (d tau = nu dt,
nu the collision rate per particle), the Maxwellian kinetic theory of
Huthmann & Zippelius (PRE 56, R6275, 1997) and Luding, Huthmann, McNamara &
Zippelius (PRE 58, 3416, 1998) is linear (:func:`granular.rough.cooling_coefficients`):

    d/dtau (T_tr, T_rot) = (4/3) [[-A, B], [B, -C]] (T_tr, T_rot),

so T(tau) is a matrix exponential (:func:`predicted_temperatures`), whatever
the start; after a few collisions the ratio R = T_rot / T_tr settles to the
homogeneous cooling state's (:func:`granular.rough.homogeneous_cooling`) and
both temperatures decay at one rate gamma per collision.  In real time the
clock is the Enskog collision frequency (:func:`enskog_frequency`).

:func:`measure_cooling` runs the engine on :func:`rough_gas_scene` and fits
what the theory predicts (:class:`CoolingMeasurement`);
:func:`boltzmann_cooling` is the same experiment on the homogeneous
Boltzmann equation (direct simulation Monte Carlo: molecular chaos exactly,
no density effects), which separates the Maxwellian approximation's error
from the engine's.  Both also measure the fourth cumulants a20, a02, a11
(:func:`cumulants`) and compare with the first Sonine approximation
(:mod:`granular.sonine`) as well as the Maxwellian theory.  docs/theory.rst
("Rough spheres") tabulates both.
"""

from __future__ import annotations

import math

import attrs
import numpy as np

from . import rough, sonine

__all__ = ["rough_gas_scene", "predicted_temperatures", "enskog_frequency", "CoolingMeasurement",
           "measure_cooling", "boltzmann_cooling", "carnahan_starling", "cumulants"]


def carnahan_starling(packing):
    """The Enskog factor chi = (1 - phi/2) / (1 - phi)^3 (pair correlation at
    contact, Carnahan-Starling), as in Luding et al. (1998)."""
    return (1.0 - 0.5 * packing) / (1.0 - packing) ** 3


def enskog_frequency(number_density, diameter, T_tr, mass, packing):
    """nu_E = 4 sqrt(pi) n sigma^2 chi sqrt(T_tr / m): the collisions per
    particle per second of a hard-sphere gas at temperature T_tr (k_B = 1)."""
    return 4.0 * math.sqrt(math.pi) * number_density * diameter ** 2 * carnahan_starling(packing) \
        * math.sqrt(T_tr / mass)


def predicted_temperatures(e, beta, q, T0, tau):
    """(T_tr, T_rot) at collisions per particle ``tau`` (array) from T0 =
    (T_tr, T_rot) at tau = 0, by the linear equations of the module
    docstring (exact matrix exponential of a symmetric 2x2 matrix)."""
    A, B, C = rough.cooling_coefficients(e, beta, q)
    M = 4.0 / 3.0 * np.array([[-A, B], [B, -C]])
    lam, vec = np.linalg.eigh(M)
    tau = np.asarray(tau, dtype=float)
    coef = vec.T @ np.asarray(T0, dtype=float)
    out = vec @ (coef[:, None] * np.exp(lam[:, None] * tau.ravel()[None]))
    return out[0].reshape(tau.shape), out[1].reshape(tau.shape)


def rough_gas_scene(n, packing, e, beta, q=0.4, seed=0, diameter=1.0, mass=1.0, speed=1.0):
    """n equal rough spheres at packing fraction ``packing`` in a periodic
    cube, no gravity, constant e and beta, inertia factor q."""
    from .rules import ConstantRestitution
    from .scene import Box, RandomInitial, Restitution, Scene, Species, Stabilisers

    L = (n * math.pi * diameter ** 3 / 6.0 / packing) ** (1.0 / 3.0)
    rule = rough.RoughRule(ConstantRestitution(((e,),), (1.0,), (1.0,)),
                           rough.ConstantTangential(beta), inertia=q)
    return Scene(species=(Species("gas", diameter=diameter, count=n, mass=mass),),
                 restitution=Restitution(pair=((e,),), wall=(1.0,), base=(1.0,)),
                 container=Box((L, L, L)), gravity=(0.0, 0.0, 0.0),
                 initial=RandomInitial(seed=seed, speed=speed),
                 stabilisers=Stabilisers(wall_speed=None, base_rest_speed=None), rule=rule)


@attrs.frozen
class CoolingMeasurement:
    """A cooling run against the theory.

    ``tau``, ``T_tr``, ``T_rot``: the sampled series (collisions per particle
    and temperatures, k_B = 1); ``R``, ``R_theory``: T_rot / T_tr averaged over
    the last third of the run (the settled state: R drifts from the
    Maxwellian start to the true cooling state's) and the theory's; ``gamma_tr``,
    ``gamma_rot`` and ``gamma_theory``: the cooling rates per collision,
    -d ln T / d tau, fitted over the window, and the theory's; ``enskog``:
    the measured collision frequency over the Enskog frequency (1 for a
    dilute Maxwellian gas in molecular chaos; None without a clock in
    seconds); ``window``: the (tau_start, tau_end) of the fits; ``a20``,
    ``a02``, ``a11``: the cumulants (:func:`cumulants`) averaged over the
    last third, and ``a_error``: their standard errors over its samples
    (correlated samples: a lower bound); ``sonine``: the first Sonine
    approximation's state (:class:`granular.sonine.SonineState`).
    """

    e: float
    beta: float
    q: float
    tau: np.ndarray
    T_tr: np.ndarray
    T_rot: np.ndarray
    R: float
    R_theory: float
    gamma_tr: float
    gamma_rot: float
    gamma_theory: float
    enskog: float | None
    window: tuple
    a20: float = float("nan")
    a02: float = float("nan")
    a11: float = float("nan")
    a_error: tuple = (float("nan"),) * 3
    sonine: sonine.SonineState | None = None

    def deviations(self, theory="maxwell"):
        """Relative deviations from the theory ("maxwell": the Maxwellian
        theory, "sonine": the first Sonine approximation): R, gamma_tr,
        gamma_rot (and the collision frequency's from Enskog's, which the
        Sonine approximation scales by 1 - a20/16); absolute values where the
        theory's is zero (gamma of an elastic gas).  Against "sonine" also
        the cumulants' differences, measured minus theory (d_a20, d_a02,
        d_a11)."""
        if theory not in ("maxwell", "sonine"):
            raise ValueError(f"deviations: theory = {theory!r}; allowed: 'maxwell', 'sonine'")
        rel = lambda x, y: x / y - 1.0 if y else x  # noqa: E731  (an absolute value where y = 0)
        son = self.sonine if theory == "sonine" else None
        if theory == "sonine" and son is None:
            raise ValueError("deviations: theory = 'sonine' needs the measurement's sonine state (None)")
        R, gamma, freq = (son.R, son.gamma, son.frequency) if son else (self.R_theory, self.gamma_theory, 1.0)
        out = {"R": rel(self.R, R), "gamma_tr": rel(self.gamma_tr, gamma),
               "gamma_rot": rel(self.gamma_rot, gamma) if R else float("nan")}
        if self.enskog is not None:
            out["enskog"] = self.enskog / freq - 1.0
        if son:
            out.update(d_a20=self.a20 - son.a20, d_a02=self.a02 - son.a02, d_a11=self.a11 - son.a11)
        return out


def cumulants(v, w):
    """(a20, a02, a11) of velocities v (N, 3) and spins w (N, 3) about their
    means' frame (v less its mean): a20 = (3/5) <v^4>/<v^2>^2 - 1,
    a02 = (3/5) <w^4>/<w^2>^2 - 1, a11 = <v^2 w^2>/(<v^2><w^2>) - 1 (v^2 = |v|^2;
    zero for a Maxwellian).  Spins all zero: a02 = a11 = nan."""
    v = np.asarray(v, dtype=float)
    v = v - v.mean(axis=0)
    v2 = np.sum(v * v, axis=1)
    w2 = np.sum(np.asarray(w, dtype=float) ** 2, axis=1)
    a20 = 0.6 * float(np.mean(v2 * v2)) / float(np.mean(v2)) ** 2 - 1.0
    m = float(np.mean(w2))
    if m == 0.0:
        return a20, float("nan"), float("nan")
    return a20, 0.6 * float(np.mean(w2 * w2)) / m ** 2 - 1.0, float(np.mean(v2 * w2)) / (float(np.mean(v2)) * m) - 1.0


def _fit(e, beta, q, tau, T_tr, T_rot, start, enskog=None, cums=None):
    R_th, gamma_th = rough.homogeneous_cooling(e, beta, q)
    tau, T_tr, T_rot = (np.asarray(x, dtype=float) for x in (tau, T_tr, T_rot))
    w = tau >= start
    late = tau >= tau[-1] * 2.0 / 3.0
    slope = lambda y: -np.polyfit(tau[w], np.log(y[w]), 1)[0]  # noqa: E731
    g_rot = slope(T_rot) if np.all(T_rot[w] > 0) else float("nan")
    a = np.full(3, np.nan) if cums is None else np.asarray(cums, dtype=float)[late]
    mean = a.mean(axis=0) if a.ndim == 2 else a
    err = a.std(axis=0, ddof=1) / math.sqrt(len(a)) if a.ndim == 2 and len(a) > 1 else np.full(3, np.nan)
    return CoolingMeasurement(float(e), float(beta), float(q), tau, T_tr, T_rot,
                              float(np.mean(T_rot[late] / T_tr[late])), float(R_th), float(slope(T_tr)),
                              float(g_rot), float(gamma_th), enskog, (float(tau[w][0]), float(tau[-1])),
                              *(float(x) for x in mean), tuple(float(x) for x in err),
                              sonine.sonine_cooling(e, beta, q))


def _initial_spins(n, T_rot, inertia, rng):
    """Maxwellian spins of rotational temperature T_rot (I <w_k^2> = T_rot)."""
    return rng.normal(size=(n, 3)) * math.sqrt(T_rot / inertia)


def measure_cooling(e, beta, q=0.4, n=4000, packing=0.02, collisions=30.0, start=5.0, samples=60, seed=0,
                    R0=None):
    """Cool :func:`rough_gas_scene` in the engine for ``collisions`` per
    particle, sampling ``samples`` times, from Maxwellian spins at T_rot = R0
    T_tr (None: the Maxwellian theory's R; the true state's R, a few percent
    off at beta <= 0, settles within the first collisions, slowly at small
    roughness); fit the window tau >= ``start``.  The collision
    frequency is compared with the Enskog frequency at each sample's T_tr."""
    from .simulation import Simulation

    scene = rough_gas_scene(n, packing, e, beta, q, seed=seed)
    m, sigma = scene.species[0].mass, scene.species[0].diameter
    inertia = q * m * (0.5 * sigma) ** 2
    pos, vel = scene.initial_state()
    vel = vel - vel.mean(axis=0)
    R0 = rough.homogeneous_cooling(e, beta, q)[0] if R0 is None else float(R0)
    spins = _initial_spins(n, R0 * m * float(np.mean(vel * vel)), inertia, np.random.default_rng(seed + 1))
    sim = Simulation(scene, spins=spins) if R0 else Simulation(scene)
    density = n / float(np.prod(scene.container.lengths))

    def temps():
        v, w = sim.velocities, sim.spins
        v = v - v.mean(axis=0)
        return m * float(np.mean(v * v)), inertia * float(np.mean(w * w))

    tau, T_tr, T_rot, ratio, cums = [0.0], [], [], [], []
    a, b = temps()
    T_tr.append(a)
    T_rot.append(b)
    cums.append(cumulants(sim.velocities, sim.spins))
    for k in range(samples):
        c0, t0 = float(sim.collisions_per_particle), float(sim.time)
        sim.run(collisions_per_particle=collisions / samples)
        a, b = temps()
        tau.append(float(sim.collisions_per_particle))
        if tau[-1] >= start:
            nu = (tau[-1] - c0) / (float(sim.time) - t0)
            ratio.append(nu / enskog_frequency(density, sigma, math.sqrt(a * T_tr[-1]), m, packing))
        T_tr.append(a)
        T_rot.append(b)
        cums.append(cumulants(sim.velocities, sim.spins))
    return _fit(e, beta, q, tau, T_tr, T_rot, start, float(np.mean(ratio)), cums)


def boltzmann_cooling(e, beta, q=0.4, n=100_000, collisions=30.0, start=5.0, samples=60, seed=0, R0=None,
                      step=0.0025):
    """The same cooling on the homogeneous Boltzmann equation of hard rough
    spheres, by direct simulation Monte Carlo (unit mass and diameter).

    Each round draws disjoint random pairs, each with a random normal n, and
    collides a pair with probability max(u, 0) / u_max (u = (v_i - v_j) . n,
    the hard-sphere kernel; u_max = 2 max |v|, a bound of every pair's u, so
    the choice among pairs is exactly the kernel's), by the impulses of
    docs/theory.rst.  A round is an explicit step: its pairs see the
    velocities of its start, which biases the cooling rate per collision by
    about gamma h / 2 with h the collisions per particle of a round; the
    rounds are sized so that h is ``step`` (0.0025: a bias of about 0.02 %
    on gamma = 0.19).
    Molecular chaos holds exactly, so what differs from the theory is the
    theory's approximation and sampling noise.  Spins start as in
    :func:`measure_cooling`."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v -= v.mean(axis=0)
    r, m = 0.5, 1.0
    I = q * m * r * r
    R0 = rough.homogeneous_cooling(e, beta, q)[0] if R0 is None else float(R0)
    w = _initial_spins(n, R0 * float(np.mean(v * v)), I, rng)
    m_n = 0.5 * m
    m_t = 1.0 / (2.0 / m + 2.0 / (q * m))
    done, target, k_next = 0, collisions * n / 2.0, 1
    tau, T_tr, T_rot = [0.0], [float(np.mean(v * v))], [I * float(np.mean(w * w))]
    cums = [cumulants(v, w)]
    v_max = float(np.sqrt(np.max(np.sum(v * v, axis=1))))
    accept = 0.05                                      # running acceptance, sizes the rounds
    while done < target:
        pairs = int(min(n // 2, max(16, 0.5 * step * n / accept)))
        ij = rng.choice(n, 2 * pairs, replace=False)
        i, j = ij[:pairs], ij[pairs:]
        nv = rng.normal(size=(pairs, 3))
        nv /= np.linalg.norm(nv, axis=1)[:, None]
        u = np.einsum("ij,ij->i", v[i] - v[j], nv)
        u_max = 2.0 * v_max
        hit = rng.random(pairs) * u_max < u
        accept = 0.9 * accept + 0.1 * max(np.count_nonzero(hit), 1) / pairs
        room = int(min(np.count_nonzero(hit), math.ceil(target - done)))
        sel = np.nonzero(hit)[0][:room]
        i, j, nv, u = i[sel], j[sel], nv[sel], u[sel]
        g = v[i] - v[j] + np.cross(r * (w[i] + w[j]), nv)
        g_t = g - np.einsum("ij,ij->i", g, nv)[:, None] * nv
        J = -m_n * (1.0 + e) * u[:, None] * nv - m_t * (1.0 + beta) * g_t
        v[i] += J / m
        v[j] -= J / m
        dw = (r / I) * np.cross(nv, J)
        w[i] += dw
        w[j] += dw
        if len(sel):                                   # an impact may speed a particle up
            v_max = max(v_max, float(np.sqrt(np.max(np.sum(v[np.concatenate((i, j))] ** 2, axis=1)))))
        done += len(sel)
        while k_next <= samples and done >= k_next * target / samples:
            tau.append(2.0 * done / n)
            T_tr.append(float(np.mean(v * v)))
            T_rot.append(I * float(np.mean(w * w)))
            cums.append(cumulants(v, w))
            v_max = float(np.sqrt(np.max(np.sum(v * v, axis=1))))   # the gas has cooled: a tighter bound
            k_next += 1
    return _fit(e, beta, q, tau, T_tr, T_rot, start, cums=cums)
