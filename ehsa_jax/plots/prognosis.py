"""Figures of the prognostics results (matplotlib, Agg backend, saved to file).

- :func:`plot_alpha_lambda`: the α-λ plot — mean predicted RUL and its 5–95 % band against the
  true RUL and the shrinking accuracy cone (1 ± α) r_*(t) (Saxena et al. 2010; paper Figs. 12, 18, 20).
- :func:`plot_rul_pdf`: the RUL distribution (weighted histogram) at several prediction times.
- :func:`plot_degradation_fit`: the feature against time with the fitted degradation model and,
  optionally, the hazard zone.
- :func:`plot_case_alpha_lambda`: the α-λ plot of one unit of a fault case's prognosis
  (:class:`ehsa_jax.phm.forecast.CaseResult`; paper Figs. 12, 15, 18, 20).
- :func:`plot_case_prognosis`: an example prognosis of one unit (paper Fig. 11).

Each function takes NumPy-convertible arrays, writes the figure to ``path`` and returns the path.
Agg backend (`ehsa_jax.plots`).
"""

from __future__ import annotations

import os
from typing import Callable, Optional, Sequence

import numpy as np

from ._backend import plt, save

__all__ = ["plot_alpha_lambda", "plot_rul_pdf", "plot_degradation_fit", "plot_case_alpha_lambda", "plot_case_prognosis"]


def _weighted_quantiles(samples: np.ndarray, weights: np.ndarray, qs: Sequence[float]) -> np.ndarray:
    # inverse of the weighted empirical CDF, as in ehsa_jax.prognosis.rul.weighted_quantile
    order = np.argsort(samples)
    s = samples[order]
    c = np.cumsum(weights[order])
    c = c / c[-1]
    return s[np.clip(np.searchsorted(c, np.asarray(qs) - 1e-12, side="left"), 0, s.size - 1)]


def _save(fig, path: str) -> str:
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    save(fig, path, dpi=120, bbox_inches="tight")
    return path


