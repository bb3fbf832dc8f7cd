r"""Prognosis of a fault case on fleet run-to-failure data, leave one aircraft out (paper §11.1, §11.3).

For every faulty actuator u of a fault case that was detected, :func:`prognose_case` chains:

1. **Alignment.** Every trajectory is put on the time since its reference instant,
   $\tau = t - t_{ref}$ [FH]: the first detection for the predicted unit (the only instant it
   knows), and for a training trajectory its detection too (its true onset when it was never
   detected). Aligning on detection puts the units at about the same feature level at τ = 0,
   which is what the shared degradation model has to describe from there on.
   ``alignment = "end_of_life"`` puts the training lives instead on one end-of-life axis
   (:func:`_eol_aligned`: every life ends at τ = L) and gives the predicted unit a time shift δ,
   its place on that axis at detection, tuned by the RLS with the rest of θ:
   $y = g(\tau + \delta; \theta)$ with no vertical offset. Where the units run down one path and
   differ mostly in where a noisy detector caught them, as a crack under the Paris law (its rate a
   function of its size), the expression is then not anchored at each unit's detection: a power
   of τ from detection has zero slope there, whatever the unit's level. Where the units' rates
   differ, their paths fan out on that axis and the detection axis does better
   (docs/design.md, "The end-to-end run", step 6, has the measured comparison).
2. **Degradation model.** Symbolic regression (:func:`ehsa_jax.degradation.symbolic_regression`)
   of y(τ) on each *other* trajectory alone, over $0 \le \tau \le t_{EoL} - t_{ref}$ (run-to-failure
   training data, truth allowed; at most ``sr_max_points`` points, evenly subsampled). The union of
   their Pareto fronts is refitted on every training trajectory and PySR's "best" rule on the
   summed per-trajectory error picks one expression g(τ; θ) (:func:`_select_structure` says why
   not one regression of the pooled points). Its constants fitted per training trajectory give
   the prior of θ: their mean θ̄ and standard deviation s (at least ``rls_prior_rel`` |θ̄|).
3. **Hazard zone** (:func:`hazard_zone`) from the other trajectories only.
4. **Online tuning.** The windowed RLS (:class:`ehsa_jax.degradation.WindowedRLS`, window
   ``rls_window``, forgetting ``rls_forgetting``) tunes θ on u's own points after its detection,
   one point at a time, from the prior $\mathcal N(\bar\theta, \mathrm{diag}\, s^2)$; an additive
   offset is appended to θ when the expression has none (the trend increments used by the filter
   do not see it, the fit does).
5. **Filtering.** A SIR particle filter on the fault indicator x starts at u's detection with
   $x_0 \sim \mathcal N(y_0, \sigma_y^2)$ (y_0 its first point at or after detection) and, from
   point k−1 to k, moves the particles by the increment of the trend at the RLS estimate θ_k:
   $x_k = x_{k-1} + g(\tau_k; \theta_k) - g(\tau_{k-1}; \theta_k) + \sigma_x \sqrt{\Delta\tau}\, e$.
6. **Prediction** at each point after detection: each particle gets its own parameters
   $\theta^{(i)} = \theta_k + \kappa\, C_k^{1/2} e^{(i)}$ with $C_k = \sigma_y^2 R_k^{-1}$ the RLS
   covariance (R_k its information matrix, κ = ``param_scale``), and is propagated with θ frozen
   to the hazard zone (:func:`~ehsa_jax.prognosis.predict_rul`, eq. 7): the weighted RUL samples,
   mean, median and 5–95 % interval.
7. **Metrics** against the true RUL $r_*(t) = t_{EoL} - t$ (:mod:`ehsa_jax.metrics`,
   docs/metrics.md): α-λ accuracy at each λ of ``lambdas`` (α = ``alpha``, β = ``beta``, the
   prediction at or before t_λ), prognostic horizon (α = ``ph_alpha``, the "from then on" variant,
   bound width α (t_EoL − t_detect)), mean RA and CRA at λ = 1 with ``cra_weights`` ("linear": the
   later predictions weigh more, Saxena et al. 2010) on the point prediction ``point``.

Where the training lives grow mostly by jumps (``PrognosisConfig.degradation``,
:func:`degradation_family`), steps 2 and 4–6 use the compound-Poisson model instead
(:func:`_prognose_jumps`, :mod:`ehsa_jax.prognosis.jumps`): a jump rate and jump sizes from the
training lives, the rate's Gamma posterior updated by the unit's own jumps, the filter on the
jump-diffusion, and each predicted particle with its own rate.

The predicted unit's truth (t_EoL, onset) enters only step 7; its points enter steps 4–6 up to the
prediction time only (every random draw of row k comes from ``fold_in(key, k)``, so predictions
made with fewer points are the same). Measurement noise σ_y, when not given, is estimated from
the other trajectories' second differences (:func:`_noise_std`; within 10 % of the true σ on the
synthetic fleet of tests/test_prognosis_fleet.py, about 150 points per life).

Times are flight hours [FH]; the feature is in its own unit [f], baseline removed and oriented
to increase with the fault.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Optional, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import PRNGKeyArray

from .. import degradation as DG
from .. import metrics as MT
from . import jumps as JP
from .models import ExpressionDegradation, JumpDiffusionDegradation
from .noise import default_float
from .particle_filter import SIRParticleFilter
from .resampling import get_resampler
from .rul import HazardZone, predict_rul

__all__ = [
    "Trajectory",
    "PrognosisConfig",
    "UnitPrognosis",
    "CaseResult",
    "TreeTrend",
    "hazard_zone",
    "failure_feature",
    "prognose_unit",
    "prognose_case",
]


# ============================================================================================
# inputs and settings
# ============================================================================================


class Trajectory(NamedTuple):
    """One faulty actuator's health-indicator series (NumPy, float64).

    - ``unit``: aircraft id.
    - ``t_fh``: ``(N,)`` flight hours of each point, finite and strictly increasing [FH].
    - ``y``: ``(N,)`` health indicator [f], baseline removed, oriented to increase with the fault; finite.
    - ``t_detect_fh``: time of the first detection [FH] (NaN: never detected).
    - ``t_eol_fh``: true end of life (failure) [FH]; training data for the others, and the score.
    - ``t_onset_fh``: true fault onset [FH] (NaN if unknown); used only when the trajectory trains
      the others and was never detected.
    - ``size_pct``: ``(N,)`` true fault size at each point [% of critical], and ``fail_size_pct``
      the size at which failure is declared [% of critical] (optional, truth: read only when the
      trajectory trains the others, by :func:`failure_feature`).
    """

    unit: int
    t_fh: np.ndarray
    y: np.ndarray
    t_detect_fh: float
    t_eol_fh: float
    t_onset_fh: float
    size_pct: Optional[np.ndarray] = None
    fail_size_pct: float = float("nan")


DEGRADATION_FAMILIES = ("auto", "trend", "jump")
ALIGNMENTS = ("detection", "end_of_life")


def _field(default, doc):
    # doc: the field's meaning, kept beside the default for the reader
    return eqx.field(static=True, default=default)


class PrognosisConfig(eqx.Module):
    """Settings of :func:`prognose_case` (all static; defaults in brackets; see the module docstring).

    Particle filter: ``n_particles`` [500], ``resampling`` ["systematic"], ``ess_threshold`` [0.5];
    ``process_noise`` [0.3]: σ_x as a fraction of σ_y per √(sampling interval) [-];
    ``measurement_noise``: σ_y [f], ``None`` [default] to estimate it from the training trajectories.

    Symbolic regression: ``sr_max_size`` [5], ``sr_max_core_size`` [4] (nodes), ``sr_n_restarts`` [3],
    ``sr_n_iter`` [40], ``sr_max_points`` [400] (per training trajectory, evenly subsampled).

    RLS: ``rls_window`` [40 points], ``rls_forgetting`` [0.99], ``rls_prior_rel`` [0.25] (floor of
    the prior std as a fraction of |θ|); ``param_scale`` [1.0]: κ, scale of the RLS covariance in the
    prediction's parameter draws (0: the RLS estimate only).

    Prediction: ``horizon_factor`` [3.0]: the horizon is this times the longest training life
    after the reference instant [-]; ``pred_dt``: step [FH], ``None`` [default] for the training
    trajectories' median sampling interval over ``pred_substeps`` [4] (the RUL is resolved to this
    step, and RA near the end of life, where r_* is a few intervals, needs it fine);
    ``max_pred_steps`` [4096].

    Hazard zone: ``fail_window`` [10 points] used to read the feature at failure;
    ``hazard_quantiles`` [(0.25, 0.75)]: the zone's half-width is half their distance.

    Metrics: ``alpha`` [0.2] (α-λ), ``beta`` [0.5], ``lambdas`` [(0.25, 0.5, 0.75)],
    ``ph_alpha`` [0.1], ``ph_variant`` ["from_then_on"], ``at_lambda`` ["before"],
    ``cra_weights`` ["linear"], ``point`` ["median"]: the point prediction ⟨r⟩ the accuracy metrics
    score. The weighted median is the point that minimises the expected absolute error, the loss
    RA and CRA take; a predicted RUL distribution is skewed to the right (a slow particle's RUL runs
    to the horizon), and its mean follows that tail. Measured on the paper's four cases and three
    seeds (configs/paper.toml), the median gave a higher RA and CRA in all 12 case-seeds, e.g. RA
    0.08 → 0.68 (crack, seed 20261216) and 0.32 → 0.65 (backlash, 20261214).

    ``min_train`` [2]: fewest training trajectories per predicted unit.

    Degradation family: ``degradation`` ["auto"]: "trend" (the symbolic-regression trend, steps
    2 and 4–6 of the module docstring), "jump" (the compound-Poisson model, :func:`_prognose_jumps`)
    or "auto": "jump" when the training trajectories' jumps carry at least ``jump_share`` [0.5]
    of their rise. A jump is an increment above ``jump_sigma`` [6] times its noise and above
    ``jump_min_frac`` [0.1] of the feature at failure (:mod:`ehsa_jax.prognosis.jumps`).
    """

    n_particles: int = _field(500, "particles")
    resampling: str = _field("systematic", "resampler")
    ess_threshold: float = _field(0.5, "resample below this ESS fraction")
    process_noise: float = _field(0.3, "sigma_x / sigma_y per sqrt(sampling interval)")
    measurement_noise: Optional[float] = _field(None, "sigma_y [f]")
    sr_max_size: int = _field(5, "SR enumeration size")
    sr_max_core_size: int = _field(4, "SR affine-closure core size")
    sr_n_restarts: int = _field(3, "SR restarts")
    sr_n_iter: int = _field(40, "SR LM iterations")
    sr_max_points: int = _field(400, "SR points per training trajectory")
    rls_window: int = _field(40, "RLS window [points]")
    rls_forgetting: float = _field(0.99, "RLS forgetting factor")
    rls_prior_rel: float = _field(0.25, "RLS prior std floor / |theta|")
    param_scale: float = _field(1.0, "scale of the RLS covariance in the prediction")
    horizon_factor: float = _field(3.0, "horizon / longest training life")
    pred_dt: Optional[float] = _field(None, "prediction step [FH]")
    pred_substeps: int = _field(4, "prediction steps per sampling interval when pred_dt is None")
    max_pred_steps: int = _field(4096, "prediction steps cap")
    fail_window: int = _field(10, "points read at failure")
    hazard_quantiles: tuple = _field((0.25, 0.75), "hazard zone width quantiles")
    alpha: float = _field(0.2, "alpha-lambda alpha")
    beta: float = _field(0.5, "probability mass")
    lambdas: tuple = _field((0.25, 0.5, 0.75), "lambda grid")
    ph_alpha: float = _field(0.1, "PH alpha")
    ph_variant: str = _field("from_then_on", "PH variant")
    at_lambda: str = _field("before", "prediction used at t_lambda")
    cra_weights: str = _field("linear", "CRA weights")
    point: str = _field("median", "point prediction")
    min_train: int = _field(2, "fewest training trajectories")
    degradation: str = _field("auto", "degradation family: auto, trend or jump")
    alignment: str = _field("detection", "trend time axis: detection or end_of_life")
    jump_sigma: float = _field(6.0, "a jump exceeds this many noise sigmas")
    jump_min_frac: float = _field(0.1, "a jump exceeds this fraction of the feature at failure")
    jump_share: float = _field(0.5, "auto: jumps carry at least this share of the rise")

    def __check_init__(self):
        def need(name, ok, rule):
            if not ok:
                raise ValueError(f"PrognosisConfig: {name} must be {rule}, got {getattr(self, name)!r}")

        def pos_int(name, lo=1):
            v = getattr(self, name)
            need(name, isinstance(v, int) and not isinstance(v, bool) and v >= lo, f"an integer >= {lo}")

        for name in ("n_particles", "sr_n_iter", "rls_window", "max_pred_steps", "pred_substeps"):
            pos_int(name)
        pos_int("sr_max_size", 1)
        pos_int("sr_max_core_size", 1)
        pos_int("sr_n_restarts", 2)
        pos_int("sr_max_points", 3)
        pos_int("fail_window", 2)
        pos_int("min_train", 1)
        fin = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        need("ess_threshold", fin(self.ess_threshold) and 0.0 <= self.ess_threshold <= 1.0, "in [0, 1]")
        need("process_noise", fin(self.process_noise) and self.process_noise >= 0.0, "finite and >= 0")
        need("measurement_noise", self.measurement_noise is None or (fin(self.measurement_noise) and self.measurement_noise > 0),
             "None or finite and > 0 [f]")
        need("rls_forgetting", fin(self.rls_forgetting) and 0.0 < self.rls_forgetting <= 1.0, "in (0, 1]")
        need("rls_prior_rel", fin(self.rls_prior_rel) and self.rls_prior_rel > 0.0, "finite and > 0")
        need("param_scale", fin(self.param_scale) and self.param_scale >= 0.0, "finite and >= 0")
        need("horizon_factor", fin(self.horizon_factor) and self.horizon_factor >= 1.0, "finite and >= 1")
        need("pred_dt", self.pred_dt is None or (fin(self.pred_dt) and self.pred_dt > 0), "None or finite and > 0 [FH]")
        q = self.hazard_quantiles
        need("hazard_quantiles", isinstance(q, tuple) and len(q) == 2 and all(fin(v) for v in q) and 0.0 <= q[0] <= q[1] <= 1.0,
             "a pair (lo, hi) with 0 <= lo <= hi <= 1")
        need("alpha", fin(self.alpha) and 0.0 < self.alpha < 1.0, "in (0, 1)")
        need("beta", fin(self.beta) and 0.0 < self.beta <= 1.0, "in (0, 1]")
        need("lambdas", isinstance(self.lambdas, tuple) and len(self.lambdas) >= 1
             and all(fin(v) and 0.0 <= v <= 1.0 for v in self.lambdas), "a non-empty tuple of values in [0, 1]")
        need("ph_alpha", fin(self.ph_alpha) and 0.0 < self.ph_alpha < 1.0, "in (0, 1)")
        need("ph_variant", self.ph_variant in ("from_then_on", "first"), "'from_then_on' or 'first'")
        need("at_lambda", self.at_lambda in MT.AT_LAMBDA, f"one of {MT.AT_LAMBDA}")
        need("cra_weights", self.cra_weights in ("uniform", "linear"), "'uniform' or 'linear'")
        need("point", self.point in ("mean", "median"), "'mean' or 'median'")
        need("degradation", self.degradation in DEGRADATION_FAMILIES, f"one of {DEGRADATION_FAMILIES}")
        need("alignment", self.alignment in ALIGNMENTS, f"one of {ALIGNMENTS}")
        need("jump_sigma", fin(self.jump_sigma) and self.jump_sigma > 0.0, "finite and > 0")
        need("jump_min_frac", fin(self.jump_min_frac) and self.jump_min_frac >= 0.0, "finite and >= 0")
        need("jump_share", fin(self.jump_share) and 0.0 <= self.jump_share <= 1.0, "in [0, 1]")
        try:
            get_resampler(self.resampling)
        except Exception as exc:
            raise ValueError(f"PrognosisConfig: resampling: {exc}") from None

    def variants(self) -> dict:
        """The metric variants used, for ``results.json``."""
        return {
            "alpha_lambda": {"alpha": self.alpha, "beta": self.beta, "lambdas": list(self.lambdas),
                             "at_lambda": self.at_lambda, "bounds": "relative, (1 ± alpha) r_*(t_i)"},
            "ph": {"alpha": self.ph_alpha, "beta": self.beta, "variant": self.ph_variant,
                   "bounds": "r_*(t_i) ± alpha (t_EoL - t_detect)"},
            "ra": {"point": self.point, "mean": "over the prediction times t_detect <= t_i < t_EoL"},
            "cra": {"lambda": 1.0, "weights": self.cra_weights, "point": self.point},
            "rul": "RUL = t_EoL - t [FH]; hazard zone: 50th percentile of the feature at failure",
        }


def _check_trajectory(tr: Trajectory, i: int, *, as_training: bool) -> None:
    """ValueError naming the trajectory and the field for bad input."""
    name = f"trajs[{i}] (unit {tr.unit})"
    t = np.asarray(tr.t_fh, float)
    y = np.asarray(tr.y, float)
    if t.ndim != 1 or t.size < 3:
        raise ValueError(f"{name}: t_fh must be a 1-D array of at least 3 points, got shape {t.shape}")
    if y.shape != t.shape:
        raise ValueError(f"{name}: y must have the shape of t_fh {t.shape}, got {y.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise ValueError(f"{name}: t_fh must be finite, got t_fh[{bad[0]}] = {t[bad[0]]}")
    d = np.flatnonzero(np.diff(t) <= 0)
    if d.size:
        j = d[0]
        raise ValueError(f"{name}: t_fh must be strictly increasing, got t_fh[{j}] = {t[j]} followed by t_fh[{j + 1}] = {t[j + 1]}")
    bad = np.flatnonzero(~np.isfinite(y))
    if bad.size:
        raise ValueError(f"{name}: y must be finite, got y[{bad[0]}] = {y[bad[0]]}")
    if tr.size_pct is not None:
        sz = np.asarray(tr.size_pct, float)
        if sz.shape != t.shape or not np.all(np.isfinite(sz)):
            raise ValueError(f"{name}: size_pct must be finite with the shape of t_fh {t.shape}, got {sz.shape}")
    td = float(tr.t_detect_fh)
    if not (math.isnan(td) or math.isfinite(td)):
        raise ValueError(f"{name}: t_detect_fh must be finite or NaN (never detected), got {td}")
    if as_training:
        te = float(tr.t_eol_fh)
        if not math.isfinite(te):
            raise ValueError(f"{name}: t_eol_fh must be finite for a training trajectory, got {te}")
        if te <= t[0]:
            raise ValueError(f"{name}: t_eol_fh must lie after the first point t_fh[0] = {t[0]}, got {te}")
        if math.isnan(td) and not math.isfinite(float(tr.t_onset_fh)):
            raise ValueError(f"{name}: an undetected training trajectory needs a finite t_onset_fh, got {tr.t_onset_fh}")


# ============================================================================================
# the expression as a direct JAX function
# ============================================================================================


@dataclasses.dataclass(frozen=True)
class TreeTrend:
    r"""An expression tree evaluated directly with ``jnp`` ops: $g(t; \theta) = f(t / t_{scale}; \theta)$.

    The same function as :class:`ehsa_jax.degradation.ProgramTrend` (the stack interpreter), with
    the interpreter's conventions (``pow(a, b)`` = $a^b$ for a > 0, 0 for a = 0 < b, NaN
    otherwise; constants in left-to-right order), but only the expression's own operations are
    traced: the particle filter's inner loop then costs a few operations per particle instead of
    every opcode's branch at every token. Hashable (a static field). ``shift`` appends a time
    shift δ [FH] after the expression's constants, $g(t; \theta, \delta) = f((t + \delta) / t_{scale}; \theta)$;
    ``offset`` appends an additive constant θ[-1].
    """

    tree: tuple
    t_scale: float
    offset: bool = False
    shift: bool = False

    @property
    def n_params(self) -> int:
        return DG.n_constants(self.tree) + int(self.shift) + int(self.offset)

    def __call__(self, t, theta):
        nc = DG.n_constants(self.tree)
        t = jnp.asarray(t, theta.dtype)
        if self.shift:
            t = t + theta[nc]
        s = t / self.t_scale
        it = iter(range(nc))

        def rec(e):
            op = e[0]
            if op == "t":
                return s
            if op == "c":
                return jnp.broadcast_to(theta[next(it)], s.shape)
            args = [rec(a) for a in e[1:]]
            if op == "exp":
                return jnp.exp(args[0])
            if op == "log":
                return jnp.log(args[0])
            if op == "sqrt":
                return jnp.sqrt(args[0])
            b, a = args  # left, right
            if op == "add":
                return b + a
            if op == "sub":
                return b - a
            if op == "mul":
                return b * a
            if op == "div":
                return b / a
            b_pos = b > 0
            safe_b = jnp.where(b_pos, b, 1.0)
            return jnp.where(b_pos, jnp.exp(a * jnp.log(safe_b)), jnp.where((b == 0) & (a > 0), 0.0, jnp.nan))

        out = rec(self.tree)
        if self.offset:
            out = out + theta[-1]
        return out


def _has_offset(tree) -> bool:
    return tree[0] == "add" and (tree[1] == DG.C_LEAF or tree[2] == DG.C_LEAF)


# ============================================================================================
# training-set quantities
# ============================================================================================


def failure_feature(tr: Trajectory, window: int = 10, jump_pct: float = 5.0) -> float:
    r"""The feature at failure of one run-to-failure trajectory [f]: the feature at the failure
    size (the paper §11.4), read along the feature-size relation when the trajectory carries its
    true sizes, else at $t_{EoL}$.

    - **Along the size** (a trajectory with ``size_pct`` and ``fail_size_pct``): the
      least-squares parabola of the feature against the true size over the upper half of the
      observed sizes (size ≥ half the largest; at least 6 points), evaluated at the failure
      size. It uses every late point, not only the last few, and reads the feature where the
      definition reads it, at the size: on the paper's seed the three lives of a case then give
      failure features within ±0.8 µm of each other for the backlash (±7 µm read at t_EoL, the
      scatter of 10 points of a 6 µm noise), ±0.05 % for the demagnetization (±0.7 %) and
      ±0.05 % for the crack (±0.14 %).
    - **Along the size, past a jump**: when the last observed size falls short of the failure
      size by more than ``jump_pct`` [% of critical] the fault crossed the criterion in one step
      after its last point (a jet pipe bent by one gust goes from 40 % to past 100 % of critical
      within a flight). Then the least-squares *line* over the faulty points (size > 0): the
      extrapolation is long and the signature of such a fault is linear in its size (the null
      bias in the jet-pipe offset, docs/model.md §3.3).
    - **At t_EoL** (no sizes, or too few points): a least-squares parabola through the
      ``window`` points nearest to $t_{EoL}$, evaluated at $t_{EoL}$. Its standard deviation at
      the window's end is about 0.8 σ_y for 10 points; a line instead would be biased by the
      curvature of a growing fault (by about 1 % of the level, 2 σ_y, on the exponential
      synthetic fleet of tests/test_prognosis_fleet.py). Fewer than 4 points: a line.
    """
    t = np.asarray(tr.t_fh, float)
    y = np.asarray(tr.y, float)
    te = float(tr.t_eol_fh)
    fail = float(tr.fail_size_pct)
    if tr.size_pct is not None and math.isfinite(fail):
        size = np.asarray(tr.size_pct, float)
        faulty = size > 0
        top = float(np.max(size))
        if fail - top > jump_pct:
            if faulty.sum() >= 3 and np.ptp(size[faulty]) > 0:
                b, a = np.polyfit(size[faulty], y[faulty], 1)
                return float(a + b * fail)
        else:
            upper = faulty & (size >= 0.5 * top)
            if upper.sum() >= 6 and np.ptp(size[upper]) > 0:
                return float(np.polyval(np.polyfit(size[upper], y[upper], 2), fail))
    idx = np.sort(np.argsort(np.abs(t - te), kind="stable")[: min(window, t.size)])
    tt, yy = t[idx] - te, y[idx]
    if np.ptp(tt) == 0:
        return float(np.mean(yy))
    coef = np.polyfit(tt, yy, 2 if idx.size >= 4 else 1)
    return float(coef[-1])


def hazard_zone(train: Sequence[Trajectory], config: PrognosisConfig = PrognosisConfig()) -> HazardZone:
    r"""The hazard zone of a fault case from its training trajectories (paper §11.4).

    The paper defines the failure threshold as the 50th percentile of the distribution of the
    feature at the failure size. Here that distribution is the set of features at failure of the
    training trajectories (:func:`failure_feature`: $y_j(t_{EoL,j})$, or along the feature-size
    relation for a failure by a jump), and the zone is
    $[q_{50} - h, q_{50} + h]$ with $h = (q_{hi} - q_{lo}) / 2$ (``hazard_quantiles``, the
    quartiles by default): a uniform threshold whose median is the 50th percentile and whose
    width is the unit-to-unit spread of the failure level (a hard threshold when all units fail
    at one level). Quantiles interpolate linearly between the sorted values (NumPy's default).

    **Raises:** ``ValueError`` for fewer than ``config.min_train`` (and never fewer than 2)
    trajectories or bad trajectories.
    """
    train = list(train)
    need = max(2, config.min_train)
    if len(train) < need:
        raise ValueError(f"hazard_zone: train must hold at least {need} trajectories, got {len(train)}")
    for i, tr in enumerate(train):
        _check_trajectory(tr, i, as_training=True)
    v = np.array([failure_feature(tr, config.fail_window) for tr in train])
    q50 = float(np.percentile(v, 50.0))
    lo, hi = np.percentile(v, [100.0 * config.hazard_quantiles[0], 100.0 * config.hazard_quantiles[1]])
    h = 0.5 * float(hi - lo)
    return HazardZone(q50 - h, q50 + h)


def _reference_time(tr: Trajectory) -> float:
    td = float(tr.t_detect_fh)
    return td if math.isfinite(td) else float(tr.t_onset_fh)


def _can_train(tr: Trajectory) -> bool:
    """Whether a trajectory has what a degradation model needs (`_sr_fronts`): at least 3 points
    between its reference instant and its end of life, not all at one instant."""
    tau, _ = _aligned(tr)
    return tau.size >= 3 and float(np.ptp(tau)) > 0


def _aligned(tr: Trajectory):
    """(τ, y) of a training trajectory between its reference instant and its end of life."""
    t = np.asarray(tr.t_fh, float)
    y = np.asarray(tr.y, float)
    ref = _reference_time(tr)
    keep = (t >= ref) & (t <= float(tr.t_eol_fh))
    return t[keep] - ref, y[keep]


class _Structure(NamedTuple):
    tree: tuple  # the chosen expression
    t_scale: float  # its time scale [FH]
    consts: np.ndarray  # (J, C) its constants fitted on each training trajectory
    size: int
    n_candidates: int  # distinct structures compared


def _sr_fronts(train: Sequence[Trajectory], key, config: PrognosisConfig, fold: bool = True) -> list:
    """Symbolic regression of each training trajectory's y(τ) alone (key ``fold_in(key, j)``; ``key``
    itself for ``fold=False``, one trajectory whose key the caller folded)."""
    out = []
    for j, tr in enumerate(train):
        if not _can_train(tr):
            raise ValueError(f"train[{j}] (unit {tr.unit}): fewer than 3 points between its reference instant "
                             f"(detection, else onset) and t_eol_fh = {tr.t_eol_fh}")
        tau, y = _aligned(tr)
        if tau.size > config.sr_max_points:  # the subsample keeps both ends
            idx = np.round(np.linspace(0, tau.size - 1, config.sr_max_points)).astype(int)
            tau, y = tau[idx], y[idx]
        out.append(DG.symbolic_regression(jax.random.fold_in(key, j) if fold else key, tau, y, max_size=config.sr_max_size,
                                          max_core_size=config.sr_max_core_size, n_restarts=config.sr_n_restarts,
                                          n_iter=config.sr_n_iter))
    return out


def _eol_aligned(train: Sequence[Trajectory]):
    r"""The training trajectories on one end-of-life time axis: $(\tau_j, y_j)$ with
    $\tau = t - t_{EoL,j} + L$ between each reference instant and end of life, and
    $L = \max_j (t_{EoL,j} - t_{ref,j})$ [FH], so every life ends at τ = L and the longest starts at 0."""
    life = np.array([float(tr.t_eol_fh) - _reference_time(tr) for tr in train])
    L = float(np.max(life))
    data = []
    for tr, l in zip(train, life):
        tau, y = _aligned(tr)
        data.append((tau + (L - l), y))
    return data, L, life


def _select_structure(fronts: Sequence, train: Sequence[Trajectory], key, n_iter: int, n_restarts: int,
                      tolerance: float = 1.5, alignment: str = "detection") -> _Structure:
    r"""The degradation model's structure: the expression that best describes every training
    trajectory *with its own constants*.

    Candidates are the Pareto-front members of the training trajectories' own symbolic
    regressions (:func:`_sr_fronts`). Each is refitted (Levenberg–Marquardt, from its constants,
    ``n_restarts − 1`` perturbations of them and one N(0, 1) start) on each training trajectory,
    on the common scaled time τ / max τ; the Pareto front of the summed MSE $\sum_j \mathrm{MSE}_j$
    against complexity is formed and PySR's "best" rule picks the model
    (:func:`ehsa_jax.degradation.select_best`). ``alignment``: the common time axis of the fits,
    "detection" (τ = t − t_ref) or "end_of_life" (:func:`_eol_aligned`; t_scale is then L).
    A symbolic regression of the pooled points would instead let the between-unit spread dominate the error and favour shapes with too few tunable
    constants (c₀ + c₁ e^{s}, whose rate is fixed by the time scale), while the RLS later tunes the
    constants per unit, which is what this criterion scores.
    """
    seen, cands = set(), []
    for res in fronts:
        for m in res.front:
            if repr(m.tree) not in seen:
                seen.add(repr(m.tree))
                cands.append(m)
    progs = [np.asarray(m.tokens, np.int32) for m in cands]
    n_len = max(len(p) for p in progs)
    n_c = max(1, max(int(m.consts.shape[0]) for m in cands))
    tokens = np.full((len(cands), n_len), DG.PAD, np.int32)
    c0 = np.zeros((len(cands), n_c))
    for i, (p, m) in enumerate(zip(progs, cands)):
        tokens[i, : len(p)] = p
        c0[i, : m.consts.shape[0]] = np.asarray(m.consts, float)
    depth = max(DG._stack_depth(p) for p in progs)
    dtype = default_float()
    if alignment == "end_of_life":
        data, t_scale, _ = _eol_aligned(train)
    else:
        data = [_aligned(tr) for tr in train]
        t_scale = float(max(np.max(tau) for tau, _ in data))
    consts = np.zeros((len(train), len(cands), n_c))
    losses = np.zeros((len(train), len(cands)))
    for j, (tau, y) in enumerate(data):
        kp, kn = jax.random.split(jax.random.fold_in(key, j))
        pert = 1.0 + 0.3 * np.asarray(jax.random.normal(kp, (len(cands), max(n_restarts - 1, 1), n_c), dtype))
        fresh = np.asarray(jax.random.normal(kn, (len(cands), 1, n_c), dtype))
        c_init = np.concatenate([c0[:, None, :], c0[:, None, :] * pert, fresh], axis=1)
        c, l = DG._fit_batch(jnp.asarray(tokens), jnp.asarray(c_init, dtype), jnp.asarray(tau / t_scale, dtype),
                             jnp.asarray(y, dtype), jnp.asarray(n_iter, jnp.int32), depth)
        c, l = np.asarray(c, float), np.asarray(l, float)
        l = np.where(np.isfinite(l), l, np.inf)
        best = np.argmin(l, axis=1)
        consts[j] = c[np.arange(len(cands)), best]
        losses[j] = l[np.arange(len(cands)), best]
    total = losses.sum(axis=0)
    sizes = np.array([m.size for m in cands])
    front = DG.pareto_front(sizes, total)
    if front.size == 0:
        raise ValueError("prognose_unit: no candidate expression fits every training trajectory with finite error")
    k, _ = DG.select_best(sizes[front], total[front], tolerance)
    idx = int(front[k])
    nc = DG.n_constants(cands[idx].tree)
    return _Structure(tree=cands[idx].tree, t_scale=t_scale, consts=consts[:, idx, :nc], size=int(sizes[idx]),
                      n_candidates=len(cands))


def _noise_std(train: Sequence[Trajectory]) -> float:
    r"""Measurement noise [f]: $1.4826\,\mathrm{MAD}(\Delta^2 y) / \sqrt 6$ per trajectory, the median over them.

    Second differences cancel a linear trend and leave $b^2 y\, \Delta t^2$ of an exponential one;
    the MAD ignores the few points where that is not small against the noise.
    """
    s = []
    for tr in train:
        d = np.diff(np.asarray(tr.y, float), 2)
        s.append(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(6.0))
    return float(np.median(s))


# ============================================================================================
# results
# ============================================================================================


class UnitPrognosis(NamedTuple):
    """The prognosis of one unit: rows are its points after detection with t < t_EoL ([FH], [f]).

    - ``unit``, ``t_detect``, ``t_eol``, ``expression`` (the training SR model, printed), ``hazard``
      ``(H_lb, H_up)`` [f], ``sigma_y`` [f].
    - ``times`` ``(P,)``; ``y`` ``(P,)`` the measurements; ``x_mean`` ``(P,)`` the filtered indicator.
    - ``rul_mean``, ``rul_median``, ``rul_lower``, ``rul_upper`` (5 %, 95 %), ``rul_true`` ``(P,)``;
      ``censored`` ``(P,)`` weight not failed within the horizon.
    - ``samples``, ``weights`` ``(P, N)``: the RUL distributions.
    - ``theta`` ``(P, p)``: the RLS parameters.
    - ``metrics``: dict of floats (``alpha_lambda`` a list over λ).
    """

    unit: int
    t_detect: float
    t_eol: float
    expression: str
    hazard: tuple
    sigma_y: float
    times: np.ndarray
    y: np.ndarray
    x_mean: np.ndarray
    rul_mean: np.ndarray
    rul_median: np.ndarray
    rul_lower: np.ndarray
    rul_upper: np.ndarray
    rul_true: np.ndarray
    censored: np.ndarray
    samples: np.ndarray
    weights: np.ndarray
    theta: np.ndarray
    metrics: dict


class CaseResult(NamedTuple):
    """The prognosis of a fault case: ``units`` (list of :class:`UnitPrognosis`), ``skipped`` (list of
    ``(unit, reason)``), ``aggregate`` (mean over units of each metric; α-λ as the fraction passed per λ)
    and ``variants`` (the metric definitions used)."""

    units: list
    skipped: list
    aggregate: dict
    variants: dict

    def to_dict(self) -> dict:
        """JSON-ready summary: the aggregate, the variants and each unit's metrics and expression."""
        return {
            "aggregate": self.aggregate,
            "variants": self.variants,
            "units": [
                {"unit": int(u.unit), "t_detect_fh": u.t_detect, "t_eol_fh": u.t_eol, "expression": u.expression,
                 "hazard": list(u.hazard), "n_predictions": int(u.times.size), **u.metrics}
                for u in self.units
            ],
            "skipped": [{"unit": int(a), "reason": b} for a, b in self.skipped],
        }


