"""Baselines of the simulator benchmark: the pair run the way a user would without JAX.

Two baselines of the same model and the same tick structure as `ehsa_jax.simulate._run`:

- `numpy_fixed_step`: a plain NumPy loop, Heun at dt = 1e-4 s (10 steps per 1 kHz tick);
- `scipy_solve_ivp`: the same tick loop, each tick's interval integrated by
  `scipy.integrate.solve_ivp` (RK45, rtol 1e-6, atol scaled per state, inputs held: ZOH).

Both run on a NumPy port of `ehsa_jax.model.pair.vector_field` written for one system, with
each component of the two actuators a NumPy array of shape (2,) (the natural way to write it
in NumPy) and the parameters of `ehsa_jax.config.load_pair()` converted to NumPy. The port
mirrors the JAX expressions operation by operation, so it agrees with the JAX vector field to
rounding (``tests/test_numpy_port.py`` checks it to 1e-9 relative, and a noise-free Heun run to
1e-9 m).

At each tick: sample the sensors (noise from a NumPy ``Generator``, ADC quantization), run the
PI loop on the sampled LVDT, apply the current computed at the previous tick (one-sample delay),
evaluate rho and nu once, then integrate to the next tick with the inputs held.

Why solve_ivp is called once per tick and not once over the whole run: the input of each tick
(the DAC current) is computed by the discrete controller from the state sampled at a tick, so
it is not known in advance. One call over the run would have to evaluate the controller inside
the right-hand side, which an adaptive solver with step rejection calls at trial points, out of
order and more than once per tick: that changes the model (the ZOH and the one-sample delay)
instead of integrating it. Each call is started with the last accepted step of the previous
tick (``first_step``), which spares solve_ivp its initial-step search.

``python experiments/baselines_numpy.py [--quick]`` prints one JSON object per line: the
real-time factor of each baseline (``rtf_b1``) and its maximum rod-extension deviation from
`ehsa_jax.simulate.simulate` (``baseline_max_dev_m``) on the benchmark command.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import NamedTuple

import numpy as np

# Component indices, as `ehsa_jax.model.pair.ACT` (kept here so that the hot loop touches no JAX).
I1, I2, IE, TH, OM, XV, P1, P2, XM, VM, XS, IS, PP, YB, VB, YR, VR, Z, L1, L2, LV, DP = range(22)
N_ACT = 22
YF = 2 * N_ACT
VF = 2 * N_ACT + 1
N_STATES = 2 * N_ACT + 2

MU0 = 4e-7 * math.pi
DT = 1.0e-4
NOISE_LEAVES = ("lvdt_noise", "lvt_noise", "dp_noise", "current_noise", "voltage_noise",
                "sol_current_noise", "mode_lvt_noise")


# ------------------------------------------------------------------------------------------
# Parameters


def numpy_params(params):
    """`PairParams` with every leaf a float64 NumPy array (actuator leaves (2, ...), shared 0-d)."""
    import jax

    return jax.tree.map(lambda a: np.asarray(a, dtype=np.float64), params)


def noise_free(params):
    """``params`` with every sensor-noise leaf set to zero (JAX or NumPy leaves alike)."""
    import equinox as eqx

    se = params.sensors
    leaves = [getattr(se, n) for n in NOISE_LEAVES]
    return eqx.tree_at(lambda p: [getattr(p.sensors, n) for n in NOISE_LEAVES], params,
                       [a * 0 for a in leaves])


# ------------------------------------------------------------------------------------------
# Smooth functions (ehsa_jax.model.smooth)


def ramp(u, eps):
    q = (u + eps) * (u + eps) * (0.25 / eps)
    return np.where(u >= eps, u, np.where(u <= -eps, 0.0, q))


def ramp_slope(u, eps):
    return np.clip((u + eps) * (0.5 / eps), 0.0, 1.0)


def smooth_abs(u, eps):
    a = np.abs(u)
    return np.where(a >= eps, a - 0.5 * eps, u * u * (0.5 / eps))


def dead_zone(u, half_width, eps):
    return ramp(u - half_width, eps) - ramp(-u - half_width, eps)


def dead_zone_slope(u, half_width, eps):
    return ramp_slope(u - half_width, eps) + ramp_slope(-u - half_width, eps)


def ssqrt(dp, dp_tr):
    return dp * (1.0 / np.sqrt(np.sqrt(dp * dp + dp_tr * dp_tr)))


def smoothstep01(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


_ACOS_COEFFS = (1.5707963050, -0.2145988016, 0.0889789874, -0.0501743046,
                0.0308918810, -0.0170881256, 0.0066700901, -0.0012624911)


def arccos(x):
    a = np.abs(x)
    poly = _ACOS_COEFFS[7]
    for c in _ACOS_COEFFS[6::-1]:
        poly = poly * a + c
    r = np.sqrt(np.maximum(1.0 - a, 0.0)) * poly
    return np.where(x >= 0.0, r, np.pi - r)


# ------------------------------------------------------------------------------------------
# Torque motor, servo-valve (ehsa_jax.model.torque_motor, .servovalve)


def torque(tm, theta, ampere_turns, temp):
    x = tm.a * theta
    e = tm.gap_errors
    g1 = tm.g0 - x + e[..., 0]
    g2 = tm.g0 + x + e[..., 1]
    g3 = tm.g0 + x + e[..., 2]
    g4 = tm.g0 - x + e[..., 3]
    c = MU0 * tm.area_gap
    p1, p2, p3, p4 = c / g1, c / g2, c / g3, c / g4
    r_p = tm.g_p / c
    m0 = tm.mmf_magnet * (1.0 - tm.demag) * (1.0 + tm.alpha_br * (temp - tm.temp_ref))
    h = -0.5 * ampere_turns
    s12, s34 = p1 + p2, p3 + p4
    s = s12 + s34
    g = s12 * s34 / s
    hh = ((p3 - p4) * s12 - s34 * (p1 - p2)) / s
    v = (m0 - r_p * hh * h) / (1.0 + r_p * g)
    arm = (s12 * v - ((p1 - p2) + (p3 - p4)) * h) / s
    phi1 = p1 * (v - (arm + h))
    phi2 = p2 * (v - (arm - h))
    phi3 = p3 * (arm + h)
    phi4 = p4 * (arm - h)
    scale = 1.0 / (2.0 * c)
    f1, f2, f3, f4 = (scale * phi * phi for phi in (phi1, phi2, phi3, phi4))
    return tm.a * (f1 - f2 - f3 + f4)


def coil_resistance(tm, temp):
    return tm.coil_r20 * (1.0 + 0.00393 * (temp - 293.15))


def circle_overlap(d, r1, r2):
    lo = np.abs(r1 - r2)
    hi = r1 + r2
    tiny = 1e-3 * np.minimum(r1, r2)
    dc = np.clip(d, lo + tiny, hi - tiny)
    c1 = np.clip((dc * dc + r1 * r1 - r2 * r2) / (2.0 * dc * r1), -1.0, 1.0)
    c2 = np.clip((dc * dc + r2 * r2 - r1 * r1) / (2.0 * dc * r2), -1.0, 1.0)
    k = (-dc + r1 + r2) * (dc + r1 - r2) * (dc - r1 + r2) * (dc + r1 + r2)
    lens = r1 * r1 * arccos(c1) + r2 * r2 * arccos(c2) - 0.5 * np.sqrt(np.maximum(k, 0.0))
    full = np.pi * np.minimum(r1, r2) ** 2
    return np.where(d <= lo + tiny, full, np.where(d >= hi - tiny, 0.0, lens))


def blocked_receiver_pressures(jet, x_j, p_s, p_c):
    e = jet.r_rec + 0.5 * jet.land
    a_r = np.pi * jet.r_rec**2
    p_t = p_c + jet.recovery * (p_s - p_c)

    def one(d):
        a_o = circle_overlap(d, jet.r_jet, jet.r_rec)
        frac = a_o * a_o / (a_o * a_o + (a_r - a_o) ** 2)
        return p_c + (p_t - p_c) * frac

    return one(np.abs(x_j - e)), one(np.abs(x_j + e))


def receiver_resistance(jet, rho, p_s, p_c):
    p_t = p_c + jet.recovery * (p_s - p_c)
    a_r = np.pi * jet.r_rec**2
    return jet.k_out * np.sqrt(2.0 * rho * np.maximum(p_t - p_c, 1.0)) / (jet.cd_rec * a_r)


def jet_deflection(fs, theta):
    return fs.r_j * theta + fs.x_j0


def feedback_force(fs, theta, x_v):
    return fs.k_w * (fs.r_f * theta + x_v)


def armature_acceleration(fs, theta, omega, x_v, t_motor, stop_eps):
    th_hi = (fs.x_j_max - fs.x_j0) / fs.r_j
    th_lo = (-fs.x_j_max - fs.x_j0) / fs.r_j
    t_stop = fs.k_stop * (ramp(theta - th_hi, stop_eps) - ramp(th_lo - theta, stop_eps))
    t_net = t_motor - fs.damping * omega - fs.k_flexure * theta - fs.r_f * feedback_force(fs, theta, x_v) - t_stop
    return t_net / fs.inertia


def flow_force(sp, width, x_v, dp_metering):
    return sp.k_flow * width * x_v * dp_metering


def spool_velocity(sp, dp_blocked, f_fb, f_flow, x_v, r_r):
    eps = 1e-3 * sp.x_max
    f_stop = sp.k_stop * (ramp(x_v - sp.x_max, eps) - ramp(-x_v - sp.x_max, eps))
    f_drive = sp.area * dp_blocked - f_fb - f_flow - f_stop
    c_eq = sp.area * sp.area * r_r + sp.b_v
    xdot = dead_zone(f_drive, sp.f_coulomb, sp.f_eps) / c_eq
    dp_ab = dp_blocked - r_r * sp.area * xdot
    return xdot, dp_ab


# ------------------------------------------------------------------------------------------
# Hydraulics (ehsa_jax.model.hydraulics)


def density(fl, temp):
    return fl.rho_ref * (1.0 - fl.expansion * (temp - fl.temp_ref))


def kinematic_viscosity(fl, temp):
    nu_cst = np.power(10.0, np.power(10.0, fl.walther_a - fl.walther_b * np.log10(temp))) - 0.7
    return 1e-6 * nu_cst


def bulk_modulus(fl, p, temp):
    p = fl.p_vapour + ramp(p - fl.p_vapour, 1e3)
    pg = p - fl.p_atm
    e_l = fl.bulk_liquid * (1.0 - fl.bulk_temp_coeff * (temp - fl.temp_ref)) + fl.bulk_press_coeff * ramp(pg, 1e3)
    r_n = np.exp(np.log(fl.p_atm / p) / fl.polytropic)
    e = e_l * (1.0 + fl.air_fraction * r_n) / (1.0 + fl.air_fraction * r_n * e_l / (fl.polytropic * p))
    return 1.0 / (1.0 / e + fl.wall_compliance)


def edge_openings(mt, x_v):
    c2 = mt.clearance**2
    laps = mt.laps

    def one(u):
        r = ramp(u, mt.ramp_eps)
        return np.sqrt(r * r + c2)

    return (one(x_v - laps[..., 0]), one(-x_v - laps[..., 1]), one(-x_v - laps[..., 2]), one(x_v - laps[..., 3]))


def metering_flows(mt, hy, x_v, p1, p2, p_s, p_r, mode_area, rho, nu):
    a_path2 = 1.0 / (1.0 / hy.passage_area**2 + 1.0 / np.maximum(mode_area, 1e-12) ** 2)
    k_flow = mt.cd * np.sqrt(2.0 / rho)
    dp_tr_coef = 0.5 * rho * (mt.re_tr * nu / (2.0 * mt.cd)) ** 2

    def edge(o, dp):
        a_edge = mt.width * o
        a_eff = a_edge * np.sqrt(a_path2 / (a_edge * a_edge + a_path2))
        q = k_flow * a_eff * ssqrt(dp, dp_tr_coef / (o * o))
        return q, dp * a_path2 / (a_path2 + a_edge * a_edge)

    o_pa, o_at, o_pb, o_bt = edge_openings(mt, x_v)
    q_pa, d_pa = edge(o_pa, p_s - p1)
    q_at, d_at = edge(o_at, p1 - p_r)
    q_pb, d_pb = edge(o_pb, p_s - p2)
    q_bt, d_bt = edge(o_bt, p2 - p_r)
    w_pos = 0.5 * (1.0 + np.tanh(x_v / (4.0 * mt.clearance + mt.ramp_eps)))
    dp_metering = w_pos * (d_pa + d_bt) + (1.0 - w_pos) * (d_pb + d_at)
    return q_pa - q_at, q_pb - q_bt, dp_metering


def chamber_volumes(hy, y_rel):
    a = hy.piston_area
    v1 = a * (hy.stroke_ret * (1.0 + hy.dead_fraction) + y_rel) + hy.passage_volume
    v2 = a * (hy.stroke_ext * (1.0 + hy.dead_fraction) - y_rel) + hy.passage_volume
    v_min = 0.01 * a * hy.dead_fraction * np.minimum(hy.stroke_ret, hy.stroke_ext) + hy.passage_volume
    return np.maximum(v1, v_min), np.maximum(v2, v_min)


def chamber_pressure_rates(fl, hy, p1, p2, q1, q2, y_rel, v_rel, temp, p_ext):
    v1, v2 = chamber_volumes(hy, y_rel)
    a = hy.piston_area
    q_li = hy.leak_internal * (p1 - p2)
    dp1 = bulk_modulus(fl, p1, temp) / v1 * (q1 - a * v_rel - q_li - hy.leak_external * (p1 - p_ext))
    dp2 = bulk_modulus(fl, p2, temp) / v2 * (q2 + a * v_rel + q_li - hy.leak_external * (p2 - p_ext))
    return dp1, dp2


def mode_open_fraction(mv, x_m):
    return smoothstep01((x_m / mv.stroke - 0.3) / 0.6)


def standby_flows(mv, p1, p2, s_open, area):
    closed = 1.0 - s_open
    g_d = area * area / mv.c_damp
    q_d = closed * g_d * (p2 - p1)
    q_c1 = closed * mv.g_check * ramp(mv.p_standby - p1, 1e4)
    q_c2 = closed * mv.g_check * ramp(mv.p_standby - p2, 1e4)
    return q_d + q_c1, -q_d + q_c2


def mode_valve_acceleration(mv, x_m, v_m, p_pilot, p_r):
    eps = 1e-3 * mv.stroke
    f_stop = mv.k_stop * (ramp(x_m - mv.stroke, eps) - ramp(-x_m, eps))
    f = (p_pilot - p_r) * mv.piston_area - mv.preload - mv.k_spring * x_m - mv.damping * v_m - f_stop
    return f / mv.mass


def pilot_pressure_rate(mv, p_pilot, s_solenoid, p_s, p_r):
    return (p_r + (p_s - p_r) * s_solenoid - p_pilot) / mv.tau_pilot


def solenoid_rates(so, i_s, x_s, energized):
    di = (so.voltage * energized - so.resistance * i_s) / so.inductance
    eps = 1e-3 * so.stroke
    k_stop = 8.0 * so.k_spring
    f_stop = k_stop * (ramp(x_s - so.stroke, eps) - ramp(-x_s, eps))
    f = so.k_mag * i_s * i_s - so.preload - so.k_spring * x_s - f_stop
    dx = dead_zone(f, so.f_static, 0.02 * so.f_static + 1e-3) / so.damping
    s_open = smoothstep01(x_s / so.stroke)
    return di, dx, s_open


# ------------------------------------------------------------------------------------------
# Mechanics and sensors (ehsa_jax.model.mechanics, .sensors)


def seal_coulomb(sl, p1, p2, p_atm):
    return sl.f_hydro + sl.k_rod * (ramp(p1 - p_atm, 1e4) + ramp(p2 - p_atm, 1e4)) + sl.k_piston * smooth_abs(p1 - p2, 1e4)


def seal_friction(sl, z, v, f_coulomb):
    g = f_coulomb * (1.0 + (sl.static_ratio - 1.0) * np.exp(-((v / sl.v_stribeck) ** 2)))
    dz = v - sl.sigma0 * smooth_abs(v, 1e-6) * z / g
    return sl.sigma0 * z + sl.viscous * v, dz


def connection_force(me, y_r, v_r, y_f, v_f):
    u = y_r - y_f
    b = 0.5 * me.backlash
    return me.k_sa * dead_zone(u, b, me.backlash_eps) + me.c_sa * (v_r - v_f) * dead_zone_slope(u, b, me.backlash_eps)


def end_stop_force(hy, y_rel):
    eps = 1e-6
    return -hy.k_end_stop * (ramp(y_rel - hy.stroke_ext, eps) - ramp(-y_rel - hy.stroke_ret, eps))


def actuator_accelerations(me, y_b, v_b, f_hyd, f_fr, f_conn, f_stop, a_vib):
    a_b = (-me.k_mount * y_b - me.c_mount * v_b - f_hyd + f_fr - f_stop) / me.m_body - a_vib
    a_r = (f_hyd - f_fr - f_conn + f_stop) / me.m_rod - a_vib
    return a_b, a_r


def surface_acceleration(sf, f_conn_total, y_f, v_f, k_load, x_offset, f_dist, a_vib):
    f_a = k_load * (y_f + x_offset) + f_dist
    m = sf.inertia / sf.horn**2
    return (f_conn_total - f_a - sf.c_ext * v_f) / m - a_vib


def quantize(x, full_range, bits):
    q = 2.0 * full_range / np.exp2(bits)
    return np.clip(q * np.round(x / q), -full_range, full_range)


# ------------------------------------------------------------------------------------------
# The pair (ehsa_jax.model.pair)


class Drive(NamedTuple):
    """Inputs held over one tick (as `ehsa_jax.model.pair.Drive`): pair fields (2,), shared floats."""

    i_cmd: np.ndarray
    lane: np.ndarray
    solenoid_on: np.ndarray
    k_load: float
    x_offset: float
    f_dist: float
    p_s: float
    p_r: float
    temp: float
    a_vib: float
    rho: float
    nu: float


def make_drive(fl, i_cmd, lane, solenoid_on, k_load, x_offset, f_dist, p_s, p_r, temp, a_vib) -> Drive:
    """A `Drive`; rho and nu are evaluated once per tick, as `ehsa_jax.model.pair.make_drive`."""
    return Drive(i_cmd, lane, solenoid_on, k_load, x_offset, f_dist, p_s, p_r, temp, a_vib,
                 density(fl, temp), kinematic_viscosity(fl, temp))


def actuator_rates(ap, fl, se, x, y_f, v_f, i_cmd, lane, sol_on, p_s, p_r, temp, a_vib, rho, nu):
    """Rates of both actuators (each entry of ``x`` of shape (2,)) and their forces on the surface."""
    tm, fs, jet, sp, mt, hy = ap.torque_motor, ap.first_stage, ap.jet, ap.spool, ap.metering, ap.hydraulics
    mv, so, me, sl = ap.mode_valve, ap.solenoid, ap.mechanics, ap.seals
    i1, i2, ie, th, om, xv = x[I1], x[I2], x[IE], x[TH], x[OM], x[XV]
    p1, p2, xm, vm, xs, i_s, pp = x[P1], x[P2], x[XM], x[VM], x[XS], x[IS], x[PP]
    yb, vb, yr, vr, z = x[YB], x[VB], x[YR], x[VR], x[Z]
    l1, l2, lv, dpf = x[L1], x[L2], x[LV], x[DP]

    c1, c2 = i_cmd * (1.0 - lane), i_cmd * lane
    di1 = (c1 - i1) / tm.tau_amp
    di2 = (c2 - i2) / tm.tau_amp
    die = (i1 + i2 - ie) / tm.tau_eddy
    t_motor = torque(tm, th, tm.turns * ie, temp)

    x_j = jet_deflection(fs, th)
    pa_bl, pb_bl = blocked_receiver_pressures(jet, x_j, p_s, p_r)
    r_r = receiver_resistance(jet, rho, p_s, p_r)
    dom = armature_acceleration(fs, th, om, xv, t_motor, 1e-3 * fs.x_j_max / fs.r_j)

    di_s, dxs, s_sol = solenoid_rates(so, i_s, xs, sol_on)
    dpp = pilot_pressure_rate(mv, pp, s_sol, p_s, p_r)
    dvm = mode_valve_acceleration(mv, xm, vm, pp, p_r)
    s_open = mode_open_fraction(mv, xm)

    q1, q2, dp_m = metering_flows(mt, hy, xv, p1, p2, p_s, p_r, s_open * mv.port_area, rho, nu)
    qs1, qs2 = standby_flows(mv, p1, p2, s_open, hy.piston_area)
    f_fb = feedback_force(fs, th, xv)
    f_flow = flow_force(sp, mt.width, xv, dp_m)
    dxv, _ = spool_velocity(sp, pa_bl - pb_bl, f_fb, f_flow, xv, r_r)

    y_rel = yr - yb
    v_rel = vr - vb
    dp1, dp2 = chamber_pressure_rates(fl, hy, p1, p2, q1 + qs1, q2 + qs2, y_rel, v_rel, temp, fl.p_atm)

    f_hyd = hy.piston_area * (p1 - p2)
    f_c = seal_coulomb(sl, p1, p2, fl.p_atm)
    f_fr, dz = seal_friction(sl, z, v_rel, f_c)
    f_conn = connection_force(me, yr, vr, y_f, v_f)
    f_stop = end_stop_force(hy, y_rel)
    dvb, dvr = actuator_accelerations(me, yb, vb, f_hyd, f_fr, f_conn, f_stop, a_vib)

    # Analogue sensor filters (sensors.lvdt_filter_rates, first_order_rate).
    w = se.lvdt_wn
    dl1, dl2 = l2, w * w * (y_rel - l1) - 2.0 * se.lvdt_zeta * w * l2
    dlv = (xv - lv) / se.lvt_tau
    ddp = ((p1 - p2) - dpf) / se.dp_tau

    dx = [di1, di2, die, om, dom, dxv, dp1, dp2, vm, dvm, dxs, di_s, dpp, vb, dvb, vr, dvr, dz, dl1, dl2, dlv, ddp]
    return dx, f_conn


class NumpyPair:
    """The pair's vector field, outputs and rest state in NumPy, for one system (46-vector)."""

    def __init__(self, params):
        self.p = numpy_params(params)

    def vector_field(self, y, drive: Drive):
        """dy/dt at ``y`` (46,), as `ehsa_jax.model.pair.vector_field`."""
        p = self.p
        act = [y[2 * k: 2 * k + 2] for k in range(N_ACT)]
        y_f, v_f = y[YF: YF + 1], y[VF: VF + 1]
        dx, f_conn = actuator_rates(p.actuators, p.fluid, p.sensors, act, y_f, v_f, drive.i_cmd, drive.lane,
                                    drive.solenoid_on, drive.p_s, drive.p_r, drive.temp, drive.a_vib, drive.rho,
                                    drive.nu)
        a_f = surface_acceleration(p.surface, np.sum(f_conn, axis=0, keepdims=True), y_f, v_f, drive.k_load,
                                   drive.x_offset, drive.f_dist, drive.a_vib)
        return np.concatenate([*dx, v_f, a_f], axis=0)

    def raw_outputs(self, y, drive: Drive):
        """Noiseless analogue sensor outputs at ``y`` (the ``raw`` of `ehsa_jax.model.pair.outputs`)."""
        tm = self.p.actuators.torque_motor
        i1, i2 = y[2 * I1: 2 * I1 + 2], y[2 * I2: 2 * I2 + 2]
        c1, c2 = drive.i_cmd * (1.0 - drive.lane), drive.i_cmd * drive.lane
        currents = np.stack([i1, i2], axis=-1)
        di = np.stack([(c1 - i1) / tm.tau_amp, (c2 - i2) / tm.tau_amp], axis=-1)
        r_coil = coil_resistance(tm, drive.temp)
        voltages = r_coil[:, None] * currents + tm.coil_l[:, None] * di
        return dict(
            lvdt=y[2 * L1: 2 * L1 + 2],
            spool_lvt=y[2 * LV: 2 * LV + 2],
            dp=y[2 * DP: 2 * DP + 2],
            coil_current=currents,
            coil_voltage=voltages,
            solenoid_current=y[2 * IS: 2 * IS + 2],
            mode_lvt=y[2 * XM: 2 * XM + 2],
        )

    def sample(self, rng: np.random.Generator, raw: dict) -> dict:
        """Sensor sampling as `ehsa_jax.model.sensors.sample`: white noise (NumPy RNG), then ADC."""
        se = self.p.sensors
        sigma = dict(lvdt=se.lvdt_noise, spool_lvt=se.lvt_noise, dp=se.dp_noise, coil_current=se.current_noise,
                     coil_voltage=se.voltage_noise, solenoid_current=se.sol_current_noise, mode_lvt=se.mode_lvt_noise)
        eta = rng.standard_normal(18)  # 7 channels: 5 of (2,) and 2 of (2, 2)
        out = {}
        start = 0
        for name, x in raw.items():
            out[name] = x + sigma[name] * eta[start: start + x.size].reshape(x.shape)
            start += x.size
        out["lvdt"] = quantize(out["lvdt"], se.lvdt_range, se.lvdt_bits)
        out["spool_lvt"] = quantize(out["spool_lvt"], se.lvt_range, se.lvt_bits)
        out["dp"] = quantize(out["dp"], se.dp_range, se.dp_bits)
        out["coil_current"] = quantize(out["coil_current"], se.current_range, se.current_bits)
        out["coil_voltage"] = np.clip(out["coil_voltage"], -se.voltage_range, se.voltage_range)
        return out

    def controller_step(self, integrator, pending, x_cmd, x_meas):
        """PI tick as `ehsa_jax.model.controller.step`: ``(integrator, pending, applied)``."""
        ct = self.p.controller
        dt = 1.0 / ct.rate_hz
        e = x_cmd - x_meas
        integ = np.clip(integrator + ct.k_i * dead_zone(e, ct.integ_deadband, 1e-7) * dt, -ct.integ_limit, ct.integ_limit)
        i = np.clip(ct.k_p * e + integ, -ct.current_limit, ct.current_limit)
        i = quantize(i, ct.current_limit, ct.dac_bits)
        return integ, i, pending

    def rest_state(self, drive: Drive):
        """Analytic rest state, as `ehsa_jax.model.pair.rest_state`."""
        ap = self.p.actuators
        mv, so = ap.mode_valve, ap.solenoid
        on = drive.solenoid_on
        p_null = 0.5 * (drive.p_s + drive.p_r)
        p_ch = on * p_null + (1.0 - on) * mv.p_standby
        f_open = (drive.p_s - drive.p_r) * mv.piston_area - mv.preload - mv.k_spring * mv.stroke
        xm = on * (mv.stroke + np.maximum(f_open, 0.0) / mv.k_stop) + (1.0 - on) * (-mv.preload / mv.k_stop)
        cols = {P1: p_ch, P2: p_ch, XM: xm, IS: on * so.voltage / so.resistance, XS: on * so.stroke,
                PP: on * drive.p_s + (1.0 - on) * drive.p_r}
        act = [np.broadcast_to(cols.get(k, np.zeros(2)), (2,)) for k in range(N_ACT)]
        return np.concatenate([*act, np.zeros(1), np.zeros(1)], axis=0)


