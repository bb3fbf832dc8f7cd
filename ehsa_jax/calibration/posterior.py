"""Identifiability (Gauss-Newton Fisher information) and the NUTS posterior on the linearised residuals."""

from __future__ import annotations

import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from .. import rig as RG
from .problem import Problem, _residuals_and_jacobian, _residuals_jit, irls_weights, rho
from .space import log_prior, to_physical, to_scale, to_unconstrained

FLAG_SHRINK = 0.5  # posterior sd / prior sd above this: not identifiable from these tests
FLAG_CORR = 0.95  # |correlation| above this: flagged as correlated
FLAG_EDGE = 0.02  # within 2 % of the box width of an edge: flagged "at bound"


class Linearisation(NamedTuple):
    """Residuals and Jacobian at the optimum, grouped for the tempered likelihood."""

    z: np.ndarray  # (n,)
    r: np.ndarray  # (N,)
    jac: np.ndarray  # (N, n)
    group: np.ndarray  # (N,) int: group index (test, actuator, channel)
    scale: np.ndarray  # (G,) robust residual spread per group at the optimum (diagnostic; ~1 after `rescale`)
    temper: np.ndarray  # (G,) effective-sample fraction per group (diagnostic)
    group_names: list[str]
    tau: float  # global temper: effective / actual number of residuals


def linearise(prob: Problem, z) -> Linearisation:
    """Jacobian (forward mode) and residual statistics per group at ``z``.

    With the rig's likelihood (``prob.noise``) the residuals are whitened and the temper is 1;
    without it, each group's effective-sample fraction (1 − ρ1)/(1 + ρ1) from the lag-1
    autocorrelation of its residuals tempers the likelihood (package doc).
    """
    z = jnp.asarray(z, prob.base.dtype)
    r, jac = _residuals_and_jacobian(prob, z)
    r, jac = np.asarray(r), np.asarray(jac)
    b, t, a, c = prob.batch.data.shape
    rr = r.reshape(b, t, a, c)
    grp = np.broadcast_to(np.arange(b * a * c).reshape(b, 1, a, c), rr.shape).reshape(-1)
    scale, temper, names = [], [], []
    for ib in range(b):
        n_b = prob.batch.lengths[ib]
        for ia in range(a):
            for ic in range(c):
                x = rr[ib, :n_b, ia, ic]
                med = np.median(x)
                s = 1.4826 * np.median(np.abs(x - med))
                s = max(s, np.std(np.clip(x, med - 3 * s, med + 3 * s)) if s > 0 else 0.0, 1e-3)
                xc = np.clip(x, -3 * s, 3 * s)
                xc = xc - xc.mean()
                den = float(np.sum(xc * xc))
                rho1 = float(np.sum(xc[1:] * xc[:-1]) / den) if den > 0 else 0.0
                rho1 = min(max(rho1, 0.0), 0.999)
                scale.append(s)
                temper.append(1.0 if prob.noise is not None else max((1.0 - rho1) / (1.0 + rho1), 1.0 / len(x)))
                names.append(f"{prob.batch.tests[ib]}/act{ia + 1}/{RG.CHANNELS[ic]}")
    temper = np.asarray(temper)
    # Residuals past a test's length are zero with zero Jacobian rows: they carry nothing.
    tau = float(np.sum(temper * np.repeat(np.asarray(prob.batch.lengths), a * c)) / prob.batch.n_valid / (a * c))
    return Linearisation(np.asarray(z), r, jac, grp, np.asarray(scale), temper, names, tau)


class Surrogate(NamedTuple):
    """Sufficient statistics of the linearised likelihood (fixed shapes: one compilation for all units)."""

    z0: jax.Array  # (n,)
    g: jax.Array  # (n,)
    h: jax.Array  # (n, n)
    r_out: jax.Array  # (K,) the K largest |residuals| at the optimum
    j_out: jax.Array  # (K, n)
    tau: jax.Array  # ()


