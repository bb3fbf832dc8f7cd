r"""NUTS on the full model: the rig's likelihood evaluated through the simulator at every step.

The target is the posterior of the fit's problem (`ehsa_jax.calibration.fit`):

$$ \log p(z \mid y) = -\tau \sum_i \rho\big(w_i(z)\big) + \log p(z) + \text{const}, $$

with $w(z)$ the whitened residuals of the rig's likelihood (`ehsa_jax.calibration.likelihood`:
the noise-free model plus the noise-induced shift at the estimate, whitened by the Monte Carlo
covariance) computed by running every rig test through the simulator at ``z``: no linearisation.
Its gradient is taken in forward mode, one JVP per parameter (`forward_gradient`): with ten
parameters that costs about as much as the reverse mode's one backward pass through the
checkpointed scan would on paper, and in practice a third of it (docs/design.md, "Calibration").

**Sampler.** blackjax NUTS with a dense mass matrix, chains one after the other (each chain's
simulations then stay small enough to run as single XLA kernels), in the linearised sampler's
coordinates x (z = z* + L x, L the Cholesky factor of the Laplace covariance). Warm start from
the linearised sampler (`ehsa_jax.calibration.posterior.posterior`), which is cheap: its tuned
inverse mass matrix and step size, initial positions drawn from its samples; then ``n_warmup`` steps of dual-averaging
step-size adaptation (target acceptance 0.8) and ``n_samples`` draws per chain. Parameters held at
a box edge by the linearised sampler are held here too. `compare` reports how far the linearised
posterior is from this one.
"""

from __future__ import annotations

import time
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from .posterior import Linearisation, Posterior, free_mask, summarise
from .problem import Problem, jacobian, residuals, rho
from .space import log_prior, to_unconstrained

TARGET_ACCEPT = 0.8


def forward_gradient(f: Callable):
    """``f`` (scalar of a vector) whose reverse-mode derivative is computed in forward mode:
    `jax.grad` of the result runs one JVP per coordinate (`ehsa_jax.calibration.problem.jacobian`)."""

    @jax.custom_vjp
    def g(z):
        return f(z)

    def fwd(z):
        return jacobian(f, z)

    def bwd(grad, ct):
        return (ct * grad,)

    g.defvjp(fwd, bwd)
    return g


def log_posterior(prob: Problem, z, tau=1.0):
    """Log posterior density of ``z`` under the full model (module doc), up to a constant."""
    return -tau * jnp.sum(rho(prob, residuals(prob, z))) + log_prior(prob.space, z)


class FullLogDensity(eqx.Module):
    """The full model's log density (module doc) over the sampler's coordinates x, ``z = z_hat + chol x``,
    with the parameters outside ``free`` held at ``z_hat``: their coordinates carry a standard normal
    that the likelihood ignores."""

    prob: Problem
    z_hat: jax.Array
    chol: jax.Array
    free: jax.Array
    tau: jax.Array

    def __call__(self, x):
        zz = jnp.where(self.free, self.z_hat + self.chol @ x, self.z_hat)
        lp = forward_gradient(lambda q: log_posterior(self.prob, q, self.tau))(zz)
        return lp - 0.5 * jnp.sum(jnp.where(self.free, 0.0, x * x))


@eqx.filter_jit
def _chain(logdensity, inv_mass, step0, key, z_init, n_warmup: int, n_samples: int, max_doublings: int):
    """One chain: dual-averaging warm-up of the step size, then ``n_samples`` NUTS draws."""
    import blackjax
    from blackjax.adaptation.step_size import dual_averaging_adaptation

    kernel = blackjax.nuts.build_kernel()
    k_warm, k_draw = jr.split(key)
    da_init, da_update, da_final = dual_averaging_adaptation(TARGET_ACCEPT)
    state = blackjax.nuts.init(z_init, logdensity)

    def warm(carry, k):
        st, da = carry
        st, info = kernel(k, st, logdensity, jnp.exp(da.log_step_size), inv_mass, max_num_doublings=max_doublings)
        return (st, da_update(da, info.acceptance_rate)), info.acceptance_rate

    (state, da), _ = jax.lax.scan(warm, (state, da_init(step0)), jr.split(k_warm, n_warmup))
    step = da_final(da) if n_warmup > 0 else step0

    def draw(st, k):
        st, info = kernel(k, st, logdensity, step, inv_mass, max_num_doublings=max_doublings)
        return st, (st.position, info.acceptance_rate, info.is_divergent, info.num_integration_steps)

    _, (pos, acc, div, n_int) = jax.lax.scan(draw, state, jr.split(k_draw, n_samples))
    return pos, acc, div, n_int, step


