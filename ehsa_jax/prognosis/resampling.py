r"""Unbiased resampling schemes for sequential Monte Carlo.

Each scheme maps normalised weights $w \in \Delta^{N-1}$ to ``M`` ancestor indices $a_1..a_M$ such
that the offspring counts $O_i = \#\{j : a_j = i\}$ are **unbiased**, $E[O_i] = M\,w_i$ (Douc, Cappé &
Moulines 2005, "Comparison of resampling schemes for particle filtering"). Variances differ:
multinomial $M w_i (1 - w_i)$ (largest), residual, stratified, systematic (smallest in practice,
but not always). All run in O(M log N) or O(M + N) with static shapes, so they jit, vmap and scan.

Residual resampling keeps $\lfloor M w_i \rfloor$ copies of particle i and draws the remaining
$R = M - \sum_i \lfloor M w_i \rfloor$ multinomially from the *residual* weights
$\bar r_i = (M w_i - \lfloor M w_i \rfloor) / R$. (FilterPy's ``residual_resample``, used by
progpy, forms the residual as $w_i - \lfloor M w_i \rfloor$ instead, which is biased; the test
suite shows the difference.)

Robustness in float32 follows blackjax: the cumulative sum is normalised by its last element
and its last entry set to exactly 1, and uniforms are clamped below 1 with ``nextafter``.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int, PRNGKeyArray


def _cumsum(x):
    # a tree (associative) scan: ~3x faster than jnp.cumsum on CPU, and more accurate in float32
    return jax.lax.associative_scan(jnp.add, x)


def _cdf(weights: Float[Array, " N"]) -> Float[Array, " N"]:
    c = _cumsum(weights)
    c = c / c[-1]
    return c.at[-1].set(1.0)


def _below_one(u):
    return jnp.minimum(u, jnp.nextafter(jnp.ones((), u.dtype), jnp.zeros((), u.dtype)))


def _search(cdf, u):
    # ancestor of u is the first i with cdf_i > u
    idx = jnp.searchsorted(cdf, u, side="right")
    return jnp.clip(idx, 0, cdf.shape[0] - 1).astype(jnp.int32)


def systematic(key: PRNGKeyArray, weights: Float[Array, " N"], num_samples: int | None = None) -> Int[Array, " M"]:
    r"""Systematic resampling: one uniform $u_0 \sim U[0,1)$, points $u_j = (j + u_0)/M$.

    Offspring of particle i: $O_i = \lceil M c_i - u_0\rceil - \lceil M c_{i-1} - u_0\rceil$ with
    $c$ the CDF, so $E[O_i] = M w_i$. Computed in O(M + N) with a scatter and a cumulative sum
    (no binary search): ancestor $a_j = \#\{i : \lceil M c_i - u_0 \rceil \le j\}$.

    **Arguments:** `key`, `weights` ``(N,)`` normalised, `num_samples` M (default N).

    **Returns:** ``(M,)`` int32 ancestor indices, sorted.
    """
    n = weights.shape[0]
    m = n if num_samples is None else num_samples
    cdf = _cdf(weights)
    u0 = _below_one(jax.random.uniform(key, (), weights.dtype))
    # number of points u_j strictly below c_i, in [0, M]
    below = jnp.clip(jnp.ceil(m * cdf - u0), 0, m).astype(jnp.int32)
    marks = jnp.zeros((m + 1,), jnp.int32).at[below].add(1, mode="drop", indices_are_sorted=True)
    return jnp.clip(_cumsum(marks[:m]), 0, n - 1).astype(jnp.int32)


def stratified(key: PRNGKeyArray, weights: Float[Array, " N"], num_samples: int | None = None) -> Int[Array, " M"]:
    r"""Stratified resampling: $u_j = (j + U_j)/M$ with independent $U_j \sim U[0,1)$; ancestor = $\min\{i : c_i > u_j\}$.

    **Returns:** ``(M,)`` int32 ancestor indices, sorted.
    """
    n = weights.shape[0]
    m = n if num_samples is None else num_samples
    u = (jnp.arange(m, dtype=weights.dtype) + jax.random.uniform(key, (m,), weights.dtype)) / m
    return _search(_cdf(weights), _below_one(u))


def multinomial(key: PRNGKeyArray, weights: Float[Array, " N"], num_samples: int | None = None) -> Int[Array, " M"]:
    r"""Multinomial resampling: M independent draws $a_j \sim \mathrm{Categorical}(w)$ by inverse CDF.

    **Returns:** ``(M,)`` int32 ancestor indices (unsorted).
    """
    n = weights.shape[0]
    m = n if num_samples is None else num_samples
    u = jax.random.uniform(key, (m,), weights.dtype)
    return _search(_cdf(weights), _below_one(u))


def residual(key: PRNGKeyArray, weights: Float[Array, " N"], num_samples: int | None = None) -> Int[Array, " M"]:
    r"""Residual resampling: $\lfloor M w_i\rfloor$ deterministic copies, the rest multinomial on the residual.

    $R = M - \sum_i \lfloor M w_i \rfloor$ draws from $\bar r_i \propto M w_i - \lfloor M w_i \rfloor$, so
    $E[O_i] = \lfloor M w_i \rfloor + R \bar r_i = M w_i$. Shapes are static: M uniforms are drawn
    and the first $M - R$ slots are overwritten by the deterministic copies.

    **Returns:** ``(M,)`` int32 ancestor indices.
    """
    n = weights.shape[0]
    m = n if num_samples is None else num_samples
    w = weights / jnp.sum(weights)
    mw = m * w
    copies = jnp.floor(mw)
    n_det = jnp.sum(copies).astype(jnp.int32)
    ends = _cumsum(copies.astype(jnp.int32))
    slots = jnp.arange(m, dtype=jnp.int32)
    det_idx = jnp.clip(jnp.searchsorted(ends, slots, side="right"), 0, n - 1).astype(jnp.int32)
    res = mw - copies
    # if M w is integral everywhere, R = 0 and the residual is never used: keep it a valid pmf
    res = jnp.where(jnp.sum(res) > 0, res, jnp.ones_like(res))
    rnd_idx = _search(_cdf(res), _below_one(jax.random.uniform(key, (m,), weights.dtype)))
    return jnp.where(slots < n_det, det_idx, rnd_idx)


RESAMPLERS: dict[str, Callable] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
    "residual": residual,
}


def get_resampler(name: str) -> Callable:
    """The resampling function for ``name`` in ``{"systematic", "stratified", "multinomial", "residual"}``."""
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise ValueError(f"unknown resampling scheme {name!r}; choose from {sorted(RESAMPLERS)}") from None
