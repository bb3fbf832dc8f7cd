"""Environment of the actuator: fluid temperature, supply/return pressure, vibration, electrical noise.

- **Fluid temperature** (`fluid_temperature`): first order towards a target,
  dT/dt = (T_eq + κ (T_amb - 288.15 K) - T)/τ, with τ = ``temp_fluid_tau_ground_s`` on ground
  (warm-up from the ambient temperature after engine start) and ``temp_fluid_tau_flight_s`` in flight;
  κ = ``temp_fluid_ambient_coupling`` cools the fluid at altitude. Exact exponential update per sample.
- **Pressures**: slow part (usage rate and windows) = nominal + per-flight offset + an
  Ornstein–Uhlenbeck fluctuation (std ``p_supply_noise_pa``, correlation ``pressure_noise_tau_s``);
  fast part (1 kHz, `fast_pressures`) = pump ripple A sin(2π f t + φ) and the demand dip of the
  line resistance, Δp_s = -k_dip |v̂|, Δp_r = +k_ret |v̂|, v̂ a rod-speed estimate (`demand_speed`).
- **Vibration** (`vibration`): broadband first-order (OU) acceleration of corner ``vib_bandwidth_hz``
  scaled to the phase rms, plus an engine-order tone in flight [m/s²].
- **Electrical noise** (`add_noise`): additive white Gaussian noise on measured signals.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .settings import EnvironmentSettings
from .streams import scenario_stream


@scenario_stream
def ou_series(key, n: int, dt_s: float, tau_s: float, std, dtype=None, x0=None) -> Float[Array, " n"]:
    """Stationary Ornstein–Uhlenbeck samples, exact update x' = e^{-dt/τ} x + std sqrt(1 - e^{-2dt/τ}) η.

    **Arguments:** ``n`` samples, interval ``dt_s`` [s], correlation time ``tau_s`` [s], stationary
    ``std`` (scalar or ``(n,)``, applied to the unit process), ``x0`` unit-process start (drawn if None).

    **Returns:** ``(n,)`` in the unit of ``std``.
    """
    k0, k1 = jax.random.split(key)
    e = math.exp(-dt_s / tau_s)
    g = math.sqrt(-math.expm1(-2.0 * dt_s / tau_s))
    z0 = jax.random.normal(k0, (), dtype) if x0 is None else x0
    eta = jax.random.normal(k1, (n,), dtype)

    def body(z, et):
        return e * z + g * et, z

    _, z = jax.lax.scan(body, z0, eta)
    return std * z


def fluid_temperature(
    temp_ambient_k: Float[Array, " n"],
    airborne: Float[Array, " n"],
    temp_start_k,
    temp_eq_k,
    dt_s: float,
    e: EnvironmentSettings,
) -> Float[Array, " n"]:
    """Hydraulic fluid temperature along a track, first-order exact update (module doc) [K].

    **Arguments:** ambient temperature ``(n,)`` [K]; ``airborne`` 1 in flight, 0 on ground ``(n,)``;
    ``temp_start_k`` fluid temperature at sample 0 [K]; ``temp_eq_k`` per-flight equilibrium [K];
    ``dt_s`` sample interval [s].
    """
    a_gnd = math.exp(-dt_s / e.temp_fluid_tau_ground_s)
    a_fl = math.exp(-dt_s / e.temp_fluid_tau_flight_s)
    target = temp_eq_k + e.temp_fluid_ambient_coupling * (temp_ambient_k - 288.15)
    decay = a_gnd + airborne * (a_fl - a_gnd)

    def body(temp, inp):
        tgt, d = inp
        return tgt + (temp - tgt) * d, temp

    _, temp = jax.lax.scan(body, jnp.asarray(temp_start_k, temp_ambient_k.dtype), (target, decay))
    return temp


@scenario_stream
def slow_pressures(key, n: int, dt_s: float, supply_offset_pa, return_offset_pa, e: EnvironmentSettings, dtype=None):
    """Supply and return pressure without ripple and demand: nominal + offset + OU [Pa], each ``(n,)``."""
    ks, kr = jax.random.split(key)
    ps = e.p_supply_nominal_pa + supply_offset_pa + ou_series(ks, n, dt_s, e.pressure_noise_tau_s, e.p_supply_noise_pa, dtype)
    pr = e.p_return_nominal_pa + return_offset_pa + ou_series(
        kr, n, dt_s, e.pressure_noise_tau_s, 0.2 * e.p_supply_noise_pa, dtype
    )
    return ps, jnp.maximum(pr, 0.05e6)


@scenario_stream
def fast_pressures(
    key, t_s: Float[Array, " T"], x_cmd_m: Float[Array, " T"], p_supply_slow, p_return_slow, dt_s: float, e: EnvironmentSettings
) -> tuple[Float[Array, " T"], Float[Array, " T"]]:
    """Supply and return pressure at the controller rate: slow part + pump ripple + demand [Pa].

    p_s = p_s,slow + A_r sin(2π f_r t + φ) - k_dip |v̂|,  p_r = p_r,slow + k_ret |v̂|,
    φ ~ U[0, 2π) per key; v̂ the rod-speed estimate of `demand_speed` [m/s].
    """
    phi = 2.0 * jnp.pi * jax.random.uniform(key, (), t_s.dtype)
    rate = jnp.abs(demand_speed(x_cmd_m, dt_s, e))
    ps = p_supply_slow + e.p_supply_ripple_pa * jnp.sin(2.0 * jnp.pi * e.pump_ripple_hz * t_s + phi) - e.p_supply_dip_pa_per_m_per_s * rate
    pr = p_return_slow + e.p_return_rise_pa_per_m_per_s * rate
    return ps, pr


def demand_speed(x_cmd_m: Float[Array, " T"], dt_s: float, e: EnvironmentSettings) -> Float[Array, " T"]:
    """Rod-speed estimate behind the flow demand: a rate-limited first-order follower of the command.

    v̂ = clip((x_cmd - ŷ)/τ, ±v_max), ŷ' = ŷ + v̂ dt (τ = ``demand_loop_tau_s`` ≈ 1/(K_p K_v),
    v_max = ``demand_max_speed_m_per_s``); an ideal command step thus draws the no-load flow until
    the rod has arrived, not an infinite flow [m/s].
    """

    def body(y, xc):
        v = jnp.clip((xc - y) / e.demand_loop_tau_s, -e.demand_max_speed_m_per_s, e.demand_max_speed_m_per_s)
        return y + v * dt_s, v

    _, v = jax.lax.scan(body, x_cmd_m[0], x_cmd_m)
    return v


def phase_vibration_rms(phase: Int[Array, "*n"], e: EnvironmentSettings, dtype=None) -> Float[Array, "*n"]:
    """Broadband vibration rms per phase (taxi, climb, cruise, descent, taxi; -1 → 0) [m/s²]."""
    r = jnp.asarray(
        [e.vib_rms_ground_m_per_s2, e.vib_rms_climb_m_per_s2, e.vib_rms_cruise_m_per_s2,
         e.vib_rms_descent_m_per_s2, e.vib_rms_ground_m_per_s2, 0.0],
        dtype=dtype,
    )
    return r[jnp.where(phase < 0, 5, phase)]


@scenario_stream
def vibration(key, t_s: Float[Array, " T"], rms_m_per_s2, tone_m_per_s2, dt_s: float, e: EnvironmentSettings):
    """Airframe vibration at the actuator mounts [m/s²]: OU broadband (corner f_c) × rms + tone.

    **Arguments:** tick times ``(T,)`` [s]; broadband rms (scalar or ``(T,)``) [m/s²]; tone
    amplitude [m/s²] at ``vib_tone_hz`` with a random phase.
    """
    kb, kp = jax.random.split(key)
    tau = 1.0 / (2.0 * math.pi * e.vib_bandwidth_hz)
    broad = ou_series(kb, t_s.shape[0], dt_s, tau, rms_m_per_s2, t_s.dtype)
    phi = 2.0 * jnp.pi * jax.random.uniform(kp, (), t_s.dtype)
    return broad + tone_m_per_s2 * jnp.sin(2.0 * jnp.pi * e.vib_tone_hz * t_s + phi)


@scenario_stream
def add_noise(key, signals: dict[str, Array], levels: dict[str, float]) -> dict[str, Array]:
    """Add electrical noise: s + σ_s η, η ~ N(0, 1) white, independent per signal and sample.

    **Arguments:**
    - ``key``: PRNG key; signal ``name`` uses ``fold_in(key, i)`` with i its rank in sorted names,
      so the result does not depend on dict order.
    - ``signals``: name → array (any shape, floating dtype).
    - ``levels``: name → noise std in the unit of the signal; signals without a level pass unchanged.

    **Returns:** a new dict with the same keys, shapes and dtypes.

    **Raises:** `ValueError` for a level whose signal is missing (a misspelt name) or a negative level.
    """
    unknown = sorted(set(levels) - set(signals))
    if unknown:
        raise ValueError(f"add_noise: levels for unknown signals {unknown}, signals are {sorted(signals)}")
    for name, lvl in levels.items():
        if isinstance(lvl, (int, float)) and lvl < 0:
            raise ValueError(f"add_noise: level {name} = {lvl} is negative")
    out = {}
    for i, name in enumerate(sorted(signals)):
        s = signals[name]
        if name in levels:
            eta = jax.random.normal(jax.random.fold_in(key, i), jnp.shape(s), jnp.result_type(s))
            out[name] = s + jnp.asarray(levels[name], jnp.result_type(s)) * eta
        else:
            out[name] = s
    return {k: out[k] for k in signals}


def noise_levels(e: EnvironmentSettings) -> dict[str, float]:
    """Default noise std per measured signal name (lvdt_1, lvdt_2, spool_1, spool_2, dp_1, dp_2, current_1, current_2)."""
    d = {}
    for i in (1, 2):
        d[f"lvdt_{i}"] = e.noise_lvdt_m
        d[f"spool_{i}"] = e.noise_spool_m
        d[f"dp_{i}"] = e.noise_dp_pa
        d[f"current_{i}"] = e.noise_current_a
    return d