def surrogate(prob: Problem, lin: Linearisation, outlier_fraction: float = 0.01) -> Surrogate:
    r"""Sufficient statistics of the linearised, tempered robust likelihood.

    The ``outlier_fraction`` largest residuals at the optimum enter through the robust loss
    itself; all others (well inside its quadratic part: the posterior moves them by a small
    fraction of δ) through $\tfrac12\sum (r^* + J\,\delta z)^2 = c + g^\top\delta z + \tfrac12\delta z^\top H\,\delta z$,
    so that one evaluation costs ~n² instead of N n.
    """
    r, jac = lin.r, lin.jac
    k = max(1, int(outlier_fraction * r.shape[0]))
    order = np.argsort(-np.abs(r))
    out, inl = order[:k], order[k:]
    ji, ri = jac[inl], r[inl]
    return Surrogate(jnp.asarray(lin.z), jnp.asarray(lin.tau * (ji.T @ ri)), jnp.asarray(lin.tau * (ji.T @ ji)),
                     jnp.asarray(r[out]), jnp.asarray(jac[out]), jnp.asarray(lin.tau))


def surrogate_logdensity(prob: Problem, sur: Surrogate, z):
    """Log posterior of ``z`` under the linearised likelihood (`surrogate`) and the prior."""
    dz = z - sur.z0
    quad = sur.g @ dz + 0.5 * dz @ (sur.h @ dz)
    ro = sur.r_out + sur.j_out @ dz
    return -quad - sur.tau * jnp.sum(rho(prob, ro)) + log_prior(prob.space, z)


def laplace(prob: Problem, lin: Linearisation):
    r"""Gauss-Newton Hessian of the tempered log posterior at the optimum, in ``z``.

    **Returns:** ``(cov_z (n,n), fisher_z (n,n))``: the Laplace covariance and the data part (Fisher).
    """
    w = lin.tau * np.asarray(irls_weights(prob, jnp.asarray(lin.r)))
    fisher = lin.jac.T @ (lin.jac * w[:, None])
    hp = np.asarray(jax.hessian(lambda z: -log_prior(prob.space, z))(jnp.asarray(lin.z)))
    # A parameter pushed into the flat tail of its sigmoid has a vanishing Hessian: floor the
    # eigenvalues so that its (meaningless) variance stays finite; it is flagged "at_bound".
    evals, evecs = np.linalg.eigh(0.5 * (fisher + hp + (fisher + hp).T))
    evals = np.maximum(evals, 1e-10 * max(evals.max(), 1e-300))
    cov = (evecs / evals) @ evecs.T
    return cov, fisher


def physical_jacobian(prob: Problem, z):
    """dθ/dz at ``z`` (diagonal), ``(n,)``."""
    return np.asarray(jax.jacfwd(lambda q: to_physical(prob.space, q))(jnp.asarray(z)).diagonal())


