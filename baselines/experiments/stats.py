"""Paired comparison statistics for per-episode metrics of two policies on the same seeds.

Every policy is evaluated on the same held-out scenario seeds, so episode ``i`` of policy X and
episode ``i`` of policy Y share a scenario: the natural unit is the *paired* difference
``x_i - y_i`` and every bootstrap here resamples episode indices once and applies them to both
arrays (a paired bootstrap), which keeps the scenario-to-scenario variation out of the interval.

Following Agarwal et al. 2021 ("Deep RL at the edge of the statistical precipice") we report
alongside the mean difference the interquartile mean (IQM) and the probability of improvement,
each with a percentile bootstrap confidence interval. The percentile interval is used (not BCa)
because the statistics include discontinuous ones (IQM of resampled order statistics, a
probability built from indicator functions) where BCa's jackknife acceleration estimate is
unreliable at the 50-episode sizes we use; with 10 000 resamples the percentile interval's
Monte-Carlo error is far below its sampling error.

All functions validate their inputs (1-D, non-empty, finite, equal lengths where paired) and raise
``ValueError`` naming the offending argument: nothing silently becomes NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: Direction of "better" for the metrics the evaluation writes; ``compare_table`` uses it when the
#: caller gives no direction for a metric.
DEFAULT_DIRECTIONS: dict[str, str] = {
    "success": "higher",
    "internal_force": "lower",
    "mean_internal_force": "lower",
    "max_internal_force": "lower",
    "time_to_goal": "lower",
    "tracking_error": "lower",
    "clearance": "higher",
    "min_clearance": "higher",
    "manipulability": "higher",
    "min_manipulability": "higher",
    "joint_limit_margin": "higher",
    "collision": "lower",
    "failure": "lower",
    "return": "higher",
}


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its percentile bootstrap confidence interval."""

    value: float
    ci_low: float
    ci_high: float
    confidence: float
    n: int

    def excludes(self, point: float = 0.0) -> bool:
        """True when ``point`` lies outside the confidence interval."""
        return point < self.ci_low or point > self.ci_high

    def format(self, digits: int = 3) -> str:
        """``value [low, high]`` with ``digits`` significant digits."""
        return f"{self.value:.{digits}g} [{self.ci_low:.{digits}g}, {self.ci_high:.{digits}g}]"


# ------------------------------------------------------------------------------------------------
# validation


def _as_sample(name: str, x: Sequence[float] | np.ndarray) -> np.ndarray:
    """Return ``x`` as a 1-D float64 array; raise ValueError naming ``name`` when unusable."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not convertible to a float array ({exc})") from exc
    if arr.ndim != 1:
        raise ValueError(
            f"{name}: expected a 1-D array of per-episode values, got shape {arr.shape}"
        )
    if arr.size == 0:
        raise ValueError(f"{name}: empty (no episodes)")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(
            f"{name}: {int(bad.sum())} non-finite value(s) (NaN/inf) at episode(s) "
            f"{np.flatnonzero(bad)[:10].tolist()}"
        )
    return arr


def _as_pair(x, y, names: tuple[str, str] = ("x", "y")) -> tuple[np.ndarray, np.ndarray]:
    a, b = _as_sample(names[0], x), _as_sample(names[1], y)
    if a.shape != b.shape:
        raise ValueError(
            f"{names[1]}: length {b.size} differs from {names[0]} length {a.size}; a paired "
            "comparison needs one value per shared seed"
        )
    return a, b


def _check_options(n_resamples: int, confidence: float) -> None:
    if int(n_resamples) != n_resamples or n_resamples < 1:
        raise ValueError(f"n_resamples: must be a positive integer, got {n_resamples!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: must lie in (0, 1), got {confidence!r}")


def _direction_sign(higher_is_better: bool) -> float:
    return 1.0 if higher_is_better else -1.0


# ------------------------------------------------------------------------------------------------
# statistics of one sample (vectorised over rows of a (B, n) array)


def _iqm_rows(samples: np.ndarray) -> np.ndarray:
    """Interquartile mean of each row: the mean after dropping floor(n/4) values at each end.

    Same convention as ``scipy.stats.trim_mean(x, 0.25)`` used by rliable (Agarwal et al. 2021).
    """
    n = samples.shape[-1]
    k = n // 4
    ordered = np.sort(samples, axis=-1)
    return ordered[..., k : n - k].mean(axis=-1)


def iqm(x: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean (Agarwal et al. 2021): mean of the middle 50 % of the values.

    ``floor(n / 4)`` values are dropped at each end (scipy's ``trim_mean(x, 0.25)``).
    """
    return float(_iqm_rows(_as_sample("x", x)))


def _percentile_ci(
    point: float, boot: np.ndarray, confidence: float, n: int
) -> Estimate:
    alpha = 1.0 - confidence
    lo, hi = np.quantile(boot, [alpha / 2.0, 1.0 - alpha / 2.0])
    # Resampled means of n identical values can differ from the point value in the last ulp;
    # keep the interval containing its own estimate.
    return Estimate(float(point), float(min(lo, point)), float(max(hi, point)), confidence, n)


