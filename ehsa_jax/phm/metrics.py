"""Prognostic performance metrics on remaining useful life (RUL), after Saxena et al. (2010).

Every metric is defined in ``docs/metrics.md`` and implemented here exactly as stated
there, on **RUL** (not on time of event, as NASA progpy does). Functions are written for **one
unit** (one aircraft × fault case) and are pure ``jnp`` functions, so a fleet is a ``jax.vmap``;
:func:`prognostic_metrics_batch` does that for the usual bundle.

Notation (times in flight hours [h], or any one unit used consistently):

- ``times`` ``(P,)``: prediction times t_i, increasing; t_P = the first valid one.
- ``t_eol``: true end of life t_EoL; the true RUL is r_*(t) = t_EoL - t.
- ``samples`` / ``weights`` ``(P, N)``: the predicted RUL distribution r(t_i) as weighted
  samples (weights need not be normalised; they are normalised per row).
- ``valid`` ``(P,)`` optional: which rows are predictions. Rows with t_i >= t_EoL (r_* <= 0) or a
  non-finite time are never valid. This lets units with different numbers of predictions be
  padded to one shape and vmapped.

Quantiles of a weighted sample set are the inverse of its weighted empirical CDF,
q_p = min{r : F(r) >= p} (no interpolation), so the median is q_{0.5}.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Union

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from ..prognosis.rul import weighted_quantile as weighted_quantile


# --------------------------------------------------------------------------------------------
# weighted sample helpers
# --------------------------------------------------------------------------------------------


def _normalise(weights: Float[Array, "... N"]) -> Float[Array, "... N"]:
    return weights / jnp.sum(weights, axis=-1, keepdims=True)


def _uniform_weights(samples: Float[Array, "... N"]) -> Float[Array, "... N"]:
    return jnp.ones_like(samples)


def probability_mass(
    samples: Float[Array, " N"], weights: Optional[Float[Array, " N"]], lower, upper
) -> Float[Array, ""]:
    r"""Probability mass of a weighted sample set inside a closed interval.

    $\pi[r]_a^b = \sum_j \bar w_j \, 1[a \le r_j \le b]$.

    **Arguments:** `samples` ``(N,)``, `weights` ``(N,)`` or ``None``, `lower` a, `upper` b (scalars).

    **Returns:** the mass in [0, 1].
    """
    w = _uniform_weights(samples) if weights is None else weights
    inside = (samples >= lower) & (samples <= upper)
    return jnp.sum(jnp.where(inside, w, 0.0)) / jnp.sum(w)


def _valid_rows(times, t_eol, valid):
    ok = jnp.isfinite(times) & (times < t_eol)
    if valid is not None:
        ok = ok & valid
    return ok


def _check_samples(samples, weights):
    if samples.ndim != 2:
        raise ValueError(f"samples must be (P, N), got shape {samples.shape}")
    if weights is not None and weights.shape != samples.shape:
        raise ValueError(f"weights shape {weights.shape} != samples shape {samples.shape}")


def _row_mass(samples, weights, lower, upper):
    w = _uniform_weights(samples) if weights is None else weights
    return jax.vmap(probability_mass)(samples, w, lower, upper)


# --------------------------------------------------------------------------------------------
# accuracy at a time
# --------------------------------------------------------------------------------------------


def prognostic_horizon(
    times: Float[Array, " P"],
    samples: Float[Array, "P N"],
    weights: Optional[Float[Array, "P N"]],
    t_eol,
    *,
    alpha: float = 0.1,
    beta: float = 0.5,
    t_ref=0.0,
    variant: str = "from_then_on",
    valid: Optional[Bool[Array, " P"]] = None,
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    r"""Prognostic horizon PH = t_EoL - t_{i\alpha\beta}.

    A prediction at t_i is *inside the α-bounds* when
    $\pi[r(t_i)]$ in $[r_*(t_i) - \alpha\,(t_{EoL} - t_{ref}),\; r_*(t_i) + \alpha\,(t_{EoL} - t_{ref})] \ge \beta$
    (constant-width bounds, α a fraction of the life measured from ``t_ref``, e.g. fault onset).

    - ``variant="from_then_on"``: t_{iαβ} is the first valid t_i from which on *every* later
      valid prediction is inside (the definition of docs/metrics.md).
    - ``variant="first"``: t_{iαβ} is the first valid t_i that is inside (Saxena 2010's wording).

    **Arguments:**

    - `times` ``(P,)`` [h], `samples`/`weights` ``(P, N)`` RUL [h], `t_eol` [h].
    - `alpha`, `beta`: accuracy tolerance and required mass.
    - `t_ref`: origin of the life span used for the bound width (fault onset), [h].
    - `variant`: ``"from_then_on"`` or ``"first"``.
    - `valid`: optional ``(P,)`` mask.

    **Returns:** ``(ph, t_alpha_beta)``: PH [h] (0 when no prediction qualifies) and the time
    t_{iαβ} [h] (``t_eol`` when none qualifies).
    """
    if variant not in ("from_then_on", "first"):
        raise ValueError(f"variant must be 'from_then_on' or 'first', got {variant!r}")
    _check_samples(samples, weights)
    ok_row = _valid_rows(times, t_eol, valid)
    r_true = t_eol - times
    half = alpha * (t_eol - t_ref)
    inside = _row_mass(samples, weights, r_true - half, r_true + half) >= beta
    inside = inside & ok_row
    if variant == "first":
        qualifies = inside
    else:
        # every later *valid* row must be inside: invalid rows do not break the run
        good = inside | ~ok_row
        suffix_all = jnp.flip(jnp.cumprod(jnp.flip(good).astype(jnp.int32)) > 0)
        qualifies = suffix_all & ok_row
    any_q = jnp.any(qualifies)
    i = jnp.argmax(qualifies)
    t_ab = jnp.where(any_q, times[i], t_eol)
    ph = jnp.where(any_q, t_eol - t_ab, 0.0 * t_eol)
    return ph, t_ab


AT_LAMBDA = ("before", "after")


def _check_at_lambda(at_lambda: str):
    if at_lambda not in AT_LAMBDA:
        raise ValueError(f"at_lambda must be one of {AT_LAMBDA}, got {at_lambda!r}")


def _index_at_lambda(times, t_eol, lam, ok_row, at_lambda: str = "before"):
    """Index of the prediction used at t_lambda = t_P + lambda (t_EoL - t_P), t_lambda, t_P and
    whether such a prediction exists.

    ``at_lambda="before"``: the last valid t_i <= t_lambda (always exists: t_P <= t_lambda).
    ``at_lambda="after"``: the first valid t_i >= t_lambda (none when every valid prediction
    precedes t_lambda, e.g. lambda = 1). Both compare with a tolerance of 1e-9 max(|t_EoL|, 1), so a
    prediction on t_lambda is the one chosen by both rules.
    """
    _check_at_lambda(at_lambda)
    t_p = jnp.min(jnp.where(ok_row, times, jnp.inf))
    lam = jnp.asarray(lam, dtype=times.dtype)
    t_lam = t_p + lam * (t_eol - t_p)
    tol = 1e-9 * jnp.maximum(jnp.abs(t_eol), 1.0)
    if at_lambda == "before":
        cand = ok_row & (times <= t_lam + tol)
        idx = times.shape[0] - 1 - jnp.argmax(jnp.flip(cand))  # last True
    else:
        cand = ok_row & (times >= t_lam - tol)
        idx = jnp.argmax(cand)  # first True
    return idx, t_lam, t_p, jnp.any(cand)


def alpha_lambda_accuracy(
    times: Float[Array, " P"],
    samples: Float[Array, "P N"],
    weights: Optional[Float[Array, "P N"]],
    t_eol,
    lam,
    *,
    alpha: float = 0.2,
    beta: float = 0.5,
    valid: Optional[Bool[Array, " P"]] = None,
    at_lambda: str = "before",
) -> Float[Array, ""]:
    r"""α-λ accuracy: 1 if $\pi[r(t_\lambda)]$ in $[(1-\alpha) r_*(t_\lambda), (1+\alpha) r_*(t_\lambda)] \ge \beta$, else 0.

    $t_\lambda = t_P + \lambda (t_{EoL} - t_P)$. When t_λ falls between prediction times, the
    prediction used is chosen by ``at_lambda`` (docs/metrics.md, "α-λ rule"):

    - ``"before"`` (default): the last valid prediction made at or before t_λ (t_i <= t_λ);
    - ``"after"``: the first valid prediction made at or after t_λ (t_i >= t_λ).

    Either way it is judged against its own true RUL r_*(t_i) = t_EoL − t_i, so with prediction
    times on the λ grid both rules give the prediction at t_λ.

    **Arguments:** `times` ``(P,)``, `samples`/`weights` ``(P, N)``, `t_eol`, `lam` in [0, 1]
    (scalar), `alpha`, `beta`, `valid`, `at_lambda`.

    **Returns:** 1.0 or 0.0 (dtype of ``times``); NaN with ``"after"`` when no valid prediction is
    made at or after t_λ.
    """
    _check_samples(samples, weights)
    ok_row = _valid_rows(times, t_eol, valid)
    idx, _, _, found = _index_at_lambda(times, t_eol, lam, ok_row, at_lambda)
    r = t_eol - times[idx]
    w = None if weights is None else weights[idx]
    mass = probability_mass(samples[idx], w, (1.0 - alpha) * r, (1.0 + alpha) * r)
    hit = jnp.where(mass >= beta, 1.0, 0.0).astype(times.dtype)
    return jnp.where(found, hit, jnp.nan).astype(times.dtype)


def relative_accuracy(
    times: Float[Array, " P"], rul_pred: Float[Array, " P"], t_eol
) -> Float[Array, " P"]:
    r"""Relative accuracy at every prediction time: $RA(t_i) = 1 - |r_*(t_i) - \langle r(t_i)\rangle| / r_*(t_i)$.

    **Arguments:** `times` ``(P,)`` [h], `rul_pred` ``(P,)`` the point prediction ⟨r⟩ (mean or
    median, caller's choice) [h], `t_eol` [h].

    **Returns:** ``(P,)`` RA (dimensionless; can be negative; NaN where r_* <= 0).
    """
    r_true = t_eol - times
    return jnp.where(r_true > 0, 1.0 - jnp.abs(r_true - rul_pred) / r_true, jnp.nan)


def relative_accuracy_at(
    times: Float[Array, " P"],
    rul_pred: Float[Array, " P"],
    t_eol,
    lam,
    *,
    valid: Optional[Bool[Array, " P"]] = None,
    at_lambda: str = "before",
) -> Float[Array, ""]:
    r"""RA_λ: relative accuracy of the prediction at $t_\lambda = t_P + \lambda(t_{EoL} - t_P)$.

    The prediction is the last valid one at or before t_λ (``at_lambda="before"``, default) or the
    first valid one at or after it (``"after"``), as in :func:`alpha_lambda_accuracy`.

    **Returns:** scalar RA_λ (NaN with ``"after"`` when no valid prediction is made at or after t_λ).
    """
    ok_row = _valid_rows(times, t_eol, valid)
    idx, _, _, found = _index_at_lambda(times, t_eol, lam, ok_row, at_lambda)
    ra = relative_accuracy(times, rul_pred, t_eol)[idx]
    return jnp.where(found, ra, jnp.nan)


def mean_relative_accuracy(
    times: Float[Array, " P"],
    rul_pred: Float[Array, " P"],
    t_eol,
    *,
    valid: Optional[Bool[Array, " P"]] = None,
) -> Float[Array, ""]:
    """The paper's "mean RA": RA averaged over the valid prediction times (r_* > 0)."""
    ok_row = _valid_rows(times, t_eol, valid)
    ra = relative_accuracy(times, rul_pred, t_eol)
    return jnp.sum(jnp.where(ok_row, ra, 0.0)) / jnp.sum(ok_row).astype(ra.dtype)


def cumulative_relative_accuracy(
    times: Float[Array, " P"],
    rul_pred: Float[Array, " P"],
    t_eol,
    lam=1.0,
    *,
    weights: Union[str, Float[Array, " P"]] = "uniform",
    valid: Optional[Bool[Array, " P"]] = None,
) -> Float[Array, ""]:
    r"""Cumulative relative accuracy $CRA_\lambda = \frac{1}{|\ell_\lambda|} \sum_{i\in\ell_\lambda} w(i)\, RA(i)$.

    ℓ_λ is the set of valid prediction times t_i <= t_λ. Weights are normalised to mean 1 over
    ℓ_λ. ``weights="uniform"`` (default) gives w = 1; ``weights="linear"`` gives w(i) ∝ position
    of t_i in ℓ_λ (1, 2, 3, ...: later predictions count more); or pass a ``(P,)`` array.

    **Returns:** scalar CRA_λ.
    """
    ok_row = _valid_rows(times, t_eol, valid)
    _, t_lam, _, _ = _index_at_lambda(times, t_eol, lam, ok_row)
    tol = 1e-9 * jnp.maximum(jnp.abs(t_eol), 1.0)
    sel = ok_row & (times <= t_lam + tol)
    if isinstance(weights, str):
        if weights == "uniform":
            w = jnp.ones_like(times)
        elif weights == "linear":
            w = jnp.cumsum(sel.astype(times.dtype))
        else:
            raise ValueError(f"weights must be 'uniform', 'linear' or an array, got {weights!r}")
    else:
        w = jnp.asarray(weights, dtype=times.dtype)
        if w.shape != times.shape:
            raise ValueError(f"weights shape {w.shape} != times shape {times.shape}")
    w = jnp.where(sel, w, 0.0)
    n = jnp.sum(sel).astype(times.dtype)
    w = w * n / jnp.sum(w)  # mean 1 over l_lambda
    ra = relative_accuracy(times, rul_pred, t_eol)
    return jnp.sum(jnp.where(sel, w * ra, 0.0)) / n


def convergence(
    times: Float[Array, " P"],
    metric: Float[Array, " P"],
    *,
    valid: Optional[Bool[Array, " P"]] = None,
) -> Float[Array, ""]:
    r"""Convergence of a non-negative error metric M(i): distance of its centroid from (t_P, 0).

    $C_M = \sqrt{(x_c - t_P)^2 + y_c^2}$ with
    $x_c = \frac{1}{2}\frac{\sum_i (t_{i+1}^2 - t_i^2) M(i)}{\sum_i (t_{i+1} - t_i) M(i)}$ and
    $y_c = \frac{1}{2}\frac{\sum_i (t_{i+1} - t_i) M(i)^2}{\sum_i (t_{i+1} - t_i) M(i)}$,
    the sums running over consecutive valid prediction times (the last valid time only closes
    the last interval). Smaller is better (faster convergence).

    **Arguments:** `times` ``(P,)`` [h], `metric` ``(P,)`` M(i) >= 0 (e.g. |RUL error| [h]),
    `valid` optional mask (valid rows must be a contiguous prefix after padding).

    **Returns:** C_M [h-ish: the units of the (t, M) plane].
    """
    ok = jnp.isfinite(times) & jnp.isfinite(metric)
    if valid is not None:
        ok = ok & valid
    pair = ok[:-1] & ok[1:]
    t0, t1, m = times[:-1], times[1:], metric[:-1]
    dt = jnp.where(pair, t1 - t0, 0.0)
    m = jnp.where(pair, m, 0.0)
    den = jnp.sum(dt * m)
    x_c = 0.5 * jnp.sum(jnp.where(pair, t1**2 - t0**2, 0.0) * m) / den
    y_c = 0.5 * jnp.sum(dt * m**2) / den
    t_p = jnp.min(jnp.where(ok, times, jnp.inf))
    return jnp.sqrt((x_c - t_p) ** 2 + y_c**2)


# --------------------------------------------------------------------------------------------
# error statistics
# --------------------------------------------------------------------------------------------


def phm08_score(rul_pred: Float[Array, "..."], rul_true: Float[Array, "..."]) -> Float[Array, ""]:
    r"""PHM'08 challenge asymmetric score, summed: $d = \hat r - r_*$; $s = \sum (e^{-d/13} - 1)$ for $d < 0$, $\sum (e^{d/10} - 1)$ for $d \ge 0$.

    Late predictions (d > 0) are penalised more than early ones. Lower is better; 0 is perfect.
    NaN entries (e.g. padding) are ignored.
    """
    d = rul_pred - rul_true
    s = jnp.where(d < 0, jnp.expm1(-d / 13.0), jnp.expm1(d / 10.0))
    return jnp.sum(jnp.where(jnp.isfinite(s), s, 0.0))


def rmse(rul_pred: Float[Array, "..."], rul_true: Float[Array, "..."]) -> Float[Array, ""]:
    r"""Root mean square error $\sqrt{\mathrm{mean}((\hat r - r_*)^2)}$ over finite entries."""
    e = rul_pred - rul_true
    ok = jnp.isfinite(e)
    return jnp.sqrt(jnp.sum(jnp.where(ok, e**2, 0.0)) / jnp.sum(ok).astype(e.dtype))


def mae(rul_pred: Float[Array, "..."], rul_true: Float[Array, "..."]) -> Float[Array, ""]:
    r"""Mean absolute error $\mathrm{mean}(|\hat r - r_*|)$ over finite entries."""
    e = rul_pred - rul_true
    ok = jnp.isfinite(e)
    return jnp.sum(jnp.where(ok, jnp.abs(e), 0.0)) / jnp.sum(ok).astype(e.dtype)


def spread(
    samples: Float[Array, "... N"], weights: Optional[Float[Array, "... N"]] = None,
    *, lower: float = 0.05, upper: float = 0.95,
) -> Float[Array, "..."]:
    r"""Spread of a predicted distribution: the width $q_{0.95} - q_{0.05}$ of its 5–95 % interval [unit of samples]."""
    if samples.ndim == 1:
        q = weighted_quantile(samples, weights, jnp.array([lower, upper], dtype=samples.dtype))
        return q[1] - q[0]
    w = _uniform_weights(samples) if weights is None else weights
    return jax.vmap(lambda s, ww: spread(s, ww, lower=lower, upper=upper))(samples, w)


def interval_coverage(
    lower: Float[Array, "..."], upper: Float[Array, "..."], truth: Float[Array, "..."]
) -> Float[Array, ""]:
    r"""Calibration: the fraction of true values inside their predicted interval, $\mathrm{mean}(1[l \le r_* \le u])$, over finite entries.

    With 5 % / 95 % quantiles the ideal value is 0.9.
    """
    ok = jnp.isfinite(lower) & jnp.isfinite(upper) & jnp.isfinite(truth)
    inside = (truth >= lower) & (truth <= upper) & ok
    dtype = jnp.result_type(lower)
    return jnp.sum(inside).astype(dtype) / jnp.sum(ok).astype(dtype)


# --------------------------------------------------------------------------------------------
# the bundle, one unit and batched
# --------------------------------------------------------------------------------------------


class PrognosticMetrics(NamedTuple):
    """The standard metric bundle for one unit (each a scalar; leading unit axis when batched).

    - ``ph`` / ``t_alpha_beta``: prognostic horizon (from-then-on variant) and its start [h].
    - ``ph_first``: prognostic horizon, first-time (Saxena 2010) variant [h].
    - ``alpha_lambda``: α-λ accuracy at each requested λ, ``(L,)`` of 0/1.
    - ``ra_lambda``: RA at each requested λ, ``(L,)``.
    - ``mean_ra``: RA averaged over prediction times; ``cra``: CRA at λ = 1 (uniform weights).
    - ``convergence_ra``: convergence C_M of the relative error M(i) = |r_*(t_i) - ⟨r(t_i)⟩| / r_*(t_i).
    - ``rmse`` / ``mae`` [h], ``phm08``: asymmetric score, ``coverage``: fraction of r_* inside
      the 5–95 % interval, ``mean_spread``: mean 5–95 % width [h].
    """

    ph: Array
    t_alpha_beta: Array
    ph_first: Array
    alpha_lambda: Array
    ra_lambda: Array
    mean_ra: Array
    cra: Array
    convergence_ra: Array
    rmse: Array
    mae: Array
    phm08: Array
    coverage: Array
    mean_spread: Array


@eqx.filter_jit
def prognostic_metrics(
    times: Float[Array, " P"],
    samples: Float[Array, "P N"],
    weights: Optional[Float[Array, "P N"]],
    t_eol,
    *,
    lambdas=(0.25, 0.5, 0.75),
    alpha_ph: float = 0.1,
    alpha_lambda: float = 0.2,
    beta: float = 0.5,
    t_ref=0.0,
    point: str = "mean",
    valid: Optional[Bool[Array, " P"]] = None,
    at_lambda: str = "before",
) -> PrognosticMetrics:
    """All of the prognostic metrics of docs/metrics.md for one unit (see the individual functions).

    ``point`` selects the point prediction ⟨r⟩: ``"mean"`` or ``"median"``; ``at_lambda`` the
    prediction used at t_λ by α-λ and RA_λ (``"before"`` or ``"after"``, :func:`alpha_lambda_accuracy`).
    """
    _check_samples(samples, weights)
    _check_at_lambda(at_lambda)
    times = eqx.error_if(times, jnp.any(jnp.diff(times) < 0), "prediction times must be increasing")
    w = _uniform_weights(samples) if weights is None else weights
    ok_row = _valid_rows(times, t_eol, valid)
    wn = _normalise(w)
    if point == "mean":
        pred = jnp.sum(wn * samples, axis=-1)
    elif point == "median":
        pred = jax.vmap(lambda s, ww: weighted_quantile(s, ww, 0.5))(samples, w)
    else:
        raise ValueError(f"point must be 'mean' or 'median', got {point!r}")
    q = jax.vmap(lambda s, ww: weighted_quantile(s, ww, jnp.array([0.05, 0.95], dtype=s.dtype)))(samples, w)
    r_true = t_eol - times
    pred_v = jnp.where(ok_row, pred, jnp.nan)
    true_v = jnp.where(ok_row, r_true, jnp.nan)
    ph, t_ab = prognostic_horizon(times, samples, w, t_eol, alpha=alpha_ph, beta=beta, t_ref=t_ref, valid=valid)
    ph1, _ = prognostic_horizon(
        times, samples, w, t_eol, alpha=alpha_ph, beta=beta, t_ref=t_ref, variant="first", valid=valid
    )
    lam = jnp.asarray(lambdas, dtype=times.dtype)
    al = jax.vmap(lambda l: alpha_lambda_accuracy(times, samples, w, t_eol, l, alpha=alpha_lambda, beta=beta,
                                                  valid=valid, at_lambda=at_lambda))(lam)
    ral = jax.vmap(lambda l: relative_accuracy_at(times, pred, t_eol, l, valid=valid, at_lambda=at_lambda))(lam)
    rel_err = jnp.where(ok_row, jnp.abs(r_true - pred) / r_true, jnp.nan)
    return PrognosticMetrics(
        ph=ph,
        t_alpha_beta=t_ab,
        ph_first=ph1,
        alpha_lambda=al,
        ra_lambda=ral,
        mean_ra=mean_relative_accuracy(times, pred, t_eol, valid=valid),
        cra=cumulative_relative_accuracy(times, pred, t_eol, 1.0, valid=valid),
        convergence_ra=convergence(times, rel_err, valid=ok_row),
        rmse=rmse(pred_v, true_v),
        mae=mae(pred_v, true_v),
        phm08=phm08_score(pred_v, true_v),
        coverage=interval_coverage(jnp.where(ok_row, q[:, 0], jnp.nan), q[:, 1], true_v),
        mean_spread=jnp.sum(jnp.where(ok_row, q[:, 1] - q[:, 0], 0.0)) / jnp.sum(ok_row).astype(times.dtype),
    )


def prognostic_metrics_batch(
    times: Float[Array, "U P"],
    samples: Float[Array, "U P N"],
    weights: Optional[Float[Array, "U P N"]],
    t_eol: Float[Array, " U"],
    *,
    valid: Optional[Bool[Array, "U P"]] = None,
    **kwargs,
) -> PrognosticMetrics:
    """:func:`prognostic_metrics` vmapped over units: every field gains a leading ``U`` axis."""
    w = _uniform_weights(samples) if weights is None else weights
    v = jnp.ones(times.shape, dtype=bool) if valid is None else valid
    return jax.vmap(lambda t, s, ww, e, vv: prognostic_metrics(t, s, ww, e, valid=vv, **kwargs))(
        times, samples, w, t_eol, v
    )
