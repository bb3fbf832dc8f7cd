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
dimension standard deviation, and reports ``collapsed=True``. A finite but extreme outlier
instead puts (almost) all the weight on one particle: the step reports ``degenerate=True``
(ESS below ``ess_floor``, default 2 particles); a heavy-tailed measurement noise
(:class:`~ehsa_jax.prognosis.noise.StudentTNoise`) is the remedy.

Bad input never reaches a silent result: non-finite or non-increasing measurement times, a
non-finite start time and invalid model parameters (σ <= 0 or non-finite, non-finite priors)
raise, as ``ValueError`` when concrete and through ``eqx.error_if`` when traced.

Write for one unit; vmap over units (aircraft × fault cases) with :func:`run_filter_batch`. Under
vmap ``lax.cond`` becomes a select, so both branches run for the whole batch.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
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
    r"""Per-step diagnostics (``(T,)`` leaves from :func:`run_filter`).

    - ``ess``: effective sample size $1/\sum_i w_i^2$ after the update, before resampling [particles].
    - ``max_weight``: the largest normalised weight after the update [-].
    - ``resampled``, ``missing``: whether the step resampled / had no finite measurement.
    - ``collapsed``: every particle had zero likelihood; the weights were reset to uniform.
    - ``degenerate``: the ESS fell below ``SIRParticleFilter.ess_floor`` (the posterior rests on
      about one particle, typically a gross outlier under Gaussian measurement noise), or the step
      collapsed.
    - ``log_likelihood``: the log-evidence increment $\log \hat p(y_k | y_{1:k-1})$.
    """

    ess: Float[Array, ""]
    max_weight: Float[Array, ""]
    resampled: Bool[Array, ""]
    missing: Bool[Array, ""]
    collapsed: Bool[Array, ""]
    degenerate: Bool[Array, ""]
    log_likelihood: Float[Array, ""]


class FilterOutput(NamedTuple):
    """Result of :func:`run_filter` for one unit (leading ``U`` axis when batched).

    - ``state``: final :class:`ParticleFilterState`.
    - ``mean``, ``std``: ``(T, d)`` weighted posterior mean and standard deviation after each
      update, from the weighted particles before resampling (resampling only adds Monte Carlo noise).
    - ``info``: :class:`ParticleFilterInfo` with ``(T,)`` leaves.
    - ``n_missing``, ``n_collapsed``, ``n_degenerate``, ``n_resampled``: counts over the run.
    - ``states``: all ``T`` filter states (``(T, d, N)`` particles) if ``keep_states``, else None.
    """

    state: ParticleFilterState
    mean: Float[Array, "T d"]
    std: Float[Array, "T d"]
    info: ParticleFilterInfo
    n_missing: Int[Array, ""]
    n_collapsed: Int[Array, ""]
    n_degenerate: Int[Array, ""]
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


def _weighted_moments_w(particles: Float[Array, "d N"], w: Float[Array, " N"]):
    mean = jnp.sum(w[None, :] * particles, axis=1)
    var = jnp.sum(w[None, :] * (particles - mean[:, None]) ** 2, axis=1)
    return mean, jnp.sqrt(jnp.maximum(var, 0.0))


