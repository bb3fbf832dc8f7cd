r"""On-board usage estimates: the fault laws' usage measures computed from what the aircraft measures.

The fault laws grow from the usage measures of `ehsa_jax.faults.usage`, computed on the usage
track with the simulator's truth: the modelled servo current under the true load, the true fluid
temperature, the true gust load. A PHM system on the aircraft sees none of those truths, only its
channels, so a prognoser that propagates a fault by its law (`ehsa_jax.phm`) must be driven by
measures computed from them. This module computes, per flight and from the same usage track, the
same measures from the measured or on-board-estimated channels (docs/model.md §3.5):

- **spring** (crack): the rainflow histogram of the *measured* servo current of the active valve:
  the modelled current (the physical current of the low-rate model) plus the current sensor's
  white noise (``environment.noise_current_a``, 5 µA) at every point of the current sequence.
- **magnet** (demagnetization): the excess integral of a magnet temperature *estimated* on board:
  the fluid temperature from the fluid's first-order warm-up law (`ehsa_jax.scenario.environment`)
  driven by the measured outside air temperature and the air/ground state, with the fleet's mean
  equilibrium temperature (the per-flight equilibrium, 5 K std, is not measured), then the
  magnet's thermal model (`ehsa_jax.faults.usage.magnet_temperature`) on it, the coil heating from
  the measured current (the coil resistance at the estimated fluid temperature). The sensor noise
  adds σ² ≈ 2.5e-11 A² to a mean square current of ~1e-6 A², which is left out.
- **gust** (jet pipe): the exceedance excess of a gust load *estimated* from ΔP: the load measured
  by the ΔP transducer, A_p ΔP (the 1 kHz transducer averaged over each usage sample, so its noise
  std is ``noise_dp_pa`` A_p / √(1000 / usage rate)), less the aerodynamic stiffness load of the
  aircraft's hinge-moment law at its air data, k_L(q̄) x_cmd, less the slow trim load k_L x_o (its
  centred moving average over `TRIM_WINDOW_S`, since the trim offset x_o is not known).
- **bearing** (rod-end wear): the bearing work with the active actuator's load measured by ΔP (as
  for the gust) and the rod travel from the commands the ECU gives (the rod follows them; the LVDT's
  20 µm noise differenced at 10 Hz would add metres of spurious travel per flight).
- **valve** (spool wear): the volume through the open metering edges from the commanded travel, and
  the pressurised time, which the ECU knows: the estimates are the law's measures themselves.

What each estimate costs against the truth-based measure is measured in
tests/test_onboard.py and experiments/onboard_usage.py (docs/design.md, "On-board usage").

All are written for one flight of one aircraft; ``measures`` picks the groups (`usage.MEASURES`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..scenario import environment as env
from ..scenario.flight import Flight
from ..scenario.settings import ScenarioSettings
from . import usage as U

TRIM_WINDOW_S = 60.0
"""Length of the centred moving average that removes the slow trim load from the ΔP load [s]."""

ECU_RATE_HZ = 1000.0
"""Rate of the ECU's samples of ΔP and current, averaged over each usage sample [Hz]."""

NAMES: dict[str, tuple[str, ...]] = {
    "spring": ("ob_spring_cycles", "ob_spring_range_sum_a"),
    "magnet": ("ob_magnet_excess_ks",),
    "gust": ("ob_gust_excess_n",),
    "bearing": ("ob_bearing_work_nm",),
    "valve": ("ob_valve_volume_m3", "ob_valve_on_s"),
}
"""The flight-table columns of each measure group's on-board estimate (per flight, not accumulated)."""

