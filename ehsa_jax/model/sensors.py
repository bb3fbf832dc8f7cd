"""Sensors and converters (PHYSICS.md §1.9).

The analogue parts (LVDT demodulation filter, spool-LVT filter, ΔP transducer lag) are states of
the vector field; sampling, noise and ADC quantization happen at the controller ticks.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.random as jr

from ..params import SensorParams


def lvdt_filter_rates(se: SensorParams, f1, f2, y_rel):
    r"""Second-order LVDT demodulation filter 1/(s²/ω² + 2ζ s/ω + 1): (ḟ1, ḟ2) [m/s, m/s²]."""
    w = se.lvdt_wn
    return f2, w * w * (y_rel - f1) - 2.0 * se.lvdt_zeta * w * f2


def first_order_rate(tau, f, u):
    r"""First-order lag ḟ = (u − f)/τ [units of u per s]."""
    return (u - f) * (1.0 / tau)


def quantize(x, full_range, bits):
    r"""ADC/DAC quantization over [−range, +range] with 2^bits levels, saturating [units of x].

    q = 2 range / 2^bits;  x_q = q round(x / q), clipped to ±range.
    """
    q = 2.0 * full_range / jnp.exp2(bits)
    return jnp.clip(q * jnp.round(x / q), -full_range, full_range)


NOISE_FIELDS = ("lvdt", "spool_lvt", "dp", "coil_current", "coil_voltage", "solenoid_current", "solenoid_voltage",
                "mode_lvt")


def sample(key, se: SensorParams, raw: dict, dtype) -> dict:
    r"""Sample the measured signals at a controller tick: add white noise, then quantize.

    **Arguments:**
    - ``key``: PRNG key of this tick (one draw serves every channel).
    - ``raw``: noiseless analogue sensor outputs, each of shape ``(2,)`` or ``(2, 2)``.

    **Returns:** the same keys, as the ECU reads them.
    """
    sigma = {
        "lvdt": se.lvdt_noise,
        "spool_lvt": se.lvt_noise,
        "dp": se.dp_noise,
        "coil_current": se.current_noise,
        "coil_voltage": se.voltage_noise,
        "solenoid_current": se.sol_current_noise,
        "solenoid_voltage": se.voltage_noise,
        "mode_lvt": se.mode_lvt_noise,
    }
    sizes = [raw[name].size for name in NOISE_FIELDS]
    eta = jr.normal(key, (sum(sizes),), dtype)
    out = {}
    start = 0
    for name, size in zip(NOISE_FIELDS, sizes):
        x = raw[name]
        out[name] = x + sigma[name] * eta[start: start + size].reshape(x.shape)
        start += size
    out["lvdt"] = quantize(out["lvdt"], se.lvdt_range, se.lvdt_bits)
    out["spool_lvt"] = quantize(out["spool_lvt"], se.lvt_range, se.lvt_bits)
    out["dp"] = quantize(out["dp"], se.dp_range, se.dp_bits)
    out["coil_current"] = quantize(out["coil_current"], se.current_range, se.current_bits)
    out["coil_voltage"] = jnp.clip(out["coil_voltage"], -se.voltage_range, se.voltage_range)
    return out
