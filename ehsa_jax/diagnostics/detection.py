r"""Data-driven fault detection on feature series: a healthy baseline and the three techniques of the paper §9.1.

A *feature series* is ``(T, F)``: one row per point (a flight, or a pre-flight check), F condition
indicators of one actuator (e.g. the mechanical gain [m/A] and the null-bias current [A]). The
first ``n_baseline`` points (100 in the paper §11.2) are the **baseline**: the behaviour of the
healthy actuator, against which every later point is compared.

Techniques (rows of :class:`DetectionResult`, in the order of `TECHNIQUES`):

1. ``"band"``: a normal band per feature; a point is raw-flagged when any feature lies outside
   its band. The bands together cover ``confidence`` (c = 95 %) of the baseline distribution:
   with ``joint=True`` (default) each of the F features gets the coverage $c^{1/F}$ (Šidák), so
   that a healthy point lies inside all of them with probability c for independent features and
   at least c for Gaussian features of any correlation (Šidák's inequality); ``joint=False`` gives
   each feature the coverage c and the point 1 − c^F (14 % for three features). Two bands:
   ``band="gaussian"``, the Student-t *prediction interval*
   $\hat\mu \pm t_{n-1,(1+c)/2}\, s \sqrt{1 + 1/n}$ (for Gaussian data a new healthy point falls
   inside with probability exactly c, the estimation error of μ̂ and s included); or
   ``band="quantile"``, the empirical quantiles at plotting positions $p(n+1)$ (Weibull; the
   expected coverage of $[X_{(r)}, X_{(s)}]$ is $(s-r)/(n+1)$ for any continuous distribution).
2. ``"error_overlap"``: the errors $e_t = x_t - x_{nom}$ (nominal: the baseline mean, or a value
   or series given by the caller) of the last ``window`` points are compared, feature by feature,
   with the reference records (the baseline's errors, or records given by the caller); a raw
   flag when the overlap of the two distributions is below ``overlap_threshold`` (10 %) for any
   feature.
3. ``"distance_overlap"``: the Euclidean distance of each feature vector from the baseline
   centroid, $d_t = \lVert (x_t - \bar x) / s \rVert_2$ (standardised by the baseline standard
   deviations ``s`` so that features in different units weigh alike; ``standardise=False`` uses
   the raw distance), over the last ``window`` points, against the distances of the baseline
   points themselves; a raw flag when the overlap is below ``overlap_threshold``.

**Overlap.** The overlapping coefficient $\mathrm{OVL}(p, q) = \int \min(p(x), q(x))\,dx$ (1 for
identical distributions, 0 for disjoint ones; for two normals of equal σ it is
$2\Phi(-|\Delta\mu| / 2\sigma)$). ``overlap_method="kde"`` (default): p and q are Gaussian kernel
density estimates with **one** bandwidth, Silverman's rule on the reference
($h = 0.9 \min(\hat\sigma, \mathrm{IQR}/1.349)\, n^{-1/5}$), integrated by the trapezoid rule on
``grid_size`` points spanning the reference ± 4h. KDE rather than a histogram because a window of
~20 points gives a histogram whose overlap jumps with the bin edges; one shared bandwidth so that
two samples of the same distribution are smoothed alike (a bandwidth fitted to a 20-point window
would differ from the reference's and bias the overlap down), and so that a window of nearly equal
values stays resolved on the grid. Smoothing widens both densities: for normal data of standard
deviation σ the KDE overlap tends to $2\Phi(-|\Delta\mu| / 2\sqrt{\sigma^2 + h^2})$; for
n = 100, h ≈ 0.36σ adds 13 % to the variance (σ_eff = 1.06σ), so a 10 % threshold needs a shift
of 3.49σ instead of 3.29σ. The grid covers the reference's support, which is all ∫min(p, q) needs
(min(p, q) ≤ p); it omits < 1e-4 of p's mass. ``overlap_method="histogram"``: Σ_i min(p_i, q_i)
of the bin probabilities on the same grid's ``grid_size`` bins (window points outside the
reference's range add nothing, rightly).

**Persistence.** A raw flag becomes a detection flag when at least m of the last n raw flags are
set (``band_persistence`` / ``overlap_persistence`` = (m, n); (k, k) is "k consecutive points",
(1, 1) none). The band's default (5, 5) follows from a false-alarm budget: a healthy point leaves
the joint band with p = 1 − c = 0.05 and an alarm needs P[Bin(n, p) ≥ m] of it, 3.1e-7 per point
for (5, 5) against 3.0e-5 for (4, 5) and 1.2e-3 for (3, 5). The paper's campaigns monitor about
3,500 healthy points (the healthy fleet's 20 actuators × 100 points, the faulty aircraft before
onset, their healthy siblings), so (5, 5) expects 1e-3 false alarms there and (4, 5) 0.1, for
one more point (half a flight) of detection delay than (4, 5). The rate is a lower bound: the two
check points of one flight are correlated (lag-1 autocorrelation ≈ 0.3 for the mechanical gain on
the healthy fleet), and the condition-corrected indicators spread ≈ 10 % wider after the baseline
than within it. The overlap techniques already pool a window and default to (1, 1).

Only points after the baseline are monitored; the overlap techniques start when their window lies
entirely after the baseline (point ``n_baseline + window - 1``), so no baseline point is ever
tested against itself. Write for one series; :func:`detect_batch` vmaps over actuators/aircraft.
All sizes are static (:class:`DetectionConfig`), so :func:`detect` is jit-able with a fixed shape.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import NamedTuple, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

TECHNIQUES: tuple[str, ...] = ("band", "error_overlap", "distance_overlap")


class DetectionConfig(eqx.Module):
    """Static settings of the detector (Python values; hashable, so a jit static argument).

    - ``n_baseline``: points of the baseline [-] (the paper: 100).
    - ``confidence``: coverage c of the normal band, in (0, 1) [-] (the paper: 0.95).
    - ``joint``: the band covers ``confidence`` of the baseline distribution of the F features
      together (each feature's band at $c^{1/F}$, Šidák), not of each feature alone.
    - ``band``: ``"gaussian"`` (Student-t prediction interval) or ``"quantile"`` (empirical).
    - ``window``: points W of the recent window compared with the reference [-].
    - ``overlap_threshold``: raw flag when the overlap is below this, in (0, 1) [-] (the paper: 0.10).
    - ``overlap_method``: ``"kde"`` or ``"histogram"``.
    - ``grid_size``: grid points (KDE) or bins (histogram) G [-].
    - ``band_persistence``, ``overlap_persistence``: (m, n), flag when m of the last n raw flags are set.
    - ``standardise``: technique 3 divides each feature by its baseline standard deviation.
    """

    n_baseline: int = eqx.field(static=True, default=100)
    confidence: float = eqx.field(static=True, default=0.95)
    joint: bool = eqx.field(static=True, default=True)
    band: str = eqx.field(static=True, default="gaussian")
    window: int = eqx.field(static=True, default=20)
    overlap_threshold: float = eqx.field(static=True, default=0.10)
    overlap_method: str = eqx.field(static=True, default="kde")
    grid_size: int = eqx.field(static=True, default=128)
    band_persistence: tuple[int, int] = eqx.field(static=True, default=(5, 5))
    overlap_persistence: tuple[int, int] = eqx.field(static=True, default=(1, 1))
    standardise: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if not (isinstance(self.n_baseline, int) and self.n_baseline >= 3):
            raise ValueError(f"n_baseline must be an int >= 3, got {self.n_baseline!r}")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence!r}")
        if not isinstance(self.joint, bool):
            raise ValueError(f"joint must be a bool, got {self.joint!r}")
        if self.band not in ("gaussian", "quantile"):
            raise ValueError(f"band must be 'gaussian' or 'quantile', got {self.band!r}")
        if not (isinstance(self.window, int) and self.window >= 1):
            raise ValueError(f"window must be an int >= 1, got {self.window!r}")
        if not 0.0 < self.overlap_threshold < 1.0:
            raise ValueError(f"overlap_threshold must be in (0, 1), got {self.overlap_threshold!r}")
        if self.overlap_method not in ("kde", "histogram"):
            raise ValueError(f"overlap_method must be 'kde' or 'histogram', got {self.overlap_method!r}")
        if not (isinstance(self.grid_size, int) and self.grid_size >= 8):
            raise ValueError(f"grid_size must be an int >= 8, got {self.grid_size!r}")
        for name in ("band_persistence", "overlap_persistence"):
            mn = getattr(self, name)
            if not (len(mn) == 2 and all(isinstance(v, int) for v in mn) and 1 <= mn[0] <= mn[1]):
                raise ValueError(f"{name} must be (m, n) ints with 1 <= m <= n, got {mn!r}")


class Baseline(eqx.Module):
    """What the detector keeps of the healthy baseline (shapes for one series of F features).

    - ``centroid``: baseline mean x̄, ``(F,)`` [feature units].
    - ``scale``: baseline sample standard deviation s, ``(F,)`` [feature units].
    - ``lower``, ``upper``: the normal band, ``(F,)`` [feature units].
    - ``err_lo``, ``err_step``, ``err_h``: grid start, grid step and KDE bandwidth of the error
      reference, ``(F,)`` [feature units]; ``err_mass``: reference probability per grid point, ``(F, G)`` [-].
    - ``dist_weight``: 1/s per feature (or ones), ``(F,)`` [1/feature units].
    - ``dist_lo``, ``dist_step``, ``dist_h``: the same for the distance reference, ``()`` [-];
      ``dist_mass``: ``(G,)`` [-].
    """

    centroid: Float[Array, " F"]
    scale: Float[Array, " F"]
    lower: Float[Array, " F"]
    upper: Float[Array, " F"]
    err_lo: Float[Array, " F"]
    err_step: Float[Array, " F"]
    err_h: Float[Array, " F"]
    err_mass: Float[Array, "F G"]
    dist_weight: Float[Array, " F"]
    dist_lo: Float[Array, ""]
    dist_step: Float[Array, ""]
    dist_h: Float[Array, ""]
    dist_mass: Float[Array, " G"]


class DetectionResult(NamedTuple):
    """Detection on one series (a leading batch axis when vmapped); rows follow `TECHNIQUES`.

    - ``flags``: ``(3, T)`` detection flags after persistence.
    - ``raw``: ``(3, T)`` raw flags (band exceedance, overlap below threshold), before persistence.
    - ``score``: ``(3, T)``: technique 1, max over features of |x − m|/w (band centre m, half-width
      w; > 1 is outside); techniques 2 and 3, the overlap (technique 2: the smallest over
      features); NaN where not monitored.
    - ``valid``: ``(3, T)`` points monitored by each technique.
    - ``first``: ``(3,)`` index of the first detection flag (flight index), −1 if none.
    """

    flags: Bool[Array, "3 T"]
    raw: Bool[Array, "3 T"]
    score: Float[Array, "3 T"]
    valid: Bool[Array, "3 T"]
    first: Int[Array, " 3"]


class FalseAlarms(NamedTuple):
    """False alarms on series known to be healthy (leading batch axes kept).

    - ``events``: alarms raised, i.e. rising edges of the flag (a flag set where the previous point's was not) [-].
    - ``flagged``: points flagged [-].
    - ``monitored``: points monitored [-].
    - ``per_1000h``: ``events`` per 1000 monitored flight hours (NaN without ``hours_per_point``) [1/(1000 h)].
    """

    events: Int[Array, "..."]
    flagged: Int[Array, "..."]
    monitored: Int[Array, "..."]
    per_1000h: Float[Array, "..."]


# --------------------------------------------------------------------------------------------
# statistics
# --------------------------------------------------------------------------------------------


def _t_two_sided(t: float, dof: int) -> float:
    """P(|T| <= t) for Student's t with an integer ν: the finite series of Abramowitz & Stegun 26.7.3-4."""
    th = math.atan(t / math.sqrt(dof))
    c2 = math.cos(th) ** 2
    if dof % 2:
        if dof == 1:
            return 2.0 * th / math.pi
        term, acc = math.cos(th), math.cos(th)
        for k in range(3, dof - 1, 2):
            term *= c2 * (k - 1) / k
            acc += term
        return 2.0 / math.pi * (th + math.sin(th) * acc)
    term, acc = 1.0, 1.0
    for k in range(2, dof - 1, 2):
        term *= c2 * (k - 1) / k
        acc += term
    return math.sin(th) * acc


def student_t_quantile(p: float, dof: int) -> float:
    r"""Quantile $t_{\nu, p}$ of Student's t with ν = ``dof`` degrees of freedom, for p > 1/2 (Python float).

    Start from the Cornish-Fisher expansion about the normal quantile (A&S 26.7.5), then Newton
    steps on the exact integer-ν CDF series (A&S 26.7.3-4) to 1e-12 relative.
    """
    if not 0.5 < p < 1.0:
        raise ValueError(f"p must be in (0.5, 1), got {p!r}")
    if not (isinstance(dof, int) and dof >= 1):
        raise ValueError(f"dof must be an int >= 1, got {dof!r}")
    z = NormalDist().inv_cdf(p)
    v = float(dof)
    t = z + (z**3 + z) / (4 * v) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * v**2) \
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * v**3)
    log_c = math.lgamma(0.5 * (v + 1)) - math.lgamma(0.5 * v) - 0.5 * math.log(v * math.pi)
    for _ in range(50):
        pdf = math.exp(log_c - 0.5 * (v + 1) * math.log1p(t * t / v))
        step = (_t_two_sided(t, dof) - (2.0 * p - 1.0)) / (2.0 * pdf)
        t = max(t - step, 0.5 * t)
        if abs(step) < 1e-13 * t:
            break
    return t