SOURCES: dict[str, str] = {
    "ob_spring_cycles": "rainflow of the servo current measured by the ECU",
    "ob_spring_range_sum_a": "rainflow of the servo current measured by the ECU",
    "ob_magnet_excess_ks": "magnet temperature estimated from the outside air temperature, air/ground state and coil current",
    "ob_gust_excess_n": "gust load estimated from the delta-p transducer, the air data and the position commands",
    "ob_bearing_work_nm": "load from the delta-p transducer, rod travel from the position commands",
    "ob_valve_volume_m3": "rod travel from the position commands",
    "ob_valve_on_s": "pressurised time from the engine-run signal",
}
"""Where each on-board column comes from (the measurability guard of `ehsa_jax.diagnostics.selection`)."""

UNITS: dict[str, str] = {"ob_spring_cycles": "-", "ob_spring_range_sum_a": "A", "ob_magnet_excess_ks": "K s",
                         "ob_gust_excess_n": "N", "ob_bearing_work_nm": "N m",
                         "ob_valve_volume_m3": "m^3", "ob_valve_on_s": "s"}
"""The unit of each on-board column."""

PER_AIRCRAFT: tuple[str, ...] = ("ob_gust_excess_n",)
"""On-board columns of the aircraft (the gust load acts on the surface); the others are per actuator."""


def measured_load(key, cur: dict, settings: ScenarioSettings, k: U.UsageConstants = U.CONSTANTS) -> Float[Array, " N"]:
    """The actuator load the ΔP transducer measures, A_p ΔP, at the usage samples [N]: the model's
    load plus the transducer's noise averaged over a usage sample (module doc)."""
    f = cur["f_load"]
    per = ECU_RATE_HZ / settings.usage_rate_hz
    std = settings.environment.noise_dp_pa * k.piston_area_m2 / math.sqrt(max(per, 1.0))
    return f + std * jax.random.normal(key, f.shape, f.dtype)


def centred_mean(x: Float[Array, " N"], valid, width: int) -> Float[Array, " N"]:
    """Centred moving average of the valid samples over ``width`` samples (fewer at the ends) [unit of x]."""
    w = jnp.where(valid, 1.0, 0.0).astype(x.dtype)
    h = width // 2
    cx = jnp.concatenate([jnp.zeros((1,), x.dtype), jnp.cumsum(x * w)])
    cw = jnp.concatenate([jnp.zeros((1,), x.dtype), jnp.cumsum(w)])
    n = x.shape[0]
    i = jnp.arange(n)
    lo, hi = jnp.clip(i - h, 0, n), jnp.clip(i + h + 1, 0, n)
    return (cx[hi] - cx[lo]) / jnp.maximum(cw[hi] - cw[lo], 1.0)


def estimated_gust_load(f_meas, flight: Flight, settings: ScenarioSettings) -> Float[Array, " N"]:
    """F̂_d = A_p ΔP − k_L(q̄) x_cmd − (its centred mean over `TRIM_WINDOW_S`) [N] (module doc)."""
    u = flight.usage
    x = u.cmd_basic_m + u.cmd_gust_m
    res = jnp.where(u.valid, f_meas - u.k_load_n_per_m * x, 0.0)
    width = max(1, int(round(TRIM_WINDOW_S * settings.usage_rate_hz)))
    return jnp.where(u.valid, res - centred_mean(res, u.valid, width), 0.0)


def estimated_fluid_temperature(flight: Flight, settings: ScenarioSettings) -> Float[Array, " N"]:
    """The fluid temperature an on-board model gives from the measured outside air temperature [K]:
    the warm-up law with the fleet's mean equilibrium temperature, from the ambient at engine start."""
    u = flight.usage
    e = settings.environment
    t_amb = jnp.where(u.valid, u.temp_ambient_k, u.temp_ambient_k[0])
    airborne = ((u.phase >= 1) & (u.phase <= 3)).astype(t_amb.dtype)
    dt = 1.0 / settings.usage_rate_hz
    return env.fluid_temperature(t_amb, airborne, t_amb[0], e.temp_fluid_eq_mean_k, dt, e)


