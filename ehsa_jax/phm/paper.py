r"""The paper's prognosis chain as one prognoser (paper §11.1, §11.3): symbolic regression, RLS, particle filter.

`PaperChain` (`ehsa_jax.phm.stages.AbstractPrognoser`) learns from the training lives of a fault
case (other aircraft, run to failure) and predicts a detected unit from its own points:

1. **Alignment.** Every life is put on the time since its reference instant, $\tau = t - t_{ref}$
   [FH]: its detection (its true onset when a training life was never detected). Aligning on
   detection puts the units at about the same feature level at τ = 0, which is what the shared
   degradation model has to describe from there on. ``alignment = "end_of_life"`` puts the
   training lives instead on one end-of-life axis (`ehsa_jax.phm.lives.eol_aligned`: every life
   ends at τ = L) and gives the predicted unit a time shift δ, its place on that axis at detection,
   tuned by the RLS with the rest of θ: $y = g(\tau + \delta; \theta)$ with no vertical offset.
   Where the units run down one path and differ mostly in where a noisy detector caught them, as
   a crack under the Paris law, the expression is then not anchored at each unit's detection;
   where their rates differ, their paths fan out on that axis and the detection axis does better
   (docs/design.md, "The PHM system", has the measured comparison).
2. **Degradation model.** Symbolic regression (`ehsa_jax.phm.degradation.symbolic_regression`)
   of y(τ) on each training life alone, over $0 \le \tau \le t_{EoL} - t_{ref}$ (at most
   ``sr_max_points`` points, evenly subsampled); the union of their Pareto fronts is refitted on
   every training life and PySR's "best" rule on the summed per-life error picks one expression
   g(τ; θ) (`ehsa_jax.phm.trend.select_structure`). Its constants fitted per training life give
   the prior of θ: their mean θ̄ and standard deviation s (at least ``rls_prior_rel`` |θ̄|).
3. **Hazard zone** (`ehsa_jax.phm.lives.hazard_zone`) from the training lives.
4. **Online tuning.** The windowed RLS (`ehsa_jax.phm.rls.WindowedRLS`, window
   ``rls_window``, forgetting ``rls_forgetting``) tunes θ on the unit's own points after its
   detection, one point at a time, from the prior $\mathcal N(\bar\theta, \mathrm{diag}\, s^2)$; an
   additive offset is appended to θ when the expression has none.
5. **Filtering.** A SIR particle filter on the fault indicator x starts at the unit's detection
   with $x_0 \sim \mathcal N(y_0, \sigma_y^2)$ and, from point k−1 to k, moves the particles by the
   increment of the trend at the RLS estimate θ_k:
   $x_k = x_{k-1} + g(\tau_k; \theta_k) - g(\tau_{k-1}; \theta_k) + \sigma_x \sqrt{\Delta\tau}\, e$.
6. **Prediction** at each point after detection: each particle gets its own parameters
   $\theta^{(i)} = \theta_k + \kappa\, C_k^{1/2} e^{(i)}$ with $C_k = \sigma_y^2 R_k^{-1}$ the RLS
   covariance (κ = ``param_scale``), and is propagated with θ frozen to the hazard zone
   (`ehsa_jax.prognosis.predict_rul`, eq. 7).

Where the training lives grow mostly by jumps (``degradation``, `degradation_family`), steps 2
and 4–6 use the compound-Poisson model instead (`ehsa_jax.prognosis.jumps`): a jump rate and jump
sizes from the training lives, the rate's Gamma posterior updated by the unit's own jumps, the
filter on the jump-diffusion, and each predicted particle with its own rate.

A prediction at point k uses the unit's points up to k only (every random draw of row k comes
from ``fold_in(key, k)``, so predictions made with fewer points are the same). Measurement noise
σ_y, when not given, is estimated from the training lives' second differences
(`ehsa_jax.phm.lives.noise_std`). `prognose_case` evaluates the chain on a set of lives, each
detected one predicted from the others.

Times are flight hours [FH]; the feature is in its own unit [f], baseline removed and oriented
to increase with the fault.
"""

from __future__ import annotations

import hashlib
import math
from typing import ClassVar, NamedTuple, Optional, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import PRNGKeyArray