def plot_alpha_lambda(
    path: str,
    times,
    samples,
    weights,
    t_eol: float,
    *,
    alpha: float = 0.2,
    t_p: Optional[float] = None,
    title: str = "α-λ performance",
    time_unit: str = "FH",
    point: str = "median",
) -> str:
    r"""α-λ plot: ⟨r(t)⟩ and its 5–95 % band against r_*(t) = t_EoL − t and the cone $(1 \pm \alpha)\, r_*(t)$.

    **Arguments:** `path` output file; `times` ``(P,)`` prediction times; `samples`/`weights`
    ``(P, N)`` predicted RUL distribution (weights ``None`` = uniform); `t_eol` true end of life;
    `alpha` cone half-width; `t_p` first prediction time (default ``times[0]``), marked with a line;
    `time_unit` axis label; `point` the point prediction drawn, ``"median"`` or ``"mean"`` (the one
    the metrics scored).

    **Returns:** ``path``.
    """
    times = np.asarray(times, float)
    samples = np.asarray(samples, float)
    weights = np.ones_like(samples) if weights is None else np.asarray(weights, float)
    w = weights / weights.sum(axis=1, keepdims=True)
    if point not in ("mean", "median"):
        raise ValueError(f"point = {point!r}; allowed: 'mean', 'median'")
    band = np.stack([_weighted_quantiles(s, ww, (0.05, 0.5, 0.95)) for s, ww in zip(samples, w)])
    pred = np.sum(w * samples, axis=1) if point == "mean" else band[:, 1]
    t_p = times[0] if t_p is None else t_p
    tt = np.linspace(min(t_p, times[0]), t_eol, 200)
    r = t_eol - tt
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.fill_between(tt, (1 - alpha) * r, (1 + alpha) * r, color="0.85", label=f"±{alpha:.0%} cone")
    ax.plot(tt, r, "k--", lw=1, label="true RUL $r_*(t)$")
    ax.fill_between(times, band[:, 0], band[:, 2], color="C0", alpha=0.3, label="5–95 % band")
    ax.plot(times, pred, "C0o-", ms=3, label=f"{point} predicted RUL")
    ax.axvline(t_p, color="0.5", lw=0.8)
    ax.set_xlabel(f"time [{time_unit}]")
    ax.set_ylabel(f"RUL [{time_unit}]")
    ax.set_title(title)
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def plot_rul_pdf(
    path: str,
    times,
    samples,
    weights,
    *,
    t_eol: Optional[float] = None,
    bins: int = 40,
    title: str = "RUL distribution",
    time_unit: str = "FH",
) -> str:
    """The predicted RUL pdf (weighted, normalised histograms) at several prediction times, as end-of-life times t + r.

    **Arguments:** `path`; `times` ``(P,)`` prediction times; `samples`/`weights` ``(P, N)``;
    `t_eol` the true end of life (vertical line) if known; `bins`; `title`; `time_unit`.

    **Returns:** ``path``.
    """
    times = np.asarray(times, float)
    samples = np.asarray(samples, float)
    weights = np.ones_like(samples) if weights is None else np.asarray(weights, float)
    eol = times[:, None] + samples
    lo, hi = np.nanmin(eol), np.nanmax(eol)
    edges = np.linspace(lo, hi if hi > lo else lo + 1.0, bins + 1)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    cmap = plt.get_cmap("viridis")
    for i, (t, e, w) in enumerate(zip(times, eol, weights)):
        dens, _ = np.histogram(e, bins=edges, weights=w / w.sum(), density=True)
        ax.stairs(dens, edges, color=cmap(i / max(1, len(times) - 1)), label=f"t = {t:g} {time_unit}")
    if t_eol is not None:
        ax.axvline(t_eol, color="k", ls="--", lw=1, label="true end of life")
    ax.set_xlabel(f"predicted end of life t + RUL [{time_unit}]")
    ax.set_ylabel(f"density [1/{time_unit}]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_degradation_fit(
    path: str,
    t,
    y,
    model: Callable,
    *,
    hazard: Optional[tuple[float, float]] = None,
    t_max: Optional[float] = None,
    label: str = "fitted model",
    title: str = "feature and degradation model",
    time_unit: str = "FH",
    feature_label: str = "feature",
) -> str:
    """The feature against time with a fitted degradation model (and the hazard zone [H_lb, H_up]).

    **Arguments:** `path`; `t`, `y` ``(T,)`` data; `model` a callable of times (e.g. a
    :class:`ehsa_jax.phm.degradation.FittedExpression`); `hazard` ``(H_lb, H_up)``; `t_max` end of
    the model curve (default ``max(t)``); `label` legend of the curve (e.g. ``str(model)``).

    **Returns:** ``path``.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    tt = np.linspace(np.nanmin(t), np.nanmax(t) if t_max is None else t_max, 400)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(t, y, ".", ms=3, color="0.4", label="feature")
    ax.plot(tt, np.asarray(model(tt), float), "C3-", lw=1.5, label=label)
    if hazard is not None:
        ax.axhspan(hazard[0], hazard[1], color="C1", alpha=0.25, label="hazard zone")
    ax.set_xlabel(f"time [{time_unit}]")
    ax.set_ylabel(feature_label)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _case_unit(case_result, unit):
    units = list(case_result.units)
    if not units:
        raise ValueError("case_result holds no predicted unit")
    if unit is None:
        return units[0]
    for u in units:
        if u.unit == unit:
            return u
    raise ValueError(f"unit {unit!r} is not among the predicted units {[u.unit for u in units]}")


def plot_case_alpha_lambda(case_result, path: str, *, unit: Optional[int] = None, title: Optional[str] = None,
                           time_unit: str = "FH") -> str:
    """The α-λ plot (paper Figs. 12, 15, 18, 20) of one unit of a fault case's prognosis.

    **Arguments:** `case_result` an :class:`ehsa_jax.phm.forecast.CaseResult`; `path` output file;
    `unit` the aircraft id (default: the first predicted unit); `title` (default names the unit and
    its α-λ and RA figures); `time_unit` axis label. The cone half-width is the case's α.

    **Returns:** ``path``. **Raises:** ``ValueError`` when the case holds no predicted unit or not `unit`.
    """
    u = _case_unit(case_result, unit)
    alpha = float(case_result.variants["alpha_lambda"]["alpha"])
    if title is None:
        m = u.metrics
        title = f"α-λ, unit {u.unit}"
        if m:
            title += f": RA {m['ra_mean']:.0%}, CRA {m['cra']:.0%}, PH {m['ph_fh']:.0f} {time_unit}"
    return plot_alpha_lambda(path, u.times, u.samples, u.weights, u.t_eol, alpha=alpha, t_p=u.t_detect,
                             title=title, time_unit=time_unit, point=case_result.variants["ra"]["point"])


def plot_case_prognosis(case_result, path: str, *, unit: Optional[int] = None, at: Optional[float] = None,
                        time_unit: str = "FH", feature_label: str = "feature") -> str:
    """An example prognosis (paper Fig. 11): the feature after detection, the filtered indicator, the
    hazard zone and the predicted end-of-life distribution t + RUL made at one prediction time.

    **Arguments:** `case_result`; `path`; `unit` (default the first predicted unit); `at` the
    prediction time [FH] (default: the row nearest to halfway between detection and end of life);
    `time_unit`, `feature_label` axis labels.

    **Returns:** ``path``.
    """
    u = _case_unit(case_result, unit)
    if u.times.size == 0:
        raise ValueError(f"unit {u.unit} has no prediction row")
    at = 0.5 * (u.t_detect + u.t_eol) if at is None else at
    i = int(np.argmin(np.abs(u.times - at)))
    fig, (ax, axp) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.plot(u.times, u.y, ".", ms=3, color="0.4", label="feature")
    ax.plot(u.times, u.x_mean, "C0-", lw=1.2, label="filtered indicator")
    if u.hazard[1] > u.hazard[0]:
        ax.axhspan(u.hazard[0], u.hazard[1], color="C1", alpha=0.3, label="hazard zone")
    else:
        ax.axhline(u.hazard[0], color="C1", lw=1.5, label="failure threshold")
    ax.axvline(u.times[i], color="0.5", lw=0.8)
    ax.set_ylabel(feature_label)
    ax.set_title(f"prognosis of unit {u.unit} at t = {u.times[i]:.0f} {time_unit}")
    ax.legend(fontsize=8, loc="upper left")
    eol = u.times[i] + u.samples[i]
    w = u.weights[i] / u.weights[i].sum()
    hi = max(float(np.max(eol)), u.t_eol)
    edges = np.linspace(u.times[i], hi if hi > u.times[i] else u.times[i] + 1.0, 60)
    dens, _ = np.histogram(eol, bins=edges, weights=w, density=True)
    axp.stairs(dens, edges, color="C3", fill=True, alpha=0.5, label="predicted end of life")
    axp.axvline(u.t_eol, color="k", ls="--", lw=1, label="true end of life")
    axp.set_xlabel(f"time [{time_unit}]")
    axp.set_ylabel(f"density [1/{time_unit}]")
    axp.legend(fontsize=8)
    return _save(fig, path)
