r"""The rig's likelihood: the expected trajectory of the noisy loop and its covariance, by Monte Carlo.

A rig record is one realisation $y = f(\theta, \eta)$ of a loop with sensor noise η and
quantisers *inside* it: each ECU closes its loop on its noisy, quantised LVDT, so the noise moves
the trajectory (through the valve's null region, the friction, the current limit), not only the
recorded samples. The likelihood is the Gaussian one of the data about the expected trajectory,

$$ y \sim \mathcal N\big(m(\theta), \Sigma\big), \qquad m(\theta) = \mathrm E_\eta f(\theta, \eta),
   \qquad \Sigma = \mathrm{Cov}_\eta f(\hat\theta, \eta), $$

both taken by Monte Carlo over M noise realisations of the calibration model
(`NoiseModel`; estimated for a calibration problem by `ehsa_jax.calibration.problem.estimate_noise`):

- **Quantisers as noise** (`dithered`). Each ADC's input carries noise of the order of its
  quantum (LVDT: 20 µm rms on 17.7 µm), so its error is uniform, of variance q²/12 and
  independent of the input (Widrow's condition), and the mean of the quantised reading is the
  input: the model replaces every ADC by that variance added to its channel's noise, ideal
  converters otherwise. The staircase itself would make the likelihood a step function of θ
  (for fixed η, a change of θ flips quantisation decisions along the whole closed-loop
  trajectory), which no gradient method can use; the straight-through derivative does not remove
  those jumps from the value. The DAC is not represented: its 3.9 µA step is dithered by the
  ≈ 18 µA of LVDT noise the loop feeds back. docs/design.md ("Calibration") gives the measured
  agreement of the two models' means and spreads.
- **Mean**: $m(\theta) = y_0(\theta) + \delta$, with $y_0$ the noise-free model and
  $\delta = \bar y_M(\hat\theta) - y_0(\hat\theta)$ the noise-induced shift at the current estimate,
  re-estimated after each fit pass (`ehsa_jax.calibration.fit`). Over a posterior a thousand
  times narrower than the tolerance band δ is constant to well within its Monte Carlo error
  (docs/design.md).
- **Covariance**: per test, a vector autoregression of order p (chosen by BIC, ≤ ``max_order``)
  over the 8 channels (4 per actuator, in units of their sigmas) fitted to the realisations'
  deviations from their mean, $e_t = d_t - \sum_{k\le p} A_k d_{t-k}$, innovations of covariance
  $S = LL^\top$, and a per-tick, per-channel scale $v_t$ of $L^{-1}e_t$ (a moving average over
  ±``window`` ticks) for what changes along a test (the current limit, the rate limit). In a
  closed-loop test the coil current is the ECU's law of the previous ticks' LVDT readings: the
  regression on the lags removes it (its innovation falls from 6 to 1 channel sigma).
- Whitened residuals $w_t = L^{-1}(r_t - \sum_k A_k r_{t-k}) / (v_t \sqrt{c})$ with
  $c = (M + 1)/(M - 1)$: the deviations from the sample mean have variance (1 − 1/M) Σ, and the
  data's residual about the estimated mean (1 + 1/M) Σ.

The robust loss of `ehsa_jax.calibration.problem` then acts on ``w`` (Gaussian inside its δ).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from ..params import PairParams

ADC = (("lvdt_noise", "lvdt_range", "lvdt_bits"), ("lvt_noise", "lvt_range", "lvt_bits"),
       ("dp_noise", "dp_range", "dp_bits"), ("current_noise", "current_range", "current_bits"))
N_MC = 32  # noise realisations per estimate
MAX_ORDER = 8  # largest VAR order tried
WINDOW = 10  # ticks each side of the moving average of the innovation scale
SCALE_FLOOR = 0.1  # smallest innovation scale (a channel pinned at a range still has its noise)


def dithered(params: PairParams) -> PairParams:
    r"""``params`` with each ADC's quantisation added to its channel's noise: σ² → σ² + q²/12,
    q = 2 range / 2^bits (LVDT, spool LVT, ΔP, coil current). Run with ``converters="ideal"``."""
    se = params.sensors
    vals = tuple(jnp.sqrt(getattr(se, n) ** 2 + (2.0 * getattr(se, r) / jnp.exp2(getattr(se, b))) ** 2 / 12.0)
                 for n, r, b in ADC)
    return eqx.tree_at(lambda p: tuple(getattr(p.sensors, n) for n, _, _ in ADC), params, vals)


class NoiseModel(eqx.Module):
    """The noise-induced shift and the whitening of one rig batch (module doc).

    - ``shift`` ``(B, T, 2, 4)``: δ, E[y] − y0 at the reference point [signal units].
    - ``coef`` ``(B, P, 8, 8)``: VAR coefficients A_k (zero past each test's order).
    - ``linv`` ``(B, 8, 8)``: L⁻¹ of the innovation covariance.
    - ``scale`` ``(B, T, 8)``: √c v_t, the innovation scale per tick and channel.
    - ``order`` ``(B,)``: the VAR order of each test; ``n_mc``: realisations behind the estimate.
    """

    shift: jax.Array
    coef: jax.Array
    linv: jax.Array
    scale: jax.Array
    order: jax.Array
    n_mc: int = eqx.field(static=True)


def whiten(noise: NoiseModel, r):
    r"""Whitened residuals ``(B, T, 8)`` of residuals ``r`` ``(B, T, 8)`` in channel sigmas:
    $w_t = L^{-1}(r_t - \sum_k A_k r_{t-k}) / s_t$ (ticks before the start count as 0)."""
    p = noise.coef.shape[1]
    t = r.shape[1]
    pad = jnp.pad(r, ((0, 0), (p, 0), (0, 0)))
    lags = jnp.stack([pad[:, p - k:p - k + t] for k in range(1, p + 1)], axis=1)  # (B, P, T, 8)
    e = r - jnp.einsum("bktj,bkij->bti", lags, noise.coef)
    return jnp.einsum("bij,btj->bti", noise.linv, e) / noise.scale


def _var_orders(d: np.ndarray, max_order: int):
    """Least-squares VAR(p) of deviations ``d`` ``(M, T, 8)`` for p = 0 … ``max_order`` on the rows
    t >= ``max_order`` (the same rows for every order): ``[(A (p, 8, 8), S (8, 8), n_rows), ...]``.

    From the normal equations of the largest order: the lag-k columns are the same for every p.
    """
    m, t, c = d.shape
    lo = max_order
    y = d[:, lo:].reshape(-1, c)
    n = y.shape[0]
    yy = y.T @ y
    if max_order == 0:
        return [(np.zeros((0, c, c)), yy / n, n)]
    x = np.concatenate([d[:, lo - k:t - k] for k in range(1, max_order + 1)], axis=-1).reshape(-1, c * max_order)
    g, h = x.T @ x, x.T @ y
    out = [(np.zeros((0, c, c)), yy / n, n)]
    for p in range(1, max_order + 1):
        k = c * p
        a = np.linalg.solve(g[:k, :k], h[:k])
        out.append((a.T.reshape(c, p, c).transpose(1, 0, 2), (yy - h[:k].T @ a) / n, n))
    return out


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving average over ±``w`` along axis 0 (shorter windows at the ends)."""
    c = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), x]), axis=0)
    n = x.shape[0]
    i = np.arange(n)
    lo, hi = np.maximum(i - w, 0), np.minimum(i + w + 1, n)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def fit_noise_model(real: np.ndarray, y0: np.ndarray, sigma: np.ndarray, lengths: np.ndarray, *,
                    max_order: int = MAX_ORDER, window: int = WINDOW) -> NoiseModel:
    r"""The `NoiseModel` of Monte Carlo realisations ``real`` ``(M, B, T, 2, 4)`` about the noise-free
    signals ``y0`` ``(B, T, 2, 4)``; ``sigma`` ``(4,)`` channel sigmas, ``lengths`` ``(B,)`` ticks.

    Per test: VAR order by BIC on the rows t ≥ ``max_order`` (the same rows for every order), then
    the innovations' Cholesky factor and their moving-average scale (module doc).
    """
    m, b, t = real.shape[:3]
    if m < 4:
        raise ValueError(f"a noise model needs at least 4 realisations, got {m}")
    mean = real.mean(0)
    dev = ((real - mean) / sigma).reshape(m, b, t, 8)
    coef = np.zeros((b, max_order, 8, 8))
    linv = np.zeros((b, 8, 8))
    scale = np.ones((b, t, 8))
    orders = []
    c = (m + 1.0) / (m - 1.0)
    for ib in range(b):
        n_b = int(lengths[ib])
        d = dev[:, ib, :n_b]
        best = None
        for p, (a, s, n) in enumerate(_var_orders(d, min(max_order, n_b // 4))):
            sign, logdet = np.linalg.slogdet(s)
            bic = n * logdet + np.log(n) * a.size if sign > 0 else np.inf
            if best is None or bic < best[0]:
                best = (bic, p, a)
        _, p, a = best
        # Innovations of every tick (zeros before the start, as in `whiten`).
        pad = np.concatenate([np.zeros((m, p, 8)), d], axis=1)
        e = d - sum(pad[:, p - k:p - k + n_b] @ a[k - 1].T for k in range(1, p + 1)) if p else d
        s = np.einsum("mti,mtj->ij", e, e) / (m * n_b)
        li = np.linalg.inv(np.linalg.cholesky(s))
        u = np.einsum("ij,mtj->mti", li, e)
        v = np.sqrt(np.maximum(_moving_mean((u**2).mean(0), window), SCALE_FLOOR**2))
        coef[ib, :p] = a
        linv[ib] = li
        scale[ib, :n_b] = np.sqrt(c) * v
        orders.append(p)
    return NoiseModel(jnp.asarray(mean - y0), jnp.asarray(coef), jnp.asarray(linv), jnp.asarray(scale),
                      jnp.asarray(orders), int(m))


def noise_keys(key, n_mc: int, n_tests: int):
    """``(n_mc, n_tests)`` PRNG keys of the realisations."""
    return jr.split(key, n_mc * n_tests).reshape(n_mc, n_tests)
