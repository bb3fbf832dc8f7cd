"""Tests for ehsa_jax.diagnostics: detection (closed-form overlaps, band coverage, persistence, false
alarms, jit/vmap), de-noising (MED on a filtered impulse train, SNR gain) and the Bayesian-regularised
classifier (evidence rises, accuracy above chance, leave-one-group-out)."""

import math
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax.diagnostics import classifier as CLF
from ehsa_jax.diagnostics import denoise as DN
from ehsa_jax.diagnostics import detection as DET

PHI = NormalDist()


def normal_quantiles(n, mu=0.0, sigma=1.0):
    """n deterministic 'samples' of N(mu, sigma²): the quantiles at (i + 1/2)/n (no sampling noise)."""
    return np.array([mu + sigma * PHI.inv_cdf((i + 0.5) / n) for i in range(n)])


def ovl_normal(dmu, sigma):
    """Overlapping coefficient of N(0, σ²) and N(Δμ, σ²): 2Φ(−|Δμ|/(2σ))."""
    return 2.0 * PHI.cdf(-abs(dmu) / (2.0 * sigma))


# --------------------------------------------------------------------------------------------
# overlap and its closed form
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dmu", [0.5, 1.0, 2.0, 3.3, 5.0])
def test_overlap_matches_closed_form(dmu):
    ref = jnp.asarray(normal_quantiles(4000))
    sam = jnp.asarray(normal_quantiles(4000, mu=dmu))
    h = float(DET.silverman_bandwidth(ref))
    kde = float(DET.overlap_coefficient(ref, sam, grid_size=256))
    # a KDE of N(μ, σ²) data with bandwidth h is N(μ, σ² + h²): the closed form with σ_eff
    assert kde == pytest.approx(ovl_normal(dmu, math.sqrt(1.0 + h * h)), abs=2e-4)
    # and within the smoothing bias of the unsmoothed closed form
    assert abs(kde - ovl_normal(dmu, 1.0)) < 0.01
    hist = float(DET.overlap_coefficient(ref, sam, method="histogram", grid_size=256))
    assert hist == pytest.approx(ovl_normal(dmu, 1.0), abs=3e-3)


def test_overlap_identical_and_disjoint():
    ref = jnp.asarray(normal_quantiles(500))
    assert float(DET.overlap_coefficient(ref, ref)) == pytest.approx(1.0, abs=1e-3)
    assert float(DET.overlap_coefficient(ref, ref + 20.0)) < 1e-6
    assert float(DET.overlap_coefficient(ref, ref + 20.0, method="histogram")) == 0.0


def test_student_t_quantile_against_scipy():
    stats = pytest.importorskip("scipy.stats")
    for dof in (1, 2, 5, 10, 30, 99, 999):
        for p in (0.6, 0.9, 0.975, 0.995, 0.9995):
            assert DET.student_t_quantile(p, dof) == pytest.approx(stats.t.ppf(p, dof), rel=1e-10)


# --------------------------------------------------------------------------------------------
# technique 2: error distribution against reference records
# --------------------------------------------------------------------------------------------


def _blocks(base, blocks):
    return jnp.asarray(np.concatenate([base] + blocks))[:, None]


