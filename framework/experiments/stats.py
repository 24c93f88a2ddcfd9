"""95 % intervals for the benchmark's tables: a metric's mean, a paired difference between a cell and
its control on the same scenarios, and a rate (Wilson).

Samples are ``{training seed: {scenario seed: value}}`` (one value per closed-loop episode). The
interval scheme follows what varies (:func:`mean_interval`):

* **several training seeds** — a two-stage percentile bootstrap: draw the training seeds with
  replacement, then within every drawn seed its scenarios with replacement; the statistic is the
  mean over the drawn seeds of their scenario means. The interval is the 2.5 / 97.5 percentiles of
  ``n_boot`` draws from a generator with a fixed seed (:data:`BOOTSTRAP_SEED`), so a table is
  reproducible. It covers seed-to-seed variation (a seed's result moves between machines about as
  much as between seeds), which a t interval over the pooled episodes would hide. With 3 seeds the
  outer stage has only 10 distinct draws, so the interval is a lower bound on that variation.
* **one training seed** — a t interval over the scenarios: ``mean ± t(0.975, n-1) · s / √n``.
* **one episode** — no interval (``low = high = nan``; :meth:`Interval.sign` is 0).

A paired difference (:func:`paired_difference`) is the same scheme on the per-episode differences
``cell − control``, matched by training seed and scenario seed; a scenario (or seed) missing from
either side is an error naming it. A rate of episodes (e.g. with ≥ 1 collision) pools every episode
of every seed in a Wilson score interval (:func:`wilson`).

Example:
    >>> from swarmcast.experiments.stats import mean_interval, wilson
    >>> iv = mean_interval({0: {1: 1.0, 2: 2.0, 3: 3.0}})
    >>> iv.scheme, round(iv.mean, 3), round(iv.low, 3), round(iv.high, 3)
    ('t', 2.0, -0.484, 4.484)
    >>> w = wilson(0, 10)
    >>> round(w.low, 4), round(w.high, 4)
    (0.0, 0.2775)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

Samples = dict[int, dict[int, float]]  # training seed -> scenario seed -> value
Scheme = Literal["bootstrap", "t", "wilson", "single", "none"]

#: The bootstrap generator's seed (fixed: the same records always print the same intervals).
BOOTSTRAP_SEED = 20240519
#: Bootstrap draws.
N_BOOT = 4000
LEVEL = 0.95
#: What each scheme means, for a table's caption.
SCHEMES: dict[str, str] = {
    "bootstrap": "two-stage percentile bootstrap (training seeds, then scenarios)",
    "t": "t interval over scenarios (one training seed)",
    "wilson": "Wilson score interval over all episodes",
    "single": "one episode: no interval",
    "none": "no episodes",
}


@dataclasses.dataclass(frozen=True)
class Interval:
    """A point estimate with its 95 % interval (``low``/``high`` nan when there is none)."""

    mean: float
    low: float
    high: float
    scheme: Scheme
    seeds: int = 0
    scenarios: int = 0

    def sign(self) -> int:
        """+1 when the interval lies above zero, -1 below zero, 0 when it contains zero (or is missing)."""
        if math.isnan(self.low) or math.isnan(self.high):
            return 0
        return 1 if self.low > 0 else -1 if self.high < 0 else 0

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2

    def pm(self, digits: int = 3, scale: float = 1.0) -> str:
        """``mean ± half the interval's width`` (just the mean when there is no interval).

        >>> Interval(1.0, 0.9, 1.2, "bootstrap").pm(2)
        '1.00 ± 0.15'
        """
        if math.isnan(self.mean):
            return "–"
        if math.isnan(self.low) or math.isnan(self.high):
            return f"{scale * self.mean:.{digits}f}"
        return f"{scale * self.mean:.{digits}f} ± {scale * self.half_width:.{digits}f}"

    def bracket(self, digits: int = 3, scale: float = 1.0, signed: bool = False) -> str:
        """``mean [low, high]`` (the interval's own ends, asymmetric for the bootstrap).

        >>> Interval(-0.5, -0.75, -0.25, "t").bracket(2, signed=True)
        '-0.50 [-0.75, -0.25]'
        """
        if math.isnan(self.mean):
            return "–"
        fmt = f"+.{digits}f" if signed else f".{digits}f"
        if math.isnan(self.low) or math.isnan(self.high):
            return format(scale * self.mean, fmt)
        return (f"{format(scale * self.mean, fmt)} [{format(scale * self.low, fmt)}, "
                f"{format(scale * self.high, fmt)}]")


def _finite(samples: Samples) -> Samples:
    return {s: dict(v) for s, v in samples.items() if v}


def t_interval(values: list[float] | np.ndarray, level: float = LEVEL) -> tuple[float, float, float]:
    """``(mean, low, high)`` of the t interval of ``values`` (nan ends for fewer than two values).

    >>> [round(v, 4) for v in t_interval([1.0, 2.0, 3.0, 4.0, 5.0])]  # 3 ± 2.7764 · √2.5 / √5
    [3.0, 1.0368, 4.9632]
    """
    from scipy.stats import t as student_t

    x = np.asarray(values, dtype=float)
    mean = float(x.mean()) if x.size else math.nan
    if x.size < 2:
        return mean, math.nan, math.nan
    half = float(student_t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return mean, mean - half, mean + half


def bootstrap_interval(samples: Samples, level: float = LEVEL, n_boot: int = N_BOOT,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float, float]:
    """``(mean, low, high)``: the two-stage percentile bootstrap (module docstring). The point
    estimate is the mean over training seeds of their scenario means."""
    groups = [np.asarray(list(v.values()), dtype=float) for _, v in sorted(samples.items())]
    k = len(groups)
    rng = np.random.default_rng(seed)
    # resampled scenario means of every seed, one per (draw, slot): [k seeds][B, k]
    inner = [g[rng.integers(0, g.size, (n_boot, k, g.size))].mean(-1) for g in groups]
    chosen = rng.integers(0, k, (n_boot, k))
    stacked = np.stack(inner)  # [k seeds, B, k slots]
    draws = stacked[chosen, np.arange(n_boot)[:, None], np.arange(k)[None, :]].mean(-1)
    lo, hi = np.quantile(draws, [0.5 - level / 2, 0.5 + level / 2])
    return float(np.mean([g.mean() for g in groups])), float(lo), float(hi)


def mean_interval(samples: Samples, level: float = LEVEL, n_boot: int = N_BOOT,
                  seed: int = BOOTSTRAP_SEED) -> Interval:
    """A metric's mean with its 95 % interval over ``{training seed: {scenario: value}}`` (the scheme
    of the module docstring: bootstrap with several seeds, t with one)."""
    samples = _finite(samples)
    n = sum(len(v) for v in samples.values())
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, "none")
    if len(samples) > 1:
        mean, lo, hi = bootstrap_interval(samples, level, n_boot, seed)
        return Interval(mean, lo, hi, "bootstrap", len(samples), n)
    values = next(iter(samples.values()))
    mean, lo, hi = t_interval(list(values.values()), level)
    return Interval(mean, lo, hi, "t" if n > 1 else "single", 1, n)


def paired(cell: Samples, control: Samples, cell_name: str = "cell", control_name: str = "control") -> Samples:
    """Per-episode ``cell − control`` over the same training seeds and scenario seeds; a seed or
    scenario present on one side only is a ``ValueError`` naming it.

    >>> paired({0: {7: 3.0, 8: 5.0}}, {0: {7: 1.0, 8: 1.5}})
    {0: {7: 2.0, 8: 3.5}}
    """
    if set(cell) != set(control):
        only = sorted(set(cell) ^ set(control))
        raise ValueError(f"training seed(s) {only} are in only one of {cell_name!r} and {control_name!r}; "
                         "a paired difference needs both on the same seeds")
    out: Samples = {}
    for seed in sorted(cell):
        a, b = cell[seed], control[seed]
        for scenario in sorted(set(a) ^ set(b)):
            where, other = (cell_name, control_name) if scenario in a else (control_name, cell_name)
            raise ValueError(f"scenario {scenario} (training seed {seed}) was flown by {where!r} but not by "
                             f"{other!r}; a paired difference needs both on the same scenarios")
        out[seed] = {s: a[s] - b[s] for s in sorted(a)}
    return out


def paired_difference(cell: Samples, control: Samples, cell_name: str = "cell", control_name: str = "control",
                      level: float = LEVEL, n_boot: int = N_BOOT, seed: int = BOOTSTRAP_SEED) -> Interval:
    """The mean of ``cell − control`` on the same scenarios with its 95 % interval (same scheme as
    :func:`mean_interval`, on the paired differences).

    >>> iv = paired_difference({0: {1: 2.0, 2: 4.0}}, {0: {1: 1.0, 2: 1.0}})
    >>> iv.mean, iv.scheme
    (2.0, 't')
    """
    return mean_interval(paired(cell, control, cell_name, control_name), level, n_boot, seed)


def wilson(k: int, n: int, level: float = LEVEL) -> Interval:
    """The Wilson score interval of a rate ``k / n`` (``mean`` is ``k / n``; nan when ``n == 0``).

    >>> w = wilson(5, 10)
    >>> round(w.low, 4), round(w.high, 4)
    (0.2366, 0.7634)
    """
    from scipy.stats import norm

    if n <= 0:
        return Interval(math.nan, math.nan, math.nan, "none")
    if not 0 <= k <= n:
        raise ValueError(f"a rate needs 0 <= k <= n, got k = {k}, n = {n}")
    z = float(norm.ppf(0.5 + level / 2))
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return Interval(p, max(0.0, centre - half), min(1.0, centre + half), "wilson", 0, n)


def rate(samples: Samples, level: float = LEVEL) -> Interval:
    """The Wilson interval of the share of episodes whose value is positive (e.g. collisions ≥ 1),
    pooled over every training seed; ``seeds`` says how many.

    >>> rate({0: {1: 0.0, 2: 3.0}, 1: {1: 0.0, 2: 0.0}}).mean
    0.25
    """
    values = [v for per in samples.values() for v in per.values()]
    k = sum(1 for v in values if v > 0)
    return dataclasses.replace(wilson(k, len(values), level), seeds=len(samples))
