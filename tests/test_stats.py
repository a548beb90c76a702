"""Statistics of returns over seeds, pinned by hand-computed values."""

import math

import numpy as np
import pytest

from mdcsan.analysis.stats import (
    final_returns,
    group_columns,
    improvement_ci,
    iqm,
    iqm_bootstrap_ci,
    max_of_seed_average,
    pooled_iqm,
    pooled_iqm_ci,
    probability_of_improvement,
    score_profile,
    score_profile_ci,
    seed_average,
    smooth,
    stratified_bootstrap_ci,
)

# Three seeds with different evaluation steps and a missing value:
#   seed 0: steps 10, 20, 30 -> 1, 3, 5
#   seed 1: steps 10, 20     -> 3, NaN    (evaluation at 20 missing)
#   seed 2: steps 10..40     -> 2, 4, 6, 100   (ran longer than the others)
SEEDS = [0, 0, 0, 1, 1, 2, 2, 2, 2]
STEPS = [10, 20, 30, 10, 20, 10, 20, 30, 40]
RETURNS = [1.0, 3.0, 5.0, 3.0, math.nan, 2.0, 4.0, 6.0, 100.0]


def records(task="Hopper-v5", config="mdc-san"):
    return [{"task": task, "config": config, "seed": s, "step": t, "return_mean": r}
            for s, t, r in zip(SEEDS, STEPS, RETURNS, strict=True)]


@pytest.mark.parametrize("values, expected", [
    ([1, 2, 3, 4], 2.5),                  # n=4: one cut each side -> mean(2, 3)
    (list(range(10)), 4.5),               # n=10: two cut each side -> mean(2..7)
    ([100, 1, 2, 3, 4], 3.0),             # the outlier is cut: mean(2, 3, 4)
    ([1, 2, 10], 13 / 3),                 # n<4: nothing is cut
    ([1, math.nan, 2, 3, 4], 2.5),        # NaN dropped first
    ([7.0], 7.0),
])
def test_iqm_known_values(values, expected):
    assert iqm(values) == pytest.approx(expected)


def test_iqm_has_scipy_trim_mean_semantics():
    from scipy.stats import trim_mean

    rng = np.random.default_rng(0)
    for n in range(1, 23):
        x = rng.normal(size=n) * 10.0 ** rng.integers(0, 4)
        assert iqm(x) == pytest.approx(trim_mean(x, 0.25), rel=1e-12)


def test_iqm_of_nothing_is_nan():
    assert math.isnan(iqm([]))
    assert math.isnan(iqm([math.nan]))


def test_bootstrap_ci_contains_iqm_and_is_deterministic():
    x = np.random.default_rng(1).normal(1000.0, 100.0, size=10)
    low, high = iqm_bootstrap_ci(x, n_boot=2000, seed=3)
    assert low < iqm(x) < high
    assert 10.0 < high - low < 300.0
    assert (low, high) == iqm_bootstrap_ci(x, n_boot=2000, seed=3)
    assert (low, high) != iqm_bootstrap_ci(x, n_boot=2000, seed=4)
    narrow = iqm_bootstrap_ci(x, n_boot=2000, confidence=0.5, seed=3)
    assert low < narrow[0] < narrow[1] < high


def test_bootstrap_ci_of_two_values_is_their_range():
    # resampled means of {60, 80} are 60, 70 or 80 with probabilities 1/4, 1/2, 1/4
    assert iqm_bootstrap_ci([60.0, 80.0], n_boot=5000, seed=0) == (60.0, 80.0)


def test_bootstrap_ci_degenerate_inputs():
    assert iqm_bootstrap_ci([5.0, math.nan]) == (5.0, 5.0)
    assert all(math.isnan(v) for v in iqm_bootstrap_ci([]))
    with pytest.raises(ValueError):
        iqm_bootstrap_ci([1.0, 2.0], n_boot=0)
    with pytest.raises(ValueError):
        iqm_bootstrap_ci([1.0, 2.0], confidence=1.0)


