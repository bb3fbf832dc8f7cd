"""Tests for ehsa_jax.prognosis: resamplers, the SIR filter, long-term prediction and the RUL."""

import math
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import prognosis as PG

RESAMPLER_NAMES = ["systematic", "stratified", "multinomial", "residual"]


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------


def simulate_truth(model, key, n_steps, dt=1.0):
    """A ground-truth trajectory from the model itself (jax.random.normal noise, not the filter's)."""
    k0, k1 = jax.random.split(key)
    z0 = model.sample_initial(k0, 1)[:, 0]

    def body(z, inp):
        k, t = inp
        e = jax.random.normal(k, (model.noise_dim,), z.dtype)
        z = model.transition(z, e, t, jnp.asarray(dt, z.dtype))
        return z, z

    ts = jnp.arange(n_steps, dtype=z0.dtype) * dt
    _, zs = jax.lax.scan(body, z0, (jax.random.split(k1, n_steps), ts))
    return jnp.concatenate([z0[None], zs])  # (n_steps + 1, d): z at t = 0, dt, ..., n_steps dt


def exp_model(**kw):
    args = dict(
        x0_mean=0.1, x0_std=0.02, theta_mean=[0.1, 0.02], theta_std=[0.02, 0.003],
        sigma_x=0.004, sigma_theta=[2e-4, 2e-5], sigma_y=0.03,
    )
    args.update(kw)
    return PG.ExpressionDegradation(PG.exponential_trend, **args)


def filterpy_residual(weights, u):
    """FilterPy's residual_resample (as used by progpy), vectorised: residual = w - floor(N w) (the bug)."""
    n = len(weights)
    copies = np.floor(n * weights).astype(int)
    idx = np.repeat(np.arange(n), copies)
    resid = weights - copies
    resid = resid / resid.sum()
    cs = np.cumsum(resid)
    cs[-1] = 1.0
    rest = np.searchsorted(cs, u[: n - len(idx)])
    return np.concatenate([idx, rest])


def offspring_z_scores(counts, target, n_keys):
    """|mean count - N w| in units of its standard error, with the multinomial variance N w (1 - w)
    floored at 1/4 (the largest variance of a Bernoulli rounding: systematic / stratified / residual
    counts are floor(Nw) + Bernoulli, and no scheme here exceeds the multinomial variance otherwise)."""
    var = np.maximum(target * (1.0 - target / target.sum()), 0.25)
    return np.abs(counts.mean(0) - target) / np.sqrt(var / n_keys)


# ------------------------------------------------------------------------------------------
# resampling
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", RESAMPLER_NAMES)
def test_resampler_unbiased(name, getkey):
    # weights with zeros, a dominant particle, exact multiples of 1/N and tiny masses
    n = 16
    raw = np.array([0.0, 3.0, 0.01, 1.0, 1.0, 0.0, 6.5, 0.2, 0.5, 2.0, 0.05, 0.0, 1.25, 0.7, 0.3, 0.49])
    w = jnp.asarray(raw / raw.sum())
    n_keys = 40000
    keys = jax.random.split(getkey(), n_keys)
    f = PG.get_resampler(name)
    idx = jax.jit(jax.vmap(lambda k: f(k, w)))(keys)
    counts = np.asarray(jax.vmap(lambda i: jnp.bincount(i, length=n))(idx))
    assert counts.sum(1).min() == n == counts.sum(1).max()  # always N offspring
    assert counts[:, raw == 0].max() == 0  # zero weight -> never selected
    target = n * np.asarray(w)
    # 16 particles x 4 schemes: a 5-sigma bound per particle has a family-wise false-alarm
    # probability < 64 * 6e-7 ~ 4e-5
    z = offspring_z_scores(counts, target, n_keys)
    assert z.max() < 5.0, (name, z.max())