def test_error_overlap_technique_closed_form():
    # baseline: 100 quantiles of N(0, 1), shuffled; then two windows of 60 points: N(2, 1) (overlap ≈ 0.34,
    # no flag) and N(5, 1) (≈ 0.02, flag). Scored at the end of each block, where the window is the block.
    rng = np.random.default_rng(1)
    base = rng.permutation(normal_quantiles(100))
    W = 60
    a, b = rng.permutation(normal_quantiles(W, 2.0)), rng.permutation(normal_quantiles(W, 5.0))
    cfg = DET.DetectionConfig(window=W, band_persistence=(1, 1))
    res = DET.detect(_blocks(base, [a, b]), cfg)
    h = float(DET.silverman_bandwidth(jnp.asarray(base)))
    sd = float(np.std(base, ddof=1))
    ia, ib = 100 + W - 1, 100 + 2 * W - 1
    # both sides smoothed with h: σ_eff² = σ² + h² (quantile windows of 60 points: ±0.03)
    assert float(res.score[1, ia]) == pytest.approx(ovl_normal(2.0 - np.mean(base), math.sqrt(sd**2 + h * h)), abs=0.03)
    assert float(res.score[1, ib]) == pytest.approx(ovl_normal(5.0, math.sqrt(sd**2 + h * h)), abs=0.02)
    assert not bool(res.raw[1, ia]) and bool(res.raw[1, ib])
    # not monitored before the first window after the baseline
    assert not bool(jnp.any(res.valid[1, : 100 + W - 1])) and bool(jnp.all(res.valid[1, 100 + W - 1:]))
    assert bool(jnp.all(jnp.isnan(res.score[1, : 100 + W - 1])))


def test_error_overlap_uses_nominal_and_reference_records():
    # a per-flight nominal that follows the feature makes the errors healthy: no flag
    rng = np.random.default_rng(2)
    base = rng.permutation(normal_quantiles(100))
    drift = np.linspace(0.0, 8.0, 200)
    x = np.concatenate([base, rng.permutation(normal_quantiles(200)) + drift])
    nominal = np.concatenate([np.zeros(100), drift])[:, None]
    cfg = DET.DetectionConfig(window=30)
    assert int(DET.detect(jnp.asarray(x)[:, None], cfg).first[1]) > 0
    assert int(DET.detect(jnp.asarray(x)[:, None], cfg, nominal=jnp.asarray(nominal)).first[1]) == -1
    # explicit reference records shifted by +6 make the healthy errors look degraded
    bl = DET.fit_baseline(jnp.asarray(base)[:, None], cfg, reference_errors=jnp.asarray(base + 6.0)[:, None])
    res = DET.detect(jnp.asarray(np.resize(base, 300))[:, None], cfg, baseline=bl)
    assert bool(jnp.all(res.raw[1][res.valid[1]]))


# --------------------------------------------------------------------------------------------
# technique 3: Euclidean-distance distribution
# --------------------------------------------------------------------------------------------


def _ring(radii, phase=0.0):
    """Points at the given radii around the origin, each radius twice at opposite angles (centroid exactly 0)."""
    m = radii.shape[0]
    ang = phase + 2.0 * np.pi * np.arange(m) / m
    p = np.stack([radii * np.cos(ang), radii * np.sin(ang)], axis=1)
    return np.concatenate([p, -p])[np.argsort(np.r_[np.arange(m), np.arange(m)], kind="stable")]