# ============================================================================================
# the jitted kernels
# ============================================================================================


@eqx.filter_jit
def _rls_scan(rls: DG.WindowedRLS, taus, ys):
    def body(s, inp):
        s = rls.step(s, *inp)
        return s, (s.theta, s.info)

    _, (theta, info) = jax.lax.scan(body, rls.init(), (taus, ys))
    return theta, info


@eqx.filter_jit
def _filter_scan(pf: SIRParticleFilter, key, taus, ys, thetas, n_valid):
    """SIR filter over the points, the trend parameters of the particles set to the RLS θ_k before
    step k; rows from ``n_valid`` on (padding, :func:`_padded_rows`) keep the last valid state."""
    p = thetas.shape[1]
    k_init, key = jax.random.split(key)
    state = pf.init(k_init, jnp.zeros((), taus.dtype), dtype=taus.dtype)

    def body(s, inp):
        k, t, y, th = inp
        s1 = s._replace(particles=s.particles.at[1:].set(jnp.broadcast_to(th[:, None], (p, s.particles.shape[1]))))
        s1, _ = pf.step(jax.random.fold_in(key, k), s1, t, y)
        s = jax.tree.map(lambda new, old: jnp.where(k < n_valid, new, old), s1, s)
        w = jnp.exp(s.log_weights)
        return s, (s, jnp.sum(w * s.particles[0]))

    ks = jnp.arange(taus.shape[0])
    _, (states, x_mean) = jax.lax.scan(body, state, (ks, taus, ys, thetas))
    return states, x_mean


