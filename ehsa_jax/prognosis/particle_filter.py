r"""SIR (bootstrap) particle filter over the augmented degradation state, as init/step kernels.

Sequential importance resampling (Gordon et al. 1993; paper §11.3, eqs. 4-6), with log-weights:

1. propagate: $z_k^{(i)} \sim p(z_k | z_{k-1}^{(i)})$ (the model's ``transition``, bulk noise);
2. weight: $\log w_k^{(i)} = \log w_{k-1}^{(i)} + \log p(y_k | z_k^{(i)})$, normalised by
   log-sum-exp; the increment $\log \hat p(y_k | y_{1:k-1}) = \mathrm{logsumexp}_i(\log w_{k-1}^{(i)} + \log p(y_k|z_k^{(i)}))$
   accumulates the log-evidence;
3. resample when $\mathrm{ESS} = 1 / \sum_i (w_k^{(i)})^2 < \tau N$ (``lax.cond``), weights then uniform.

Missing or non-finite measurements skip step 2 (prediction only) and are counted. If every
particle gets zero likelihood (non-finite log-sum-exp: an outlier or a model mismatch), the
weights **collapse**; the step then keeps the propagated particles with uniform weights (the
measurement is treated as uninformative), optionally jitters them by ``jitter`` × their per-
dimension standard deviation, and reports ``collapsed=True``.

Write for one unit; vmap over units (aircraft × fault cases) with :func:`run_filter_batch`. Under
vmap ``lax.cond`` becomes a select, so both branches run for the whole batch.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from .models import AbstractDegradationModel
from .resampling import get_resampler


class ParticleFilterState(NamedTuple):
    """Filter state of one unit at time ``t``.

    - ``particles``: ``(d, N)`` augmented states z = [x, θ], particles last (batch-last layout).
    - ``log_weights``: ``(N,)`` normalised log-weights (logsumexp = 0).
    - ``t``: time of the particles [h].
    - ``log_evidence``: accumulated log p(y_{1:k}) estimate.
    """

    particles: Float[Array, "d N"]
    log_weights: Float[Array, " N"]
    t: Float[Array, ""]
    log_evidence: Float[Array, ""]


class ParticleFilterInfo(NamedTuple):
    """Per-step diagnostics: ``ess`` (before resampling) [particles], ``resampled``, ``missing``, ``collapsed`` flags, ``log_likelihood`` increment."""

    ess: Float[Array, ""]
    resampled: Bool[Array, ""]
    missing: Bool[Array, ""]
    collapsed: Bool[Array, ""]
    log_likelihood: Float[Array, ""]


class FilterOutput(NamedTuple):
    """Result of :func:`run_filter` for one unit (leading ``U`` axis when batched).

    - ``state``: final :class:`ParticleFilterState`.
    - ``mean``, ``std``: ``(T, d)`` weighted posterior mean and standard deviation after each update.
    - ``info``: :class:`ParticleFilterInfo` with ``(T,)`` leaves.
    - ``n_missing``, ``n_collapsed``, ``n_resampled``: counts over the run.
    - ``states``: all ``T`` filter states (``(T, d, N)`` particles) if ``keep_states``, else None.
    """

    state: ParticleFilterState
    mean: Float[Array, "T d"]
    std: Float[Array, "T d"]
    info: ParticleFilterInfo
    n_missing: Int[Array, ""]
    n_collapsed: Int[Array, ""]
    n_resampled: Int[Array, ""]
    states: Optional[ParticleFilterState]


def effective_sample_size(log_weights: Float[Array, " N"]) -> Float[Array, ""]:
    r"""Effective sample size $1 / \sum_i \bar w_i^2$ of (possibly unnormalised) log-weights."""
    lw = log_weights - jax.scipy.special.logsumexp(log_weights)
    return jnp.exp(-jax.scipy.special.logsumexp(2.0 * lw))


def weighted_moments(particles: Float[Array, "d N"], log_weights: Float[Array, " N"]):
    """Weighted mean and standard deviation ``(d,)`` of a particle set ``(d, N)`` with normalised log-weights."""
    w = jnp.exp(log_weights)[None, :]
    mean = jnp.sum(w * particles, axis=1)
    var = jnp.sum(w * (particles - mean[:, None]) ** 2, axis=1)
    return mean, jnp.sqrt(jnp.maximum(var, 0.0))


class SIRParticleFilter(eqx.Module):
    r"""Configuration of a SIR particle filter (blackjax-style ``init`` / ``step`` kernel).

    **Fields:**

    - ``model``: an :class:`~ehsa_jax.prognosis.models.AbstractDegradationModel`.
    - ``n_particles``: N (static).
    - ``resampling``: ``"systematic"`` (default), ``"stratified"``, ``"multinomial"`` or ``"residual"`` (static).
    - ``ess_threshold``: τ in [0, 1]; resample when ESS < τ N (static; 1 = always, 0 = never).
    - ``jitter``: collapse recovery jitter, a fraction of the particle std per dimension (static; 0 = none).
    """

    model: AbstractDegradationModel
    n_particles: int = eqx.field(static=True)
    resampling: str = eqx.field(static=True, default="systematic")
    ess_threshold: float = eqx.field(static=True, default=0.5)
    jitter: float = eqx.field(static=True, default=0.0)

    def __check_init__(self):
        if self.n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {self.n_particles}")
        if not 0.0 <= self.ess_threshold <= 1.0:
            raise ValueError(f"ess_threshold must be in [0, 1], got {self.ess_threshold}")
        if self.jitter < 0.0:
            raise ValueError(f"jitter must be >= 0, got {self.jitter}")
        get_resampler(self.resampling)

    def init(self, key: PRNGKeyArray, t0, dtype=None) -> ParticleFilterState:
        """Draw N particles from the model's prior at time ``t0`` [h], with uniform weights."""
        z = self.model.sample_initial(key, self.n_particles, dtype)
        dtype = z.dtype
        n = self.n_particles
        return ParticleFilterState(
            particles=z,
            log_weights=jnp.full((n,), -jnp.log(jnp.asarray(n, dtype))),
            t=jnp.asarray(t0, dtype),
            log_evidence=jnp.zeros((), dtype),
        )

    def propagate(self, key: PRNGKeyArray, particles: Float[Array, "d N"], t, dt) -> Float[Array, "d N"]:
        """Move every particle one step ``t -> t + dt`` with bulk-drawn process noise."""
        eps = self.model.process_noise.sample(key, (self.model.noise_dim, particles.shape[1]), particles.dtype)
        return jax.vmap(self.model.transition, in_axes=(1, 1, None, None), out_axes=1)(particles, eps, t, dt)

    def step(
        self, key: PRNGKeyArray, state: ParticleFilterState, t, y
    ) -> tuple[ParticleFilterState, ParticleFilterInfo]:
        """One SIR step to measurement time ``t`` [h] with measurement ``y`` (NaN = missing)."""
        k_prop, k_res, k_jit = jax.random.split(key, 3)
        dtype = state.particles.dtype
        t = jnp.asarray(t, dtype)
        y = jnp.asarray(y, dtype)
        n = self.n_particles
        z = self.propagate(k_prop, state.particles, state.t, t - state.t)

        missing = ~jnp.isfinite(y)
        y_safe = jnp.where(missing, jnp.zeros_like(y), y)
        ll = jax.vmap(self.model.log_likelihood, in_axes=(None, 1, None))(y_safe, z, t)
        ll = jnp.where(jnp.isnan(ll), -jnp.inf, ll)
        joint = state.log_weights + ll
        # one exp for the normaliser, one for the final weights (the hot loop is exp/RNG bound)
        m = jnp.max(joint)
        collapsed = ~missing & ~jnp.isfinite(m)
        use = ~missing & ~collapsed
        e = jnp.exp(joint - jnp.where(use, m, 0.0))
        lse = jnp.where(use, m + jnp.log(jnp.sum(e)), 0.0)
        log_n = jnp.log(jnp.asarray(n, dtype))
        lw = jnp.where(use, joint - lse, jnp.where(collapsed, -log_n, state.log_weights))
        inc = lse

        if self.jitter > 0.0:
            _, sd = weighted_moments(z, lw)
            jit = self.jitter * sd[:, None] * jax.random.normal(k_jit, z.shape, dtype)
            z = jnp.where(collapsed, z + jit, z)

        w = jnp.exp(lw)
        ess = 1.0 / jnp.sum(w * w)
        do_resample = ess < self.ess_threshold * n
        resampler = get_resampler(self.resampling)

        def _resample(args):
            zz, _ = args
            idx = resampler(k_res, w, n)
            return zz[:, idx], jnp.full((n,), -log_n)

        z, lw = jax.lax.cond(do_resample, _resample, lambda a: a, (z, lw))
        new = ParticleFilterState(particles=z, log_weights=lw, t=t, log_evidence=state.log_evidence + inc)
        info = ParticleFilterInfo(ess=ess, resampled=do_resample, missing=missing, collapsed=collapsed, log_likelihood=inc)
        return new, info


