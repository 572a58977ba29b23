"""The energy ledger: every impact booked by kind, species and partner species.

For each participant particle of species a (partner species b; b = a for a
boundary) an impact adds 1 to ``count[kind, a, b]`` and its energy change to
``energy[kind, a, b]`` (compensated sums in the loop).  Hence, as in the
paper's Table I and Figs. 7 and 10:

* collisions per second per particle of a:  count[kind, a, b] / (n_a * time)
* mean energy change <Delta E_a>_b:          energy[kind, a, b] / count[kind, a, b]
"""

from __future__ import annotations

import numpy as np
import attrs

__all__ = ["Ledger", "KINDS", "PAIR", "WALL", "BASE", "WALL_STABILISER", "BASE_STABILISER"]

KINDS = ("pair", "wall", "base", "wall_stabiliser", "base_stabiliser")
PAIR, WALL, BASE, WALL_STABILISER, BASE_STABILISER = range(5)


def _kind(kind) -> int:
    if isinstance(kind, str):
        try:
            return KINDS.index(kind)
        except ValueError:
            raise ValueError(f"kind = {kind!r} is invalid: one of {KINDS}") from None
    return int(kind)


@attrs.define(eq=False)
class Ledger:
    """Counts and energy sums of impacts, shape (5 kinds, S, S).

    ``time`` is the simulated time covered; ``counts_per_species`` the number
    of particles of each species (for rates per particle).
    """

    count: np.ndarray
    energy: np.ndarray
    time: float
    counts_per_species: tuple[int, ...]

    kinds = KINDS

    @property
    def n_species(self) -> int:
        return self.count.shape[1]

    def copy(self) -> "Ledger":
        return Ledger(self.count.copy(), self.energy.copy(), self.time, self.counts_per_species)

    def __sub__(self, other: "Ledger") -> "Ledger":
        """The impacts booked between two snapshots of the same run."""
        return Ledger(self.count - other.count, self.energy - other.energy,
                      self.time - other.time, self.counts_per_species)

    def total(self, kind) -> int:
        """Number of impacts of a kind (a pair collision counts once)."""
        k = _kind(kind)
        n = int(self.count[k].sum())
        return n // 2 if k == PAIR else n

    def rate(self, kind, a: int, b: int | None = None) -> float:
        """Impacts per second per particle of species a (with partner b for pairs;
        b = None sums over partners)."""
        k = _kind(kind)
        c = self.count[k, a].sum() if (b is None or k != PAIR) else self.count[k, a, b]
        if k != PAIR:
            c = self.count[k, a, a]
        n = self.counts_per_species[a]
        if self.time <= 0 or n == 0:
            return float("nan")
        return float(c) / (n * self.time)

    def mean_energy(self, kind, a: int, b: int | None = None) -> float:
        """<Delta E_a>_b per impact (J); nan when there was none."""
        k = _kind(kind)
        if k != PAIR:
            c, e = self.count[k, a, a], self.energy[k, a, a]
        elif b is None:
            c, e = self.count[k, a].sum(), self.energy[k, a].sum()
        else:
            c, e = self.count[k, a, b], self.energy[k, a, b]
        return float(e) / float(c) if c else float("nan")

    def injected(self) -> float:
        """Energy given by the base and the stabilisers (J, net of base losses)."""
        return float(self.energy[BASE].sum() + self.energy[WALL_STABILISER].sum()
                     + self.energy[BASE_STABILISER].sum())

    def dissipated(self) -> float:
        """Energy lost in pair and side-wall impacts (J, positive)."""
        return float(-(self.energy[PAIR].sum() + self.energy[WALL].sum()))

    def net(self) -> float:
        """Total energy change booked (J): equals Delta(kinetic + potential)."""
        return float(self.energy.sum())

    def to_dict(self) -> dict:
        return {"count": self.count.tolist(), "energy": self.energy.tolist(), "time": self.time,
                "counts_per_species": list(self.counts_per_species)}

    @classmethod
    def from_dict(cls, d) -> "Ledger":
        return cls(np.array(d["count"], dtype=np.int64), np.array(d["energy"], dtype=float),
                   float(d["time"]), tuple(int(x) for x in d["counts_per_species"]))

    def table(self) -> str:
        """Rates (1/s per particle) and mean energy changes (J) as text."""
        lines = [f"{'kind':<16}{'a':>3}{'b':>3}{'count':>12}{'rate/particle':>16}{'<dE_a>_b':>14}"]
        S = self.n_species
        for k, name in enumerate(KINDS):
            for a in range(S):
                partners = range(S) if k == PAIR else [a]
                for b in partners:
                    c = self.count[k, a, b]
                    if c == 0:
                        continue
                    rate = c / (self.counts_per_species[a] * self.time) if self.time > 0 else float("nan")
                    lines.append(f"{name:<16}{a + 1:>3}{(b + 1) if k == PAIR else '-':>3}{c:>12d}"
                                 f"{rate:>16.4g}{self.energy[k, a, b] / c:>14.4g}")
        return "\n".join(lines)
