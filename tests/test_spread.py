"""Spread over seeds and the paired bootstrap interval of a gain, against hand computations."""

import numpy as np
import pytest

from semloc.reporting.spread import aggregate_summaries, paired_bootstrap_ci, spread


def test_spread_is_mean_sample_std_and_the_values():
    entry = spread([0.8, 0.9, 1.0])
    assert entry == {"mean": 0.9, "std": 0.1, "per_seed": [0.8, 0.9, 1.0]}
    assert spread([0.5])["std"] == 0.0


def test_identical_methods_have_a_zero_interval():
    a = np.array([1, 0, 1, 1, 0], dtype=bool)
    assert paired_bootstrap_ci([a], [a.copy()]) == (0.0, 0.0)


def test_a_method_right_on_every_query_the_other_misses_gains_100_points():
    wins, base = np.ones(40, dtype=bool), np.zeros(40, dtype=bool)
    assert paired_bootstrap_ci([wins], [base]) == (100.0, 100.0)


def test_the_interval_holds_the_observed_gain_and_shrinks_with_more_queries():
    base = np.tile([True, True, True, False, False], 40)  # 200 queries, 60 % right
    wins = base.copy()
    wins[3::10] = True  # 20 of them flip to right: +10 points
    observed = 100.0 * (wins.mean() - base.mean())
    low, high = paired_bootstrap_ci([wins], [base])
    assert low <= observed <= high and low > 0.0  # a real gain: the interval excludes 0
    # the same effect (2 of 20 flip) on 10x fewer queries is known less sharply
    small_low, small_high = paired_bootstrap_ci([wins[:20]], [base[:20]])
    assert wins[:20].sum() - base[:20].sum() == 2
    assert small_high - small_low > high - low


def test_strata_are_averaged_seed_by_seed():
    # seed 0: +100 points on 10 queries; seed 1: 0 points on 30 queries -> mean gain 50
    wins = [np.ones(10, dtype=bool), np.zeros(30, dtype=bool)]
    base = [np.zeros(10, dtype=bool), np.zeros(30, dtype=bool)]
    assert paired_bootstrap_ci(wins, base) == (50.0, 50.0)
    with pytest.raises(ValueError):
        paired_bootstrap_ci([], [])


def test_aggregate_keeps_the_schema_and_drops_what_a_seed_lacks():
    reports = {
        0: {
            "methods": {"a": {"recall@n": {"1": 0.5}}, "b": {"recall@n": {"1": 0.1}}},
            "per_condition": {},
        },
        1: {"methods": {"a": {"recall@n": {"1": 0.7}}}, "per_condition": {}},
    }
    merged = aggregate_summaries(reports)
    assert merged["methods"]["a"]["recall@n"]["1"]["mean"] == pytest.approx(0.6)
    assert merged["methods"]["a"]["recall@n"]["1"]["per_seed"] == [0.5, 0.7]
    assert "b" not in merged["methods"]