def test_unbiasedness_check_catches_filterpy_residual():
    # the same statistic flags FilterPy's residual resampler as biased (so the test can fail)
    rng = np.random.default_rng(0)
    n = 16
    raw = np.array([0.0, 3.0, 0.01, 1.0, 1.0, 0.0, 6.5, 0.2, 0.5, 2.0, 0.05, 0.0, 1.25, 0.7, 0.3, 0.49])
    w = raw / raw.sum()
    n_keys = 40000
    counts = np.stack([np.bincount(filterpy_residual(w, rng.random(n)), minlength=n) for _ in range(n_keys)])
    assert offspring_z_scores(counts, n * w, n_keys).max() > 5.0


@pytest.mark.parametrize("name", RESAMPLER_NAMES)
def test_resampler_edge_cases(name, getkey):
    f = jax.jit(PG.get_resampler(name), static_argnums=2)
    one_hot = jnp.zeros(10).at[7].set(1.0)
    assert np.all(np.asarray(f(getkey(), one_hot, None)) == 7)
    uniform = jnp.full((10,), 0.1)
    idx = np.asarray(f(getkey(), uniform, 25))
    assert idx.shape == (25,) and idx.min() >= 0 and idx.max() <= 9
    if name in ("systematic", "residual"):
        # 25 offspring of 10 equal weights: every particle gets floor(2.5) = 2 or 3
        c = np.bincount(idx, minlength=10)
        assert c.min() >= 2 and c.max() <= 3
    # float32 weights that do not sum to exactly one stay in range
    w32 = jnp.asarray(np.random.default_rng(1).random(1000), jnp.float32)
    w32 = w32 / jnp.sum(w32)
    idx32 = np.asarray(f(getkey(), w32, None))
    assert idx32.min() >= 0 and idx32.max() <= 999


def test_unknown_resampler():
    with pytest.raises(ValueError, match="unknown resampling"):
        PG.SIRParticleFilter(exp_model(), 10, resampling="bogus")
    with pytest.raises(ValueError, match="n_particles"):
        PG.SIRParticleFilter(exp_model(), 0)
    with pytest.raises(ValueError, match="ess_threshold"):
        PG.SIRParticleFilter(exp_model(), 10, ess_threshold=1.5)


# ------------------------------------------------------------------------------------------
# noise families
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("noise", [PG.GaussianNoise(), PG.StudentTNoise(3.0), PG.LaplaceNoise()])
def test_noise_density_normalised_and_sampler_matches(noise, getkey):
    e = jnp.linspace(-60.0, 60.0, 60001)
    mass = jnp.sum(jnp.exp(noise.log_prob(e))) * (e[1] - e[0])
    assert float(mass) == pytest.approx(1.0, abs=2e-3)
    x = noise.sample(getkey(), (50000,), jnp.float64)
    # the sample's median absolute value matches the density's (a robust check for heavy tails)
    cdf = jnp.cumsum(jnp.exp(noise.log_prob(e))) * (e[1] - e[0])
    med_abs = float(e[jnp.searchsorted(cdf, 0.75)])
    assert float(jnp.median(jnp.abs(x))) == pytest.approx(med_abs, rel=0.03)


def test_fast_float32_normals(getkey):
    x = np.asarray(PG.standard_normal(getkey(), (400000,), jnp.float32), np.float64)
    assert x.dtype == np.float64 and np.all(np.isfinite(x))
    n = x.size
    assert abs(x.mean()) < 5 / math.sqrt(n)
    assert abs(x.var() - 1.0) < 5 * math.sqrt(2 / n)
    assert abs(np.mean(x**4) - 3.0) < 5 * math.sqrt(96 / n)
    assert abs(np.mean(x > 1.96) - 0.025) < 5 * math.sqrt(0.025 * 0.975 / n)
    # different keys -> different streams; same key -> same stream
    k = getkey()
    a = PG.standard_normal(k, (8,), jnp.float32)
    assert np.array_equal(np.asarray(a), np.asarray(PG.standard_normal(k, (8,), jnp.float32)))
    assert not np.array_equal(np.asarray(a), np.asarray(PG.standard_normal(getkey(), (8,), jnp.float32)))


