"""Optimisers: multi-start Levenberg-Marquardt (forward-mode Jacobian), optional adam phase, and the
passes that re-estimate the rig's likelihood at the estimate."""

from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from . import likelihood as LK
from .problem import (Problem, batch_loss, estimate_noise, irls_weights, jacobian, loss, rescale, residuals, rho,
                      with_noise)
from .space import Space, prior_residuals, to_physical, to_unconstrained

LIKELIHOODS = ("mc", "ideal", "given")
MAX_STEP = 1.5  # largest change of any unconstrained coordinate in one LM step


class FitResult(NamedTuple):
    """Result of `fit`: best start's ``z`` ``(n,)``, θ, loss, history, and every start."""

    z: np.ndarray
    theta: np.ndarray
    loss: float
    history: list[float]  # best loss after each iteration (adam steps, then LM iterations)
    z_starts: np.ndarray  # (S, n)
    loss_starts: np.ndarray  # (S,)
    n_grad: int  # gradient (or Jacobian) evaluations per start
    wall_s: float
    compile_s: float
    problem: Any  # the Problem as fitted (with the group scales of the last pass)


def _lm_one(prob: Problem, z, lam):
    """One Levenberg-Marquardt iteration on the IRLS-weighted residuals (data + prior)."""
    n_data = prob.n_residuals

    def res_all(q):
        return jnp.concatenate([residuals(prob, q), prior_residuals(prob.space, q)])

    def total(r):
        return jnp.sum(rho(prob, r[:n_data])) + 0.5 * jnp.sum(r[n_data:] ** 2)

    r, jac = jacobian(res_all, z)
    w = jnp.concatenate([irls_weights(prob, r[:n_data]), jnp.ones((r.shape[0] - n_data,), r.dtype)])
    jw = jac * w[:, None]
    h = jac.T @ jw
    g = jw.T @ r
    f0 = total(r)
    # Three damping levels tried in the same pass.
    lams = lam * jnp.asarray([0.1, 1.0, 10.0], z.dtype)
    diag = jnp.diag(h) + 1e-12

    def trial(lv):
        # A step is at most `MAX_STEP` in z: a longer Gauss-Newton step lands in the flat tail of a
        # parameter's sigmoid, where its Jacobian vanishes and no later step brings it back.
        dz = jnp.linalg.solve(h + lv * jnp.diag(diag), g)
        return z - dz * jnp.minimum(1.0, MAX_STEP / jnp.maximum(jnp.max(jnp.abs(dz)), 1e-300))

    zs = jax.vmap(trial)(lams)
    fs = jax.lax.map(lambda q: total(res_all(q)), zs)
    fs = jnp.where(jnp.isfinite(fs), fs, jnp.inf)
    k = jnp.argmin(fs)
    better = fs[k] < f0
    z_new = jnp.where(better, zs[k], z)
    lam_new = jnp.where(better, lams[k], lam * 10.0)
    return z_new, jnp.clip(lam_new, 1e-9, 1e9), jnp.where(better, fs[k], f0)


@eqx.filter_jit
def lm_step(prob: Problem, z, lam):
    """A Levenberg-Marquardt iteration for a batch of starts: ``z (S, n), lam (S,) -> (z, lam, objective)``.

    The starts run one after the other (`jax.lax.map`; see `ehsa_jax.calibration.problem.jacobian`).
    """
    return jax.lax.map(lambda a: _lm_one(prob, *a), (z, lam))


def start_points(space: Space, key, n_starts: int, spread: float = 1.0):
    """``(n_starts, n)`` starts: the band centre first, then random points in the band (z ~ spread·N)."""
    n = len(space.names)
    z0 = to_unconstrained(space, to_physical(space, jnp.zeros((n,))))
    if n_starts == 1:
        return z0[None]
    # Random starts inside the tolerance band: s uniform in the band, mapped to z.
    m, sd = jnp.asarray(space.mean), jnp.asarray(space.sd)
    u = jr.uniform(key, (n_starts - 1, n), minval=-1.0, maxval=1.0) * spread
    s = m[None, :] + 2.0 * sd[None, :] * u
    theta = jnp.where(jnp.asarray(space.log)[None, :], jnp.exp(s), s)
    zr = jax.vmap(lambda t: to_unconstrained(space, t))(theta)
    return jnp.concatenate([z0[None], zr])