def test_seed_average_over_the_seeds_present_at_each_step():
    avg = seed_average(SEEDS, STEPS, RETURNS)
    np.testing.assert_array_equal(avg.steps, [10, 20, 30, 40])
    np.testing.assert_allclose(avg.mean, [2.0, 3.5, 5.5, 100.0])
    np.testing.assert_array_equal(avg.n_seeds, [3, 2, 2, 1])
    np.testing.assert_allclose(avg.std, [np.std([1, 3, 2]), 0.5, 0.5, 0.0])


def test_seed_average_rejects_duplicate_evaluations():
    with pytest.raises(ValueError, match="seed 0 .* step 10"):
        seed_average([0, 0], [10, 10], [1.0, 2.0])


def test_max_of_seed_average_hand_computed():
    (row,) = max_of_seed_average(records())
    assert row == {"task": "Hopper-v5", "config": "mdc-san", "max_return": 100.0, "step": 40, "n_seeds": 1,
                   "n_seeds_total": 3}
    (row,) = max_of_seed_average(records(), min_seeds=2)
    assert (row["max_return"], row["step"], row["n_seeds"]) == (5.5, 30, 2)
    (row,) = max_of_seed_average(records(), min_seeds=4)
    assert math.isnan(row["max_return"]) and row["step"] is None and row["n_seeds"] == 0


def test_max_of_seed_average_per_group_and_earliest_tie():
    recs = records() + records(config="dan") + [
        {"task": "Walker2d-v5", "config": "dan", "seed": 0, "step": 10, "return_mean": 7.0},
        {"task": "Walker2d-v5", "config": "dan", "seed": 0, "step": 20, "return_mean": 7.0},
        {"task": "Walker2d-v5", "config": "dan", "seed": 0, "step": 30, "return_mean": 6.0},
    ]
    rows = max_of_seed_average(recs)
    assert [(r["task"], r["config"]) for r in rows] == [("Hopper-v5", "mdc-san"), ("Hopper-v5", "dan"),
                                                       ("Walker2d-v5", "dan")]
    assert rows[1]["max_return"] == 100.0
    assert (rows[2]["max_return"], rows[2]["step"]) == (7.0, 10)


def test_final_return_is_at_each_seeds_last_evaluation_with_a_value():
    assert final_returns(SEEDS, STEPS, RETURNS) == {0: (30, 5.0), 1: (10, 3.0), 2: (40, 100.0)}
    assert final_returns([0, 0], [10, 20], [math.nan, math.nan]) == {}


def test_group_columns_keeps_record_order():
    groups = group_columns(records() + records(config="dan"), ("config",), ("seed", "step"))
    assert list(groups) == [("mdc-san",), ("dan",)]
    np.testing.assert_array_equal(groups[("dan",)]["step"], STEPS)


def test_smooth_centred_with_shrinking_ends():
    """Near an end the window keeps only the points it has on both sides alike: an end point is its
    own average, the next one averages one neighbour each side."""
    y = [1.0, 2.0, 3.0, 4.0, 5.0]
    np.testing.assert_allclose(smooth(y, 1), y)
    np.testing.assert_allclose(smooth(y, 3), [1.0, 2.0, 3.0, 4.0, 5.0])
    np.testing.assert_allclose(smooth(y, 2), [1.5, 2.5, 3.5, 4.5, 5.0])
    np.testing.assert_allclose(smooth([2.0, 8.0, 5.0, 3.0, 1.0, 7.0], 5),
                               [2.0, 5.0, 19 / 5, 24 / 5, 11 / 3, 7.0])
    # a learning curve whose first evaluation (the random policy standing still) is far above the
    # next: the window at the first point does not pull it down
    np.testing.assert_allclose(smooth([937.0, 25.0, 51.0, 84.0, 113.0], 5)[:2], [937.0, (937 + 25 + 51) / 3])
    np.testing.assert_allclose(smooth([1.0, math.nan, 3.0], 3), [1.0, 2.0, 3.0])
    assert math.isnan(smooth([math.nan, math.nan], 1)[0])
    with pytest.raises(ValueError):
        smooth(y, 0)


