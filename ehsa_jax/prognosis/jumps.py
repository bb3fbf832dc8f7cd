r"""Jumps in a health-indicator series: the noise model, the jump test and the compound-Poisson
statistics of run-to-failure trajectories (for :class:`~ehsa_jax.prognosis.models.JumpDiffusionDegradation`).

A fault that grows by discrete events (the jet pipe, bent a little further by each gust above
its threshold) shows in its indicator as steps far above the point-to-point scatter. This module
finds them and summarises a set of training trajectories as the parameters of a jump-diffusion:

- **Noise model** (:func:`noise_model`): the indicator's scatter grows with its level when a
  condition-dependent gain multiplies it (the null bias scales with the magnet's temperature-
  dependent torque constant), so $\sigma(x) = \sigma_y + \rho |x|$, fitted to the robust scale of
  the point-to-point increments, $1.4826\,\mathrm{MAD}(\Delta y) / \sqrt 2$, in bins of level.
- **Jump test** (:func:`jump_threshold`): an increment is a jump when it exceeds both
  ``jump_sigma`` times its own noise, $\sqrt{\sigma(x_k)^2 + \sigma(x_{k+1})^2}$, and
  ``jump_min_frac`` of the feature at failure (so that the scatter of a noisy indicator is not
  taken for jumps, however many points it has).
- **Statistics** (:func:`jump_statistics`): over each trajectory from its reference instant to
  its end of life, the jumps' count and sizes, the exposure, the drift and diffusion of the
  increments between jumps, and the share of the rise the jumps carry (the model-selection
  criterion of the paper chain, `ehsa_jax.phm.paper`). A life that ends below the
  hazard zone by more than a jump's threshold ended by a jump after its last point (the failure
  criterion crossed within one flight): that jump is counted in the rate, not in the sizes (its
  size is censored).
- **Online tuning** (:func:`unit_jump_parameters`): the jump rate's conjugate Gamma posterior
  from the training lives' pooled evidence and the unit's own jumps up to each point, and the lognormal jump size fitted to the training jumps pooled with the unit's own.

Times in flight hours [FH]; the indicator in its unit [f], oriented to increase with the fault.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

__all__ = ["JumpStatistics", "noise_model", "jump_threshold", "jump_statistics", "unit_jump_parameters"]


class JumpStatistics(NamedTuple):
    """Compound-Poisson summary of training trajectories (module doc).

    - ``sigma_y`` [f], ``sigma_y_rel`` ρ [-]: the noise model σ(x) = σ_y + ρ|x|.
    - ``n_jumps``: jumps counted (observed, plus one per life that ended by a jump); ``exposure_fh``:
      the summed time from reference instant to end of life [FH]; ``n_lives``: trajectories.
    - ``log_sizes``: ``(M,)`` log of the observed jump sizes [log f].
    - ``drift`` [f/FH] and ``sigma_x`` [f/√FH]: the growth between jumps.
    - ``jump_share``: observed jumps' summed size over the summed rise (last − first point) [-].
    """

    sigma_y: float
    sigma_y_rel: float
    n_jumps: int
    exposure_fh: float
    n_lives: int
    log_sizes: np.ndarray
    drift: float
    sigma_x: float
    jump_share: float


def _robust_scale(d: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(d - np.median(d)))) if d.size else float("nan")


def noise_model(series: Sequence[tuple[np.ndarray, np.ndarray]], points_per_bin: int = 10) -> tuple[float, float]:
    r"""$(\sigma_y, \rho)$ of $\sigma(x) = \sigma_y + \rho |x|$ from ``(t, y)`` series [f, -].

    Each series' increments are sorted by level (the mean of their two points) into bins of
    about ``points_per_bin``; each bin gives $\hat\sigma_b = 1.4826\,\mathrm{MAD}(\Delta y)/\sqrt 2$
    at its median level $L_b$, and a least-squares line $\hat\sigma_b = \sigma_y + \rho |L_b|$ over
    every bin of every series gives the model (ρ clipped at 0, σ_y floored at 5 % of the median
    $\hat\sigma_b$: a line through the origin is not a noise model of a healthy indicator).
    """
    lv, sd = [], []
    for _, y in series:
        y = np.asarray(y, float)
        d = np.diff(y)
        if d.size < 3:
            continue
        level = np.abs(0.5 * (y[1:] + y[:-1]))
        order = np.argsort(level, kind="stable")
        n_bins = max(1, d.size // points_per_bin)
        for idx in np.array_split(order, n_bins):
            lv.append(float(np.median(level[idx])))
            sd.append(_robust_scale(d[idx]) / math.sqrt(2.0))
    if not sd:
        raise ValueError("noise_model: no series with at least 4 points")
    lv, sd = np.asarray(lv), np.asarray(sd)
    floor = 0.05 * float(np.median(sd))
    if np.ptp(lv) > 0 and lv.size >= 2:
        rho, s0 = np.polyfit(lv, sd, 1)
    else:
        rho, s0 = 0.0, float(np.median(sd))
    if rho < 0:
        rho, s0 = 0.0, float(np.median(sd))
    return max(float(s0), floor, 1e-300), float(rho)


def jump_threshold(level, sigma_y: float, sigma_y_rel: float, fail_level: float, jump_sigma: float,
                   jump_min_frac: float):
    r"""The smallest increment from ``level`` that counts as a jump [f]:
    $\max(k\sqrt2\,\sigma(x), f\,|y_{fail}|)$ with k = ``jump_sigma``, f = ``jump_min_frac``."""
    s = sigma_y + sigma_y_rel * np.abs(np.asarray(level, float))
    return np.maximum(jump_sigma * math.sqrt(2.0) * s, jump_min_frac * abs(float(fail_level)))


def jump_statistics(trajs: Sequence[tuple[np.ndarray, np.ndarray]], fail_level: float, *,
                    noise: tuple[float, float], jump_sigma: float = 6.0, jump_min_frac: float = 0.1,
                    eol_gap: Sequence[float] | None = None) -> JumpStatistics:
    r"""The compound-Poisson statistics of aligned training lives ``(τ, y)`` (module doc).

    **Arguments:** ``trajs``: each life from its reference instant (τ = 0 [FH]) to its end of
    life, ``(τ, y)``; ``fail_level``: the feature at failure (the hazard zone's centre) [f];
    ``noise``: ``(σ_y, ρ)`` of :func:`noise_model`; ``eol_gap``: each life's time from its last
    point to its end of life [FH] (default 0), added to the exposure.
    """
    s0, rho = noise
    n_j, expo, sizes, rise, jumped = 0, 0.0, [], 0.0, 0.0
    drift_num, drift_den, resid = 0.0, 0.0, []
    for j, (tau, y) in enumerate(trajs):
        tau, y = np.asarray(tau, float), np.asarray(y, float)
        expo += float(tau[-1] - tau[0]) + (0.0 if eol_gap is None else float(eol_gap[j]))
        if tau.size < 2:
            continue
        d, dt = np.diff(y), np.diff(tau)
        thr = jump_threshold(0.5 * (y[1:] + y[:-1]), s0, rho, fail_level, jump_sigma, jump_min_frac)
        big = d > thr
        n_j += int(big.sum())
        sizes.extend(d[big].tolist())
        jumped += float(d[big].sum())
        rise += float(y[-1] - y[0])
        if fail_level - y[-1] > float(jump_threshold(y[-1], s0, rho, fail_level, jump_sigma, jump_min_frac)):
            n_j += 1  # the life ended by a jump after its last point
        small = ~big
        drift_num += float(d[small].sum())
        drift_den += float(dt[small].sum())
        sk = s0 + rho * np.abs(y[:-1])
        sk1 = s0 + rho * np.abs(y[1:])
        resid.append(np.stack([d[small], dt[small], sk[small] ** 2 + sk1[small] ** 2]))
    drift = drift_num / drift_den if drift_den > 0 else 0.0
    if resid:
        r = np.concatenate(resid, axis=1)
        e2 = (r[0] - drift * r[1]) ** 2 - r[2]
        sigma_x = math.sqrt(max(float(e2.sum()) / max(float(r[1].sum()), 1e-300), 0.0))
    else:
        sigma_x = 0.0
    return JumpStatistics(sigma_y=float(s0), sigma_y_rel=float(rho), n_jumps=n_j, exposure_fh=expo,
                          n_lives=len(trajs), log_sizes=np.log(np.asarray(sizes, float)), drift=drift,
                          sigma_x=sigma_x, jump_share=jumped / rise if rise > 0 else 0.0)


def unit_jump_parameters(stats: JumpStatistics, tau: np.ndarray, y: np.ndarray, fail_level: float, *,
                         jump_sigma: float = 6.0, jump_min_frac: float = 0.1, min_log_std: float = 0.1):
    r"""Per point k of a unit's series from its detection: the jump rate's Gamma posterior
    $(a_k, b_k)$ and the lognormal jump size $(m_k, s_k)$ (module doc), each from points 0..k only.

    Prior: $a_0 = N$, $b_0 = T$, the training jumps N over the training exposure T (the jumps
    come from the fleet's common usage, the gusts of its flights, so every training life counts
    in full); posterior $a_k = a_0 + n_k$, $b_k = b_0 + \tau_k$ with n_k the unit's jumps up to
    point k. (A prior worth only one average life, N/J and T/J, leaves so few jumps in the shape
    that $E[1/\lambda] = b/(a - 1)$, the mean time per jump, is inflated by half or more.) Sizes: mean and standard deviation (at least ``min_log_std``)
    of the log sizes of the training jumps and the unit's jumps up to point k.

    **Returns:** ``(a, b, m, s)``, each ``(K,)`` [-, FH, log f, -].
    """
    tau, y = np.asarray(tau, float), np.asarray(y, float)
    # the events come from the fleet's common usage (the gusts of its flights), so the training
    # lives' evidence pools in full; with no jump in training, half a jump (Jeffreys)
    a0 = max(stats.n_jumps, 0.5)
    b0 = max(stats.exposure_fh, 1e-9)
    d = np.diff(y, prepend=y[:1])
    thr = jump_threshold(0.5 * (y + np.concatenate([y[:1], y[:-1]])), stats.sigma_y, stats.sigma_y_rel,
                         fail_level, jump_sigma, jump_min_frac)
    big = (d > thr) & (np.arange(y.size) > 0)
    n = np.cumsum(big)
    a = a0 + n
    b = b0 + (tau - tau[0])
    base = list(stats.log_sizes)
    m, s = np.empty(y.size), np.empty(y.size)
    pool = list(base)
    for k in range(y.size):
        if big[k]:
            pool.append(math.log(d[k]))
        if len(pool) >= 2:
            m[k], s[k] = float(np.mean(pool)), max(float(np.std(pool, ddof=1)), min_log_std)
        elif len(pool) == 1:
            m[k], s[k] = pool[0], max(1.0, min_log_std)
        else:  # no jump seen anywhere: a jump of the whole gap to failure, widely spread
            m[k], s[k] = math.log(max(abs(fail_level), 1e-300)), 1.0
    return a, b, m, s
