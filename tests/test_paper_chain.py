"""The paper's prognosis chain on run-to-failure lives (ehsa_jax.phm.paper, .lives, .trend, .paper_kernels).

Synthetic fleet: y = a exp(b (t - t0)) + noise for t >= t0 (0 before), scattered a, b, onsets;
failure when the noise-free feature reaches H, so the true RUL is known in closed form:
t_EoL = t0 + ln(H / a) / b.
"""

import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax.phm import degradation as DG
from ehsa_jax.phm import lives as LV
from ehsa_jax.phm import paper as FL
from ehsa_jax.phm import paper_kernels as KN
from ehsa_jax.phm import trend as TR

H = 1.0
SIGMA = 0.005
Y_DET = 0.05
FAST_KW = dict(n_particles=128, sr_max_size=4, sr_max_core_size=4, pred_substeps=2)
FAST = FL.PrognosisConfig(**FAST_KW)


def synth(seed=0, n_units=3, sigma=SIGMA, y_det=Y_DET, dt=1.0):
    rng = np.random.default_rng(seed)
    out = []
    for u in range(n_units):
        a = 0.01 * rng.uniform(0.7, 1.4)
        b = rng.uniform(0.03, 0.045)
        t0 = rng.uniform(50.0, 100.0)
        t_eol = t0 + math.log(H / a) / b
        t = np.arange(0.0, t_eol, dt)
        clean = np.where(t >= t0, a * np.exp(b * (t - t0)), 0.0)
        y = clean + sigma * rng.standard_normal(t.size)
        # a detector firing when the noise-free feature passes y_det, at the next point
        t_det = float(t[np.searchsorted(t, t0 + math.log(y_det / a) / b)])
        out.append(LV.Trajectory(unit=10 + u, t_fh=t, y=y, t_detect_fh=t_det, t_eol_fh=float(t_eol), t_onset_fh=float(t0)))
    return out


@pytest.fixture(scope="module")
def trajs():
    return synth(0)


@pytest.fixture(scope="module")
def case(trajs):
    return FL.prognose_case(trajs, jax.random.key(3), FAST)


