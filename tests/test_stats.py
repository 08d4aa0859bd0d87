"""Paired comparison statistics (baselines.experiments.stats) on constructed cases with known
answers."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.experiments import stats


def test_constant_shift_gives_exact_difference_and_collapsed_ci():
    rng = np.random.default_rng(1)
    y = rng.normal(3.0, 2.0, size=40)
    d = 0.75
    est = stats.mean_difference(y + d, y, n_resamples=2000, seed=3)
    assert est.value == pytest.approx(d, abs=1e-12)
    assert est.ci_low == pytest.approx(d, abs=1e-12)
    assert est.ci_high == pytest.approx(d, abs=1e-12)
    assert est.n == 40


def test_symmetric_noise_ci_covers_zero_at_about_nominal_rate():
    # 300 independent data sets of paired differences with true mean 0. The percentile
    # bootstrap of the mean at n = 30 undercovers slightly (about 93-94 %); a broken interval
    # (e.g. the standard error instead of a quantile, or one resample) lands far outside.
    rng = np.random.default_rng(12345)
    trials, n = 300, 30
    covered = 0
    for t in range(trials):
        x = rng.normal(0.0, 1.0, size=n)
        y = rng.normal(0.0, 1.0, size=n)
        est = stats.mean_difference(x, y, n_resamples=1000, seed=t)
        covered += est.ci_low <= 0.0 <= est.ci_high
    rate = covered / trials
    assert 0.89 <= rate <= 0.985, rate


def test_ci_width_shrinks_with_more_episodes():
    rng = np.random.default_rng(7)
    small = stats.mean_difference(rng.normal(size=20), np.zeros(20), seed=0)
    large = stats.mean_difference(rng.normal(size=500), np.zeros(500), seed=0)
    assert (large.ci_high - large.ci_low) < 0.5 * (small.ci_high - small.ci_low)


def test_iqm_matches_hand_computation():
    # n = 8: drop floor(8/4) = 2 at each end of the sorted values 1..7, 100 -> mean(3, 4, 5, 6)
    x = np.array([100.0, 1.0, 7.0, 3.0, 2.0, 6.0, 4.0, 5.0])
    assert stats.iqm(x) == pytest.approx(4.5)
    # n = 10: drop floor(10/4) = 2 at each end -> mean of the sorted 3rd..8th values
    y = np.arange(10.0) ** 2  # 0 1 4 9 16 25 36 49 64 81
    assert stats.iqm(y) == pytest.approx(np.mean([4, 9, 16, 25, 36, 49]))
    # n < 4 drops nothing
    assert stats.iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)


def test_iqm_estimate_is_robust_to_outliers_and_brackets_itself():
    x = np.concatenate([np.full(18, 1.0), [1e6, -1e6]])
    est = stats.iqm_estimate(x, n_resamples=2000, seed=0)
    assert est.value == pytest.approx(1.0)
    assert est.ci_low <= est.value <= est.ci_high
    d = stats.iqm_difference(x + 2.0, x, n_resamples=500, seed=0)
    assert d.value == pytest.approx(2.0)


@pytest.mark.parametrize("paired", [True, False])
def test_probability_of_improvement_known_values(paired):
    x = np.arange(10.0, 20.0)
    y = np.arange(0.0, 10.0)
    hi = stats.probability_of_improvement(x, y, paired=paired, n_resamples=500, seed=0)
    assert hi.value == 1.0 and hi.ci_low == 1.0 and hi.ci_high == 1.0
    # lower is better: the larger sample never improves on the smaller one
    lo = stats.probability_of_improvement(
        x, y, higher_is_better=False, paired=paired, n_resamples=500, seed=0
    )
    assert lo.value == 0.0
    same = stats.probability_of_improvement(y, y, paired=paired, n_resamples=500, seed=0)
    assert same.value == 0.5


def test_probability_of_improvement_paired_counts_ties_half():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    y = np.array([0.0, 2.0, 5.0, 3.0])  # win, tie, loss, win -> (1 + 0.5 + 0 + 1) / 4
    est = stats.probability_of_improvement(x, y, n_resamples=500, seed=0)
    assert est.value == pytest.approx(0.625)
    # unpaired all-pairs definition: hand count over the 16 pairs
    wins = sum((a > b) + 0.5 * (a == b) for a in x for b in y)
    est_u = stats.probability_of_improvement(x, y, paired=False, n_resamples=200, seed=0)
    assert est_u.value == pytest.approx(wins / 16)


def test_success_rate_difference():
    x = np.array([True] * 9 + [False])
    y = np.array([True] * 6 + [False] * 4)
    est = stats.success_rate_difference(x, y, n_resamples=1000, seed=0)
    assert est.value == pytest.approx(0.3)
    assert est.ci_low <= 0.3 <= est.ci_high
    with pytest.raises(ValueError, match="x_success"):
        stats.success_rate_difference([0.5, 1.0], [1.0, 1.0])


def test_deterministic_under_seed_and_seed_matters():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=25), rng.normal(size=25)
    a = stats.mean_difference(x, y, seed=11)
    b = stats.mean_difference(x, y, seed=11)
    c = stats.mean_difference(x, y, seed=12)
    assert a == b
    assert (a.ci_low, a.ci_high) != (c.ci_low, c.ci_high)
    assert stats.probability_of_improvement(x, y, seed=5) == stats.probability_of_improvement(
        x, y, seed=5
    )


@pytest.mark.parametrize(
    ("x", "y", "name"),
    [
        ([1.0, 2.0], [1.0], "y"),
        ([], [], "x"),
        ([1.0, np.nan], [1.0, 2.0], "x"),
        ([1.0, 2.0], [1.0, np.inf], "y"),
        ([[1.0, 2.0]], [[1.0, 2.0]], "x"),
    ],
)
def test_bad_inputs_raise_naming_argument(x, y, name):
    for fn in (stats.mean_difference, stats.probability_of_improvement, stats.iqm_difference):
        with pytest.raises(ValueError, match=rf"^{name}:"):
            fn(x, y)


def test_bad_options_raise():
    with pytest.raises(ValueError, match="confidence"):
        stats.mean_difference([1.0], [1.0], confidence=1.5)
    with pytest.raises(ValueError, match="n_resamples"):
        stats.mean_difference([1.0], [1.0], n_resamples=0)
    with pytest.raises(ValueError, match="^x:"):
        stats.iqm([])


def _results():
    rng = np.random.default_rng(3)
    n = 30
    force = rng.uniform(5.0, 10.0, size=n)
    clearance = rng.uniform(0.1, 0.3, size=n)
    return {
        "tpik": {
            "success": np.ones(n, dtype=bool),
            "internal_force": force,
            "min_clearance": clearance,
        },
        "residual": {
            "success": np.ones(n, dtype=bool),
            "internal_force": force - 2.0,  # lower force: better
            "min_clearance": clearance - 0.05,  # lower clearance: worse
        },
    }


def test_compare_table_directions_and_verdicts():
    table = stats.compare_table(_results(), "tpik", n_resamples=1000, seed=0)
    lines = table.splitlines()
    assert lines[0].startswith("| metric | better | policy |")
    rows = {line.split("|")[1].strip(): line for line in lines[2:]}
    assert set(rows) == {"success", "internal_force", "min_clearance"}
    assert rows["internal_force"].rstrip().endswith("| better |")
    assert "| lower |" in rows["internal_force"]
    assert rows["min_clearance"].rstrip().endswith("| worse |")
    assert rows["success"].rstrip().endswith("| no difference |")
    assert "| — | — |" in rows["success"]  # no IQM for flags
    # P(improvement) of the uniformly lower force is 1 (lower is better)
    assert "| 1 [1, 1] |" in rows["internal_force"]


def test_compare_table_gives_no_verdict_on_one_pair():
    """One episode: the bootstrap CI is that pair's difference, which excluded zero for any
    difference at all (4e-14 N read "worse" in coop-env compare --episodes 1)."""
    res = {"tpik": {"internal_force": np.array([1.79])},
           "equal": {"internal_force": np.array([1.79 + 4e-14])}}
    table = stats.compare_table(res, "tpik", n_resamples=100, seed=0)
    assert table.splitlines()[2].rstrip().endswith("| too few episodes |")
    res = {p: {"internal_force": np.array([v, v])} for p, v in (("tpik", 1.0), ("equal", 2.0))}
    assert stats.compare_table(res, "tpik", n_resamples=100).rstrip().endswith("| worse |")


def test_compare_table_errors_and_nan_pairs():
    res = _results()
    with pytest.raises(ValueError, match="baseline"):
        stats.compare_table(res, "nope")
    res["tpik"]["mystery"] = np.zeros(30)
    res["residual"]["mystery"] = np.zeros(30)
    with pytest.raises(ValueError, match="directions.*mystery"):
        stats.compare_table(res, "tpik", n_resamples=10)
    res = _results()
    t = res["residual"]["internal_force"].copy()
    t[:5] = np.nan
    res["residual"]["time_to_goal"] = t
    res["tpik"]["time_to_goal"] = res["tpik"]["internal_force"]
    with pytest.raises(ValueError, match="time_to_goal"):
        stats.compare_table(res, "tpik", n_resamples=10)
    table = stats.compare_table(
        res, "tpik", metrics=["time_to_goal"], drop_nonfinite_pairs=True, n_resamples=10
    )
    assert "| time_to_goal | lower | residual | 25 |" in table