# ------------------------------------------------------------------------------------------
# Tick loops


class Inputs(NamedTuple):
    """Per-tick inputs (as `ehsa_jax.inputs.PairInputs`), NumPy arrays with leading axis T."""

    x_cmd: np.ndarray
    k_load: np.ndarray
    x_load_offset: np.ndarray
    f_dist: np.ndarray
    p_supply: np.ndarray
    p_return: np.ndarray
    temp_fluid: np.ndarray
    solenoid_on: np.ndarray  # (T, 2)
    lane: np.ndarray  # (T, 2)
    accel_vib: np.ndarray


def make_inputs(x_cmd, *, k_load=0.0, x_load_offset=0.0, f_dist=0.0, p_supply=35.0e6, p_return=0.6e6,
                temp_fluid=313.15, active: int = 0, lane: int = 0, accel_vib=0.0) -> Inputs:
    """NumPy counterpart of `ehsa_jax.inputs.constant_inputs` (same defaults)."""
    x_cmd = np.asarray(x_cmd, dtype=np.float64)
    n = x_cmd.shape[0]

    def full(v):
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))

    sol = np.zeros((n, 2))
    sol[:, active] = 1.0
    return Inputs(x_cmd, full(k_load), full(x_load_offset), full(f_dist), full(p_supply), full(p_return),
                  full(temp_fluid), sol, np.full((n, 2), float(lane)), full(accel_vib))


