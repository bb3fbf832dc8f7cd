r"""Condition-indicator selection (the paper §9.4, §10.5): which feature best tracks a fault's progression.

A *feature series* is ``(U, T)``: one row per unit (an actuator of one aircraft), one column per
point in time order (a flight, a window or a pre-flight check), with a boolean ``valid`` mask of
the same shape (the points the unit flew; invalid points may sit anywhere and are ignored). Within
a unit the valid points are taken in column order; the *life fraction* of the k-th of its n valid
points is k/(n − 1) (points equally spaced in life; `trendability` accepts the ages instead). Units
with fewer than 2 valid points are left out of every metric (padding rows).

Suitability metrics of a prognostic parameter (Coble & Hines 2009), each in [0, 1]:

- `monotonicity` (sign count, the definition of Coble & Hines):
  $M = \frac{1}{U}\sum_u \frac{|n^+_u - n^-_u|}{n_u - 1}$, with $n^\pm_u$ the numbers of positive
  and negative successive differences of unit u (a zero difference counts in neither). 1 for a
  strictly monotone series; for i.i.d. continuous noise $n^+_u$ is Eulerian with variance
  $(n_u + 1)/12$, so $E\,M \approx \sqrt{2(n+1)/(3\pi)}/(n-1)$ (≈ 0.02 for n = 500).
  `monotonicity_spearman`: $\frac{1}{U}\sum_u |\rho_s(x_u, k)|$, the Spearman rank correlation with
  the point index (less sensitive to point-to-point noise than the sign count).
- `prognosability`: $P = \exp(-\mathrm{std}_u(x^{fail}_u) / \mathrm{mean}_u |x^{fail}_u - x^{start}_u|)$,
  start and failure values the means of the first and last ``ends`` valid points, std with
  ddof = 0. 1 when all units fail at the same value. It is meaningful on units run to failure:
  pass a mask that keeps only those. A feature that does not move (zero mean range) scores 0.
- `trendability`: $\min_{u<v} |\mathrm{corr}(x_u(\ell), x_v(\ell))|$ over pairs of units, each
  series linearly interpolated onto ``n_grid`` life fractions ℓ ∈ [0, 1]; a constant series has
  correlation 0 with any other.
- `fitness`: the weighted mean $\sum_k w_k m_k / \sum_k w_k$ of named metrics (default: M, P and T
  with equal weights; Coble & Hines use the weighted sum, the mean keeps it in [0, 1]).

Against the true fault size s (% of critical, the ``<mode>_pct`` columns of ``T``, docs/dataset.md §2.4):

- `fault_correlation`: Pearson r and Spearman ρ (average ranks for ties) between x and s over all
  valid points of all units pooled.
- `sensitivity`: per unit u with a varying s, the least-squares line $x = a_u + b_u s$ on its
  healthy-to-failed series; $S_u = 100\, b_u / a_u$ is the % change $100(x - a_u)/a_u$ of the feature
  per % of the critical size (a_u: the fitted healthy value; signed, so for a negative healthy value
  S > 0 means the magnitude grows), averaged over those units, with the mean slope
  $b_u$ [feature unit / %] (use the slope for features whose healthy value is near 0, e.g. a null bias).
- `snr`: per unit, $10\log_{10}(\mathrm{var}(\hat s_u)/\mathrm{var}(x_u - \hat s_u))$ [dB] with
  $\hat s_u$ the least-squares polynomial of degree ``degree`` in the life fraction (mapped to
  [−1, 1]), the definition of `ehsa_jax.diagnostics.denoise.snr_db` written for masked rows (equal
  to it on a fully valid row); mean over units of the dB figures.

Every metric is a pure function of arrays, jit-able with the integer options static.
`rank_features` builds the table for every fault and `check_measurable` keeps out of it any column
the PHM system of an aircraft cannot see (`MEASURABLE`).
"""

from __future__ import annotations

import functools
from typing import Mapping, Optional, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from .. import features as _F
from .. import io as _io
from ..shapes import bucket
from ..faults import onboard as _OB
from ..faults.base import PCT_VARS