from ..prognosis import jumps as JP
from ..prognosis.models import ExpressionDegradation, JumpDiffusionDegradation
from ..prognosis.noise import default_float
from ..prognosis.particle_filter import SIRParticleFilter
from ..prognosis.resampling import get_resampler
from ..prognosis.rul import HazardZone
from ..shapes import bucket
from . import degradation as DG
from . import paper_kernels as K
from .forecast import CaseResult, MetricConfig, RULForecast, aggregate, score_forecast
from .lives import (Trajectory, UnitStream, aligned, can_train, check_trajectory, eol_aligned, hazard_zone, noise_std,
                    reference_time, stream_of)
from .stages import AbstractPrognoser
from .trend import Structure, TreeTrend, has_offset, select_structure, sr_fronts

__all__ = ["PrognosisConfig", "PaperChain", "PaperChainFit", "degradation_family", "prognose_case", "prognose_unit",
           "DEGRADATION_FAMILIES", "ALIGNMENTS"]

DEGRADATION_FAMILIES = ("auto", "trend", "jump")
ALIGNMENTS = ("detection", "end_of_life")


def _field(default, doc):
    # doc: the field's meaning, kept beside the default for the reader
    return eqx.field(static=True, default=default)


class PrognosisConfig(eqx.Module):
    """Settings of `PaperChain` (all static; defaults in brackets; see the module docstring).

    Particle filter: ``n_particles`` [500], ``resampling`` ["systematic"], ``ess_threshold`` [0.5];
    ``process_noise`` [0.3]: σ_x as a fraction of σ_y per √(sampling interval) [-];
    ``measurement_noise``: σ_y [f], ``None`` [default] to estimate it from the training lives.

    Symbolic regression: ``sr_max_size`` [5], ``sr_max_core_size`` [4] (nodes), ``sr_n_restarts`` [3],
    ``sr_n_iter`` [40], ``sr_max_points`` [400] (per training life, evenly subsampled).

    RLS: ``rls_window`` [40 points], ``rls_forgetting`` [0.99], ``rls_prior_rel`` [0.25] (floor of
    the prior std as a fraction of |θ|); ``param_scale`` [1.0]: κ, scale of the RLS covariance in the
    prediction's parameter draws (0: the RLS estimate only).

    Prediction: ``horizon_factor`` [3.0]: the horizon is this times the longest training life
    after the reference instant [-]; ``pred_dt``: step [FH], ``None`` [default] for the training
    lives' median sampling interval over ``pred_substeps`` [4]; ``max_pred_steps`` [4096].

    Hazard zone: ``fail_window`` [10 points] used to read the feature at failure;
    ``hazard_quantiles`` [(0.25, 0.75)]: the zone's half-width is half their distance.

    ``min_train`` [2]: fewest training lives.

    Degradation family: ``degradation`` ["auto"]: "trend" (steps 2 and 4–6 of the module
    docstring), "jump" (the compound-Poisson model) or "auto": "jump" when the training lives'
    jumps carry at least ``jump_share`` [0.5] of their rise. A jump is an increment above
    ``jump_sigma`` [6] times its noise and above ``jump_min_frac`` [0.1] of the feature at failure
    (`ehsa_jax.prognosis.jumps`). ``alignment`` ["detection"] or "end_of_life" (step 1).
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
    sr_max_points: int = _field(400, "SR points per training life")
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
    min_train: int = _field(2, "fewest training lives")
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
        need("degradation", self.degradation in DEGRADATION_FAMILIES, f"one of {DEGRADATION_FAMILIES}")
        need("alignment", self.alignment in ALIGNMENTS, f"one of {ALIGNMENTS}")
        need("jump_sigma", fin(self.jump_sigma) and self.jump_sigma > 0.0, "finite and > 0")
        need("jump_min_frac", fin(self.jump_min_frac) and self.jump_min_frac >= 0.0, "finite and >= 0")
        need("jump_share", fin(self.jump_share) and 0.0 <= self.jump_share <= 1.0, "in [0, 1]")
        try:
            get_resampler(self.resampling)
        except Exception as exc:
            raise ValueError(f"PrognosisConfig: resampling: {exc}") from None


def degradation_family(train: Sequence[Trajectory], zone: HazardZone, config: PrognosisConfig = PrognosisConfig()):
    r"""The degradation family for these training lives, ``("trend" | "jump", stats)``.

    ``stats`` is the `ehsa_jax.prognosis.jumps.JumpStatistics` of the training lives (aligned on
    their reference instants, to their ends of life; the noise model from their whole series),
    computed for "auto" and "jump" (``None`` for "trend"); "auto" picks "jump" when the jumps carry
    at least ``config.jump_share`` of the rise.
    """
    if config.degradation == "trend":
        return "trend", None
    fail = 0.5 * (float(zone.lower) + float(zone.upper))
    noise = JP.noise_model([(tr.t_fh, tr.y) for tr in train])
    al = [aligned(tr) for tr in train]
    gaps = [float(tr.t_eol_fh) - reference_time(tr) - (float(tau[-1]) if tau.size else 0.0)
            for tr, (tau, _) in zip(train, al)]
    stats = JP.jump_statistics(al, fail, noise=noise, jump_sigma=config.jump_sigma,
                               jump_min_frac=config.jump_min_frac, eol_gap=gaps)
    if config.degradation == "jump" or stats.jump_share >= config.jump_share:
        return "jump", stats
    return "trend", stats


class PaperChainFit(NamedTuple):
    """What `PaperChain.fit` learns: the hazard zone, the family, the prediction grid and, for the
    trend, the expression with its prior (for the jumps, their statistics)."""

    zone: HazardZone
    family: str
    jstats: Optional[JP.JumpStatistics]
    spacing: float  # the training lives' median sampling interval [FH]
    dt: float  # prediction step [FH]
    n_steps: int  # prediction horizon in steps
    structure: Optional[Structure] = None
    sigma_y: float = float("nan")
    theta_prior: Optional[np.ndarray] = None  # θ̄ (and the mean shift δ for the end-of-life axis)
    std_prior: Optional[np.ndarray] = None


_FRONTS: dict = {}


def _fronts_of(tr: Trajectory, key, config: PrognosisConfig):
    """The symbolic regression of one training life, memoised by its content, key and settings:
    the same life trains several folds of an evaluation, and the regression is the chain's most
    costly step."""
    h = hashlib.sha256()
    for a in (np.asarray(tr.t_fh, np.float64), np.asarray(tr.y, np.float64)):
        h.update(a.tobytes())
    h.update(repr((float(tr.t_detect_fh), float(tr.t_eol_fh), float(tr.t_onset_fh), config.sr_max_size,
                   config.sr_max_core_size, config.sr_n_restarts, config.sr_n_iter, config.sr_max_points)).encode())
    h.update(np.asarray(jax.random.key_data(key)).tobytes())
    k = h.hexdigest()
    if k not in _FRONTS:
        _FRONTS[k] = sr_fronts([tr], key, config, fold=False)[0]
    return _FRONTS[k]


class PaperChain(AbstractPrognoser):
    """The paper's chain (module doc): ``config`` its `PrognosisConfig`."""

    config: PrognosisConfig = PrognosisConfig()
    name: ClassVar[str] = "paper"
    settings_key: ClassVar[str] = "prognosis"

    @classmethod
    def from_settings(cls, mode: str, settings: dict, constants=None) -> "PaperChain":
        """The chain of one fault case from its ``[phm.prognosis.<mode>]`` settings (the law's
        ``constants`` are not read: the chain learns its trend from the data alone)."""
        del mode, constants
        return cls(PrognosisConfig(**settings))

    def fit(self, key: PRNGKeyArray, lives: Sequence[Trajectory]) -> PaperChainFit:
        """Hazard zone, family and (trend) expression and prior from the training ``lives`` that
        hold at least 3 points between their reference instant and their end of life; each life's
        symbolic regression draws from ``fold_in(key, its unit)``.

        **Raises:** ``ValueError`` naming the field for bad lives, or fewer than ``config.min_train``
        (and never fewer than 2) lives that can train.
        """
        c = self.config
        train = list(lives)
        for i, tr in enumerate(train):
            check_trajectory(tr, i, as_training=True)
        # a life detected too late to show its trend (< 3 points before its end) trains nothing
        train = [tr for tr in train if can_train(tr)]
        need = max(2, c.min_train)
        if len(train) < need:
            raise ValueError(f"PaperChain.fit: lives must hold at least {need} trajectories with 3 points between "
                             f"their detection (else onset) and their end of life, got {len(train)} of {len(lives)}")
        k_sr, k_sel = jax.random.split(key)
        zone = hazard_zone(train, fail_window=c.fail_window, quantiles=c.hazard_quantiles, min_train=c.min_train)
        family, jstats = degradation_family(train, zone, c)
        spacing = float(np.median(np.concatenate([np.diff(np.asarray(tr.t_fh, float)) for tr in train])))
        dt = float(c.pred_dt) if c.pred_dt is not None else spacing / c.pred_substeps
        life = max(float(tr.t_eol_fh) - reference_time(tr) for tr in train)
        n_steps = int(math.ceil(c.horizon_factor * life / dt))
        # a power of two: the jitted kernels compile once per shape, and units differ in their horizons
        n_steps = min(c.max_pred_steps, bucket(n_steps, 64))
        fit = PaperChainFit(zone=zone, family=family, jstats=jstats, spacing=spacing, dt=dt, n_steps=n_steps)
        if family == "jump":
            return fit
        fronts = [_fronts_of(tr, jax.random.fold_in(k_sr, int(tr.unit)), c) for tr in train]
        st = select_structure(fronts, train, k_sel, c.sr_n_iter, c.sr_n_restarts, alignment=c.alignment)
        sigma_y = c.measurement_noise if c.measurement_noise is not None else noise_std(train)
        th = st.consts.mean(axis=0)
        spread = st.consts.std(axis=0, ddof=1) if st.consts.shape[0] > 1 else np.zeros_like(th)
        std = np.maximum(spread, c.rls_prior_rel * np.abs(th))
        if c.alignment == "end_of_life":
            # the unit's place on the common axis at its detection, δ = L − (its life after detection):
            # the training units' own places, their spread at least rls_prior_rel of the mean life
            _, L, lf = eol_aligned(train)
            d_j = L - lf
            d_std = float(np.std(d_j, ddof=1)) if d_j.size > 1 else 0.0
            th = np.append(th, float(np.mean(d_j)))
            std = np.append(std, max(d_std, c.rls_prior_rel * float(np.mean(lf))))
        return fit._replace(structure=st, sigma_y=max(float(sigma_y), 1e-12), theta_prior=th, std_prior=std)

    def predict(self, key: PRNGKeyArray, fitted: PaperChainFit, stream: UnitStream) -> RULForecast:
        """Steps 4–6 of the module docstring on the unit's points from its detection on.

        **Raises:** ``ValueError`` for an undetected unit or one with no point after detection.
        """
        t_det = float(stream.t_detect_fh)
        if not math.isfinite(t_det):
            raise ValueError(f"PaperChain.predict: unit {stream.unit} has t_detect_fh = {t_det}; only a detected unit "
                             "is predicted")
        t_u = np.asarray(stream.t_fh, float)
        y_u = np.asarray(stream.y, float)
        rows = np.flatnonzero(t_u >= t_det)
        if rows.size == 0:
            raise ValueError(f"PaperChain.predict: unit {stream.unit} has no point at or after its detection "
                             f"t_detect_fh = {t_det}")
        k_pf, k_pred = jax.random.split(key)
        f = fitted
        tau, yk = K.padded_rows(t_u[rows] - t_det, y_u[rows], f.spacing)
        hz = HazardZone(f.zone.lower, f.zone.upper, dtype=default_float())
        if f.family == "jump":
            out = self._jumps(f, tau, yk, rows.size, hz, k_pf, k_pred)
        else:
            out = self._trend(f, tau, yk, rows.size, hz, k_pf, k_pred)
        n = rows.size
        description, sigma_y, theta, x_mean, pred = out
        samples, weights, mean, median, lower, upper, censored = (a[:n] for a in pred)
        return RULForecast(unit=int(stream.unit), t_detect=t_det, description=f"{f.family}: {description}",
                           times=t_u[rows], y=yk[:n], x_mean=np.asarray(x_mean, float)[:n], samples=samples,
                           weights=weights, mean=mean, median=median, lower=lower, upper=upper, censored=censored,
                           theta=theta[:n], hazard=(float(f.zone.lower), float(f.zone.upper)), sigma_y=float(sigma_y))

    def _trend(self, f: PaperChainFit, tau, yk, n_valid, hz, k_pf, k_pred):
        """Steps 4–6 with the symbolic-regression trend."""
        c, st, sigma_y = self.config, f.structure, f.sigma_y
        dtype = default_float()
        eol = c.alignment == "end_of_life"
        offset = not eol and not has_offset(st.tree)
        g = TreeTrend(st.tree, st.t_scale, offset=False, shift=eol)
        gf = TreeTrend(st.tree, st.t_scale, offset=offset, shift=eol)
        th_sr, std_sr = f.theta_prior, f.std_prior
        p = th_sr.size
        if offset:
            th0 = np.append(th_sr, yk[0] - float(g(jnp.asarray(0.0, dtype), jnp.asarray(th_sr, dtype))))
            std0 = np.append(std_sr, 3.0 * sigma_y + c.rls_prior_rel * abs(th0[-1]))
        else:
            th0, std0 = th_sr, std_sr
        std0 = np.maximum(std0, 1e-6 * (1.0 + np.abs(th0)))
        # the RLS cost is an unweighted sum of squares: a prior of covariance P_0 enters as σ_y² P_0^{-1}
        rls = DG.WindowedRLS(gf, jnp.asarray(th0, dtype), jnp.asarray((std0 / sigma_y) ** 2, dtype), window=c.rls_window,
                             forgetting=c.rls_forgetting)
        theta, info = K.rls_scan(rls, jnp.asarray(tau, dtype), jnp.asarray(yk, dtype))
        theta = K.usable_thetas(g, tau, np.asarray(theta, float), th0)
        theta = K.hold_last(theta, n_valid)
        chol = K.hold_last(K.sqrt_cov(np.asarray(info, float), sigma_y, p, c.param_scale), n_valid)
        sigma_x = c.process_noise * sigma_y / math.sqrt(f.spacing)
        model = ExpressionDegradation(g, x0_mean=float(yk[0]), x0_std=sigma_y, theta_mean=th_sr, theta_std=0.0,
                                      sigma_x=sigma_x, sigma_theta=0.0, sigma_y=sigma_y, param_walk=False, dtype=dtype)
        pf = SIRParticleFilter(model, c.n_particles, resampling=c.resampling, ess_threshold=c.ess_threshold)
        th_tr = jnp.asarray(theta[:, :p], dtype)
        states, x_mean = K.filter_scan(pf, k_pf, jnp.asarray(tau, dtype), jnp.asarray(yk, dtype), th_tr,
                                       jnp.asarray(n_valid))
        pred = tuple(np.asarray(a, float) for a in K.predict_rows(model, k_pred, states, th_tr, jnp.asarray(chol, dtype),
                                                                  hz, f.dt, f.n_steps))
        nc = DG.n_constants(st.tree)
        t_name = f"((t + {th_sr[nc]:.4g})/{st.t_scale:.6g})" if eol else f"(t/{st.t_scale:.6g})"
        return DG.tree_to_string(st.tree, th_sr[:nc], t_name=t_name), sigma_y, theta, x_mean, pred

    def _jumps(self, f: PaperChainFit, tau, yk, n_valid, hz, k_pf, k_pred):
        r"""Steps 4–6 with the compound-Poisson model (`ehsa_jax.prognosis.models.JumpDiffusionDegradation`).

        The training lives give the drift, the diffusion, the noise model, the jump rate's Gamma
        prior and the jump sizes; the unit's own jumps up to each point update the rate's posterior
        $(a_k, b_k)$ and the size pool (`ehsa_jax.prognosis.jumps.unit_jump_parameters`). The filter
        tracks x with every particle at the posterior-mean rate $a_k / b_k$; the prediction at point k
        draws each particle's own rate $\lambda^{(i)} \sim \Gamma(a_k, b_k)$ and propagates the
        jump-diffusion to the hazard zone. The rows of ``theta`` are $[a_k/b_k, m_k, s_k]$.
        """
        c, stats = self.config, f.jstats
        dtype = default_float()
        fail = 0.5 * (float(f.zone.lower) + float(f.zone.upper))
        a, b, m, s = JP.unit_jump_parameters(stats, tau, yk, fail, jump_sigma=c.jump_sigma, jump_min_frac=c.jump_min_frac)
        a, b, m, s = (K.hold_last(v, n_valid) for v in (a, b, m, s))
        theta = np.stack([a / b, m, s], axis=1)
        model = JumpDiffusionDegradation(
            x0_mean=float(yk[0]), x0_std=stats.sigma_y + stats.sigma_y_rel * abs(float(yk[0])), drift=stats.drift,
            sigma_x=stats.sigma_x, rate_mean=float(theta[0, 0]), log_size_mean=float(m[0]), log_size_std=float(s[0]),
            sigma_y=stats.sigma_y, sigma_y_rel=stats.sigma_y_rel, dtype=dtype)
        pf = SIRParticleFilter(model, c.n_particles, resampling=c.resampling, ess_threshold=c.ess_threshold)
        th = jnp.asarray(theta, dtype)
        states, x_mean = K.filter_scan(pf, k_pf, jnp.asarray(tau, dtype), jnp.asarray(yk, dtype), th, jnp.asarray(n_valid))
        pred = tuple(np.asarray(v, float) for v in K.predict_rows_jump(
            model, k_pred, states, th, jnp.asarray(a, dtype), jnp.asarray(b, dtype), hz, f.dt, f.n_steps))
        rate = stats.n_jumps / max(stats.exposure_fh, 1e-300)
        description = (f"{stats.n_jumps} jumps in {stats.exposure_fh:.0f} FH (rate {1000.0 * rate:.3g} per 1000 FH), "
                       f"size lognormal(m={m[0]:.3g}, s={s[0]:.3g}), drift {stats.drift:.3g}/FH, "
                       f"noise {stats.sigma_y:.3g} + {stats.sigma_y_rel:.3g}|x|")
        return description, stats.sigma_y, theta, x_mean, pred


