r"""Health-indicator series of each actuator from a campaign dataset, corrected for the operating condition.

**A point** is one pre-flight check configuration in which the actuator is the *active* one
(docs/dataset.md §2: ``source`` 0, ``active`` 1): configurations 0, 1 for actuator 1 and 2, 3 for
actuator 2, i.e. two points per checked flight (lanes 1 and 2). The pre-flight check is the
repeatable test of the paper §9.3 (same command, on ground, no aerodynamic load), so its
indicators move with the fault and little else; the in-flight windows see the gusts and the
flight condition and give `window_points` for the candidate set. The point's time is the flight
hours before its flight [FH].

**What is used.** Only the columns the aircraft measures (`ehsa_jax.diagnostics.selection`
``MEASURABLE``, checked by `check_measurable`): the ``X_s`` condition indicators and, as
operating-condition covariates, the outside air temperature ``t_amb_k`` (air data) and the time
since pump start ``time_s`` (the record clock). The fluid temperature, the pressures, the load and
every fault size are *truth*: they ride along in `Truth` for scoring and analysis and are never
an input of a detector, a feature or a model.

**Condition correction** (`condition_residuals`). The fluid temperature moves the servo-valve
mechanical gain by ≈ 0.08 %/°C (docs/model.md §3.1), about a quarter of the crack's signature at
the paper's detection size. It is not measured, but on ground it is the ambient temperature plus
the warming since the pumps started, both of which are known; so each actuator's indicators are
regressed on ``[1, t_amb_k, time_s]`` over its own baseline points (least squares) and the
residual x − x̂(covariates) is the corrected indicator. Fitting per actuator also removes the
manufacturing spread: every actuator is compared with its own healthy past, not with the fleet.
`confounder_report` measures what the correction leaves (the correlation of each indicator with the
true fluid temperature on healthy points, before and after).

**Load correction.** The two LVDTs differ by the elastic deflection under the connection force,
F/k with k the body mount k_mount = 12.5 MN/m in series with the rod-end connection k_sa = 18.7
MN/m, ≈ 7.5 MN/m (7.7 MN/m fitted on simulated checks; ≈ 210 µm on a healthy pair in the check),
plus the play of a worn rod end; the ground wind changes F from check to check, so
|LVDT₁ − LVDT₂| scatters by ≈ 7 µm (1σ) between checks of one pair, as much as the play adds at
10 % of the backlash limit. ΔP measures the force that deflects the connection, so the
`LOAD_CORRECTED` indicators take the actuator's ΔP spread (`LOAD_COVARIATE`) as one more
covariate. A worn rod end lowers that spread (the rod moves through its play unloaded), so the
correction does not absorb the fault; it raises its residual.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .. import io
from ..faults.base import PCT_VARS
from .selection import check_measurable

CANDIDATES: tuple[str, ...] = (
    "sine_gain_m_a", "gain_m_a", "nb_i_a", "i_mean_a", "i_std_a", "xv_std_m", "dp_std_pa", "y_std_m", "travel_m",
    "yd_step_abs_m", "yd_ramp_abs_m", "yd_abs_m", "yd_std_m", "err_rms_m", "isol_mean_a", "mode_mean_m",
)
"""Candidate condition indicators (``X_s`` columns) of a check point."""

COVARIATES: tuple[str, ...] = ("t_amb_k", "time_s")
"""Measured operating-condition covariates of the correction (``W`` and ``A`` columns)."""

LOAD_COVARIATE = "dp_std_pa"
"""The measured load level of a point: the spread of the actuator's own ΔP over the record [Pa]."""

PAIR: tuple[str, ...] = ("yd_step_abs_m", "yd_ramp_abs_m", "yd_abs_m", "yd_std_m")
"""Pair indicators: read between the two actuators of the surface (the LVDT difference y_own − y_other),
so that a change at one actuator's rod moves them on both (`ehsa_jax.phm.isolation`)."""