@eqx.filter_jit
def run_filter(
    pf: SIRParticleFilter,
    key: PRNGKeyArray,
    times: Float[Array, " T"],
    ys: Float[Array, " T"],
    *,
    t0=None,
    init_state: Optional[ParticleFilterState] = None,
    keep_states: bool = False,
) -> FilterOutput:
    r"""Filter one unit's measurement sequence with ``lax.scan``.

    **Arguments:**

    - `pf`: the :class:`SIRParticleFilter`.
    - `key`: PRNG key (split into the initial draw and one key per step).
    - `times`: ``(T,)`` measurement times [h], non-decreasing.
    - `ys`: ``(T,)`` measurements of the fault indicator (NaN/inf = missing).
    - `t0`: start time of the prior [h] (default ``times[0]``); ignored if `init_state` is given.
    - `init_state`: continue from this state instead of drawing from the prior.
    - `keep_states`: also return every intermediate state (memory ``T × N × d``).

    **Returns:** a :class:`FilterOutput`.

    **Raises:** (at run time, through ``eqx.error_if``) if ``times`` decrease or start before the state.
    """
    if times.ndim != 1 or ys.shape != times.shape:
        raise ValueError(f"times and ys must both be (T,), got {times.shape} and {ys.shape}")
    k_init, k_steps = jax.random.split(key)
    if init_state is None:
        state = pf.init(k_init, times[0] if t0 is None else t0, dtype=times.dtype)
    else:
        state = init_state
    times = eqx.error_if(
        times,
        jnp.any(jnp.diff(times) < 0) | (times[0] < state.t),
        "measurement times must be non-decreasing and not before the filter state's time",
    )
    keys = jax.random.split(k_steps, times.shape[0])

    def body(s, inp):
        k, t, y = inp
        s, info = pf.step(k, s, t, y)
        mean, std = weighted_moments(s.particles, s.log_weights)
        return s, (mean, std, info, s if keep_states else None)

    state, (mean, std, info, states) = jax.lax.scan(body, state, (keys, times, ys))
    return FilterOutput(
        state=state,
        mean=mean,
        std=std,
        info=info,
        n_missing=jnp.sum(info.missing.astype(jnp.int32)),
        n_collapsed=jnp.sum(info.collapsed.astype(jnp.int32)),
        n_resampled=jnp.sum(info.resampled.astype(jnp.int32)),
        states=states,
    )


@eqx.filter_jit
def run_filter_batch(
    pf: SIRParticleFilter,
    keys: PRNGKeyArray,
    times: Float[Array, "U T"],
    ys: Float[Array, "U T"],
    *,
    keep_states: bool = False,
    batch_size: Optional[int] = None,
) -> FilterOutput:
    """:func:`run_filter` vmapped over units: ``keys`` ``(U,)``, ``times``/``ys`` ``(U, T)``; every output gains a leading ``U`` axis.

    ``batch_size`` (static): vmap over chunks of that many units, one chunk after the other
    (``lax.map``), which keeps a large fleet's working set in cache (on CPU, chunks of roughly
    1e4 particles in all measured fastest); ``None`` vmaps all units at once.
    """
    one = lambda k, t, y: run_filter(pf, k, t, y, keep_states=keep_states)
    if batch_size is None:
        return jax.vmap(one)(keys, times, ys)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    return jax.lax.map(lambda a: one(*a), (keys, times, ys), batch_size=batch_size)
