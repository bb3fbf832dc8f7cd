"""The statistics of the scores: Poisson bounds, bootstrap intervals and paired differences."""

import math

import numpy as np
import pytest

from ehsa_jax.phm.scores import bootstrap_interval, paired_differences, poisson_upper


@pytest.mark.parametrize("events, exact", [(0, -math.log(0.05)), (1, 4.7439), (5, 10.5130), (40, 52.0694)])
def test_poisson_upper_bound_is_the_exact_one_sided_bound(events, exact):
    # the exact (Garwood) bound is chi2.ppf(0.95, 2k + 2) / 2 (values from scipy.stats.chi2)
    assert poisson_upper(events, 1000.0) * 1000.0 == pytest.approx(exact, rel=2e-4)
    assert math.isnan(poisson_upper(0, 0.0))


def test_bootstrap_interval_covers_the_mean_at_about_its_level():
    rng = np.random.default_rng(3)
    hits = sum(lo <= 1.0 <= hi for lo, hi in (bootstrap_interval(rng.normal(1.0, 2.0, 40), n_boot=400, seed=k)
                                              for k in range(300)))
    # the percentile bootstrap of a mean of 40 normals covers ≈ 0.93-0.95; 300 trials give ±0.03
    assert 0.88 <= hits / 300 <= 0.98


def test_bootstrap_interval_resamples_within_strata():
    v = np.r_[np.full(10, 0.0), np.full(10, 10.0)] + np.random.default_rng(0).normal(0, 0.1, 20)
    strata = np.r_[np.zeros(10), np.ones(10)]
    lo_s, hi_s = bootstrap_interval(v, strata)
    lo, hi = bootstrap_interval(v)
    # the between-seed difference is not resampled within strata: the interval is the noise's alone
    assert hi_s - lo_s < 0.2 < 3.0 < hi - lo
    assert lo_s < v.mean() < hi_s
    assert all(math.isnan(x) for x in bootstrap_interval([1.0]))


def _rows(values: dict, statuses: dict | None = None):
    rows, strata = [], []
    for (p, seed, aircraft), ra in values.items():
        status = (statuses or {}).get((p, seed, aircraft), "scored")
        rows.append(dict(prognoser=p, mode="crack", campaign="crack", aircraft=aircraft, actuator=1, status=status,
                         ra_mean=ra, cra=ra - 0.1, ph_fh=100.0, crps_fh=20.0, coverage_50=0.5, coverage_90=0.9))
        strata.append(seed)
    return rows, strata


def test_paired_differences_see_a_shift_the_unpaired_intervals_hide():
    rng = np.random.default_rng(1)
    units = [(seed, a) for seed in (11, 12) for a in range(1, 7)]
    base = {u: rng.uniform(0.2, 0.9) for u in units}
    values = {("paper", *u): base[u] for u in units}
    values |= {("physics", *u): base[u] + 0.05 + rng.normal(0, 0.01) for u in units}
    rows, strata = _rows(values)
    d = paired_differences(rows, strata, ("paper", "physics"))["physics − paper"]["crack"]
    truth = np.mean([values[("physics", *u)] - base[u] for u in units])
    assert d["ra_mean"]["mean"] == pytest.approx(truth, abs=1e-12) and d["ra_mean"]["n_units"] == 12
    lo, hi = d["ra_mean"]["ci95"]
    assert 0.0 < lo < 0.05 < hi < 0.07
    a, b = (bootstrap_interval([values[(p, *u)] for u in units], [u[0] for u in units]) for p in ("paper", "physics"))
    assert a[1] > b[0]  # the unpaired intervals overlap
    assert d["coverage_90"]["mean"] == 0.0


def test_paired_differences_use_only_units_both_scored():
    units = [(11, a) for a in range(1, 5)]
    values = {(p, *u): 0.5 + 0.1 * (p == "physics") for p in ("paper", "physics") for u in units}
    rows, strata = _rows(values, {("paper", 11, 2): "not diagnosed", ("physics", 11, 3): "not diagnosed"})
    d = paired_differences(rows, strata, ("paper", "physics"))["physics − paper"]["crack"]
    assert d["ra_mean"]["n_units"] == 2 and d["ra_mean"]["mean"] == pytest.approx(0.1)
    assert paired_differences(rows, strata, ("paper",)) == {}
