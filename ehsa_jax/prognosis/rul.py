r"""Long-term prediction to the hazard zone and the RUL distribution (paper §11.3, eq. 7).

The hazard zone is the interval $[H_{lb}, H_{up}]$ of the fault indicator in which failure
becomes certain: $p(\mathrm{Failure} | x) = \mathrm{clip}((x - H_{lb}) / (H_{up} - H_{lb}), 0, 1)$ (a
linear ramp, i.e. a failure threshold $H \sim U[H_{lb}, H_{up}]$; $H_{lb} = H_{up}$ is a hard threshold;
for a decreasing indicator the ramp is mirrored).

Each particle trajectory is propagated from the filter's time t with the model's transition (its
process noise included), and its failure CDF is $F_i(k) = p(\mathrm{Failure} | \max_{j \le k} x_i(t + j\,dt))$:
the running maximum because the unit fails at the *first* entry into the failed region. The RUL
distribution is reported two ways:

- Rao-Blackwellised over the threshold: $\hat F(k) = \sum_i w_i F_i(k)$ (eq. 7 with the law of
  total probability), giving ``cdf`` on the lead-time grid and ``prob_fail_horizon``;
- weighted samples: one threshold $H_i \sim U[H_{lb}, H_{up}]$ per particle and
  $r_i = k_i\, dt$ with $k_i$ the first step with $\max_{j\le k} x_i \ge H_i$. ``mean``,
  ``median`` and the interval come from these samples. Particles that have not failed within the
  ``n_steps`` horizon are **censored** at ``n_steps · dt`` (so ``mean`` is then a restricted mean)
  and their total weight is returned as ``censored``.

RUL is resolved to the prediction step ``dt`` [h].
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional, Union

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .models import AbstractDegradationModel
from .noise import default_float
from .particle_filter import ParticleFilterState


def weighted_quantile(
    samples: Float[Array, " N"], weights: Optional[Float[Array, " N"]], q: Union[float, ArrayLike]
) -> Float[Array, "..."]:
    r"""Quantile of a weighted sample set: the inverse of the weighted empirical CDF.

    $q_p = \min\{r_j : \sum_{k: r_k \le r_j} \bar w_k \ge p\}$ with $\bar w = w / \sum w$.

    **Arguments:**

    - `samples`: ``(N,)`` sample values (e.g. RUL [h]).
    - `weights`: ``(N,)`` non-negative weights, or ``None`` for uniform.
    - `q`: probability level(s) in [0, 1], scalar or any shape.

    **Returns:** the quantile(s), shape of ``q``, unit of ``samples``.
    """
    samples = jnp.asarray(samples)
    w = jnp.ones_like(samples) if weights is None else jnp.asarray(weights)
    order = jnp.argsort(samples)
    s = samples[order]
    cdf = jnp.cumsum(w[order])
    cdf = cdf / cdf[-1]
    q = jnp.asarray(q, dtype=cdf.dtype)
    # a tiny relative slack so that p exactly on a CDF step (e.g. 0.5 of 4 equal weights)
    # selects that step despite rounding in the cumulative sum
    idx = jnp.searchsorted(cdf, q - 8 * jnp.finfo(cdf.dtype).eps, side="left")
    return s[jnp.clip(idx, 0, s.shape[0] - 1)]


class HazardZone(eqx.Module):
    r"""Hazard zone $[H_{lb}, H_{up}]$ of the fault indicator [unit of x].

    ``increasing=True`` (default): failure when x rises into the zone; False: when it falls.
    Both bounds must be finite with ``lower <= upper`` (equal: a hard threshold): ``ValueError``
    naming the bound and its value when concrete, ``eqx.error_if`` when traced.
    """

    lower: Float[Array, ""]  # H_lb [f]
    upper: Float[Array, ""]  # H_up [f]
    increasing: bool = eqx.field(static=True, default=True)

    def __init__(self, lower, upper, increasing: bool = True, dtype=None):
        dtype = default_float() if dtype is None else dtype
        lower = jnp.asarray(lower, dtype)
        upper = jnp.asarray(upper, dtype)
        if not isinstance(increasing, bool):
            raise ValueError(f"HazardZone: increasing must be a bool, got {increasing!r}")
        concrete = not isinstance(lower, jax.core.Tracer) and not isinstance(upper, jax.core.Tracer)
        if concrete:
            lo, up = np.asarray(lower), np.asarray(upper)
            for name, v in (("lower", lo), ("upper", up)):
                if not np.all(np.isfinite(v)):
                    raise ValueError(f"HazardZone: {name} (H_lb/H_up) must be finite, got {name} = {v.tolist()}")
            if np.any(lo > up):
                raise ValueError(f"HazardZone: needs lower <= upper (H_lb <= H_up), got lower = {lo.tolist()} > upper = {up.tolist()}")
        else:
            lower, upper = _guard_bounds(lower, upper)
        self.lower = lower
        self.upper = upper
        self.increasing = increasing

    def check_params(self) -> "HazardZone":
        """The zone with ``eqx.error_if`` checks of its (traced) bounds: finite, ``lower <= upper``."""
        lower, upper = _guard_bounds(self.lower, self.upper)
        return eqx.tree_at(lambda h: (h.lower, h.upper), self, (lower, upper))

    def _oriented(self, x):
        # map to the increasing case: s = x for increasing, -x for decreasing
        if self.increasing:
            return x, self.lower.astype(x.dtype), self.upper.astype(x.dtype)
        return -x, -self.upper.astype(x.dtype), -self.lower.astype(x.dtype)

    def failure_probability(self, x: Float[Array, "..."]) -> Float[Array, "..."]:
        r"""$p(\mathrm{Failure}|x)$: 0 below $H_{lb}$, linear inside, 1 above $H_{up}$ (mirrored if decreasing)."""
        s, lb, ub = self._oriented(x)
        width = ub - lb
        ramp = jnp.clip((s - lb) / jnp.where(width > 0, width, 1.0), 0.0, 1.0)
        return jnp.where(width > 0, ramp, jnp.where(s >= lb, 1.0, 0.0).astype(x.dtype))

    def sample_threshold(self, key: PRNGKeyArray, shape, dtype) -> Float[Array, "..."]:
        """Thresholds H ~ U[H_lb, H_up] in the oriented (increasing) coordinate."""
        lb = self.lower if self.increasing else -self.upper
        ub = self.upper if self.increasing else -self.lower
        u = jax.random.uniform(key, shape, dtype)
        return lb.astype(dtype) + u * (ub - lb).astype(dtype)


def _guard_bounds(lower, upper):
    lower = eqx.error_if(lower, ~jnp.all(jnp.isfinite(lower)), "HazardZone: lower (H_lb) must be finite")
    upper = eqx.error_if(upper, ~jnp.all(jnp.isfinite(upper)), "HazardZone: upper (H_up) must be finite")
    lower = eqx.error_if(lower, jnp.any(lower > upper), "HazardZone: needs lower <= upper (H_lb <= H_up)")
    return lower, upper


class RULPrediction(NamedTuple):
    """RUL distribution of one unit at one time (leading axes when batched). Times in [h].

    - ``samples``/``weights``: ``(N,)`` weighted RUL samples (censored at the horizon).
    - ``mean``, ``median``, ``lower``, ``upper``: restricted mean, median and the central
      ``interval`` quantiles (5 % and 95 % for 0.9) of the samples.
    - ``prob_fail_horizon``: P(RUL <= ``horizon``) from the Rao-Blackwellised CDF.
    - ``censored``: weight of particles not failed within ``n_steps`` (threshold-sampled).
    - ``lead_times``: ``(K,)`` = dt, 2 dt, ..., K dt; ``cdf``: ``(K,)`` P(RUL <= lead time).
    - ``nonfinite``: weight of particles whose predicted indicator became NaN (overflowing trend,
      say); they are not counted as failed, so a non-zero value means ``censored`` and ``cdf``
      are not to be trusted.
    """

    samples: Float[Array, " N"]
    weights: Float[Array, " N"]
    mean: Float[Array, ""]
    median: Float[Array, ""]
    lower: Float[Array, ""]
    upper: Float[Array, ""]
    prob_fail_horizon: Float[Array, ""]
    censored: Float[Array, ""]
    lead_times: Float[Array, " K"]
    cdf: Float[Array, " K"]
    nonfinite: Float[Array, ""]


@eqx.filter_jit
def predict_rul(
    model: AbstractDegradationModel,
    key: PRNGKeyArray,
    state: ParticleFilterState,
    hazard: HazardZone,
    *,
    dt: float,
    n_steps: int,
    horizon: Optional[float] = None,
    interval: float = 0.9,
) -> RULPrediction:
    r"""Propagate the particles to the hazard zone and return the RUL distribution.

    **Arguments:**

    - `model`: the degradation model used for prediction (e.g. ``model.with_frozen_params()``).
    - `key`: PRNG key.
    - `state`: the filter state at the prediction time t [h].
    - `hazard`: the :class:`HazardZone`.
    - `dt`: prediction step [h] (static); `n_steps`: number of steps K (static), horizon K·dt.
    - `horizon`: lead time [h] for ``prob_fail_horizon`` (default K·dt).
    - `interval`: central probability of the reported interval (0.9 -> 5 % and 95 % quantiles).

    **Returns:** a :class:`RULPrediction`.

    **Raises:** ``ValueError`` (at trace time, naming the argument and its value) for
    ``n_steps`` not an integer >= 1, ``dt`` not finite and > 0, ``horizon`` not finite and >= 0,
    ``interval`` outside (0, 1); through ``eqx.error_if`` for a non-finite state (particles,
    log-weights, time), invalid model parameters (``check_params``) or hazard bounds.
    """
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise ValueError(f"predict_rul: n_steps must be an integer >= 1, got {n_steps!r}")
    if not 0.0 < interval < 1.0:
        raise ValueError(f"predict_rul: interval must be in (0, 1), got {interval}")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"predict_rul: dt must be finite and > 0 [h], got {dt}")
    if horizon is not None and not (horizon >= 0 and math.isfinite(horizon)):
        raise ValueError(f"predict_rul: horizon must be None or finite and >= 0 [h], got {horizon}")
    model = model.check_params()
    hazard = hazard.check_params()
    z0 = eqx.error_if(state.particles, ~jnp.all(jnp.isfinite(state.particles)), "predict_rul: state.particles must be finite")
    z0 = eqx.error_if(z0, jnp.any(jnp.isnan(state.log_weights)) | ~jnp.isfinite(state.t), "predict_rul: state.log_weights must not be NaN and state.t must be finite")
    dtype = z0.dtype
    n = z0.shape[1]
    w = jnp.exp(state.log_weights)
    w = w / jnp.sum(w)
    dt_a = jnp.asarray(dt, dtype)
    k_thr, k_steps = jax.random.split(key)
    thr = hazard.sample_threshold(k_thr, (n,), dtype)
    sign = 1.0 if hazard.increasing else -1.0
    big = jnp.asarray(n_steps * dt, dtype)  # the horizon K dt, where censored samples are put

    def body(carry, inp):
        c, run_max, rul = carry
        k, step = inp
        t = state.t + step.astype(dtype) * dt_a
        eps = model.process_noise.sample(k, (model.noise_dim, n), dtype)
        c = jax.vmap(model.predict_step, in_axes=(1, 1, None, None), out_axes=1)(c, eps, t, dt_a)
        # NaN propagates through the running maximum, which marks the particle non-finite for good
        x = jax.vmap(model.predict_indicator, in_axes=(1, None))(c, t + dt_a)
        run_max = jnp.maximum(run_max, sign * x)
        lead = (step + 1).astype(dtype) * dt_a
        rul = jnp.where(jnp.isinf(rul) & (run_max >= thr), lead, rul)
        p_fail = hazard.failure_probability(sign * run_max)
        return (c, run_max, rul), jnp.sum(jnp.where(jnp.isnan(p_fail), 0.0, w * p_fail))

    run0 = sign * jax.vmap(model.indicator, in_axes=1)(z0)
    c0 = jax.vmap(model.predict_init, in_axes=(1, None), out_axes=1)(z0, state.t)
    # particles already in the failed region have RUL 0
    rul0 = jnp.where(run0 >= thr, jnp.zeros((n,), dtype), jnp.full((n,), jnp.inf, dtype))
    keys = jax.random.split(k_steps, n_steps)
    steps = jnp.arange(n_steps)
    (_, run_max, rul), cdf = jax.lax.scan(body, (c0, run0, rul0), (keys, steps))
    bad = jnp.isnan(run_max)
    nonfinite = jnp.sum(jnp.where(bad, w, 0.0))
    censored = jnp.sum(jnp.where(jnp.isinf(rul) & ~bad, w, 0.0))
    rul = jnp.minimum(rul, big)
    lead_times = (jnp.arange(n_steps, dtype=dtype) + 1.0) * dt_a
    h = n_steps * dt if horizon is None else horizon
    k_h = jnp.clip(jnp.floor(jnp.asarray(h, dtype) / dt_a + 1e-6).astype(jnp.int32) - 1, -1, n_steps - 1)
    p0 = jnp.sum(w * hazard.failure_probability(sign * run0))
    p_h = jnp.where(k_h >= 0, cdf[jnp.maximum(k_h, 0)], p0)
    a = 0.5 * (1.0 - interval)
    q = weighted_quantile(rul, w, jnp.array([a, 0.5, 1.0 - a], dtype=dtype))
    return RULPrediction(
        samples=rul,
        weights=w,
        mean=jnp.sum(w * rul),
        median=q[1],
        lower=q[0],
        upper=q[2],
        prob_fail_horizon=p_h,
        censored=censored,
        lead_times=lead_times,
        cdf=cdf,
        nonfinite=nonfinite,
    )