@eqx.filter_jit
def _nuts_chains(prob: Problem, sur: Surrogate, chol, free, k_adapt, k_sample, x_init, n_warmup: int, n_samples: int):
    """Window adaptation + NUTS sampling, vmapped over chains (one compilation per problem shape).

    The chains run in the coordinates x of ``z = z* + chol x`` (``chol`` the Cholesky factor of the
    Laplace covariance), where the posterior is close to a standard normal: blackjax's adaptation
    shrinks its mass-matrix estimate towards 1e-3 I, which in z, where posterior sds are 1e-4 to
    1e-2, swamps the estimate (step sizes fell to 0.03 and trajectories to 15 leapfrog steps).
    Parameters with ``free`` False are held at the optimum: their coordinates carry a standard
    normal that the likelihood ignores (fixed shapes whatever the mask).
    **Returns:** positions in z, acceptance rates, divergences, tuned step sizes and inverse mass
    matrices (in x).
    """
    import blackjax

    def logdensity(x):
        z = sur.z0 + chol @ x
        zz = jnp.where(free, z, sur.z0)
        return surrogate_logdensity(prob, sur, zz) - 0.5 * jnp.sum(jnp.where(free, 0.0, x * x))

    adapt = blackjax.window_adaptation(blackjax.nuts, logdensity, is_mass_matrix_diagonal=False,
                                       initial_inverse_mass_matrix=jnp.eye(chol.shape[0], dtype=chol.dtype))

    def run_chain(k_a, k_s, x_i):
        (state, tuned), _ = adapt.run(k_a, x_i, num_steps=n_warmup)
        kernel = blackjax.nuts(logdensity, **tuned).step

        def one(st, k):
            st, info = kernel(k, st)
            return st, (sur.z0 + st.position @ chol.T, info.acceptance_rate, info.is_divergent)

        _, (pos, acc, div) = jax.lax.scan(one, state, jr.split(k_s, n_samples))
        return pos, acc, div, tuned["step_size"], tuned["inverse_mass_matrix"]

    return jax.vmap(run_chain)(k_adapt, k_sample, x_init)


class Posterior(NamedTuple):
    """NUTS posterior over the calibrated parameters."""

    samples: np.ndarray  # (chains, draws, n) physical values
    mean: np.ndarray  # (n,)
    lo: np.ndarray  # (n,) 2.5 % quantile
    hi: np.ndarray  # (n,) 97.5 % quantile
    rhat: np.ndarray  # (n,)
    ess: np.ndarray  # (n,)
    accept: float
    divergences: int
    wall_s: float
    step_size: np.ndarray | None = None  # (chains,) tuned NUTS step size
    inverse_mass_matrix: np.ndarray | None = None  # (chains, n, n) tuned, in the sampler's x
    z_samples: np.ndarray | None = None  # (chains, draws, n) unconstrained
    chol: np.ndarray | None = None  # (n, n): the sampler's coordinates, z = z* + chol x


def free_mask(lin: Linearisation) -> np.ndarray:
    """``(n,)`` bool: the parameters sampled; those within `FLAG_EDGE` of a box edge are held.

    A parameter at its box edge sits in the flat tail of its sigmoid, where the posterior in z is
    improper in practice (chains drift, R-hat explodes): it is held at its estimate (and flagged
    "at_bound" by `identifiability`).
    """
    u = np.asarray(jax.nn.sigmoid(jnp.asarray(lin.z)))
    return (u > FLAG_EDGE) & (u < 1 - FLAG_EDGE)


def summarise(prob: Problem, pos, free, acc, div, t0: float, step_size=None, inv_mass=None, chol=None) -> Posterior:
    """A `Posterior` from chains of unconstrained positions ``pos`` ``(chains, draws, n)`` (held
    coordinates already at their estimate)."""
    from blackjax.diagnostics import effective_sample_size, potential_scale_reduction

    pos = jnp.asarray(pos)
    theta = np.asarray(jax.vmap(jax.vmap(lambda q: to_physical(prob.space, q)))(pos))
    rhat = np.asarray(potential_scale_reduction(jnp.asarray(theta)))
    ess = np.asarray(effective_sample_size(jnp.asarray(theta)))
    rhat = np.where(free, rhat, np.nan)  # held parameters have no chain statistics
    ess = np.where(free, ess, np.nan)
    flat = theta.reshape(-1, theta.shape[-1])
    return Posterior(theta, flat.mean(0), np.quantile(flat, 0.025, axis=0), np.quantile(flat, 0.975, axis=0),
                     rhat, ess, float(np.mean(acc)), int(np.sum(div)), time.time() - t0,
                     None if step_size is None else np.asarray(step_size),
                     None if inv_mass is None else np.asarray(inv_mass), np.asarray(pos),
                     None if chol is None else np.asarray(chol))