LOAD_CORRECTED: tuple[str, ...] = ("yd_step_abs_m", "yd_ramp_abs_m", "yd_abs_m", "yd_std_m")
"""Indicators also corrected for `LOAD_COVARIATE`: the LVDT difference holds the elastic deflection
of the mounts and rod-end connections under the load, y₁ − y₂ = F/k + (play), and the ground wind that
sets F changes from check to check (module doc, "Load correction")."""


@dataclasses.dataclass(frozen=True)
class Truth:
    """What the simulation knows and the PHM system does not (scoring and analysis only).

    ``size_pct`` ``(N, n_modes)`` fault sizes in % of critical (`ehsa_jax.faults.MODES` order);
    ``t_fluid_k`` ``(N,)`` fluid temperature [K]; ``rul_fh`` ``(N,)`` true RUL [FH] and
    ``censored`` ``(N,)`` (RUL a lower bound); ``mode`` the mode the actuator carries (index in
    ``MODES``, −1 none); ``t_onset_fh`` first point with a fault, ``t_eol_fh`` end of life
    (NaN when censored) [FH].
    """

    size_pct: np.ndarray
    t_fluid_k: np.ndarray
    rul_fh: np.ndarray
    censored: np.ndarray
    mode: int
    t_onset_fh: float
    t_eol_fh: float


@dataclasses.dataclass(frozen=True)
class ActuatorSeries:
    """The points of one actuator (module doc), in time order.

    ``unit`` aircraft, ``actuator`` 1 or 2, ``campaign`` the dataset's campaign name; ``t_fh``
    ``(N,)`` flight hours before the point's flight [FH]; ``air_h`` ``(N,)`` that flight's air time
    [FH]; ``flight`` ``(N,)`` 0-based; ``x``
    ``(N, F)`` indicators named ``names`` [their units]; ``cov`` ``(N, C)`` covariates named
    ``COVARIATES``; ``truth``: `Truth`.
    """

    unit: int
    actuator: int
    campaign: str
    t_fh: np.ndarray
    air_h: np.ndarray
    flight: np.ndarray
    x: np.ndarray
    cov: np.ndarray
    names: tuple[str, ...]
    truth: Truth

    @property
    def n(self) -> int:
        return self.t_fh.shape[0]


def _block(ds: io.Dataset, block: str, names: Sequence[str]) -> np.ndarray:
    var = getattr(ds, f"{block}_var")
    rows = [np.concatenate([getattr(ds.dev, block), getattr(ds.test, block)])[:, var.index(n)] for n in names]
    return np.stack(rows, axis=-1)


def _hours_before(ds: io.Dataset) -> dict[tuple[int, int], tuple[float, float]]:
    """Flight hours before each (unit, flight) and its air time, from the flight table [FH]."""
    f = ds.flights
    after = np.asarray(f["acc_flight_hours"], np.float64)
    air = np.asarray(f["air_time_h"], np.float64)
    return {(int(u), int(k)): (float(a - t), float(t)) for u, k, a, t in zip(f["unit"], f["flight"], after, air)}


