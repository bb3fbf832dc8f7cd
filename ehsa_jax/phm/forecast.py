r"""What a prognoser predicts, and how a prediction is scored against the truth (docs/metrics.md).

- `RULForecast`: the RUL distribution a prognoser gives at every point of a unit from its
  detection on, as weighted samples, with its point summaries. It holds nothing of the unit's
  truth: a prognoser never sees it (`ehsa_jax.phm.stages.AbstractPrognoser`).
- `MetricConfig`: the prognostic metrics' settings (α, β, λ, PH variant, CRA weights, the point
  prediction scored), the same for every prognoser so that two are compared on one scale.
- `score_forecast`: the forecast's rows before the true end of life, the true RUL and the metrics
  of one unit (`UnitPrognosis`); `aggregate` over the units of a case.

Times are flight hours [FH].
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..prognosis.noise import default_float
from . import metrics as MT

__all__ = ["RULForecast", "MetricConfig", "UnitPrognosis", "CaseResult", "score_forecast", "aggregate",
           "UNIT_METRICS"]


class RULForecast(NamedTuple):
    """A prognoser's prediction for one unit: one row per prediction time (NumPy, float64).

    - ``unit``; ``t_detect`` [FH]; ``description``: the degradation model, printed.
    - ``times`` ``(P,)`` [FH]: the unit's points from its detection on; ``y`` ``(P,)`` the
      measurements there [f]; ``x_mean`` ``(P,)`` the filtered indicator [f].
    - ``samples``, ``weights`` ``(P, N)``: the RUL distribution at each row [FH, -].
    - ``mean``, ``median``, ``lower``, ``upper`` (5 % and 95 %) ``(P,)`` [FH]; ``censored``
      ``(P,)``: the weight of particles that had not failed at the prediction horizon [-].
    - ``theta`` ``(P, p)``: the model parameters at each row (their meaning is the prognoser's).
    - ``hazard`` ``(lower, upper)`` [f] where the prognoser thresholds the indicator (NaN where it
      thresholds the fault size itself); ``sigma_y`` [f] its measurement noise.
    """

    unit: int
    t_detect: float
    description: str
    times: np.ndarray
    y: np.ndarray
    x_mean: np.ndarray
    samples: np.ndarray
    weights: np.ndarray
    mean: np.ndarray
    median: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    censored: np.ndarray
    theta: np.ndarray
    hazard: tuple
    sigma_y: float

    def rows(self, keep: np.ndarray) -> "RULForecast":
        """The forecast restricted to the rows ``keep`` ``(P,)`` bool."""
        arrays = {f: getattr(self, f)[keep] for f in ("times", "y", "x_mean", "samples", "weights", "mean", "median",
                                                       "lower", "upper", "censored", "theta")}
        return self._replace(**arrays)


class MetricConfig(eqx.Module):
    """Settings of the prognostic metrics (docs/metrics.md; all static, defaults in brackets).

    ``alpha`` [0.2] (α-λ accuracy, relative bounds), ``beta`` [0.5] (required probability mass),
    ``lambdas`` [(0.25, 0.5, 0.75)], ``ph_alpha`` [0.1] (prognostic horizon, bounds
    α (t_EoL − t_detect)), ``ph_variant`` ["from_then_on"] or "first", ``at_lambda`` ["before"]
    (the prediction at or before t_λ), ``cra_weights`` ["linear"] (later predictions weigh more)
    or "uniform", ``point`` ["median"] or "mean": the point prediction ⟨r⟩ that RA and CRA score.
    The weighted median minimises the expected absolute error, the loss RA takes; a predicted
    RUL distribution is skewed to the right (a slow particle's RUL runs to the horizon) and its
    mean follows that tail (docs/design.md, "The PHM system", has the measured comparison).
    ``coverage_levels`` [(0.5, 0.9)]: the central intervals whose coverage of the true RUL is
    reported (a calibrated prognoser covers with these probabilities).
    """

    alpha: float = eqx.field(static=True, default=0.2)
    beta: float = eqx.field(static=True, default=0.5)
    lambdas: tuple = eqx.field(static=True, default=(0.25, 0.5, 0.75))
    ph_alpha: float = eqx.field(static=True, default=0.1)
    ph_variant: str = eqx.field(static=True, default="from_then_on")
    at_lambda: str = eqx.field(static=True, default="before")
    cra_weights: str = eqx.field(static=True, default="linear")
    point: str = eqx.field(static=True, default="median")
    coverage_levels: tuple = eqx.field(static=True, default=(0.5, 0.9))

    def __check_init__(self):
        def need(name, ok, rule):
            if not ok:
                raise ValueError(f"MetricConfig: {name} must be {rule}, got {getattr(self, name)!r}")

        fin = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        need("alpha", fin(self.alpha) and 0.0 < self.alpha < 1.0, "in (0, 1)")
        need("beta", fin(self.beta) and 0.0 < self.beta <= 1.0, "in (0, 1]")
        need("lambdas", isinstance(self.lambdas, tuple) and len(self.lambdas) >= 1
             and all(fin(v) and 0.0 <= v <= 1.0 for v in self.lambdas), "a non-empty tuple of values in [0, 1]")
        need("ph_alpha", fin(self.ph_alpha) and 0.0 < self.ph_alpha < 1.0, "in (0, 1)")
        need("ph_variant", self.ph_variant in ("from_then_on", "first"), "'from_then_on' or 'first'")
        need("at_lambda", self.at_lambda in MT.AT_LAMBDA, f"one of {MT.AT_LAMBDA}")
        need("cra_weights", self.cra_weights in ("uniform", "linear"), "'uniform' or 'linear'")
        need("point", self.point in ("mean", "median"), "'mean' or 'median'")
        need("coverage_levels", isinstance(self.coverage_levels, tuple) and len(self.coverage_levels) >= 1
             and all(fin(v) and 0.0 < v < 1.0 for v in self.coverage_levels), "a non-empty tuple of values in (0, 1)")

    def variants(self) -> dict:
        """The metric definitions used, for ``results.json``."""
        return {
            "alpha_lambda": {"alpha": self.alpha, "beta": self.beta, "lambdas": list(self.lambdas),
                             "at_lambda": self.at_lambda, "bounds": "relative, (1 ± alpha) r_*(t_i)"},
            "ph": {"alpha": self.ph_alpha, "beta": self.beta, "variant": self.ph_variant,
                   "bounds": "r_*(t_i) ± alpha (t_EoL - t_detect)"},
            "ra": {"point": self.point, "mean": "over the prediction times t_detect <= t_i < t_EoL"},
            "cra": {"lambda": 1.0, "weights": self.cra_weights, "point": self.point},
            "coverage": {"levels": list(self.coverage_levels), "interval": "central, of the weighted RUL samples"},
            "crps": "continuous ranked probability score of the RUL distribution against r_*, mean over predictions [FH]",
            "rul": "RUL = t_EoL - t [FH]",
        }


UNIT_METRICS: tuple[str, ...] = ("ph_fh", "ra_mean", "cra", "rmse_fh", "crps_fh", "mean_spread_fh")
"""Per-unit metrics that `aggregate` averages (with the coverages and α-λ)."""


class UnitPrognosis(NamedTuple):
    """One unit's forecast scored against its truth: ``forecast`` restricted to its rows before the
    true end of life ``t_eol`` [FH], ``rul_true`` ``(P,)`` [FH] and ``metrics`` (dict of floats;
    ``alpha_lambda`` and ``ra_lambda`` lists over λ; ``coverage_<level>`` per coverage level)."""

    forecast: RULForecast
    t_eol: float
    rul_true: np.ndarray
    metrics: dict

    def __getattr__(self, name):  # the forecast's fields read through (u.times, u.samples, ...)
        return getattr(self.forecast, name)


class CaseResult(NamedTuple):
    """The prognosis of a fault case: ``units`` (list of `UnitPrognosis`), ``skipped`` (list of
    ``(unit, reason)``), ``aggregate`` (`aggregate`) and ``variants`` (the metric definitions)."""

    units: list
    skipped: list
    aggregate: dict
    variants: dict

    def to_dict(self) -> dict:
        """JSON-ready summary: the aggregate, the variants and each unit's metrics and model."""
        return {
            "aggregate": self.aggregate,
            "variants": self.variants,
            "units": [
                {"unit": int(u.unit), "t_detect_fh": u.t_detect, "t_eol_fh": u.t_eol, "expression": u.description,
                 "hazard": list(u.hazard), "n_predictions": int(u.times.size), **u.metrics}
                for u in self.units
            ],
            "skipped": [{"unit": int(a), "reason": b} for a, b in self.skipped],
        }


def _crps(samples, weights, truth):
    r"""CRPS of a weighted sample set against one value: $E|X - y| - \tfrac12 E|X - X'|$ [unit of X].

    With the samples sorted and $F_i$ the cumulative weights, $E|X - X'| = 2 \sum_i w_i x_i (2F_i - w_i - 1)$
    (the Gini mean difference of a weighted sample), so the cost is a sort, not N² pairs."""
    w = weights / jnp.sum(weights)
    order = jnp.argsort(samples)
    x, ws = samples[order], w[order]
    cdf = jnp.cumsum(ws)
    e_xy = jnp.sum(ws * jnp.abs(x - truth))
    e_xx = 2.0 * jnp.sum(ws * x * (2.0 * cdf - ws - 1.0))
    return e_xy - 0.5 * e_xx


@eqx.filter_jit
def _metrics_kernel(tj, sj, wj, te, td, config: MetricConfig):
    # one compiled function per row count instead of one per metric's every operation
    m = MT.prognostic_metrics(tj, sj, wj, te, lambdas=tuple(config.lambdas), alpha_ph=config.ph_alpha,
                              alpha_lambda=config.alpha, beta=config.beta, t_ref=td,
                              point=config.point, at_lambda=config.at_lambda)
    wn = wj / jnp.sum(wj, axis=1, keepdims=True)
    if config.point == "mean":
        pred = jnp.sum(wn * sj, axis=1)
    else:
        pred = jax.vmap(lambda s, w: MT.weighted_quantile(s, w, 0.5))(sj, wj)
    cra = MT.cumulative_relative_accuracy(tj, pred, te, 1.0, weights=config.cra_weights)
    truth = te - tj
    crps = jnp.mean(jax.vmap(_crps)(sj, wj, truth))
    cover = []
    for level in config.coverage_levels:
        a = 0.5 * (1.0 - level)
        q = jax.vmap(lambda s, w: MT.weighted_quantile(s, w, jnp.array([a, 1.0 - a], s.dtype)))(sj, wj)
        cover.append(jnp.mean(((truth >= q[:, 0]) & (truth <= q[:, 1])).astype(sj.dtype)))
    return m, cra, crps, jnp.stack(cover)


def score_forecast(fc: RULForecast, t_eol: float, config: MetricConfig = MetricConfig()) -> UnitPrognosis:
    """Score one unit's forecast against its true end of life ``t_eol`` [FH] (docs/metrics.md).

    Rows at or after the end of life are dropped (r_* ≤ 0 is no prediction); a unit without a
    finite end of life (censored) or without a row before it gets no metrics.
    """
    keep = fc.times < t_eol if math.isfinite(t_eol) else np.ones(fc.times.shape, bool)
    sel = fc.rows(keep)
    metrics: dict = {}
    if keep.any() and math.isfinite(t_eol):
        dtype = default_float()
        m, cra, crps, cover = _metrics_kernel(jnp.asarray(sel.times, dtype), jnp.asarray(sel.samples, dtype),
                                              jnp.asarray(sel.weights, dtype), jnp.asarray(t_eol, dtype),
                                              jnp.asarray(fc.t_detect, dtype), config)
        ph = m.ph if config.ph_variant == "from_then_on" else m.ph_first
        metrics = {
            "ph_fh": float(ph), "t_alpha_beta_fh": float(m.t_alpha_beta), "ra_mean": float(m.mean_ra),
            "cra": float(cra), "alpha_lambda": [float(v) for v in np.asarray(m.alpha_lambda)],
            "ra_lambda": [float(v) for v in np.asarray(m.ra_lambda)], "rmse_fh": float(m.rmse),
            "coverage": float(m.coverage), "mean_spread_fh": float(m.mean_spread), "crps_fh": float(crps),
            **{f"coverage_{int(round(100 * lv))}": float(c) for lv, c in zip(config.coverage_levels, np.asarray(cover))},
        }
    return UnitPrognosis(forecast=sel, t_eol=float(t_eol), rul_true=float(t_eol) - sel.times, metrics=metrics)


def aggregate(units: Sequence[UnitPrognosis], config: MetricConfig = MetricConfig()) -> dict:
    """The mean over the scored units of each of `UNIT_METRICS` and the coverages, the fraction of
    units passing α-λ at each λ, and ``n_units``; the 95 % intervals of the means are
    `ehsa_jax.phm.scores`'s (bootstrap over units)."""
    scored = [u for u in units if u.metrics]
    agg: dict = {"n_units": len(scored)}
    if not scored:
        return agg
    names = list(UNIT_METRICS) + ["coverage"] + [f"coverage_{int(round(100 * lv))}" for lv in config.coverage_levels]
    for name in names:
        agg[name] = float(np.mean([u.metrics[name] for u in scored]))
    al = np.array([u.metrics["alpha_lambda"] for u in scored], float)
    agg["alpha_lambda"] = {f"{lam:g}": float(np.nanmean(al[:, j])) for j, lam in enumerate(config.lambdas)}
    return agg
