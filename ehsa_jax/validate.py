"""`ehsa-jax validate`: the validation responses of PHYSICS.md §4 against their targets.

Writes ``DIR/validation.json`` (every figure in SI units unless its name says otherwise, each
check with its target range and a pass flag, and ``all_pass``) and one PNG per response.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import responses as R
from . import simulate as sim
from .params import PairParams

RATED = 8.0e-3  # A, rated servo current (PHYSICS.md §0)


def _check(value, lo, hi, note=""):
    ok = bool(np.isfinite(value) and lo <= value <= hi)
    return {"value": float(value), "target": [lo, hi], "pass": ok, "note": note}


def flow_gain(params: PairParams, n: int = 41):
    """No-load flow gain curve over ±rated current: currents [A], spool [m], flow [m³/s], linearity and symmetry [%]."""
    cur = np.linspace(-RATED, RATED, n)
    xv, q = R.valve_static(params, cur)
    q = np.asarray(q)
    slope = np.sum(cur * q) / np.sum(cur * cur)
    q_rated = slope * RATED
    linearity = 100.0 * np.max(np.abs(q - slope * cur)) / abs(q_rated)
    pos, neg = q[cur > 0], -q[cur < 0][::-1]
    symmetry = 100.0 * np.max(np.abs(pos - neg)) / abs(q_rated)
    # Null region: gain within ±5 % of rated current against the overall gain.
    near = np.abs(cur) <= 0.05 * RATED + 1e-12
    null_gain = np.sum(cur[near] * q[near]) / np.sum(cur[near] ** 2)
    return dict(current=cur, x_v=np.asarray(xv), q=q, gain=slope, linearity=linearity, symmetry=symmetry,
                null_gain_ratio=null_gain / slope)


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
    keys = jax.random.split(key, len(specs))
    res = sim.simulate_batch(params, batch, keys, solver=solver, dt=dt)
    out = {}
    for k, (name, kind, amp) in enumerate(specs):
        y = np.asarray(res.virtual["y_rel"][k, :, 0])
        out[name] = dict(t=np.asarray(t), cmd=np.asarray(cmds[k]), y=y, amp=amp, kind=kind,
                         failed=bool(res.failed[k]))
    return out


def _open_loop(params, key, currents, k_load, duration_s):
    n = round(duration_s * params.controller.rate_hz)
    cmd = jnp.zeros((n,), params.dtype)
    inputs = [R.command_inputs(params, cmd, k_load=k_load) for _ in currents]
    batch = jax.tree.map(lambda *a: jnp.stack(a), *inputs)
    cur = jnp.stack([jnp.zeros((n, 2), params.dtype).at[:, 0].set(c) for c in currents])
    res = sim.simulate_batch(params, batch, jax.random.split(key, len(currents)), current=cur)
    t = np.arange(n) / params.controller.rate_hz
    return t, res


def no_load_and_stall(params: PairParams, key):
    """No-load rod velocity at rated current (with its orifice-law theory) and stall force."""
    k1, k2 = jax.random.split(key)
    t, res = _open_loop(params, k1, [RATED], 0.0, 0.25)
    win = (t >= 0.12) & (t <= 0.22)
    v = np.asarray(res.virtual["v_rel"][0, :, 0])
    y = np.asarray(res.virtual["y_rel"][0, :, 0])
    v_meas = float(np.polyfit(t[win], y[win], 1)[0])
    xv = float(np.mean(np.asarray(res.virtual["x_spool"][0, win, 0])))
    p1 = float(np.mean(np.asarray(res.virtual["p1"][0, win, 0])))
    p2 = float(np.mean(np.asarray(res.virtual["p2"][0, win, 0])))
    ap = jax.tree.map(lambda a: a[0], params.actuators)
    area = float(ap.hydraulics.piston_area)
    q_th = float(R.valve_flow(ap, params.fluid, jnp.asarray(xv), jnp.asarray(p1), jnp.asarray(p2), R.Conditions()))
    t2, res2 = _open_loop(params, k2, [RATED], 1.0e10, 0.3)
    f_stall = float(np.mean(np.asarray(res2.virtual["f_hyd"][0, -50:, 0])))
    return dict(t=t, v=v, v_meas=v_meas, v_theory=q_th / area, x_v=xv, dp_load=p1 - p2,
                stall=f_stall, stall_theory=area * (R.P_S - R.P_R), t_stall=t2,
                f_stall_t=np.asarray(res2.virtual["f_hyd"][0, :, 0]))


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


def solver_error(params: PairParams, key, *, solver: str = sim.SOLVER):
    """Largest rod-position error of ``solver`` at the default step against the reference (RK4 at dt/100),
    relative to the command amplitude, over the closed-loop validation responses."""
    a = closed_loop(params, key, solver=solver)
    b = closed_loop(params, key, solver="reference")
    errs = {name: float(np.max(np.abs(a[name]["y"] - b[name]["y"])) / a[name]["amp"]) for name in a}
    return max(errs.values()), errs, a, b


def run(params: PairParams, key, out_dir: str | Path, *, figures: bool = True, solver_study: bool = True,
        progress=print) -> dict:
    """Run every validation response, write ``validation.json`` (and figures) to ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = jax.random.split(key, 4)
    t0 = time.time()
    checks: dict[str, dict] = {}
    res: dict[str, float] = {}

    progress("flow gain ...")
    fg = flow_gain(params)
    res["flow_gain_m3_s_per_A"] = fg["gain"]
    checks["flow_gain_linearity_pct"] = _check(fg["linearity"], 0.0, 10.0, "max deviation from the best line, % of rated flow")
    checks["flow_gain_symmetry_pct"] = _check(fg["symmetry"], 0.0, 10.0, "|Q(+i)| vs |Q(-i)|, % of rated flow")
    res["null_gain_ratio"] = fg["null_gain_ratio"]

    progress("pressure gain ...")
    pg = pressure_gain(params)
    checks["pressure_gain_pct_ps_per_pct_current"] = _check(pg["slope"], 30.0, 300.0, "secant between ±40 % p_s (typ. 60-80)")

    progress("servo-valve frequency response ...")
    fr = valve_frequency(params)
    checks["sv_bandwidth_minus3dB_hz"] = _check(fr["bw_3db"], 100.0, 200.0, "±25 % rated current")
    checks["sv_phase90_hz"] = _check(fr["phase90"], 100.0, 250.0, "±25 % rated current")

    progress("closed-loop steps and sines ...")
    cl = closed_loop(params, keys[0])
    tau, ovs = R.step_metrics(cl["step_small"]["t"], cl["step_small"]["y"], 1.0e-3, 0.05)
    checks["step_small_time_constant_s"] = _check(tau, 0.025, 0.060, "63 % rise time of a 1 mm step")
    checks["step_small_overshoot_pct"] = _check(ovs, 0.0, 5.0)
    tau_l, ovs_l = R.step_metrics(cl["step_large"]["t"], cl["step_large"]["y"], 20.0e-3, 0.05)
    res["step_large_time_constant_s"] = tau_l
    res["step_large_overshoot_pct"] = ovs_l
    g, ph = R.sine_metrics(cl["sine_small"]["t"], cl["sine_small"]["y"], cl["sine_small"]["cmd"], 2.0, 0.05)
    checks["sine2hz_small_gain"] = _check(g, 0.9, 1.0, "2 mm amplitude")
    checks["sine2hz_small_phase_deg"] = _check(ph, -40.0, -15.0, "phase of rod vs command")
    g_l, ph_l = R.sine_metrics(cl["sine_large"]["t"], cl["sine_large"]["y"], cl["sine_large"]["cmd"], 2.0, 0.05)
    res["sine2hz_large_gain"] = g_l
    res["sine2hz_large_phase_deg"] = ph_l

    progress("no-load velocity and stall force ...")
    ns = no_load_and_stall(params, keys[1])
    v_err = abs(ns["v_meas"] - ns["v_theory"]) / abs(ns["v_theory"])
    res["no_load_velocity_m_s"] = ns["v_meas"]
    res["no_load_velocity_theory_m_s"] = ns["v_theory"]
    checks["no_load_velocity_rel_error"] = _check(v_err, 0.0, 0.05, "rod velocity vs Q(x_v, dp_L)/A of the orifice law")
    checks["no_load_velocity_range_m_s"] = _check(ns["v_meas"], 0.08, 0.30, "typ. 80-150 mm/s (EST), 0.27 m/s at full stroke (DER)")
    res["stall_force_N"] = ns["stall"]
    res["stall_force_theory_N"] = ns["stall_theory"]
    checks["stall_force_ratio"] = _check(ns["stall"] / ns["stall_theory"], 0.9, 1.0, "A (p1 - p2) / A (p_s - p_r), surface blocked")

    progress("standby damping ...")
    sb = standby_damping(params, keys[2])
    c_d = float(params.actuators.mode_valve.c_damp[1])
    res["standby_damping_nominal_N_s_per_m"] = c_d
    checks["standby_damping_N_s_per_m"] = _check(sb["slope"], 0.9 * c_d, 1.1 * c_d, "slope of A (p1 - p2) vs velocity: laminar orifice c_d")
    res["standby_total_damping_N_s_per_m"] = sb["slope_total"]
    res["standby_friction_offset_N"] = sb["intercept_total"]
    checks["standby_force_pct_stall_at_max_rate"] = _check(
        100.0 * (sb["slope_total"] * ns["v_meas"] + sb["intercept_total"]) / ns["stall_theory"], 0.0, 10.0,
        "force of the standby actuator (orifice + seals) at the no-load rate, PHYSICS §4.7")

    progress("surface modes ...")
    freq, zeta, share = R.surface_modes(params)
    k = int(np.argmax(share)) if len(share) else 0
    checks["surface_mode_hz"] = _check(freq[k] if len(freq) else math.nan, 4.0, 8.0, "mode with the largest surface share")
    res["surface_mode_damping_ratio"] = float(zeta[k]) if len(zeta) else math.nan

    if solver_study:
        progress("solver study (reference RK4 at dt/100) ...")
        err, errs, a, b = solver_error(params, keys[3])
        checks["fixed_step_error_rel"] = _check(err, 0.0, 0.01, f"{sim.SOLVER} at dt = {sim.DT} s vs RK4 at dt/100")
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
    (out_dir / "validation.json").write_text(json.dumps(out, indent=2, default=float))
    if figures:
        from . import plots

        plots.validation_figures(out_dir, fg=fg, pg=pg, fr=fr, cl=cl, ns=ns, sb=sb, modes=(freq, zeta, share))
    return out