def prognose_unit(unit: Trajectory, train: Sequence[Trajectory], key: PRNGKeyArray,
                  config: PrognosisConfig = PrognosisConfig(), metrics: MetricConfig = MetricConfig()):
    """One detected unit predicted by `PaperChain` from ``train`` (other lives) and scored against
    its own truth; only its `ehsa_jax.phm.lives.UnitStream` reaches the prediction.

    **Returns:** `ehsa_jax.phm.forecast.UnitPrognosis`.
    """
    check_trajectory(unit, 0, as_training=False)
    chain = PaperChain(config)
    k_fit, k_pred = jax.random.split(key)
    fc = chain.predict(k_pred, chain.fit(k_fit, train), stream_of(unit))
    return score_forecast(fc, float(unit.t_eol_fh), metrics)


def prognose_case(trajs: Sequence[Trajectory], key: PRNGKeyArray, config: PrognosisConfig = PrognosisConfig(),
                  metrics: MetricConfig = MetricConfig(), prognoser: AbstractPrognoser | None = None) -> CaseResult:
    r"""Every detected life of a case predicted from all the *other* lives that can train, and scored.

    ``prognoser``: any `ehsa_jax.phm.stages.AbstractPrognoser` (default `PaperChain` of ``config``).
    Lives never detected only train the others and are listed in ``skipped``, with those that have
    no point after detection and those left with fewer than ``config.min_train`` (at least 2)
    trainable others (a life with fewer than 3 points between its reference instant and its end
    of life cannot train the trend). Unit i draws from ``fold_in(key, i)`` (its index in ``trajs``).

    **Raises:** ``ValueError`` naming the field for bad lives or fewer than ``config.min_train + 1``
    (at least 3) lives.
    """
    trajs = list(trajs)
    chain = PaperChain(config) if prognoser is None else prognoser
    need = max(2, config.min_train) + 1
    if len(trajs) < need:
        raise ValueError(f"prognose_case: trajs must hold at least {need} trajectories (each unit is predicted from "
                         f"at least {need - 1} others), got {len(trajs)}")
    for i, tr in enumerate(trajs):
        check_trajectory(tr, i, as_training=True)
    trainable = [j for j, tr in enumerate(trajs) if can_train(tr)]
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
        k_fit, k_pred = jax.random.split(jax.random.fold_in(key, i))
        fitted = chain.fit(k_fit, [trajs[j] for j in others])
        fc = chain.predict(k_pred, fitted, stream_of(tr))
        units.append(score_forecast(fc, float(tr.t_eol_fh), metrics))
    return CaseResult(units=units, skipped=skipped, aggregate=aggregate(units, metrics), variants=metrics.variants())