def actuator_series(ds: io.Dataset, names: Sequence[str] = CANDIDATES, *, source: str = "check") -> list[ActuatorSeries]:
    """The series of every (aircraft, actuator) of a campaign dataset (module doc).

    ``source`` ``"check"`` (pre-flight check points, the default) or ``"window"`` (in-flight
    windows in which the actuator is active; one point per window).
    """
    names = tuple(names)
    check_measurable(list(names) + list(COVARIATES))
    if source not in ("check", "window"):
        raise ValueError(f"source must be 'check' or 'window', got {source!r}")
    a = _block(ds, "A", ("unit", "actuator", "flight", "source", "window", "active", "censored"))
    x = _block(ds, "X_s", names)
    cov = np.stack([_block(ds, "W", ("t_amb_k",))[:, 0], _block(ds, "A", ("time_s",))[:, 0]], axis=-1)
    pct = _block(ds, "T", tuple(PCT_VARS))
    t_fluid = _block(ds, "W", ("t_fluid_k",))[:, 0]
    rul = np.concatenate([ds.dev.Y, ds.test.Y])[:, 0]
    hours = _hours_before(ds)
    want_source = 0.0 if source == "check" else 1.0
    sel = (a[:, 3] == want_source) & (a[:, 5] == 1.0)
    out = []
    for unit in np.unique(a[sel, 0]).astype(int):
        for act in (1, 2):
            m = sel & (a[:, 0] == unit) & (a[:, 1] == act)
            if not np.any(m):
                continue
            idx = np.flatnonzero(m)
            order = np.lexsort((a[idx, 4], a[idx, 2]))
            idx = idx[order]
            flight = a[idx, 2].astype(int)
            t_fh = np.array([hours[(unit, k)][0] for k in flight])
            air_h = np.array([hours[(unit, k)][1] for k in flight])
            p = pct[idx]
            carries = np.flatnonzero(np.any(p > 0, axis=0))
            mode = int(carries[0]) if carries.size else -1
            faulty = np.any(p > 0, axis=1)
            t_onset = float(t_fh[np.argmax(faulty)]) if np.any(faulty) else float("nan")
            cens = a[idx, 6].astype(bool)
            t_eol = float(t_fh[-1] + rul[idx[-1]]) if not cens[-1] else float("nan")
            truth = Truth(size_pct=p, t_fluid_k=t_fluid[idx], rul_fh=rul[idx], censored=cens, mode=mode,
                          t_onset_fh=t_onset, t_eol_fh=t_eol)
            out.append(ActuatorSeries(unit=int(unit), actuator=act, campaign=str(ds.attrs.get("campaign", "")),
                                      t_fh=t_fh, air_h=air_h, flight=flight, x=x[idx], cov=cov[idx], names=names, truth=truth))
    return out


def fault_free_flights(ds: io.Dataset) -> dict[int, set[int]]:
    """The flights of each aircraft of a campaign during which no actuator had a fault (flight table)."""
    f = ds.flights
    size = np.stack([np.asarray(f[f"{n}_{a}"]) for n in io.T_VARS for a in (1, 2)], axis=-1)
    free = ~np.any(size != 0, axis=-1)
    out: dict[int, set[int]] = {}
    for u, k, ok in zip(np.asarray(f["unit"]).astype(int), np.asarray(f["flight"]).astype(int), free):
        if ok:
            out.setdefault(int(u), set()).add(int(k))
    return out


def fill_from_healthy(faulty: ActuatorSeries, healthy: ActuatorSeries, free_flights: set[int]) -> ActuatorSeries:
    """``faulty`` completed with the healthy campaign's points of its fault-free flights it did not record.

    A fault campaign may skip the records of flights before any fault has appeared (its reduced
    schedule, `ehsa_jax.fleet.campaign`). Those flights are the healthy campaign's flights of the
    same aircraft (same seed, same fleet, no fault yet), so their records are the healthy campaign's
    (equal to the last bits of float32 arithmetic: a batch of another size vectorises differently,
    ≤ 4.3e-4 of each ``X_s`` column's scale, `tests/test_fleet.py`): the series gets them back, and
    each actuator has its full healthy baseline. Only
    flights during which the aircraft had no fault are taken (``free_flights``, from the fault
    campaign's flight table); a skipped flight after the onset stays a gap.
    """
    if (healthy.unit, healthy.actuator) != (faulty.unit, faulty.actuator):
        raise ValueError(f"fill_from_healthy: aircraft/actuator {(healthy.unit, healthy.actuator)} "
                         f"!= {(faulty.unit, faulty.actuator)}")
    have = set(faulty.flight.tolist())
    take = np.array([k in free_flights and k not in have for k in healthy.flight.tolist()], bool)
    if not take.any():
        return faulty
    order = np.argsort(np.concatenate([healthy.flight[take], faulty.flight]), kind="stable")

    def cat(a, b):
        return np.concatenate([a, b])[order]

    tr = faulty.truth
    t_fh = cat(healthy.t_fh[take], faulty.t_fh)
    rul_h = np.where(np.isfinite(tr.t_eol_fh), tr.t_eol_fh - healthy.t_fh[take], np.nan)
    rul = cat(np.where(np.isfinite(rul_h), rul_h, faulty.truth.rul_fh[0] + faulty.t_fh[0] - healthy.t_fh[take]),
              tr.rul_fh)
    truth = Truth(size_pct=cat(np.zeros_like(healthy.truth.size_pct[take]), tr.size_pct),
                  t_fluid_k=cat(healthy.truth.t_fluid_k[take], tr.t_fluid_k), rul_fh=rul,
                  censored=cat(np.full(int(take.sum()), bool(tr.censored[0])), tr.censored), mode=tr.mode,
                  t_onset_fh=tr.t_onset_fh, t_eol_fh=tr.t_eol_fh)
    return dataclasses.replace(faulty, t_fh=t_fh, air_h=cat(healthy.air_h[take], faulty.air_h),
                               flight=cat(healthy.flight[take], faulty.flight), x=cat(healthy.x[take], faulty.x),
                               cov=cat(healthy.cov[take], faulty.cov), truth=truth)


