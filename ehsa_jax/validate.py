"""`ehsa-jax validate`: the validation responses of docs/model.md §4 against their targets.

Writes ``DIR/validation.json`` (every figure in SI units unless its name says otherwise, each
check with its target range, the source of that range, a pass flag, and ``all_pass``) and one PNG
per response.

Every check compares the simulation with something it does not contain: a source's number
(docs/model.md §N, the paper §N, a datasheet tag such as S1), or a figure computed here by hand
from the configuration (orifice law, series stiffness, configured gain). A check whose nominal
result is fixed by construction (the flow-gain symmetry of a symmetric valve) is also run on a
configuration where it must detect something (a valve with one lapped edge) against an
independently computed expectation.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import responses as R
from . import simulate as sim
from .model import torque_motor as tmo
from .params import PairParams

RATED = 8.0e-3  # A, rated servo current (docs/model.md §0)
LOOP_GAIN = 30.0  # 1/s, K_p K_v of the nominal loop (docs/model.md §0)
# S1's lap option (docs/model.md §2 "Spool": laps 0, option 23.4 µm), put on edge PA alone for the
# flow-gain symmetry check.
LAP_OPTION = 23.4e-6  # m


def _check(value, lo, hi, note="", source=""):
    ok = bool(np.isfinite(value) and lo <= value <= hi)
    return {"value": float(value), "target": [lo, hi], "pass": ok, "note": note, "source": source}


def _key(key):
    """A typed PRNG key: raw ``uint32[2]`` keys are wrapped, typed keys pass through."""
    if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        return key
    return jax.random.wrap_key_data(jnp.asarray(key, jnp.uint32))


def _actuator(params: PairParams, index: int = 0):
    return jax.tree.map(lambda a: a[index], params.actuators)


# ------------------------------------------------------------------------------------------
# Hand formulas (numpy, from the configuration only)


def hand_metering_flow(params: PairParams, x_v, p1, *, mode_area=None, cond: R.Conditions = R.Conditions(),
                       actuator: int = 0):
    r"""Flow into chamber 1 by the turbulent orifice law with the series areas, written out by hand [m³/s].

    Q1 = Q_PA − Q_AT, Q_e = C_d A_eff,e sqrt(2 |Δp_e| / ρ) sign(Δp_e), with the edge opening
    o_PA = sqrt(max(x_v − u_PA, 0)² + c_r²), o_AT = sqrt(max(−x_v − u_AT, 0)² + c_r²), A_e = w o_e in
    series with the passage and the mode-valve port, 1/A_eff² = 1/A_e² + 1/A_passage² + 1/A_mode²
    (docs/model.md §1.5), Δp_PA = p_s − p1, Δp_AT = p1 − p_r, ρ(T) = ρ_ref (1 − α_T (T − T_ref)).

    Independent of the model's code: no ramp smoothing and no laminar transition, which matter only
    within ``ramp_eps`` (0.5 µm) of an edge and below Δp_tr (≈ 1 MPa at the 5 µm null opening, 0.1 %
    of the null leak at 17 MPa).

    **Arguments:** spool position ``x_v`` [m] and chamber pressure ``p1`` [Pa] (scalars or arrays),
    ``mode_area`` [m²] (default: the open mode-valve port area).
    """
    ap = _actuator(params, actuator)
    mt, hy, fl = ap.metering, ap.hydraulics, params.fluid
    w, c, cd = float(mt.width), float(mt.clearance), float(mt.cd)
    u_pa, u_at = float(mt.laps[0]), float(mt.laps[1])
    a_mode = float(ap.mode_valve.port_area) if mode_area is None else mode_area
    rho = float(fl.rho_ref) * (1.0 - float(fl.expansion) * (cond.temp - float(fl.temp_ref)))
    inv_path = 1.0 / float(hy.passage_area) ** 2 + 1.0 / np.maximum(a_mode, 1e-12) ** 2
    x_v = np.asarray(x_v, float)

    def edge(opening, dp):
        a_e = w * opening
        a_eff = 1.0 / np.sqrt(1.0 / a_e**2 + inv_path)
        return cd * a_eff * np.sign(dp) * np.sqrt(2.0 * np.abs(dp) / rho)

    o_pa = np.hypot(np.maximum(x_v - u_pa, 0.0), c)
    o_at = np.hypot(np.maximum(-x_v - u_at, 0.0), c)
    return edge(o_pa, cond.p_s - p1) - edge(o_at, p1 - cond.p_r)


def _series(*elements):
    """Series combination of Kelvin elements k + c s as a rational stiffness (numerator, denominator) in s."""
    polys = [np.array([c, k], float) for k, c in elements]
    num = np.array([1.0])
    for q in polys:
        num = np.polymul(num, q)
    den = np.array([0.0])
    for j in range(len(polys)):
        term = np.array([1.0])
        for i, q in enumerate(polys):
            if i != j:
                term = np.polymul(term, q)
        den = np.polyadd(den, term)
    return num, den


def hand_surface_mode(params: PairParams, *, standby_seals: str = "sliding", cond: R.Conditions = R.Conditions()):
    r"""First surface mode from the series stiffnesses of docs/model.md §1.7, by hand [Hz].

    Each path from the surface to the airframe is a chain of Kelvin elements k + c s in series:
    connection (k_sa, c_sa), rod-to-body, mount (k_st, c_st). Rod to body is, for the active
    actuator, the oil column k_h = β_e A² (1/V1 + 1/V2) at the null pressure (chambers centred,
    passage volume included) with the seals' bristle σ0 and viscous σ_v in parallel; for the standby
    actuator, whose chambers are joined through the damping orifice, a dashpot c = c_d + σ_v
    (``standby_seals="sliding"``) or that dashpot with the bristle spring σ0 (``"stuck"``). With
    the surface mass M = J / r_h² and c_ext the mode is the oscillatory root of lowest frequency of
    M s² + c_ext s + K_active(s) + K_standby(s) = 0. Rod and body masses (≤ 42 kg against 7.4 t) are
    neglected.
    """
    from .model import hydraulics as hyd

    a0, a1 = _actuator(params, 0), _actuator(params, 1)
    hy = a0.hydraulics
    p_m = 0.5 * (cond.p_s + cond.p_r)
    beta = float(hyd.bulk_modulus(params.fluid, p_m, cond.temp))
    v1, v2 = (float(v) for v in hyd.chamber_volumes(hy, 0.0))
    area = float(hy.piston_area)
    k_h = beta * area**2 * (1.0 / v1 + 1.0 / v2)
    me0, me1 = a0.mechanics, a1.mechanics
    n_a, d_a = _series((float(me0.k_sa), float(me0.c_sa)),
                       (k_h + float(a0.seals.sigma0), float(a0.seals.viscous)),
                       (float(me0.k_mount), float(me0.c_mount)))
    s0 = float(a1.seals.sigma0) if standby_seals == "stuck" else 0.0
    c = float(a1.mode_valve.c_damp) + float(a1.seals.viscous)
    n_s, d_s = _series((float(me1.k_sa), float(me1.c_sa)), (s0, c), (float(me1.k_mount), float(me1.c_mount)))
    m = float(params.surface.inertia) / float(params.surface.horn) ** 2
    c_ext = float(params.surface.c_ext)
    poly = np.polyadd(np.polymul([m, c_ext, 0.0], np.polymul(d_a, d_s)),
                      np.polyadd(np.polymul(n_a, d_s), np.polymul(n_s, d_a)))
    roots = np.roots(poly)
    osc = roots[roots.imag > 1e-9 * np.abs(roots)]
    if len(osc) == 0:
        return math.nan
    return float(np.min(np.abs(osc)) / (2 * np.pi))


# ------------------------------------------------------------------------------------------
# Servo-valve alone


def flow_gain(params: PairParams, n: int = 41):
    """No-load flow gain curve over ±rated current: currents [A], spool [m], flow [m³/s], linearity and symmetry [%]."""
    cur = np.linspace(-RATED, RATED, n)
    xv, q = R.valve_static(params, cur)
    q = np.asarray(q)
    slope = np.sum(cur * q) / np.sum(cur * cur)
    q_rated = slope * RATED
    linearity = 100.0 * np.max(np.abs(q - slope * cur)) / abs(q_rated)
    symmetry = _symmetry(cur, q)
    # Null region: gain within ±5 % of rated current against the overall gain.
    near = np.abs(cur) <= 0.05 * RATED + 1e-12
    null_gain = np.sum(cur[near] * q[near]) / np.sum(cur[near] ** 2)
    return dict(current=cur, x_v=np.asarray(xv), q=q, gain=slope, linearity=linearity, symmetry=symmetry,
                null_gain_ratio=null_gain / slope)


def _symmetry(cur, q):
    """max |Q(+i) − |Q(−i)|| over the curve, % of the best-line flow at rated current (curve symmetric in i)."""
    slope = np.sum(cur * q) / np.sum(cur * cur)
    pos, neg = q[cur > 0], -q[cur < 0][::-1]
    return 100.0 * np.max(np.abs(pos - neg)) / abs(slope * RATED)


def lapped_symmetry(params: PairParams, lap: float = LAP_OPTION, n: int = 21):
    r"""Flow-gain symmetry of the valve with edge PA lapped by ``lap`` [m], measured and expected [%].

    Measured: the flow-gain curve of `flow_gain` on that valve. Expected: the same symmetry figure
    from `hand_metering_flow` at the measured spool positions with both chambers at the null
    pressure. A lap on PA delays Q(+i) only, by w·lap of opening: expected ≈ 100 C_d w lap
    sqrt((p_s − p_r)/ρ) / Q_rated (the open-edge slope times the lap, against the best-line flow at
    rated current), ≈ 3.4 % for S1's 23.4 µm option.
    """
    laps = params.actuators.metering.laps.at[:, 0].set(lap)
    lapped = eqx.tree_at(lambda p: p.actuators.metering.laps, params, laps)
    cur = np.linspace(-RATED, RATED, n)
    xv, q = R.valve_static(lapped, cur)
    xv = np.asarray(xv)
    measured = _symmetry(cur, np.asarray(q))
    p_m = 0.5 * (R.P_S + R.P_R)
    expected = _symmetry(cur, hand_metering_flow(lapped, xv, p_m))
    return dict(current=cur, x_v=xv, q=np.asarray(q), measured=measured, expected=expected, lap=lap)


def pressure_gain(params: PairParams, n: int = 81, span: float = 0.05):
    """Blocked-port load pressure vs current near null; slope between ±40 % p_s [% p_s per % rated]."""
    cur = np.linspace(-span * RATED, span * RATED, n)
    xv, _ = R.valve_static(params, cur)
    p1, p2 = R.blocked_pressures(params, xv)
    dp = np.asarray(p1 - p2) / R.P_S * 100.0
    up = np.nonzero(dp >= 40.0)[0]
    dn = np.nonzero(dp <= -40.0)[0]
    if len(up) and len(dn):
        i_hi, i_lo = up[0], dn[-1]
        hi = np.interp(40.0, dp[i_hi - 1:i_hi + 1], cur[i_hi - 1:i_hi + 1])
        lo = np.interp(-40.0, dp[i_lo:i_lo + 2], cur[i_lo:i_lo + 2])
        slope = 80.0 / ((hi - lo) / RATED * 100.0)
    else:
        slope = float("nan")
    return dict(current=cur, dp_pct=dp, slope=slope)


def valve_frequency(params: PairParams, n: int = 30):
    """Q/i at ±25 % and ±100 % rated current, 1–500 Hz: bandwidth (−3 dB) and 90° phase frequency [Hz]."""
    f = np.geomspace(1.0, 500.0, n)
    out = {"freq": f}
    for name, amp in (("25", 0.25 * RATED), ("100", RATED)):
        g, ph = R.frequency_response(params, f, amp)
        out[f"gain_{name}"] = np.asarray(g)
        out[f"phase_{name}"] = np.asarray(ph)
    out["bw_3db"] = R.crossing(f, out["gain_25"], -3.0)
    out["phase90"] = R.crossing(f, out["phase_25"], -90.0)
    return out


# ------------------------------------------------------------------------------------------
# Whole pair


def closed_loop(params: PairParams, key, *, solver: str = sim.SOLVER, dt: float = sim.DT):
    """Steps (1 mm, 20 mm) and 2 Hz sines (2 mm, 30 mm) in closed loop, in one batch (``dt``: maximum step [s])."""
    specs = [("step_small", "step", 1.0e-3), ("step_large", "step", 20.0e-3),
             ("sine_small", "sine", 2.0e-3), ("sine_large", "sine", 30.0e-3)]
    cmds = []
    for _, kind, amp in specs:
        c, t = (R.step_command(params, amp, duration_s=1.5) if kind == "step" else R.sine_command(params, amp, duration_s=1.5))
        cmds.append(c)
    inputs = [R.command_inputs(params, c) for c in cmds]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *inputs)
    keys = jax.random.split(_key(key), len(specs))
    res = sim.simulate_batch(params, batch, keys, solver=solver, dt=dt)
    out = {}
    for k, (name, kind, amp) in enumerate(specs):
        y = np.asarray(res.virtual["y_rel"][k, :, 0])
        out[name] = dict(t=np.asarray(t), cmd=np.asarray(cmds[k]), y=y, amp=amp, kind=kind,
                         failed=bool(res.failed[k]))
    return out


def design_loop_gain(params: PairParams) -> float:
    """The loop gain K_p K_v [1/s] the controller was configured for (``controller.loop_gain``, else 30 1/s)."""
    k = getattr(params.controller, "loop_gain", None)
    return LOOP_GAIN if k is None else float(k)


def loop_gain(params: PairParams, key, *, currents=(0.06, 0.08, 0.10, 0.12, 0.15), duration_s: float = 0.6,
              t_start: float = 0.05, window_s: float = 0.3):
    r"""Realised small-signal loop gain K = dv/de of the position loop, from steady ramps [1/s].

    Each command ramps at a constant rate v_k from ``t_start``. Once the transient has decayed
    (≥ 7 closed-loop time constants) the rod follows at v_k with a constant following error e_k,
    the error the ECU sees (x_cmd − its LVDT reading), averaged with the rod velocity over the last
    ``window_s``. K is the slope of the least-squares line v = K e + b through the ramps: the
    incremental gain, the closed-loop counterpart of K_p dv/di. In this steady state the loop's lags
    (ECU delay, DAC hold, LVDT filter, spool loop) do not enter, unlike v/e or 1/τ in a step, where
    they bias the estimate by ≈ K·T_lag ≈ 13 %; and the constant part of the load (Coulomb seal
    friction of both actuators) goes into the intercept b. The rates are chosen so that the current
    K_p e spans ``currents`` (fractions of the rated current) at the design gain: 6–15 % around the
    small-signal current of the configured K_v (10 %, `ehsa_jax.model.gains`), where the metering
    edge is open (x_v ≫ the 5 µm clearance). The integrator is switched off (K_i = 0): its corner
    K_i/K_p ≈ 0.07 rad/s is not part of the loop gain, but over the run it would add ≈ 1 % to the
    current.

    **Returns:** dict with ``gain`` [1/s] (the slope), ``secant`` = v/e of each ramp [1/s],
    ``rates`` [m/s], ``errors`` [m], ``velocities`` [m/s], ``currents`` [A], ``k_v`` = Σv/Σi [(m/s)/A].
    """
    quiet = eqx.tree_at(lambda p: p.controller.k_i, params, jnp.zeros_like(params.controller.k_i))
    k_p = float(params.controller.k_p)
    rates = design_loop_gain(params) * np.asarray(currents) * RATED / k_p
    n = round(duration_s * params.controller.rate_hz)
    t = np.arange(n) / params.controller.rate_hz
    cmds = [jnp.asarray(np.where(t >= t_start, r * (t - t_start), 0.0), params.dtype) for r in rates]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *[R.command_inputs(quiet, c) for c in cmds])
    res = sim.simulate_batch(quiet, batch, jax.random.split(_key(key), len(rates)))
    win = t >= t[-1] - window_s
    x_meas = np.asarray(res.signals["lvdt"][:, :, 0])
    e = np.mean(np.stack([np.asarray(c) for c in cmds])[:, win] - x_meas[:, win], axis=1)
    v = np.mean(np.asarray(res.virtual["v_rel"][:, win, 0]), axis=1)
    i = np.mean(np.asarray(res.i_cmd[:, win, 0]), axis=1)
    slope, icpt = np.polyfit(e, v, 1)
    return dict(gain=float(slope), intercept=float(icpt), secant=v / e, rates=rates, errors=e, velocities=v,
                currents=i, k_v=float(np.sum(v) / np.sum(i)), failed=bool(np.any(np.asarray(res.failed))))


def step_rise_rate(t, y, amplitude, t_step):
    """1/τ of a step, τ the 63 % rise time with linear interpolation between samples [1/s]."""
    t = np.asarray(t)
    y = np.asarray(y) / amplitude
    level = 1.0 - np.exp(-1.0)
    k = np.nonzero((t >= t_step) & (y >= level))[0]
    if len(k) == 0 or k[0] == 0:
        return math.nan
    k = k[0]
    t63 = t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1])
    return float(1.0 / (t63 - t_step))


def _open_loop(params, key, currents, k_load, duration_s):
    n = round(duration_s * params.controller.rate_hz)
    cmd = jnp.zeros((n,), params.dtype)
    inputs = [R.command_inputs(params, cmd, k_load=k_load) for _ in currents]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *inputs)
    cur = jnp.stack([jnp.zeros((n, 2), params.dtype).at[:, 0].set(c) for c in currents])
    res = sim.simulate_batch(params, batch, jax.random.split(_key(key), len(currents)), current=cur)
    t = np.arange(n) / params.controller.rate_hz
    return t, res


def no_load(params: PairParams, key, *, reference: PairParams | None = None, duration_s: float = 0.25,
            window=(0.12, 0.22)):
    r"""No-load rod velocity at rated current against two independent predictions, and the spool position.

    The active actuator runs open loop at rated current, the surface free (k_load = 0; the standby
    actuator damps it as in service). Measured: v = slope of the rod position over ``window`` [s],
    with the mean spool position x_v, chamber pressures and mode-valve opening there.

    - ``v_theory``: `hand_metering_flow` of the ``reference`` configuration (default ``params``) at
      the measured x_v, p1 and mode opening, less the piston leakage K_li (p1 − p2), over A (the
      chamber continuity in steady motion). Tests the simulated flow, chambers and piston against
      the orifice law written out by hand (a simulated flow gain that departs from the reference's
      metering geometry fails); it does not see the spool position, reported below.
    - ``v_kv``: K_v × i_rated with K_v = K/K_p the velocity gain the controller was configured with
      (K = `design_loop_gain`). K_v is a small-signal slope (10 % rated, `ehsa_jax.model.gains`)
      and the series passage and mode-valve areas flatten the flow curve towards rated current, so
      this is an upper bound of the no-load rate; reported, not checked.

    Spool position: ``x_v`` against the stroke ``x_max`` (docs/model.md §1.9 and §2 take the no-load
    rate at x_v,max) and the torque balance without flow force, x_v = K_t i / (r_f k_w) (the spool
    position at stall, where no flow passes); the flow force takes the difference.
    """
    t, res = _open_loop(params, key, [RATED], 0.0, duration_s)
    win = (t >= window[0]) & (t <= window[1])
    vr = res.virtual

    def mean(name):
        return float(np.mean(np.asarray(vr[name][0, win, 0])))

    v = np.asarray(vr["v_rel"][0, :, 0])
    y = np.asarray(vr["y_rel"][0, :, 0])
    v_meas = float(np.polyfit(t[win], y[win], 1)[0])
    xv, p1, p2, s_open = mean("x_spool"), mean("p1"), mean("p2"), mean("mode_open")
    ap = _actuator(params)
    ref = params if reference is None else reference
    ar = _actuator(ref)
    q = float(hand_metering_flow(ref, xv, p1, mode_area=s_open * float(ar.mode_valve.port_area)))
    v_theory = (q - float(ar.hydraulics.leak_internal) * (p1 - p2)) / float(ar.hydraulics.piston_area)
    k_v = design_loop_gain(params) / float(params.controller.k_p)
    k_t, _ = tmo.torque_constants(ap.torque_motor, R.TEMP)
    fs = ap.first_stage
    xv_torque = float(k_t) * RATED / (float(fs.r_f) * float(fs.k_w))
    return dict(t=t, v=v, v_meas=v_meas, v_theory=v_theory, v_kv=k_v * RATED, k_v_configured=k_v,
                x_v=xv, x_max=float(ap.spool.x_max), x_v_torque_balance=xv_torque, dp_load=p1 - p2)


def stall(params: PairParams, key, *, duration_s: float = 0.6, tail_s: float = 0.05, rate_bound: float = 0.01):
    r"""Stall force at rated current with the surface blocked, run to steady state.

    Open loop at rated current against a 1e10 N/m load spring. The force rises as the valve fills
    the chamber through the compliance of the mount, connection and oil (≈ 26 mm of rod travel at
    7.5e6 N/m) with a flow that vanishes as p1 → p_s, so the approach is slow: 99 % at ≈ 0.32 s.

    - Settled value F_∞: the mean over the last ``tail_s`` of the run.
    - Settled when |dF/dt| (slope of a line fitted over the last ``tail_s``) ≤ ``rate_bound`` · F_∞
      per second, i.e. the force would move by ≤ 0.1 % in another 0.1 s. A run that stops on the rise
      (0.3 s: 250 kN/s, 1.3 F_∞/s) is flagged as not settled.
    - t99: the first time after which F stays ≥ 0.99 F_∞.

    Reported for the force delivered to the surface (the connection force F_c, what a stall-load
    figure means) and for the hydraulic force A (p1 − p2). The model loses nothing to leakage at
    stall (the piston leak, 3.4e-6 m³/s, passes the open metering edge with a negligible drop) and
    holds the pressure-loaded seal friction (≈ F_C ≈ 3.7 kN, 1.9 %) between the two: it reaches
    A (p_s − p_r) hydraulically and 98.1 % of it at the surface. The source's stall load, 180 kN of
    196 kN (S1, docs/model.md §2), is 91.8 %: the remaining ≈ 6 % (≈ 3 MPa of load pressure) is not
    in the model, which imposes p_s and p_r at the valve ports (no supply and return line losses,
    no rating margin).
    """
    t, res = _open_loop(params, key, [RATED], 1.0e10, duration_s)
    out = dict(t_stall=t, stall_theory=float(_actuator(params).hydraulics.piston_area) * (R.P_S - R.P_R))
    tail = t >= t[-1] - tail_s + 1e-12
    for name, key_ in (("f_conn", "stall"), ("f_hyd", "stall_hydraulic")):
        f = np.asarray(res.virtual[name][0, :, 0])
        f_inf = float(np.mean(f[tail]))
        rate = float(np.polyfit(t[tail], f[tail], 1)[0])
        below = np.nonzero(f < 0.99 * f_inf)[0]
        if len(below) == 0:
            t99 = 0.0
        elif below[-1] + 1 < len(t):
            t99 = float(t[below[-1] + 1])
        else:
            t99 = math.nan  # still below at the end of the run
        out[key_] = f_inf
        out[f"{key_}_rate"] = rate
        out[f"{key_}_rel_rate"] = abs(rate) / max(abs(f_inf), 1e-300)
        out[f"{key_}_t99"] = t99
        out[f"{key_}_settled"] = bool(abs(rate) <= rate_bound * abs(f_inf))
    out["f_stall_t"] = np.asarray(res.virtual["f_conn"][0, :, 0])
    out["f_stall_hyd_t"] = np.asarray(res.virtual["f_hyd"][0, :, 0])
    out["rate_bound"] = rate_bound
    return out


def no_load_and_stall(params: PairParams, key):
    """`no_load` and `stall` in one dict (the stall with its own key)."""
    k1, k2 = jax.random.split(_key(key))
    out = no_load(params, k1)
    out.update(stall(params, k2))
    return out


def standby_damping(params: PairParams, key, currents=(1.0e-3, 2.0e-3, 3.0e-3, 4.0e-3)):
    """Standby actuator force vs its rod velocity while the active actuator drives the surface."""
    t, res = _open_loop(params, key, list(currents), 0.0, 0.3)
    win = (t >= 0.15) & (t <= 0.28)
    def mean(name, k):
        return np.mean(np.asarray(res.virtual[name][k, win, 1]))

    v = np.array([mean("v_rel", k) for k in range(len(currents))])
    # The damping orifice's force is the chamber pressure difference on the piston; the force
    # on the surface adds the seal friction (Coulomb + viscous sigma_v).
    f_orifice = -np.array([mean("f_hyd", k) for k in range(len(currents))])
    f_total = -np.array([mean("f_conn", k) for k in range(len(currents))])
    slope, icpt = np.polyfit(v, f_orifice, 1)
    slope_t, icpt_t = np.polyfit(v, f_total, 1)
    return dict(v=v, f=f_orifice, f_total=f_total, slope=float(slope), intercept=float(icpt),
                slope_total=float(slope_t), intercept_total=float(icpt_t))


def surface_mode(params: PairParams):
    r"""First surface mode of the linearised plant, standby seals sliding and stuck [Hz].

    The linearisation at rest (`responses.surface_modes`) sees each seal's bristle as a spring σ0
    between rod and body. For the standby actuator, whose chambers are joined through the damping
    orifice, that spring is the only stiffness in its path: with the nominal σ0 = 2e7 N/m (chosen
    for the 1e-4 s step, not measured) it makes the standby actuator a structural strut and lifts the
    mode from ≈ 5.1 Hz to ≈ 6.6 Hz. The check uses the **sliding** value: in service the surface
    moves by millimetres and the standby seals slide (their bristle deflection saturates at
    z = F_S/σ0 ≈ 33 µm), so the standby actuator acts as the damper of the paper §4, and the
    structural estimate of docs/model.md §1.7 (5.0 Hz) is the active path alone. The stuck value
    applies to vibration below ≈ 33 µm at the rod and is reported.

    **Returns:** dict with ``sliding`` / ``stuck`` (each: freq, zeta, share arrays and the index of
    the surface mode) and the hand estimates `hand_surface_mode` of both.
    """
    out = {}
    for name in ("sliding", "stuck"):
        freq, zeta, share = R.surface_modes(params, standby_seals=name)
        k = int(np.argmax(share)) if len(share) else -1
        out[name] = dict(freq=freq, zeta=zeta, share=share, k=k,
                         hz=float(freq[k]) if k >= 0 else math.nan, damping=float(zeta[k]) if k >= 0 else math.nan)
        out[f"hand_{name}"] = hand_surface_mode(params, standby_seals=name)
    return out


def solver_error(params: PairParams, key, *, solver: str = sim.SOLVER):
    """Largest rod-position error of ``solver`` at the default step against the reference (RK4 at dt/100),
    relative to the command amplitude, over the closed-loop validation responses."""
    a = closed_loop(params, key, solver=solver)
    b = closed_loop(params, key, solver="reference")
    errs = {name: float(np.max(np.abs(a[name]["y"] - b[name]["y"])) / a[name]["amp"]) for name in a}
    return max(errs.values()), errs, a, b


# Sources of the target ranges.
SRC = {
    "lin": "docs/model.md §4.2 (ARP490, S20): linear within ±10 % over rated",
    "sym": "docs/model.md §4.2 (ARP490, S20): symmetric within 10 %",
    "pg": "docs/model.md §4.3 (S15): >= 30 % p_s per 1 % i_r, typ. 60-80; upper bound a sanity limit [EST]",
    "bw": "docs/model.md §4.1 (S14, EST) and §0: -3 dB at 100-200 Hz, spool loop ≈ 150 Hz",
    "ph90": "docs/model.md §4.1 (S14, EST): 90° at 100-200 Hz for small aerospace valves; 250 Hz allows the first-stage lag",
    "step": "docs/model.md §4.5 (EST): tau ≈ 1/(K_p K_v) ≈ 25-60 ms, overshoot < 5 %",
    "sine": "docs/model.md §4.6 (EST): gain 0.9-1.0, lag 15-40° at <= 5 % stroke",
    "loop": "docs/model.md §0: K_p K_v ≈ 30 1/s",
    "v_range": "docs/model.md §2 (EST 80-150 mm/s at the rod; DER 0.27 m/s at x_v,max)",
    "stall": "docs/model.md §2 (S1): stall load 180 kN of A Δp = 196 kN (0.918); at most A (p_s - p_r)",
    "damp": "paper §4, docs/model.md §1.6: laminar damping orifice F = c_d v, c_d = 5e4 N s/m (§0)",
    "sb_force": "docs/model.md §4.7 (EST): standby force <= 5-10 % of stall at max rate",
    "mode": "docs/model.md §0 (5-7 Hz surface mode) and §1.7 (DER: 5.0 Hz at k_st = 1.25e7, 6.6 Hz at 5e7)",
    "solver": "docs/model.md §0 (stiffness): fixed 1e-4 s step within 1 % of a tight reference",
}


def run(params: PairParams, key, out_dir: str | Path, *, figures: bool = True, solver_study: bool = True,
        progress=print) -> dict:
    """Run every validation response, write ``validation.json`` (and figures) to ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = jax.random.split(_key(key), 5)
    t0 = time.time()
    checks: dict[str, dict] = {}
    res: dict[str, float] = {}

    progress("flow gain ...")
    fg = flow_gain(params)
    res["flow_gain_m3_s_per_A"] = fg["gain"]
    checks["flow_gain_linearity_pct"] = _check(fg["linearity"], 0.0, 10.0, "max deviation from the best line, % of rated flow", SRC["lin"])
    checks["flow_gain_symmetry_pct"] = _check(fg["symmetry"], 0.0, 10.0, "|Q(+i)| vs |Q(-i)|, % of rated flow", SRC["sym"])
    res["null_gain_ratio"] = fg["null_gain_ratio"]
    ls = lapped_symmetry(params)
    res["flow_gain_symmetry_lapped_pct"] = ls["measured"]
    res["flow_gain_symmetry_lapped_expected_pct"] = ls["expected"]
    checks["flow_gain_symmetry_lapped_error_pct"] = _check(
        abs(ls["measured"] - ls["expected"]), 0.0, 0.25,
        f"edge PA lapped {ls['lap'] * 1e6:.1f} µm: measured vs hand orifice law (expected {ls['expected']:.2f} %), "
        "percentage points; 0.25 = 10 % of the expected asymmetry",
        "S1 lap option 23.4 µm (docs/model.md §2); hand law docs/model.md §1.5")

    progress("pressure gain ...")
    pg = pressure_gain(params)
    checks["pressure_gain_pct_ps_per_pct_current"] = _check(pg["slope"], 30.0, 300.0, "secant between ±40 % p_s (typ. 60-80)", SRC["pg"])

    progress("servo-valve frequency response ...")
    fr = valve_frequency(params)
    checks["sv_bandwidth_minus3dB_hz"] = _check(fr["bw_3db"], 100.0, 200.0, "±25 % rated current", SRC["bw"])
    checks["sv_phase90_hz"] = _check(fr["phase90"], 100.0, 250.0, "±25 % rated current", SRC["ph90"])

    progress("closed-loop steps and sines ...")
    cl = closed_loop(params, keys[0])
    tau, ovs = R.step_metrics(cl["step_small"]["t"], cl["step_small"]["y"], 1.0e-3, 0.05)
    checks["step_small_time_constant_s"] = _check(tau, 0.025, 0.060, "63 % rise time of a 1 mm step", SRC["step"])
    checks["step_small_overshoot_pct"] = _check(ovs, 0.0, 5.0, "", SRC["step"])
    res["step_small_rise_rate_1_per_s"] = step_rise_rate(cl["step_small"]["t"], cl["step_small"]["y"], 1.0e-3, 0.05)
    tau_l, ovs_l = R.step_metrics(cl["step_large"]["t"], cl["step_large"]["y"], 20.0e-3, 0.05)
    res["step_large_time_constant_s"] = tau_l
    res["step_large_overshoot_pct"] = ovs_l
    g, ph = R.sine_metrics(cl["sine_small"]["t"], cl["sine_small"]["y"], cl["sine_small"]["cmd"], 2.0, 0.05)
    checks["sine2hz_small_gain"] = _check(g, 0.9, 1.0, "2 mm amplitude", SRC["sine"])
    checks["sine2hz_small_phase_deg"] = _check(ph, -40.0, -15.0, "phase of rod vs command", SRC["sine"])
    g_l, ph_l = R.sine_metrics(cl["sine_large"]["t"], cl["sine_large"]["y"], cl["sine_large"]["cmd"], 2.0, 0.05)
    res["sine2hz_large_gain"] = g_l
    res["sine2hz_large_phase_deg"] = ph_l
    # A run whose state went non-finite is frozen by the simulator: its figures would look quiet.
    checks["closed_loop_failed_runs"] = _check(
        sum(int(r["failed"]) for r in cl.values()), 0, 0, "steps and sines whose state went non-finite",
        "docs/model.md §0 (stiffness): the fixed 1e-4 s step must be stable")

    progress("loop gain ...")
    k_design = design_loop_gain(params)
    lg = loop_gain(params, keys[4])
    res["loop_gain_design_1_per_s"] = k_design
    res["loop_gain_secant_1_per_s"] = [float(x) for x in lg["secant"]]
    res["loop_gain_errors_m"] = [float(x) for x in lg["errors"]]
    res["loop_gain_k_v_m_s_per_A"] = lg["k_v"]
    checks["loop_gain_1_per_s"] = _check(
        lg["gain"], 0.97 * k_design, 1.03 * k_design,
        "dv/de of steady ramps at 6-15 % rated current, K_i = 0; ±3 %: the viscous and standby damping load "
        "(8.4e4 N s/m) takes ≈ 1 %, K_v varies 0.5 % over 5-25 % rated (model.gains), the estimate scatters "
        "< 1 % with the sensor noise", SRC["loop"])

    progress("no-load velocity and stall force ...")
    ns = no_load_and_stall(params, keys[1])
    v_err = abs(ns["v_meas"] - ns["v_theory"]) / abs(ns["v_theory"])
    res["no_load_velocity_m_s"] = ns["v_meas"]
    res["no_load_velocity_theory_m_s"] = ns["v_theory"]
    res["no_load_velocity_kv_m_s"] = ns["v_kv"]
    res["k_v_configured_m_s_per_A"] = ns["k_v_configured"]
    res["spool_at_rated_m"] = ns["x_v"]
    res["spool_at_rated_pct_stroke"] = 100.0 * ns["x_v"] / ns["x_max"]
    res["spool_at_rated_torque_balance_m"] = ns["x_v_torque_balance"]
    res["no_load_dp_load_Pa"] = ns["dp_load"]
    checks["no_load_velocity_rel_error"] = _check(
        v_err, 0.0, 0.01, "rod velocity vs hand orifice law with the series areas at the simulated spool "
        "position, (Q1 - K_li Δp)/A; 1 %: the hand law omits only the ramp smoothing and the laminar transition",
        "docs/model.md §1.5 (orifice law, series restrictions)")
    res["no_load_velocity_vs_kv_ratio"] = ns["v_meas"] / ns["v_kv"]
    checks["no_load_velocity_range_m_s"] = _check(ns["v_meas"], 0.08, 0.30, "", SRC["v_range"])
    res["stall_force_N"] = ns["stall"]
    res["stall_force_theory_N"] = ns["stall_theory"]
    res["stall_force_hydraulic_N"] = ns["stall_hydraulic"]
    res["stall_force_hydraulic_ratio"] = ns["stall_hydraulic"] / ns["stall_theory"]
    res["stall_force_t99_s"] = ns["stall_t99"]
    res["stall_force_hydraulic_t99_s"] = ns["stall_hydraulic_t99"]
    res["stall_force_rate_N_per_s"] = ns["stall_rate"]
    checks["stall_force_ratio"] = _check(
        ns["stall"] / ns["stall_theory"], 0.9, 1.0,
        "settled force on the surface / A (p_s - p_r), surface blocked (source 0.918)", SRC["stall"])
    checks["stall_force_settled_rel_rate_1_per_s"] = _check(
        ns["stall_rel_rate"], 0.0, ns["rate_bound"],
        "|dF/dt| / F over the last 50 ms of the run: settled when the force moves <= 0.1 % in 0.1 s",
        "settling criterion of the stall test (validate.stall)")

    progress("standby damping ...")
    sb = standby_damping(params, keys[2])
    c_d = float(params.actuators.mode_valve.c_damp[1])
    res["standby_damping_nominal_N_s_per_m"] = c_d
    checks["standby_damping_N_s_per_m"] = _check(sb["slope"], 0.9 * c_d, 1.1 * c_d, "slope of A (p1 - p2) vs velocity: laminar orifice c_d", SRC["damp"])
    res["standby_total_damping_N_s_per_m"] = sb["slope_total"]
    res["standby_friction_offset_N"] = sb["intercept_total"]
    checks["standby_force_pct_stall_at_max_rate"] = _check(
        100.0 * (sb["slope_total"] * ns["v_meas"] + sb["intercept_total"]) / ns["stall_theory"], 0.0, 10.0,
        "force of the standby actuator (orifice + seals) at the no-load rate", SRC["sb_force"])

    progress("surface modes ...")
    sm = surface_mode(params)
    sl, st = sm["sliding"], sm["stuck"]
    checks["surface_mode_hz"] = _check(sl["hz"], 4.0, 8.0, "mode with the largest surface share, standby seals sliding", SRC["mode"])
    checks["surface_mode_vs_series_stiffness_rel"] = _check(
        abs(st["hz"] / sm["hand_stuck"] - 1.0), 0.0, 0.01,
        f"linearisation vs hand series-stiffness estimate, seals stuck ({sm['hand_stuck']:.2f} Hz); 1 %: rod and "
        "body masses are left out of the hand estimate. Sliding: "
        f"{sl['hz']:.2f} Hz vs {sm['hand_sliding']:.2f} Hz by hand (standby path a dashpot, reported)",
        "docs/model.md §1.7 (series stiffness)")
    res["surface_mode_damping_ratio"] = sl["damping"]
    res["surface_mode_hand_hz"] = sm["hand_sliding"]
    res["surface_mode_stuck_seals_hz"] = st["hz"]
    res["surface_mode_stuck_seals_hand_hz"] = sm["hand_stuck"]
    res["surface_mode_stuck_seals_damping_ratio"] = st["damping"]

    if solver_study:
        progress("solver study (reference RK4 at dt/100) ...")
        err, errs, a, b = solver_error(params, keys[3])
        checks["fixed_step_error_rel"] = _check(err, 0.0, 0.01, f"{sim.SOLVER} at dt = {sim.DT} s vs RK4 at dt/100", SRC["solver"])
        res["fixed_step_error_by_response"] = errs

    out: dict = {}
    for name, c in checks.items():
        out[name] = c["value"]
    out.update(res)
    out["checks"] = checks
    out["all_pass"] = all(c["pass"] for c in checks.values())
    out["solver"] = sim.SOLVER
    out["dt_s"] = sim.DT
    out["wall_s"] = time.time() - t0
    from .io import atomic_write_text

    atomic_write_text(out_dir / "validation.json", json.dumps(out, indent=2, default=float))
    if figures:
        from . import plots

        plots.validation_figures(out_dir, fg=fg, pg=pg, fr=fr, cl=cl, ns=ns, sb=sb,
                                 modes=(sl["freq"], sl["zeta"], sl["share"]))
    return out