def plotting_position_quantile(x: Float[Array, " n"], p: float) -> Float[Array, ""]:
    r"""Quantile of a sample at plotting position $h = p(n + 1)$ (Weibull; Hyndman-Fan type 6).

    Linear interpolation between the order statistics $X_{(\lfloor h \rfloor)}$ and
    $X_{(\lfloor h \rfloor + 1)}$ (1-based), clipped to $[X_{(1)}, X_{(n)}]$.
    """
    n = x.shape[0]
    s = jnp.sort(x)
    h = min(max(p * (n + 1), 1.0), float(n))
    k = int(math.floor(h))
    frac = h - k
    lo = s[k - 1]
    hi = s[min(k, n - 1)]
    return lo + frac * (hi - lo)


def silverman_bandwidth(x: Float[Array, " n"]) -> Float[Array, ""]:
    r"""Silverman's rule-of-thumb bandwidth $h = 0.9 \min(\hat\sigma, \mathrm{IQR}/1.349)\, n^{-1/5}$ [unit of x].

    Falls back to σ̂ when the IQR is zero, and to a floor of 1e3 machine epsilons of the data's
    magnitude when the sample is constant (so a grid built on h never collapses).
    """
    n = x.shape[0]
    sd = jnp.std(x, ddof=1)
    q75, q25 = jnp.percentile(x, jnp.array([75.0, 25.0], dtype=x.dtype))
    iqr = (q75 - q25) / 1.349
    spread = jnp.where(iqr > 0, jnp.minimum(sd, iqr), sd)
    fi = jnp.finfo(x.dtype)
    floor = jnp.maximum(1e3 * fi.eps * jnp.max(jnp.abs(x)), 1e6 * fi.tiny)
    return jnp.maximum(0.9 * spread * n ** (-0.2), floor)


