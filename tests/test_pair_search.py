"""The pair search's fast paths against what they replace.

The first pass of a fold runs two candidates a step in SSE2 lanes
(_pairs.pair_terms) and a neighbour-list rebuild walks only the cells within
the lists' reach (_cells.walk_near).  Both must leave every trajectory bit
for bit as it was: the digests below were recorded with the scalar pass and
the full 27-cell walk, in the scenes tests/test_engine_digests.py does not
hold: closed (no image shifts) and binary (two radius classes) boxes without
gravity, with lists and with cells, and a periodic binary box with lists.
The lists' completeness is checked against all pairs, in closed and periodic
boxes, with hypothesis; the first pass's C (the SSE2 lanes and the scalar
loop of other machines) compiled both ways gives the same bits.
"""

from __future__ import annotations

import math
import os
import platform
import shutil
import subprocess
import sysconfig

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_engine_digests import arrays_digest

import granular
from granular.scene import Box, RandomInitial, Restitution, Scene, Species


def binary_box(periodic: bool, seed: int = 2, n1: int = 150, n2: int = 250, eta: float = 0.3,
               d1: float = 3e-3, d2: float = 2e-3) -> Scene:
    """Two sizes of sphere (radii single precision cannot hold) in a cube,
    inelastic, without gravity."""
    L = ((n1 * d1**3 + n2 * d2**3) * math.pi / 6 / eta) ** (1 / 3)
    return Scene(species=(Species("big", d1, n1, mass=2.7e-5), Species("small", d2, n2, mass=8e-6)),
                 restitution=Restitution.uniform(2, pair=0.95, wall=1.0, base=1.0),
                 container=Box((L, L, L), periodic=(periodic,) * 3), gravity=(0.0, 0.0, 0.0),
                 initial=RandomInitial(seed=seed, speed=0.1))


# name: (periodic, neighbour lists, events)
CASES = {
    "closed-binary-lists": (False, True, 20_000),
    "closed-binary-cells": (False, False, 20_000),
    "periodic-binary-lists": (True, True, 20_000),
}

DIGESTS = {
    "closed-binary-lists": "97980ed811320e6a1be5cd87fd8a2da6a61348f7acd276dd4b119e76c8fc1352",
    "closed-binary-cells": "c45c07d19bd2651b1b5daa8d661e0843404d3a189e29fd8fb1c4de52fd57af96",
    "periodic-binary-lists": "16d89123f1e984529479953d4d3ed58453e9103405127da55c6c53ca954400b6",
}


def run_digest(name: str) -> str:
    """sha256 of the run's positions, velocities, collision counts, counters and time."""
    periodic, lists, events = CASES[name]
    sim = granular.Simulation(binary_box(periodic), neighbour_list=lists)
    sim.run(events=events)
    eng = sim._engine
    counters = eng.counters()
    return arrays_digest(sim.positions, sim.velocities, eng.particle_collision_counts(),
                         np.array([counters[k] for k in sorted(counters)], dtype=np.int64), np.array([sim.time]))


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                    reason="the digests were recorded on x86-64")
@pytest.mark.parametrize("name", list(CASES))
def test_trajectory_is_the_one_of_the_scalar_pass_and_full_walk(name):
    assert run_digest(name) == DIGESTS[name]


def _listed_pairs(st_):
    N = len(st_["nn"])
    K = len(st_["nl"]) // N
    listed = set()
    for i in range(N):
        for e in st_["nl"][i * K:i * K + st_["nn"][i]]:
            listed.add((i, int(e) >> 5))
    return listed


@settings(max_examples=10, deadline=None)
@given(periodic=st.booleans(), seed=st.integers(1, 10_000), eta=st.floats(0.05, 0.25),
       events=st.integers(0, 3000))
def test_lists_hold_every_pair_in_reach(periodic, seed, eta, events):
    """After any number of events every pair whose list centres are closer
    than r_i + r_j + shell is in both lists: the walk skips no cell holding
    one, wherever the centres lie in their cells (on faces, at the walls)."""
    scene = binary_box(periodic, seed=seed, n1=100, n2=160, eta=eta)
    sim = granular.Simulation(scene, neighbour_list=True)
    sim.run(events=events)
    st_ = sim._engine.get_state()
    listed = _listed_pairs(st_)
    x0 = st_["E"]["x0"].astype(np.float64)
    r = st_["P"][:, 7]
    L = scene.container.lengths[0]
    dx = x0[:, None, :] - x0[None, :, :]
    if periodic:
        dx -= L * np.round(dx / L)
    dist = np.sqrt((dx ** 2).sum(axis=2))
    reach = r[:, None] + r[None, :] + sim._engine.shell
    # (pairs within a rounding of the reach either way may or may not be listed)
    need = np.argwhere((dist < reach * (1 - 1e-6)) & ~np.eye(len(r), dtype=bool))
    missing = [(int(i), int(j)) for i, j in need if (int(i), int(j)) not in listed]
    assert missing == []
    assert all((j, i) in listed for i, j in listed)


_HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
typedef struct { double p[3], v[3], t; uint32_t c; uint16_t rc, sp; } Rec;  /* Particle's layout */
static double urand(void) { return rand() / (double)RAND_MAX; }
int main(void) {
    enum { N = 200 };
    static Rec P[N];
    double rtab[3] = {0.5, 0.35, 0.61}, shift[81];
    int s, trial;
    for (s = 0; s < 27; s++) {
        shift[3 * s] = (s % 3 - 1) * 7.3;
        shift[3 * s + 1] = ((s / 3) % 3 - 1) * 7.3;
        shift[3 * s + 2] = (s / 9 - 1) * 7.3;
    }
    srand(7);
    for (trial = 0; trial < 3000; trial++) {
        int i, k, m = 1 + rand() % 64, L[64];
        double B[64], C[64], ap[3], av[3], T, H2;
        uint64_t bits;
        for (i = 0; i < N; i++) {
            for (k = 0; k < 3; k++) { P[i].p[k] = 7.3 * urand(); P[i].v[k] = urand() - 0.5; }
            P[i].t = urand();
            P[i].rc = rand() % 3;
            if (rand() % 50 == 0) P[i].v[0] = P[i].v[1] = P[i].v[2] = 0.0;
        }
        for (k = 0; k < m; k++) L[k] = ((rand() % N) << 5) | (rand() % 27);
        for (k = 0; k < 3; k++) { ap[k] = 7.3 * urand(); av[k] = urand() - 0.5; }
        T = 1.0 + urand();
        H2 = (rand() % 4 == 0) ? -INFINITY : -2.0 * urand();
        bits = granular_pair_terms((const char*)P, L, m, (trial & 1) ? shift : NULL, rtab, T, ap, av,
                                   rtab[trial % 3], H2, B, C);
        printf("%d %016llx", m, (unsigned long long)bits);
        for (k = 0; k < m; k++) {
            uint64_t x, y;
            memcpy(&x, B + k, 8);
            memcpy(&y, C + k, 8);
            printf(" %016llx %016llx", (unsigned long long)x, (unsigned long long)y);
        }
        printf("\n");
    }
    return 0;
}
"""


def _pair_terms_c() -> str:
    """The verbatim C of granular_ext/_pairs.pxd (its first pass)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    text = open(os.path.join(root, "granular_ext", "_pairs.pxd")).read()
    start = text.index('    """\n    #include <stdint.h>') + len('    """\n')
    end = text.index('    """\n    uint64_t pair_terms')
    return "\n".join(line[4:] for line in text[start:end].split("\n"))


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="the SSE2 lanes are x86-64's")
def test_first_pass_lanes_and_scalar_loop_give_the_same_bits(tmp_path):
    """B, C and the kept bits of random blocks (odd and even sizes, with and
    without image shifts, three radius classes, an infinite horizon, resting
    candidates) from the SSE2 build and from the scalar loop other machines
    compile (-U__SSE2__), with setup.py's floating-point flags."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()
    if shutil.which(cc[0]) is None:
        pytest.skip("no C compiler")
    src = tmp_path / "pair_terms.c"
    src.write_text(_pair_terms_c() + _HARNESS)
    out = []
    for extra in ([], ["-U__SSE2__"]):
        exe = tmp_path / ("scalar" if extra else "sse2")
        subprocess.run([*cc, "-O3", "-ffp-contract=off", "-fno-math-errno", "-fwrapv", *extra, str(src),
                        "-o", str(exe), "-lm"], check=True, capture_output=True)
        out.append(subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout)
    rows = out[0].splitlines()
    assert len(rows) == 3000
    kept = sum(bin(int(r.split()[1], 16)).count("1") for r in rows)
    assert 0 < kept < sum(int(r.split()[0]) for r in rows)      # (some kept, some not)
    assert out[0] == out[1]