# ------------------------------------------------------------------------------------------
# the filter against an exact Kalman filter
# ------------------------------------------------------------------------------------------


def kalman(times, ys, m0, p0, q_diag, r):
    """Exact KF for z = [x, v], x' = x + v dt, Q = diag(q) dt, y = x + N(0, r)."""
    m, p = np.array(m0, float), np.diag(np.array(p0, float))
    prev = times[0]
    for t, y in zip(times, ys):
        dt = t - prev
        f = np.array([[1.0, dt], [0.0, 1.0]])
        m = f @ m
        p = f @ p @ f.T + np.diag(q_diag) * dt
        s = p[0, 0] + r
        k = p[:, 0] / s
        m = m + k * (y - m[0])
        p = p - np.outer(k, p[0, :])
        prev = t
    return m, p


def test_filter_converges_to_kalman(getkey):
    model = PG.ExpressionDegradation(
        PG.linear_trend, x0_mean=1.0, x0_std=0.5, theta_mean=[0.2], theta_std=[0.1],
        sigma_x=0.05, sigma_theta=[0.01], sigma_y=0.2,
    )
    t_n = 25
    times = jnp.arange(t_n, dtype=jnp.float64) * 0.5
    truth = simulate_truth(model, getkey(), t_n - 1, dt=0.5)
    ys = truth[:, 0] + 0.2 * jax.random.normal(getkey(), (t_n,), jnp.float64)
    m_kf, p_kf = kalman(np.asarray(times), np.asarray(ys), [1.0, 0.2], [0.25, 0.01], [0.05**2, 0.01**2], 0.04)
    n_seeds = 32
    errs = {}
    for n in (250, 4000):
        pf = PG.SIRParticleFilter(model, n, ess_threshold=0.5)
        keys = jax.random.split(getkey(), n_seeds)
        out = jax.jit(jax.vmap(lambda k: PG.run_filter(pf, k, times, ys)))(keys)
        mean = np.asarray(out.mean[:, -1])
        var = np.asarray(out.std[:, -1]) ** 2
        # error in units of the KF posterior std (mean) and relative (variance), RMS over seeds
        e_mean = np.sqrt(np.mean(((mean - m_kf) / np.sqrt(np.diag(p_kf))) ** 2))
        e_var = np.sqrt(np.mean(((var - np.diag(p_kf)) / np.diag(p_kf)) ** 2))
        errs[n] = (e_mean, e_var)
    # Monte Carlo error ~ c / sqrt(N): 16 x the particles -> 4 x smaller (allow 2.4 .. 6.7)
    for j in range(2):
        ratio = errs[250][j] / errs[4000][j]
        assert 2.4 < ratio < 6.7, (j, errs)
    # and small in absolute terms at N = 4000: the PF mean within ~0.06 posterior std of the KF
    assert errs[4000][0] < 0.08 and errs[4000][1] < 0.12, errs


# ------------------------------------------------------------------------------------------
# tracking and RUL calibration on synthetic degradation
# ------------------------------------------------------------------------------------------


