"""Golden tests for ehsa_jax.phm.metrics: small cases computed by hand (the arithmetic is in the comments)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax.phm import metrics as M

# The hand case: t_EoL = 10 h, predictions at t = 2, 4, 6, 8 h, so r_* = 8, 6, 4, 2 h.
# Four equally weighted RUL samples per prediction.
TIMES = jnp.array([2.0, 4.0, 6.0, 8.0])
T_EOL = 10.0
SAMPLES = jnp.array(
    [
        [4.0, 5.0, 12.0, 13.0],  # mean 34/4 = 8.5
        [5.5, 6.0, 6.5, 20.0],  # mean 38/4 = 9.5
        [0.0, 1.0, 2.0, 9.0],  # mean 12/4 = 3.0
        [1.5, 2.0, 2.5, 3.5],  # mean 9.5/4 = 2.375
    ]
)
MEAN = jnp.array([8.5, 9.5, 3.0, 2.375])
# RA_i = 1 - |r_* - mean| / r_*:
# 1 - 0.5/8 = 0.9375; 1 - 3.5/6 = 0.41666..; 1 - 1/4 = 0.75; 1 - 0.375/2 = 0.8125
RA = [0.9375, 1.0 - 3.5 / 6.0, 0.75, 0.8125]


def test_weighted_quantile_and_mass():
    s = jnp.array([3.0, 1.0, 2.0])
    w = jnp.array([0.2, 0.5, 0.3])
    # sorted [1, 2, 3], CDF [0.5, 0.8, 1.0]; q_p = min{r : F(r) >= p}
    q = M.weighted_quantile(s, w, jnp.array([0.0, 0.5, 0.6, 0.8, 0.9, 1.0]))
    np.testing.assert_array_equal(np.asarray(q), [1.0, 1.0, 2.0, 2.0, 3.0, 3.0])
    # unnormalised weights give the same answer
    q2 = M.weighted_quantile(s, 10.0 * w, 0.6)
    assert float(q2) == 2.0
    # mass in [1.5, 3]: 0.3 + 0.2 = 0.5 ; closed interval includes the end points
    assert float(M.probability_mass(s, w, 1.5, 3.0)) == pytest.approx(0.5)
    assert float(M.probability_mass(s, w, 1.0, 1.0)) == pytest.approx(0.5)


def test_prognostic_horizon_both_variants():
    # alpha = 0.1, t_ref = 0: half-width 0.1 * 10 = 1 h.
    # row 0: band [7, 9]: no sample -> mass 0 (out)
    # row 1: band [5, 7]: 5.5, 6, 6.5 -> 0.75 (in)
    # row 2: band [3, 5]: none -> 0 (out)
    # row 3: band [1, 3]: 1.5, 2, 2.5 -> 0.75 (in)
    ph, t_ab = M.prognostic_horizon(TIMES, SAMPLES, None, T_EOL, alpha=0.1, beta=0.5)
    assert float(t_ab) == 8.0 and float(ph) == 2.0  # from then on: only t = 8 onwards
    ph1, t1 = M.prognostic_horizon(TIMES, SAMPLES, None, T_EOL, alpha=0.1, beta=0.5, variant="first")
    assert float(t1) == 4.0 and float(ph1) == 6.0  # first time inside: t = 4
    # beta = 0.8 > 0.75: nothing qualifies -> PH = 0
    ph0, t0 = M.prognostic_horizon(TIMES, SAMPLES, None, T_EOL, alpha=0.1, beta=0.8)
    assert float(ph0) == 0.0 and float(t0) == T_EOL
    # t_ref = 5 (fault onset): half-width 0.1 * 5 = 0.5: row 1 band [5.5, 6.5] -> 0.75, row 3
    # band [1.5, 2.5] -> 0.75, unchanged verdicts
    ph5, _ = M.prognostic_horizon(TIMES, SAMPLES, None, T_EOL, alpha=0.1, beta=0.5, t_ref=5.0)
    assert float(ph5) == 2.0
    with pytest.raises(ValueError, match="variant"):
        M.prognostic_horizon(TIMES, SAMPLES, None, T_EOL, variant="last")


def test_prognostic_horizon_weights_matter():
    # give row 2's sample 9.0 (outside [3, 5]) all of the weight ... still out; give row 2 a
    # sample at 4 with weight 0.6 instead -> row 2 in, so from-then-on starts at t = 4.
    s = SAMPLES.at[2, 3].set(4.0)
    w = jnp.ones_like(s).at[2].set(jnp.array([0.1, 0.1, 0.2, 0.6]))
    ph, t_ab = M.prognostic_horizon(TIMES, s, w, T_EOL, alpha=0.1, beta=0.5)
    assert float(t_ab) == 4.0 and float(ph) == 6.0


def test_alpha_lambda():
    # t_P = 2, t_lambda = 2 + lambda * 8
    # lambda = 0.25 -> t = 4, r_* = 6, band [4.8, 7.2]: 5.5, 6, 6.5 -> 0.75 >= 0.5 -> 1
    # lambda = 0.5  -> t = 6, r_* = 4, band [3.2, 4.8]: none -> 0
    # lambda = 0.75 -> t = 8, r_* = 2, band [1.6, 2.4]: only 2.0 -> 0.25 -> 0 (1 with beta 0.25)
    al = [float(M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, l, alpha=0.2)) for l in (0.25, 0.5, 0.75)]
    assert al == [1.0, 0.0, 0.0]
    assert float(M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 0.75, alpha=0.2, beta=0.25)) == 1.0
    # lambda = 0.4 -> t = 5.2: last prediction at or before it is t = 4 -> 1
    assert float(M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 0.4, alpha=0.2)) == 1.0


def test_alpha_lambda_rule_before_and_after():
    # lambda = 0.4 -> t_lambda = 2 + 0.4 * 8 = 5.2 lies between the predictions at t = 4 and t = 6.
    # "before" (last t_i <= 5.2): t = 4, r_* = 6, band [4.8, 7.2]: 5.5, 6, 6.5 -> 0.75 >= 0.5 -> 1;
    #   RA = 1 - |6 - 9.5| / 6 = 0.41667
    # "after" (first t_i >= 5.2): t = 6, r_* = 4, band [3.2, 4.8]: no sample -> 0; RA = 1 - 1/4 = 0.75
    kw = dict(alpha=0.2)
    before = M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 0.4, **kw)
    after = M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 0.4, at_lambda="after", **kw)
    assert float(before) == 1.0 and float(after) == 0.0
    assert float(M.relative_accuracy_at(TIMES, MEAN, T_EOL, 0.4)) == pytest.approx(RA[1], rel=1e-12)
    assert float(M.relative_accuracy_at(TIMES, MEAN, T_EOL, 0.4, at_lambda="after")) == pytest.approx(RA[2], rel=1e-12)
    # on the grid (lambda = 0.25 -> t = 4) both rules take the same prediction
    for rule in ("before", "after"):
        assert float(M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 0.25, at_lambda=rule, **kw)) == 1.0
    # with t = 6 masked, "after" moves on to t = 8: r_* = 2, band [1.6, 2.4]: only 2.0 -> 0.25 -> 0,
    # RA = 0.8125; "before" still takes t = 4
    valid = jnp.array([True, True, False, True])
    assert float(M.relative_accuracy_at(TIMES, MEAN, T_EOL, 0.4, valid=valid, at_lambda="after")) == pytest.approx(RA[3])
    assert float(M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 0.4, valid=valid, at_lambda="after", beta=0.25,
                                         alpha=0.2)) == 1.0
    assert float(M.relative_accuracy_at(TIMES, MEAN, T_EOL, 0.4, valid=valid)) == pytest.approx(RA[1])
    # lambda = 1 -> t_lambda = t_EoL: no prediction at or after it -> NaN; "before" takes t = 8
    assert math.isnan(float(M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 1.0, at_lambda="after", **kw)))
    assert float(M.relative_accuracy_at(TIMES, MEAN, T_EOL, 1.0)) == pytest.approx(RA[3])
    # the bundle passes the rule through; the default is unchanged
    out_b = M.prognostic_metrics(TIMES, SAMPLES, None, T_EOL, lambdas=(0.4,))
    out_a = M.prognostic_metrics(TIMES, SAMPLES, None, T_EOL, lambdas=(0.4,), at_lambda="after")
    assert float(out_b.alpha_lambda[0]) == 1.0 and float(out_a.alpha_lambda[0]) == 0.0
    assert float(out_b.ra_lambda[0]) == pytest.approx(RA[1]) and float(out_a.ra_lambda[0]) == pytest.approx(RA[2])
    with pytest.raises(ValueError, match="at_lambda"):
        M.alpha_lambda_accuracy(TIMES, SAMPLES, None, T_EOL, 0.4, at_lambda="nearest")


def test_relative_and_cumulative_accuracy():
    ra = M.relative_accuracy(TIMES, MEAN, T_EOL)
    np.testing.assert_allclose(np.asarray(ra), RA, rtol=1e-12)
    # mean RA = (0.9375 + 0.416667 + 0.75 + 0.8125) / 4 = 0.7291667
    assert float(M.mean_relative_accuracy(TIMES, MEAN, T_EOL)) == pytest.approx(sum(RA) / 4, rel=1e-12)
    # RA at lambda = 0.5 is the prediction at t = 6: 0.75
    assert float(M.relative_accuracy_at(TIMES, MEAN, T_EOL, 0.5)) == pytest.approx(0.75)
    # CRA_1 uniform = mean RA; CRA_0.5 = (0.9375 + 0.416667 + 0.75) / 3 = 0.7013889
    assert float(M.cumulative_relative_accuracy(TIMES, MEAN, T_EOL, 1.0)) == pytest.approx(sum(RA) / 4, rel=1e-12)
    assert float(M.cumulative_relative_accuracy(TIMES, MEAN, T_EOL, 0.5)) == pytest.approx(sum(RA[:3]) / 3, rel=1e-12)
    # linear weights 1, 2, 3, 4 normalised to mean 1 (divide by 2.5):
    # (0.9375*1 + 0.416667*2 + 0.75*3 + 0.8125*4) / 2.5 / 4 = 7.2708333 / 10 = 0.72708333
    cra_lin = M.cumulative_relative_accuracy(TIMES, MEAN, T_EOL, 1.0, weights="linear")
    assert float(cra_lin) == pytest.approx(0.72708333333, rel=1e-9)
    # explicit weights equal to the linear ones, and the scale does not matter
    cra_arr = M.cumulative_relative_accuracy(TIMES, MEAN, T_EOL, 1.0, weights=jnp.array([2.0, 4.0, 6.0, 8.0]))
    assert float(cra_arr) == pytest.approx(float(cra_lin), rel=1e-12)
    # cross-check the progpy variant by hand: RA on time of event 1 - |t_EoL - (t + mean)| / t_EoL
    # = 1 - [0.5, 3.5, 1, 0.375]/10, mean 1 - 5.375/40 = 0.865625 >= Saxena's mean RA
    assert 0.865625 > float(M.mean_relative_accuracy(TIMES, MEAN, T_EOL))


def test_convergence():
    # M = |r_* - mean| = [0.5, 3.5, 1, 0.375], dt = 2 for the three intervals
    # sum dt M = 2 * 5 = 10; sum (t1^2 - t0^2) M = 12*0.5 + 20*3.5 + 28*1 = 104 -> x_c = 5.2
    # y_c = 0.5 * 2 * (0.25 + 12.25 + 1) / 10 = 1.35; C = sqrt(3.2^2 + 1.35^2) = sqrt(12.0625)
    m = jnp.abs((T_EOL - TIMES) - MEAN)
    assert float(M.convergence(TIMES, m)) == pytest.approx(math.sqrt(12.0625), rel=1e-12)
    # a metric that is large early and zero late converges faster (smaller C) than the reverse
    early = M.convergence(TIMES, jnp.array([1.0, 0.0, 0.0, 0.0]))
    late = M.convergence(TIMES, jnp.array([0.0, 0.0, 1.0, 0.0]))
    # early: x_c = 0.5 * 12 / 2 = 3, y_c = 0.5 * 2 / 2 = 0.5 -> sqrt(1 + 0.25)
    assert float(early) == pytest.approx(math.sqrt(1.25), rel=1e-12)
    assert float(late) > float(early)


def test_scores_and_errors():
    true = T_EOL - TIMES
    # d = [0.5, 3.5, -1, 0.375]
    expected = math.expm1(0.05) + math.expm1(0.35) + math.expm1(1 / 13) + math.expm1(0.0375)
    assert float(M.phm08_score(MEAN, true)) == pytest.approx(expected, rel=1e-12)
    # RMSE = sqrt((0.25 + 12.25 + 1 + 0.140625) / 4); MAE = 5.375 / 4
    assert float(M.rmse(MEAN, true)) == pytest.approx(math.sqrt(13.640625 / 4), rel=1e-12)
    assert float(M.mae(MEAN, true)) == pytest.approx(1.34375, rel=1e-12)
    # an early prediction by 13 h costs e - 1, a late one by 10 h costs e - 1 too
    assert float(M.phm08_score(jnp.array([0.0, 30.0]), jnp.array([13.0, 20.0]))) == pytest.approx(2 * (math.e - 1))


def test_spread_and_coverage():
    # row 0 = [4, 5, 12, 13]: q_0.05 = 4, q_0.95 = 13 -> 9 ; row 3: 3.5 - 1.5 = 2
    sp = M.spread(SAMPLES)
    np.testing.assert_allclose(np.asarray(sp), [9.0, 14.5, 9.0, 2.0])
    # truths 1, 5, 9 against intervals [0, 2], [0, 2], [8, 10] -> 2 of 3 inside
    cov = M.interval_coverage(jnp.array([0.0, 0.0, 8.0]), jnp.array([2.0, 2.0, 10.0]), jnp.array([1.0, 5.0, 9.0]))
    assert float(cov) == pytest.approx(2 / 3)


def test_bundle_and_batch_with_padding():
    out = M.prognostic_metrics(TIMES, SAMPLES, None, T_EOL, lambdas=(0.25, 0.5, 0.75))
    assert float(out.ph) == 2.0 and float(out.ph_first) == 6.0
    np.testing.assert_array_equal(np.asarray(out.alpha_lambda), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(out.ra_lambda), [RA[1], RA[2], RA[3]], rtol=1e-12)
    assert float(out.mean_ra) == pytest.approx(sum(RA) / 4)
    assert float(out.coverage) == 1.0  # each truth lies inside its [q_0.05, q_0.95]
    assert float(out.mean_spread) == pytest.approx((9 + 14.5 + 9 + 2) / 4)
    # unit 2: the same predictions padded with a row after EoL and a masked row
    times2 = jnp.concatenate([TIMES, jnp.array([12.0])])
    samples2 = jnp.concatenate([SAMPLES, jnp.full((1, 4), 99.0)])
    times_b = jnp.stack([times2, times2])
    samples_b = jnp.stack([samples2, samples2])
    valid_b = jnp.array([[True] * 5, [True, True, True, True, False]])
    batch = M.prognostic_metrics_batch(times_b, samples_b, None, jnp.array([T_EOL, T_EOL]), valid=valid_b)
    for u in range(2):
        for name in ("ph", "ph_first", "mean_ra", "cra", "rmse", "mae", "phm08", "coverage", "convergence_ra"):
            assert float(getattr(batch, name)[u]) == pytest.approx(float(getattr(out, name)), rel=1e-12), name
    jitted = jax.jit(M.prognostic_metrics)(TIMES, SAMPLES, None, T_EOL)
    assert float(jitted.cra) == pytest.approx(float(out.cra))


def test_bad_inputs():
    with pytest.raises(ValueError, match="samples must be"):
        M.prognostic_horizon(TIMES, SAMPLES[0], None, T_EOL)
    with pytest.raises(Exception, match="increasing"):
        M.prognostic_metrics(jnp.flip(TIMES), SAMPLES, None, T_EOL)