DEFAULT_WEIGHTS: dict[str, float] = {"monotonicity": 1.0, "prognosability": 1.0, "trendability": 1.0}
"""Weights of the fitness: the three Coble & Hines metrics, equal."""

FITNESS_TERMS: tuple[str, ...] = (
    "monotonicity", "monotonicity_spearman", "prognosability", "trendability", "abs_pearson", "abs_spearman",
)
"""Metrics (each in [0, 1]) that `fitness` weights may name."""


# --------------------------------------------------------------------------------------------------
# helpers


def _check(x, valid, name="x"):
    x = jnp.asarray(x)
    valid = jnp.asarray(valid)
    if x.ndim != 2:
        raise ValueError(f"{name} must be (n_units, T), got shape {x.shape}")
    if valid.shape != x.shape:
        raise ValueError(f"valid must have the shape of {name} {x.shape}, got {valid.shape}")
    if valid.dtype != jnp.bool_:
        raise ValueError(f"valid must be boolean, got dtype {valid.dtype}")
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    x = eqx.error_if(x, jnp.any(valid & ~jnp.isfinite(x)), f"{name} has non-finite values at valid points")
    return x, valid


def _compact(x, valid):
    """Valid points of each row moved to the front in time order: (x, prefix mask, counts n)."""
    order = jnp.argsort(~valid, axis=1, stable=True)
    xc = jnp.take_along_axis(x, order, axis=1)
    vc = jnp.take_along_axis(valid, order, axis=1)
    return jnp.where(vc, xc, jnp.zeros((), x.dtype)), vc, jnp.sum(vc, axis=1)


def _units(n, need: int, what: str):
    inc = n >= 2
    n_inc = jnp.sum(inc)
    return eqx.error_if(inc, n_inc < need, f"{what} needs at least {need} unit(s) with >= 2 valid points")


def _wmean(v, w):
    return jnp.sum(w * v) / jnp.sum(w)


def _pearson(a, b, w):
    """Weighted (0/1) Pearson correlation; 0 where either variable is constant."""
    am = a - _wmean(a, w)
    bm = b - _wmean(b, w)
    sab = jnp.sum(w * am * bm)
    den = jnp.sqrt(jnp.sum(w * am * am) * jnp.sum(w * bm * bm))
    return jnp.where(den > 0, sab / jnp.where(den > 0, den, 1.0), jnp.zeros((), a.dtype))


def _avg_ranks(v, mask):
    """1-based ranks of the masked entries of a 1-D array, ties given their average rank."""
    vv = jnp.where(mask, v, jnp.inf)
    s = jnp.sort(vv)
    lo = jnp.searchsorted(s, vv, side="left")
    hi = jnp.searchsorted(s, vv, side="right")
    return (lo + hi + 1).astype(v.dtype) / 2.0


def _life_fraction(vc, n, dtype):
    k = jnp.arange(vc.shape[1], dtype=dtype)
    nn = jnp.maximum(n - 1, 1).astype(dtype)
    return k[None, :] / nn[:, None]


# --------------------------------------------------------------------------------------------------
# Coble & Hines metrics