def _hold_last(a: np.ndarray, n_valid: int) -> np.ndarray:
    """``a`` with its rows from ``n_valid`` on replaced by row ``n_valid - 1`` (padding rows predict as the last one)."""
    a = np.array(a, copy=True)
    a[n_valid:] = a[n_valid - 1]
    return a


@eqx.filter_jit
def _predict_rows(model, key, states, thetas, chol, hazard, dt: float, n_steps: int):
    """RUL distribution at every row: particles' θ = θ_k + chol_k e (own draw per row)."""

    def one(k, st, th, L):
        kk = jax.random.fold_in(key, k)
        k_th, k_rul = jax.random.split(kk)
        n = st.particles.shape[1]
        e = jax.random.normal(k_th, (th.shape[0], n), th.dtype)
        par = th[:, None] + L @ e
        st = st._replace(particles=st.particles.at[1:].set(par))
        r = predict_rul(model, k_rul, st, hazard, dt=dt, n_steps=n_steps)
        return r.samples, r.weights, r.mean, r.median, r.lower, r.upper, r.censored

    ks = jnp.arange(thetas.shape[0])
    return jax.vmap(one)(ks, states, thetas, chol)


@eqx.filter_jit
def _predict_rows_jump(model, key, states, thetas, shape_a, rate_b, hazard, dt: float, n_steps: int):
    """RUL distribution at every row: each particle's jump rate drawn from Gamma(a_k, b_k) (own draw per row)."""

    def one(k, st, th, a, b):
        k_rate, k_rul = jax.random.split(jax.random.fold_in(key, k))
        n = st.particles.shape[1]
        rate = jax.random.gamma(k_rate, a, (n,), th.dtype) / b
        par = jnp.concatenate([rate[None], jnp.broadcast_to(th[1:, None], (th.shape[0] - 1, n))])
        st = st._replace(particles=st.particles.at[1:].set(par))
        r = predict_rul(model, k_rul, st, hazard, dt=dt, n_steps=n_steps)
        return r.samples, r.weights, r.mean, r.median, r.lower, r.upper, r.censored

    ks = jnp.arange(thetas.shape[0])
    return jax.vmap(one)(ks, states, thetas, shape_a, rate_b)