def posterior(prob: Problem, lin: Linearisation, key, *, n_chains: int = 4, n_warmup: int = 400,
              n_samples: int = 500) -> Posterior:
    """blackjax NUTS with window adaptation, ``n_chains`` chains vmapped, on the linearised posterior."""
    t0 = time.time()
    sur = surrogate(prob, lin)
    k_init, k_held, k_adapt, k_sample = jr.split(key, 4)
    cov, _ = laplace(prob, lin)
    free = free_mask(lin)
    cov = np.where(np.outer(free, free), cov, np.eye(len(free)))
    chol = np.linalg.cholesky(cov)
    x_init = np.where(free[None, :], np.asarray(jr.normal(k_init, (n_chains, len(free)))),
                      np.asarray(jr.normal(k_held, (n_chains, len(free)))))
    # blackjax's adaptation schedule mixes Python ints and bools: it needs standard promotion
    # (the test suite runs with strict promotion).
    with jax.numpy_dtype_promotion("standard"):
        pos, acc, div, step, imm = _nuts_chains(prob, sur, jnp.asarray(chol), jnp.asarray(free), jr.split(k_adapt, n_chains),
                                                jr.split(k_sample, n_chains), jnp.asarray(x_init), n_warmup, n_samples)
    pos = jnp.where(jnp.asarray(free), pos, jnp.asarray(lin.z))
    return summarise(prob, pos, free, acc, div, t0, step, imm, chol)


def surrogate_check(prob: Problem, lin: Linearisation, post: Posterior, n: int = 4) -> float:
    """Largest |full − linearised| change of the tempered log likelihood at ``n`` posterior draws
    (relative to its posterior spread, ~n/2 for a Gaussian): how well the linearisation holds."""
    flat = post.samples.reshape(-1, post.samples.shape[-1])
    idx = np.linspace(0, len(flat) - 1, n).astype(int)
    zs = jax.vmap(lambda t: to_unconstrained(prob.space, t))(jnp.asarray(flat[idx]))
    def ll(r):
        return -lin.tau * jnp.sum(rho(prob, r))

    full = np.asarray(jax.vmap(ll)(jax.vmap(lambda z: _residuals_jit(prob, z))(zs)))
    lin_r = np.asarray(jax.vmap(lambda z: ll(jnp.asarray(lin.r) + jnp.asarray(lin.jac) @ (z - jnp.asarray(lin.z))))(zs))
    ref = float(ll(jnp.asarray(lin.r)))
    return float(np.max(np.abs((full - ref) - (lin_r - ref))))


def identifiability(prob: Problem, lin: Linearisation, cov_z: np.ndarray) -> dict:
    """Per-parameter Laplace sd (relative), prior shrinkage, correlations and flags."""
    space = prob.space
    n = len(space.names)
    sd_z = np.sqrt(np.diag(cov_z))
    corr = cov_z / np.outer(sd_z, sd_z)
    s = np.asarray(to_scale(space, jnp.asarray(lin.z)))
    theta = np.asarray(to_physical(space, jnp.asarray(lin.z)))
    dtheta = physical_jacobian(prob, lin.z)
    ds = np.asarray(jax.jacfwd(lambda q: to_scale(space, q))(jnp.asarray(lin.z)).diagonal())
    out = {}
    for k, name in enumerate(space.names):
        shrink = abs(ds[k]) * sd_z[k] / space.sd[k]
        pos = (s[k] - space.lo[k]) / (space.hi[k] - space.lo[k])
        partners = [space.names[j] for j in range(n) if j != k and abs(corr[k, j]) > FLAG_CORR]
        flags = []
        if pos < FLAG_EDGE or pos > 1 - FLAG_EDGE:
            flags.append("at_bound")
        if shrink > FLAG_SHRINK:
            flags.append("not_identifiable")
        if partners:
            flags.append("correlated")
        denom = abs(theta[k]) if theta[k] != 0 else (space.hi[k] - space.lo[k])
        out[name] = dict(laplace_sd=float(abs(dtheta[k]) * sd_z[k]), laplace_rel_sd=float(abs(dtheta[k]) * sd_z[k] / denom),
                         prior_shrink=float(shrink), box_position=float(pos), correlated_with=partners, flags=flags)
    return dict(params=out, correlation=corr.tolist())