def _resample_indices(n: int, n_resamples: int, seed: int | np.random.Generator) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, n, size=(int(n_resamples), n))


def bootstrap_ci(
    x: Sequence[float] | np.ndarray,
    statistic: Callable[[np.ndarray], np.ndarray] = lambda s: s.mean(axis=-1),
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Percentile bootstrap CI of a statistic of one sample.

    ``statistic`` maps a ``(..., n)`` array to its per-row statistic (vectorised), e.g.
    ``lambda s: s.mean(axis=-1)``.
    """
    _check_options(n_resamples, confidence)
    arr = _as_sample("x", x)
    idx = _resample_indices(arr.size, n_resamples, seed)
    return _percentile_ci(float(statistic(arr)), statistic(arr[idx]), confidence, arr.size)


def iqm_estimate(
    x: Sequence[float] | np.ndarray,
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """IQM of one policy's per-episode values with a percentile bootstrap CI over episodes."""
    return bootstrap_ci(x, _iqm_rows, n_resamples=n_resamples, confidence=confidence, seed=seed)


# ------------------------------------------------------------------------------------------------
# paired statistics of two samples


def paired_bootstrap(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    statistic: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Percentile bootstrap CI of ``statistic(x, y)`` resampling *episodes* (pairs) jointly.

    ``statistic`` maps two ``(..., n)`` arrays to per-row values (vectorised).
    """
    _check_options(n_resamples, confidence)
    a, b = _as_pair(x, y)
    idx = _resample_indices(a.size, n_resamples, seed)
    return _percentile_ci(float(statistic(a, b)), statistic(a[idx], b[idx]), confidence, a.size)


def mean_difference(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Mean paired difference ``mean(x_i - y_i)`` with a paired percentile bootstrap CI."""
    return paired_bootstrap(
        x,
        y,
        lambda a, b: (a - b).mean(axis=-1),
        n_resamples=n_resamples,
        confidence=confidence,
        seed=seed,
    )


def iqm_difference(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """``IQM(x) - IQM(y)`` with a paired bootstrap CI (the same episodes resampled for both)."""
    return paired_bootstrap(
        x,
        y,
        lambda a, b: _iqm_rows(a) - _iqm_rows(b),
        n_resamples=n_resamples,
        confidence=confidence,
        seed=seed,
    )


def _paired_improvement_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return ((a > b) + 0.5 * (a == b)).mean(axis=-1)


def _all_pairs_improvement_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Mann-Whitney U / (n m) with ties counting half: compare every x_i with every y_j.
    d = a[..., :, None] - b[..., None, :]
    return ((d > 0) + 0.5 * (d == 0)).mean(axis=(-2, -1))


def probability_of_improvement(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    *,
    higher_is_better: bool = True,
    paired: bool = True,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Probability that X is better than Y, ties counting half, with a bootstrap CI.

    Definitions (``better`` means larger when ``higher_is_better`` else smaller):

    - ``paired=True`` (default, for the same seeds): the per-scenario probability
      ``P = 1/n sum_i [1(x_i better than y_i) + 1/2 1(x_i == y_i)]``, i.e. how often X beats Y on
      the same scenario. The CI resamples episodes (pairs) jointly.
    - ``paired=False``: Agarwal et al. 2021's ``P(X > Y)``, the Mann-Whitney statistic over all
      ``n m`` pairs ``(x_i, y_j)``, ``U / (n m)``; the CI resamples x and y independently.

    Fully separated samples give 1 (or 0), identical samples give exactly 0.5 in both.
    """
    _check_options(n_resamples, confidence)
    sign = _direction_sign(higher_is_better)
    if paired:
        a, b = _as_pair(x, y)
        a, b = sign * a, sign * b
        idx = _resample_indices(a.size, n_resamples, seed)
        point = float(_paired_improvement_rows(a, b))
        boot = _paired_improvement_rows(a[idx], b[idx])
        return _percentile_ci(point, boot, confidence, a.size)
    a, b = sign * _as_sample("x", x), sign * _as_sample("y", y)
    rng = np.random.default_rng(seed)
    point = float(_all_pairs_improvement_rows(a, b))
    boot = np.empty(int(n_resamples))
    # Chunk so that the (B, n, m) comparison tensor stays small.
    chunk = max(1, 2_000_000 // (a.size * b.size))
    for start in range(0, int(n_resamples), chunk):
        stop = min(int(n_resamples), start + chunk)
        ia = rng.integers(0, a.size, size=(stop - start, a.size))
        ib = rng.integers(0, b.size, size=(stop - start, b.size))
        boot[start:stop] = _all_pairs_improvement_rows(a[ia], b[ib])
    return _percentile_ci(point, boot, confidence, min(a.size, b.size))


def _as_success(name: str, x) -> np.ndarray:
    arr = _as_sample(name, x)
    if not np.isin(arr, (0.0, 1.0)).all():
        raise ValueError(f"{name}: success flags must be booleans or 0/1")
    return arr


def success_rate_difference(
    x_success: Sequence[bool] | np.ndarray,
    y_success: Sequence[bool] | np.ndarray,
    *,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Paired difference of success rates ``rate(x) - rate(y)`` with a paired bootstrap CI."""
    a = _as_success("x_success", x_success)
    b = _as_success("y_success", y_success)
    if a.shape != b.shape:
        raise ValueError(
            f"y_success: length {b.size} differs from x_success length {a.size}; a paired "
            "comparison needs one value per shared seed"
        )
    return mean_difference(a, b, n_resamples=n_resamples, confidence=confidence, seed=seed)


# ------------------------------------------------------------------------------------------------
# markdown table


def _direction_of(metric: str, directions: Mapping[str, str] | None) -> str:
    direction = (directions or {}).get(metric, DEFAULT_DIRECTIONS.get(metric))
    if direction not in ("higher", "lower"):
        raise ValueError(
            f"directions: no direction ('higher' or 'lower' is better) for metric {metric!r}"
        )
    return direction


def _is_flag(values: np.ndarray) -> bool:
    return values.dtype == np.bool_


def compare_table(
    results: Mapping[str, Mapping[str, Sequence[float] | np.ndarray]],
    baseline: str,
    *,
    directions: Mapping[str, str] | None = None,
    metrics: Sequence[str] | None = None,
    drop_nonfinite_pairs: bool = False,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
    digits: int = 3,
) -> str:
    """Markdown table comparing every policy with ``baseline`` on paired per-episode metrics.

    ``results[policy][metric]`` is one value per episode, episode ``i`` being the same seed for
    every policy. Boolean arrays (e.g. ``success``) are treated as flags: rates are compared and
    IQM is not shown. ``directions[metric]`` is ``"higher"`` or ``"lower"`` (which is better);
    missing entries come from :data:`DEFAULT_DIRECTIONS`. Differences are ``policy - baseline``;
    the verdict column says ``better``/``worse`` only where the 95 % CI of the mean difference
    excludes zero, and ``too few episodes`` for a single pair (its CI has zero width). With
    ``drop_nonfinite_pairs`` a metric that is undefined in some episodes (a time to goal of a
    failed episode, NaN) is compared on the episodes where both policies have it, and the
    table's ``n`` column says how many; otherwise a NaN raises ValueError.
    """
    if baseline not in results:
        raise ValueError(f"baseline: {baseline!r} not among the policies {list(results)}")
    base = results[baseline]
    names = list(metrics) if metrics is not None else list(base)
    if not names:
        raise ValueError("metrics: nothing to compare (baseline has no metrics)")
    pct = f"{100 * confidence:g}%"
    header = (
        f"| metric | better | policy | n | policy mean | {baseline} mean | "
        f"Δ mean [{pct} CI] | IQM policy [{pct} CI] | IQM {baseline} | "
        f"P(improvement) [{pct} CI] | verdict |"
    )
    lines = [header, "|" + "---|" * 11]
    opts = dict(n_resamples=n_resamples, confidence=confidence, seed=seed)
    for metric in names:
        direction = _direction_of(metric, directions)
        higher = direction == "higher"
        for policy, per_metric in results.items():
            if policy == baseline:
                continue
            if metric not in per_metric:
                raise ValueError(f"results: policy {policy!r} has no metric {metric!r}")
            if metric not in base:
                raise ValueError(f"results: baseline {baseline!r} has no metric {metric!r}")
            xr, yr = np.asarray(per_metric[metric]), np.asarray(base[metric])
            flag = _is_flag(xr) and _is_flag(yr)
            x = xr.astype(np.float64)
            y = yr.astype(np.float64)
            if x.shape != y.shape:
                raise ValueError(
                    f"results: {policy!r} {metric!r} has {x.size} episodes, baseline {y.size}"
                )
            if drop_nonfinite_pairs:
                keep = np.isfinite(x) & np.isfinite(y)
                x, y = x[keep], y[keep]
            label = f"{policy} {metric}"
            try:
                diff = mean_difference(x, y, **opts)
                poi = probability_of_improvement(x, y, higher_is_better=higher, **opts)
                if flag:
                    iqm_x, iqm_y = "—", "—"
                else:
                    iqm_x = iqm_estimate(x, **opts).format(digits)
                    iqm_y = f"{iqm(y):.{digits}g}"
            except ValueError as exc:
                raise ValueError(f"results[{label!r}]: {exc}") from exc
            if x.size < 2:
                # one pair's bootstrap CI is that pair's difference: it "excludes zero" for
                # any difference at all, float noise included (coop-env compare --episodes 1)
                verdict = "too few episodes"
            elif diff.excludes(0.0):
                verdict = "better" if (diff.value > 0) == higher else "worse"
            else:
                verdict = "no difference"
            lines.append(
                f"| {metric} | {direction} | {policy} | {x.size} | {x.mean():.{digits}g} | "
                f"{y.mean():.{digits}g} | {diff.format(digits)} | {iqm_x} | {iqm_y} | "
                f"{poi.format(digits)} | {verdict} |"
            )
    return "\n".join(lines)
