"""Is a gain real? Spread over seeds and paired bootstrap intervals over queries.

The hybrids' gains that matter are a few points of Recall@1, about the size of the
run-to-run change of a short CPU training. So every headline figure of a multi-seed run
carries its mean, standard deviation and per-seed values, and every hybrid gain a 95 %
confidence interval from a paired bootstrap: queries are resampled with replacement
(within each seed's own test set, since weak supervision removes other picks per seed),
the same draw for the hybrid and the method it is compared with, so the interval is of
the *difference* and the queries' shared difficulty cancels.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

BOOTSTRAP_SAMPLES = 2000
CONFIDENCE = 0.95


def paired_bootstrap_ci(
    wins: Sequence[np.ndarray],
    base: Sequence[np.ndarray],
    samples: int = BOOTSTRAP_SAMPLES,
    seed: int = 0,
) -> tuple[float, float]:
    """95 % interval (points) of ``mean(wins) - mean(base)`` averaged over strata.

    ``wins[s]`` and ``base[s]`` are the per-query 0/1 outcomes (e.g. "top-1 is a
    positive") of the two methods on stratum ``s`` (one seed's test queries), paired by
    query. Each bootstrap sample resamples the queries of every stratum with replacement
    (the same indices for both methods) and averages the strata's mean differences.
    """
    if len(wins) != len(base) or not wins:
        raise ValueError("paired_bootstrap_ci needs one (wins, base) pair per stratum")
    rng = np.random.default_rng(seed)
    total = np.zeros(samples)
    for a, b in zip(wins, base, strict=True):
        diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
        if diff.ndim != 1 or len(diff) == 0:
            raise ValueError("each stratum needs a non-empty 1-d array of outcomes")
        draws = rng.integers(0, len(diff), size=(samples, len(diff)))
        total += diff[draws].mean(axis=1)
    total /= len(wins)
    tail = (1.0 - CONFIDENCE) / 2.0
    low, high = np.quantile(total, [tail, 1.0 - tail])
    return round(100.0 * float(low), 2), round(100.0 * float(high), 2)


def spread(values: Sequence[float]) -> dict[str, object]:
    """``{"mean", "std", "per_seed"}`` of one metric over seeds (sample std, 0 for one)."""
    array = np.asarray(values, dtype=np.float64)
    std = float(array.std(ddof=1)) if len(array) > 1 else 0.0
    return {
        "mean": round(float(array.mean()), 4),
        "std": round(std, 4),
        "per_seed": [round(float(v), 4) for v in array],
    }


def _merge(per_seed: Sequence[Mapping]) -> dict:
    """Nested mappings of numbers merged leaf-wise into :func:`spread` entries."""
    first = per_seed[0]
    out = {}
    for key, value in first.items():
        if not all(key in p for p in per_seed):
            continue  # a method or condition some seed lacks has no spread
        if isinstance(value, Mapping):
            out[key] = _merge([p[key] for p in per_seed])
        elif isinstance(value, int | float) and not isinstance(value, bool):
            out[key] = spread([p[key] for p in per_seed])
    return out


def aggregate_summaries(per_run: Mapping[Any, Mapping]) -> dict:
    """The ``methods`` and ``per_condition`` sections of several runs' reports (seeds,
    split variants), each metric as :func:`spread` (``{"mean", "std", "per_seed"}``, one
    value per run in the mapping's order)."""
    reports = list(per_run.values())
    return {
        "methods": _merge([r["methods"] for r in reports]),
        "per_condition": _merge([r["per_condition"] for r in reports]),
    }


def format_spread(entry: Mapping | None, scale: float = 1.0) -> str:
    """``0.912 ± 0.013`` (or ``–`` for a missing entry)."""
    if entry is None:
        return "–"
    return f"{scale * entry['mean']:.3f} ± {scale * entry['std']:.3f}"
