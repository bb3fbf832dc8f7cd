"""Bulk process noise in run_filter: the same filter, deterministic by seed, same noise statistics.

run_filter draws the process noise of a block of steps in one call before those steps run
(``SIRParticleFilter.noise_block``). These tests pin that path against a hand-written loop over
the step kernel, check the draws it feeds the model (mean, variance, kurtosis, independence
across steps, particles and batch members) and that every block size gives the same filter.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import prognosis as PG


def walk_model(dtype=jnp.float64, sigma_x=0.5):
    # linear trend with the slope frozen at 0: x is a pure random walk, dx = sigma_x sqrt(dt) e
    return PG.ExpressionDegradation(
        PG.linear_trend, x0_mean=0.0, x0_std=1.0, theta_mean=[0.0], theta_std=[0.0],
        sigma_x=sigma_x, sigma_theta=[0.0], sigma_y=1.0, param_walk=False, dtype=dtype,
    )


def increments(out, times):
    """Standardised process-noise draws e_k = (x_k - x_{k-1}) / (sigma sqrt(dt)) from kept states, (T-1, N)."""
    x = np.asarray(out.states.particles[..., 0, :], np.float64)  # (T, N)
    dt = np.diff(np.asarray(times, np.float64))[:, None]
    return np.diff(x, axis=0) / (0.5 * np.sqrt(dt))


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("block", [None, 3])
def test_bulk_noise_statistics(dtype, block, getkey):
    # all measurements missing: prediction only, weights stay uniform, nothing is resampled,
    # so the particles' increments are exactly the process noise the filter drew
    t_n, n = 8, 20000
    times = jnp.asarray(np.cumsum(np.r_[0.0, np.linspace(0.5, 2.0, t_n - 1)]), dtype)
    ys = jnp.full((t_n,), jnp.nan, dtype)
    pf = PG.SIRParticleFilter(walk_model(dtype), n, noise_block=block)
    out = PG.run_filter(pf, getkey(), times, ys, keep_states=True)
    assert int(out.n_resampled) == 0 and int(out.n_missing) == t_n
    e = increments(out, times)  # (7, N)
    m = e.size
    assert abs(e.mean()) < 5 / math.sqrt(m)
    assert abs(e.var() - 1.0) < 5 * math.sqrt(2 / m)
    assert abs(np.mean(e**4) - 3.0) < 5 * math.sqrt(96 / m)
    # per step: unit variance at every step (a block's draws are not reused across its steps)
    assert np.all(np.abs(e.var(axis=1) - 1.0) < 5 * math.sqrt(2 / n))
    # independence across steps (lag-1 and across the block boundary) and across particles
    c_steps = np.corrcoef(e)[np.triu_indices(t_n - 1, 1)]
    assert np.max(np.abs(c_steps)) < 5 / math.sqrt(n), c_steps
    c_part = np.mean(e[:, :-1] * e[:, 1:])
    assert abs(c_part) < 5 / math.sqrt(m)


def test_bulk_noise_independent_across_batch_and_deterministic(getkey):
    t_n, n, u = 5, 4000, 3
    times = jnp.broadcast_to(jnp.arange(t_n, dtype=jnp.float32), (u, t_n))
    ys = jnp.full((u, t_n), jnp.nan, jnp.float32)
    pf = PG.SIRParticleFilter(walk_model(jnp.float32), n, noise_block=None)
    keys = jax.random.split(getkey(), u)
    out = PG.run_filter_batch(pf, keys, times, ys, keep_states=True)
    e = np.stack([increments(jax.tree.map(lambda a: a[i], out), times[i]) for i in range(u)])  # (U, T-1, N)
    for i in range(u):
        for j in range(i + 1, u):
            c = np.mean(e[i] * e[j])
            assert abs(c) < 5 / math.sqrt(e[i].size), (i, j, c)
    # the same key gives the same run, batched or alone; another key another run
    again = PG.run_filter(pf, keys[1], times[1], ys[1], keep_states=True)
    np.testing.assert_array_equal(np.asarray(again.states.particles), np.asarray(out.states.particles[1]))
    other = PG.run_filter(pf, getkey(), times[1], ys[1], keep_states=True)
    assert not np.array_equal(np.asarray(other.states.particles), np.asarray(again.states.particles))


@pytest.mark.parametrize("block", [2, 3, 7])
def test_bulk_path_matches_hand_written_loop(block, getkey):
    # the scan over blocks against a Python loop over the step kernel fed the same bulk draws
    model = PG.ExpressionDegradation(
        PG.exponential_trend, x0_mean=0.1, x0_std=0.02, theta_mean=[0.1, 0.02], theta_std=[0.02, 0.003],
        sigma_x=0.004, sigma_theta=[2e-4, 2e-5], sigma_y=0.03,
    )
    t_n, n = 7, 64
    times = jnp.arange(t_n, dtype=jnp.float64)
    ys = 0.1 + 0.1 * (jnp.exp(0.02 * times) - 1.0) + 0.03 * jax.random.normal(getkey(), (t_n,), jnp.float64)
    pf = PG.SIRParticleFilter(model, n, ess_threshold=0.9, noise_block=block)
    key = getkey()
    out = PG.run_filter(pf, key, times, ys)
    k_init, k_steps, k_noise = jax.random.split(key, 3)
    state = pf.init(k_init, times[0], dtype=times.dtype)
    step_keys = jax.random.split(k_steps, t_n)
    n_full, rest = divmod(t_n, block)
    blk_keys = jax.random.split(k_noise, n_full + (rest > 0))
    means = []
    for b, start in enumerate(range(0, t_n, block)):
        size = min(block, t_n - start)
        eps = model.process_noise.sample(blk_keys[b], (size, model.noise_dim, n), jnp.float64)
        for j in range(size):
            k = start + j
            state, _, mean, _ = pf._step(step_keys[k], state, times[k], ys[k], eps[j])
            means.append(mean)
    np.testing.assert_allclose(np.stack(means), np.asarray(out.mean), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(float(state.log_evidence), float(out.state.log_evidence), rtol=1e-10)
    assert int(out.n_resampled) > 0


def test_block_sizes_give_the_same_posterior(getkey):
    # per-step, blocked and whole-run noise: different streams, the same filter (posterior mean
    # and std of x within the Monte Carlo error over seeds)
    model = PG.ExpressionDegradation(
        PG.linear_trend, x0_mean=1.0, x0_std=0.5, theta_mean=[0.2], theta_std=[0.1],
        sigma_x=0.05, sigma_theta=[0.01], sigma_y=0.2,
    )
    t_n, n, seeds = 12, 500, 24
    times = jnp.arange(t_n, dtype=jnp.float64) * 0.5
    ys = 1.0 + 0.2 * times + 0.2 * jax.random.normal(getkey(), (t_n,), jnp.float64)
    res = {}
    for block in (0, 5, None):
        pf = PG.SIRParticleFilter(model, n, noise_block=block)
        keys = jax.random.split(getkey(), seeds)
        out = jax.jit(jax.vmap(lambda k: PG.run_filter(pf, k, times, ys)))(keys)
        res[block] = (np.asarray(out.mean[:, -1]), np.asarray(out.std[:, -1]))
    ref_m, ref_s = res[0]
    for block in (5, None):
        m, s = res[block]
        # difference of two seed-averages, in units of its standard error
        se = np.sqrt(ref_m.var(axis=0) / seeds + m.var(axis=0) / seeds)
        assert np.all(np.abs(m.mean(axis=0) - ref_m.mean(axis=0)) < 5 * se + 1e-3 * ref_s.mean(axis=0)), block
        assert np.allclose(s.mean(axis=0), ref_s.mean(axis=0), rtol=0.05), block


def test_noise_block_validated():
    with pytest.raises(ValueError, match="noise_block"):
        PG.SIRParticleFilter(walk_model(), 10, noise_block=-1)
    with pytest.raises(ValueError, match="noise_block"):
        PG.SIRParticleFilter(walk_model(), 10, noise_block=2.5)
