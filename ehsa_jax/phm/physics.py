r"""A physics-informed prognoser: a particle filter on the fault size and the unit's own law constant.

`PhysicsPrognoser` (`ehsa_jax.phm.stages.AbstractPrognoser`) propagates the fault of a unit by its
law, flight by flight, driven by that flight's on-board usage (`ehsa_jax.phm.usage_laws`: in the
size s [% of the unit's critical], $s_{f+1} = s_f + \theta\, r_f(s_f)\, e^{\sigma_q \epsilon_f - \sigma_q^2/2}$).
A particle is $(s, \log\theta)$. From the training lives (other aircraft, truth allowed) it learns:

- **the unit constant's prior**: each training life's own $\hat\theta_j = \Delta s_j / \sum_f r_f(s_f)$
  over its faulty flights (true sizes, interpolated between its checked flights, and its own
  on-board usage), then $\log\theta \sim \mathcal N(\bar\mu, \max(s_\mu, \sigma_{min})^2)$ with
  $\sigma_{min}$ = ``theta_spread_floor`` (two lives estimate a spread poorly);
- **the model error** σ_q: the scatter of the true growth between consecutive checked flights
  around $\hat\theta_j \sum r_f$ (the on-board usage is not the law's usage), per flight;
- **the measurement model** $y = g\, h(s) + e$: h a least-squares polynomial of degree ``h_degree``
  in s through the origin over the training lives' faulty points (their indicator against their
  true size), e of robust standard deviation σ_y from its residuals; with ``measurement_gain``, g
  the unit's own gain of its indicator on its fault (a unit's load, stiffness or magnet sets how far
  its indicator moves per % of its critical size), each training life's least-squares gain giving
  the spread of $\log g \sim \mathcal N(0, \max(s_g, \sigma_{g,min})^2)$ (``gain_spread_floor``
  σ_{g,min}); without it g = 1;
- **the size at detection**: $\log s_0 \sim \mathcal N$ of the training lives' sizes at their
  detections.

For the unit it predicts, the filter starts at its detection with that prior, moves every particle
through each of the unit's flights with that flight's rate, weighs it by each point (SIR,
systematic resampling below an effective sample size of N/2, with Liu–West shrinkage of log θ and
log g, a = ``shrinkage``), and at every point predicts: ``n_predict`` particles drawn by weight, each flown on
through future flights whose usage and air time are drawn from the unit's *own past flights*
(uniformly, with replacement: the usage uncertainty), to the failure size $100\,\phi$ (φ the mode's
failure fraction of its critical size); RUL = the air time to the end of the failing flight,
censored at ``horizon_factor`` times the longest training life. The RUL distribution thus carries
the size's and the constant's posterior, the model error and the usage to come. A prediction at a
point reads the unit's points and flights before it only.

The usage is the aircraft's (`ehsa_jax.faults.onboard`, checked measurable), never the simulator's
truth. Settings and what they were chosen on: docs/design.md, "The PHM system".
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping, NamedTuple, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import PRNGKeyArray

from ..faults import registry
from ..faults.config import default_constants
from ..prognosis.noise import default_float
from ..prognosis.resampling import systematic
from ..shapes import bucket
from .forecast import RULForecast
from .lives import Trajectory, UnitStream, check_trajectory
from .stages import AbstractPrognoser
from .usage_laws import RateTable, law_constants, rate_table

__all__ = ["PhysicsConfig", "PhysicsPrognoser", "PhysicsFit"]


class PhysicsConfig(eqx.Module):
    """Settings of `PhysicsPrognoser` (static; defaults in brackets; module doc).

    ``n_particles`` [2000] (filter), ``n_predict`` [500] (particles flown to failure per point);
    ``theta_spread_floor`` [0.3] (σ_min of log θ); ``measurement_gain`` [False]: the unit's own
    gain g of its indicator as a particle parameter (False: g = 1), ``gain_spread_floor`` [0.05]
    (σ_{g,min} of its log); ``q_floor`` [0.05], ``q_cap`` [2.0] (bounds of
    σ_q per flight); ``h_degree`` [2]; ``shrinkage`` [0.98] (Liu–West a); ``horizon_factor`` [3.0];
    ``min_train`` [2].
    """

    n_particles: int = eqx.field(static=True, default=2000)
    n_predict: int = eqx.field(static=True, default=500)
    theta_spread_floor: float = eqx.field(static=True, default=0.3)
    measurement_gain: bool = eqx.field(static=True, default=False)
    gain_spread_floor: float = eqx.field(static=True, default=0.05)
    q_floor: float = eqx.field(static=True, default=0.05)
    q_cap: float = eqx.field(static=True, default=2.0)
    h_degree: int = eqx.field(static=True, default=2)
    shrinkage: float = eqx.field(static=True, default=0.98)
    horizon_factor: float = eqx.field(static=True, default=3.0)
    min_train: int = eqx.field(static=True, default=2)

    def __check_init__(self):
        def need(name, ok, rule):
            if not ok:
                raise ValueError(f"PhysicsConfig: {name} must be {rule}, got {getattr(self, name)!r}")

        for name in ("n_particles", "n_predict", "h_degree", "min_train"):
            v = getattr(self, name)
            need(name, isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer >= 1")
        fin = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        need("theta_spread_floor", fin(self.theta_spread_floor) and self.theta_spread_floor >= 0.0, "finite and >= 0")
        need("gain_spread_floor", fin(self.gain_spread_floor) and self.gain_spread_floor >= 0.0, "finite and >= 0")
        need("q_floor", fin(self.q_floor) and self.q_floor >= 0.0, "finite and >= 0")
        need("q_cap", fin(self.q_cap) and self.q_cap >= self.q_floor, "finite and >= q_floor")
        need("shrinkage", fin(self.shrinkage) and 0.0 < self.shrinkage <= 1.0, "in (0, 1]")
        need("horizon_factor", fin(self.horizon_factor) and self.horizon_factor >= 1.0, "finite and >= 1")


class PhysicsFit(NamedTuple):
    """What `PhysicsPrognoser.fit` learns (module doc): ``log_theta`` (mean, std), ``log_s0`` (mean,
    std), ``sigma_q`` [-], ``h`` polynomial coefficients (highest power first, no constant),
    ``log_gain_sd`` [-] and ``sigma_y`` [f], ``fail_pct`` [%], ``horizon_fh`` [FH], ``thetas`` the
    training lives' own."""

    log_theta: tuple
    log_s0: tuple
    sigma_q: float
    h: np.ndarray
    log_gain_sd: float
    sigma_y: float
    fail_pct: float
    horizon_fh: float
    thetas: np.ndarray