def _grid(ref: Float[Array, " n"], grid_size: int):
    """Grid start, step and bandwidth spanning the reference ± 4h."""
    h = silverman_bandwidth(ref)
    lo = jnp.min(ref) - 4.0 * h
    hi = jnp.max(ref) + 4.0 * h
    return lo, (hi - lo) / (grid_size - 1), h


def _point_mass(x: Float[Array, " T"], lo, step, h, grid_size: int, method: str) -> Float[Array, "T G"]:
    """Probability each point puts on each grid point (KDE: kernel × trapezoid weight; histogram: its bin)."""
    g = lo + step * jnp.arange(grid_size, dtype=x.dtype)
    if method == "kde":
        u = (g[None, :] - x[:, None]) / h
        dens = jnp.exp(-0.5 * u**2) / (h * math.sqrt(2.0 * math.pi))
        w = jnp.full((grid_size,), step).at[0].multiply(0.5).at[-1].multiply(0.5)
        return dens * w[None, :]
    # histogram: G bins of width (hi - lo)/G over the grid's span
    width = step * (grid_size - 1) / grid_size
    k = jnp.floor((x - lo) / width)
    inside = (k >= 0) & (k < grid_size)
    onehot = jnp.arange(grid_size, dtype=jnp.int32)[None, :] == k.astype(jnp.int32)[:, None]
    return (onehot & inside[:, None]).astype(x.dtype)


