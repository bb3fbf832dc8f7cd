"""Tests for ehsa_jax.diagnostics.selection: the Coble & Hines metrics on series of known value,
correlation, sensitivity and SNR against closed forms and references, the ranking, and the guard
on what the PHM system may see."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from ehsa_jax import features as F
from ehsa_jax import io
from ehsa_jax.diagnostics import selection as SEL
from ehsa_jax.diagnostics.denoise import snr_db
from ehsa_jax.fleet.dataset import X_S_VARS, A_VARS, pct_vars


def ones(u, t):
    return np.ones((u, t), bool)


def with_gaps(x, valid, garbage=1e6):
    """Insert invalid columns of garbage between the points: the metrics must ignore them."""
    u, t = x.shape
    xg = np.full((u, 2 * t), garbage)
    vg = np.zeros((u, 2 * t), bool)
    xg[:, 1::2] = x
    vg[:, 1::2] = valid
    return xg, vg


# ------------------------------------------------------------------------------------------------
# monotonicity


def test_monotonicity_known_values():
    x = np.array([[0.0, 1.0, 0.0, 1.0, 2.0],  # +,-,+,+ → |3-1|/4
                  [5.0, 4.0, 3.0, 2.0, 1.0]])  # strictly decreasing → 1
    assert float(SEL.monotonicity(x, ones(2, 5))) == pytest.approx((0.5 + 1.0) / 2, abs=1e-15)
    xg, vg = with_gaps(x, ones(2, 5))
    assert float(SEL.monotonicity(xg, vg)) == pytest.approx(0.75, abs=1e-15)
    # a unit cut short: its diffs over its own 3 points (+,-) → 0; the other unit 1
    v = ones(2, 5)
    v[0, 3:] = False
    assert float(SEL.monotonicity(x, v)) == pytest.approx(0.5, abs=1e-15)


def test_monotone_series_scores_one():
    t = np.linspace(0.0, 1.0, 40)
    x = np.stack([np.exp(3 * t), -t**2, 2 + np.sqrt(t)])
    v = ones(3, 40)
    v[1, 25:] = False
    assert float(SEL.monotonicity(x, v)) == 1.0
    assert float(SEL.monotonicity_spearman(x, v)) == pytest.approx(1.0, abs=1e-12)


def test_monotonicity_of_noise_matches_eulerian_law(getkey):
    # For i.i.d. continuous noise the ascents A of n points have var (n+1)/12 (Eulerian numbers), so
    # S = A - D has var (n+1)/3 and E|S| = sqrt(2 var/π) (normal limit); M = mean |S|/(n-1).
    u, n = 40, 500
    x = np.asarray(jax.random.normal(getkey(), (u, n), jnp.float64))
    m = float(SEL.monotonicity(x, ones(u, n)))
    var = (n + 1) / 3
    mean_abs = math.sqrt(2 * var / math.pi)
    sd_abs = math.sqrt(var * (1 - 2 / math.pi))
    expect, tol = mean_abs / (n - 1), 5 * sd_abs / (n - 1) / math.sqrt(u)
    assert abs(m - expect) < tol, (m, expect, tol)
    assert m < 0.05
    # Spearman variant: ρ_s ≈ N(0, 1/(n-1)), E|ρ| = sqrt(2/(π(n-1)))
    ms = float(SEL.monotonicity_spearman(x, ones(u, n)))
    e_s = math.sqrt(2 / (math.pi * (n - 1)))
    sd_s = math.sqrt((1 - 2 / math.pi) / (n - 1))
    assert abs(ms - e_s) < 5 * sd_s / math.sqrt(u), (ms, e_s)


def test_monotonicity_spearman_matches_scipy(getkey):
    x = np.round(np.asarray(jax.random.normal(getkey(), (3, 30), jnp.float64)), 1)  # ties
    x = x + np.linspace(0, 2, 30)[None, :]
    ref = np.mean([abs(scipy.stats.spearmanr(r, np.arange(30)).statistic) for r in x])
    assert float(SEL.monotonicity_spearman(x, ones(3, 30))) == pytest.approx(ref, abs=1e-12)


# ------------------------------------------------------------------------------------------------
# prognosability, trendability, fitness


def test_prognosability_known_values():
    t = np.linspace(0, 1, 20)
    # different starts, paths and lengths, identical failure value → 1
    x = np.stack([3 * t, 1 + 2 * t**2, -1 + 4 * np.sqrt(t)])
    v = ones(3, 20)
    v[2, 12:] = False
    x[2, 11] = 3.0
    assert float(SEL.prognosability(x, v)) == pytest.approx(1.0, abs=1e-15)
    # failure values 1 and 3 (std 1), starts 0 (mean range 2) → exp(-1/2)
    y = np.stack([t, 3 * t])
    assert float(SEL.prognosability(y, ones(2, 20))) == pytest.approx(math.exp(-0.5), abs=1e-14)
    # ends = 2: means of the first and last 2 points
    z = np.array([[0.0, 0.0, 0.5, 1.0, 1.0], [0.0, 0.0, 1.0, 3.0, 3.0]])
    assert float(SEL.prognosability(z, ones(2, 5), ends=2)) == pytest.approx(math.exp(-0.5), abs=1e-14)
    # a feature that does not move scores 0
    assert float(SEL.prognosability(np.ones((2, 5)), ones(2, 5))) == 0.0


def test_trendability_identical_shapes_score_one():
    n = 30
    lf = np.linspace(0, 1, n)
    g = np.exp(2 * lf)
    x = np.stack([1 + g, 5 - 3 * g, 0.2 * g])  # same shape, affine changes, sign flip: |corr| = 1
    assert float(SEL.trendability(x, ones(3, n))) == pytest.approx(1.0, abs=1e-12)
    # linear shape with different lives (valid points) and gaps: still 1
    x = np.stack([lf, 2 + 3 * lf, -lf])
    v = ones(3, n)
    v[1, 20:] = False
    x[1, :20] = 2 + 3 * np.linspace(0, 1, 20)
    xg, vg = with_gaps(x, v)
    assert float(SEL.trendability(xg, vg)) == pytest.approx(1.0, abs=1e-12)
    # ages given: linear in age on an uneven clock
    age = np.sort(np.random.default_rng(3).uniform(0, 10, (2, n)), axis=1)
    assert float(SEL.trendability(age**1.0 * 2, ones(2, n), time=age)) == pytest.approx(1.0, abs=1e-12)


def test_trendability_known_value_and_noise():
    lf = np.linspace(0, 1, 50)
    a, b = lf, lf**2  # corr of t and t² on a uniform grid of [0, 1]: √15/4 in the continuum
    r = float(np.corrcoef(a, b)[0, 1])
    assert float(SEL.trendability(np.stack([a, b, a]), ones(3, 50), n_grid=50)) == pytest.approx(r, abs=1e-12)
    # an opposite trend correlates -1: trendability is about the shape, |corr|
    assert float(SEL.trendability(np.stack([a, 1 - a]), ones(2, 50))) == pytest.approx(1.0, abs=1e-12)
    # a constant unit has no trend: 0
    assert float(SEL.trendability(np.stack([a, np.ones(50)]), ones(2, 50))) == 0.0


def test_fitness_weighted_mean_and_errors():
    m = {"monotonicity": 1.0, "prognosability": 0.5, "trendability": 0.0}
    assert float(SEL.fitness(m)) == pytest.approx(0.5)
    assert float(SEL.fitness(m, {"monotonicity": 3.0, "trendability": 1.0})) == pytest.approx(0.75)
    with pytest.raises(ValueError, match="unknown metric"):
        SEL.fitness(m, {"monotony": 1.0})
    with pytest.raises(ValueError, match="not all 0"):
        SEL.fitness(m, {"monotonicity": 0.0})


# ------------------------------------------------------------------------------------------------
# fault size, sensitivity, SNR


def test_fault_correlation_against_scipy(getkey):
    s = np.tile(np.linspace(0, 100, 25), (4, 1))
    x = np.exp(s / 30) + 0.5 * np.asarray(jax.random.normal(getkey(), (4, 25), jnp.float64))
    x = np.round(x, 0)  # ties
    v = ones(4, 25)
    v[1, 15:] = False
    r, rho = SEL.fault_correlation(x, s, v)
    assert float(r) == pytest.approx(scipy.stats.pearsonr(x[v], s[v]).statistic, abs=1e-12)
    assert float(rho) == pytest.approx(scipy.stats.spearmanr(x[v], s[v]).statistic, abs=1e-12)
    r, rho = SEL.fault_correlation(np.exp(s / 30), s, v)  # monotone, nonlinear
    assert float(rho) == pytest.approx(1.0, abs=1e-14) and float(r) < 0.99


def test_sensitivity_recovers_linear_law():
    k = 0.37  # % change of the feature per % of critical size
    t = 40
    s = np.zeros((4, t))
    s[0] = np.linspace(0, 100, t)
    s[1, 10:] = np.linspace(5, 80, t - 10)  # healthy, then growing
    s[2] = np.linspace(0, 60, t) ** 1.5 / 60**0.5
    a = np.array([2.0e-3, -1.5e-3, 7.0, 3.3])  # healthy values (sign and units of each unit)
    x = a[:, None] * (1 + k * s / 100)
    v = ones(4, t)
    v[2, 30:] = False  # unit 3 (index 3) never degrades: left out
    sens, slope = SEL.sensitivity(x, s, v)
    assert abs(float(sens) - k) < 1e-9
    assert float(slope) == pytest.approx(np.mean(a[:3] * k / 100), rel=1e-9)
    assert math.isnan(float(SEL.sensitivity(x[3:], s[3:], v[3:])[0]))  # healthy only


def test_snr_matches_snr_db(getkey):
    n = 80
    y = np.linspace(0, 3, n) ** 2 + np.asarray(jax.random.normal(getkey(), (n,), jnp.float64))
    ref = float(snr_db(jnp.asarray(y)))
    assert float(SEL.snr(y[None], ones(1, n))) == pytest.approx(ref, abs=1e-10)
    # masked: garbage between the points, and a second unit cut short
    y2 = y[::-1].copy()
    x = np.stack([y, y2])
    v = ones(2, n)
    v[1, 50:] = False
    ref2 = float(snr_db(jnp.asarray(y2[:50])))
    xg, vg = with_gaps(x, v)
    assert float(SEL.snr(xg, vg)) == pytest.approx((ref + ref2) / 2, abs=1e-10)


# ------------------------------------------------------------------------------------------------
# ranking


def test_rank_puts_trending_feature_above_noise(getkey):
    u, t = 6, 80
    lf = np.linspace(0, 1, t)
    s = 100 * np.tile(lf**1.5, (u, 1))
    noise = 0.01 * np.asarray(jax.random.normal(getkey(), (u, t), jnp.float64))
    feats = {
        "i_std_a": np.asarray(jax.random.normal(getkey(), (u, t), jnp.float64)),
        "gain_m_a": 1e-3 * (1 - 0.3 * s / 100) + 1e-5 * noise,
        "nb_i_a_1": 0.01 * np.asarray(jax.random.normal(getkey(), (u, t), jnp.float64)) + 1e-3 * s / 100,
    }
    table = SEL.rank_features(feats, {"crack": s, "demag": s[::-1]}, ones(u, t))
    assert [r["fault"] for r in table] == ["crack"] * 3 + ["demag"] * 3
    crack = [r for r in table if r["fault"] == "crack"]
    assert [r["feature"] for r in crack][0] == "gain_m_a" and crack[-1]["feature"] == "i_std_a"
    assert [r["rank"] for r in crack] == [1, 2, 3]
    assert crack[0]["fitness"] > 0.9 > 0.5 > crack[-1]["fitness"]
    assert crack[0]["sensitivity_pct_per_pct"] == pytest.approx(-0.3, abs=1e-3)
    assert set(SEL.METRIC_NAMES) <= set(crack[0])
    with pytest.raises(ValueError, match="ffr_rms_n"):
        SEL.rank_features({"ffr_rms_n": feats["gain_m_a"]}, s, ones(u, t))
    assert SEL.rank_features({"ffr_rms_n": feats["gain_m_a"]}, s, ones(u, t), measured_only=False)[0]["rank"] == 1


def test_rank_features_pads_and_batches_without_changing_a_metric():
    """The table's metrics, computed for every feature in one call on units and points padded to
    powers of two, equal each feature's `feature_metrics` on its own (U, T) data to round-off, and
    a feature that the PHM system may not measure or a shape mismatch is refused."""
    rng = np.random.default_rng(3)
    u, t = 5, 37  # neither a power of two
    s = 100 * np.tile(np.linspace(0, 1, t) ** 1.3, (u, 1)) * rng.uniform(0.8, 1.2, (u, 1))
    v = ones(u, t)
    for k in range(u):
        v[k, t - 2 * k:] = False
    feats = {"gain_m_a": 1e-3 * (1 - 0.2 * s / 100) + 1e-6 * rng.normal(size=(u, t)),
             "i_std_a": rng.normal(size=(u, t)).cumsum(1), "nb_i_a_1": rng.normal(size=(u, t))}
    table = SEL.rank_features(feats, s, v)
    for r in table:
        m = SEL.feature_metrics(feats[r["feature"]], s, v)
        for k in SEL.METRIC_NAMES:
            assert r[k] == pytest.approx(float(m[k]), rel=1e-12, abs=1e-15, nan_ok=True), (r["feature"], k)
        assert r["fitness"] == pytest.approx(float(SEL.fitness(m)), rel=1e-12)
    with pytest.raises(ValueError, match="share one"):
        SEL.rank_features({"gain_m_a": feats["gain_m_a"][:, :-1]}, s, v)


def test_jit_matches_eager_and_bad_input():
    x = np.cumsum(np.random.default_rng(1).normal(size=(5, 40)), axis=1)
    v = ones(5, 40)
    v[2, 30:] = False
    for f in (SEL.monotonicity, SEL.trendability, SEL.prognosability):
        assert float(jax.jit(f)(x, v)) == pytest.approx(float(f(x, v)), abs=1e-14)
    with pytest.raises(ValueError, match="shape"):
        SEL.monotonicity(x, v[:, :10])
    with pytest.raises(ValueError, match="boolean"):
        SEL.monotonicity(x, v.astype(float))
    with pytest.raises(Exception, match="non-finite"):
        SEL.monotonicity(np.where(v, x, np.nan) * np.where(np.arange(40) == 3, np.nan, 1.0), v)


# ------------------------------------------------------------------------------------------------
# what the PHM system may see

REFUSED = (
    ("t_fluid_k", "p_supply_pa", "p_return_pa", "k_load_n_m", "f_dist_n", "rul_fh", "hs", "health", "censored")
    + F.VIRTUAL_FEATURES + io.T_VARS + pct_vars()
)


@pytest.mark.parametrize("name", REFUSED + ("crack_pct_1", "ffr_rms_n_2", "made_up_col"))
def test_guard_refuses_by_name(name):
    with pytest.raises(ValueError, match=name):
        SEL.check_measurable(["gain_m_a", name, "mach"])


def test_guard_accepts_every_measured_column():
    measured = X_S_VARS + ("alt_m", "mach", "qbar_pa", "tas_m_s", "t_amb_k", "phase") + tuple(
        a for a in A_VARS if a not in ("hs", "health", "censored"))
    assert SEL.check_measurable(list(measured)) == list(measured)
    suffixed = [f"{n}_{k}" for n in X_S_VARS for k in (1, 2)]
    assert SEL.check_measurable(suffixed) == suffixed
    assert SEL.measurable_columns(["gain_m_a_1", "t_fluid_k", "mach"]) == ["gain_m_a_1", "mach"]
    # every column of W is decided one way or the other
    for w in io.W_VARS:
        assert (w in SEL.MEASURABLE) != (w in SEL.UNMEASURABLE), w