def monotonicity(x: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"]) -> Float[Array, ""]:
    r"""Sign-count monotonicity $\frac1U\sum_u |n^+_u - n^-_u|/(n_u - 1)$ in [0, 1] (module doc)."""
    x, valid = _check(x, valid)
    xc, vc, n = _compact(x, valid)
    inc = _units(n, 1, "monotonicity")
    d = jnp.diff(xc, axis=1)
    dv = vc[:, 1:]
    pos = jnp.sum(dv & (d > 0), axis=1)
    neg = jnp.sum(dv & (d < 0), axis=1)
    m_u = jnp.abs(pos - neg).astype(x.dtype) / jnp.maximum(n - 1, 1).astype(x.dtype)
    return _wmean(m_u, inc.astype(x.dtype))


def monotonicity_spearman(x: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"]) -> Float[Array, ""]:
    r"""Spearman monotonicity $\frac1U\sum_u |\rho_s(x_u, k)|$ in [0, 1] (module doc)."""
    x, valid = _check(x, valid)
    xc, vc, n = _compact(x, valid)
    inc = _units(n, 1, "monotonicity_spearman")
    w = vc.astype(x.dtype)
    rx = jax.vmap(_avg_ranks)(xc, vc)
    rk = jnp.broadcast_to(jnp.arange(1, xc.shape[1] + 1, dtype=x.dtype)[None, :], xc.shape)
    rho = jax.vmap(_pearson)(rx, rk, w)
    return _wmean(jnp.abs(rho), inc.astype(x.dtype))


def prognosability(x: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"], *, ends: int = 1) -> Float[Array, ""]:
    r"""Prognosability $\exp(-\mathrm{std}(x^{fail}) / \mathrm{mean}|x^{fail} - x^{start}|)$ in [0, 1] (module doc).

    ``ends``: number of valid points averaged for the start and the failure value of each unit.
    """
    if not (isinstance(ends, int) and ends >= 1):
        raise ValueError(f"ends must be an int >= 1, got {ends!r}")
    x, valid = _check(x, valid)
    xc, vc, n = _compact(x, valid)
    inc = _units(n, 1, "prognosability") & (n >= 2 * ends)
    inc = eqx.error_if(inc, ~jnp.any(inc), f"prognosability needs a unit with >= 2·ends = {2 * ends} valid points")
    k = jnp.arange(xc.shape[1])
    first = vc & (k[None, :] < ends)
    last = vc & (k[None, :] >= (n - ends)[:, None])
    x0 = jnp.sum(jnp.where(first, xc, 0.0), axis=1) / ends
    x1 = jnp.sum(jnp.where(last, xc, 0.0), axis=1) / ends
    w = inc.astype(x.dtype)
    mean1 = _wmean(x1, w)
    sd = jnp.sqrt(_wmean((x1 - mean1) ** 2, w))
    rng = _wmean(jnp.abs(x1 - x0), w)
    return jnp.where(rng > 0, jnp.exp(-sd / jnp.where(rng > 0, rng, 1.0)), jnp.zeros((), x.dtype))


def resample_life(
    x: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"], n_grid: int = 50, time: Optional[Float[ArrayLike, "U T"]] = None
) -> tuple[Float[Array, "U G"], Bool[Array, " U"]]:
    """Each unit's valid points linearly interpolated onto ``n_grid`` life fractions in [0, 1].

    Life fraction: (t − t_first)/(t_last − t_first) with t the ``time`` of the points (any unit, increasing
    within a unit), or the point index when ``time`` is None. Returns the ``(U, n_grid)`` series and
    which units have >= 2 valid points (the others' rows are meaningless).
    """
    if not (isinstance(n_grid, int) and n_grid >= 2):
        raise ValueError(f"n_grid must be an int >= 2, got {n_grid!r}")
    x, valid = _check(x, valid)
    xc, vc, n = _compact(x, valid)
    if time is None:
        lf = _life_fraction(vc, n, x.dtype)
    else:
        t, _ = _check(time, valid, "time")
        order = jnp.argsort(~valid, axis=1, stable=True)
        tc = jnp.take_along_axis(t.astype(x.dtype), order, axis=1)
        t0 = tc[:, 0]
        t1 = jnp.take_along_axis(tc, jnp.maximum(n - 1, 0)[:, None], axis=1)[:, 0]
        span = jnp.where(t1 > t0, t1 - t0, 1.0)
        lf = (tc - t0[:, None]) / span[:, None]
    k = jnp.arange(xc.shape[1], dtype=x.dtype)
    xp = jnp.where(vc, lf, 2.0 + k[None, :])  # past the valid prefix: increasing, beyond the grid
    grid = jnp.linspace(0.0, 1.0, n_grid, dtype=x.dtype)
    out = jax.vmap(lambda p, f: jnp.interp(grid, p, f))(xp, xc)
    return out, n >= 2


def trendability(
    x: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"], *, n_grid: int = 50,
    time: Optional[Float[ArrayLike, "U T"]] = None,
) -> Float[Array, ""]:
    r"""Trendability $\min_{u<v} |\mathrm{corr}(x_u(\ell), x_v(\ell))|$ in [0, 1] on a common life-fraction grid (module doc)."""
    r, inc = resample_life(x, valid, n_grid, time)
    inc = eqx.error_if(inc, jnp.sum(inc) < 2, "trendability needs at least 2 units with >= 2 valid points")
    rm = r - jnp.mean(r, axis=1, keepdims=True)
    nrm = jnp.sqrt(jnp.sum(rm * rm, axis=1, keepdims=True))
    z = jnp.where(nrm > 0, rm / jnp.where(nrm > 0, nrm, 1.0), 0.0)
    c = jnp.abs(z @ z.T)
    u = jnp.arange(r.shape[0])
    pair = inc[:, None] & inc[None, :] & (u[:, None] < u[None, :])
    return jnp.min(jnp.where(pair, c, jnp.inf))


def fitness(metrics: Mapping[str, ArrayLike], weights: Optional[Mapping[str, float]] = None) -> Float[Array, ""]:
    r"""Weighted mean $\sum_k w_k m_k / \sum_k w_k$ of the named metrics (default `DEFAULT_WEIGHTS`)."""
    weights = DEFAULT_WEIGHTS if weights is None else dict(weights)
    bad = [k for k in weights if k not in FITNESS_TERMS]
    if bad:
        raise ValueError(f"fitness weights name unknown metric(s) {bad}; allowed: {list(FITNESS_TERMS)}")
    if any((not np.isfinite(w)) or w < 0 for w in weights.values()) or sum(weights.values()) <= 0:
        raise ValueError(f"fitness weights must be finite, >= 0 and not all 0, got {weights}")
    tot = sum(weights.values())
    return sum(w * jnp.asarray(metrics[k]) for k, w in weights.items()) / tot


# --------------------------------------------------------------------------------------------------
# metrics against the true fault size


def fault_correlation(
    x: Float[ArrayLike, "U T"], fault_size_pct: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"]
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Pearson r and Spearman ρ (average ranks for ties) of the feature with the fault size over all valid points."""
    x, valid = _check(x, valid)
    s, _ = _check(fault_size_pct, valid, "fault_size_pct")
    s = s.astype(x.dtype)
    xf, sf, vf = x.reshape(-1), s.reshape(-1), valid.reshape(-1)
    w = vf.astype(x.dtype)
    w = eqx.error_if(w, jnp.sum(vf) < 2, "fault_correlation needs at least 2 valid points")
    r = _pearson(xf, sf, w)
    rho = _pearson(_avg_ranks(xf, vf), _avg_ranks(sf, vf), w)
    return r, rho


def sensitivity(
    x: Float[ArrayLike, "U T"], fault_size_pct: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"]
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    r"""Sensitivity $100\, b_u/a_u$ [% per % of critical] and slope $b_u$ [feature unit per %], means over units.

    $x = a_u + b_u s$ by least squares on each unit's valid points; only units whose fault size varies
    count (NaN when none does: a healthy-only data set has no sensitivity).
    """
    x, valid = _check(x, valid)
    s, _ = _check(fault_size_pct, valid, "fault_size_pct")
    s = s.astype(x.dtype)
    w = valid.astype(x.dtype)
    n = jnp.sum(w, axis=1)
    nn = jnp.maximum(n, 1.0)
    sm = jnp.sum(w * s, axis=1) / nn
    xm = jnp.sum(w * x, axis=1) / nn
    ds = (s - sm[:, None]) * w
    sxx = jnp.sum(ds * ds, axis=1)
    sxy = jnp.sum(ds * (x - xm[:, None]), axis=1)
    inc = (n >= 2) & (sxx > 0)
    b = sxy / jnp.where(inc, sxx, 1.0)
    a = xm - b * sm
    sens = 100.0 * b / jnp.where(inc & (a != 0), a, jnp.nan)
    wi = inc.astype(x.dtype)
    return jnp.sum(jnp.where(inc, sens, 0.0)) / jnp.sum(wi), jnp.sum(wi * b) / jnp.sum(wi)


def snr(x: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"], *, degree: int = 3) -> Float[Array, ""]:
    r"""Mean over units of $10\log_{10}(\mathrm{var}(\hat s_u)/\mathrm{var}(x_u - \hat s_u))$ [dB], $\hat s_u$ a polynomial fit.

    Same as `ehsa_jax.diagnostics.denoise.snr_db` (``trend=None``) on each unit's valid points; units with
    fewer than ``degree + 2`` valid points are left out.
    """
    if not (isinstance(degree, int) and degree >= 0):
        raise ValueError(f"degree must be an int >= 0, got {degree!r}")
    x, valid = _check(x, valid)
    xc, vc, n = _compact(x, valid)
    inc = n >= degree + 2
    inc = eqx.error_if(inc, ~jnp.any(inc), f"snr needs a unit with >= degree + 2 = {degree + 2} valid points")
    t = 2.0 * _life_fraction(vc, n, x.dtype) - 1.0
    w = vc.astype(x.dtype)

    def one(y, tt, ww):
        basis = jnp.stack([tt**k for k in range(degree + 1)], axis=1) * ww[:, None]
        coef, *_ = jnp.linalg.lstsq(basis, y * ww)
        fit = basis @ coef
        res = (y - fit) * ww
        var_f = _wmean((fit - _wmean(fit, ww)) ** 2, ww)
        var_r = _wmean((res - _wmean(res, ww)) ** 2, ww)
        return 10.0 * jnp.log10(var_f / var_r)

    db = jax.vmap(one)(xc, t, w)
    return jnp.sum(jnp.where(inc, db, 0.0)) / jnp.sum(inc.astype(x.dtype))


# --------------------------------------------------------------------------------------------------
# one feature, all metrics; the ranking table

METRIC_NAMES: tuple[str, ...] = (
    "monotonicity", "monotonicity_spearman", "prognosability", "trendability", "pearson", "spearman",
    "abs_pearson", "abs_spearman", "sensitivity_pct_per_pct", "slope_per_pct", "snr_db",
)
"""Columns of `feature_metrics` (and of the `rank_features` table, with ``fault``, ``feature``, ``fitness``, ``rank``)."""


def feature_metrics(
    x: Float[ArrayLike, "U T"], fault_size_pct: Float[ArrayLike, "U T"], valid: Bool[ArrayLike, "U T"], *,
    n_grid: int = 50, ends: int = 1, degree: int = 3,
) -> dict[str, Float[Array, ""]]:
    """All the metrics of the module doc for one feature and one fault (keys `METRIC_NAMES`)."""
    r, rho = fault_correlation(x, fault_size_pct, valid)
    sens, slope = sensitivity(x, fault_size_pct, valid)
    return {
        "monotonicity": monotonicity(x, valid),
        "monotonicity_spearman": monotonicity_spearman(x, valid),
        "prognosability": prognosability(x, valid, ends=ends),
        "trendability": trendability(x, valid, n_grid=n_grid),
        "pearson": r, "spearman": rho, "abs_pearson": jnp.abs(r), "abs_spearman": jnp.abs(rho),
        "sensitivity_pct_per_pct": sens, "slope_per_pct": slope,
        "snr_db": snr(x, valid, degree=degree),
    }


def _padded(a: np.ndarray, shape: tuple[int, int], fill) -> np.ndarray:
    out = np.full(shape, fill, dtype=a.dtype)
    out[: a.shape[0], : a.shape[1]] = a
    return out


@functools.partial(jax.jit, static_argnames=("n_grid", "ends", "degree"))
def _metrics_of_features(xs, s, valid, *, n_grid: int, ends: int, degree: int):
    """`feature_metrics` of every feature of ``xs`` ``(F, U, T)`` against one fault: ``{metric: (F,)}``."""
    return jax.vmap(lambda x: feature_metrics(x, s, valid, n_grid=n_grid, ends=ends, degree=degree))(xs)


def rank_features(
    features: Mapping[str, ArrayLike],
    fault_size_pct: ArrayLike | Mapping[str, ArrayLike],
    valid: ArrayLike | Mapping[str, ArrayLike],
    weights: Optional[Mapping[str, float]] = None,
    *,
    measured_only: bool = True,
    n_grid: int = 50,
    ends: int = 1,
    degree: int = 3,
) -> list[dict]:
    """The selection table: every feature scored against every fault, sorted by fitness within each fault.

    **Arguments:**
    - `features`: name → ``(U, T)`` series.
    - `fault_size_pct`: ``(U, T)`` size of one fault [% of critical], or fault name → ``(U, T)``.
    - `valid`: ``(U, T)`` boolean mask, or fault name → mask (e.g. only the units carrying that
      fault, run to failure, for the prognosability).
    - `weights`: `fitness` weights (default `DEFAULT_WEIGHTS`).
    - `measured_only`: refuse (`check_measurable`) any feature the aircraft cannot measure.

    **Returns:** one dict per (fault, feature): ``fault`` (``"fault"`` for a single array), ``feature``,
    the `METRIC_NAMES` as floats, ``fitness`` and ``rank`` (1 = best within the fault); faults in the
    given order, then fitness descending (NaN last).
    """
    if not features:
        raise ValueError("features is empty")
    if measured_only:
        check_measurable(list(features))
    faults = dict(fault_size_pct) if isinstance(fault_size_pct, Mapping) else {"fault": fault_size_pct}
    if isinstance(valid, Mapping):
        missing = [f for f in faults if f not in valid]
        if missing:
            raise ValueError(f"valid has no mask for fault(s) {missing}")
        masks = {f: valid[f] for f in faults}
    else:
        masks = {f: valid for f in faults}
    fitness(dict.fromkeys(FITNESS_TERMS, 0.0), weights)  # validates the weights once
    # every feature in one call, units and points padded to powers of two with invalid points (which
    # every metric masks): one compiled program serves every data set of the same bucket
    xs = [np.asarray(x) for x in features.values()]
    if any(x.ndim != 2 for x in xs):
        bad = [n for n, x in zip(features, xs) if x.ndim != 2]
        raise ValueError(f"features must be (U, T) series; {bad} are not 2-D")
    dtype = np.result_type(*xs)
    table = []
    for fault, s in faults.items():
        s, v = np.asarray(s), np.asarray(masks[fault], bool)
        if s.ndim != 2 or v.shape != s.shape or any(x.shape != s.shape for x in xs):
            raise ValueError(f"features, fault_size_pct and valid of {fault!r} must share one (U, T) shape, got "
                             f"{sorted({x.shape for x in xs})}, {s.shape} and {v.shape}")
        shape = (bucket(s.shape[0], 4), bucket(s.shape[1], 16))
        xb = np.stack([_padded(x.astype(dtype), shape, 0) for x in xs])
        m = _metrics_of_features(jnp.asarray(xb), jnp.asarray(_padded(s, shape, 0)), jnp.asarray(_padded(v, shape, False)),
                                 n_grid=n_grid, ends=ends, degree=degree)
        m = {k: np.asarray(a, float) for k, a in m.items()}
        fit = np.asarray(fitness(m, weights), float)
        rows = []
        for i, name in enumerate(features):
            row = {"fault": fault, "feature": name, **{k: float(m[k][i]) for k in METRIC_NAMES}}
            row["fitness"] = float(fit[i])
            rows.append(row)
        rows.sort(key=lambda r: (np.isnan(r["fitness"]), -np.nan_to_num(r["fitness"])))
        for i, r in enumerate(rows):
            r["rank"] = i + 1
        table.extend(rows)
    return table


# --------------------------------------------------------------------------------------------------
# what the PHM system may see

X_S_MEASURED: tuple[str, ...] = _F.MEASURED_FEATURES + _F.CHECK_FEATURES
"""The ``X_s`` block (docs/dataset.md §2.2): features of the sensors and ECU signals of the paper §4, §9."""

MEASURABLE: dict[str, str] = {
    **{n: "X_s: computed from the EHSA sensors and ECU signals (the paper §4, §9)" for n in X_S_MEASURED},
    "alt_m": "air data computer", "mach": "air data computer", "qbar_pa": "air data computer",
    "tas_m_s": "air data computer", "t_amb_k": "air data computer (outside air temperature)",
    "phase": "flight phase from the flight-management / air-ground logic (on ground or in flight)",
    "source": "on ground (pre-flight check) or in flight", "active": "active or standby (ECU mode logic)",
    "lane": "active electrical lane (ECU)", "actuator": "record bookkeeping", "unit": "aircraft identity",
    "flight": "record bookkeeping", "cycle": "record bookkeeping", "window": "record bookkeeping",
    "time_s": "record clock", "Fc": "flight class from the logged air time", "air_time_h": "flight log",
    "cruise_altitude_m": "air data computer", "cruise_mach": "air data computer",
    "n_cmd_small": "position commands (ECU)", "n_cmd_large": "position commands (ECU)",
    "cmd_travel_m": "position commands (ECU)",
    **{n: f"on-board usage estimate: {src}" for n, src in _OB.SOURCES.items()},
}
"""Columns the aircraft's PHM system can see, with where each comes from (names without the
actuator suffix ``_1`` / ``_2``). The EHSA carries two rod LVDTs, the spool and mode-valve LVTs and
the ΔP transducer; the ECU adds the position commands and the servo- and solenoid-valve coil currents
and voltages (the paper §4, §9); the aircraft adds air data, the flight phase and the active/standby
and lane logic. Everything else is refused (`UNMEASURABLE` says why for the known ones)."""

UNMEASURABLE: dict[str, str] = {
    **{n: "X_v: a model-only signal, no sensor on the actuator" for n in _F.VIRTUAL_FEATURES},
    **{n: "T: the true fault size" for n in _io.T_VARS},
    **{n: "T: the true fault size in % of critical" for n in PCT_VARS},
    "rul_fh": "Y: the true remaining useful life",
    "hs": "A: health state from the true fault sizes", "health": "A: health from the true fault sizes",
    "censored": "A: known only once the life is over",
    "t_fluid_k": "no fluid temperature sensor on these actuators",
    "p_supply_pa": "no supply pressure sensor on these actuators",
    "p_return_pa": "no return pressure sensor on these actuators",
    "k_load_n_m": "aerodynamic load stiffness k_L: a model input, not measured",
    "f_dist_n": "disturbance force F_d: a model input, not measured",
    "f_dist_max_n": "disturbance force F_d: a model input, not measured",
    "severity": "scenario parameter of the simulation",
    "n_cmd_dropped": "simulation flag: random commands beyond the usage track's reserve",
}
"""Known columns the PHM system must not see, with the reason."""


def _base(name: str) -> str:
    return name[:-2] if len(name) > 2 and name[-2] == "_" and name[-1] in "12" else name


def measurable_columns(names: Sequence[str]) -> list[str]:
    """The names (in order) that the PHM system can see (`MEASURABLE`, an actuator suffix ``_1``/``_2`` allowed)."""
    return [n for n in names if _base(n) in MEASURABLE]


def check_measurable(names: Sequence[str]) -> list[str]:
    """``names`` unchanged if every one is measurable; otherwise a ValueError naming each refused column and why."""
    if isinstance(names, str):
        names = [names]
    bad = [n for n in names if _base(n) not in MEASURABLE]
    if bad:
        why = "; ".join(f"{n!r} ({UNMEASURABLE.get(_base(n), 'not a measured channel')})" for n in bad)
        raise ValueError(f"column(s) the PHM system cannot measure: {why}")
    return list(names)