def overlap_coefficient(
    reference: Float[Array, " n"], sample: Float[Array, " m"], *, method: str = "kde", grid_size: int = 128
) -> Float[Array, ""]:
    r"""Overlapping coefficient $\int \min(p, q)\,dx$ of two samples (module doc: KDE with the reference's bandwidth, or histogram).

    **Arguments:** `reference` ``(n,)`` defines the bandwidth and the grid; `sample` ``(m,)``;
    `method` ``"kde"`` or ``"histogram"``; `grid_size` G.

    **Returns:** the overlap in [0, 1] [-].
    """
    lo, step, h = _grid(reference, grid_size)
    p = jnp.mean(_point_mass(reference, lo, step, h, grid_size, method), axis=0)
    q = jnp.mean(_point_mass(sample, lo, step, h, grid_size, method), axis=0)
    return jnp.sum(jnp.minimum(p, q))


def _trailing_sum(x: Array, n: int) -> Array:
    """Sum over the last ``n`` entries along axis 0 (fewer at the start), exact (no running-sum cancellation)."""
    pad = ((n - 1, 0),) + ((0, 0),) * (x.ndim - 1)
    dims = (n,) + (1,) * (x.ndim - 1)
    return jax.lax.reduce_window(x, jnp.zeros((), x.dtype), jax.lax.add, dims, (1,) * x.ndim, pad)


