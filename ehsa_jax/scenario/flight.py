"""Flight plans and the whole-flight, low-rate usage track (docs/design.md "The multi-rate flight").

One flight, from engine start: taxi-out, climb, cruise, descent, taxi-in (phase 0..4). `sample_plan`
draws the air time (gamma, lognormal, uniform or fixed, mean ``mean_duration_h``, clipped to
[min, max]), the phase durations (fractions with uniform jitter, cruise the remainder), the cruise
altitude and Mach number, the ambient and fluid conditions, the turbulence severity, the load offset,
and the start times of the K high-fidelity windows (stratified: each phase is cut into n equal
slots, one window uniformly inside each slot).

`usage_track` samples the flight at ``usage_rate_hz`` (10–20 Hz). **Static shapes:** the track always
has ``settings.n_usage`` samples (the longest flight plus the longest taxi); samples after the end
of the flight are padding, with ``valid = False``, ``phase = -1`` and zeros in every physical field,
so sums over the track need no mask but means do.

Trajectory (the paper's linear law, §10.1): altitude linear in time in climb and descent; the load
schedule s(t) linear in time 0 → 1 over the climb and 1 → 0 over the descent, with the dynamic
pressure q̄ = q̄_TO + s (q̄_cruise - q̄_TO) (so s ∝ q̄ - q̄_TO) and TAS = sqrt(2 q̄ / ρ(h)); cruise at
q̄ = ½ ρ (M a)² = 0.7 p M². Atmosphere: ISA (troposphere to 11 km, isothermal to 20 km) with a
per-flight temperature deviation (`isa`); below 3 km the ambient temperature blends into the
airport's. On ground (taxi) there is no aerodynamic load in the usage track (V = 0: k_L = 0,
F_d = 0); the ground wind is modelled in the pre-flight check only.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from . import commands as cmd
from . import environment as env
from . import loads
from .settings import ScenarioSettings
from .turbulence import dryden_parameter_columns, dryden_series
from .streams import scenario_stream

G0 = 9.80665  # [m/s^2]
R_AIR = 287.05287  # [J/(kg K)]
GAMMA_AIR = 1.4  # [-]
T0_ISA, P0_ISA, LAPSE = 288.15, 101325.0, 0.0065  # [K], [Pa], [K/m]
H_TROPOPAUSE = 11000.0  # [m]


def isa(altitude_m, delta_t_k=0.0):
    """ISA atmosphere (troposphere and lower stratosphere, to 20 km) with a temperature deviation.

    p from the standard (deviation-free) law, T = T_ISA(h) + ΔT, ρ = p/(R T), a = sqrt(γ R T).

    **Returns:** ``(T [K], p [Pa], rho [kg/m^3], a [m/s])``, each shaped like ``altitude_m``.
    """
    h = jnp.clip(altitude_m, 0.0, 20000.0)
    t_trop = T0_ISA - LAPSE * h
    t11 = T0_ISA - LAPSE * H_TROPOPAUSE
    p_trop = P0_ISA * (t_trop / T0_ISA) ** (G0 / (R_AIR * LAPSE))
    p11 = P0_ISA * (t11 / T0_ISA) ** (G0 / (R_AIR * LAPSE))
    p_strat = p11 * jnp.exp(-G0 * (h - H_TROPOPAUSE) / (R_AIR * t11))
    strat = h > H_TROPOPAUSE
    t_std = jnp.where(strat, t11, t_trop)
    p = jnp.where(strat, p_strat, p_trop)
    temp = t_std + delta_t_k
    rho = p / (R_AIR * temp)
    return temp, p, rho, jnp.sqrt(GAMMA_AIR * R_AIR * temp)


def reference_qbar(settings: ScenarioSettings) -> float:
    """Dynamic pressure of the mid cruise point (mid altitude, mid Mach), ISA [Pa] (a Python float)."""
    fl = settings.flight
    h = 0.5 * (fl.cruise_altitude_min_m + fl.cruise_altitude_max_m)
    mach = 0.5 * (fl.cruise_mach_min + fl.cruise_mach_max)
    t11 = T0_ISA - LAPSE * H_TROPOPAUSE
    if h <= H_TROPOPAUSE:
        p = P0_ISA * ((T0_ISA - LAPSE * h) / T0_ISA) ** (G0 / (R_AIR * LAPSE))
    else:
        p = P0_ISA * (t11 / T0_ISA) ** (G0 / (R_AIR * LAPSE)) * math.exp(-G0 * (h - H_TROPOPAUSE) / (R_AIR * t11))
    return 0.5 * GAMMA_AIR * p * mach**2


class FlightPlan(eqx.Module):
    """One flight's plan and conditions (all scalars unless noted; times from engine start [s])."""

    air_time_s: Float[Array, ""]  # take-off to landing [s]
    t_takeoff_s: Float[Array, ""]  # end of taxi-out [s]
    t_top_of_climb_s: Float[Array, ""]  # [s]
    t_top_of_descent_s: Float[Array, ""]  # [s]
    t_landing_s: Float[Array, ""]  # [s]
    t_end_s: Float[Array, ""]  # end of taxi-in [s]
    cruise_altitude_m: Float[Array, ""]  # [m]
    cruise_mach: Float[Array, ""]  # [-]
    cruise_tas_m_per_s: Float[Array, ""]  # [m/s]
    cruise_qbar_pa: Float[Array, ""]  # [Pa]
    isa_deviation_k: Float[Array, ""]  # [K]
    temp_ground_k: Float[Array, ""]  # ground ambient temperature [K]
    temp_fluid_eq_k: Float[Array, ""]  # in-flight fluid equilibrium temperature [K]
    p_supply_offset_pa: Float[Array, ""]  # [Pa]
    p_return_offset_pa: Float[Array, ""]  # [Pa]
    ch0_over_chdelta: Float[Array, ""]  # C_h0 / C_h_delta [rad]
    severity: Int[Array, ""]  # 0 light, 1 moderate, 2 severe
    window_start_s: Float[Array, " K"]  # start time of each high-fidelity window [s]
    window_phase: Int[Array, " K"]  # phase of each window (1 climb, 2 cruise, 3 descent)

    @property
    def phase_durations_s(self) -> Float[Array, " 5"]:
        """Durations of taxi-out, climb, cruise, descent, taxi-in, ``(..., 5)`` [s] (works on batched plans)."""
        edges = jnp.stack([jnp.zeros_like(self.t_end_s), self.t_takeoff_s, self.t_top_of_climb_s,
                           self.t_top_of_descent_s, self.t_landing_s, self.t_end_s], axis=-1)
        return jnp.diff(edges, axis=-1)


