"""The campaign's dataset in the N-CMAPSS layout (`ehsa_jax.io`): one row per record and actuator.

**What a row is.** Storing raw signals is out of the question at fleet scale (docs/design.md, "Scale": 4 channels
at 1 kHz for the whole fleet ≈ 290 GB; even decimated to 100 Hz, the paper campaign's 220 s of
high-fidelity records per flight × 13 channels × 2 actuators would be ≈ 2 GB), so each row holds the
condition indicators of one *record* (one in-flight window or one pre-flight configuration) of one
actuator, accumulated inside the simulation loop (`ehsa_jax.features`). The paper campaign
(10 × 100 flights, 8 windows + 4 checks, 2 actuators) is 24,000 rows, a few MB.

Blocks (column names in the ``*_var`` arrays):
- ``W``: `ehsa_jax.io.W_VARS` — windows: trajectory at the window centre, inputs averaged over the
  window; checks: on ground, wind as airspeed, ``phase`` = 5.
- ``X_s``: `ehsa_jax.features.MEASURED_FEATURES` over the whole record, then
  `ehsa_jax.features.CHECK_FEATURES`: ``nb_i_a`` (null bias: mean current in the two settle segments
  of a check), ``sine_gain_m_a`` (mechanical gain over the 2 Hz sine of a check), ``yd_step_abs_m`` and
  ``yd_ramp_abs_m`` (mean |LVDT_own − LVDT_other| over the steps and over the ramp of a check); for a
  window each is taken over the whole window.
- ``X_v``: `ehsa_jax.features.VIRTUAL_FEATURES` (model-only truths).
- ``T``: the actuator's fault state during the flight (`ehsa_jax.io.T_VARS`), then each size in %
  of its critical size (``<mode>_pct``: ``crack_pct``, ``demag_pct``, ``jet_offset_pct``,
  ``backlash_pct``; 0 for an absent mode).
- ``Y``: true RUL ``rul_fh`` [flight hours] from the record to the failure of the aircraft (the end
  of the flight after which one of its actuators has failed); **finite everywhere**: where no
  failure was observed (healthy controls, the healthy campaign, faulty aircraft that did not fail
  within ``max_flights``) the row is right-censored (``censored`` = 1 in ``A``) and ``Y`` is the
  hours to the end of observation (the end of the aircraft's last flight). A check is at the flight
  hours before its flight, a window at those plus the air time to the window's start. Per actuator:
  the actuator that did not fail on a failed aircraft is censored too (its own life was not seen).
- ``A``: `ehsa_jax.io.A_VARS` + ``active`` (1 if the actuator was the active one in the record),
  ``lane`` (1 or 2), ``cycle`` (the flight, 1-based, as N-CMAPSS), ``Fc`` (flight class by air time
  as N-CMAPSS: 1 short ≤ 3 h, 2 medium (3, 5] h, 3 long > 5 h, on the air time rounded to 0.01 h),
  ``health`` (0 healthy, 1 degrading, 2 failed: `ehsa_jax.faults.fault_status` during the flight;
  2 never appears in a record, since a failed aircraft stops flying) and ``censored`` (1 = the RUL
  is a lower bound, see ``Y``). ``source`` 0 = pre-flight check (``window`` = configuration 0..3),
  1 = in-flight window (``window`` = 0..K−1); ``time_s``: window start from engine start, check
  start from pump start [s]; ``hs`` 1 when every fault state of the actuator is zero; ``flight``
  0-based.
Only flown records are rows: the records of an aircraft after its failure, and the windows or
checks a reduced schedule skipped (`ehsa_jax.fleet.schedule`, "Reduced schedule"), are absent.
Row order: aircraft, flight, the 4 checks then the K windows, actuator 1 then 2. Split: the rows of
``test_aircraft`` form the test split. Group ``flights/``: one row per flown (aircraft, flight): the
usage summary, the gust exceedances, the accumulated usage after the flight, the fault state during
the flight, the active actuator and lane, ``cycle``, ``Fc``, ``has_windows`` / ``has_checks``
(which records the flight has), ``usage_flight`` (the 0-based flight whose usage track gave the
flight's usage: the flight itself except under ``usage_every``, `ehsa_jax.fleet.schedule`),
``health_<k>`` during and ``failed_<k>`` at the end of the flight per actuator, ``rul_fh`` and
``censored`` at the flight's start, and failure flags of the simulation. Every block and
flight-table column carries its units (`ehsa_jax.io.unit_of`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import features as F
from .. import io
from ..faults import onboard as _onboard
from ..faults.base import PCT_VARS
from ..faults import usage as _usage
from .config import CampaignConfig

X_S_VARS: tuple[str, ...] = F.MEASURED_FEATURES + F.CHECK_FEATURES
A_VARS: tuple[str, ...] = io.A_VARS + ("active", "lane", "cycle", "Fc", "health", "censored")
FC_BOUNDS_H: tuple[float, float] = (3.0, 5.0)
"""Upper bounds of flight classes 1 (short) and 2 (medium) [h of air time]; above: 3 (long)."""


_PER_ACTUATOR = ("acc_active_hours", "acc_bearing_work_nm")


def pct_vars() -> tuple[str, ...]:
    """Names of the size-in-%-of-critical columns of ``T``: each registered mode's
    ``<pct_name>_pct`` (`ehsa_jax.faults.base.PCT_VARS`), in the order of `ehsa_jax.io.T_VARS`."""
    return tuple(PCT_VARS)


def flight_class(air_time_h) -> np.ndarray:
    """N-CMAPSS flight class of each flight from its air time [h] (module doc): 1, 2 or 3."""
    t = np.round(np.asarray(air_time_h, np.float64), 2)
    return 1 + (t > FC_BOUNDS_H[0]).astype(np.int64) + (t > FC_BOUNDS_H[1]).astype(np.int64)


def true_rul(results: dict) -> dict[str, np.ndarray]:
    """Failure flight, end of observation and censoring per aircraft from the campaign's host results.

    **Returns:** ``fail_flight`` ``(A,)`` (0-based, −1 without failure), ``end_h`` ``(A,)`` (flight
    hours at the end of the aircraft's last flight) [h], ``censored`` ``(A, 2)`` (the actuator did not
    fail), ``flight_rul_h`` ``(A, F)`` (hours from the start of each flight to ``end_h``) [h].
    """
    active = np.asarray(results["active"], bool)  # (A, F)
    fails = np.asarray(results["fails"], bool)  # (A, F, 2)
    hours_after = np.asarray(results["usage"].flight_hours, np.float64)  # (A, F)
    hours0 = np.asarray(results["hours0"], np.float64)
    n_a, n_f = active.shape
    any_fail = fails.any(-1)
    fail_flight = np.where(any_fail.any(1), np.argmax(any_fail, axis=1), -1)
    last = np.where(active.any(1), n_f - 1 - np.argmax(active[:, ::-1], axis=1), 0)
    end_h = hours_after[np.arange(n_a), last]
    censored = np.ones((n_a, 2), bool)
    failed = fail_flight >= 0
    censored[failed] = ~fails[np.arange(n_a)[failed], fail_flight[failed]]
    return dict(fail_flight=fail_flight, end_h=end_h, censored=censored, flight_rul_h=end_h[:, None] - hours0)


def _features(moments_np, seg_all, extras):
    """Rows of features ``(..., 2, n)`` for one record type; ``extras(meas, moments)``: the
    `ehsa_jax.features.CHECK_FEATURES` columns, each ``(..., 2)``."""
    import jax

    m = jax.tree.map(np.asarray, moments_np)
    meas, virt = F.derive(m)
    meas = {k: np.asarray(v) for k, v in meas.items()}
    virt = {k: np.asarray(v) for k, v in virt.items()}
    xs = np.stack([meas[k][..., seg_all, :] for k in F.MEASURED_FEATURES] + list(extras(meas, m)), -1)
    xv = np.stack([virt[k][..., seg_all, :] for k in F.VIRTUAL_FEATURES], -1)
    return xs, xv  # (..., 2, n)


def _null_bias_checks(meas, m):
    # Pool the two settle segments (1 and 2) by their tick counts.
    n1, n2 = np.asarray(m.n[..., 1]), np.asarray(m.n[..., 2])
    i1, i2 = meas["i_mean_a"][..., 1, :], meas["i_mean_a"][..., 2, :]
    w = (n1 + n2)[..., None]
    return (n1[..., None] * i1 + n2[..., None] * i2) / np.maximum(w, 1.0)


def build_dataset(cfg: CampaignConfig, results: dict, fleet=None, *, campaign=None, faulty=None,
                  units=None, usage_measures=None) -> io.Dataset:
    """Assemble the `ehsa_jax.io.Dataset` (module doc) from a campaign's host results (leaves
    ``(A, F, ...)``, `ehsa_jax.fleet.run_chunk`); ``campaign``: its `FaultCampaign` (None: healthy);
    ``usage_measures``: the usage measure groups the campaign computed (attribute; None: all);
    ``faulty``: ``(A,)`` bool, the aircraft that carry a fault (dataset attribute); ``units``:
    ``(A,)`` the aircraft numbers (1-based) of the results' rows (default 1..A; a campaign that flies
    part of the fleet keeps the fleet's numbers)."""
    r = results
    n_a, n_f = r["t_w"].shape[:2]
    k = r["t_w"].shape[2]
    dtype = np.float64
    # features: (A, F, R, 2, n)
    def check_extras(me, m):  # segments of `ehsa_jax.fleet.records.check_segments`
        return (_null_bias_checks(me, m), me["gain_m_a"][..., 3, :], me["yd_abs_m"][..., 4, :], me["yd_abs_m"][..., 5, :])

    def window_extras(me, m):
        return (me["i_mean_a"][..., 0, :], me["gain_m_a"][..., 0, :], me["yd_abs_m"][..., 0, :], me["yd_abs_m"][..., 0, :])

    xs_c, xv_c = _features(r["moments_c"], 0, check_extras)
    xs_w, xv_w = _features(r["moments_w"], 0, window_extras)
    xs = np.concatenate([xs_c, xs_w], axis=2).astype(dtype)
    xv = np.concatenate([xv_c, xv_w], axis=2).astype(dtype)
    n_r = 4 + k
    shape = (n_a, n_f, n_r, 2)
    # conditions (A, F, R, n_W) -> broadcast over actuators
    W = np.concatenate([r["W_c"], r["W_w"]], axis=2).astype(dtype)
    W = np.broadcast_to(W[:, :, :, None, :], shape + (W.shape[-1],))
    faults = r["faults"].astype(dtype)  # (A, F, 2, n_T)
    pct = r["size_pct"].astype(dtype)
    T = np.broadcast_to(np.concatenate([faults, pct], -1)[:, :, None], shape + (2 * faults.shape[-1],))
    flight = np.asarray(r["flight"]).astype(np.int64)
    unit = np.arange(1, n_a + 1) if units is None else np.asarray(units, np.int64)
    act_idx = np.arange(2)
    cfg_idx = np.arange(4)
    # active actuator and lane of each record
    active_c = np.broadcast_to((cfg_idx // 2)[None, None, :], (n_a, n_f, 4))
    lane_c = np.broadcast_to((cfg_idx % 2)[None, None, :], (n_a, n_f, 4))
    active_w = np.broadcast_to((flight % 2)[None, :, None], (n_a, n_f, k))
    lane_w = np.broadcast_to(((flight // 2) % 2)[None, :, None], (n_a, n_f, k))
    active_rec = np.concatenate([active_c, active_w], axis=2)
    lane_rec = np.concatenate([lane_c, lane_w], axis=2)
    is_active = (active_rec[..., None] == act_idx).astype(dtype)  # (A, F, R, 2)
    hs = np.all(faults == 0.0, axis=-1)[:, :, None, :]  # (A, F, 1, 2)
    source = np.concatenate([np.zeros(4), np.ones(k)])
    window = np.concatenate([cfg_idx, np.arange(k)])
    time_s = np.concatenate([r["t_c"], r["t_w"]], axis=2).astype(dtype)
    summ = {kk: np.asarray(v) for kk, v in r["summary"].items()}
    air_h = summ["air_time_h"].astype(dtype)
    fc = flight_class(air_h)  # (A, F)
    rul = true_rul(r)
    # hours into the flight at each record: 0 for checks, air time to the window start for windows
    into_h = np.clip((r["t_w"].astype(dtype) - summ["phase_taxi_out_s"].astype(dtype)[..., None]) / 3600.0, 0.0,
                     air_h[..., None])
    into = np.concatenate([np.zeros((n_a, n_f, 4)), into_h], axis=2)
    Y = (rul["flight_rul_h"][:, :, None] - into)[..., None]  # (A, F, R, 1) -> actuators
    censored = rul["censored"][:, None, None, :]

    def b(x):
        return np.broadcast_to(x, shape).astype(dtype)

    A = np.stack([
        b(unit[:, None, None, None]), b(act_idx[None, None, None, :] + 1), b(flight[None, :, None, None]), b(hs),
        b(source[None, None, :, None]), b(window[None, None, :, None]), b(time_s[..., None]), is_active,
        b(lane_rec[..., None] + 1), b(flight[None, :, None, None] + 1), b(fc[:, :, None, None]),
        b(r["health"][:, :, None, :]), b(censored),
    ], axis=-1)
    Y = np.broadcast_to(Y, shape).astype(dtype)[..., None]
    keep = np.concatenate([np.broadcast_to(r["has_c"][..., None], (n_a, n_f, 4)),
                           np.broadcast_to(r["has_w"][..., None], (n_a, n_f, k))], axis=2)
    keep = np.broadcast_to((keep & np.asarray(r["active"], bool)[..., None])[..., None], shape).reshape(-1)

    def rows(x):
        return np.ascontiguousarray(x.reshape(-1, x.shape[-1])[keep])

    # flight table: the flown flights
    usage = {f"acc_{kk}": np.asarray(getattr(r["usage"], kk)) for kk in r["usage"].__dataclass_fields__}
    cols = dict(summ)
    for kk, v in usage.items():  # binned accumulators (histograms, grids) stay in the checkpoints
        if v.ndim == 3 and v.shape[-1] == 2 and kk in _PER_ACTUATOR:
            cols[f"{kk}_1"], cols[f"{kk}_2"] = v[..., 0], v[..., 1]
        elif v.ndim == 2:
            cols[kk] = v
    for j, name in enumerate(io.T_VARS):
        cols[f"{name}_1"], cols[f"{name}_2"] = faults[..., 0, j], faults[..., 1, j]
    fl = np.broadcast_to(flight[None], (n_a, n_f))
    cols["active"] = fl % 2 + 1
    cols["lane"] = (fl // 2) % 2 + 1
    cols["cycle"] = fl + 1
    cols["Fc"] = fc
    cols["has_windows"] = np.asarray(r["has_w"]).astype(np.int64)
    cols["has_checks"] = np.asarray(r["has_c"]).astype(np.int64)
    cols["usage_flight"] = np.asarray(r["usage_flight"]).astype(np.int64)
    for a in range(2):
        cols[f"health_{a + 1}"] = np.asarray(r["health"])[..., a]
        cols[f"failed_{a + 1}"] = np.asarray(r["fails"])[..., a].astype(np.int64)
    cols["rul_fh"] = rul["flight_rul_h"]
    cols["censored"] = np.broadcast_to(rul["censored"].all(-1)[:, None], (n_a, n_f)).astype(np.int64)
    cols["failed_windows"] = np.sum(r["failed_w"], axis=-1)
    cols["failed_checks"] = np.sum(r["failed_c"], axis=-1)
    flights = io.flight_table(cols, test_units=cfg.test_aircraft)
    flights.update(onboard_columns(r.get("onboard", {})))
    flights["unit"] = np.repeat(unit, n_f)
    flights["split"] = np.isin(flights["unit"], np.asarray(cfg.test_aircraft)).astype(np.int64)
    flown = np.asarray(r["active"], bool).reshape(-1)
    flights = {kk: v[flown] for kk, v in flights.items()}
    attrs = dict(config=cfg.source, seed=int(cfg.seed), aircraft=int(cfg.aircraft), flights=int(n_f),
                 dtype=cfg.dtype, windows=int(k), row="one record (window or check) x actuator",
                 generator="ehsa_jax.fleet", campaign="healthy" if campaign is None else campaign.name,
                 rul="flight hours to failure; censored rows: to the end of observation",
                 flight_class_bounds_h=",".join(str(x) for x in FC_BOUNDS_H),
                 failed_aircraft=",".join(str(unit[u]) for u in np.flatnonzero(rul["fail_flight"] >= 0)))
    if campaign is not None:
        attrs.update(fault_modes=",".join(campaign.modes), faulty_aircraft=",".join(str(unit[u]) for u in np.flatnonzero(np.asarray(faulty if faulty is not None else [], bool))),
                     max_flights=int(campaign.max_flights), window_every=int(campaign.window_every),
                     check_every=int(campaign.check_every), dense_above_pct=float(campaign.dense_above_pct),
                     usage_every=int(campaign.usage_every),
                     controls=bool(campaign.controls), units_flown=",".join(str(u) for u in unit))
    # the usage accumulators of the fault laws a campaign computed (the others stay zero)
    attrs["usage_measures"] = ",".join(_usage.MEASURES if usage_measures is None else usage_measures)
    units = {f"flights/{k}": _onboard.UNITS[_actuator_base(k)] for k in flights if _actuator_base(k) in _onboard.UNITS}
    return io.make_dataset(rows(W), rows(xs), rows(xv), rows(T), rows(Y), rows(A), test_units=cfg.test_aircraft,
                           X_s_var=X_S_VARS, X_v_var=F.VIRTUAL_FEATURES, T_var=io.T_VARS + pct_vars(), A_var=A_VARS,
                           flights=flights, attrs=attrs, units=units)


def _actuator_base(name: str) -> str:
    return name[:-2] if name[-2:] in ("_1", "_2") else name


def onboard_columns(onboard: dict) -> dict[str, np.ndarray]:
    """The flight-table columns of a campaign's on-board usage estimates (`ehsa_jax.faults.onboard`):
    each ``(A, F, 2, ...)`` per-actuator estimate as ``<name>_1`` and ``<name>_2``, an ``(A, F, ...)``
    per-aircraft one as ``<name>``, each with one row per (aircraft, flight), aircraft-major (the rows
    of `ehsa_jax.io.flight_table`); the trailing axes (grids, bins) kept."""
    out = {}
    for name, v in onboard.items():
        v = np.asarray(v)
        n = v.shape[0] * v.shape[1]
        if name in _onboard.PER_AIRCRAFT:
            out[name] = v.reshape((n,) + v.shape[2:])
        else:
            for a in range(2):
                out[f"{name}_{a + 1}"] = v[:, :, a].reshape((n,) + v.shape[3:])
    return out


LISTED_ATTRS: tuple[str, ...] = ("failed_aircraft", "faulty_aircraft", "units_flown")
"""Attributes that list aircraft numbers (comma-separated): a joined dataset lists those of every part."""


def join_parts(parts) -> io.Dataset:
    """The dataset of a campaign from the datasets of disjoint, consecutive shares of its aircraft
    (in aircraft order, as the processes of a multi-process run write them): rows, split by split,
    and the flight table concatenated; the aircraft lists of `LISTED_ATTRS` joined; every other
    attribute, the column names and units the same in every part.

    **Raises:** `ValueError` naming the first attribute or column list that differs between parts,
    or aircraft that are not in increasing order across the parts.
    """
    parts = list(parts)
    if not parts:
        raise ValueError("join_parts: no parts")
    first = parts[0]
    names = ("W_var", "X_s_var", "X_v_var", "T_var", "Y_var", "A_var", "units")
    for i, p in enumerate(parts[1:], 2):
        for n in names:
            if getattr(p, n) != getattr(first, n):
                raise ValueError(f"join_parts: part {i} has other {n} than part 1")
        for k in set(first.attrs) | set(p.attrs):
            if k not in LISTED_ATTRS and first.attrs.get(k) != p.attrs.get(k):
                raise ValueError(f"join_parts: attribute {k!r} differs between part 1 "
                                 f"({first.attrs.get(k)!r}) and part {i} ({p.attrs.get(k)!r})")
    units = [np.unique(p.flights["unit"]) if p.flights else np.zeros(0) for p in parts]
    flat = np.concatenate(units)
    if np.any(np.diff(flat) <= 0):
        raise ValueError(f"join_parts: the parts' aircraft {[u.tolist() for u in units]} are not disjoint and "
                         "in increasing order")

    def split(name):
        return io.Split(*(np.concatenate([getattr(getattr(p, name), b) for p in parts], axis=0) for b in io.BLOCKS))

    attrs = dict(first.attrs)
    for k in LISTED_ATTRS:
        if any(k in p.attrs for p in parts):
            attrs[k] = ",".join(x for p in parts for x in [p.attrs.get(k, "")] if x)
    flights = {k: np.concatenate([p.flights[k] for p in parts], axis=0) for k in first.flights}
    raw = {k: np.concatenate([p.raw[k] for p in parts], axis=0) for k in first.raw}
    return dataclasses.replace(first, dev=split("dev"), test=split("test"), flights=flights, raw=raw, attrs=attrs)