def _sizes_per_flight(tr: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """``(flight indices (F,), true size (F,) [%])`` of a training life over its log's flights up to its
    last point, the sizes interpolated between its checked flights."""
    fl = tr.flights.flight
    keep = fl <= tr.flight[-1]
    return fl[keep], np.interp(fl[keep], tr.flight, np.asarray(tr.size_pct, float))


def _theta_of_life(tr: Trajectory, rt: RateTable) -> tuple[float, list]:
    """A training life's own θ and the log-ratios of its blocks (growth between checked flights over θ Σ r)."""
    flights, s = _sizes_per_flight(tr)
    pos = np.searchsorted(tr.flights.flight, flights)
    r = np.asarray(rt.rate(jnp.asarray(s), jnp.asarray(pos)))
    faulty = s > 0
    if faulty.sum() < 3:
        return float("nan"), []
    i0, i1 = np.flatnonzero(faulty)[[0, -1]]
    denom = float(np.sum(r[i0:i1]))
    theta = (s[i1] - s[i0]) / denom if denom > 0 else float("nan")
    blocks = []
    pts = [int(np.searchsorted(flights, f)) for f in tr.flight if f in set(flights[faulty].tolist())]
    for a, b in zip(pts[:-1], pts[1:]):
        ds, rr = s[b] - s[a], float(np.sum(r[a:b]))
        if ds > 0 and rr > 0 and b > a:
            blocks.append((math.log(ds / (theta * rr)), b - a))
    return float(theta), blocks


class PhysicsPrognoser(AbstractPrognoser):
    """The physics-informed prognoser of one fault ``mode`` (module doc): ``constants`` the fleet's
    law constants (the campaign's ``[faults.<mode>]`` constants; the mode's defaults if empty),
    ``config`` its `PhysicsConfig`."""

    mode: str = eqx.field(static=True, default="crack")
    constants: tuple = eqx.field(static=True, default=())
    config: PhysicsConfig = PhysicsConfig()
    name: ClassVar[str] = "physics"
    settings_key: ClassVar[str] = "physics"

    def __check_init__(self):
        covered = tuple(m.name for m in registry.modes() if m.law_constants is not None)
        if self.mode not in covered:
            raise ValueError(f"PhysicsPrognoser: mode must be one of {covered}, got {self.mode!r}")

    @classmethod
    def from_settings(cls, mode: str, settings: dict, constants: Mapping[str, float] | None = None) -> "PhysicsPrognoser":
        """The prognoser of one fault case from its ``[phm.physics.<mode>]`` settings (`PhysicsConfig`
        fields) and the campaign's law ``constants`` of the mode."""
        allowed = {f for f in PhysicsConfig.__dataclass_fields__}
        unknown = sorted(set(settings) - allowed)
        if unknown:
            raise ValueError(f"unknown key(s) {unknown}; allowed: {sorted(allowed)}")
        c = default_constants(mode) if constants is None else dict(constants)
        return cls(mode=mode, constants=tuple(sorted(c.items())), config=PhysicsConfig(**settings))

    def _constants(self) -> dict:
        return dict(self.constants) if self.constants else default_constants(self.mode)

    def fit(self, key: PRNGKeyArray, lives: Sequence[Trajectory]) -> PhysicsFit:
        """The prior of θ, σ_q, the measurement model and the size at detection from training lives
        (module doc); deterministic (``key`` is not used).

        **Raises:** ``ValueError`` for lives without a flight log, sizes or a detection, or fewer than
        ``config.min_train`` usable lives.
        """
        del key
        c, k = self.config, law_constants(self.mode, self._constants())
        lives = list(lives)
        thetas, blocks, s0, xs, ys, lengths = [], [], [], [], [], []
        for i, tr in enumerate(lives):
            check_trajectory(tr, i, as_training=True)
            if tr.flights is None or tr.size_pct is None or tr.flight is None:
                raise ValueError(f"PhysicsPrognoser.fit: lives[{i}] (unit {tr.unit}) needs its flight log, sizes "
                                 "and point flights")
            rt = rate_table(self.mode, tr.flights, self._constants())
            th, bl = _theta_of_life(tr, rt)
            if not (np.isfinite(th) and th > 0):
                continue
            thetas.append(th)
            blocks += bl
            size = np.asarray(tr.size_pct, float)
            td = float(tr.t_detect_fh)
            if math.isfinite(td):
                j = int(np.searchsorted(tr.t_fh, td))
                if j < size.size and size[j] > 0:
                    s0.append(size[j])
            faulty = size > 0
            xs.append(size[faulty])
            ys.append(np.asarray(tr.y, float)[faulty])
            lengths.append(float(tr.t_eol_fh) - (td if math.isfinite(td) else float(tr.t_onset_fh)))
        if len(thetas) < max(2, c.min_train):
            raise ValueError(f"PhysicsPrognoser.fit: {len(thetas)} training lives with a measurable growth, "
                             f"need at least {max(2, c.min_train)}")
        lt = np.log(thetas)
        spread = float(np.std(lt, ddof=1)) if lt.size > 1 else 0.0
        if blocks:
            lr = np.array([b[0] for b in blocks])
            n = np.array([b[1] for b in blocks], float)
            mad = 1.4826 * np.median(np.abs(lr - np.median(lr)))
            sigma_q = float(np.clip(mad * math.sqrt(np.mean(n)), c.q_floor, c.q_cap))
        else:
            sigma_q = c.q_floor
        x, y = np.concatenate(xs), np.concatenate(ys)

        def design(v):
            return np.stack([v ** p for p in range(c.h_degree, 0, -1)], axis=1)

        h, *_ = np.linalg.lstsq(design(x), y, rcond=None)
        gains = []
        for xj, yj in zip(xs, ys):
            hj = design(xj) @ h
            g = float(np.sum(hj * yj) / np.sum(hj * hj)) if np.sum(hj * hj) > 0 else float("nan")
            if np.isfinite(g) and g > 0:
                gains.append(g)
        lg = np.log(gains) if gains else np.zeros(1)
        gain_sd = max(float(np.std(lg, ddof=1)) if lg.size > 1 else 0.0, c.gain_spread_floor) if c.measurement_gain else 0.0
        if not c.measurement_gain:
            lg = np.zeros_like(lg)
        res = np.concatenate([yj - np.exp(lj) * (design(xj) @ h) for xj, yj, lj in zip(xs, ys, lg)]) if gains else \
            y - design(x) @ h
        sigma_y = float(max(1.4826 * np.median(np.abs(res - np.median(res))), 1e-12))
        ls0 = np.log(s0) if s0 else np.log([1.0])
        return PhysicsFit(log_theta=(float(lt.mean()), max(spread, c.theta_spread_floor)),
                          log_s0=(float(ls0.mean()), max(float(np.std(ls0, ddof=1)) if ls0.size > 1 else 0.0, 0.3)),
                          sigma_q=sigma_q, h=h, log_gain_sd=gain_sd, sigma_y=sigma_y, fail_pct=100.0 * k["fraction"],
                          horizon_fh=c.horizon_factor * max(lengths), thetas=np.asarray(thetas))

    def predict(self, key: PRNGKeyArray, fitted: PhysicsFit, stream: UnitStream) -> RULForecast:
        """The RUL at each of the unit's points from its detection on (module doc).

        **Raises:** ``ValueError`` for an undetected unit, one without a flight log or point flights,
        or without a point at or after its detection.
        """
        t_det = float(stream.t_detect_fh)
        if not math.isfinite(t_det):
            raise ValueError(f"PhysicsPrognoser.predict: unit {stream.unit} has t_detect_fh = {t_det}; only a "
                             "detected unit is predicted")
        if stream.flights is None or stream.flight is None:
            raise ValueError(f"PhysicsPrognoser.predict: unit {stream.unit} has no flight log")
        rows = np.flatnonzero(np.asarray(stream.t_fh) >= t_det)
        if rows.size == 0:
            raise ValueError(f"PhysicsPrognoser.predict: unit {stream.unit} has no point at or after its detection")
        log = stream.flights
        rt = rate_table(self.mode, log, self._constants())
        pos = np.searchsorted(log.flight, np.asarray(stream.flight)[rows])  # each row's flight in the log
        f = fitted
        dtype = default_float()
        # static sizes rounded up to powers of two: one compilation serves units of similar lengths
        span = int(pos[-1] - pos[0]) + 1
        n_fl = bucket(span, 64)
        n_rows = bucket(rows.size, 16)
        air = np.asarray(log.air_h, float)
        n_tab = bucket(int(pos[0]) + n_fl, 64)
        # the flights the kernels read: the filter's up to pos[0] + n_fl, the predictions' before their rows
        m = min(rt.table.shape[0], n_tab)
        table = np.zeros((n_tab, rt.table.shape[1]))
        table[:m] = rt.table[:m]
        air_p = np.zeros(n_tab)
        air_p[:m] = air[:m]
        is_point = np.zeros(n_fl, bool)
        y_at = np.zeros(n_fl)
        is_point[pos - pos[0]] = True
        y_at[pos - pos[0]] = np.asarray(stream.y, float)[rows]
        flight_pos = pos[0] + np.arange(n_fl)
        row_pos = np.concatenate([pos, np.full(n_rows - rows.size, pos[-1])])
        horizon = int(math.ceil(f.horizon_fh / max(float(np.median(air)), 1e-9)))
        fa = {k: jnp.asarray(v, dtype) for k, v in dict(log_theta=f.log_theta, log_s0=f.log_s0, sigma_q=f.sigma_q,
                                                          h=f.h, log_gain_sd=f.log_gain_sd, sigma_y=f.sigma_y,
                                                          fail_pct=f.fail_pct).items()}
        rtj = RateTable(jnp.asarray(rt.grid, dtype), jnp.asarray(table, dtype))
        k_f, k_p = jax.random.split(key)
        states = _filter(k_f, fa, self.config, rtj, jnp.asarray(flight_pos), jnp.asarray(is_point),
                         jnp.asarray(y_at, dtype), n_fl)
        point_state = jax.tree.map(lambda a: a[jnp.asarray(row_pos - pos[0])], states)
        rul, s_mean, th_mean, cens = (np.asarray(v, float)[: rows.size] for v in _predict(
            k_p, fa, self.config, rtj, jnp.asarray(air_p, dtype), point_state, jnp.asarray(row_pos),
            jnp.asarray(horizon, jnp.int32)))
        w = np.ones_like(rul)
        q = np.quantile(rul, [0.05, 0.5, 0.95], axis=1)
        hy = float(np.polyval(np.append(f.h, 0.0), f.fail_pct))
        desc = (f"{self.mode} law: theta ~ exp(N({f.log_theta[0]:.3g}, {f.log_theta[1]:.2g}^2)) from "
                f"{f.thetas.size} lives, sigma_q {f.sigma_q:.2g}/flight, fails at {f.fail_pct:g} % of critical")
        return RULForecast(unit=int(stream.unit), t_detect=t_det, description=desc, times=np.asarray(stream.t_fh)[rows],
                           y=np.asarray(stream.y, float)[rows], x_mean=np.polyval(np.append(f.h, 0.0), s_mean),
                           samples=rul, weights=w, mean=rul.mean(axis=1), median=q[1], lower=q[0], upper=q[2],
                           censored=cens, theta=np.stack([s_mean, th_mean], axis=1), hazard=(hy, hy),
                           sigma_y=float(f.sigma_y))


class _State(NamedTuple):
    s: jax.Array  # (N,) size [%]
    lt: jax.Array  # (N,) log θ
    lg: jax.Array  # (N,) log measurement gain
    lw: jax.Array  # (N,) log weights


def _grow(rt: RateTable, s, lt, rows, noise, sigma_q):
    r = rt.rate(s, rows)
    return s + jnp.exp(lt) * r * jnp.exp(sigma_q * noise - 0.5 * sigma_q**2)


@eqx.filter_jit
def _filter(key, f: dict, c: PhysicsConfig, rt: RateTable, flight_pos, is_point, y_at, n_fl: int):
    """The SIR filter over the unit's flights from its detection: the state after each point's update
    (before that flight's growth), one row per flight of the scan ``(n_fl, N)``."""
    n = c.n_particles
    dtype = y_at.dtype
    k0, k1, k2, key = jax.random.split(key, 4)
    s = jnp.exp(f["log_s0"][0] + f["log_s0"][1] * jax.random.normal(k0, (n,), dtype))
    lt = f["log_theta"][0] + f["log_theta"][1] * jax.random.normal(k1, (n,), dtype)
    lg = f["log_gain_sd"] * jax.random.normal(k2, (n,), dtype)
    st = _State(s, lt, lg, jnp.full((n,), -math.log(n), dtype))
    h = f["h"]
    a = c.shrinkage
    shrink_sd = math.sqrt(max(0.0, 1.0 - a * a))

    def body(st, inp):
        i, fp, pt, y = inp
        kk = jax.random.fold_in(key, i)
        k_res, k_jit, k_q = jax.random.split(kk, 3)
        pred = jnp.exp(st.lg) * jnp.polyval(jnp.concatenate([h, jnp.zeros((1,), dtype)]), st.s)
        lw = jnp.where(pt, st.lw - 0.5 * ((y - pred) / f["sigma_y"]) ** 2, st.lw)
        lw = lw - jax.scipy.special.logsumexp(lw)
        ess = 1.0 / jnp.sum(jnp.exp(2.0 * lw))

        def shrink(v, idx, w, k):
            # Liu-West: the resampled parameters pulled towards their mean, the lost spread put back as noise
            m = jnp.sum(w * v)
            sd = jnp.sqrt(jnp.maximum(jnp.sum(w * (v - m) ** 2), 0.0))
            return a * v[idx] + (1.0 - a) * m + shrink_sd * sd * jax.random.normal(k, (n,), dtype)

        def resample(_):
            w = jnp.exp(lw)
            idx = systematic(k_res, w)
            k_t, k_g = jax.random.split(k_jit)
            return st.s[idx], shrink(st.lt, idx, w, k_t), shrink(st.lg, idx, w, k_g), jnp.full((n,), -math.log(n), dtype)

        s1, lt1, lg1, lw1 = jax.lax.cond(pt & (ess < 0.5 * n), resample, lambda _: (st.s, st.lt, st.lg, lw), None)
        updated = _State(s1, lt1, lg1, lw1)
        grown = _grow(rt, s1, lt1, jnp.full((n,), fp), jax.random.normal(k_q, (n,), dtype), f["sigma_q"])
        return _State(grown, lt1, lg1, lw1), updated

    _, states = jax.lax.scan(body, st, (jnp.arange(n_fl), flight_pos, is_point, y_at))
    return states


@eqx.filter_jit
def _predict(key, f: dict, c: PhysicsConfig, rt: RateTable, air, states: _State, row_pos, horizon):
    """At each row: ``n_predict`` particles by weight, flown through at most ``horizon`` future flights
    drawn from the unit's flights before the row's, to the failure size (a while loop: it stops when
    every particle has failed): their RULs ``(R, n_predict)`` [FH], censored at the horizon's air
    time, and the posterior mean size [%] and log θ."""
    m = c.n_predict
    dtype = air.dtype

    def one(i, st, fp):
        kk = jax.random.fold_in(key, i)
        k_pick, k_use, k_q = jax.random.split(kk, 3)
        w = jnp.exp(st.lw - jax.scipy.special.logsumexp(st.lw))
        idx = systematic(k_pick, w, m)
        s, lt = st.s[idx], st.lt[idx]
        past = jnp.maximum(fp, 1)  # flights 0 .. fp-1 have flown and logged their usage

        def cond(carry):
            j, _, _, _, done = carry
            return (j < horizon) & ~jnp.all(done)

        def step(carry):
            j, s, t, rul, done = carry
            u = jax.random.randint(jax.random.fold_in(k_use, j), (m,), 0, past)
            noise = jax.random.normal(jax.random.fold_in(k_q, j), (m,), dtype)
            s = jnp.where(done, s, _grow(rt, s, lt, u, noise, f["sigma_q"]))
            t = t + jnp.where(done, 0.0, air[u])
            fail = (~done) & (s >= f["fail_pct"])
            return j + 1, s, t, jnp.where(fail, t, rul), done | fail

        z = jnp.zeros((m,), dtype)
        _, _, t_end, rul, done = jax.lax.while_loop(cond, step, (jnp.zeros((), jnp.int32), s, z, z, s >= f["fail_pct"]))
        rul = jnp.where(done, rul, t_end)  # censored at the horizon
        return rul, jnp.sum(w * st.s), jnp.sum(w * st.lt), jnp.mean(~done)

    return jax.lax.map(lambda a: one(*a), (jnp.arange(row_pos.shape[0]), states, row_pos))