def test_tree_trend_matches_the_interpreter():
    # the direct jnp evaluation and the stack machine agree on every operator, pow's conventions included
    rng = np.random.default_rng(1)
    trees = [e for n, es in DG.enumerate_expressions(5).items() for e in es if DG.n_constants(e) > 0]
    t = jnp.asarray(np.linspace(0.0, 50.0, 11))
    for e in trees[:: max(1, len(trees) // 20)]:
        th = jnp.asarray(rng.normal(size=DG.n_constants(e)))
        a = TR.TreeTrend(e, 50.0)(t, th)
        b = DG.ProgramTrend(tuple(DG.to_postfix(e)), 50.0)(t, th)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12, equal_nan=True, err_msg=str(e))
    # offset: one more constant, added
    e = ("mul", ("c",), ("exp", ("mul", ("c",), ("t",))))
    th = jnp.asarray([0.5, 2.0, 0.25])
    np.testing.assert_allclose(np.asarray(TR.TreeTrend(e, 10.0, offset=True)(t, th)),
                               0.5 * np.exp(2.0 * np.asarray(t) / 10.0) + 0.25, rtol=1e-13)


def test_tree_trend_shift_moves_the_time_axis():
    # g(t; θ, δ) = f((t + δ) / T; θ): the shift comes after the expression's constants, before the offset
    e = ("mul", ("c",), ("pow", ("t",), ("c",)))
    t = np.linspace(0.0, 50.0, 11)
    th = jnp.asarray([0.5, 2.5, 7.0, 0.25])
    g = TR.TreeTrend(e, 10.0, offset=True, shift=True)
    assert g.n_params == 4
    np.testing.assert_allclose(np.asarray(g(jnp.asarray(t), th)), 0.5 * ((t + 7.0) / 10.0) ** 2.5 + 0.25, rtol=1e-13)
    # a shift is not a scale for a power of t: the slope at t = 0 is the curve's at t = δ
    d = jax.grad(lambda tt: TR.TreeTrend(e, 10.0, shift=True)(tt, th[:3]))(jnp.asarray(0.0))
    assert float(d) == pytest.approx(0.5 * 2.5 * 0.7 ** 1.5 / 10.0, rel=1e-12)


def test_end_of_life_axis_ends_every_life_at_the_longest(trajs):
    data, L, life = LV.eol_aligned(trajs)
    np.testing.assert_allclose(life, [tr.t_eol_fh - tr.t_detect_fh for tr in trajs], rtol=1e-14)
    assert L == pytest.approx(max(life))
    for (tau, y), tr, l in zip(data, trajs, life):
        keep = (tr.t_fh >= tr.t_detect_fh) & (tr.t_fh <= tr.t_eol_fh)
        np.testing.assert_allclose(tau, tr.t_fh[keep] - tr.t_eol_fh + L, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(y, tr.y[keep])
        assert tau[0] == pytest.approx(L - l, abs=1.0) and tau[-1] <= L
    assert min(float(tau[0]) for tau, _ in data) < 1.0  # the longest life starts at 0 (to one sampling interval)


def test_hazard_zone_at_the_generating_failure_level(trajs):
    for tr in trajs:
        # the feature read at failure is the generating level, to within the noise of a 10-point line
        assert LV.failure_feature(tr) == pytest.approx(H, abs=4 * SIGMA)
    z = LV.hazard_zone(trajs)
    mid = 0.5 * (float(z.lower) + float(z.upper))
    assert mid == pytest.approx(H, abs=2 * SIGMA)
    assert float(z.upper) - float(z.lower) < 4 * SIGMA
    # the 50th percentile of a spread of failure levels, zone half-width half the interquartile range
    shifted = [tr._replace(y=tr.y * s) for tr, s in zip(trajs, (0.8, 1.0, 1.3))]
    v = np.array([LV.failure_feature(tr) for tr in shifted])
    z = LV.hazard_zone(shifted)
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    assert 0.5 * (float(z.lower) + float(z.upper)) == pytest.approx(q50, rel=1e-12)
    assert float(z.upper) - float(z.lower) == pytest.approx(q75 - q25, rel=1e-12)


def test_predicted_rul_converges_to_the_truth(case, trajs):
    assert len(case.units) == 3 and not case.skipped
    for u, tr in zip(case.units, trajs):
        assert u.unit == tr.unit
        np.testing.assert_allclose(u.rul_true, tr.t_eol_fh - u.times, rtol=1e-12)
        assert np.all(u.times >= tr.t_detect_fh) and np.all(u.times < tr.t_eol_fh)
        m = u.metrics
        # accurate on average, and within 20 % of the truth (alpha-lambda) late in life
        assert m["ra_mean"] > 0.7, (u.unit, u.description, m)
        assert m["alpha_lambda"][-1] == 1.0, (u.unit, u.description, m)
        late = u.rul_true < 0.5 * u.rul_true[0]
        err = np.abs(u.mean[late] - u.rul_true[late]) / u.rul_true[0]
        assert np.median(err) < 0.1, (u.unit, err)
    agg = case.aggregate
    assert agg["n_units"] == 3
    assert agg["ra_mean"] == pytest.approx(np.mean([u.metrics["ra_mean"] for u in case.units]))
    assert agg["alpha_lambda"]["0.75"] == 1.0
    d = case.to_dict()
    assert d["variants"]["alpha_lambda"]["alpha"] == 0.2 and d["variants"]["ph"]["variant"] == "from_then_on"
    assert len(d["units"]) == 3 and isinstance(d["units"][0]["expression"], str)


def test_deterministic_by_key(case, trajs):
    again = FL.prognose_case(trajs, jax.random.key(3), FAST)
    for a, b in zip(case.units, again.units):
        np.testing.assert_array_equal(a.samples, b.samples)
        np.testing.assert_array_equal(a.weights, b.weights)
        assert a.description == b.description and a.metrics == b.metrics
    assert case.aggregate == again.aggregate


def test_predicted_unit_truth_and_future_are_never_read(trajs):
    unit, train = trajs[0], trajs[1:]
    chain = FL.PaperChain(FAST)
    fitted = chain.fit(jax.random.key(9), train)
    key = jax.random.key(8)
    ref = chain.predict(key, fitted, LV.stream_of(unit))
    # the stream carries no truth: moving the unit's end of life and onset cannot reach the prediction
    assert not hasattr(LV.stream_of(unit), "t_eol_fh")
    n = ref.times.size
    # its future: cutting the series after a row leaves every earlier prediction as it was
    cut = int(np.flatnonzero(unit.t_fh >= ref.times[n // 2])[0]) + 1
    short = unit._replace(t_fh=unit.t_fh[:cut], y=unit.y[:cut])
    part = chain.predict(key, fitted, LV.stream_of(short))
    k = part.times.size
    assert 0 < k < n
    np.testing.assert_array_equal(part.samples, ref.samples[:k])
    np.testing.assert_array_equal(part.median, ref.median[:k])
    # and so does changing the points after the cut
    late = unit._replace(y=np.where(np.arange(unit.y.size) >= cut, unit.y * 3.0 + 1.0, unit.y))
    other = chain.predict(key, fitted, LV.stream_of(late))
    np.testing.assert_array_equal(other.samples[:k], ref.samples[:k])
    # while a changed training life does change them
    train2 = [train[0]._replace(y=train[0].y * 1.2), train[1]]
    changed = chain.predict(key, chain.fit(jax.random.key(9), train2), LV.stream_of(unit))
    assert not np.allclose(changed.mean, ref.mean)


def test_bad_input_names_the_field(trajs):
    t = trajs[1].t_fh.copy()
    t[5] = t[4]
    with pytest.raises(ValueError, match=r"trajs\[1\].*t_fh must be strictly increasing"):
        FL.prognose_case([trajs[0], trajs[1]._replace(t_fh=t), trajs[2]], jax.random.key(0), FAST)
    y = trajs[2].y.copy()
    y[7] = np.nan
    with pytest.raises(ValueError, match=r"trajs\[2\].*y must be finite.*y\[7\] = nan"):
        FL.prognose_case([trajs[0], trajs[1], trajs[2]._replace(y=y)], jax.random.key(0), FAST)
    with pytest.raises(ValueError, match=r"trajs must hold at least 3"):
        FL.prognose_case(trajs[:2], jax.random.key(0), FAST)
    with pytest.raises(ValueError, match=r"train must hold at least 2"):
        LV.hazard_zone(trajs[:1])
    with pytest.raises(ValueError, match=r"PaperChain.fit: lives must hold at least 2"):
        FL.prognose_unit(trajs[0], trajs[1:2], jax.random.key(0), FAST)
    with pytest.raises(ValueError, match=r"t_eol_fh must be finite"):
        LV.hazard_zone([trajs[0], trajs[1]._replace(t_eol_fh=float("nan"))])
    with pytest.raises(ValueError, match=r"only a detected unit"):
        FL.prognose_unit(trajs[0]._replace(t_detect_fh=float("nan")), trajs[1:], jax.random.key(0), FAST)
    from ehsa_jax.phm.forecast import MetricConfig

    with pytest.raises(ValueError, match=r"MetricConfig: alpha must be in \(0, 1\), got 1.5"):
        MetricConfig(alpha=1.5)
    with pytest.raises(ValueError, match=r"PrognosisConfig: n_particles"):
        FL.PrognosisConfig(n_particles=0)
    with pytest.raises(ValueError, match=r"PrognosisConfig: resampling"):
        FL.PrognosisConfig(resampling="bogus")
    with pytest.raises(ValueError, match=r"PrognosisConfig: alignment must be one of \('detection', 'end_of_life'\), got 'onset'"):
        FL.PrognosisConfig(alignment="onset")


@pytest.mark.slow
def test_end_of_life_alignment_predicts_the_rul(trajs):
    # the trend on the common end-of-life axis, each unit's place on it (the shift δ) tuned by the RLS
    res = FL.prognose_case(trajs, jax.random.key(3), FL.PrognosisConfig(**{**FAST_KW, "alignment": "end_of_life"}))
    assert len(res.units) == 3
    for u in res.units:
        assert "(t + " in u.description  # the expression prints its shift
        assert u.metrics["ra_mean"] > 0.7, (u.unit, u.description, u.metrics)
        assert u.metrics["alpha_lambda"][-1] == 1.0, (u.unit, u.description, u.metrics)
        # late in life within a quarter of the RUL at detection: this fleet's rates scatter by ±20 %,
        # so its paths fan out on the end-of-life axis; the detection axis does better here (< 0.1,
        # test_predicted_rul_converges_to_the_truth) and this one measured 0.18 for unit 10
        late = u.rul_true < 0.5 * u.rul_true[0]
        err = np.abs(u.mean[late] - u.rul_true[late]) / u.rul_true[0]
        assert np.median(err) < 0.25, (u.unit, err)


@pytest.mark.slow
def test_undetected_unit_trains_but_is_not_predicted():
    # an undetected trajectory is aligned at its onset for training and listed as skipped
    t4 = synth(1, n_units=4)
    t4[3] = t4[3]._replace(t_detect_fh=float("nan"))
    res = FL.prognose_case(t4[1:], jax.random.key(1), FAST)
    assert [u.unit for u in res.units] == [11, 12]
    assert res.skipped == [(13, "never detected")]
    assert res.aggregate["n_units"] == 2


@pytest.mark.slow
def test_late_detection_predicted_but_not_trained_on():
    # a unit detected two points before its end of life cannot train (no model from 2 points): it is
    # predicted from the others; a unit left with one trainable other is skipped with the reason
    t3 = synth(2, n_units=3)
    late = t3[2]
    t3[2] = late._replace(t_detect_fh=float(late.t_fh[-2]))
    assert not LV.can_train(t3[2]) and LV.can_train(t3[0])
    res = FL.prognose_case(t3, jax.random.key(2), FAST)
    assert [u.unit for u in res.units] == [12]
    assert [u for u, _ in res.skipped] == [10, 11]
    assert all("1 trainable other trajectories (units [12]" in why for _, why in res.skipped)
    assert np.isfinite(res.aggregate["ra_mean"])


def test_case_plots(case, tmp_path):
    from ehsa_jax.plots import prognosis as PLP

    p = PLP.plot_case_alpha_lambda(case, str(tmp_path / "al.png"))
    assert os.path.getsize(p) > 1000
    p = PLP.plot_case_prognosis(case, str(tmp_path / "fig11.png"), unit=case.units[1].unit)
    assert os.path.getsize(p) > 1000
    with pytest.raises(ValueError, match="not among"):
        PLP.plot_case_alpha_lambda(case, str(tmp_path / "x.png"), unit=999)


def test_noise_estimate(trajs):
    # the MAD of first differences recovers the measurement noise despite the growing trend
    assert LV.noise_std(trajs) == pytest.approx(SIGMA, rel=0.1)
    big = [tr._replace(y=tr.y + 0.02 * np.random.default_rng(4).standard_normal(tr.y.size)) for tr in trajs]
    assert LV.noise_std(big) == pytest.approx(math.hypot(SIGMA, 0.02), rel=0.1)


def test_parameter_spread_of_an_uninvertible_rls_information_is_zero():
    # row 0: a regular information matrix, spread σ_y C^{1/2} with C = R^{-1}; row 1 holds a NaN
    # (a diverged RLS step) and row 2 is singular: both get no spread (the RLS estimate alone)
    info = np.array([[[4.0, 1.0], [1.0, 2.0]], [[np.nan, 1.0], [1.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]]])
    out = KN.sqrt_cov(info, 0.5, 2, 1.0)
    np.testing.assert_allclose(out[0] @ out[0].T, 0.25 * np.linalg.inv(info[0]), rtol=1e-12)
    assert np.all(out[1] == 0.0) and np.all(out[2] == 0.0)


def test_failure_feature_of_a_failure_by_a_jump_follows_the_feature_size_relation():
    # a staircase fault (a jump of 8 % every 20 flights) whose feature is 0.04 f per % of critical;
    # the life ends by a jump from 40 % past the failure size of 100 %: the feature at failure is
    # 4.0 f (the extrapolation's standard error ≈ 0.03 f for this noise), the last points read 1.6 f
    rng = np.random.default_rng(3)
    t = np.arange(120) * 5.0
    size = np.minimum(8.0 * (np.arange(t.size) // 20), 40.0)
    y = 0.04 * size + rng.normal(0.0, 0.05, t.size)
    tr = LV.Trajectory(unit=1, t_fh=t, y=y, t_detect_fh=50.0, t_eol_fh=600.0, t_onset_fh=0.0, size_pct=size,
                       fail_size_pct=100.0)
    assert LV.failure_feature(tr) == pytest.approx(4.0, abs=0.1)
    assert LV.failure_feature(tr._replace(size_pct=None)) == pytest.approx(1.6, abs=0.1)
    # a fault observed up to its failure size is read along the size, at the failure size
    near = tr._replace(fail_size_pct=42.0)
    assert LV.failure_feature(near) == pytest.approx(0.04 * 42.0, abs=0.05)
    with pytest.raises(ValueError, match=r"size_pct must be finite with the shape of t_fh"):
        LV.hazard_zone([tr, tr._replace(size_pct=size[:-1])])


def test_padded_rows_keep_the_last_valid_filter_state():
    """Rows past the unit's last point (padding to a block of rows) leave the filter state as it was,
    even where the trend is not defined there (NaN parameters)."""
    from ehsa_jax.prognosis.models import ExpressionDegradation, linear_trend
    from ehsa_jax.prognosis.particle_filter import SIRParticleFilter

    model = ExpressionDegradation(linear_trend, x0_mean=0.0, x0_std=0.1, theta_mean=[0.01], theta_std=0.0, sigma_x=0.01,
                                  sigma_theta=0.0, sigma_y=0.1, param_walk=False, dtype=jnp.float64)
    pf = SIRParticleFilter(model, 64)
    tau, y = KN.padded_rows(np.arange(10.0) * 5.0, 0.05 * np.arange(10.0), 5.0, block=16)
    assert tau.shape == (16,) and np.all(np.diff(tau) == 5.0) and np.all(y[10:] == y[9])
    th = np.full((16, 1), 0.01)
    th[10:] = np.nan
    states, x_mean = KN.filter_scan(pf, jax.random.key(0), jnp.asarray(tau), jnp.asarray(y), jnp.asarray(th), jnp.asarray(10))
    p = np.asarray(states.particles)
    assert np.all(np.isfinite(p))
    np.testing.assert_array_equal(p[10:], np.broadcast_to(p[9], p[10:].shape))
    ref, _ = KN.filter_scan(pf, jax.random.key(0), jnp.asarray(tau[:10]), jnp.asarray(y[:10]), jnp.asarray(th[:10]),
                             jnp.asarray(10))
    np.testing.assert_allclose(p[:10], np.asarray(ref.particles), rtol=0, atol=1e-12)


def test_failure_feature_along_the_size_beats_the_end_of_life_read():
    """A fault whose feature is a parabola in its size, observed to its failure size with a noise of
    σ = 1: read along the size (every point of the upper half of the sizes) the feature at failure
    is unbiased and several times tighter than read from the last 10 points at t_EoL."""
    rng = np.random.default_rng(4)
    t = np.arange(200) * 10.0
    size = 100.0 * (t / t[-1]) ** 1.5
    truth = 0.5 * 100.0 + 2e-3 * 100.0**2
    err_size, err_end = [], []
    for _ in range(200):
        y = 0.5 * size + 2e-3 * size**2 + rng.normal(0.0, 1.0, t.size)
        tr = LV.Trajectory(unit=1, t_fh=t, y=y, t_detect_fh=100.0, t_eol_fh=float(t[-1]), t_onset_fh=0.0,
                           size_pct=size, fail_size_pct=100.0)
        err_size.append(LV.failure_feature(tr) - truth)
        err_end.append(LV.failure_feature(tr._replace(size_pct=None)) - truth)
    err_size, err_end = np.array(err_size), np.array(err_end)
    assert abs(err_size.mean()) < 3 * err_size.std() / np.sqrt(err_size.size)
    assert err_size.std() < 0.5 * err_end.std()