def test_tracks_power_law_degradation(getkey):
    model = PG.ExpressionDegradation(
        PG.power_trend, x0_mean=0.05, x0_std=0.01, theta_mean=[0.002, 1.5], theta_std=[0.0005, 0.1],
        sigma_x=0.003, sigma_theta=[1e-5, 1e-4], sigma_y=0.04,
    )
    t_n = 80
    pf = PG.SIRParticleFilter(model, 1000)
    n_units = 8
    truth = jax.vmap(lambda k: simulate_truth(model, k, t_n - 1))(jax.random.split(getkey(), n_units))
    ys = truth[:, :, 0] + 0.04 * jax.random.normal(getkey(), (n_units, t_n), jnp.float64)
    times = jnp.broadcast_to(jnp.arange(t_n, dtype=jnp.float64), (n_units, t_n))
    out = jax.jit(lambda k, t, y: PG.run_filter_batch(pf, k, t, y))(jax.random.split(getkey(), n_units), times, ys)
    err = np.asarray(out.mean[:, :, 0] - truth[:, :, 0])
    # the filtered indicator is closer to the truth than the raw measurements (noise 0.04)
    rmse_late = np.sqrt(np.mean(err[:, 20:] ** 2))
    assert rmse_late < 0.5 * 0.04, rmse_late
    # standardized errors are O(1): the posterior std is honest
    zz = err[:, 20:] / np.asarray(out.std[:, 20:, 0])
    assert 0.5 < np.sqrt(np.mean(zz**2)) < 1.6
    assert int(out.n_missing.sum()) == 0 and int(out.n_collapsed.sum()) == 0


def test_rul_interval_coverage(getkey):
    """The 90 % RUL interval covers the true RUL at its nominal rate over 200 seeded units.

    Truth and filter share the model and prior (Bayes-consistent), so the posterior-predictive
    interval has coverage 0.9 up to Monte Carlo error. Binomial sd with 200 units: 0.021; the
    accepted band [0.8, 0.97] is about -4.7 / +3.3 sd (plus the particle error)."""
    model = exp_model()
    t_n, horizon = 60, 200
    n_units = 200
    threshold = 1.0
    truth = jax.vmap(lambda k: simulate_truth(model, k, t_n + horizon))(jax.random.split(getkey(), n_units))
    ys = truth[:, :t_n, 0] + 0.03 * jax.random.normal(getkey(), (n_units, t_n), jnp.float64)
    times = jnp.arange(t_n, dtype=jnp.float64)
    pf = PG.SIRParticleFilter(model, 500)
    hz = PG.HazardZone(threshold, threshold)

    @jax.jit
    def one(key, y):
        k1, k2 = jax.random.split(key)
        out = PG.run_filter(pf, k1, times, y)
        return PG.predict_rul(model, k2, out.state, hz, dt=1.0, n_steps=horizon)

    rul = jax.vmap(one)(jax.random.split(getkey(), n_units), ys)
    x = truth[:, :, 0]
    t_last = t_n - 1
    crossed = jnp.maximum.accumulate(x, axis=1) >= threshold  # (U, t_n + horizon + 1)
    eol = jnp.argmax(crossed, axis=1).astype(jnp.float64)
    ok = (eol > t_last) & jnp.any(crossed, axis=1)  # not failed before the prediction time
    assert int(ok.sum()) > 180
    true_rul = eol - t_last
    inside = (true_rul >= rul.lower) & (true_rul <= rul.upper)
    coverage = float(jnp.sum(inside & ok) / jnp.sum(ok))
    assert 0.8 <= coverage <= 0.97, coverage
    assert float(jnp.max(rul.censored)) < 0.02
    # the Rao-Blackwellised CDF and the samples agree on P(RUL <= horizon) = 1 - censored mass
    np.testing.assert_allclose(np.asarray(rul.prob_fail_horizon), 1.0 - np.asarray(rul.censored), atol=1e-9)
    # the mean RUL is unbiased over units within a few RUL standard errors
    err = np.asarray((rul.mean - true_rul)[ok])
    assert abs(err.mean()) < 4 * err.std() / math.sqrt(err.size)


# ------------------------------------------------------------------------------------------
# hazard zone and the long-term prediction, exact cases
# ------------------------------------------------------------------------------------------