def _sqrt_cov(info: np.ndarray, sigma_y: float, p: int, scale: float) -> np.ndarray:
    """κ σ_y R^{-1/2} restricted to the trend's p parameters, per row (eigen-decomposition, clipped >= 0);
    zero (the RLS estimate alone) for a row whose information matrix cannot be inverted."""
    out = np.zeros((info.shape[0], p, p))
    for k, a in enumerate(info):
        a = 0.5 * (a + a.T)
        try:
            cov = np.linalg.inv(a)[:p, :p]
        except np.linalg.LinAlgError:
            continue
        cov = 0.5 * (cov + cov.T)
        if not np.all(np.isfinite(cov)):  # an information matrix too ill-conditioned to invert
            continue
        try:
            lam, vec = np.linalg.eigh(cov)
        except np.linalg.LinAlgError:
            continue
        if not np.all(np.isfinite(lam)):
            continue
        out[k] = scale * sigma_y * vec * np.sqrt(np.maximum(lam, 0.0))[None, :]
    return out


def _usable_thetas(g: TreeTrend, tau: np.ndarray, theta: np.ndarray, theta0: np.ndarray) -> np.ndarray:
    """The RLS estimates with every unusable row replaced by the last usable one (θ_0 at first).

    A row is unusable when it is not finite (a diverged Gauss–Newton step) or when the trend is
    not finite at the row's time or the previous one (a power of a negative number, an overflowing
    exponential): the filter's increment from τ_{k−1} to τ_k would be NaN.
    """
    dtype = default_float()
    p = g.n_params
    th = jnp.asarray(np.where(np.isfinite(theta), theta, 0.0)[:, :p], dtype)
    tk = jnp.asarray(tau, dtype)
    prev = jnp.concatenate([tk[:1], tk[:-1]])
    ev = jax.vmap(g)
    ok = np.isfinite(np.asarray(ev(tk, th))) & np.isfinite(np.asarray(ev(prev, th))) & np.all(np.isfinite(theta), axis=1)
    out = theta.copy()
    last = theta0
    for k in range(out.shape[0]):
        if ok[k]:
            last = out[k]
        else:
            out[k] = last
    return out


