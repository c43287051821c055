"""Figures over training seeds: the seed is the unit of error.

Two trainings of one configuration differ by their seed (initialisation, data order,
views); that spread is what a claim about the configuration must beat, and it is
often larger than the spread over the targets of one run. A figure over seeds is
their mean with the standard error of that mean; a difference of two configurations
is taken seed by seed (the same seed draws the same data order and views for both)
and holds when its mean is more than two standard errors from zero.
"""
from __future__ import annotations

import math
import statistics
from dataclasses import dataclass


@dataclass(frozen=True)
class OverSeeds:
    mean: float
    se: float              # NaN with one seed: no spread to measure
    n: int

    @property
    def holds(self) -> bool:
        """Nonzero at two standard errors (never with fewer than two seeds)."""
        return self.n >= 2 and abs(self.mean) > max(2 * self.se, 1e-9)   # not float noise

    def text(self, digits: int = 3, sign: bool = True) -> str:
        """The text "mean ± se" (signed for differences; "-" without a value)."""
        if math.isnan(self.mean):
            return "-"
        se = "" if math.isnan(self.se) else f" ± {self.se:.{digits}f}"
        return f"{self.mean:{'+' if sign else ''}.{digits}f}{se}"


def over_seeds(values: list[float]) -> OverSeeds:
    """The mean of one value per seed, ± its standard error (NaN values left out)."""
    kept = [float(v) for v in values if v is not None and not math.isnan(v)]
    if not kept:
        return OverSeeds(math.nan, math.nan, 0)
    se = statistics.stdev(kept) / math.sqrt(len(kept)) if len(kept) > 1 else math.nan
    return OverSeeds(statistics.fmean(kept), se, len(kept))


def paired_by_seed(a: dict[int, float], b: dict[int, float]) -> OverSeeds:
    """a - b over the seeds both have, seed by seed."""
    seeds = sorted(set(a) & set(b))
    return over_seeds([a[s] - b[s] for s in seeds
                       if a[s] is not None and b[s] is not None])
