"""Statistics of returns over seeds, pinned by hand-computed values."""

import math

import numpy as np
import pytest

from mdcsan.analysis.stats import (
    final_returns,
    group_columns,
    iqm,
    iqm_bootstrap_ci,
    max_of_seed_average,
    seed_average,
    smooth,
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
    y = [1.0, 2.0, 3.0, 4.0, 5.0]
    np.testing.assert_allclose(smooth(y, 1), y)
    np.testing.assert_allclose(smooth(y, 3), [1.5, 2.0, 3.0, 4.0, 4.5])
    np.testing.assert_allclose(smooth(y, 2), [1.5, 2.5, 3.5, 4.5, 5.0])
    np.testing.assert_allclose(smooth(y, 100), [3.0] * 5)
    np.testing.assert_allclose(smooth([1.0, math.nan, 3.0], 3), [1.0, 2.0, 3.0])
    assert math.isnan(smooth([math.nan, math.nan], 1)[0])
    with pytest.raises(ValueError):
        smooth(y, 0)
