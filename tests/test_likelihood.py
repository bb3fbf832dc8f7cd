"""The rig's likelihood: the noise model of a known process, the quantisers as noise, a unit of known
truth calibrated from a rig with noise and converters in the loop; NUTS coverage on a problem whose
exact posterior is known."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from ehsa_jax import calibration as CAL
from ehsa_jax import rig as RG
from ehsa_jax.calibration import full_model as FM
from ehsa_jax.calibration import likelihood as LK
from ehsa_jax.config import nominal


def test_dithered_adds_the_quantisation_variance():
    base = nominal(jnp.float64)
    d = LK.dithered(base)
    q = 2 * float(base.sensors.lvdt_range) / 2 ** float(base.sensors.lvdt_bits)
    assert float(d.sensors.lvdt_noise) == pytest.approx(np.hypot(float(base.sensors.lvdt_noise), q / np.sqrt(12)))
    sig = RG.sensor_sigma(base)
    for name, ch in (("lvdt_noise", "lvdt"), ("lvt_noise", "spool_lvt"), ("dp_noise", "dp"),
                     ("current_noise", "coil_current")):
        assert float(getattr(d.sensors, name)) == pytest.approx(sig[ch], rel=1e-12)  # the rig's channel sigma
    assert float(d.sensors.voltage_noise) == float(base.sensors.voltage_noise)


def _var1(rng, a, chol, m, t):
    """Realisations (m, t, 8) of d_t = A d_{t-1} + L e_t from rest."""
    d = np.zeros((m, t, 8))
    for k in range(1, t):
        d[:, k] = d[:, k - 1] @ a.T + rng.normal(size=(m, 8)) @ chol.T
    return d


def test_noise_model_of_a_known_process():
    """VAR(1) deviations of known coefficients and innovations: BIC picks order 1, the coefficients come
    back, and the whitened residuals of a fresh realisation are white with unit variance."""
    rng = np.random.default_rng(7)
    a = np.diag(np.linspace(0.2, 0.9, 8))
    a[3, 0] = -0.8  # a current-like channel driven by a lagged position-like one
    chol = np.tril(rng.normal(0.0, 0.2, (8, 8)), -1) + np.diag(np.linspace(0.5, 2.0, 8))
    m, t = 32, 400
    sigma = np.array([2.0, 1.0, 3.0, 0.5])
    y0 = rng.normal(size=(1, t, 2, 4))
    real = y0 + 0.01 + _var1(rng, a, chol, m, t).reshape(m, 1, t, 2, 4) * sigma
    nm = LK.fit_noise_model(real, y0, sigma, np.array([t]))
    assert np.asarray(nm.order).tolist() == [1]
    # Least-squares standard errors of the coefficients, sqrt(S_ii (Γ⁻¹)_jj / n), with Γ the
    # stationary covariance of the process (Γ = A Γ Aᵀ + S): from 0.001 to 0.038 here.
    s_innov = chol @ chol.T
    gamma = scipy.linalg.solve_discrete_lyapunov(a, s_innov)
    se = np.sqrt(np.outer(np.diag(s_innov), np.diag(np.linalg.inv(gamma))) / (m * (t - LK.MAX_ORDER)))
    err = np.abs(np.asarray(nm.coef)[0, 0] - a) / se
    assert err.max() < 4.5, (err.max(), np.unravel_index(err.argmax(), err.shape))
    # the shift is the realisations' mean less y0; its mean over ticks and channels is the 0.01 put
    # in, within 4 standard errors of the mean over 32 realisations
    np.testing.assert_allclose(np.asarray(nm.shift), real.mean(0) - y0, rtol=0, atol=1e-12)
    per_real = (real - y0).mean(axis=(1, 2, 3, 4))
    assert abs(per_real.mean() - 0.01) < 4 * per_real.std(ddof=1) / np.sqrt(m), (per_real.mean(), per_real.std())
    fresh = _var1(rng, a, chol, 20, t)
    w = np.asarray(jax.vmap(lambda r: LK.whiten(nm, r[None]))(jnp.asarray(fresh)))[:, 0]
    var = w[:, 20:].var(axis=(0, 1))
    np.testing.assert_allclose(var, (m - 1) / (m + 1), rtol=0.12)  # the (M + 1)/(M - 1) allowance
    lag1 = np.mean(w[:, 21:] * w[:, 20:-1], axis=(0, 1)) / var
    assert np.max(np.abs(lag1)) < 0.05, lag1
    cross = np.corrcoef(w[:, 20:].reshape(-1, 8).T) - np.eye(8)
    assert np.max(np.abs(cross)) < 0.05


@pytest.mark.slow
def test_likelihood_on_a_unit_of_known_truth(tmp_path, getkey):
    """A unit on the rig (RK4, noise and converters in the loop, outliers), three parameters:
    calibrated with the rig's likelihood the truth lies within 3.5 posterior sds of each estimate,
    and at the truth the whitened residuals of every test have unit spread."""
    names = ("actuator[0].metering.cd", "actuator[0].spool.f_coulomb", "actuator[0].first_stage.x_j0")
    tests = (RG.RigTest("sine", False, 0, "sine", 1e-3, 3.0, duration=0.3),
             RG.RigTest("step", False, 0, "step", 2e-3, duration=0.3),
             RG.RigTest("flow", True, 0, "current_sine", 2e-3, 3.0, duration=0.3))
    _, truth = RG.generate(jax.random.key(20261225), tmp_path / "u.npz", names=names, tests=tests)
    rig = RG.load_rig(tmp_path / "u.npz")
    prob = CAL.make_problem(rig, names)
    res = CAL.fit(prob, getkey(), n_starts=1, lm_iters=8, n_mc=24, noise_passes=2)
    lin = CAL.linearise(res.problem, res.z)
    cov, _ = CAL.laplace(res.problem, lin)
    idf = CAL.identifiability(res.problem, lin, cov)["params"]
    for k, n in enumerate(names):
        z = (res.theta[k] - truth[n]) / idf[n]["laplace_sd"]
        assert abs(z) < 3.5, (n, res.theta[k], truth[n], z)
    zt = CAL.to_unconstrained(prob.space, jnp.asarray([truth[n] for n in names]))
    w = np.asarray(CAL.problem._residuals_jit(res.problem, zt)).reshape(rig.n_tests, rig.n_ticks, 8)
    for b in range(rig.n_tests):
        spread = 1.4826 * np.median(np.abs(w[b, 50:] - np.median(w[b, 50:], axis=0)), axis=0)
        np.testing.assert_allclose(spread, 1.0, atol=0.2, err_msg=rig.tests[b])


class _Gauss(eqx.Module):
    """Log posterior of z ~ N(0, I), y ~ N(A z, I) over x, z = mu + chol x."""

    a: jax.Array
    y: jax.Array
    mu: jax.Array
    chol: jax.Array

    def __call__(self, x):
        z = self.mu + self.chol @ x
        return -0.5 * jnp.sum((self.a @ z - self.y) ** 2) - 0.5 * jnp.sum(z * z)


def test_full_sampler_covers_an_exact_posterior():
    """The full model's NUTS engine (warm start, dual-averaging step size, chains one after the other)
    on linear-Gaussian problems whose posterior is exact: over 100 data sets of 4 parameters the 50 %
    and 95 % intervals hold the true values at their rates (400 intervals: the bands are 4 binomial
    sds), as often as the exact posterior's own intervals do on the same data sets, and the draws'
    mean and sd match the exact posterior's."""
    rng = np.random.default_rng(11)
    n = 4
    a = rng.normal(size=(12, n)) * np.array([30.0, 3.0, 1.0, 0.3])  # posterior sds from 0.03 to 0.96
    in50, in95, err_mean, sd_ratio, exact50, exact95 = [], [], [], [], [], []
    for rep in range(100):
        zt = rng.normal(size=n)
        y = a @ zt + rng.normal(size=12)
        cov = np.linalg.inv(a.T @ a + np.eye(n))
        mu = cov @ (a.T @ y)
        chol = np.linalg.cholesky(cov)
        # the sampler runs in x, z = mu + chol x, from a mass matrix that is off by 30 %
        dens = _Gauss(jnp.asarray(a), jnp.asarray(y), jnp.asarray(mu), jnp.asarray(chol))
        pos, acc, div, info = FM.nuts_chains(dens, 1.3 * np.eye(n), 0.8, jax.random.key(rep), rng.normal(size=(2, n)),
                                             n_warmup=25, n_samples=200)
        z = mu + pos.reshape(-1, n) @ chol.T
        q = np.quantile(z, [0.025, 0.25, 0.75, 0.975], axis=0)
        in95.append((q[0] <= zt) & (zt <= q[3]))
        in50.append((q[1] <= zt) & (zt <= q[2]))
        sd = np.sqrt(np.diag(cov))
        exact50.append(np.abs(zt - mu) <= 0.6744897501960817 * sd)
        exact95.append(np.abs(zt - mu) <= 1.959963984540054 * sd)
        err_mean.append((z.mean(0) - mu) / sd)
        sd_ratio.append(z.std(0) / sd)
        assert not div.any() and 0.6 < np.mean(acc) < 0.98
    assert 0.4 <= np.mean(in50) <= 0.6 and 0.9 <= np.mean(in95) <= 0.99, (np.mean(in50), np.mean(in95))
    # the intervals differ from the exact ones only by the draws' own error
    assert abs(np.mean(in50) - np.mean(exact50)) <= 0.05 and abs(np.mean(in95) - np.mean(exact95)) <= 0.03
    assert np.sqrt(np.mean(np.square(err_mean))) < 0.15
    assert 0.9 < np.mean(sd_ratio) < 1.1


def test_forward_gradient_is_the_gradient():
    def f(z):
        return jnp.sum(jnp.sin(z) * z**2) + z[0] * z[1]

    z = jnp.asarray([0.3, -1.2, 2.0])
    np.testing.assert_allclose(np.asarray(jax.grad(FM.forward_gradient(f))(z)), np.asarray(jax.grad(f)(z)),
                               rtol=1e-12)