@pytest.mark.parametrize("dr, flagged", [(1.0, False), (2.5, True)])
def test_distance_overlap_technique_closed_form(dr, flagged):
    # distances of the baseline: 50 quantiles of N(5, 0.5²) (each twice); window: N(5 + dr, 0.5²)
    rng = np.random.default_rng(3)
    base = _ring(rng.permutation(normal_quantiles(50, 5.0, 0.5)))
    W = 80
    win = _ring(rng.permutation(normal_quantiles(W // 2, 5.0 + dr, 0.5)), phase=0.3)
    x = jnp.asarray(np.concatenate([base, win]))
    cfg = DET.DetectionConfig(window=W, standardise=False)
    res = DET.detect(x, cfg)
    d_ref = jnp.asarray(np.hypot(base[:, 0], base[:, 1]))
    h = float(DET.silverman_bandwidth(d_ref))
    expect = ovl_normal(dr, math.sqrt(float(jnp.var(d_ref, ddof=1)) + h * h))
    assert float(res.score[2, -1]) == pytest.approx(expect, abs=0.03)
    assert bool(res.raw[2, -1]) == flagged
    # standardising is invariant to the units of each feature
    scale = jnp.array([[1.0, 1e-3]])
    cfg_s = DET.DetectionConfig(window=W, standardise=True)
    np.testing.assert_allclose(np.asarray(DET.detect(x, cfg_s).score[2, -W:]),
                               np.asarray(DET.detect(x * scale, cfg_s).score[2, -W:]), rtol=1e-9)


# --------------------------------------------------------------------------------------------
# technique 1: baseline band and its coverage
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("band", ["gaussian", "quantile"])
def test_band_covers_confidence_of_healthy_points(band, getkey):
    # 20000 healthy series: baseline of 100 points, one new point each (independent Bernoulli trials);
    # the exceedance rate must be 1 − c within 4 binomial standard deviations
    m, c = 20000, 0.95
    x = jax.random.normal(getkey(), (m, 101, 1))
    cfg = DET.DetectionConfig(confidence=c, band=band, window=1, grid_size=8, band_persistence=(1, 1))
    raw = jax.jit(lambda s: jax.vmap(lambda si: DET.detect(si, cfg).raw[0, 100])(s))(x)
    rate = float(jnp.mean(raw))
    sd = math.sqrt(c * (1 - c) / m)
    assert abs(rate - (1 - c)) < 4 * sd, (rate, sd)
    # a 90 % band would be rejected by the same test
    assert abs(0.10 - (1 - c)) > 4 * sd


@pytest.mark.parametrize("joint", [True, False])
def test_joint_band_covers_confidence_of_several_features(joint, getkey):
    # 20000 healthy series of 3 independent features, one new point each: the joint band leaves
    # 1 − c of the points outside; per-feature bands leave 1 − c³ (14 %), which the joint test rejects
    m, c, nf = 20000, 0.95, 3
    x = jax.random.normal(getkey(), (m, 101, nf))
    cfg = DET.DetectionConfig(confidence=c, joint=joint, window=1, grid_size=8, band_persistence=(1, 1))
    raw = jax.jit(lambda s: jax.vmap(lambda si: DET.detect(si, cfg).raw[0, 100])(s))(x)
    rate = float(jnp.mean(raw))
    want = 1 - c if joint else 1 - c**nf
    sd = math.sqrt(want * (1 - want) / m)
    assert abs(rate - want) < 4 * sd, (rate, want, sd)
    assert abs((1 - c**nf) - (1 - c)) > 8 * sd


def test_default_detector_meets_its_false_alarm_budget(getkey):
    # 400 healthy actuators x 100 monitored points of 3 independent indicators (40,000 points, 10 x
    # the paper's campaigns): the default band (joint, (5, 5)) expects 0.012 alarms there; per-feature
    # bands with (3, 5) would raise ~ 860 (P[Bin(5, 0.143) >= 3] = 0.022 per point)
    x = jax.random.normal(getkey(), (400, 200, 3))
    cfg = DET.DetectionConfig()
    res = jax.jit(lambda s: DET.detect_batch(s, cfg))(x)
    fa = DET.count_false_alarms(res.flags[:, 0], res.valid[:, 0])
    assert int(jnp.sum(fa.monitored)) == 400 * 100
    assert int(jnp.sum(fa.events)) <= 2
    old = DET.DetectionConfig(joint=False, band_persistence=(3, 5))
    res_old = jax.jit(lambda s: DET.detect_batch(s, old))(x)
    assert int(jnp.sum(DET.count_false_alarms(res_old.flags[:, 0], res_old.valid[:, 0]).events)) > 400


def test_band_values():
    base = jnp.asarray(normal_quantiles(100, 3.0, 2.0))[:, None]
    bl = DET.fit_baseline(base, DET.DetectionConfig(band="gaussian"))
    sd = float(jnp.std(base, ddof=1))
    half = DET.student_t_quantile(0.975, 99) * sd * math.sqrt(1.01)
    assert float(bl.upper[0]) == pytest.approx(3.0 + half, rel=1e-12)
    assert float(bl.lower[0]) == pytest.approx(3.0 - half, rel=1e-12)
    bq = DET.fit_baseline(base, DET.DetectionConfig(band="quantile"))
    s = np.sort(np.asarray(base[:, 0]))
    # position 0.025 · 101 = 2.525: between the 2nd and 3rd order statistics
    assert float(bq.lower[0]) == pytest.approx(s[1] + 0.525 * (s[2] - s[1]), rel=1e-12)
    assert float(bq.upper[0]) == pytest.approx(s[97] + 0.475 * (s[98] - s[97]), rel=1e-12)


# --------------------------------------------------------------------------------------------
# persistence, first detection, false alarms
# --------------------------------------------------------------------------------------------


def test_persistence_rules():
    raw = jnp.array([0, 1, 1, 0, 1, 1, 1, 0, 1, 0, 1, 1], bool)
    np.testing.assert_array_equal(np.asarray(DET.persistence(raw, 1, 1)), np.asarray(raw))
    # 3 consecutive: only at index 6 (4, 5, 6 set)
    np.testing.assert_array_equal(np.asarray(DET.persistence(raw, 3, 3)).nonzero()[0], [6])
    # 2 of the last 3: windows ending at 2 (0,1,1), 3 (1,1,0), 4 (1,0,1), 5, 6, 7 (1,1,0), 8 (1,0,1), 10 (1,0,1), 11
    np.testing.assert_array_equal(np.asarray(DET.persistence(raw, 2, 3)).nonzero()[0], [2, 3, 4, 5, 6, 7, 8, 10, 11])
    with pytest.raises(ValueError, match="1 <= m <= n"):
        DET.persistence(raw, 3, 2)


def test_first_detection_on_a_step():
    rng = np.random.default_rng(4)
    base = rng.permutation(normal_quantiles(100))
    x = np.concatenate([base, rng.permutation(normal_quantiles(50)) * 0.3, 10.0 + np.resize(base, 100)])
    cfg = DET.DetectionConfig(window=20, band_persistence=(3, 3))
    res = DET.detect(jnp.asarray(x)[:, None], cfg)
    # the step at index 150: band raw flags from 150, three consecutive at 152
    assert int(res.first[0]) == 152
    # the overlap needs most of the window past the step, and nothing is flagged before it
    assert 150 + 10 <= int(res.first[1]) <= 150 + 19
    assert 150 + 10 <= int(res.first[2]) <= 150 + 19
    assert not bool(jnp.any(res.flags[:, :150]))
    assert int(DET.first_detection(jnp.zeros((7,), bool))) == -1


def test_count_false_alarms():
    f = jnp.array([[0, 1, 1, 0, 1, 0, 0, 1], [1, 1, 0, 0, 0, 0, 0, 0]], bool)
    v = jnp.array([[1] * 8, [0, 1, 1, 1, 1, 1, 1, 1]], bool)
    fa = DET.count_false_alarms(f, v, hours_per_point=5.0)
    # row 0: rising edges at 1, 4, 7 -> 3; row 1: index 0 is not monitored, index 1 is a rising edge -> 1
    np.testing.assert_array_equal(np.asarray(fa.events), [3, 1])
    np.testing.assert_array_equal(np.asarray(fa.flagged), [4, 1])
    np.testing.assert_array_equal(np.asarray(fa.monitored), [8, 7])
    np.testing.assert_allclose(np.asarray(fa.per_1000h), [3 * 1000 / 40, 1000 / 35])
    assert bool(jnp.isnan(DET.count_false_alarms(f).per_1000h[0]))


def test_false_alarms_on_healthy_series_and_detection_of_a_trend(getkey):
    # 64 healthy actuators of 400 flights (3 features): the overlap techniques at 10 % essentially never fire;
    # per-feature 95 % bands are left by any of 3 features with p = 1 − 0.95³ per point, and 3-of-5
    # persistence flags a point with P[Bin(5, p) >= 3]; the same fleet with a drift of one feature is detected
    B, T = 64, 400
    x = jax.random.normal(getkey(), (B, T, 3))
    cfg = DET.DetectionConfig(window=20, joint=False, band_persistence=(3, 5))
    run = jax.jit(lambda s: DET.detect_batch(s, cfg))
    healthy = run(x)
    fa = DET.count_false_alarms(healthy.flags, healthy.valid, hours_per_point=5.0)
    per_series = np.asarray(jnp.mean(fa.events, axis=0))
    p = 1.0 - 0.95**3
    p_flag = sum(math.comb(5, k) * p**k * (1 - p) ** (5 - k) for k in (3, 4, 5))
    # points are correlated through each series' band and the overlapping 5-point windows: 25 %
    frac = float(jnp.sum(fa.flagged[:, 0])) / float(jnp.sum(fa.monitored[:, 0]))
    assert frac == pytest.approx(p_flag, rel=0.25)
    assert per_series[0] < float(jnp.mean(fa.flagged[:, 0].astype(jnp.float64)))  # alarms last several points
    assert per_series[1] < 0.2 and per_series[2] < 0.2
    t = jnp.arange(T, dtype=jnp.float64)
    drift = jnp.where(t >= 200, (t - 200) * 0.05, 0.0)
    res = run(x.at[:, :, 0].add(drift[None, :]))
    first = np.asarray(res.first)
    # before the drift the series are the healthy ones: an earlier flag is the healthy series' false alarm
    h_first = np.asarray(healthy.first)
    assert np.all((first >= 200) | (first == h_first))
    assert np.all((first >= 0) & (first <= 320))
    assert np.mean(first[:, 1:] >= 200) > 0.9


def test_jit_matches_eager_and_vmap_matches_loop(getkey):
    x = jax.random.normal(getkey(), (3, 160, 2)).at[:, 120:, 1].add(4.0)
    cfg = DET.DetectionConfig(n_baseline=60, window=15, overlap_method="kde")
    jitted = jax.jit(DET.detect, static_argnums=1)
    batch = DET.detect_batch(x, cfg)
    assert bool(jnp.all(batch.first[:, 1:] >= 120))
    for a, b in zip(DET.detect(x[0], cfg), jitted(x[0], cfg)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-14)
    for i in range(3):
        for a, b in zip(jitted(x[i], cfg), jax.tree.map(lambda v: v[i], batch)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-14)


def test_float32_detection_matches_float64(getkey):
    # fleet sweeps may run in float32: same flags, overlaps within float32 rounding
    x = jax.random.normal(getkey(), (300, 2)).at[200:, 0].add(jnp.linspace(0.0, 6.0, 100))
    cfg = DET.DetectionConfig(window=20)
    r64 = DET.detect(x, cfg)
    r32 = DET.detect(x.astype(jnp.float32), cfg)
    assert r32.score.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(r32.first), np.asarray(r64.first))
    ok = np.asarray(r64.valid)
    np.testing.assert_allclose(np.asarray(r32.score)[ok], np.asarray(r64.score)[ok], atol=2e-4)


def test_detection_config_errors():
    with pytest.raises(ValueError, match="confidence"):
        DET.DetectionConfig(confidence=1.5)
    with pytest.raises(ValueError, match="band"):
        DET.DetectionConfig(band="iqr")
    with pytest.raises(ValueError, match="band_persistence"):
        DET.DetectionConfig(band_persistence=(4, 3))
    with pytest.raises(ValueError, match="overlap_threshold"):
        DET.DetectionConfig(overlap_threshold=0.0)
    with pytest.raises(ValueError, match="at least n_baseline"):
        DET.detect(jnp.zeros((110, 1)), DET.DetectionConfig(window=20))


# --------------------------------------------------------------------------------------------
# de-noising: minimum-entropy deconvolution, moving average, SNR
# --------------------------------------------------------------------------------------------


def _impulse_train(n=3000, k=25, seed=0):
    """Sparse spikes (random signs, |a| in [1, 2], ≥ 40 samples apart) through a known 16-tap filter, plus noise."""
    rng = np.random.default_rng(seed)
    pos = np.sort(rng.choice(np.arange(1, n // 60 - 1), k, replace=False)) * 60 + rng.integers(0, 20, k)
    s = np.zeros(n)
    s[pos] = rng.choice([-1.0, 1.0], k) * rng.uniform(1.0, 2.0, k)
    taps = np.arange(16)
    h = np.exp(-taps / 5.0) * np.sin(2 * np.pi * taps / 5.0 + np.pi / 6.0)
    x = np.convolve(s, h)[:n] + 0.02 * rng.standard_normal(n)
    return s, pos, x


def _energy_near(y, pos, shift, half=1):
    """Fraction of the energy of y within ±half samples of pos + shift."""
    e = y**2
    near = sum(e[p + shift - half : p + shift + half + 1].sum() for p in pos)
    return near / e.sum()


def test_med_recovers_filtered_impulse_train():
    s, pos, x = _impulse_train()
    res = DN.med(jnp.asarray(x), filter_length=40, n_iter=30)
    k = np.asarray(res.kurtosis)
    # the kurtosis rises from the filtered train's towards the source's and the iteration settles
    k_src = float(DN.kurtosis(jnp.asarray(s), centred=False))
    assert k[-1] > 2.0 * k[0] and k[-1] > 0.5 * k_src
    assert abs(k[-1] - k[-2]) < 1e-3 * k[-1]
    y = np.asarray(res.output)
    # spike positions up to one common shift: the most frequent offset of the per-spike peak
    offsets = np.array([int(np.argmax(np.abs(y[p : p + 60]))) for p in pos])
    shift = int(np.bincount(offsets).argmax())
    assert np.mean(offsets == shift) >= 0.9
    # the output's energy is concentrated at the spikes (the input's is spread over the filter's taps)
    assert _energy_near(y, pos, shift, half=0) > 0.75
    x_shift = int(np.bincount([int(np.argmax(np.abs(x[p : p + 60]))) for p in pos]).argmax())
    assert _energy_near(x, pos, x_shift, half=0) < 0.5
    # unit-norm filter; output = causal convolution of the (de-meaned) input
    assert float(jnp.linalg.norm(res.filter)) == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(y, np.convolve(x - x.mean(), np.asarray(res.filter))[: x.shape[0]], atol=1e-10)


def test_moving_average_and_snr_gain(getkey):
    # degradation trend (exponential growth) + white noise, 400 flights
    T, sigma, W = 400, 0.1, 10
    t = jnp.arange(T, dtype=jnp.float64)
    trend = 0.02 * (jnp.exp(t / 80.0) - 1.0)
    x = trend + sigma * jax.random.normal(getkey(), (T,))
    # SNR of the raw series against its true trend: var(s)/σ² within the sampling error of var(noise)
    raw = float(DN.snr_db(x, trend))
    assert raw == pytest.approx(10 * math.log10(float(jnp.var(trend)) / sigma**2), abs=0.6)
    # trailing moving average: hand check, and a gain near 10 log10(W) for a trend slow over W points
    ma = DN.moving_average(x, W)
    assert float(ma[0]) == pytest.approx(float(x[0])) and float(ma[W + 3]) == pytest.approx(float(jnp.mean(x[4 : W + 4])))
    mc = DN.moving_average(x, 5, centred=True)
    assert float(mc[10]) == pytest.approx(float(jnp.mean(x[8:13])))
    gain_ma = float(DN.snr_db(ma, trend, max_delay=W, skip=W)) - raw
    assert 10 * math.log10(W) - 3.0 < gain_ma < 10 * math.log10(W) + 1.0
    # MED on a smooth trend: the kurtosis objective does not act as a smoother (gain far below the average's)
    L = 10
    med_out = DN.med(x, L, 30).output
    gain_med = float(DN.snr_db(med_out, trend, max_delay=L, skip=L)) - raw
    assert math.isfinite(gain_med) and gain_med < gain_ma - 5.0
    # without the true trend (polynomial fit) the ordering is the same
    assert float(DN.snr_db(ma, skip=W)) > float(DN.snr_db(x)) + 5.0
    # med_denoise is in the input's units: its least-squares gain back to x is 1
    md = DN.med_denoise(x, L, 30)
    a = float(jnp.vdot(md - md.mean(), x - x.mean()) / jnp.vdot(md - md.mean(), md - md.mean()))
    assert a == pytest.approx(1.0, rel=1e-8)


def test_denoise_errors():
    with pytest.raises(ValueError, match="filter_length"):
        DN.med(jnp.zeros(20), filter_length=15)
    with pytest.raises(ValueError, match="width"):
        DN.moving_average(jnp.zeros(20), 0)


# --------------------------------------------------------------------------------------------
# classifier: Bayesian regularisation, evidence, leave-one-group-out
# --------------------------------------------------------------------------------------------


def _clusters(key, n_per=60, n_features=5, spread=3.0):
    """4 unit-variance Gaussian clusters centred at spread × e_k: pairwise 4.2σ apart, Bayes accuracy ≈ 0.95."""
    centres = spread * jnp.eye(4, n_features)
    y = jnp.repeat(jnp.arange(4, dtype=jnp.int32), n_per)
    return centres, centres[y] + jax.random.normal(key, (4 * n_per, n_features)), y


def test_classifier_evidence_rises_and_beats_chance(getkey):
    centres, x, y = _clusters(getkey())
    cfg = CLF.TrainConfig(width=8, depth=1, n_outer=12, n_inner=150)
    model, hist = CLF.fit(getkey(), x, y, 4, config=cfg)
    ev = np.asarray(hist.log_evidence)
    assert np.all(np.isfinite(ev))
    # the α re-estimation raises the evidence well above that of the initial α, and it settles
    assert ev[-1] > ev[0] + 10.0
    assert abs(ev[-1] - ev[-2]) < 0.05 * abs(ev[-1])
    n_w = 5 * 8 + 8 + 8 * 4 + 4
    gamma = np.asarray(hist.gamma)
    assert np.all((gamma > 0) & (gamma < n_w))
    assert float(hist.alpha[-1]) != pytest.approx(cfg.alpha0)
    # fresh samples of the same clusters: far above the 25 % of chance
    x_new = centres[y] + jax.random.normal(getkey(), x.shape)
    acc = float(jnp.mean((CLF.predict(model, x_new) == y).astype(jnp.float64)))
    assert acc > 0.85
    p = CLF.predict_proba(model, x_new)
    np.testing.assert_allclose(np.asarray(jnp.sum(p, axis=1)), 1.0, rtol=1e-12)


def test_classifier_refuses_labels_outside_its_classes_concrete_or_traced(getkey):
    """Concrete labels are checked before the compiled fit (a ValueError naming the range and the bad
    values); labels traced under a caller's jit still meet the guard inside it."""
    _, x, y = _clusters(getkey(), n_per=5)
    cfg = CLF.TrainConfig(width=2, depth=1, n_outer=1, n_inner=2)
    bad = y.at[3].set(7)
    with pytest.raises(ValueError, match=r"class labels y must lie in \[0, n_classes\) = \[0, 4\), got values \[7\]"):
        CLF.fit(getkey(), x, bad, 4, config=cfg)
    k = getkey()
    with pytest.raises(Exception, match=r"class labels y must lie in \[0, n_classes\)"):
        jax.block_until_ready(jax.jit(lambda yy: CLF.fit(k, x, yy, 4, config=cfg)[1].log_evidence)(bad))
    assert jnp.all(jnp.isfinite(jax.jit(lambda yy: CLF.fit(k, x, yy, 4, config=cfg)[1].log_evidence)(y)))


def test_evidence_terms_against_exact_hessian(getkey):
    # a depth-0 MLP is a linear softmax model: its Gauss-Newton Hessian is the exact Hessian of E_D
    _, x, y = _clusters(getkey(), n_per=10, n_features=3)
    w = jnp.linspace(0.5, 1.5, x.shape[0])
    model = CLF.init_classifier(getkey(), x, 4, config=CLF.TrainConfig(depth=0))
    z = (x - model.shift[None, :]) / model.scale[None, :]
    alpha = 0.3
    gamma, log_ev, e_d, e_w, _ = CLF.eqx.filter_jit(CLF._evidence)(model.mlp, z, y, w, alpha)
    params, static = CLF.eqx.partition(model.mlp, CLF.eqx.is_inexact_array)
    flat, unravel = CLF.ravel_pytree(params)

    def data_error(theta):
        return CLF._data_error(CLF.eqx.combine(unravel(theta), static), z, y, w)[0]

    H = jax.jit(jax.hessian(data_error))(flat)
    A = H + alpha * jnp.eye(flat.shape[0])
    n_w = flat.shape[0]
    assert float(gamma) == pytest.approx(n_w - alpha * float(jnp.trace(jnp.linalg.inv(A))), rel=1e-8)
    logdet = float(jnp.linalg.slogdet(A)[1])
    expect = -float(data_error(flat)) - alpha * 0.5 * float(flat @ flat) - 0.5 * logdet + 0.5 * n_w * math.log(alpha)
    assert float(log_ev) == pytest.approx(expect, rel=1e-9)
    assert float(e_w) == pytest.approx(0.5 * float(flat @ flat), rel=1e-12)


def test_leave_one_group_out(getkey):
    # 6 groups of the 4 clusters: held-out groups are classified well, and the confusion matrix adds up
    centres, x, y = _clusters(getkey(), n_per=30)
    groups = np.tile(np.arange(6), 120 // 6)
    cfg = CLF.TrainConfig(n_outer=8, n_inner=120)
    res = CLF.leave_one_group_out(getkey(), x, y, groups, 4, config=cfg)
    assert float(res.accuracy) > 0.85
    conf = np.asarray(res.confusion)
    assert conf.sum() == 120 and np.all(conf.sum(axis=1) == 30)
    assert float(res.accuracy) == pytest.approx(np.trace(conf) / 120)
    assert res.group_accuracy.shape == (6,) and res.history.log_evidence.shape == (6, 8)
    # leakage check: labels that only a memorised group identity can give (each group its own tight
    # cluster, its label drawn per group) are learnt in-sample but not predicted for an unseen group
    # (same shapes as above: one compiled fold fit)
    rng = np.random.default_rng(5)
    g = np.repeat(np.arange(6), 20)
    label = jnp.asarray(np.array([0, 1, 2, 3, 0, 1])[rng.permutation(6)][g].astype(np.int32))
    xg = jnp.asarray(rng.normal(0, 3, (6, 5))[g] + 0.1 * rng.standard_normal((120, 5)))
    model, _ = CLF.fit(getkey(), xg, label, 4, config=cfg)
    assert float(jnp.mean((CLF.predict(model, xg) == label).astype(jnp.float64))) > 0.95
    held_out = CLF.leave_one_group_out(getkey(), xg, label, g, 4, config=cfg)
    assert float(held_out.accuracy) < 0.6


def test_feature_differences_and_confusion():
    a = jnp.array([[1.0, 4.0], [2.0, 0.0]])
    nom = jnp.array([2.0, -2.0])
    np.testing.assert_allclose(np.asarray(CLF.feature_differences(a, nom)), [[-1.0, 6.0], [0.0, 2.0]])
    np.testing.assert_allclose(np.asarray(CLF.feature_differences(a, nom, relative=True)), [[-0.5, 3.0], [0.0, 1.0]])
    cm = CLF.confusion_matrix(jnp.array([0, 1, 1, 2], jnp.int32), jnp.array([0, 2, 1, 2], jnp.int32), 3)
    np.testing.assert_array_equal(np.asarray(cm), [[1, 0, 0], [0, 1, 1], [0, 0, 1]])
    with pytest.raises(ValueError, match="at least 2"):
        CLF.leave_one_group_out(jax.random.key(0), a, jnp.array([0, 1], jnp.int32), np.array([3, 3]), 2)