def _tick_loop(model: NumpyPair, inputs: Inputs, integrate, seed: int):
    """The tick structure of `ehsa_jax.simulate._run` around ``integrate(y, drive) -> y``.

    **Returns:** ``(y_rel (T, 2) rod extension at each tick before integrating, final state, failed)``.
    """
    fl = model.p.fluid
    rng = np.random.default_rng(seed)
    n = inputs.x_cmd.shape[0]

    def drive_at(k, i_cmd):
        return make_drive(fl, i_cmd, inputs.lane[k], inputs.solenoid_on[k], float(inputs.k_load[k]),
                          float(inputs.x_load_offset[k]), float(inputs.f_dist[k]), float(inputs.p_supply[k]),
                          float(inputs.p_return[k]), float(inputs.temp_fluid[k]), float(inputs.accel_vib[k]))

    y = model.rest_state(drive_at(0, np.zeros(2)))
    integ = np.zeros(2)
    pending = np.zeros(2)
    y_rel = np.empty((n, 2))
    failed = False
    for k in range(n):
        drive0 = drive_at(k, pending)
        meas = model.sample(rng, model.raw_outputs(y, drive0))
        integ, pending, applied = model.controller_step(integ, pending, inputs.x_cmd[k], meas["lvdt"])
        y_rel[k] = y[2 * YR: 2 * YR + 2] - y[2 * YB: 2 * YB + 2]
        y_new = integrate(y, drive_at(k, applied))
        if np.all(np.isfinite(y_new)):
            y = y_new
        else:  # a non-finite state freezes the system, as the JAX engine does
            failed = True
    return y_rel, y, failed