class SIRParticleFilter(eqx.Module):
    r"""Configuration of a SIR particle filter (blackjax-style ``init`` / ``step`` kernel).

    **Fields:**

    - ``model``: an :class:`~ehsa_jax.prognosis.models.AbstractDegradationModel`.
    - ``n_particles``: N (static).
    - ``resampling``: ``"systematic"`` (default), ``"stratified"``, ``"multinomial"`` or ``"residual"`` (static).
    - ``ess_threshold``: τ in [0, 1]; resample when ESS < τ N (static; 1 = always, 0 = never).
    - ``jitter``: collapse recovery jitter, a fraction of the particle std per dimension (static; 0 = none).
    - ``ess_floor``: a step whose ESS (after the update) is below this many particles is flagged
      ``degenerate`` (static, finite and >= 1; default 2: fewer than two effective particles).
    - ``noise_block``: how :func:`run_filter` draws the process noise (static). ``0`` (default):
      each step draws its own inside the loop (the stream of :meth:`step`); ``k`` >= 1: the noise
      of ``k`` steps in one call before those steps run (one draw of shape ``(k, noise_dim, N)``,
      a last shorter block for the remainder); ``None``: blocks of as many steps as fit in
      ``2**21`` draws (8 MiB in float32), the whole run for short ones. The draws have the same
      distribution either way; only the stream differs. On one CPU core the in-loop draw, fused
      into the transition, measured as fast as or faster than the bulk one, which writes the
      draws to memory and reads them back (``experiments/bench_particle_filter.py``).

    **Outliers.** With Gaussian measurement noise one gross outlier puts all the weight on the
    particle nearest to it (the log-likelihood spread across particles grows with the square of
    the residual): the step is flagged ``degenerate`` and counted in ``n_degenerate``. The remedy
    is a heavy-tailed measurement noise, e.g. ``ExpressionDegradation(...,
    measurement_noise=StudentTNoise(4.0))``, whose log-likelihood grows only logarithmically in
    the residual, so an outlier leaves the weights nearly uniform.
    """

    model: AbstractDegradationModel
    n_particles: int = eqx.field(static=True)
    resampling: str = eqx.field(static=True, default="systematic")
    ess_threshold: float = eqx.field(static=True, default=0.5)
    jitter: float = eqx.field(static=True, default=0.0)
    ess_floor: float = eqx.field(static=True, default=2.0)
    noise_block: Optional[int] = eqx.field(static=True, default=0)

    def __check_init__(self):
        if not (isinstance(self.n_particles, int) and self.n_particles >= 1):
            raise ValueError(f"SIRParticleFilter: n_particles must be an integer >= 1, got {self.n_particles!r}")
        if not 0.0 <= self.ess_threshold <= 1.0:
            raise ValueError(f"SIRParticleFilter: ess_threshold must be in [0, 1], got {self.ess_threshold}")
        if not (self.jitter >= 0.0 and math.isfinite(self.jitter)):
            raise ValueError(f"SIRParticleFilter: jitter must be finite and >= 0, got {self.jitter}")
        if not (self.ess_floor >= 1.0 and math.isfinite(self.ess_floor)):
            raise ValueError(f"SIRParticleFilter: ess_floor must be finite and >= 1 [particles], got {self.ess_floor}")
        if self.noise_block is not None and not (
            isinstance(self.noise_block, int) and not isinstance(self.noise_block, bool) and self.noise_block >= 0
        ):
            raise ValueError(f"SIRParticleFilter: noise_block must be None or an integer >= 0 [steps], got {self.noise_block!r}")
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

    def propagate(self, key: PRNGKeyArray, particles: Float[Array, "d N"], t, dt, eps=None) -> Float[Array, "d N"]:
        """Move every particle one step ``t -> t + dt`` with bulk-drawn process noise.

        ``eps`` ``(noise_dim, N)``: standard draws from the model's ``process_noise`` to use
        instead of drawing them from ``key`` (``key`` is then unused).
        """
        if eps is None:
            eps = self.model.process_noise.sample(key, (self.model.noise_dim, particles.shape[1]), particles.dtype)
        return jax.vmap(self.model.transition, in_axes=(1, 1, None, None), out_axes=1)(particles, eps, t, dt)

    def step(
        self, key: PRNGKeyArray, state: ParticleFilterState, t, y
    ) -> tuple[ParticleFilterState, ParticleFilterInfo]:
        """One SIR step to measurement time ``t`` [h] with measurement ``y`` (NaN = missing)."""
        new, info, _, _ = self._step(key, state, t, y)
        return new, info

    def _step(self, key, state, t, y, eps=None):
        # the step and the weighted moments of its updated, not yet resampled, particles;
        # ``eps``: this step's process noise, drawn beforehand (run_filter draws a whole block)
        k_prop, k_res, k_jit = jax.random.split(key, 3)
        dtype = state.particles.dtype
        t = jnp.asarray(t, dtype)
        y = jnp.asarray(y, dtype)
        n = self.n_particles
        z = self.propagate(k_prop, state.particles, state.t, t - state.t, eps)

        missing = ~jnp.isfinite(y)
        y_safe = jnp.where(missing, jnp.zeros_like(y), y)
        ll = jax.vmap(self.model.log_likelihood, in_axes=(None, 1, None))(y_safe, z, t)
        ll = jnp.where(missing, 0.0, jnp.where(jnp.isnan(ll), -jnp.inf, ll))
        joint = state.log_weights + ll
        m = jnp.max(joint)
        collapsed = ~missing & ~jnp.isfinite(m)
        # one exp per particle gives the normaliser, the weights, the ESS and the largest weight
        # (the hot loop is exp/RNG bound); a collapse is an uninformative measurement: uniform weights
        joint = jnp.where(collapsed, jnp.zeros_like(joint), joint)
        m = jnp.where(collapsed, jnp.zeros_like(m), m)
        e = jnp.exp(joint - m)
        s = jnp.sum(e)
        w = e / s
        log_s = jnp.log(s)
        lw = jnp.where(missing, state.log_weights, joint - (m + log_s))
        inc = jnp.where(missing | collapsed, jnp.zeros_like(m), m + log_s)
        ess = s * s / jnp.sum(e * e)
        max_w = 1.0 / s  # the largest e is exp(0) = 1

        if self.jitter > 0.0:

            def _jitter(zz):
                _, sd = _weighted_moments_w(zz, w)
                return zz + self.jitter * sd[:, None] * jax.random.normal(k_jit, zz.shape, dtype)

            z = jax.lax.cond(collapsed, _jitter, lambda zz: zz, z)

        mean, std = _weighted_moments_w(z, w)
        do_resample = ess < self.ess_threshold * n
        resampler = get_resampler(self.resampling)
        log_n = jnp.log(jnp.asarray(n, dtype))

        def _resample(args):
            zz, _ = args
            idx = resampler(k_res, w, n)
            return zz[:, idx], jnp.full((n,), -log_n)

        # under vmap the cond becomes a select and both branches run
        z, lw = jax.lax.cond(do_resample, _resample, lambda a: a, (z, lw))
        new = ParticleFilterState(particles=z, log_weights=lw, t=t, log_evidence=state.log_evidence + inc)
        info = ParticleFilterInfo(
            ess=ess,
            max_weight=max_w,
            resampled=do_resample,
            missing=missing,
            collapsed=collapsed,
            degenerate=collapsed | (ess < self.ess_floor),
            log_likelihood=inc,
        )
        return new, info, mean, std