def test_hazard_zone_ramp():
    hz = PG.HazardZone(0.75, 1.25)
    p = hz.failure_probability(jnp.array([0.0, 0.75, 0.875, 1.0, 1.25, 2.0]))
    np.testing.assert_allclose(np.asarray(p), [0.0, 0.0, 0.25, 0.5, 1.0, 1.0])
    hard = PG.HazardZone(1.0, 1.0)
    np.testing.assert_array_equal(np.asarray(hard.failure_probability(jnp.array([0.99, 1.0]))), [0.0, 1.0])
    dec = PG.HazardZone(0.25, 0.75, increasing=False)
    np.testing.assert_allclose(np.asarray(dec.failure_probability(jnp.array([1.0, 0.75, 0.5, 0.25, 0.0]))), [0, 0, 0.5, 1, 1])


@pytest.mark.parametrize("increasing", [True, False])
def test_predict_rul_deterministic_ramp(increasing, getkey):
    # no noise, x rises (falls) by 0.125 per hour from 0.5 (-0.5): with the zone [0.75, 1.25]
    # x(k) = 0.5 + 0.125 k enters the zone at k = 2 and leaves it at k = 6:
    # P(fail by k) = clip((x(k) - 0.75) / 0.5) = 0, 0, 0.25, 0.5, 0.75, 1, 1, ...
    s = 1.0 if increasing else -1.0
    model = PG.ExpressionDegradation(
        PG.linear_trend, x0_mean=0.5 * s, x0_std=0.0, theta_mean=[0.125 * s], theta_std=[0.0],
        sigma_x=0.0, sigma_theta=[0.0], sigma_y=0.1,
    )
    hz = PG.HazardZone(0.75, 1.25) if increasing else PG.HazardZone(-1.25, -0.75, increasing=False)
    pf = PG.SIRParticleFilter(model, 4000)
    state = pf.init(getkey(), 0.0)
    r = PG.predict_rul(model, getkey(), state, hz, dt=1.0, n_steps=10, horizon=4.0)
    np.testing.assert_allclose(np.asarray(r.cdf[:7]), [0, 0, 0.25, 0.5, 0.75, 1.0, 1.0], atol=1e-12)
    assert float(r.prob_fail_horizon) == pytest.approx(0.5)
    # samples: RUL in {3, 4, 5, 6} h with probability 1/4 each
    vals, counts = np.unique(np.asarray(r.samples), return_counts=True)
    np.testing.assert_array_equal(vals, [3.0, 4.0, 5.0, 6.0])
    np.testing.assert_allclose(counts / 4000, 0.25, atol=5 * math.sqrt(0.25 * 0.75 / 4000))
    assert float(r.censored) == 0.0
    if increasing:  # (one orientation suffices) a horizon that is too short censors everything at K dt
        r2 = PG.predict_rul(model, getkey(), state, hz, dt=1.0, n_steps=2)
        assert float(r2.censored) == pytest.approx(1.0) and float(r2.mean) == pytest.approx(2.0)


# ------------------------------------------------------------------------------------------
# missing data, collapse, transformations
# ------------------------------------------------------------------------------------------


def _small_problem(getkey, t_n=12):
    model = exp_model()
    truth = simulate_truth(model, getkey(), t_n - 1)
    ys = truth[:, 0] + 0.03 * jax.random.normal(getkey(), (t_n,), jnp.float64)
    return model, jnp.arange(t_n, dtype=jnp.float64), ys


def test_missing_measurements_are_skipped_and_counted(getkey):
    model, times, ys = _small_problem(getkey)
    ys = ys.at[3].set(jnp.nan).at[7].set(jnp.inf)
    pf = PG.SIRParticleFilter(model, 500, ess_threshold=0.0)  # never resample: weights traceable
    out = PG.run_filter(pf, getkey(), times, ys, keep_states=True)
    assert int(out.n_missing) == 2
    np.testing.assert_array_equal(np.asarray(out.info.missing), np.isin(np.arange(12), [3, 7]))
    lw = out.states.log_weights
    np.testing.assert_array_equal(np.asarray(lw[3]), np.asarray(lw[2]))  # no update at step 3
    assert not np.array_equal(np.asarray(lw[4]), np.asarray(lw[3]))
    assert float(out.info.log_likelihood[3]) == 0.0
    assert np.all(np.isfinite(np.asarray(out.mean)))