def fit(prob: Problem, key=None, *, z0=None, n_starts: int = 2, adam_steps: int = 0, adam_lr: float = 0.3,
        lm_iters: int = 12, tol: float = 1e-7, likelihood: str = "mc", n_mc: int = LK.N_MC, noise_passes: int = 3,
        rescale_groups: bool = True, progress: Callable[[str], None] | None = None) -> FitResult:
    r"""Fit the calibrated parameters: optional adam phase, then Levenberg-Marquardt passes.

    **Arguments:**
    - ``prob``: the `Problem`.
    - ``key``: PRNG key for the random starts and the Monte Carlo likelihood.
    - ``z0``: explicit starts ``(S, n)`` in unconstrained space (overrides ``n_starts``).
    - ``adam_steps``, ``adam_lr``: optax adam with a cosine-decay schedule on the reverse-mode
      gradient of the objective (per-tick `jax.checkpoint`); 0 skips it.
    - ``lm_iters``: Levenberg-Marquardt iterations per pass (Jacobian in forward mode,
      `ehsa_jax.calibration.problem.jacobian`); a pass stops early when the relative decrease of
      every start falls below ``tol``. All starts run through every pass.
    - ``likelihood``: ``"mc"`` (default): ``noise_passes`` passes on the rig's likelihood
      (`ehsa_jax.calibration.likelihood`) with ``n_mc`` realisations, re-estimated before each pass
      at the best point so far (the first at the best start). ``"ideal"``: the
      noise-free model with independent residuals; with ``rescale_groups`` a second pass with the
      residual scale of each (test, actuator, channel) group set from the first (`rescale`).
      ``"given"``: one pass on the problem's likelihood as it stands (e.g. a noise model fixed
      beforehand).

    **Returns:** a `FitResult` (the best start; ``problem`` holds the likelihood of the last pass).
    """
    import optax

    if likelihood not in LIKELIHOODS:
        raise ValueError(f"likelihood must be one of {LIKELIHOODS}, got {likelihood!r}")
    t_start = time.time()
    if key is None and (likelihood == "mc" or (z0 is None and n_starts > 1)):
        raise ValueError("fit: a key is needed for random starts and for the Monte Carlo likelihood")
    k_start, k_noise = jr.split(key) if key is not None else (None, None)
    if z0 is None:
        z = start_points(prob.space, k_start, n_starts)
    else:
        z = jnp.atleast_2d(jnp.asarray(z0))
    z = z.astype(prob.base.dtype)
    n_s = z.shape[0]
    history: list[float] = []
    n_grad = 0
    compile_s = 0.0
    if adam_steps > 0:
        sched = optax.cosine_decay_schedule(adam_lr, adam_steps, alpha=0.05)
        opt = optax.adam(sched)
        state = jax.vmap(opt.init)(z)

        @jax.jit
        def adam_step(z, state):
            def one(zz, st):
                f, g = jax.value_and_grad(lambda q: loss(prob, q, checkpoint=True))(zz)
                upd, st = opt.update(g, st, zz)
                return optax.apply_updates(zz, upd), st, f

            return jax.vmap(one)(z, state)

        for k in range(adam_steps):
            t0 = time.time()
            z, state, f = adam_step(z, state)
            f = np.asarray(f)
            if k == 0:
                compile_s += time.time() - t0
            history.append(float(np.min(f)))
            n_grad += 1
            if progress:
                progress(f"adam {k}: loss {history[-1]:.6g}")
    if likelihood == "ideal" and prob.noise is not None:
        prob = with_noise(prob, None)
    if likelihood == "mc":
        if noise_passes < 1:
            raise ValueError(f"noise_passes = {noise_passes} must be >= 1 for the Monte Carlo likelihood")
        n_pass = noise_passes
        keys = jr.split(k_noise, noise_passes)
    else:
        n_pass = 2 if (rescale_groups and likelihood == "ideal") else 1
    for k_pass in range(n_pass):
        if likelihood == "mc":
            # Each pass re-estimates the likelihood at the best point so far (the first at the best
            # start): a first pass on the noise-free model would carry its bias (parameters pushed
            # onto a box edge, where the bijector is flat and no later pass can pull them back).
            best = int(np.argmin(np.asarray(batch_loss(prob, z)))) if n_s > 1 else 0
            t0 = time.time()
            prob = with_noise(prob, estimate_noise(prob, z[best], keys[k_pass], n_mc=n_mc))
            if progress:
                progress(f"likelihood at the estimate: {n_mc} realisations, VAR orders "
                         f"{np.asarray(prob.noise.order).tolist()} ({time.time() - t0:.1f} s)")
        elif k_pass > 0:
            prob = rescale(prob, z[int(np.argmin(np.asarray(batch_loss(prob, z))))])
        lam = jnp.full((n_s,), 1e-3, z.dtype)
        f_prev = None
        for k in range(lm_iters):
            t0 = time.time()
            z, lam, f = lm_step(prob, z, lam)
            f = np.asarray(f) / prob.n_residuals
            if k == 0 and k_pass == 0:
                compile_s += time.time() - t0
            n_grad += 1
            history.append(float(np.min(f)))
            if progress:
                progress(f"LM {k_pass}.{k}: loss {history[-1]:.8g} (starts {np.array2string(f, precision=6)})")
            if f_prev is not None and np.all(np.abs(f_prev - f) <= tol * np.abs(f_prev)):
                break
            f_prev = f
    f_all = np.asarray(batch_loss(prob, z))
    best = int(np.argmin(f_all))
    zb = np.asarray(z[best])
    return FitResult(zb, np.asarray(to_physical(prob.space, jnp.asarray(zb))), float(f_all[best]), history,
                     np.asarray(z), f_all, n_grad, time.time() - t_start, compile_s, prob)
