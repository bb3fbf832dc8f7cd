"""The campaign's dataset in the N-CMAPSS layout (`ehsa_jax.io`): one row per record and actuator.

**What a row is.** Storing raw signals is out of the question at fleet scale (DESIGN.md: 4 channels
at 1 kHz for the whole fleet ≈ 290 GB; even decimated to 100 Hz, the paper campaign's 220 s of
high-fidelity records per flight × 13 channels × 2 actuators would be ≈ 2 GB), so each row holds the
condition indicators of one *record* (one in-flight window or one pre-flight configuration) of one
actuator, accumulated inside the simulation loop (`ehsa_jax.features`). The paper campaign
(10 × 100 flights, 8 windows + 4 checks, 2 actuators) is 24,000 rows, a few MB.

Blocks (column names in the ``*_var`` arrays):
- ``W``: `ehsa_jax.io.W_VARS` — windows: trajectory at the window centre, inputs averaged over the
  window; checks: on ground, wind as airspeed, ``phase`` = 5.
- ``X_s``: `ehsa_jax.features.MEASURED_FEATURES` over the whole record, then ``nb_i_a`` (null bias:
  mean current in the two settle segments of a check, over the whole window for a window) and
  ``sine_gain_m_a`` (mechanical gain over the 2 Hz sine of a check, over the whole window for a window).
- ``X_v``: `ehsa_jax.features.VIRTUAL_FEATURES` (model-only truths).
- ``T``: the actuator's fault state during the flight (`ehsa_jax.io.T_VARS`).
- ``Y``: true RUL [flight hours]; **+inf for a healthy actuator** (no fault will bring it to failure;
  N-CMAPSS-style clipping ``min(RUL, R_max)`` works unchanged); NaN for a faulty actuator until the
  fault models (later issue) provide the failure criterion that defines its RUL.
- ``A``: `ehsa_jax.io.A_VARS` + ``active`` (1 if the actuator was the active one in the record) and
  ``lane`` (1 or 2). ``source`` 0 = pre-flight check (``window`` = configuration 0..3), 1 = in-flight
  window (``window`` = 0..K−1); ``time_s``: window start from engine start, check start from pump
  start [s]; ``hs`` 1 when every fault state of the actuator is zero; ``flight`` 0-based.
Row order: aircraft, flight, the 4 checks then the K windows, actuator 1 then 2. Split: the rows of
``test_aircraft`` form the test split. Group ``flights/``: one row per (aircraft, flight): the
usage summary, the gust exceedances, the accumulated usage after the flight, the fault state during
the flight, the active actuator and lane, and failure flags of the simulation.
"""

from __future__ import annotations

import numpy as np

from .. import features as F
from .. import io
from .config import CampaignConfig

RUL_HEALTHY = np.inf
"""The RUL of a healthy actuator [flight hours] (see the module doc)."""

X_S_VARS: tuple[str, ...] = F.MEASURED_FEATURES + ("nb_i_a", "sine_gain_m_a")
A_VARS: tuple[str, ...] = io.A_VARS + ("active", "lane")


def _features(moments_np, seg_all, extra_nb, extra_gain):
    """Rows of features ``(..., 2, n)`` for one record type."""
    import jax

    m = jax.tree.map(np.asarray, moments_np)
    meas, virt = F.derive(m)
    meas = {k: np.asarray(v) for k, v in meas.items()}
    virt = {k: np.asarray(v) for k, v in virt.items()}
    xs = np.stack([meas[k][..., seg_all, :] for k in F.MEASURED_FEATURES] + [extra_nb(meas, m), extra_gain(meas)], -1)
    xv = np.stack([virt[k][..., seg_all, :] for k in F.VIRTUAL_FEATURES], -1)
    return xs, xv  # (..., 2, n)


def _null_bias_checks(meas, m):
    # Pool the two settle segments (1 and 2) by their tick counts.
    n1, n2 = np.asarray(m.n[..., 1]), np.asarray(m.n[..., 2])
    i1, i2 = meas["i_mean_a"][..., 1, :], meas["i_mean_a"][..., 2, :]
    w = (n1 + n2)[..., None]
    return (n1[..., None] * i1 + n2[..., None] * i2) / np.maximum(w, 1.0)