def _design(cov: np.ndarray, centre: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return np.concatenate([np.ones((cov.shape[0], 1)), (cov - centre) / scale], axis=1)


def condition_residuals(s: ActuatorSeries, n_baseline: int, *, correct: bool = True, ridge: float = 1e-6):
    r"""The corrected indicators of one actuator: r = x − x̂(covariates), x̂ fitted on its baseline.

    x̂ = β₀ + β·z with z the covariates standardised over the baseline, β from least squares on the
    first ``n_baseline`` points (a ridge of ``ridge`` × n on the slopes keeps a constant covariate
    harmless). ``correct=False`` removes only the baseline mean (β = 0). Units: those of x.

    **Returns:** ``(r (N, F), baseline_mean (F,), baseline_std of r (F,))``.
    """
    if s.n < n_baseline:
        raise ValueError(f"unit {s.unit} actuator {s.actuator}: {s.n} points, fewer than n_baseline = {n_baseline}")
    xb = s.x[:n_baseline]
    mean = xb.mean(axis=0)
    if not correct:
        r = s.x - mean
    else:
        r = np.empty_like(s.x)
        loaded = np.array([n in LOAD_CORRECTED for n in s.names]) & (LOAD_COVARIATE in s.names)
        for cols, cov in ((~loaded, s.cov), (loaded, _with_load(s))):
            if not cols.any():
                continue
            cb = cov[:n_baseline]
            centre = cb.mean(axis=0)
            scale = np.where(cb.std(axis=0) > 0, cb.std(axis=0), 1.0)
            d = _design(cb, centre, scale)
            reg = ridge * n_baseline * np.diag([0.0] + [1.0] * cb.shape[1])
            beta = np.linalg.solve(d.T @ d + reg, d.T @ xb[:, cols])
            r[:, cols] = s.x[:, cols] - _design(cov, centre, scale) @ beta
    return r, mean, r[:n_baseline].std(axis=0, ddof=1)


def _with_load(s: ActuatorSeries) -> np.ndarray:
    """The covariates of ``s`` and its `LOAD_COVARIATE` column, ``(N, C + 1)``."""
    if LOAD_COVARIATE not in s.names:
        return s.cov
    return np.concatenate([s.cov, s.x[:, [s.names.index(LOAD_COVARIATE)]]], axis=1)


def relative_change_pct(s: ActuatorSeries, n_baseline: int, **kw) -> np.ndarray:
    """The corrected indicators in % of the actuator's baseline mean, ``(N, F)`` [%] (NaN where the mean is 0)."""
    r, mean, _ = condition_residuals(s, n_baseline, **kw)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(mean != 0, 100.0 * r / np.abs(mean), np.nan)


def confounder_report(series: Sequence[ActuatorSeries], n_baseline: int) -> dict:
    """How much of each indicator follows the (unmeasured) fluid temperature on healthy points.

    For each indicator: the pooled slope against the true fluid temperature on baseline points,
    in % of the baseline mean per K, before and after the condition correction (each actuator's
    points centred on its own baseline), and the correlation before and after. Truth is used here
    to *measure* the correction, never inside it.
    """
    names = series[0].names
    raw, cor, temp = [], [], []
    for s in series:
        if s.n < n_baseline:
            continue
        r0, mean, _ = condition_residuals(s, n_baseline, correct=False)
        r1, _, _ = condition_residuals(s, n_baseline)
        scale = np.where(mean != 0, np.abs(mean), np.nan)
        raw.append(100.0 * r0[:n_baseline] / scale)
        cor.append(100.0 * r1[:n_baseline] / scale)
        tb = s.truth.t_fluid_k[:n_baseline]
        temp.append(tb - tb.mean())
    if not raw:
        return {}
    raw, cor, temp = np.concatenate(raw), np.concatenate(cor), np.concatenate(temp)
    out = {}
    for j, name in enumerate(names):
        row = {}
        for tag, v in (("raw", raw[:, j]), ("corrected", cor[:, j])):
            ok = np.isfinite(v)
            if ok.sum() < 3 or np.std(temp[ok]) == 0 or np.std(v[ok]) == 0:
                row[f"slope_pct_per_k_{tag}"], row[f"corr_{tag}"] = float("nan"), float("nan")
                continue
            row[f"slope_pct_per_k_{tag}"] = float(np.polyfit(temp[ok], v[ok], 1)[0])
            row[f"corr_{tag}"] = float(np.corrcoef(temp[ok], v[ok])[0, 1])
        out[name] = row
    return out


ABSOLUTE: dict[str, tuple[str, float]] = {
    "nb_i_a": ("mA", 1e3), "i_mean_a": ("mA", 1e3), "isol_mean_a": ("mA", 1e3), "yd_step_abs_m": ("µm", 1e6),
    "yd_ramp_abs_m": ("µm", 1e6), "yd_abs_m": ("µm", 1e6), "yd_std_m": ("µm", 1e6), "yd_mean_m": ("µm", 1e6),
    "mode_mean_m": ("µm", 1e6), "err_mean_m": ("µm", 1e6),
}
"""Indicators whose healthy value is near zero: their health indicator is the residual in these units."""


def indicator_unit(name: str) -> str:
    """The unit of a candidate's health indicator: ``%`` of the baseline mean, or mA / µm."""
    return ABSOLUTE[name][0] if name in ABSOLUTE else "%"


def health_indicator(s: ActuatorSeries, n_baseline: int, *, correct: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Health indicators of every candidate of ``s``, ``(N, F)`` [`indicator_unit`], and their
    baseline standard deviations ``(F,)``: the condition-corrected residual (`condition_residuals`)
    in % of the actuator's baseline mean for gains and spreads (a crack changes the mechanical gain
    by a fraction, docs/model.md §3.1), and in mA or µm for the indicators whose healthy value is
    near zero (`ABSOLUTE`: null bias, LVDT difference), where the failure criterion itself is
    absolute (4 mA of null bias, a backlash in µm). It reads the actuator's measured points only."""
    r, mean, sd = condition_residuals(s, n_baseline, correct=correct)
    hi = np.empty_like(r)
    scale = np.empty_like(sd)
    for j, name in enumerate(s.names):
        if name in ABSOLUTE:
            f = ABSOLUTE[name][1]
        else:
            f = 100.0 / abs(mean[j]) if mean[j] != 0 else 1.0
        hi[:, j] = f * r[:, j]
        scale[j] = f * sd[j]
    return hi, scale


def monitored_indicators(s: ActuatorSeries, features: Sequence[str], n_baseline: int, *, correct: bool = True):
    """The health indicators of ``features`` of one actuator, ``(N, F)`` [`indicator_unit`]."""
    hi, _ = health_indicator(s, n_baseline, correct=correct)
    return hi[:, [s.names.index(f) for f in features]]


def stack_padded(rows: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Pad ``(N_i, ...)`` arrays to ``(U, N_max, ...)`` with each one's last row; the mask of real points."""
    n = max(r.shape[0] for r in rows)
    out = np.stack([np.concatenate([r, np.repeat(r[-1:], n - r.shape[0], axis=0)]) for r in rows])
    valid = np.stack([np.arange(n) < r.shape[0] for r in rows])
    return out, valid
