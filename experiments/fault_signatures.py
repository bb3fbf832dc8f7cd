r"""Fault signatures from the model: each fault's condition indicator against its size (the paper
§11.4–11.7, Fig. 8–9, 13–14, 16–17, 19), its noise, and the confounders that move it.

    python experiments/fault_signatures.py [--out DIR] [--quick] [--keys N] [--units N]

For each fault mode (`ehsa_jax.faults`), on actuator 1 of the nominal pair (`ehsa_jax.config.nominal`,
float64), the size is swept over 0…100 % of its critical size (`critical_sizes`) and the pre-flight
check (`ehsa_jax.scenario.preflight`, configuration c = 0: actuator 1 active, lane 1) and the
cruise windows of a flight (`ehsa_jax.scenario.windows`, flight index 0: actuator 1 active) are
simulated with sensor noise and ADCs (`ehsa_jax.simulate.simulate_batch`, default solver and step).
The features are computed here from the recorded signals (``spool_lvt``, ``coil_current`` summed
over the two lanes, ``lvdt_diff``), per actuator:

- ``crack``, ``demagnetization``: the servo-valve **mechanical gain** [m/A]. In the check, the
  lock-in ratio |X_v(f)| / |I(f)| of the spool LVT and the coil current at the 2 Hz of the sine
  segment (whole cycles, so offsets drop out); in flight, the regression slope cov(x_v, i)/var(i)
  over the window. Quasi-static valve: x_v/i = K_t / (r_f k_w + K_a − K_m + …), so the crack
  (k_w ↓) raises it and the demagnetization (K_t ∝ 1 − D, K_m ∝ (1 − D)²) lowers it. Alternative
  for the demagnetization: the **sine current amplitude** 2|I(f)|/N [A] (the current the loop
  needs for the same motion).
- ``jet_pipe``: the **null bias**, the mean coil current over the two settle-at-null segments of
  the check [A] (in flight, over the window: null bias plus whatever the load and commands need).
- ``backlash``: the mean **LVDT difference** |LVDT1 − LVDT2| over the slow ramp of the check [m]
  (alternatives: over the steps and returns, and the signed difference (LVDT1 − LVDT2) times the
  direction of the last command motion, `motion_direction`, which tells which rod end is worn);
  in flight, over the window. A free play B can add at most B/2: the model gives about half of
  that, because the connection forces swing through zero on the slow ramp (seal stick-slip,
  ground gusts) and the rod sits anywhere inside its free play.

Noise and repeats. Every size is simulated with ``--keys`` check scenarios (ground wind and gusts,
supply-pressure fluctuations, vibration and sensor noise drawn per key; the same keys at every
size, so differences between sizes are paired) with the fluid temperature held at the median of
the fleet's checks; in flight, the cruise windows of ``--keys`` // 2 flights (at least 1) with the
fluid temperature held at the median of the fleet's windows. The **noise std** σ is the pooled
standard deviation over the repeats at each size (ddof 1): the repeatability of one check (one
window) at a fixed temperature.

Figures (JSON, `summarise`), per fault, for the check and in flight:
- ``signature(s)`` = mean over repeats of F(s) − F(0) [feature unit];
- relative change = 100 · signature / reference [%], the reference being the healthy value F(0),
  except for the null bias whose healthy value is ≈ 0: there it is the integrator authority
  ``controller.integ_limit`` (4 mA, the failure criterion of the jet pipe);
- ``sensitivity_pct_per_pct``: relative change per % of critical size, ``small`` (at the first
  swept size above 0) and ``mean`` (over 0…100 %);
- ``snr_*_db`` = 20 log10(|signature(failure size)| / σ) [dB] (amplitude ratio; failure size =
  the mode's failure_fraction · critical);
- ``change_at_15pct``, ``change_at_30pct``: relative [%] and absolute [unit].
Confounders (healthy pair, same keys; each also as |confounder| / |signature| at 15 % and 30 %):
- fluid temperature: the slope dF/dT [unit/°C] of a linear fit over the 5 %, 50 % and 95 %
  quantiles of the fleet's check (flight-window) fluid temperatures, and the change over that
  range; also how the signature itself scales with temperature (``signature_30pct_slope_pct_per_degc``,
  the signature at 30 % of critical size simulated at the same three temperatures: the null bias
  of a given offset, for one, changes by ≈ 0.25 %/°C);
- manufacturing spread: the std of F over ``--units`` pairs drawn inside ``configs/tolerances.toml``
  (`ehsa_jax.fleet.sampling.sample_fleet`), one scenario key;
- standby: ``crosstalk``, the change of the same feature on the healthy standby actuator 2 while
  actuator 1 carries the fault (what a per-actuator indicator wrongly sees on the other one), and
  ``faulty_in_standby``, the signature when the faulty actuator is the standby one (check
  configuration c = 2; flight index 1), each over the active signature. For the backlash the LVDT
  difference belongs to the pair: only ``faulty_in_standby``.

Outputs in ``--out`` (default ``out/fault_signatures``): ``<fault>.png`` (feature against % of
critical size, check and flight, mean ± σ band) and ``fault_signatures.json``; JSON lines and a
table are printed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from ehsa_jax import faults as FLT  # noqa: E402
from ehsa_jax import params as P  # noqa: E402
from ehsa_jax import scenario as S  # noqa: E402
from ehsa_jax.config import nominal  # noqa: E402
from ehsa_jax.faults import backlash as BL  # noqa: E402
from ehsa_jax.faults import crack as CR  # noqa: E402
from ehsa_jax.faults import demagnetization as DM  # noqa: E402
from ehsa_jax.faults import jet_pipe as JP  # noqa: E402
from ehsa_jax.faults import models as FM  # noqa: E402
from ehsa_jax.fleet.records import with_warmup  # noqa: E402
from ehsa_jax.fleet.sampling import sample_fleet  # noqa: E402
from ehsa_jax.scenario.preflight import preflight_segments  # noqa: E402
from ehsa_jax.simulate import simulate_batch  # noqa: E402
from ehsa_jax.tolerances import load_tolerances  # noqa: E402

FAULTS = ("crack", "demagnetization", "jet_pipe", "backlash")
PCTS_FULL = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0)
PCTS_QUICK = (0.0, 15.0, 30.0, 80.0, 100.0)
WARMUP_S = 0.5  # held first row before each record, not used by the features (the campaign's) [s]
CHUNK = 32  # systems per simulate_batch call (one compiled shape)
RECORD = ("spool_lvt", "coil_current", "lvdt_diff", "x_cmd")

# Feature of each fault: (primary, alternatives), names of `check_features` / `flight_features`.
FEATURES = {
    "crack": ("gain_m_a", ()),
    "demagnetization": ("gain_m_a", ("i_amp_a",)),
    "jet_pipe": ("null_bias_a", ()),
    "backlash": ("lvdt_diff_ramp_m", ("lvdt_diff_steps_m", "lvdt_hyst_ramp_m", "lvdt_hyst_steps_m")),
}
FLIGHT_FEATURE = {"gain_m_a": "gain_m_a", "i_amp_a": "i_std_a", "null_bias_a": "i_mean_a",
                  "lvdt_hyst_ramp_m": "lvdt_hyst_m", "lvdt_hyst_steps_m": "lvdt_hyst_m",
                  "lvdt_diff_ramp_m": "lvdt_diff_m", "lvdt_diff_steps_m": "lvdt_diff_m"}
PAIR_FEATURES = ("lvdt_hyst_ramp_m", "lvdt_hyst_steps_m", "lvdt_hyst_m", "lvdt_diff_ramp_m", "lvdt_diff_steps_m",
                 "lvdt_diff_m")
UNITS = {"gain_m_a": "m/A", "i_amp_a": "A", "i_std_a": "A", "null_bias_a": "A", "i_mean_a": "A",
         "lvdt_hyst_ramp_m": "m", "lvdt_hyst_steps_m": "m", "lvdt_hyst_m": "m",
         "lvdt_diff_ramp_m": "m", "lvdt_diff_steps_m": "m", "lvdt_diff_m": "m"}
DESCRIPTION = {
    "gain_m_a": "servo-valve mechanical gain, spool LVT / coil current at the 2 Hz of the sine (lock-in)",
    "i_amp_a": "coil-current amplitude at the 2 Hz of the sine (lock-in)",
    "null_bias_a": "null-bias current, mean coil current over the settle-at-null segments",
    "lvdt_hyst_ramp_m": "mean (LVDT1 - LVDT2) * direction of the last command motion, over the slow ramp",
    "lvdt_hyst_steps_m": "mean (LVDT1 - LVDT2) * direction of the last command motion, over the steps and returns",
    "lvdt_hyst_m": "mean (LVDT1 - LVDT2) * direction of the last command motion, over the window",
    "lvdt_diff_ramp_m": "mean |LVDT1 - LVDT2| over the slow ramp",
    "lvdt_diff_steps_m": "mean |LVDT1 - LVDT2| over the steps and returns",
    "i_std_a": "coil-current std over the window",
    "i_mean_a": "mean coil current over the window",
    "lvdt_diff_m": "mean |LVDT1 - LVDT2| over the window",
}


# ----------------------------------------------------------------------------------------------
# Fault sizes


def critical_sizes() -> dict[str, float]:
    """Critical size of each mode with the default constants, in the unit of its `FaultState`
    field: a_c of the crack [m] (plastic collapse at the current limit), the loss-of-control
    demagnetization [-], the offset whose null bias reaches 4 mA [m], the backlash limit [m]."""
    c = CR.DEFAULTS
    a_c = CR.critical_depth(CR.BLADE.moment_per_amp * c["current_limit_a"][0], c["flow_stress_pa"][0])
    return {"crack": a_c, "demagnetization": DM.DEFAULTS["critical"][0], "jet_pipe": JP.DEFAULTS["critical_m"][0],
            "backlash": BL.DEFAULTS["limit_m"][0]}


def failure_fractions() -> dict[str, float]:
    """Failure declared at this fraction of the critical size (each mode's class)."""
    return {name: FM.CLASSES[name].failure_fraction for name in FAULTS}


SIZE_UNITS = {"crack": "m", "demagnetization": "-", "jet_pipe": "m", "backlash": "m"}


def faulty(params: P.PairParams, fault: str, size: float, actuator: int = 0) -> P.PairParams:
    """``params`` with mode ``fault`` of ``size`` (its `FaultState` unit) on ``actuator``."""
    z = jnp.zeros((2,), params.dtype)
    sizes = {f: z for f in FLT.T_VARS}
    field = FM.CLASSES[fault].field
    sizes[field] = z.at[actuator].set(size)
    return FLT.apply_faults(params, FLT.FaultState(**sizes))


# ----------------------------------------------------------------------------------------------
# Features from recorded signals


def _ticks(t_s: float, rate_hz: float, n_warm: int) -> int:
    return n_warm + int(round(t_s * rate_hz))


def motion_direction(x_cmd):
    """Sign of the last change of the command, ``(B, T)`` [-]: +1 after a rise, −1 after a fall,
    0 before the first change. With a worn rod end the active rod leads the surface (and the
    standby rod on it) by B/2 in that direction, so (LVDT1 − LVDT2) · direction averages to
    B/2 plus the standby's drag deflection, while load deflections that do not follow the
    direction of motion (ground gusts) average out; |LVDT1 − LVDT2| keeps them."""
    dx = jnp.diff(x_cmd, axis=1, prepend=x_cmd[:, :1])
    s = jnp.sign(dx)
    idx = jax.lax.cummax(jnp.where(s != 0, jnp.arange(x_cmd.shape[1])[None, :], 0), axis=1)
    return jnp.take_along_axis(s, idx, axis=1)


def check_features(rec: dict, ps, n_warm: int) -> dict[str, jax.Array]:
    """Features of pre-flight check records (module doc): per actuator ``(B, 2)`` for the
    current and gain features, ``(B,)`` for the LVDT differences.

    ``rec``: ``signals`` of `simulate_batch` with ``spool_lvt`` ``(B, T, 2)``, ``coil_current``
    ``(B, T, 2, 2)``, ``lvdt_diff`` ``(B, T)``; ``ps``: the `PreflightSettings` of the inputs.
    """
    segs = {name: (_ticks(t0, ps.rate_hz, n_warm), _ticks(t1, ps.rate_hz, n_warm))
            for name, t0, t1 in preflight_segments(ps)}
    i = jnp.sum(rec["coil_current"], axis=-1)
    xv = rec["spool_lvt"]
    d = jnp.abs(rec["lvdt_diff"])
    h = rec["lvdt_diff"] * motion_direction(rec["x_cmd"])
    a, b = segs["sine"]
    n = b - a
    w = 2.0 * jnp.pi * ps.sine_frequency_hz / ps.rate_hz * jnp.arange(n, dtype=i.dtype)
    c, s = jnp.cos(w)[None, :, None], jnp.sin(w)[None, :, None]

    def lock_in(x):  # |Σ x e^{-iωt}| over whole cycles
        return jnp.hypot(jnp.sum(x * c, axis=1), jnp.sum(x * s, axis=1))

    xi, xx = lock_in(i[:, a:b]), lock_in(xv[:, a:b])
    settle = jnp.concatenate([i[:, slice(*segs["settle"])], i[:, slice(*segs["settle_end"])]], axis=1)
    steps = [v for k, v in segs.items() if k.startswith(("step_", "return_"))]
    d_steps = jnp.concatenate([d[:, s0:s1] for s0, s1 in steps], axis=1)
    h_steps = jnp.concatenate([h[:, s0:s1] for s0, s1 in steps], axis=1)
    return {
        "gain_m_a": xx / xi,
        "i_amp_a": 2.0 * xi / n,
        "null_bias_a": jnp.mean(settle, axis=1),
        "lvdt_diff_ramp_m": jnp.mean(d[:, slice(*segs["ramp"])], axis=1),
        "lvdt_diff_steps_m": jnp.mean(d_steps, axis=1),
        "lvdt_hyst_ramp_m": jnp.mean(h[:, slice(*segs["ramp"])], axis=1),
        "lvdt_hyst_steps_m": jnp.mean(h_steps, axis=1),
    }


def flight_features(rec: dict, n_warm: int) -> dict[str, jax.Array]:
    """Features of in-flight window records after the warm-up (module doc), same shapes as
    `check_features`: regression slope of spool LVT on current, current mean and std, mean
    |LVDT difference|."""
    i = jnp.sum(rec["coil_current"], axis=-1)[:, n_warm:]
    xv = rec["spool_lvt"][:, n_warm:]
    di = i - jnp.mean(i, axis=1, keepdims=True)
    dx = xv - jnp.mean(xv, axis=1, keepdims=True)
    return {
        "gain_m_a": jnp.sum(di * dx, axis=1) / jnp.sum(di * di, axis=1),
        "i_std_a": jnp.std(i, axis=1),
        "i_mean_a": jnp.mean(i, axis=1),
        "lvdt_diff_m": jnp.mean(jnp.abs(rec["lvdt_diff"][:, n_warm:]), axis=1),
        "lvdt_hyst_m": jnp.mean((rec["lvdt_diff"] * motion_direction(rec["x_cmd"]))[:, n_warm:], axis=1),
    }


# ----------------------------------------------------------------------------------------------
# Scenarios


def pin_temperature(inputs, temp_k: float):
    """``inputs`` with the fluid temperature held at ``temp_k`` [K]."""
    return eqx.tree_at(lambda q: q.temp_fluid, inputs, jnp.full_like(inputs.temp_fluid, temp_k))


def calm(inputs):
    """``inputs`` without ground wind: no hinge stiffness, no disturbance force."""
    return eqx.tree_at(lambda q: (q.k_load, q.f_dist), inputs,
                       (jnp.zeros_like(inputs.k_load), jnp.zeros_like(inputs.f_dist)))


def check_inputs(key, settings, config: int):
    """`PairInputs` of configuration ``config`` of the pre-flight check drawn with ``key``, ``(T,)``."""
    return jax.tree.map(lambda a: a[config], S.preflight_inputs(key, settings, jnp.float64))


def cruise_windows(key, settings, flight_index: int):
    """The cruise windows of one flight drawn with ``key``: a list of `PairInputs` ``(T,)``."""
    k_f, k_w = jax.random.split(key)
    flight = S.sample_flight(k_f, settings, jnp.float64)
    win = S.window_inputs(k_w, flight, settings, flight_index)
    phase = np.asarray(flight.plan.window_phase)
    return [jax.tree.map(lambda a, j=j: a[j], win) for j in np.nonzero(phase == 2)[0]]


def temperature_quantiles(key, settings, n: int = 24) -> dict[str, tuple[float, float, float]]:
    """5 %, 50 %, 95 % quantiles of the mean fluid temperature [K] of the fleet's checks
    (configuration 0, ``n`` draws) and cruise windows (``n`` // 4 flights)."""
    k_c, k_f = jax.random.split(key)
    check_t = jax.jit(lambda k: jnp.mean(S.preflight_inputs(k, settings, jnp.float64).temp_fluid[0]))
    tc = [float(check_t(k)) for k in jax.random.split(k_c, n)]
    tf = [float(jnp.mean(w.temp_fluid)) for k in jax.random.split(k_f, max(1, n // 4))
          for w in cruise_windows(k, settings, 0)]
    q = (5, 50, 95)
    return {"check": tuple(float(v) for v in np.percentile(tc, q)),
            "flight": tuple(float(v) for v in np.percentile(tf, q))}


# ----------------------------------------------------------------------------------------------
# Simulation of a list of systems


def _stack(trees):
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


def simulate_features(jobs: list, kind: str, settings, noise_key) -> dict[str, np.ndarray]:
    """Features of each job ``(params, inputs)`` (unbatched), simulated ``CHUNK`` at a time
    with sensor noise; ``kind`` ``"check"`` or ``"flight"``. Sensor-noise keys: one per job,
    split from ``noise_key`` by job position. **Returns:** feature arrays with leading axis len(jobs)."""
    rate = settings.preflight.rate_hz if kind == "check" else settings.windows.rate_hz
    n_warm = round(WARMUP_S * rate)
    keys = jax.random.split(noise_key, len(jobs))
    chunk = min(CHUNK, len(jobs))
    n_pad = -len(jobs) % chunk
    jobs = list(jobs) + [jobs[-1]] * n_pad
    keys = jnp.concatenate([keys, jnp.broadcast_to(keys[-1:], (n_pad,))]) if n_pad else keys

    @jax.jit
    def features(params, inputs, k):
        res = simulate_batch(params, with_warmup(inputs, n_warm), k, record=RECORD)
        sig = res.signals
        f = check_features(sig, settings.preflight, n_warm) if kind == "check" else flight_features(sig, n_warm)
        f["failed"] = res.failed
        return f

    out = []
    for c in range(0, len(jobs), chunk):
        part = jobs[c:c + chunk]
        f = features(P.stack([p for p, _ in part]), _stack([x for _, x in part]), keys[c:c + chunk])
        out.append(jax.tree.map(np.asarray, f))
    n = len(jobs) - n_pad
    res = {k: np.concatenate([o[k] for o in out])[:n] for k in out[0]}
    if res.pop("failed").any():
        raise RuntimeError(f"a {kind} simulation went non-finite")
    return res


# ----------------------------------------------------------------------------------------------
# The experiment


def run(*, quick: bool = False, n_keys: int | None = None, n_units: int | None = None, pcts=None,
        faults=FAULTS, seed: int = 20261215, confounders: bool = True, flight: bool = True,
        temperatures: dict | None = None, wind: bool = True) -> dict:
    """Simulate the sweeps and confounders (module doc). **Returns:** a dict of raw feature
    arrays: ``sweep[where][fault][feature]`` ``(n_pct, n_rep, 2)`` (actuator axis; pair features
    ``(n_pct, n_rep)``), ``standby[where][fault]`` the same with the faulty actuator in standby,
    ``temperature[where][feature]`` ``(3, n_rep, ...)`` (healthy pair at the three temperature
    quantiles), ``temperature_30[where][fault][feature]`` the same at 30 % of critical size,
    ``units[where][feature]`` ``(n_units, ...)``, plus the sizes and settings used.
    ``temperatures``: the quantiles of `temperature_quantiles` (computed when ``None``);
    ``wind=False``: checks in calm air (`calm`)."""
    settings = S.ScenarioSettings()
    p0 = nominal(jnp.float64)
    pcts = tuple(pcts if pcts is not None else (PCTS_QUICK if quick else PCTS_FULL))
    if pcts[0] != 0.0:
        raise ValueError(f"pcts = {pcts}: the sweep starts at 0 % (the healthy reference)")
    n_keys = n_keys or (2 if quick else 4)
    n_units = n_units or (8 if quick else 20)
    crit = critical_sizes()
    key = jax.random.key(seed)
    k_temp, k_check, k_flight, k_units, k_noise = jax.random.split(key, 5)
    temps = temperatures or temperature_quantiles(k_temp, settings, 8 if quick else 24)
    t_check = temps["check"][1]

    check_keys = jax.random.split(k_check, n_keys)
    ground = (lambda x: x) if wind else calm
    scen = {"check": {c: [ground(pin_temperature(check_inputs(k, settings, c), t_check)) for k in check_keys]
                      for c in (0, 2)}}
    if flight:
        n_flights = max(1, n_keys // 2)
        scen["flight"] = {}
        for fi in (0, 1):
            scen["flight"][fi] = [pin_temperature(w, temps["flight"][1]) for k in jax.random.split(k_flight, n_flights)
                                  for w in cruise_windows(k, settings, fi)]
    active_cfg = {"check": (0, 2), "flight": (0, 1)}  # (faulty active, faulty standby)

    params = {(f, j): faulty(p0, f, pct / 100.0 * crit[f]) for f in faults for j, pct in enumerate(pcts) if j > 0}
    out = {"pcts": pcts, "critical": crit, "temperatures_k": temps, "n_keys": n_keys, "n_units": n_units,
           "sweep": {}, "standby": {}, "temperature": {}, "temperature_30": {}, "units": {}, "faults": tuple(faults)}
    j30 = pcts.index(30.0) if 30.0 in pcts else None
    noise_keys = dict(zip(("check", "flight"), jax.random.split(k_noise, 2)))
    units = P.unstack(sample_fleet(k_units, p0, load_tolerances(None, p0), n_units)) if confounders else []
    for where in scen:
        cfg_a, cfg_s = active_cfg[where]
        reps_a, reps_s = scen[where][cfg_a], scen[where][cfg_s]
        n_rep = len(reps_a)
        jobs, tags = [], []
        for cfg, reps in ((cfg_a, reps_a), (cfg_s, reps_s)):
            jobs += [(p0, x) for x in reps]
            tags += [("healthy", cfg)] * n_rep
            for (f, j), p in params.items():
                jobs += [(p, x) for x in reps]
                tags += [(f, j, cfg)] * n_rep
        if confounders:
            lo, _, hi = temps[where]
            for t in (lo, hi):
                jobs += [(p0, pin_temperature(x, t)) for x in reps_a]
                tags += [("temp", t)] * n_rep
                if j30 is not None:
                    for f in faults:
                        jobs += [(params[(f, j30)], pin_temperature(x, t)) for x in reps_a]
                        tags += [("temp30", f, t)] * n_rep
            jobs += [(u, reps_a[0]) for u in units]
            tags += [("unit",)] * len(units)
        t0 = time.perf_counter()
        feats = simulate_features(jobs, where, settings, noise_keys[where])
        out.setdefault("sim_s", {})[where] = time.perf_counter() - t0
        out.setdefault("n_systems", {})[where] = len(jobs)
        tag_idx = {}
        for k, t in enumerate(tags):
            tag_idx.setdefault(t, []).append(k)

        def pick(tag):
            return {name: v[tag_idx[tag]] for name, v in feats.items()}

        for role, cfg in (("sweep", cfg_a), ("standby", cfg_s)):
            out[role][where] = {}
            h = pick(("healthy", cfg))
            for f in faults:
                rows = [h] + [pick((f, j, cfg)) for j in range(1, len(pcts))]
                out[role][where][f] = {name: np.stack([r[name] for r in rows]) for name in h}
        if confounders:
            h = pick(("healthy", cfg_a))
            out["temperature"][where] = {name: np.stack([pick(("temp", temps[where][0]))[name], h[name],
                                                         pick(("temp", temps[where][2]))[name]]) for name in h}
            out["units"][where] = pick(("unit",))
            if j30 is not None:
                lo, _, hi = temps[where]
                out["temperature_30"][where] = {
                    f: {name: np.stack([pick(("temp30", f, lo))[name], out["sweep"][where][f][name][j30],
                                        pick(("temp30", f, hi))[name]]) for name in h} for f in faults}
    return out


# ----------------------------------------------------------------------------------------------
# Figures


def _feature_arrays(raw: dict, role: str, where: str, fault: str, name: str, actuator: int = 0) -> np.ndarray:
    """``(n_pct, n_rep)`` values of feature ``name`` (its flight counterpart in flight)."""
    name = FLIGHT_FEATURE[name] if where == "flight" else name
    v = raw[role][where][fault][name]
    return v if name in PAIR_FEATURES else v[..., actuator]


def _interp(pcts, y, at: float) -> float:
    return float(np.interp(at, pcts, y))


def feature_figures(raw: dict, where: str, fault: str, name: str, integ_limit: float) -> dict:
    """The figures of one feature of one fault where (check or flight) (module doc)."""
    pcts = np.asarray(raw["pcts"])
    v = _feature_arrays(raw, "sweep", where, fault, name)
    mean = v.mean(axis=1)
    sig = mean - mean[0]
    dv = v - v[:1]  # paired differences
    sigma = float(np.sqrt(np.mean(np.var(v, axis=1, ddof=1)))) if v.shape[1] > 1 else float("nan")
    use_limit = name == "null_bias_a" or (where == "flight" and FLIGHT_FEATURE.get(name) == "i_mean_a")
    reference = integ_limit if use_limit else float(abs(mean[0]))
    rel = 100.0 * sig / reference
    fail_pct = 100.0 * failure_fractions()[fault]
    s_fail = _interp(pcts, sig, fail_pct)
    fname = FLIGHT_FEATURE[name] if where == "flight" else name
    unit = UNITS[fname]
    out = {
        "feature": fname, "unit": unit, "description": DESCRIPTION[fname],
        "healthy": float(mean[0]), "reference": reference,
        "reference_is": "integrator authority controller.integ_limit" if use_limit else "healthy value F(0)",
        "sensitivity_pct_per_pct": {"small": float(rel[1] / pcts[1]), "mean": float(rel[-1] / pcts[-1])},
        "noise_std": sigma,
        "signature_at_failure": s_fail,
        "snr_db": 20.0 * math.log10(abs(s_fail) / sigma) if sigma > 0 and s_fail != 0 else float("nan"),
        "paired_std_at_failure": float(np.std(dv[np.argmin(np.abs(pcts - fail_pct))], ddof=1)) if v.shape[1] > 1
        else float("nan"),
    }
    for at in (15.0, 30.0):
        out[f"change_at_{int(at)}pct"] = {"relative_pct": _interp(pcts, rel, at), "absolute": _interp(pcts, sig, at),
                                          "unit": unit}
    out["curve"] = {"pct": pcts.tolist(), "mean": mean.tolist(), "std": v.std(axis=1, ddof=1).tolist()
                    if v.shape[1] > 1 else [0.0] * len(pcts)}
    # confounders
    s15, s30 = abs(out["change_at_15pct"]["absolute"]), abs(out["change_at_30pct"]["absolute"])

    def ratios(x):
        return {"vs_15pct": abs(x) / s15 if s15 > 0 else float("inf"), "vs_30pct": abs(x) / s30 if s30 > 0 else float("inf")}

    conf = {}
    if where in raw["temperature"]:
        tq = np.asarray(raw["temperatures_k"][where])
        tv = raw["temperature"][where][fname]
        tv = tv if fname in PAIR_FEATURES else tv[..., 0]
        slope = float(np.polyfit(tq, tv.mean(axis=1), 1)[0])
        change = slope * (tq[2] - tq[0])
        conf["fluid_temperature"] = {
            "slope_per_degc": slope, "slope_pct_per_degc": 100.0 * slope / reference,
            "range_k": [float(tq[0]), float(tq[2])], "change_over_range": change, **ratios(change)}
        if fault in raw["temperature_30"].get(where, {}):
            t30 = raw["temperature_30"][where][fault][fname]
            t30 = (t30 if fname in PAIR_FEATURES else t30[..., 0]).mean(axis=1) - tv.mean(axis=1)
            s_slope = float(np.polyfit(tq, t30, 1)[0])
            conf["fluid_temperature"]["signature_30pct_slope_pct_per_degc"] = 100.0 * s_slope / abs(t30[1])
    if where in raw["units"]:
        uv = raw["units"][where][fname]
        uv = uv if fname in PAIR_FEATURES else uv[..., 0]
        sd = float(np.std(uv, ddof=1))
        conf["manufacturing"] = {"std": sd, "std_pct": 100.0 * sd / reference, "n_units": int(uv.shape[0]), **ratios(sd)}
    sb = {}
    if fname not in PAIR_FEATURES:
        v2 = _feature_arrays(raw, "sweep", where, fault, name, actuator=1).mean(axis=1)
        c2 = v2 - v2[0]
        sb["crosstalk"] = {"change_at_15pct": _interp(pcts, c2, 15.0), "change_at_30pct": _interp(pcts, c2, 30.0),
                           "vs_15pct": abs(_interp(pcts, c2, 15.0)) / s15, "vs_30pct": abs(_interp(pcts, c2, 30.0)) / s30}
    vs = _feature_arrays(raw, "standby", where, fault, name).mean(axis=1)
    cs = vs - vs[0]
    sb["faulty_in_standby"] = {"change_at_15pct": _interp(pcts, cs, 15.0), "change_at_30pct": _interp(pcts, cs, 30.0),
                               "vs_15pct": _interp(pcts, cs, 15.0) / out["change_at_15pct"]["absolute"],
                               "vs_30pct": _interp(pcts, cs, 30.0) / out["change_at_30pct"]["absolute"]}
    conf["standby"] = sb
    out["confounders"] = conf
    return out


SNR_DEFINITION = ("20*log10(|F(failure size) - F(0)| / sigma) [dB], F the feature's mean over the repeats, "
                  "sigma the pooled std of one reading over the repeats at each size (noise and scenario "
                  "randomness at a fixed fluid temperature); failure size = failure_fraction * critical")


def summarise(raw: dict) -> dict:
    """The JSON document (module doc) from the raw arrays of `run`."""
    integ_limit = float(nominal(jnp.float64).controller.integ_limit)
    crit, ff = raw["critical"], failure_fractions()
    doc = {"definitions": {
        "snr_db": SNR_DEFINITION,
        "sensitivity_pct_per_pct": "100*(F(s)-F(0))/reference per % of critical size: small = at the first swept "
                                   "size above 0, mean = at 100 % over 100",
        "confounder_ratio": "|confounder| / |F(s)-F(0)| at s = 15 % and 30 % of critical; temperature: change over "
                            "the 5-95 % range of the fleet's fluid temperatures; manufacturing: 1-sigma over the units",
        "pct": "size in % of the mode's critical size (crack: a_c, failure at 30 %; demagnetization: loss of "
               "control, failure at 80 %; jet pipe: null bias = integrator authority; backlash: limit)",
    }, "settings": {"pcts": list(raw["pcts"]), "n_keys": raw["n_keys"], "n_units": raw["n_units"],
                    "temperatures_k": raw["temperatures_k"], "n_systems": raw.get("n_systems"),
                    "sim_s": raw.get("sim_s")}, "faults": {}}
    for f in raw["faults"]:
        primary, alts = FEATURES[f]
        entry = {"critical_size": crit[f], "size_unit": SIZE_UNITS[f], "failure_fraction": ff[f]}
        per = {w: feature_figures(raw, w, f, primary, integ_limit) for w in raw["sweep"]}
        entry["feature"] = primary
        entry["description"] = DESCRIPTION[primary]
        entry["unit"] = UNITS[primary]
        c = per["check"]
        entry["sensitivity_pct_per_pct"] = c["sensitivity_pct_per_pct"]
        entry["snr_check_db"] = c["snr_db"]
        entry["snr_flight_db"] = per["flight"]["snr_db"] if "flight" in per else None
        entry["change_at_15pct"] = c["change_at_15pct"]
        entry["change_at_30pct"] = c["change_at_30pct"]
        entry["confounders"] = {w: per[w]["confounders"] for w in per}
        entry["check"] = c
        if "flight" in per:
            entry["flight"] = per["flight"]
        entry["alternatives"] = {a: {w: feature_figures(raw, w, f, a, integ_limit) for w in raw["sweep"]} for a in alts}
        doc["faults"][f] = entry
    return doc


def plot(doc: dict, out_dir: Path) -> list[Path]:
    """One PNG per fault: the feature (check and flight) against % of critical size, mean ± σ."""
    from ehsa_jax.plots._backend import plt

    paths = []
    for f, e in doc["faults"].items():
        wheres = [w for w in ("check", "flight") if w in e]
        fig, axes = plt.subplots(1, len(wheres), figsize=(5.2 * len(wheres), 3.8), squeeze=False)
        for ax, w in zip(axes[0], wheres):
            c = e[w]["curve"]
            x, m, s = np.asarray(c["pct"]), np.asarray(c["mean"]), np.asarray(c["std"])
            ax.plot(x, m, "o-", color="C0", label="mean")
            ax.fill_between(x, m - s, m + s, color="C0", alpha=0.25, label="±1σ (repeats)")
            ax.axvline(100.0 * e["failure_fraction"], color="C3", ls="--", lw=1, label="failure")
            ax.set_xlabel(f"{f} size [% of critical = {e['critical_size']:.4g} {e['size_unit']}]")
            ax.set_ylabel(f"{e[w]['feature']} [{e[w]['unit']}]")
            ax.set_title(f"{w}: {e[w]['feature']}, SNR {e[w]['snr_db']:.1f} dB", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        p = out_dir / f"{f}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def records(doc: dict) -> list[dict]:
    """Flat records (one per fault and metric) in the style of the benchmark driver."""
    out = []
    for f, e in doc["faults"].items():
        u = e["unit"]
        rows = [("sensitivity_small_pct_per_pct", e["sensitivity_pct_per_pct"]["small"], "%/%"),
                ("sensitivity_mean_pct_per_pct", e["sensitivity_pct_per_pct"]["mean"], "%/%"),
                ("snr_check_db", e["snr_check_db"], "dB"),
                ("snr_flight_db", e["snr_flight_db"] if e["snr_flight_db"] is not None else float("nan"), "dB"),
                ("change_at_15pct_rel", e["change_at_15pct"]["relative_pct"], "%"),
                ("change_at_15pct_abs", e["change_at_15pct"]["absolute"], u),
                ("change_at_30pct_rel", e["change_at_30pct"]["relative_pct"], "%"),
                ("change_at_30pct_abs", e["change_at_30pct"]["absolute"], u)]
        for w, conf in e["confounders"].items():
            if "fluid_temperature" in conf:
                rows.append((f"{w}_temperature_vs_15pct", conf["fluid_temperature"]["vs_15pct"], "-"))
            if "manufacturing" in conf:
                rows.append((f"{w}_manufacturing_vs_15pct", conf["manufacturing"]["vs_15pct"], "-"))
            if "crosstalk" in conf["standby"]:
                rows.append((f"{w}_standby_crosstalk_vs_15pct", conf["standby"]["crosstalk"]["vs_15pct"], "-"))
            rows.append((f"{w}_faulty_in_standby_vs_15pct", conf["standby"]["faulty_in_standby"]["vs_15pct"], "-"))
        out += [{"section": "fault_signatures", "fault": f, "feature": e["feature"], "metric": m, "value": v, "unit": un}
                for m, v, un in rows]
    return out


def table(recs: list[dict]) -> str:
    lines = [f"{'fault':<17}{'feature':<18}{'metric':<36}{'value':>12}  unit"]
    for r in recs:
        lines.append(f"{r['fault']:<17}{r['feature']:<18}{r['metric']:<36}{r['value']:>12.4g}  {r['unit']}")
    return "\n".join(lines)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/fault_signatures", help="output folder")
    ap.add_argument("--quick", action="store_true", help="reduced sweep (5 sizes, 2 keys, 8 units)")
    ap.add_argument("--keys", type=int, default=None, help="check scenarios per size (default 4, quick 2)")
    ap.add_argument("--units", type=int, default=None, help="units of the manufacturing spread (default 20, quick 8)")
    args = ap.parse_args(argv)
    for name, v in (("--keys", args.keys), ("--units", args.units)):
        if v is not None and v < 2:
            ap.error(f"{name} = {v}: at least 2 (a standard deviation needs two)")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    raw = run(quick=args.quick, n_keys=args.keys, n_units=args.units)
    doc = summarise(raw)
    doc["settings"]["wall_s"] = time.perf_counter() - t0
    doc["settings"]["quick"] = args.quick
    (out_dir / "fault_signatures.json").write_text(json.dumps(_jsonable(doc), indent=1))
    plot(doc, out_dir)
    recs = records(doc)
    for r in recs:
        print(json.dumps(r, default=float), flush=True)
    print()
    print(table(recs))
    print(f"\nwrote {out_dir / 'fault_signatures.json'} and {len(doc['faults'])} figures in {doc['settings']['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