def persistence(raw: Bool[Array, " T"], m: int, n: int) -> Bool[Array, " T"]:
    """Flag where at least ``m`` of the last ``n`` raw flags (this point included) are set.

    (k, k) is "k consecutive points"; (1, 1) returns ``raw``.
    """
    if not 1 <= m <= n:
        raise ValueError(f"persistence must satisfy 1 <= m <= n, got m={m}, n={n}")
    if m == n == 1:
        return raw
    return _trailing_sum(raw.astype(jnp.int32), n) >= m


def first_detection(flags: Bool[Array, "... T"]) -> Int[Array, "..."]:
    """Index of the first set flag along the last axis, −1 if none."""
    return jnp.where(jnp.any(flags, axis=-1), jnp.argmax(flags, axis=-1), -1).astype(jnp.int32)


# --------------------------------------------------------------------------------------------
# baseline and detection
# --------------------------------------------------------------------------------------------


def _as_2d(series, name: str):
    series = jnp.asarray(series)
    if series.ndim == 1:
        series = series[:, None]
    if series.ndim != 2:
        raise ValueError(f"{name} must be (T,) or (T, F), got shape {series.shape}")
    if not jnp.issubdtype(series.dtype, jnp.floating):
        raise ValueError(f"{name} must be floating, got dtype {series.dtype}")
    return series


def fit_baseline(
    points: Float[ArrayLike, "n F"],
    config: DetectionConfig = DetectionConfig(),
    *,
    nominal: Optional[Float[ArrayLike, "..."]] = None,
    reference_errors: Optional[Float[ArrayLike, "R F"]] = None,
) -> Baseline:
    r"""The :class:`Baseline` of a healthy stretch of a feature series.

    **Arguments:**
    - `points`: ``(n, F)`` (or ``(n,)``) healthy feature values [feature units]; all of them are used.
    - `config`: band and overlap settings.
    - `nominal`: the nominal value for technique 2's errors, ``(F,)`` or ``(n, F)``; default x̄.
    - `reference_errors`: ``(R, F)`` reference error records for technique 2; default the
      baseline's own errors $x_i - x_{nom}$.

    **Returns:** the :class:`Baseline`.
    """
    x = _as_2d(points, "points")
    n, nf = x.shape
    if n < 3:
        raise ValueError(f"points must have at least 3 rows, got {n}")
    x = eqx.error_if(x, ~jnp.all(jnp.isfinite(x)), "baseline points must be finite")
    mean = jnp.mean(x, axis=0)
    sd = jnp.std(x, axis=0, ddof=1)
    c = config.confidence ** (1.0 / nf) if config.joint else config.confidence
    if config.band == "gaussian":
        half = student_t_quantile(0.5 * (1.0 + c), n - 1) * sd * math.sqrt(1.0 + 1.0 / n)
        lower, upper = mean - half, mean + half
    else:
        lower = jax.vmap(lambda col: plotting_position_quantile(col, 0.5 * (1.0 - c)), in_axes=1)(x)
        upper = jax.vmap(lambda col: plotting_position_quantile(col, 0.5 * (1.0 + c)), in_axes=1)(x)

    if reference_errors is None:
        nom = jnp.broadcast_to(mean if nominal is None else jnp.asarray(nominal, x.dtype), x.shape)
        err = x - nom
    else:
        err = _as_2d(reference_errors, "reference_errors").astype(x.dtype)
        if err.shape[1] != nf:
            raise ValueError(f"reference_errors must have {nf} columns, got shape {err.shape}")
    G, method = config.grid_size, config.overlap_method

    def ref_mass(col):
        lo, step, h = _grid(col, G)
        return lo, step, h, jnp.mean(_point_mass(col, lo, step, h, G, method), axis=0)

    err_lo, err_step, err_h, err_mass = jax.vmap(ref_mass, in_axes=1)(err)
    weight = jnp.where(sd > 0, 1.0 / jnp.where(sd > 0, sd, 1.0), 1.0) if config.standardise else jnp.ones_like(sd)
    dist = jnp.sqrt(jnp.sum(((x - mean[None, :]) * weight[None, :]) ** 2, axis=1))
    dist_lo, dist_step, dist_h, dist_mass = ref_mass(dist)
    return Baseline(
        centroid=mean, scale=sd, lower=lower, upper=upper, err_lo=err_lo, err_step=err_step, err_h=err_h,
        err_mass=err_mass, dist_weight=weight, dist_lo=dist_lo, dist_step=dist_step, dist_h=dist_h,
        dist_mass=dist_mass,
    )