def _as_inputs(x_cmd, kw) -> Inputs:
    return x_cmd if isinstance(x_cmd, Inputs) else make_inputs(x_cmd, **kw)


def numpy_fixed_step(params, x_cmd, *, dt: float = DT, seed: int = 0, **input_kw):
    """Plain NumPy baseline: Heun at fixed ``dt`` between the 1 kHz controller ticks.

    **Arguments:** ``params`` (`PairParams`, JAX or NumPy leaves); ``x_cmd`` the rod command per tick
    ``(T,)`` [m] or an `Inputs`; ``input_kw`` as `make_inputs` (defaults: zero load, nominal environment,
    actuator 0 active on lane 0).

    **Returns:** ``(y_rel (T, 2) [m], final state (46,), failed)``.
    """
    model = NumpyPair(params)
    inputs = _as_inputs(x_cmd, input_kw)
    n_sub = round(1.0 / (model.p.controller.rate_hz * dt))
    f = model.vector_field

    def integrate(y, drive):
        for _ in range(n_sub):
            k1 = f(y, drive)
            k2 = f(y + dt * k1, drive)
            y = y + (0.5 * dt) * (k1 + k2)
        return y

    return _tick_loop(model, inputs, integrate, seed)


def state_scales(params) -> np.ndarray:
    """A characteristic magnitude of each state (46,) for the absolute tolerance of solve_ivp."""
    p = numpy_params(params)
    ap = p.actuators
    fs, sp, mv, so, hy, sl = ap.first_stage, ap.spool, ap.mode_valve, ap.solenoid, ap.hydraulics, ap.seals
    i_max = p.controller.current_limit * np.ones(2)
    th_max = fs.x_j_max / fs.r_j
    p_s = 35e6 * np.ones(2)
    stroke = hy.stroke_ext
    comp = {
        I1: i_max, I2: i_max, IE: i_max, TH: th_max, OM: th_max * 2 * np.pi * 800.0, XV: sp.x_max,
        P1: p_s, P2: p_s, XM: mv.stroke, VM: mv.stroke * 100.0, XS: so.stroke, IS: so.voltage / so.resistance,
        PP: p_s, YB: 1e-4 * np.ones(2), VB: 1e-2 * np.ones(2), YR: stroke, VR: 0.1 * np.ones(2),
        Z: sl.f_hydro / sl.sigma0, L1: stroke, L2: 0.1 * np.ones(2), LV: sp.x_max, DP: p_s,
    }
    out = np.empty(N_STATES)
    for k in range(N_ACT):
        out[2 * k: 2 * k + 2] = comp[k]
    out[YF], out[VF] = hy.stroke_ext[0], 0.1
    return out