def predictive_band(prob: Problem, lin: Linearisation, post: Posterior, test: str = "sine_small",
                    channel: str = "lvdt", actuator: int = 0, n_draws: int = 200, quantiles=(0.025, 0.975)):
    r"""Posterior predictive band of one recorded signal, from the linearised model
    $\hat y(z) = y + \sigma (r^* + J (z - z^*))$ at posterior draws (the model the posterior used).

    **Returns:** ``(mean (T,), lo (T,), hi (T,), lo_obs (T,), hi_obs (T,))``: the band of the
    model output and the band of a new measurement (adding the channel's noise).
    """
    b, t, a, c = prob.batch.data.shape
    ib, ic = prob.batch.tests.index(test), RG.CHANNELS.index(channel)
    flat = post.samples.reshape(-1, post.samples.shape[-1])
    idx = np.linspace(0, len(flat) - 1, min(n_draws, len(flat))).astype(int)
    zs = np.asarray(jax.vmap(lambda th: to_unconstrained(prob.space, th))(jnp.asarray(flat[idx])))
    sel = np.zeros((b, t, a, c), bool)
    sel[ib, :, actuator, ic] = True
    sel = sel.reshape(-1)
    scale = float(prob.batch.sigma[ic]) * float(prob.group_scale[ib, actuator, ic])
    data = np.asarray(prob.batch.data[ib, :, actuator, ic])
    r = lin.r[sel][None, :] + (zs - lin.z[None, :]) @ lin.jac[sel].T
    y = data[None, :] + scale * r
    lo, hi = np.quantile(y, quantiles, axis=0)
    sd_obs = scale * float(lin.scale[(ib * a + actuator) * c + ic])
    noise = np.random.default_rng(0).normal(size=y.shape) * sd_obs
    lo_o, hi_o = np.quantile(y + noise, quantiles, axis=0)
    return y.mean(0), lo, hi, lo_o, hi_o


def posterior_identifiability(prob: Problem, z_hat, samples) -> dict:
    """Per-parameter identifiability from posterior draws ``samples`` ``(..., n)`` (physical values):
    sd in the bijector's scale over the prior's (``prior_shrink``), correlations of the draws in that
    scale, the estimate's position in its box, and the flags of `identifiability` on these
    (``at_bound``, ``not_identifiable`` above `FLAG_SHRINK`, ``correlated`` above `FLAG_CORR`)."""
    from .space import theta_to_scale

    space = prob.space
    n = len(space.names)
    s = theta_to_scale(space, np.asarray(samples).reshape(-1, n))
    sd = s.std(0)
    corr = np.corrcoef(s.T) if s.shape[0] > 2 else np.eye(n)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    pos = (np.asarray(to_scale(space, jnp.asarray(z_hat))) - np.asarray(space.lo)) / (np.asarray(space.hi) - np.asarray(space.lo))
    out = {}
    for k, name in enumerate(space.names):
        shrink = float(sd[k] / space.sd[k])
        partners = [space.names[j] for j in range(n) if j != k and abs(corr[k, j]) > FLAG_CORR]
        flags = []
        if pos[k] < FLAG_EDGE or pos[k] > 1 - FLAG_EDGE:
            flags.append("at_bound")
        if shrink > FLAG_SHRINK:
            flags.append("not_identifiable")
        if partners:
            flags.append("correlated")
        out[name] = dict(prior_shrink=shrink, box_position=float(pos[k]), correlated_with=partners, flags=flags)
    return dict(params=out, correlation=corr.tolist())