def _check_times_concrete(times, name: str = "times", t_start=None) -> None:
    """ValueError naming ``times``, the offending value and the rule, for concrete (non-traced) times."""
    if isinstance(times, jax.core.Tracer):
        return
    a = np.asarray(times)
    bad = ~np.isfinite(a)
    if bad.any():
        i = tuple(int(j) for j in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite, got {name}[{', '.join(map(str, i))}] = {a[i]}")
    d = np.diff(a, axis=-1)
    if (d <= 0).any():
        i = tuple(int(j) for j in np.argwhere(d <= 0)[0])
        j = i[:-1] + (i[-1] + 1,)
        raise ValueError(
            f"{name} must be strictly increasing, got {name}[{', '.join(map(str, i))}] = {a[i]} "
            f"followed by {name}[{', '.join(map(str, j))}] = {a[j]}"
        )
    if t_start is not None and not isinstance(t_start, jax.core.Tracer):
        t_s = np.asarray(t_start)
        if not np.all(np.isfinite(t_s)):
            raise ValueError(f"t0 must be finite, got {t_s.tolist()}")
        first = a[..., 0]
        if np.any(first < t_s):
            raise ValueError(f"{name} must not start before the filter's start time {t_s.tolist()}, got {name}[0] = {first.tolist()}")


def _guard_times(times, t_start):
    """``eqx.error_if`` guards on traced measurement times (finite, strictly increasing, not before ``t_start``)."""
    times = eqx.error_if(times, ~jnp.all(jnp.isfinite(times)), "run_filter: times must be finite")
    times = eqx.error_if(times, ~jnp.isfinite(t_start), "run_filter: t0 (the filter state's time) must be finite")
    times = eqx.error_if(times, jnp.any(jnp.diff(times) <= 0), "run_filter: times must be strictly increasing")
    return eqx.error_if(times, times[0] < t_start, "run_filter: times must not start before the filter state's time (t0)")


# the largest bulk process-noise draw run_filter makes by default [draws]
_AUTO_NOISE_ELEMENTS = 2**21


def _noise_block_steps(pf, n_steps: int) -> int:
    """Steps per bulk noise draw: ``pf.noise_block``, or (None) as many as fit in ``_AUTO_NOISE_ELEMENTS``."""
    if pf.noise_block is not None:
        return min(pf.noise_block, n_steps)
    per_step = pf.model.noise_dim * pf.n_particles
    return max(1, min(n_steps, _AUTO_NOISE_ELEMENTS // per_step))


@eqx.filter_jit
def _run_filter(pf, key, times, ys, t0, init_state, keep_states):
    pf = eqx.tree_at(lambda p: p.model, pf, pf.model.check_params())
    n_steps = times.shape[0]
    block = _noise_block_steps(pf, n_steps)
    if block == 0:
        k_init, k_steps = jax.random.split(key)
    else:
        k_init, k_steps, k_noise = jax.random.split(key, 3)
    if init_state is None:
        state = pf.init(k_init, times[0] if t0 is None else t0, dtype=times.dtype)
    else:
        state = init_state
    times = _guard_times(times, state.t)
    keys = jax.random.split(k_steps, n_steps)
    dtype = state.particles.dtype
    q, n = pf.model.noise_dim, pf.n_particles

    def body(s, inp):
        k, t, y, eps = inp
        s, info, mean, std = pf._step(k, s, t, y, eps)
        return s, (mean, std, info, s if keep_states else None)

    def run_block(s, k_blk, inp):
        # one bulk draw of the block's process noise, then the block's steps
        eps = None if k_blk is None else pf.model.process_noise.sample(k_blk, (inp[0].shape[0], q, n), dtype)
        return jax.lax.scan(body, s, (*inp, eps))

    inputs = (keys, times, ys)
    if block == 0:
        state, outs = run_block(state, None, inputs)
    else:
        n_full, rest = divmod(n_steps, block)
        blk_keys = jax.random.split(k_noise, n_full + (rest > 0))
        full = jax.tree.map(lambda a: a[: n_full * block].reshape(n_full, block, *a.shape[1:]), inputs)

        def outer(s, inp):
            k_blk, blk = inp
            return run_block(s, k_blk, blk)

        state, outs = jax.lax.scan(outer, state, (blk_keys[:n_full], full))
        outs = jax.tree.map(lambda a: a.reshape(n_full * block, *a.shape[2:]), outs)
        if rest:
            state, tail = run_block(state, blk_keys[n_full], jax.tree.map(lambda a: a[n_full * block :], inputs))
            outs = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), outs, tail)
    mean, std, info, states = outs
    count = lambda flags: jnp.sum(flags.astype(jnp.int32))
    return FilterOutput(
        state=state,
        mean=mean,
        std=std,
        info=info,
        n_missing=count(info.missing),
        n_collapsed=count(info.collapsed),
        n_degenerate=count(info.degenerate),
        n_resampled=count(info.resampled),
        states=states,
    )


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
    r"""Filter one unit's measurement sequence with ``lax.scan`` (jit-compiled).

    **Arguments:**

    - `pf`: the :class:`SIRParticleFilter`.
    - `key`: PRNG key (split into the initial draw and one key per step).
    - `times`: ``(T,)`` measurement times [h], finite and strictly increasing, the first not
      before the start time (it may equal it).
    - `ys`: ``(T,)`` measurements of the fault indicator (NaN/inf = missing: prediction only).
    - `t0`: start time of the prior [h] (default ``times[0]``); ignored if `init_state` is given.
    - `init_state`: continue from this state instead of drawing from the prior.
    - `keep_states`: also return every intermediate state (memory ``T × N × d``).

    **Returns:** a :class:`FilterOutput`. Check ``n_degenerate`` (and ``n_collapsed``): a
    non-zero count means some update rested on about one particle (see :class:`SIRParticleFilter`).

    **Raises:** ``ValueError`` (naming the argument and the value) for wrong shapes and, when
    concrete, non-finite or non-increasing ``times`` or a non-finite ``t0``; at run time through
    ``eqx.error_if`` the same checks on traced values and those of the model's parameters
    (``check_params``).
    """
    if times.ndim != 1 or ys.shape != times.shape:
        raise ValueError(f"times and ys must both be (T,), got {times.shape} and {ys.shape}")
    if times.shape[0] < 1:
        raise ValueError("times must hold at least one measurement time, got shape (0,)")
    if init_state is None:
        _check_times_concrete(times, t_start=t0)
    else:
        _check_times_concrete(times, t_start=init_state.t)
    return _run_filter(pf, key, times, ys, t0, init_state, keep_states)


@eqx.filter_jit
def _run_filter_batch(pf, keys, times, ys, keep_states, batch_size):
    one = lambda k, t, y: _run_filter(pf, k, t, y, None, None, keep_states)
    if batch_size is None:
        return jax.vmap(one)(keys, times, ys)
    if batch_size == 1:  # a plain scan keeps lax.cond a branch (vmap would run both sides)
        return jax.lax.map(lambda a: one(*a), (keys, times, ys))
    return jax.lax.map(lambda a: one(*a), (keys, times, ys), batch_size=batch_size)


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
    1e4 particles in all measured fastest); ``1`` runs the units one after the other with no
    vmap, so resampling runs only at the steps that need it; ``None`` vmaps all units at once.
    Validation as in :func:`run_filter`, per unit.
    """
    if times.ndim != 2 or ys.shape != times.shape:
        raise ValueError(f"times and ys must both be (U, T), got {times.shape} and {ys.shape}")
    if batch_size is not None and not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValueError(f"batch_size must be None or an integer >= 1, got {batch_size!r}")
    _check_times_concrete(times)
    return _run_filter_batch(pf, keys, times, ys, keep_states, batch_size)