# ============================================================================================
# one unit, one case
# ============================================================================================


def prognose_unit(
    unit: Trajectory,
    train: Sequence[Trajectory],
    key: PRNGKeyArray,
    config: PrognosisConfig = PrognosisConfig(),
    *,
    fronts: Optional[Sequence[DG.SymbolicRegressionResult]] = None,
) -> UnitPrognosis:
    r"""The prognosis of one detected unit from training trajectories of other aircraft (module docstring, steps 1–7).

    The degradation family (``config.degradation``, :func:`degradation_family`) is chosen from
    the training trajectories: the symbolic-regression trend, or for a fault that grows by
    jumps the compound-Poisson model (:func:`_prognose_jumps`). ``fronts``: the training
    trajectories' symbolic regressions, computed here when the trend family needs them.

    Only ``unit.t_fh``, ``unit.y`` and ``unit.t_detect_fh`` enter the predictions (its points up to
    each prediction time); ``unit.t_eol_fh`` enters the true RUL and the metrics only, and
    ``unit.t_onset_fh`` is never read.

    **Returns:** a :class:`UnitPrognosis`.

    **Raises:** ``ValueError`` naming the field for bad trajectories, an undetected unit, fewer
    than ``config.min_train`` training trajectories or a unit with no point after detection.
    """
    train = list(train)
    need = max(2, config.min_train)
    if len(train) < need:
        raise ValueError(f"prognose_unit: train must hold at least {need} trajectories, got {len(train)}")
    for i, tr in enumerate(train):
        _check_trajectory(tr, i, as_training=True)
    _check_trajectory(unit, 0, as_training=False)
    t_det = float(unit.t_detect_fh)
    if not math.isfinite(t_det):
        raise ValueError(f"prognose_unit: unit {unit.unit} has t_detect_fh = {t_det}; only a detected unit is predicted")
    dtype = default_float()
    k_sr, k_sel, k_pf, k_pred = jax.random.split(key, 4)

    # training side: hazard zone, family, horizon
    zone = hazard_zone(train, config)
    family, jstats = degradation_family(train, zone, config)
    spacing = float(np.median(np.concatenate([np.diff(np.asarray(tr.t_fh, float)) for tr in train])))
    dt = float(config.pred_dt) if config.pred_dt is not None else spacing / config.pred_substeps
    life = max(float(tr.t_eol_fh) - _reference_time(tr) for tr in train)
    n_steps = int(math.ceil(config.horizon_factor * life / dt))
    # a power of two: the jitted kernels compile once per shape, and units differ in their horizons
    n_steps = min(config.max_pred_steps, 2 ** int(math.ceil(math.log2(max(n_steps, 64)))))

    # the unit's own points from detection on (prediction rows)
    t_u = np.asarray(unit.t_fh, float)
    y_u = np.asarray(unit.y, float)
    rows = np.flatnonzero(t_u >= t_det)
    if rows.size == 0:
        raise ValueError(f"prognose_unit: unit {unit.unit} has no point at or after its detection t_detect_fh = {t_det}")
    tau, yk = _padded_rows(t_u[rows] - t_det, y_u[rows], spacing)
    hz = HazardZone(zone.lower, zone.upper, dtype=dtype)

    if family == "jump":
        out = _prognose_jumps(jstats, tau, yk, rows.size, zone, hz, k_pf, k_pred, dt, n_steps, config)
    else:
        if fronts is None:
            fronts = _sr_fronts(train, k_sr, config)
        out = _prognose_trend(train, fronts, tau, yk, rows.size, hz, spacing, k_sel, k_pf, k_pred, dt, n_steps, config)
    n_rows = rows.size
    expression, sigma_y, theta, x_mean, pred = out
    theta, x_mean = theta[:n_rows], np.asarray(x_mean, float)[:n_rows]
    samples, weights, mean, median, lower, upper, censored = (a[:n_rows] for a in pred)
    yk = yk[:n_rows]

    # score: rows before the true end of life
    t_eol = float(unit.t_eol_fh)
    times = t_u[rows]
    keep = times < t_eol if math.isfinite(t_eol) else np.ones(times.shape, bool)
    sel = lambda a: a[keep]
    times_k = sel(times)
    metrics = _unit_metrics(times_k, sel(samples), sel(weights), t_eol, t_det, config) if keep.any() and math.isfinite(t_eol) else {}
    metrics["family"] = family
    return UnitPrognosis(
        unit=int(unit.unit), t_detect=t_det, t_eol=t_eol, expression=expression,
        hazard=(float(zone.lower), float(zone.upper)), sigma_y=float(sigma_y),
        times=times_k, y=sel(yk), x_mean=sel(np.asarray(x_mean, float)),
        rul_mean=sel(mean), rul_median=sel(median), rul_lower=sel(lower), rul_upper=sel(upper),
        rul_true=t_eol - times_k, censored=sel(censored), samples=sel(samples), weights=sel(weights),
        theta=sel(theta), metrics=metrics,
    )