def test_probability_of_improvement_counts_pairs_and_half_ties():
    # pairs of x = 1, 2, 3 with y = 2, 2: 1 loses both, 2 ties both (1/2 each), 3 wins both -> 3/6
    assert probability_of_improvement([1.0, 2.0, 3.0], [2.0, 2.0]) == 0.5
    assert probability_of_improvement([5.0, 6.0], [1.0, math.nan]) == 1.0
    assert probability_of_improvement([1.0], [5.0, 6.0]) == 0.0
    assert math.isnan(probability_of_improvement([], [1.0]))
    # the Mann-Whitney U statistic over the number of pairs
    from scipy.stats import mannwhitneyu

    x, y = np.random.default_rng(0).normal(size=7), np.random.default_rng(1).normal(size=5)
    assert probability_of_improvement(x, y) == pytest.approx(mannwhitneyu(x, y).statistic / 35)


def test_improvement_interval_by_hand():
    # x resamples to (1, 1), (1, 3), (3, 3) and y to (2, 2), (2, 4), (4, 4): P(X > Y) runs from 0
    # (x = 1, 1) to 1 (x = 3, 3 against y = 2, 2), each with probability 1/16 > 2.5%
    assert improvement_ci([1.0, 3.0], [2.0, 4.0], n_boot=5000) == (0.0, 1.0)
    # one run of y is never resampled: x = 1, 1 gives 0, x = 3, 3 gives 1, each with probability 1/4
    assert improvement_ci([1.0, 3.0], [2.0], n_boot=5000) == (0.0, 1.0)
    assert improvement_ci([4.0], [2.0]) == (1.0, 1.0)
    assert all(math.isnan(v) for v in improvement_ci([], [2.0, 3.0]))


def test_the_pooled_iqm_resamples_each_task_on_its_own():
    """Tasks A = (0, 10) and B = (4, 6): four pooled values, one cut from each end. Resampled within
    each task, the lowest IQM is that of A = (0, 0), B = (4, 4), i.e. mean(0, 4) = 2, and the highest
    that of A = (10, 10), B = (6, 6), i.e. 8, each with probability 1/16; resampling the four values
    together would reach 0 and 10."""
    assert pooled_iqm([[0.0, 10.0], [4.0, 6.0]]) == 5.0
    assert pooled_iqm_ci([[0.0, 10.0], [4.0, 6.0]], n_boot=5000, seed=1) == (2.0, 8.0)
    assert iqm_bootstrap_ci([0.0, 10.0, 4.0, 6.0], n_boot=5000, seed=1) == (0.0, 10.0)
    low, high = pooled_iqm_ci([[0.0, 10.0], [4.0, 6.0]], n_boot=5000, confidence=0.5, seed=1)
    assert 2.0 <= low < 5.0 < high <= 8.0


def test_score_profile_and_its_band_by_hand():
    # task A scores 0.5 and 1.5, task B 1.0 and 2.0: above 1.0 are 1 of A's 2 and 1 of B's 2 (1.0 is
    # not above itself), above 1.5 none of A's and 1 of B's
    samples = [[0.5, 1.5], [1.0, 2.0]]
    np.testing.assert_allclose(score_profile(samples, [0.0, 1.0, 1.5, 2.0]), [1.0, 0.5, 0.25, 0.0])
    low, high = score_profile_ci(samples, [0.0, 1.0, 1.5], n_boot=5000)
    # above 1.0: A resampled to (0.5, 0.5) and B to (1.0, 1.0) give 0, A (1.5, 1.5) and B (2.0, 2.0) give 1
    np.testing.assert_allclose(low, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(high, [1.0, 1.0, 0.5])


def test_stratified_bootstrap_is_deterministic_and_checks_its_arguments():
    samples = [np.random.default_rng(2).normal(size=6), np.random.default_rng(3).normal(size=4)]
    assert pooled_iqm_ci(samples, n_boot=500, seed=7) == pooled_iqm_ci(samples, n_boot=500, seed=7)
    assert pooled_iqm_ci(samples, n_boot=500, seed=7) != pooled_iqm_ci(samples, n_boot=500, seed=8)
    with pytest.raises(ValueError):
        stratified_bootstrap_ci(samples, np.mean, n_boot=0)
    with pytest.raises(ValueError):
        stratified_bootstrap_ci(samples, np.mean, confidence=0.0)