class UsageTrack(eqx.Module):
    """The whole flight at the usage rate; every field ``(N,)`` with N = ``settings.n_usage``.

    Padding after the end of the flight: ``valid = False``, ``phase = -1``, zero physical values.
    """

    time_s: Float[Array, " N"]  # from engine start [s]
    valid: Bool[Array, " N"]  # sample inside the flight
    phase: Int[Array, " N"]  # 0 taxi-out, 1 climb, 2 cruise, 3 descent, 4 taxi-in, -1 padding
    altitude_m: Float[Array, " N"]  # [m]
    tas_m_per_s: Float[Array, " N"]  # true airspeed [m/s]
    mach: Float[Array, " N"]  # [-]
    qbar_pa: Float[Array, " N"]  # dynamic pressure [Pa]
    s_load: Float[Array, " N"]  # load schedule s(t) in [0, 1] [-]
    k_load_n_per_m: Float[Array, " N"]  # k_L(t) of the paper law (without gust) [N/m]
    x_load_offset_m: Float[Array, " N"]  # x_o [m]
    sigma_w_m_per_s: Float[Array, " N"]  # turbulence level: rms vertical gust intensity [m/s]
    gust_m_per_s: Float[Array, "N 3"]  # (u_g, v_g, w_g) [m/s]
    turb_state: Float[Array, "N 5"]  # normalised Dryden state (continues into the windows) [-]
    f_dist_n: Float[Array, " N"]  # gust load F_d [N]
    temp_ambient_k: Float[Array, " N"]  # [K]
    temp_fluid_k: Float[Array, " N"]  # [K]
    p_supply_pa: Float[Array, " N"]  # slow supply pressure: no ripple, no demand dip [Pa]
    p_return_pa: Float[Array, " N"]  # slow return pressure: no demand rise [Pa]
    cmd_basic_m: Float[Array, " N"]  # basic sequence x_b [m]
    cmd_gust_m: Float[Array, " N"]  # FCC gust response x_l [m]
    n_cmd_small: Int[Array, " N"]  # small random commands starting in the sample
    n_cmd_large: Int[Array, " N"]  # large random commands starting in the sample
    cmd_travel_m: Float[Array, " N"]  # Σ 2|A| of random commands starting in the sample [m]
    n_cmd_dropped: Int[Array, " N"]  # random commands of the sample beyond the track's reserve (0 but with P < 1e-12)
    event_onset_s: Float[Array, "M N"]  # onset of each random command slot (M per sample, slot-major) [s]
    event_amplitude_m: Float[Array, "M N"]  # signed amplitude of each slot, 0 where no command [m]
    event_duration_s: Float[Array, "M N"]  # duration of each slot [s]