def _padded_rows(tau: np.ndarray, y: np.ndarray, spacing: float, block: int = 64):
    """The rows padded to a multiple of ``block`` (the jitted kernels then compile once per block
    count, not once per unit): times continued at ``spacing`` [FH], the last value repeated.

    Every kernel runs forward in time (the RLS, the filter, the per-row prediction draws from
    ``fold_in(key, row)``), so the padded rows, which the caller drops, change nothing before
    them; they repeat the last value so that every kernel sees finite input."""
    k = tau.size
    pad = block * int(math.ceil(k / block)) - k
    if pad == 0:
        return tau, y
    return (np.concatenate([tau, tau[-1] + spacing * np.arange(1, pad + 1)]),
            np.concatenate([y, np.full(pad, y[-1])]))


def degradation_family(train: Sequence[Trajectory], zone: HazardZone, config: PrognosisConfig = PrognosisConfig()):
    r"""The degradation family for these training trajectories, ``("trend" | "jump", stats)``.

    ``stats`` is the :class:`~ehsa_jax.prognosis.jumps.JumpStatistics` of the training lives
    (aligned on their reference instants, to their ends of life; the noise model from their whole
    series), computed for "auto" and "jump" (``None`` for "trend"); "auto" picks "jump" when the
    jumps carry at least ``config.jump_share`` of the rise.
    """
    if config.degradation == "trend":
        return "trend", None
    fail = 0.5 * (float(zone.lower) + float(zone.upper))
    noise = JP.noise_model([(tr.t_fh, tr.y) for tr in train])
    aligned = [_aligned(tr) for tr in train]
    gaps = [float(tr.t_eol_fh) - _reference_time(tr) - (float(tau[-1]) if tau.size else 0.0)
            for tr, (tau, _) in zip(train, aligned)]
    stats = JP.jump_statistics(aligned, fail, noise=noise, jump_sigma=config.jump_sigma,
                               jump_min_frac=config.jump_min_frac, eol_gap=gaps)
    if config.degradation == "jump" or stats.jump_share >= config.jump_share:
        return "jump", stats
    return "trend", stats


