"""Fluid properties, metering orifices, passages, chambers, mode and solenoid valves (docs/model.md §1.5–1.6).

Passages and ports. The servo-valve ports, the passages and the mode-valve ports are small
volumes (≈ 1 cm³) between large restrictions. Kept as pressure states they have time constants
V / (β ∂Q/∂p) of 0.1–10 µs, far below the 1e-4 s step and every dynamics of interest, so they are
eliminated: their volume is added to the chamber volume and each flow path is the series
combination of its restrictions, 1/A_eff² = 1/A_edge² + 1/A_passage² + 1/A_mode², exact for
turbulent orifices of one C_d in series. Each metering edge is combined with its own passage;
the shared passage of edges PA and AT is thereby counted once per edge, which matters only when
both edges pass comparable flows, i.e. at null, where the passage drop is negligible.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..params import FluidParams, HydraulicsParams, MeteringParams, ModeValveParams, SolenoidParams
from .smooth import dead_zone, ramp, smoothstep01

# ------------------------------------------------------------------------------------------
# Fluid


def density(fl: FluidParams, temp):
    r"""Fluid density ρ(T) = ρ_ref (1 − α_T (T − T_ref)) [kg/m³]."""
    return fl.rho_ref * (1.0 - fl.expansion * (temp - fl.temp_ref))


def kinematic_viscosity(fl: FluidParams, temp):
    r"""Kinematic viscosity from the Walther fit [m²/s].

    log10 log10(ν[cSt] + 0.7) = A − B log10(T[K]).
    """
    nu_cst = jnp.power(10.0, jnp.power(10.0, fl.walther_a - fl.walther_b * jnp.log10(temp))) - 0.7
    return 1e-6 * nu_cst


def bulk_modulus(fl: FluidParams, p, temp):
    r"""Effective bulk modulus with entrained air and container compliance β_e(p, T) [Pa].

    E(p) = E_l [1 + α (p_a/(p_a + p_g))^{1/n}] / [1 + α (p_a^{1/n}/n)(p_a + p_g)^{−(n+1)/n} E_l]
    (MathWorks hydraulic fluid), E_l = E_0 (1 − c_T (T − T_ref)) + c_p p_g, p_g = p − p_a gauge,
    then 1/β_e = 1/E + D/(E_wall t). ``p`` is absolute, floored smoothly at the vapour pressure.
    """
    p = fl.p_vapour + ramp(p - fl.p_vapour, 1e3)
    pg = p - fl.p_atm
    e_l = fl.bulk_liquid * (1.0 - fl.bulk_temp_coeff * (temp - fl.temp_ref)) + fl.bulk_press_coeff * ramp(pg, 1e3)
    # With r = p_a / p: (p_a/p)^{1/n} = r^{1/n} and (p_a^{1/n}/n) p^{-(n+1)/n} = r^{1/n} r / (n p_a),
    # so one power and one division by p serve numerator and denominator; with E = N / M and the
    # wall compliance w = D/(E_wall t), β_e = 1 / (1/E + w) = N / (M + w N): two divisions in all.
    inv_n = 1.0 / fl.polytropic
    r = fl.p_atm / p
    a_rn = fl.air_fraction * jnp.exp(jnp.log(r) * inv_n)
    num = e_l * (1.0 + a_rn)
    den = 1.0 + a_rn * e_l * r * (inv_n / fl.p_atm)  # M
    return num / (den + num * fl.wall_compliance)


# ------------------------------------------------------------------------------------------
# Orifices


def edge_openings_squared(mt: MeteringParams, x_v):
    r"""Squared effective openings o² of the edges PA, AT, PB, BT [m²].

    o_PA² = ⟨x_v − u_PA⟩² + c_r², o_AT² = ⟨−x_v − u_AT⟩² + c_r², o_PB² = ⟨−x_v − u_PB⟩² + c_r²,
    o_BT² = ⟨x_v − u_BT⟩² + c_r²: the radial clearance c_r gives the null leakage. The orifice law
    needs only the squares (`metering_flows`). Written edge by edge (no stacking) so that every
    function of the model stays elementwise over any leading axes (here: the two actuators).
    """
    c2 = mt.clearance**2
    laps = mt.laps

    def one(u):
        r = ramp(u, mt.ramp_eps)
        return r * r + c2

    return (one(x_v - laps[..., 0]), one(-x_v - laps[..., 1]), one(-x_v - laps[..., 2]), one(x_v - laps[..., 3]))


def metering_flows(mt: MeteringParams, hy: HydraulicsParams, x_v, p1, p2, p_s, p_r, mode_area, rho, nu):
    r"""Flows from the servo-valve into chambers 1 and 2 through the mode valve [m³/s].

    Each edge: Q = C_d A_eff sqrt(2/ρ) ssqrt(Δp, Δp_tr), A_eff = A_edge A_path / sqrt(A_edge² + A_path²)
    (edge in series with passage and mode-valve port, 1/A_path² = 1/A_passage² + 1/A_mode²) and
    Δp_tr = (ρ/2)(Re_tr ν / (C_d D_h))² with D_h = 2 × opening.
    Q1 = Q_PA − Q_AT, Q2 = Q_PB − Q_BT, each edge in series with the passage and the mode-valve
    port of its chamber (``mode_area`` [m²], zero in standby: ports blocked).

    **Returns:** ``(q1, q2, dp_metering)``, where ``dp_metering`` is the drop across the open
    metering edges that drives the flow force [Pa].
    """
    a_path2 = 1.0 / (1.0 / hy.passage_area**2 + 1.0 / jnp.maximum(mode_area, 1e-12) ** 2)
    k_flow = mt.cd * jnp.sqrt(2.0 / rho) * mt.width
    dp_tr_coef = 0.5 * rho * (mt.re_tr * nu / (2.0 * mt.cd)) ** 2  # Δp_tr = coef / opening²
    w2 = mt.width * mt.width

    def edge(o2, dp):
        # With s = A_path² / (A_edge² + A_path²) (A_edge = w o), A_eff = A_edge sqrt(s), and
        # ssqrt(Δp, coef / o²) = o Δp / (Δp² o⁴ + coef²)^{1/4}, so
        # Q = C_d sqrt(2/ρ) w o² Δp sqrt(s / sqrt(Δp² o⁴ + coef²)): the edge's law with two
        # divisions and two roots (written out, it takes three and four).
        s = a_path2 / (w2 * o2 + a_path2)
        dpo2 = dp * o2
        q = k_flow * o2 * dp * jnp.sqrt(s / jnp.sqrt(dpo2 * dpo2 + dp_tr_coef * dp_tr_coef))
        # Share of the path's drop that falls on the metering edge (series orifices: ∝ 1/A²).
        return q, dp * s

    o_pa, o_at, o_pb, o_bt = edge_openings_squared(mt, x_v)
    q_pa, d_pa = edge(o_pa, p_s - p1)
    q_at, d_at = edge(o_at, p1 - p_r)
    q_pb, d_pb = edge(o_pb, p_s - p2)
    q_bt, d_bt = edge(o_bt, p2 - p_r)
    # The flow force follows the edges that pass flow: PA+BT for x_v > 0, PB+AT for x_v < 0.
    w_pos = 0.5 * (1.0 + jnp.tanh(x_v / (4.0 * mt.clearance + mt.ramp_eps)))
    dp_metering = w_pos * (d_pa + d_bt) + (1.0 - w_pos) * (d_pb + d_at)
    return q_pa - q_at, q_pb - q_bt, dp_metering


# ------------------------------------------------------------------------------------------
# Chambers


def chamber_volumes(hy: HydraulicsParams, y_rel):
    r"""Chamber volumes V1 = A (L_r (1 + f) + y) + V_p, V2 = A (L_e (1 + f) − y) + V_p [m³].

    ``y_rel`` = y_r − y_b is the rod extension [m]; f the dead-volume fraction; V_p the passage volume.
    The volumes are floored at 1 % of the dead volume so that a stroke-end overshoot stays finite.
    """
    a = hy.piston_area
    v1 = a * (hy.stroke_ret * (1.0 + hy.dead_fraction) + y_rel) + hy.passage_volume
    v2 = a * (hy.stroke_ext * (1.0 + hy.dead_fraction) - y_rel) + hy.passage_volume
    v_min = 0.01 * a * hy.dead_fraction * jnp.minimum(hy.stroke_ret, hy.stroke_ext) + hy.passage_volume
    return jnp.maximum(v1, v_min), jnp.maximum(v2, v_min)


def chamber_pressure_rates(fl: FluidParams, hy: HydraulicsParams, p1, p2, q1, q2, y_rel, v_rel, temp, p_ext):
    r"""Chamber pressure rates [Pa/s].

    ṗ1 = β_e(p1)/V1 (Q1 − A v − K_li (p1 − p2) − K_le (p1 − p_ext)),
    ṗ2 = β_e(p2)/V2 (Q2 + A v + K_li (p1 − p2) − K_le (p2 − p_ext)),
    with v = ẏ_r − ẏ_b; Q1, Q2 hold every other flow into the chambers (servo-valve, bypass, checks).
    """
    v1, v2 = chamber_volumes(hy, y_rel)
    a = hy.piston_area
    q_li = hy.leak_internal * (p1 - p2)
    dp1 = bulk_modulus(fl, p1, temp) / v1 * (q1 - a * v_rel - q_li - hy.leak_external * (p1 - p_ext))
    dp2 = bulk_modulus(fl, p2, temp) / v2 * (q2 + a * v_rel + q_li - hy.leak_external * (p2 - p_ext))
    return dp1, dp2


# ------------------------------------------------------------------------------------------
# Mode valve, standby damping, solenoid valve


def mode_open_fraction(mv: ModeValveParams, x_m):
    r"""Fraction of the servo-valve ports opened by the mode valve s(x_m) ∈ [0, 1] [-].

    The holes start to uncover at 30 % of the stroke and are fully open at 90 % (circular-segment
    area approximated by a C¹ smoothstep).
    """
    return smoothstep01((x_m * (1.0 / mv.stroke) - 0.3) * (1.0 / 0.6))


def standby_flows(mv: ModeValveParams, p1, p2, s_open, area):
    r"""Flows into chambers 1, 2 through the damping orifice and the anti-cavitation checks [m³/s].

    Laminar damping orifice Q_d = (p2 − p1) A² / c_d into chamber 1 (so that F = c_d v), and checks
    Q_c,k = g_c ⟨p_sb − p_k⟩ from the damped-mode reservoir, both active as the mode valve closes.
    """
    closed = 1.0 - s_open
    g_d = area * area * (1.0 / mv.c_damp)
    q_d = closed * g_d * (p2 - p1)
    q_c1 = closed * mv.g_check * ramp(mv.p_standby - p1, 1e4)
    q_c2 = closed * mv.g_check * ramp(mv.p_standby - p2, 1e4)
    return q_d + q_c1, -q_d + q_c2


def mode_valve_acceleration(mv: ModeValveParams, x_m, v_m, p_pilot, p_r):
    r"""Mode-valve spool acceleration [m/s²].

    m ẍ = (p_pilot − p_r) A_pis − F_0 − k x − c ẋ − F_stop, stops at 0 and at the stroke.
    """
    eps = 1e-3 * mv.stroke
    f_stop = mv.k_stop * (ramp(x_m - mv.stroke, eps) - ramp(-x_m, eps))
    f = (p_pilot - p_r) * mv.piston_area - mv.preload - mv.k_spring * x_m - mv.damping * v_m - f_stop
    return f * (1.0 / mv.mass)


def pilot_pressure_rate(mv: ModeValveParams, p_pilot, s_solenoid, p_s, p_r):
    r"""Pilot chamber pressure rate ṗ = (p_r + (p_s − p_r) s_sol − p) / τ_pilot [Pa/s]."""
    return (p_r + (p_s - p_r) * s_solenoid - p_pilot) * (1.0 / mv.tau_pilot)


def solenoid_rates(sv: SolenoidParams, i_s, x_s, energized):
    r"""Solenoid current rate and massless poppet velocity.

    L di/dt = U·on − R i;  ẋ = dz(K_mag i² − F_0 − k x − F_stop, F_s) / c. The poppet's mass (1 g)
    against its 30 N s/m damping has a 33 µs time constant and is neglected; its static friction
    becomes a dead band. The stops have 8 × the spring stiffness.

    **Returns:** ``(di_s, dx_s, s_open)`` [A/s], [m/s] and the poppet opening fraction [-].
    """
    di = (sv.voltage * energized - sv.resistance * i_s) * (1.0 / sv.inductance)
    eps = 1e-3 * sv.stroke
    k_stop = 8.0 * sv.k_spring
    f_stop = k_stop * (ramp(x_s - sv.stroke, eps) - ramp(-x_s, eps))
    f = sv.k_mag * i_s * i_s - sv.preload - sv.k_spring * x_s - f_stop
    dx = dead_zone(f, sv.f_static, 0.02 * sv.f_static + 1e-3) * (1.0 / sv.damping)
    s_open = smoothstep01(x_s * (1.0 / sv.stroke))
    return di, dx, s_open


def solenoid_voltage(sv: SolenoidParams, energized):
    r"""Voltage applied to the solenoid coil U·on [V]."""
    return sv.voltage * energized