class Flight(eqx.Module):
    """A flight: its plan, its usage track (random commands included), and the key of its random commands."""

    plan: FlightPlan
    usage: UsageTrack
    event_key: Array  # typed PRNG key of the variable command sequence


def _air_time_s(key, settings: ScenarioSettings, dtype):
    fl = settings.flight
    mean, cv = fl.mean_duration_h, fl.duration_cv
    if fl.duration_distribution == "fixed" or cv == 0.0:
        d = jnp.asarray(mean, dtype)
    elif fl.duration_distribution == "gamma":
        shape = 1.0 / cv**2
        d = jax.random.gamma(key, shape, (), dtype) * mean / shape
    elif fl.duration_distribution == "lognormal":
        s2 = math.log1p(cv**2)
        d = jnp.exp(math.log(mean) - 0.5 * s2 + math.sqrt(s2) * jax.random.normal(key, (), dtype))
    elif fl.duration_distribution == "uniform":
        half = math.sqrt(3.0) * cv * mean
        d = mean + half * (2.0 * jax.random.uniform(key, (), dtype) - 1.0)
    else:  # pragma: no cover - rejected by from_dict
        raise ValueError(f"unknown duration distribution {fl.duration_distribution!r}")
    return 3600.0 * jnp.clip(d, fl.min_duration_h, fl.max_duration_h)


def _uniform(key, lo: float, hi: float, dtype):
    return lo + (hi - lo) * jax.random.uniform(key, (), dtype)


