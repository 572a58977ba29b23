"""Physics validation of the engine against kinetic theory (issue "Engine", item 5).

Elastic hard spheres in a periodic box collide at the Enskog frequency

    omega_E = 4 sqrt(pi) n sigma^2 g(sigma) sqrt(T / m),
    g(sigma) = (1 - eta / 2) / (1 - eta)^3          (Carnahan-Starling contact value)

per particle, T = m <v_x^2> (peculiar velocities).  A dilute inelastic gas cools
by Haff's law.  Derivation (d = 3, Maxwellian velocities): the collision-rate
weighted mean of (v_ij . n)^2 is 4 T / m, so by Eq. (2) a collision with
reduced mass m / 2 loses (1 - c^2) T on average; there are n omega_E / 2
collisions per unit volume and time, hence

    d/dt (3/2 n T) = -(n omega_E / 2) (1 - c^2) T
    dT/dt          = -(1 - c^2) omega_E(T) T / 3,

and with omega_E(T) = omega_E(T0) sqrt(T / T0):

    T(t) = T0 / (1 + t / t0)^2,   t0 = 6 / ((1 - c^2) omega_E(T0)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import granular
from granular.ledger import PAIR
from granular.scene import Box, GivenInitial, RandomInitial, Restitution, Scene, Species

pytestmark = pytest.mark.slow

SIGMA = 1.0
MASS = 1.0


def box_scene(n: int, eta: float, c: float, initial) -> Scene:
    L = (n * math.pi * SIGMA ** 3 / 6 / eta) ** (1 / 3)
    return Scene(species=(Species("a", SIGMA, n, mass=MASS),),
                 restitution=Restitution.uniform(1, pair=c, wall=1.0, base=1.0),
                 container=Box((L, L, L)), gravity=(0.0, 0.0, 0.0), initial=initial)


def number_density(sim) -> float:
    return sim.n_particles / float(np.prod(sim.scene.container.lengths))


def temperature(sim) -> float:
    """Granular temperature T = m <(v - V)^2> / 3 (V: centre-of-mass velocity)."""
    v = sim.velocities
    v = v - v.mean(axis=0)
    return MASS * float(np.einsum("ij,ij->", v, v)) / (3 * sim.n_particles)


def enskog_frequency(n: float, eta: float, T: float) -> float:
    g = (1 - eta / 2) / (1 - eta) ** 3
    return 4 * math.sqrt(math.pi) * n * SIGMA ** 2 * g * math.sqrt(T / MASS)


@pytest.mark.parametrize("eta", [0.1, 0.2, 0.3, 0.4])
def test_enskog_collision_frequency(eta):
    N = 2000
    sim = granular.Simulation(box_scene(N, eta, 1.0, RandomInitial(seed=7, speed=1.0,
                                                                   placement="lattice")))
    sim.run(collisions_per_particle=50)                   # melt the lattice
    T = temperature(sim)
    p0, t0 = sim.counters["pair"], sim.time
    sim.run(collisions_per_particle=200)
    rate = 2 * (sim.counters["pair"] - p0) / (N * (sim.time - t0))
    assert temperature(sim) == pytest.approx(T, rel=1e-10)  # elastic: T is exact and constant
    ratio = rate / enskog_frequency(number_density(sim), eta, T)
    print(f"eta = {eta}: omega / omega_E = {ratio:.4f}")
    assert ratio == pytest.approx(1.0, abs=0.02)


def test_haff_cooling_law():
    """c = 0.9, eta = 0.05: T(t) / T_Haff(t) - 1 within 3% down to T / T0 = 0.2,
    and the mean energy change per participant of a pair collision is
    -(1 - c^2) T / 2 (Eq. 2 averaged over Maxwellian collisions, Eq. 7)."""
    N, eta, c = 4000, 0.05, 0.9
    eq = granular.Simulation(box_scene(N, eta, 1.0, RandomInitial(seed=11, speed=1.0)))
    eq.run(collisions_per_particle=20)                    # equilibrium structure, Maxwellian
    L = np.array(eq.scene.container.lengths)
    x = np.mod(eq.positions, L)
    x[x >= L] = 0.0
    sim = granular.Simulation(box_scene(N, eta, c, GivenInitial(x, eq.velocities)))
    n = number_density(sim)
    T0 = temperature(sim)
    t0 = 6.0 / ((1 - c * c) * enskog_frequency(n, eta, T0))
    t_end = t0 * (math.sqrt(1 / 0.2) - 1)                 # T_Haff(t_end) = 0.2 T0
    worst = 0.0
    steps = 24
    n_coll = e_sum = weighted_T = 0.0
    for k in range(1, steps + 1):
        sim.ledger_reset()
        T_before = temperature(sim)
        sim.run(time=t_end * k / steps - sim.time)
        T = temperature(sim)
        haff = T0 / (1 + sim.time / t0) ** 2
        dev = T / haff - 1
        worst = max(worst, abs(dev))
        assert abs(dev) < 0.03, f"t/t0 = {sim.time / t0:.3f}: T/T_Haff - 1 = {dev:+.4f}"
        led = sim.ledger
        count = float(led.count[PAIR, 0, 0])
        n_coll += count
        e_sum += float(led.energy[PAIR, 0, 0])
        weighted_T += count * math.sqrt(T_before * T)   # T ~ t^-2: geometric mean ~ chunk mean
    # energy per participant of a pair collision vs -(1 - c^2) <T>_collisions / 2
    energy_ratio = (e_sum / n_coll) / (-(1 - c * c) * (weighted_T / n_coll) / 2)
    assert energy_ratio == pytest.approx(1.0, abs=0.02)
    assert temperature(sim) / T0 == pytest.approx(0.2, rel=0.03)
    print(f"Haff: max |T/T_Haff - 1| = {worst:.4f} over {steps} points to T/T0 = "
          f"{temperature(sim) / T0:.3f} ({sim.collisions_per_particle:.1f} collisions per particle); "
          f"<dE> per collision / (-(1 - c^2) T / 2) = {energy_ratio:.4f}")