def _window_overlap(x: Float[Array, " T"], lo, step, h, ref_mass, config: DetectionConfig) -> Float[Array, " T"]:
    """Overlap of the last-``window``-points distribution with the reference at every point."""
    W = config.window
    mass = _point_mass(x, lo, step, h, config.grid_size, config.overlap_method)
    q = _trailing_sum(mass, W) / W
    return jnp.sum(jnp.minimum(ref_mass[None, :], q), axis=1)


def band_scores(baseline: Baseline, x: Float[Array, "T F"]) -> Float[Array, " T"]:
    """Technique 1's score of every point: max over features of |x − m|/w, with m the band's centre
    and w its half-width (> 1 outside the band) [-]."""
    mid = 0.5 * (baseline.lower + baseline.upper)
    half = 0.5 * (baseline.upper - baseline.lower)
    z = jnp.abs(x - mid[None, :]) / jnp.where(half > 0, half, jnp.finfo(x.dtype).tiny)[None, :]
    return jnp.max(z, axis=1)


def error_overlaps(baseline: Baseline, x: Float[Array, "T F"], config: DetectionConfig, *,
                   nominal: Optional[Float[Array, "T F"]] = None) -> Float[Array, " T"]:
    """Technique 2's score of every point: the smallest over features of the overlap of the last
    ``window`` errors x − x_nom with the reference errors [-] (valid from point n_baseline + window − 1)."""
    err = x - (jnp.broadcast_to(baseline.centroid, x.shape) if nominal is None else nominal)
    ovl = jax.lax.map(
        lambda a: _window_overlap(a[0], a[1], a[2], a[3], a[4], config),
        (err.T, baseline.err_lo, baseline.err_step, baseline.err_h, baseline.err_mass),
    )  # (F, T), one feature at a time to keep T × G memory
    return jnp.min(ovl, axis=0)


def distance_overlaps(baseline: Baseline, x: Float[Array, "T F"], config: DetectionConfig) -> Float[Array, " T"]:
    """Technique 3's score of every point: the overlap of the last ``window`` standardised distances
    from the baseline centroid with the baseline's own distances [-]."""
    dist = jnp.sqrt(jnp.sum(((x - baseline.centroid[None, :]) * baseline.dist_weight[None, :]) ** 2, axis=1))
    return _window_overlap(dist, baseline.dist_lo, baseline.dist_step, baseline.dist_h, baseline.dist_mass, config)