def test_weight_collapse_detected_and_recovered(getkey):
    jitter = 0.1  # the recovery jitters the particles by 0.1 of their spread
    model, times, ys = _small_problem(getkey)
    ys = ys.at[5].set(1e300)  # ((y - x) / sigma)^2 overflows: every likelihood is 0
    pf = PG.SIRParticleFilter(model, 500, jitter=jitter)
    out = PG.run_filter(pf, getkey(), times, ys, keep_states=True)
    assert int(out.n_collapsed) == 1 and bool(out.info.collapsed[5])
    lw5 = np.asarray(out.states.log_weights[5])
    np.testing.assert_allclose(lw5, -math.log(500))
    assert np.all(np.isfinite(np.asarray(out.mean)))
    # the filter recovers: the last estimate is close to a run without the outlier
    clean = PG.run_filter(pf, getkey(), times, ys.at[5].set(jnp.nan))
    assert abs(float(out.mean[-1, 0] - clean.mean[-1, 0])) < 3 * float(clean.std[-1, 0])


def test_jit_scan_matches_python_loop(getkey):
    # the jitted lax.scan against an eager Python loop over the un-jitted step kernel
    model, times, ys = _small_problem(getkey, t_n=4)
    # noise_block=0: each step draws its own noise, the stream of the step kernel
    pf = PG.SIRParticleFilter(model, 32, ess_threshold=0.9, noise_block=0)
    key = getkey()
    jitted = PG.run_filter(pf, key, times, ys)
    k_init, k_steps = jax.random.split(key)
    state = pf.init(k_init, times[0], dtype=times.dtype)
    means, n_res = [], 0
    for k, t, y in zip(jax.random.split(k_steps, 4), times, ys):
        # the reported moments are those of the updated particles before resampling: recompute
        # them from the step's own propagation and weights (same key -> same particles)
        k_prop = jax.random.split(k, 3)[0]
        z = pf.propagate(k_prop, state.particles, state.t, t - state.t)
        ll = jax.vmap(model.log_likelihood, in_axes=(None, 1, None))(y, z, t)
        lw = state.log_weights + ll
        means.append(PG.weighted_moments(z, lw - jax.scipy.special.logsumexp(lw))[0])
        state, info = pf.step(k, state, t, y)
        n_res += int(info.resampled)
    np.testing.assert_allclose(np.stack(means), np.asarray(jitted.mean), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(float(state.log_evidence), float(jitted.state.log_evidence), rtol=1e-10)
    assert n_res == int(jitted.n_resampled) > 0


def test_vmap_matches_loop(getkey):
    model, times, _ = _small_problem(getkey, t_n=6)
    n_units = 3
    truth = jax.vmap(lambda k: simulate_truth(model, k, 5))(jax.random.split(getkey(), n_units))
    ys = truth[:, :, 0] + 0.03 * jax.random.normal(getkey(), (n_units, 6), jnp.float64)
    tt = jnp.broadcast_to(times, (n_units, 6))
    pf = PG.SIRParticleFilter(model, 64, resampling="stratified")
    keys = jax.random.split(getkey(), n_units)
    batch = PG.run_filter_batch(pf, keys, tt, ys)
    chunked = PG.run_filter_batch(pf, keys, tt, ys, batch_size=2)  # lax.map over chunks, with a remainder
    for u in range(n_units):
        single = PG.run_filter(pf, keys[u], times, ys[u])
        np.testing.assert_allclose(np.asarray(batch.mean[u]), np.asarray(single.mean), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(chunked.mean[u]), np.asarray(single.mean), rtol=1e-10, atol=1e-12)
        assert int(batch.n_resampled[u]) == int(single.n_resampled)


def test_single_trace(getkey):
    model, times, ys = _small_problem(getkey, t_n=6)
    pf = PG.SIRParticleFilter(model, 32)

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def f(k, y):
        return PG.run_filter(pf, k, times, y).mean

    f(getkey(), ys)
    f(getkey(), ys + 0.01)


def test_float32_matches_float64(getkey):
    model, times, ys = _small_problem(getkey, t_n=30)
    n = 2000
    key = getkey()
    out64 = PG.run_filter(PG.SIRParticleFilter(model, n), key, times, ys)
    m32 = model.astype(jnp.float32)
    out32 = PG.run_filter(PG.SIRParticleFilter(m32, n), key, times.astype(jnp.float32), ys.astype(jnp.float32))
    assert out32.mean.dtype == jnp.float32
    # different random streams (fast float32 normals): agreement within the Monte Carlo error
    # (~ std / sqrt(ESS)), bounded here by 0.1 posterior std
    d = np.abs(np.asarray(out32.mean[-1], np.float64) - np.asarray(out64.mean[-1]))
    assert np.all(d < 0.1 * np.asarray(out64.std[-1])), (d, np.asarray(out64.std[-1]))
    hz32 = PG.HazardZone(1.0, 1.0, dtype=jnp.float32)
    r = PG.predict_rul(m32.with_frozen_params(), getkey(), out32.state, hz32, dt=1.0, n_steps=200)
    assert r.mean.dtype == jnp.float32 and np.isfinite(float(r.mean))


def test_bad_times_raise(getkey):
    model, times, ys = _small_problem(getkey, t_n=6)
    pf = PG.SIRParticleFilter(model, 16)
    with pytest.raises(ValueError, match="times must be strictly increasing"):
        PG.run_filter(pf, getkey(), jnp.flip(times), ys)
    with pytest.raises(ValueError, match="must both be"):
        PG.run_filter(pf, getkey(), times, ys[:3])
    state = pf.init(getkey(), 0.0)
    with pytest.raises(ValueError, match="H_lb <= H_up"):
        PG.predict_rul(model, getkey(), state, PG.HazardZone(1.0, 0.5), dt=1.0, n_steps=3)
    with pytest.raises(ValueError, match="dt must be"):
        PG.predict_rul(model, getkey(), state, PG.HazardZone(0.5, 1.0), dt=0.0, n_steps=3)


def test_figures(tmp_path):
    from ehsa_jax import plots as PL

    rng = np.random.default_rng(0)
    times = np.arange(10.0, 90.0, 10.0)
    t_eol = 100.0
    samples = (t_eol - times)[:, None] * (1.0 + 0.1 * rng.standard_normal((times.size, 300)))
    weights = rng.random((times.size, 300))
    paths = [
        PL.plot_alpha_lambda(str(tmp_path / "al.png"), times, samples, weights, t_eol, alpha=0.2),
        PL.plot_alpha_lambda(str(tmp_path / "al_mean.png"), times, samples, weights, t_eol, point="mean"),
        PL.plot_rul_pdf(str(tmp_path / "sub" / "pdf.png"), times[::3], samples[::3], None, t_eol=t_eol),
        PL.plot_degradation_fit(
            str(tmp_path / "fit.png"), times, 0.1 * np.exp(0.02 * times), lambda t: 0.1 * np.exp(0.02 * t),
            hazard=(0.5, 0.6), t_max=120.0,
        ),
    ]
    for p in paths:
        with open(p, "rb") as f:
            head = f.read(8)
        assert head == b"\x89PNG\r\n\x1a\n"
        assert os.path.getsize(p) > 5000  # a drawn figure, not an empty canvas
    with pytest.raises(ValueError, match="point = 'mode'; allowed"):
        PL.plot_alpha_lambda(str(tmp_path / "bad.png"), times, samples, weights, t_eol, point="mode")