def _prognose_trend(train, fronts, tau, yk, n_valid, hz, spacing, k_sel, k_pf, k_pred, dt, n_steps, config):
    """Steps 2 and 4–6 of the module docstring: SR trend, RLS, filter, prediction at every row."""
    dtype = default_float()
    eol = config.alignment == "end_of_life"
    st = _select_structure(fronts, train, k_sel, config.sr_n_iter, config.sr_n_restarts, alignment=config.alignment)
    sigma_y = config.measurement_noise if config.measurement_noise is not None else _noise_std(train)
    sigma_y = max(sigma_y, 1e-12)
    offset = not eol and not _has_offset(st.tree)
    g = TreeTrend(st.tree, st.t_scale, offset=False, shift=eol)
    f = TreeTrend(st.tree, st.t_scale, offset=offset, shift=eol)
    # the prior: the training units' mean constants, their spread (at least rls_prior_rel of the mean)
    th_sr = st.consts.mean(axis=0)
    spread = st.consts.std(axis=0, ddof=1) if st.consts.shape[0] > 1 else np.zeros_like(th_sr)
    std_sr = np.maximum(spread, config.rls_prior_rel * np.abs(th_sr))
    if eol:
        # the unit's place on the common axis at its detection, δ = L − (its life after detection):
        # the training units' own places, their spread at least rls_prior_rel of the mean life
        _, L, life = _eol_aligned(train)
        d_j = L - life
        d_std = float(np.std(d_j, ddof=1)) if d_j.size > 1 else 0.0
        th_sr = np.append(th_sr, float(np.mean(d_j)))
        std_sr = np.append(std_sr, max(d_std, config.rls_prior_rel * float(np.mean(life))))
    p = th_sr.size
    if offset:
        th0 = np.append(th_sr, yk[0] - float(g(jnp.asarray(0.0, dtype), jnp.asarray(th_sr, dtype))))
        std0 = np.append(std_sr, 3.0 * sigma_y + config.rls_prior_rel * abs(th0[-1]))
    else:
        th0 = th_sr
        std0 = std_sr
    std0 = np.maximum(std0, 1e-6 * (1.0 + np.abs(th0)))
    # the RLS cost is an unweighted sum of squares: a prior of covariance P_0 enters as σ_y² P_0^{-1}
    rls = DG.WindowedRLS(f, jnp.asarray(th0, dtype), jnp.asarray((std0 / sigma_y) ** 2, dtype), window=config.rls_window,
                         forgetting=config.rls_forgetting)
    theta, info = _rls_scan(rls, jnp.asarray(tau, dtype), jnp.asarray(yk, dtype))
    theta = _usable_thetas(g, tau, np.asarray(theta, float), th0)
    theta = _hold_last(theta, n_valid)
    chol = _hold_last(_sqrt_cov(np.asarray(info, float), sigma_y, p, config.param_scale), n_valid)

    sigma_x = config.process_noise * sigma_y / math.sqrt(spacing)
    model = ExpressionDegradation(g, x0_mean=float(yk[0]), x0_std=sigma_y, theta_mean=th_sr, theta_std=0.0,
                                  sigma_x=sigma_x, sigma_theta=0.0, sigma_y=sigma_y, param_walk=False, dtype=dtype)
    pf = SIRParticleFilter(model, config.n_particles, resampling=config.resampling, ess_threshold=config.ess_threshold)
    th_tr = jnp.asarray(theta[:, :p], dtype)
    states, x_mean = _filter_scan(pf, k_pf, jnp.asarray(tau, dtype), jnp.asarray(yk, dtype), th_tr, jnp.asarray(n_valid))
    pred = tuple(np.asarray(a, float)
                 for a in _predict_rows(model, k_pred, states, th_tr, jnp.asarray(chol, dtype), hz, dt, n_steps))
    nc = DG.n_constants(st.tree)
    t_name = f"((t + {th_sr[nc]:.4g})/{st.t_scale:.6g})" if eol else f"(t/{st.t_scale:.6g})"
    expression = DG.tree_to_string(st.tree, th_sr[:nc], t_name=t_name)
    return expression, sigma_y, theta, x_mean, pred