def nuts_chains(logdensity, inv_mass, step0: float, key, z_init, *, n_warmup: int = 20, n_samples: int = 80,
                max_doublings: int = 2, progress: Callable[[str], None] | None = None):
    """NUTS chains one after the other on ``logdensity`` (an `eqx.Module` callable of z ``(n,)``):
    dense inverse mass matrix ``inv_mass`` ``(n, n)``, step size from ``step0`` by dual averaging over
    ``n_warmup`` steps, chains from the rows of ``z_init`` ``(C, n)``.

    **Returns:** ``(positions (C, S, n), acceptance (C, S), divergent (C, S), info)`` with ``info``
    the step size, mean leapfrog steps per draw and wall time of each chain.
    """
    pos, acc, div, info = [], [], [], dict(step_size=[], leapfrog_per_draw=[], wall_s=[])
    z_init = jnp.asarray(z_init)
    with jax.numpy_dtype_promotion("standard"):
        for c, k in enumerate(jr.split(key, z_init.shape[0])):
            t_c = time.time()
            p, a, d, n_int, step = _chain(logdensity, jnp.asarray(inv_mass, z_init.dtype),
                                          jnp.asarray(step0, z_init.dtype), k, z_init[c], n_warmup, n_samples,
                                          max_doublings)
            pos.append(np.asarray(p))
            acc.append(np.asarray(a))
            div.append(np.asarray(d))
            info["step_size"].append(float(step))
            info["leapfrog_per_draw"].append(float(np.mean(np.asarray(n_int))))
            info["wall_s"].append(time.time() - t_c)
            if progress:
                progress(f"full NUTS chain {c + 1}/{z_init.shape[0]}: step {float(step):.3g}, "
                         f"{info['leapfrog_per_draw'][-1]:.1f} leapfrog steps per draw, accept "
                         f"{float(np.mean(acc[-1])):.2f}, {info['wall_s'][-1]:.0f} s")
    return np.stack(pos), np.stack(acc), np.stack(div), info


def full_posterior(prob: Problem, lin: Linearisation, start: Posterior, key, *, n_chains: int = 4,
                   n_warmup: int = 20, n_samples: int = 80, max_doublings: int = 2,
                   progress: Callable[[str], None] | None = None) -> tuple[Posterior, dict]:
    """NUTS on the full model (module doc), warm-started from the linearised posterior ``start``.

    **Returns:** ``(posterior, info)`` (`nuts_chains`).
    """
    if start.z_samples is None or start.inverse_mass_matrix is None or start.chol is None:
        raise ValueError("full_posterior: start must be a Posterior of `posterior` (with z samples and tuning)")
    t0 = time.time()
    free = free_mask(lin)
    z_hat = np.asarray(lin.z)
    chol = np.asarray(start.chol)
    inv_mass = np.mean(start.inverse_mass_matrix, axis=0)
    flat = start.z_samples.reshape(-1, start.z_samples.shape[-1])
    k_pick, k_held, k_chains = jr.split(key, 3)
    picks = np.asarray(jr.choice(k_pick, flat.shape[0], (n_chains,), replace=False))
    x_init = np.linalg.solve(chol, (flat[picks] - z_hat).T).T
    x_init = np.where(free, x_init, np.asarray(jr.normal(k_held, x_init.shape)))
    dens = FullLogDensity(prob, jnp.asarray(z_hat), jnp.asarray(chol), jnp.asarray(free),
                          jnp.asarray(lin.tau, z_hat.dtype))
    pos, acc, div, info = nuts_chains(dens, inv_mass, float(np.median(start.step_size)), k_chains, x_init,
                                      n_warmup=n_warmup, n_samples=n_samples, max_doublings=max_doublings,
                                      progress=progress)
    pos = np.where(free, z_hat + pos @ chol.T, z_hat)
    post = summarise(prob, pos, free, acc, div, t0, np.asarray(info["step_size"]),
                     np.broadcast_to(inv_mass, (n_chains,) + inv_mass.shape), chol)
    return post, info


def compare(prob: Problem, linearised: Posterior, full: Posterior) -> dict:
    """Error of the linearised posterior against the full one, per parameter, in the bijector's
    scale (log θ for log parameters): mean shift and 2.5 / 97.5 % quantile shifts in full-posterior
    sds, and the sd ratio (linearised / full)."""
    from .space import theta_to_scale

    space = prob.space
    a = theta_to_scale(space, linearised.samples.reshape(-1, len(space.names)))
    b = theta_to_scale(space, full.samples.reshape(-1, len(space.names)))
    sd = b.std(0)
    sd = np.where(sd > 0, sd, np.nan)
    qa, qb = np.quantile(a, (0.025, 0.975), axis=0), np.quantile(b, (0.025, 0.975), axis=0)
    out = {}
    for k, n in enumerate(space.names):
        out[n] = dict(mean_shift_sd=float((a[:, k].mean() - b[:, k].mean()) / sd[k]),
                      sd_ratio=float(a[:, k].std() / sd[k]),
                      q025_shift_sd=float((qa[0, k] - qb[0, k]) / sd[k]),
                      q975_shift_sd=float((qa[1, k] - qb[1, k]) / sd[k]))
    return out


def z_of(prob: Problem, theta):
    """Unconstrained coordinates of physical values ``theta`` ``(..., n)``."""
    flat = jnp.asarray(theta).reshape(-1, len(prob.space.names))
    return np.asarray(jax.vmap(lambda t: to_unconstrained(prob.space, t))(flat)).reshape(np.shape(theta))