def onboard_measures(key, flight: Flight, settings: ScenarioSettings, active, measures: tuple[str, ...],
                     k: U.UsageConstants = U.CONSTANTS) -> dict[str, Array]:
    """The on-board estimates of one flight's usage measures (module doc), for the groups ``measures``.

    **Arguments:** ``key`` the flight's own key for the sensor noise; ``flight`` its usage track;
    ``active`` the active actuator (0 or 1); ``measures`` groups of `usage.MEASURES`.

    **Returns:** dict with the `NAMES` of the groups asked for: ``ob_spring_cycles`` and
    ``ob_spring_range_sum_a`` ``(2, B)`` [-, A]; ``ob_magnet_excess_ks`` ``(2, G_T)`` [K s];
    ``ob_gust_excess_n`` ``(G_F,)`` [N]; ``ob_bearing_work_nm`` ``(2,)`` [N m]; ``ob_valve_volume_m3``
    ``(2,)`` [m³] and ``ob_valve_on_s`` ``(2,)`` [s].
    """
    unknown = set(measures) - set(U.MEASURES)
    if unknown:
        raise ValueError(f"unknown usage measures {sorted(unknown)}; allowed: {', '.join(U.MEASURES)}")
    if not measures:
        return {}
    u = flight.usage
    dt = 1.0 / settings.usage_rate_hz
    k_cur, k_load = jax.random.split(key)
    cur = U.valve_current(flight, settings, k)
    is_active = jnp.arange(2, dtype=jnp.asarray(active).dtype) == active
    out = {}
    if "spring" in measures:
        seq = U.current_sequence(cur)
        noisy = seq + settings.environment.noise_current_a * jax.random.normal(k_cur, seq.shape, seq.dtype)
        per = seq.shape[0] // u.valid.shape[0]
        red = U.block_extrema(noisy, U.BLOCK_SAMPLES * per)
        vblk = U.block_extrema(jnp.repeat(u.valid, per).astype(seq.dtype), U.BLOCK_SAMPLES * per) > 0
        counts, sums, _ = U.rainflow_histogram(red, vblk, U.range_edges(seq.dtype))
        out["ob_spring_cycles"] = jnp.where(is_active[:, None], counts, 0.0)
        out["ob_spring_range_sum_a"] = jnp.where(is_active[:, None], sums, 0.0)
    if "magnet" in measures:
        t_f = estimated_fluid_temperature(flight, settings)
        t_amb = jnp.where(u.valid, u.temp_ambient_k, u.temp_ambient_k[0])
        r_coil = k.coil_r20_ohm * (1.0 + 0.00393 * (t_f - 293.15))
        ms = cur["i_slow"] ** 2 + jnp.sum(cur["i_event"] ** 2 * jnp.minimum(cur["edge_s"] / dt, 1.0), axis=0)
        power = jnp.where(is_active[:, None], (r_coil * ms)[None, :], 0.0)
        temps = jax.vmap(lambda p: U.magnet_temperature(t_f, t_amb, p, dt, t_amb[0], k))(power)
        out["ob_magnet_excess_ks"] = jax.vmap(lambda t: U.excess_integral(t, u.valid, U.MAGNET_T0_GRID_K, dt))(temps)
    if "gust" in measures or "bearing" in measures:
        f_meas = measured_load(k_load, cur, settings, k)
        if "gust" in measures:
            f_d = estimated_gust_load(f_meas, flight, settings)
            out["ob_gust_excess_n"] = U.exceedance_excess(f_d, u.valid, U.GUST_THRESHOLD_GRID_N)
        if "bearing" in measures:
            out["ob_bearing_work_nm"] = U.bearing_work(dict(cur, f_load=jnp.where(u.valid, f_meas, 0.0)), settings, active, k)
    if "valve" in measures:
        out["ob_valve_volume_m3"], out["ob_valve_on_s"] = U.valve_flow(cur, u.valid, settings, active, k)
    return out
