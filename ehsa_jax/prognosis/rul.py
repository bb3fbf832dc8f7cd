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

from typing import NamedTuple, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from ..metrics import weighted_quantile
from .models import AbstractDegradationModel
from .noise import default_float
from .particle_filter import ParticleFilterState


class HazardZone(eqx.Module):
    r"""Hazard zone $[H_{lb}, H_{up}]$ of the fault indicator [unit of x].

    ``increasing=True`` (default): failure when x rises into the zone; False: when it falls.
    """

    lower: Float[Array, ""]  # H_lb [f]
    upper: Float[Array, ""]  # H_up [f]
    increasing: bool = eqx.field(static=True, default=True)

    def __init__(self, lower, upper, increasing: bool = True, dtype=None):
        dtype = default_float() if dtype is None else dtype
        self.lower = jnp.asarray(lower, dtype)
        self.upper = jnp.asarray(upper, dtype)
        self.increasing = increasing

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


class RULPrediction(NamedTuple):
    """RUL distribution of one unit at one time (leading axes when batched). Times in [h].

    - ``samples``/``weights``: ``(N,)`` weighted RUL samples (censored at the horizon).
    - ``mean``, ``median``, ``lower``, ``upper``: restricted mean, median and the central
      ``interval`` quantiles (5 % and 95 % for 0.9) of the samples.
    - ``prob_fail_horizon``: P(RUL <= ``horizon``) from the Rao-Blackwellised CDF.
    - ``censored``: weight of particles not failed within ``n_steps`` (threshold-sampled).
    - ``lead_times``: ``(K,)`` = dt, 2 dt, ..., K dt; ``cdf``: ``(K,)`` P(RUL <= lead time).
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
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if not 0.0 < interval < 1.0:
        raise ValueError(f"interval must be in (0, 1), got {interval}")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    z0 = eqx.error_if(
        state.particles, hazard.lower > hazard.upper, "hazard zone needs H_lb <= H_up (lower <= upper)"
    )
    dtype = z0.dtype
    n = z0.shape[1]
    w = jnp.exp(state.log_weights)
    w = w / jnp.sum(w)
    dt_a = jnp.asarray(dt, dtype)
    k_thr, k_steps = jax.random.split(key)
    thr = hazard.sample_threshold(k_thr, (n,), dtype)
    sign = 1.0 if hazard.increasing else -1.0
    big = jnp.asarray(n_steps * dt, dtype)  # the horizon K dt, where censored samples are put

    def indicator(z):
        return sign * jax.vmap(model.indicator, in_axes=1)(z)

    def body(carry, inp):
        z, run_max, rul = carry
        k, step = inp
        t = state.t + step.astype(dtype) * dt_a
        eps = model.process_noise.sample(k, (model.noise_dim, n), dtype)
        z = jax.vmap(model.transition, in_axes=(1, 1, None, None), out_axes=1)(z, eps, t, dt_a)
        run_max = jnp.maximum(run_max, indicator(z))
        lead = (step + 1).astype(dtype) * dt_a
        rul = jnp.where(jnp.isinf(rul) & (run_max >= thr), lead, rul)
        p_fail = hazard.failure_probability(sign * run_max)
        return (z, run_max, rul), jnp.sum(w * p_fail)

    run0 = indicator(z0)
    # particles already in the failed region have RUL 0
    rul0 = jnp.where(run0 >= thr, jnp.zeros((n,), dtype), jnp.full((n,), jnp.inf, dtype))
    keys = jax.random.split(k_steps, n_steps)
    steps = jnp.arange(n_steps)
    (_, _, rul), cdf = jax.lax.scan(body, (z0, run0, rul0), (keys, steps))
    censored = jnp.sum(jnp.where(jnp.isinf(rul), w, 0.0))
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
    )
