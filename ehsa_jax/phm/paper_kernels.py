"""The jitted kernels of the paper's prognosis chain (`ehsa_jax.phm.paper`): the windowed RLS over
a unit's points, the particle filter with the RLS parameters, and the RUL prediction at every
point; and the host-side helpers that prepare their inputs (padding, parameter spreads)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..prognosis.noise import default_float
from ..prognosis.particle_filter import SIRParticleFilter
from ..prognosis.rul import predict_rul
from . import degradation as DG
from .trend import TreeTrend

__all__ = ["rls_scan", "filter_scan", "hold_last", "predict_rows", "predict_rows_jump", "sqrt_cov", "usable_thetas",
           "padded_rows"]


@eqx.filter_jit
def rls_scan(rls: DG.WindowedRLS, taus, ys):
    """The windowed RLS over the points ``(taus, ys)``: its estimate θ_k and information matrix
    after each point, ``((K, p), (K, p, p))``."""

    def body(s, inp):
        s = rls.step(s, *inp)
        return s, (s.theta, s.info)

    _, (theta, info) = jax.lax.scan(body, rls.init(), (taus, ys))
    return theta, info


@eqx.filter_jit
def filter_scan(pf: SIRParticleFilter, key, taus, ys, thetas, n_valid):
    """SIR filter over the points, the trend parameters of the particles set to the RLS θ_k before
    step k; rows from ``n_valid`` on (padding, :func:`padded_rows`) keep the last valid state."""
    p = thetas.shape[1]
    k_init, key = jax.random.split(key)
    state = pf.init(k_init, jnp.zeros((), taus.dtype), dtype=taus.dtype)

    def body(s, inp):
        k, t, y, th = inp
        s1 = s._replace(particles=s.particles.at[1:].set(jnp.broadcast_to(th[:, None], (p, s.particles.shape[1]))))
        s1, _ = pf.step(jax.random.fold_in(key, k), s1, t, y)
        s = jax.tree.map(lambda new, old: jnp.where(k < n_valid, new, old), s1, s)
        w = jnp.exp(s.log_weights)
        return s, (s, jnp.sum(w * s.particles[0]))

    ks = jnp.arange(taus.shape[0])
    _, (states, x_mean) = jax.lax.scan(body, state, (ks, taus, ys, thetas))
    return states, x_mean


def hold_last(a: np.ndarray, n_valid: int) -> np.ndarray:
    """``a`` with its rows from ``n_valid`` on replaced by row ``n_valid - 1`` (padding rows predict as the last one)."""
    a = np.array(a, copy=True)
    a[n_valid:] = a[n_valid - 1]
    return a


@eqx.filter_jit
def predict_rows(model, key, states, thetas, chol, hazard, dt: float, n_steps: int):
    """RUL distribution at every row: particles' θ = θ_k + chol_k e (own draw per row)."""

    def one(k, st, th, L):
        kk = jax.random.fold_in(key, k)
        k_th, k_rul = jax.random.split(kk)
        n = st.particles.shape[1]
        e = jax.random.normal(k_th, (th.shape[0], n), th.dtype)
        par = th[:, None] + L @ e
        st = st._replace(particles=st.particles.at[1:].set(par))
        r = predict_rul(model, k_rul, st, hazard, dt=dt, n_steps=n_steps)
        return r.samples, r.weights, r.mean, r.median, r.lower, r.upper, r.censored

    ks = jnp.arange(thetas.shape[0])
    return jax.vmap(one)(ks, states, thetas, chol)


@eqx.filter_jit
def predict_rows_jump(model, key, states, thetas, shape_a, rate_b, hazard, dt: float, n_steps: int):
    """RUL distribution at every row: each particle's jump rate drawn from Gamma(a_k, b_k) (own draw per row)."""

    def one(k, st, th, a, b):
        k_rate, k_rul = jax.random.split(jax.random.fold_in(key, k))
        n = st.particles.shape[1]
        rate = jax.random.gamma(k_rate, a, (n,), th.dtype) / b
        par = jnp.concatenate([rate[None], jnp.broadcast_to(th[1:, None], (th.shape[0] - 1, n))])
        st = st._replace(particles=st.particles.at[1:].set(par))
        r = predict_rul(model, k_rul, st, hazard, dt=dt, n_steps=n_steps)
        return r.samples, r.weights, r.mean, r.median, r.lower, r.upper, r.censored

    ks = jnp.arange(thetas.shape[0])
    return jax.vmap(one)(ks, states, thetas, shape_a, rate_b)


def sqrt_cov(info: np.ndarray, sigma_y: float, p: int, scale: float) -> np.ndarray:
    """κ σ_y R^{-1/2} restricted to the trend's p parameters, per row (eigen-decomposition, clipped >= 0);
    zero (the RLS estimate alone) for a row whose information matrix cannot be inverted."""
    out = np.zeros((info.shape[0], p, p))
    for k, a in enumerate(info):
        a = 0.5 * (a + a.T)
        try:
            cov = np.linalg.inv(a)[:p, :p]
        except np.linalg.LinAlgError:
            continue
        cov = 0.5 * (cov + cov.T)
        if not np.all(np.isfinite(cov)):  # an information matrix too ill-conditioned to invert
            continue
        try:
            lam, vec = np.linalg.eigh(cov)
        except np.linalg.LinAlgError:
            continue
        if not np.all(np.isfinite(lam)):
            continue
        out[k] = scale * sigma_y * vec * np.sqrt(np.maximum(lam, 0.0))[None, :]
    return out


def usable_thetas(g: TreeTrend, tau: np.ndarray, theta: np.ndarray, theta0: np.ndarray) -> np.ndarray:
    """The RLS estimates with every unusable row replaced by the last usable one (θ_0 at first).

    A row is unusable when it is not finite (a diverged Gauss–Newton step) or when the trend is
    not finite at the row's time or the previous one (a power of a negative number, an overflowing
    exponential): the filter's increment from τ_{k−1} to τ_k would be NaN.
    """
    dtype = default_float()
    p = g.n_params
    th = jnp.asarray(np.where(np.isfinite(theta), theta, 0.0)[:, :p], dtype)
    tk = jnp.asarray(tau, dtype)
    prev = jnp.concatenate([tk[:1], tk[:-1]])
    ev = jax.vmap(g)
    ok = np.isfinite(np.asarray(ev(tk, th))) & np.isfinite(np.asarray(ev(prev, th))) & np.all(np.isfinite(theta), axis=1)
    out = theta.copy()
    last = theta0
    for k in range(out.shape[0]):
        if ok[k]:
            last = out[k]
        else:
            out[k] = last
    return out


def padded_rows(tau: np.ndarray, y: np.ndarray, spacing: float, block: int = 64):
    """The rows padded to a multiple of ``block`` (the jitted kernels then compile once per block
    count, not once per unit): times continued at ``spacing`` [FH], the last value repeated.

    Every kernel runs forward in time (the RLS, the filter, the per-row prediction draws from
    ``fold_in(key, row)``), so the padded rows, which the caller drops, change nothing before
    them; they repeat the last value so that every kernel sees finite input."""
    k = tau.size
    pad = block * int(math.ceil(k / block)) - k
    if pad == 0:
        return tau, y
    return (np.concatenate([tau, tau[-1] + spacing * np.arange(1, pad + 1)]),
            np.concatenate([y, np.full(pad, y[-1])]))