def detect(
    series: Float[ArrayLike, "T F"],
    config: DetectionConfig = DetectionConfig(),
    *,
    baseline: Optional[Baseline] = None,
    nominal: Optional[Float[ArrayLike, "..."]] = None,
) -> DetectionResult:
    r"""Run the three detection techniques (module doc) over one feature series.

    **Arguments:**
    - `series`: ``(T, F)`` (or ``(T,)``) feature values, one row per flight [feature units];
      T ≥ ``n_baseline`` + ``window``.
    - `config`: :class:`DetectionConfig` (static).
    - `baseline`: a fitted :class:`Baseline`; default fitted on the first ``n_baseline`` rows.
    - `nominal`: nominal values for technique 2, ``(F,)`` or ``(T, F)``; default the baseline mean.

    **Returns:** :class:`DetectionResult`.

    **Raises:** ValueError on bad shapes; an `eqx.error_if` error on non-finite values.
    """
    x = _as_2d(series, "series")
    T, nf = x.shape
    nb, W = config.n_baseline, config.window
    if T < nb + W:
        raise ValueError(f"series must have at least n_baseline + window = {nb + W} rows, got {T}")
    x = eqx.error_if(x, ~jnp.all(jnp.isfinite(x)), "feature series must be finite")
    nom = None if nominal is None else jnp.broadcast_to(jnp.asarray(nominal, x.dtype), x.shape)
    if baseline is None:
        baseline = fit_baseline(x[:nb], config, nominal=None if nom is None else nom[:nb])
    if baseline.centroid.shape != (nf,):
        raise ValueError(f"baseline has {baseline.centroid.shape} features, series has {nf}")

    t = jnp.arange(T)
    valid_band = t >= nb
    valid_win = t >= nb + W - 1

    band_score = band_scores(baseline, x)
    raw1 = valid_band & (band_score > 1.0)
    ovl2 = error_overlaps(baseline, x, config, nominal=nom)
    raw2 = valid_win & (ovl2 < config.overlap_threshold)
    ovl3 = distance_overlaps(baseline, x, config)
    raw3 = valid_win & (ovl3 < config.overlap_threshold)

    bm, bn = config.band_persistence
    om, on = config.overlap_persistence
    flags = jnp.stack([persistence(raw1, bm, bn), persistence(raw2, om, on), persistence(raw3, om, on)])
    raw = jnp.stack([raw1, raw2, raw3])
    valid = jnp.stack([valid_band, valid_win, valid_win])
    score = jnp.where(valid, jnp.stack([band_score, ovl2, ovl3]), jnp.nan)
    return DetectionResult(flags=flags, raw=raw, score=score, valid=valid, first=first_detection(flags))


def detect_batch(series: Float[ArrayLike, "B T F"], config: DetectionConfig = DetectionConfig(), *,
                 nominal: Optional[Float[ArrayLike, "B ..."]] = None) -> DetectionResult:
    """:func:`detect` vmapped over a leading batch axis (actuators, aircraft), each series with its own baseline."""
    series = jnp.asarray(series)
    if nominal is None:
        return jax.vmap(lambda s: detect(s, config))(series)
    return jax.vmap(lambda s, nm: detect(s, config, nominal=nm))(series, jnp.asarray(nominal))


def count_false_alarms(
    flags: Bool[ArrayLike, "... T"],
    valid: Optional[Bool[ArrayLike, "... T"]] = None,
    *,
    hours_per_point: Optional[float] = None,
) -> FalseAlarms:
    r"""Count the alarms on series known to be healthy: every one is false.

    An alarm *event* is a rising edge of the flag (flag set at t, not at t − 1 or t not
    monitored before), so a flag held for several points is one alarm.

    **Arguments:**
    - `flags`: ``(..., T)`` detection flags (e.g. ``result.flags``, ``(..., 3, T)``).
    - `valid`: the monitored points, same shape (e.g. ``result.valid``); default all.
    - `hours_per_point`: flight hours per point (the paper: 5 h per flight) for the rate.

    **Returns:** :class:`FalseAlarms` with the leading axes of ``flags``.
    """
    f = jnp.asarray(flags, bool)
    v = jnp.ones_like(f) if valid is None else jnp.asarray(valid, bool)
    f = f & v
    prev = jnp.concatenate([jnp.zeros_like(f[..., :1]), f[..., :-1]], axis=-1)
    events = jnp.sum(f & ~prev, axis=-1).astype(jnp.int32)
    monitored = jnp.sum(v, axis=-1).astype(jnp.int32)
    if hours_per_point is None:
        rate = jnp.full(events.shape, jnp.nan)
    else:
        dtype = jnp.result_type(float)
        hours = monitored.astype(dtype) * hours_per_point
        rate = jnp.where(hours > 0, 1000.0 * events.astype(dtype) / jnp.where(hours > 0, hours, 1.0), jnp.nan)
    return FalseAlarms(events=events, flagged=jnp.sum(f, axis=-1).astype(jnp.int32), monitored=monitored,
                       per_1000h=rate)