def _prognose_jumps(stats: JP.JumpStatistics, tau, yk, n_valid, zone: HazardZone, hz, k_pf, k_pred, dt, n_steps,
                    config: PrognosisConfig):
    r"""The compound-Poisson prognosis of one unit (:class:`~ehsa_jax.prognosis.models.JumpDiffusionDegradation`).

    The training lives give the drift, the diffusion, the noise model, the jump rate's Gamma
    prior and the jump sizes (:func:`~ehsa_jax.prognosis.jumps.jump_statistics`); the unit's own
    jumps up to each point update the rate's posterior $(a_k, b_k)$ and the size pool
    (:func:`~ehsa_jax.prognosis.jumps.unit_jump_parameters`). The filter tracks x with every
    particle at the posterior-mean rate $a_k / b_k$; the prediction at point k draws each
    particle's own rate $\lambda^{(i)} \sim \Gamma(a_k, b_k)$ (the rate's uncertainty, as the RLS
    covariance is the trend's) and propagates the jump-diffusion to the hazard zone.
    The rows of ``theta`` are $[a_k/b_k, m_k, s_k]$.
    """
    dtype = default_float()
    fail = 0.5 * (float(zone.lower) + float(zone.upper))
    a, b, m, s = JP.unit_jump_parameters(stats, tau, yk, fail, jump_sigma=config.jump_sigma,
                                         jump_min_frac=config.jump_min_frac)
    a, b, m, s = (_hold_last(v, n_valid) for v in (a, b, m, s))
    theta = np.stack([a / b, m, s], axis=1)
    model = JumpDiffusionDegradation(
        x0_mean=float(yk[0]), x0_std=stats.sigma_y + stats.sigma_y_rel * abs(float(yk[0])), drift=stats.drift,
        sigma_x=stats.sigma_x, rate_mean=float(theta[0, 0]), log_size_mean=float(m[0]), log_size_std=float(s[0]),
        sigma_y=stats.sigma_y, sigma_y_rel=stats.sigma_y_rel, dtype=dtype)
    pf = SIRParticleFilter(model, config.n_particles, resampling=config.resampling, ess_threshold=config.ess_threshold)
    th = jnp.asarray(theta, dtype)
    states, x_mean = _filter_scan(pf, k_pf, jnp.asarray(tau, dtype), jnp.asarray(yk, dtype), th, jnp.asarray(n_valid))
    pred = tuple(np.asarray(v, float) for v in _predict_rows_jump(
        model, k_pred, states, th, jnp.asarray(a, dtype), jnp.asarray(b, dtype), hz, dt, n_steps))
    rate = stats.n_jumps / max(stats.exposure_fh, 1e-300)
    expression = (f"jump diffusion: {stats.n_jumps} jumps in {stats.exposure_fh:.0f} FH "
                  f"(rate {1000.0 * rate:.3g} per 1000 FH), size lognormal(m={m[0]:.3g}, s={s[0]:.3g}), "
                  f"drift {stats.drift:.3g}/FH, noise {stats.sigma_y:.3g} + {stats.sigma_y_rel:.3g}|x|")
    return expression, stats.sigma_y, theta, x_mean, pred


@eqx.filter_jit
def _metrics_kernel(tj, sj, wj, te, td, config: PrognosisConfig):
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
    return m, cra


def _unit_metrics(times, samples, weights, t_eol, t_det, config: PrognosisConfig) -> dict:
    dtype = default_float()
    m, cra = _metrics_kernel(jnp.asarray(times, dtype), jnp.asarray(samples, dtype), jnp.asarray(weights, dtype),
                             jnp.asarray(t_eol, dtype), jnp.asarray(t_det, dtype), config)
    ph = m.ph if config.ph_variant == "from_then_on" else m.ph_first
    return {
        "ph_fh": float(ph),
        "t_alpha_beta_fh": float(m.t_alpha_beta),
        "ra_mean": float(m.mean_ra),
        "cra": float(cra),
        "alpha_lambda": [float(v) for v in np.asarray(m.alpha_lambda)],
        "ra_lambda": [float(v) for v in np.asarray(m.ra_lambda)],
        "rmse_fh": float(m.rmse),
        "coverage": float(m.coverage),
        "mean_spread_fh": float(m.mean_spread),
    }


def prognose_case(
    trajs: Sequence[Trajectory], key: PRNGKeyArray, config: PrognosisConfig = PrognosisConfig()
) -> CaseResult:
    r"""Leave-one-aircraft-out prognosis of one fault case (module docstring).

    Every trajectory with a detection is predicted by :func:`prognose_unit` from all the
    *other* trajectories that can train (each with its own symbolic regression and hazard zone);
    trajectories never detected only train the others and are listed in ``skipped``. A trajectory
    with fewer than 3 points between its reference instant (detection, else onset) and its end of
    life cannot train (no degradation model can be fitted to it): it is still predicted when it was
    detected, from the others, and a unit left with fewer than ``config.min_train`` (at least 2)
    trainable others is listed in ``skipped`` with that reason. Unit i draws from
    ``fold_in(key, i)`` (its index in ``trajs``), so a result depends on the key and the data only.

    **Returns:** a :class:`CaseResult`; ``aggregate`` holds the mean over predicted units of
    ``ph_fh``, ``ra_mean``, ``cra``, ``rmse_fh``, ``coverage``, the fraction of units passing α-λ at
    each λ (``alpha_lambda``), and ``n_units``.

    **Raises:** ``ValueError`` naming the field for bad trajectories or fewer than
    ``config.min_train + 1`` (at least 3) trajectories.
    """
    trajs = list(trajs)
    need = max(2, config.min_train) + 1
    if len(trajs) < need:
        raise ValueError(f"prognose_case: trajs must hold at least {need} trajectories (each unit is predicted from "
                         f"at least {need - 1} others), got {len(trajs)}")
    for i, tr in enumerate(trajs):
        _check_trajectory(tr, i, as_training=True)
    k_sr, k_units = jax.random.split(key)
    # each trainable trajectory's own symbolic regression, shared by every fold it trains; only
    # computed when a fold's degradation family is the trend
    trainable = [j for j, tr in enumerate(trajs) if _can_train(tr)]
    fronts: dict = {}

    def fronts_of(js):
        todo = [j for j in js if j not in fronts]
        if todo:  # key fold_in(k_sr, position among the trainable), as one batch of them would draw
            for j in todo:
                pos = trainable.index(j)
                fronts[j] = _sr_fronts([trajs[j]], jax.random.fold_in(k_sr, pos), config, fold=False)[0]
        return [fronts[j] for j in js]
    units, skipped = [], []
    for i, tr in enumerate(trajs):
        if not math.isfinite(float(tr.t_detect_fh)):
            skipped.append((int(tr.unit), "never detected"))
            continue
        if not np.any(np.asarray(tr.t_fh) >= float(tr.t_detect_fh)):
            skipped.append((int(tr.unit), "no point after detection"))
            continue
        others = [j for j in trainable if j != i]
        if len(others) < max(2, config.min_train):
            untrained = sorted(int(trajs[j].unit) for j in range(len(trajs)) if j != i and j not in trainable)
            skipped.append((int(tr.unit), f"{len(others)} trainable other trajectories (units {untrained} have "
                                          f"fewer than 3 points between detection, else onset, and end of life)"))
            continue
        train = [trajs[j] for j in others]
        zone = hazard_zone(train, config)
        family, _ = degradation_family(train, zone, config)
        units.append(prognose_unit(tr, train, jax.random.fold_in(k_units, i), config,
                                   fronts=fronts_of(others) if family == "trend" else None))
    return CaseResult(units=units, skipped=skipped, aggregate=_aggregate(units, config), variants=config.variants())


def _aggregate(units, config: PrognosisConfig) -> dict:
    scored = [u for u in units if u.metrics]
    agg = {"n_units": len(scored)}
    if not scored:
        return agg
    for name in ("ph_fh", "ra_mean", "cra", "rmse_fh", "coverage"):
        agg[name] = float(np.mean([u.metrics[name] for u in scored]))
    al = np.array([u.metrics["alpha_lambda"] for u in scored], float)
    agg["alpha_lambda"] = {f"{lam:g}": float(np.nanmean(al[:, j])) for j, lam in enumerate(config.lambdas)}
    return agg