def scipy_solve_ivp(params, x_cmd, *, rtol: float = 1e-6, atol_scale: float = 1e-6, reuse_step: bool = True,
                    seed: int = 0, **input_kw):
    """SciPy baseline: the same tick loop, each tick integrated by ``solve_ivp`` (RK45, ZOH inputs).

    ``atol`` = ``atol_scale`` × `state_scales`. With ``reuse_step`` each call starts from the largest
    step of the previous tick (``first_step``) instead of solve_ivp's initial-step search (see the
    module docstring for why the calls are per tick).

    **Returns:** ``(y_rel (T, 2) [m], final state (46,), failed)``; also ``n_rhs`` (total vector-field
    evaluations) as a fourth entry.
    """
    from scipy.integrate import solve_ivp

    model = NumpyPair(params)
    inputs = _as_inputs(x_cmd, input_kw)
    period = 1.0 / model.p.controller.rate_hz
    atol = atol_scale * state_scales(params)
    f = model.vector_field
    state = dict(h=None, nfev=0)

    def integrate(y, drive):
        sol = solve_ivp(lambda t, yy: f(yy, drive), (0.0, period), y, method="RK45", rtol=rtol, atol=atol,
                        first_step=state["h"])
        state["nfev"] += sol.nfev
        if sol.status != 0:
            return np.full_like(y, np.nan)
        steps = np.diff(sol.t)
        if reuse_step and steps.size:
            state["h"] = float(np.max(steps))
        return sol.y[:, -1]

    y_rel, y, failed = _tick_loop(model, inputs, integrate, seed)
    return y_rel, y, failed, state["nfev"]


