"""Sampling phases as long as a finding's decision needs: the policies that
:func:`granular.sweep.sample_extended` asks, after a run's planned sampling,
how much more to sample (:attr:`granular.sweep.Job.extend`).

* :class:`UntilMinimumDecided` (findings 3-4): a main run samples on, in
  steps of ``step`` times its planned sampling up to ``cap`` times it, while
  the T_z minimum of a component (:func:`.analysis.tz_minimum`) is neither
  resolved nor excluded.  A thin bed's dilute top holds few samples; only
  the points that need them get more.
* :class:`UntilThresholdPrecise` (the threshold study): a run samples
  ``planned`` seconds, then on in steps of ``step`` up to ``cap`` while an
  observable that the stabiliser must not move (T, T_z, pair and base rates,
  <dE> at the base and in pairs) has a relative standard error above
  tolerance / (2 sqrt 2): then two such runs' difference has 2 SE below the
  tolerance, and "within the tolerance or 2 SE" is decided by the tolerance.

Error bars without a blocking plateau (:func:`granular.sampling.sample_run`
warns of them) decide nothing: such a run samples on.  A run is judged
alone, its errors scaled by 1 / sqrt(``seeds``) where
several seeds of the point are combined (the decision they would reach
together if the others matched it); the findings are decided on the
combined seeds as before.
"""

from __future__ import annotations

import math

import attrs

__all__ = ["UntilMinimumDecided", "UntilThresholdPrecise"]


def _minimum():
    from . import minimum

    return minimum


def _sampled(res):
    return float(res.protocol.phase("sample")[0])


def _errors_trusted(res):
    """Whether the error of every component's T reached its blocking plateau
    (without it the error bars are likely too small: no decision on them)."""
    plateau = getattr(res, "meta", {}).get("T_stderr_plateau")
    if plateau is None:
        return True
    return all(bool(plateau[a][3]) for a in range(res.n_species) if res.species[a].count > 0)


@attrs.frozen
class UntilMinimumDecided:
    """More sampling while a component's T_z minimum is undecided (see the module)."""

    step: float = 0.5
    cap: float = 2.0
    seeds: int = 2
    groups: int = 40
    #: the test's settings (:mod:`.minimum`): part of the cache key, since they decide the extensions
    depth: float = attrs.field(factory=lambda: _minimum().MINIMUM_DEPTH)
    alpha: float = attrs.field(factory=lambda: _minimum().MINIMUM_ALPHA)

    def to_dict(self):
        return attrs.asdict(self)

    def more(self, res, protocol):
        from .analysis import tz_minimum

        planned = float(protocol.phase("sample")[0])
        left = self.cap * planned - _sampled(res)
        if left <= 1e-9 * planned:
            return 0.0
        scale = 1.0 / math.sqrt(self.seeds)
        if _errors_trusted(res) and all(tz_minimum(res, a, self.groups, se_scale=scale, depth=self.depth,
                                                   alpha=self.alpha)["ok"] is not None for a in range(res.n_species)):
            return 0.0
        return min(self.step * planned, left)


@attrs.frozen
class UntilThresholdPrecise:
    """More sampling (seconds) while an observable of the threshold study is
    less precise than tolerance / (2 sqrt 2) (see the module)."""

    tolerance: float = 0.02
    step: float = 2.0
    cap: float = 8.0

    def to_dict(self):
        return attrs.asdict(self)

    def imprecise(self, res):
        """The names of the observables whose relative SE exceeds the target."""
        from .findings import threshold_observables

        target = self.tolerance / (2.0 * math.sqrt(2.0))
        out = [] if _errors_trusted(res) else ["the error of T (no blocking plateau)"]
        for name, (x, e) in threshold_observables(res).items():
            if "wall" in name:                 # (the wall's rates and <dE> move: they are listed, not decided)
                continue
            if not (math.isfinite(x) and x != 0):
                continue
            if not (math.isfinite(e) and abs(e / x) <= target):
                out.append(name)
        return out

    def more(self, res, protocol):
        left = self.cap - _sampled(res)
        if left <= 1e-9 * self.cap or not self.imprecise(res):
            return 0.0
        return min(self.step, left)