@scenario_stream
def sample_plan(key, settings: ScenarioSettings, dtype=None) -> FlightPlan:
    """Draw one flight plan (module doc). ``dtype`` defaults to the default float."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    fl, ls, es, w = settings.flight, settings.loads, settings.environment, settings.windows
    ks = jax.random.split(key, 16)
    air = _air_time_s(ks[0], settings, dtype)
    jit = fl.fraction_jitter
    climb = air * fl.climb_fraction * _uniform(ks[1], 1 - jit, 1 + jit, dtype)
    descent = air * fl.descent_fraction * _uniform(ks[2], 1 - jit, 1 + jit, dtype)
    cruise = air - climb - descent
    taxi_out = _uniform(ks[3], fl.taxi_out_min_s, fl.taxi_out_max_s, dtype)
    taxi_in = _uniform(ks[4], fl.taxi_in_min_s, fl.taxi_in_max_s, dtype)
    t_to = taxi_out
    t_toc, t_tod = t_to + climb, t_to + climb + cruise
    t_ldg = t_tod + descent
    h_c = _uniform(ks[5], fl.cruise_altitude_min_m, fl.cruise_altitude_max_m, dtype)
    mach = _uniform(ks[6], fl.cruise_mach_min, fl.cruise_mach_max, dtype)
    dev = fl.isa_deviation_std_k * jax.random.normal(ks[7], (), dtype)
    _, p_c, _, a_c = isa(h_c, dev)
    probs = jnp.asarray(settings.turbulence.severity_probability.as_tuple(), dtype)
    severity = jax.random.categorical(ks[8], jnp.log(probs)).astype(jnp.int32)

    # windows: per phase, n equal slots, one window uniformly inside each slot
    starts, phases = [], []
    for ph, n, t0, dur in ((1, w.climb, t_to, climb), (2, w.cruise, t_toc, cruise), (3, w.descent, t_tod, descent)):
        if n == 0:
            continue
        slot = dur / n
        u = jax.random.uniform(jax.random.fold_in(ks[9], ph), (n,), dtype)
        starts.append(t0 + slot * jnp.arange(n, dtype=dtype) + u * jnp.maximum(slot - w.length_s, 0.0))
        phases.append(jnp.full((n,), ph, jnp.int32))
    return FlightPlan(
        air_time_s=air,
        t_takeoff_s=t_to,
        t_top_of_climb_s=t_toc,
        t_top_of_descent_s=t_tod,
        t_landing_s=t_ldg,
        t_end_s=t_ldg + taxi_in,
        cruise_altitude_m=h_c,
        cruise_mach=mach,
        cruise_tas_m_per_s=mach * a_c,
        cruise_qbar_pa=0.5 * GAMMA_AIR * p_c * mach**2,
        isa_deviation_k=dev,
        temp_ground_k=fl.ground_temp_mean_k + fl.ground_temp_std_k * jax.random.normal(ks[10], (), dtype),
        temp_fluid_eq_k=es.temp_fluid_eq_mean_k + es.temp_fluid_eq_std_k * jax.random.normal(ks[11], (), dtype),
        p_supply_offset_pa=es.p_supply_std_pa * jax.random.normal(ks[12], (), dtype),
        p_return_offset_pa=es.p_return_std_pa * jax.random.normal(ks[13], (), dtype),
        ch0_over_chdelta=ls.ch0_over_chdelta_mean + ls.ch0_over_chdelta_std * jax.random.normal(ks[14], (), dtype),
        severity=severity,
        window_start_s=jnp.concatenate(starts),
        window_phase=jnp.concatenate(phases),
    )


def trajectory(t_s: Float[Array, " n"], plan: FlightPlan, settings: ScenarioSettings) -> dict[str, Array]:
    """Deterministic trajectory of a plan at times ``t_s`` ``(n,)`` [s] (module doc).

    **Returns:** dict of ``(n,)`` arrays: ``valid``, ``phase``, ``airborne`` (1./0.), ``altitude_m``,
    ``s_load``, ``qbar_pa``, ``tas_m_per_s``, ``mach``, ``temp_ambient_k``.
    """
    fl = settings.flight
    p = plan
    valid = (t_s >= 0.0) & (t_s <= p.t_end_s)
    phase = (
        (t_s >= p.t_takeoff_s).astype(jnp.int32) + (t_s >= p.t_top_of_climb_s).astype(jnp.int32)
        + (t_s >= p.t_top_of_descent_s).astype(jnp.int32) + (t_s >= p.t_landing_s).astype(jnp.int32)
    )
    phase = jnp.where(valid, phase, -1)
    up = jnp.clip((t_s - p.t_takeoff_s) / (p.t_top_of_climb_s - p.t_takeoff_s), 0.0, 1.0)
    down = jnp.clip((p.t_landing_s - t_s) / (p.t_landing_s - p.t_top_of_descent_s), 0.0, 1.0)
    s = jnp.where(phase <= 1, up, jnp.where(phase == 2, 1.0, down))
    airborne = ((phase >= 1) & (phase <= 3)).astype(t_s.dtype)
    s = s * airborne
    h = airborne * s * p.cruise_altitude_m
    temp_isa, _, rho_isa, _ = isa(h, p.isa_deviation_k)
    # ground blending: below 3 km the ambient temperature tends to the airport's (same pressure)
    blend = jnp.clip(1.0 - h / 3000.0, 0.0, 1.0)
    temp = temp_isa + blend * (p.temp_ground_k - T0_ISA - p.isa_deviation_k)
    rho = rho_isa * temp_isa / temp
    a = jnp.sqrt(GAMMA_AIR * R_AIR * temp)
    _, _, rho0, _ = isa(jnp.zeros_like(h), 0.0)
    q_to = 0.5 * rho0 * jnp.where(phase <= 1, fl.takeoff_tas_m_per_s, fl.landing_tas_m_per_s) ** 2
    qbar = airborne * (q_to + s * (p.cruise_qbar_pa - q_to))
    tas = jnp.sqrt(2.0 * qbar / rho)
    return {
        "valid": valid, "phase": phase, "airborne": airborne, "altitude_m": h, "s_load": s,
        "qbar_pa": qbar, "tas_m_per_s": tas, "mach": tas / a, "temp_ambient_k": jnp.where(valid, temp, 0.0),
    }


@scenario_stream
def usage_track(key, plan: FlightPlan, event_key, settings: ScenarioSettings) -> UsageTrack:
    """The usage track of a plan at ``usage_rate_hz``, ``settings.n_usage`` samples (module doc).

    **Arguments:** ``key`` for turbulence and pressure fluctuations; ``event_key`` for the random
    commands (`commands.track_events`; the windows take their events from the track).
    """
    n, dt = settings.n_usage, 1.0 / settings.usage_rate_hz
    dtype = plan.air_time_s.dtype
    c, ls, ts, es = settings.commands, settings.loads, settings.turbulence, settings.environment
    k_turb, k_press = jax.random.split(key)
    t = dt * jnp.arange(n, dtype=dtype)
    tr = trajectory(t, plan, settings)
    air = tr["airborne"]
    gust, z = dryden_series(k_turb, tr["tas_m_per_s"], tr["altitude_m"], plan.severity, dt, min_altitude_m=ts.min_altitude_m)
    gust = gust * air[:, None]
    # the same expression as inside dryden_series (XLA computes it once), not stacked
    sigma_w = dryden_parameter_columns(tr["altitude_m"], plan.severity, ts.min_altitude_m)[0][2]
    ld = loads.load_inputs(tr["s_load"], air, tr["qbar_pa"], plan.cruise_qbar_pa, plan.ch0_over_chdelta,
                           tr["tas_m_per_s"], gust, ls, ts)
    k_law = loads.load_stiffness(tr["s_load"], air, ls)
    temp_f = fluid_temperature_track(tr, plan, dt, settings)
    ps, pr = env.slow_pressures(k_press, n, dt, plan.p_supply_offset_pa, plan.p_return_offset_pa, es, dtype)
    drawn = cmd.track_events(event_key, t, cmd.phase_event_rate(tr["phase"], c, dtype), dt, c)
    events = drawn.events
    basic = cmd.basic_events(plan.t_takeoff_s, plan.t_top_of_climb_s, plan.t_top_of_descent_s, plan.t_landing_s, c)
    x_b = cmd.basic_command(t, tr["phase"], basic, c, dt)
    incidence = jnp.where(air > 0, gust_across(gust, ts) / jnp.maximum(tr["tas_m_per_s"], 1.0), 0.0)
    x_l = cmd.gust_command(incidence, dt, c, ls.lever_arm_m)
    v = tr["valid"]
    vf = v.astype(dtype)
    travel = jnp.sum(jnp.where(events.active, 2.0 * jnp.abs(events.amplitude_m), 0.0), axis=0)
    return UsageTrack(
        time_s=t,
        valid=v,
        phase=tr["phase"],
        altitude_m=tr["altitude_m"],
        tas_m_per_s=tr["tas_m_per_s"],
        mach=tr["mach"],
        qbar_pa=tr["qbar_pa"],
        s_load=tr["s_load"],
        k_load_n_per_m=k_law,
        x_load_offset_m=ld["x_load_offset"],
        sigma_w_m_per_s=sigma_w * air,
        gust_m_per_s=gust,
        turb_state=z,
        f_dist_n=ld["f_dist"],
        temp_ambient_k=tr["temp_ambient_k"],
        temp_fluid_k=temp_f * vf,
        p_supply_pa=ps * vf,
        p_return_pa=pr * vf,
        cmd_basic_m=x_b * vf,
        cmd_gust_m=x_l * vf,
        n_cmd_small=jnp.sum(events.active & ~events.large, axis=0).astype(jnp.int32) * v.astype(jnp.int32),
        n_cmd_large=jnp.sum(events.large, axis=0).astype(jnp.int32) * v.astype(jnp.int32),
        cmd_travel_m=travel * vf,
        n_cmd_dropped=drawn.dropped * v.astype(jnp.int32),
        event_onset_s=events.onset_s,
        event_amplitude_m=jnp.where(events.active, events.amplitude_m, 0.0),
        event_duration_s=events.duration_s,
    )


def gust_across(gust_m_per_s: Float[Array, "*n 3"], ts) -> Float[Array, "*n"]:
    """The gust component across the surface: w_g (``gust_axis = "vertical"``) or v_g [m/s]."""
    return gust_m_per_s[..., 2] if ts.gust_axis == "vertical" else gust_m_per_s[..., 1]


def fluid_temperature_track(tr: dict, plan: FlightPlan, dt: float, settings: ScenarioSettings):
    """Fluid temperature over the track: starts at the ground ambient temperature (cold start) [K]."""
    amb = jnp.where(tr["valid"], tr["temp_ambient_k"], plan.temp_ground_k)
    return env.fluid_temperature(amb, tr["airborne"], plan.temp_ground_k, plan.temp_fluid_eq_k, dt, settings.environment)


@scenario_stream
def sample_flight(key, settings: ScenarioSettings, dtype=None) -> Flight:
    """Draw one flight: plan, usage track and command-event key (jit/vmap over keys).

    **Arguments:** ``key`` typed PRNG key; ``settings`` static `ScenarioSettings`.

    **Returns:** `Flight`; its usage track has ``settings.n_usage`` samples (module doc).
    """
    k_plan, k_usage, k_events = jax.random.split(key, 3)
    plan = sample_plan(k_plan, settings, dtype)
    return Flight(plan=plan, usage=usage_track(k_usage, plan, k_events, settings), event_key=k_events)


def usage_summary(flight: Flight, settings: ScenarioSettings) -> dict[str, Array]:
    """Flight-level usage figures (scalars), for fault growth and the dataset's flight table.

    ``air_time_h`` [h]; ``phase_<name>_s`` [s]; ``n_cmd_small``, ``n_cmd_large``, ``n_cmd_dropped``
    (random commands drawn but beyond the track's reserve, `commands.event_capacity`: a flag) [-];
    ``cmd_travel_m`` [m]; ``f_dist_rms_n``, ``f_dist_max_n`` [N]; ``k_load_mean_n_per_m`` (airborne)
    [N/m]; ``temp_fluid_mean_k``, ``temp_fluid_max_k`` [K]; ``cruise_altitude_m``, ``cruise_mach``,
    ``severity``.
    """
    u, p = flight.usage, flight.plan
    vf = u.valid.astype(u.time_s.dtype)
    air = ((u.phase >= 1) & (u.phase <= 3)).astype(u.time_s.dtype)
    n_air = jnp.maximum(jnp.sum(air), 1.0)
    out = {"air_time_h": p.air_time_s / 3600.0}
    durations = p.phase_durations_s
    for j, name in enumerate(("taxi_out", "climb", "cruise", "descent", "taxi_in")):
        out[f"phase_{name}_s"] = durations[..., j]
    out.update(
        n_cmd_small=jnp.sum(u.n_cmd_small),
        n_cmd_large=jnp.sum(u.n_cmd_large),
        n_cmd_dropped=jnp.sum(u.n_cmd_dropped),
        cmd_travel_m=jnp.sum(u.cmd_travel_m),
        f_dist_rms_n=jnp.sqrt(jnp.sum(air * u.f_dist_n**2) / n_air),
        f_dist_max_n=jnp.max(jnp.abs(u.f_dist_n)),
        k_load_mean_n_per_m=jnp.sum(air * u.k_load_n_per_m) / n_air,
        temp_fluid_mean_k=jnp.sum(vf * u.temp_fluid_k) / jnp.maximum(jnp.sum(vf), 1.0),
        temp_fluid_max_k=jnp.max(u.temp_fluid_k),
        cruise_altitude_m=p.cruise_altitude_m,
        cruise_mach=p.cruise_mach,
        severity=p.severity,
    )
    return out