def build_dataset(cfg: CampaignConfig, results: dict, fleet=None) -> io.Dataset:
    """Assemble the `ehsa_jax.io.Dataset` (module doc) from the campaign's host results."""
    r = results
    n_a, n_f = r["t_w"].shape[:2]
    k = r["t_w"].shape[2]
    dtype = np.float64
    # features: (A, F, R, 2, n)
    xs_c, xv_c = _features(r["moments_c"], 0, _null_bias_checks, lambda me: me["gain_m_a"][..., 3, :])
    xs_w, xv_w = _features(r["moments_w"], 0, lambda me, m: me["i_mean_a"][..., 0, :], lambda me: me["gain_m_a"][..., 0, :])
    xs = np.concatenate([xs_c, xs_w], axis=2).astype(dtype)
    xv = np.concatenate([xv_c, xv_w], axis=2).astype(dtype)
    n_r = 4 + k
    # conditions (A, F, R, n_W) -> broadcast over actuators
    W = np.concatenate([r["W_c"], r["W_w"]], axis=2).astype(dtype)
    W = np.broadcast_to(W[:, :, :, None, :], (n_a, n_f, n_r, 2, W.shape[-1]))
    faults = r["faults"].astype(dtype)  # (A, F, 2, 4)
    T = np.broadcast_to(faults[:, :, None], (n_a, n_f, n_r, 2, 4))
    flight = np.arange(n_f)
    unit = np.arange(1, n_a + 1)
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
    hs = np.all(T == 0.0, axis=-1).astype(dtype)
    source = np.concatenate([np.zeros(4), np.ones(k)])
    window = np.concatenate([cfg_idx, np.arange(k)])
    time_s = np.concatenate([r["t_c"], r["t_w"]], axis=2).astype(dtype)
    shape = (n_a, n_f, n_r, 2)

    def b(x):
        return np.broadcast_to(x, shape).astype(dtype)

    A = np.stack([
        b(unit[:, None, None, None]), b(act_idx[None, None, None, :] + 1), b(flight[None, :, None, None]), hs,
        b(source[None, None, :, None]), b(window[None, None, :, None]), b(time_s[..., None]), is_active,
        b(lane_rec[..., None] + 1),
    ], axis=-1)
    Y = np.full(shape + (1,), RUL_HEALTHY, dtype)
    Y = np.where(hs[..., None] > 0, Y, np.nan)  # faulty rows: RUL unknown until the fault models exist

    def rows(x):
        return np.ascontiguousarray(x.reshape(-1, x.shape[-1]))

    # flight table
    summ = {kk: np.asarray(v) for kk, v in r["summary"].items()}
    usage = {f"acc_{kk}": np.asarray(getattr(r["usage"], kk)) for kk in r["usage"].__dataclass_fields__}
    cols = dict(summ)
    for kk, v in usage.items():
        if v.ndim == 3:
            cols[f"{kk}_1"], cols[f"{kk}_2"] = v[..., 0], v[..., 1]
        else:
            cols[kk] = v
    for j, name in enumerate(io.T_VARS):
        cols[f"{name}_1"], cols[f"{name}_2"] = faults[..., 0, j], faults[..., 1, j]
    cols["active"] = np.broadcast_to((flight % 2 + 1)[None], (n_a, n_f))
    cols["lane"] = np.broadcast_to(((flight // 2) % 2 + 1)[None], (n_a, n_f))
    cols["failed_windows"] = np.sum(r["failed_w"], axis=-1)
    cols["failed_checks"] = np.sum(r["failed_c"], axis=-1)
    flights = io.flight_table(cols, test_units=cfg.test_aircraft)
    attrs = dict(config=cfg.source, seed=int(cfg.seed), aircraft=int(cfg.aircraft), flights=int(cfg.flights),
                 dtype=cfg.dtype, windows=int(k), rul_healthy="inf", row="one record (window or check) x actuator",
                 generator="ehsa_jax.fleet")
    return io.make_dataset(rows(W), rows(xs), rows(xv), rows(T), rows(Y), rows(A), test_units=cfg.test_aircraft,
                           X_s_var=X_S_VARS, X_v_var=F.VIRTUAL_FEATURES, A_var=A_VARS, flights=flights, attrs=attrs)