# ------------------------------------------------------------------------------------------
# Benchmark


def benchmark_command(duration: float, rate_hz: float = 1000.0, *, rest: float = 0.05, amplitude: float = 2e-3,
                      freq: float = 2.0) -> np.ndarray:
    """The benchmark command: at rest for ``rest`` s, then a sinusoid [m], one value per tick."""
    t = np.arange(round(duration * rate_hz)) / rate_hz
    return np.where(t < rest, 0.0, amplitude * np.sin(2.0 * np.pi * freq * (t - rest)))


def jax_reference(params, x_cmd, *, solver: str = "heun"):
    """Rod extension of actuator 0 from `ehsa_jax.simulate.simulate`, noise-free (T,) [m]."""
    import jax
    import jax.numpy as jnp

    from ehsa_jax.inputs import constant_inputs
    from ehsa_jax.simulate import simulate

    params = noise_free(params)
    inputs = constant_inputs(jnp.asarray(x_cmd, dtype=params.dtype))
    res = simulate(params, inputs, jax.random.key(0), solver=solver)
    return np.asarray(res.virtual["y_rel"][:, 0], dtype=np.float64)


def run(quick: bool = False) -> list[dict]:
    """Time both baselines on the benchmark command; their deviation from the JAX simulator.

    The timed runs use noise-free parameters (every noise draw is still made and scaled, by zero:
    the work is that of a noisy run), so that the same runs give the trajectory comparison with the
    noise-free JAX run. The JAX reference always runs in float64 (``jax.enable_x64`` scope), as the
    port does. ``value`` of ``rtf_b1`` is simulated seconds per wall second; ``rtf_cpu`` per process
    CPU second (the same figure without time lost to other processes on a shared machine).
    """
    import jax

    from ehsa_jax.config import load_pair

    duration = 0.5 if quick else 2.0
    with jax.enable_x64(True):
        params = noise_free(load_pair(dtype=np.float64))
        x_cmd = benchmark_command(duration, params.controller.rate_hz)
        ref = jax_reference(params, x_cmd)
    records = []
    for name, fn in (("numpy_fixed_step", numpy_fixed_step), ("scipy_solve_ivp", scipy_solve_ivp)):
        fn(params, x_cmd[:5])  # warm-up (imports, first calls)
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn(params, x_cmd)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        y_rel, failed = out[0], out[2]
        dev = float(np.max(np.abs(y_rel[:, 0] - ref)))
        extra = dict(wall_s=wall, cpu_s=cpu, rtf_cpu=duration / cpu, duration_s=duration, failed=bool(failed))
        if name == "scipy_solve_ivp":
            extra["n_rhs"] = int(out[3])
        records.append(dict(section="simulator", metric="rtf_b1", value=duration / wall, unit="x real time",
                            baseline=name, **extra))
        records.append(dict(section="simulator", metric="baseline_max_dev_m", value=dev, unit="m", baseline=name,
                            reference="ehsa_jax.simulate.simulate (heun, float64, noise-free)",
                            max_abs_y_rel_m=float(np.max(np.abs(ref)))))
    return records


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0.5 s of simulated time instead of 2 s")
    args = ap.parse_args(argv)
    for rec in run(quick=args.quick):
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()
