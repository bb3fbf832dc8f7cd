"""The pre-flight check (P-BIT-like PHM test, paper §9.3): command sequence and ground inputs.

The paper's Fig. 6 sequence is not reproduced in its text, so the sequence is designed here, each
segment for the degradations it exposes (fault modes of PHYSICS §3 and the features of §4):

1. **Settle at null** (``settle_s``): the integrator current needed to hold the null position is the
   *null bias* (jet-pipe distortion, §3.3; gap imbalance), measured without motion.
2. **Steps of several sizes, both directions** (``step_sizes_m``, default 1, 5, 20 mm; each
   +s, back to 0, -s, back to 0, held ``step_hold_s``):
   - small steps stay linear: time constant 1/(K_p K_v) → flow gain, servo-valve *mechanical gain*
     (spool position / current: crack of the feedback spring raises it, demagnetization lowers it);
   - the large step saturates the valve: slope = no-load rod speed (flow saturation, supply
     pressure), spool stroke, current limit;
   - both directions and the returns through null expose asymmetry (null bias) and the dead zone
     of a worn rod end (*backlash*) at each reversal.
3. **Slow triangular ramp** (±``ramp_amplitude_m`` at ``ramp_rate_m_per_s``): quasi-static motion, so
   the current is dominated by the friction force and the valve threshold; the current difference
   between the up and down ramps at the same position is the *hysteresis* loop (seal friction,
   spool friction), and the lag at the two reversals is the backlash.
4. **2 Hz sinusoid** (``sine_cycles`` cycles of ±``sine_amplitude_m``, an integer number of periods,
   well below the rate limit): the classical check signal (PHYSICS §4.6, paper Fig. 3). The
   current/spool ratio at 2 Hz gives the mechanical gain with high SNR (lock-in over whole
   cycles), the mean current over whole cycles gives the null bias, and the gain/phase of the rod
   position gives the loop response (demagnetization: lower torque-motor gain).
5. **Settle at null** again, to close the sequence on the null-bias reading.

The sequence is run in **4 configurations** (the leading axis of the result, in this order):
``c = 0``: actuator 1 active, 2 standby, lane 1; ``c = 1``: actuator 1 active, lane 2;
``c = 2``: actuator 2 active, 1 standby, lane 1; ``c = 3``: actuator 2 active, lane 2
(i.e. ``active = c div 2``, ``lane = c mod 2``).

**Ground conditions** (random per key): ambient temperature, fluid warming from it since the pumps
started (continuing over the 4 configurations), supply/return offsets, fluctuations, ripple and
demand dips, ground wind (mean exponential, Dryden low-altitude turbulence carried by the wind) and
its small hinge load, taxi/idle vibration. Electrical noise is not an input: the simulator's sensor
model adds it with `environment.add_noise`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..inputs import PairInputs
from . import environment as env
from .flight import reference_qbar
from .settings import PreflightSettings, ScenarioSettings
from .turbulence import dryden_sample, low_altitude_parameters
from .streams import scenario_stream

N_CONFIGURATIONS = 4
RHO_GROUND = 1.225  # ISA sea-level air density [kg/m^3]


def preflight_segments(ps: PreflightSettings) -> list[tuple[str, float, float]]:
    """The segments of the sequence as ``(name, start_s, end_s)`` (for feature extraction)."""
    segs, t = [], 0.0

    def add(name, dur):
        nonlocal t
        segs.append((name, t, t + dur))
        t += dur

    add("settle", ps.settle_s)
    for s in ps.step_sizes_m:
        add(f"step_+{s * 1e3:g}mm", ps.step_hold_s)
        add(f"return_+{s * 1e3:g}mm", ps.step_hold_s)
        add(f"step_-{s * 1e3:g}mm", ps.step_hold_s)
        add(f"return_-{s * 1e3:g}mm", ps.step_hold_s)
    add("ramp", 4.0 * ps.ramp_amplitude_m / ps.ramp_rate_m_per_s)
    add("sine", ps.sine_cycles / ps.sine_frequency_hz)
    add("settle_end", ps.settle_s)
    return segs


def preflight_command(ps: PreflightSettings) -> np.ndarray:
    """The pre-flight command sequence x(t) at ``rate_hz``, ``(T,)`` [m] (module doc), a NumPy constant.

    Steps are ideal steps of the ECU command (the loop and rate limit shape the response); the ramp
    is a triangle 0 → +a → -a → 0; the sine is a sin(2π f t) over whole cycles.
    """
    segs = preflight_segments(ps)
    n = int(round(segs[-1][2] * ps.rate_hz))
    t = np.arange(n) / ps.rate_hz
    x = np.zeros(n)
    for name, t0, t1 in segs:
        m = (t >= t0) & (t < t1)
        tau = t[m] - t0
        if name.startswith("step_"):
            x[m] = float(name[5] + "1") * float(name[6:-2]) * 1e-3
        elif name == "ramp":
            a, r = ps.ramp_amplitude_m, ps.ramp_rate_m_per_s
            q = a / r  # quarter period [s]
            x[m] = np.where(tau < q, r * tau, np.where(tau < 3 * q, a - r * (tau - q), -a + r * (tau - 3 * q)))
        elif name == "sine":
            x[m] = ps.sine_amplitude_m * np.sin(2 * np.pi * ps.sine_frequency_hz * tau)
    return x


@scenario_stream
def preflight_inputs(key, settings: ScenarioSettings, dtype=None) -> PairInputs:
    """`PairInputs` of the pre-flight check in its 4 configurations, leading axis 4, at ``rate_hz``.

    **Arguments:** ``key`` typed PRNG key (same key → same inputs); ``settings`` static; ``dtype``
    floating dtype (default float).

    **Returns:** `PairInputs` with fields ``(4, T)`` (``(4, T, 2)`` for solenoid and lane), the
    configurations in the order of the module doc. `preflight_conditions` gives the ground
    conditions drawn for the same key.
    """
    return _preflight(key, settings, dtype)[0]


@scenario_stream
def preflight_conditions(key, settings: ScenarioSettings, dtype=None) -> dict[str, Array]:
    """The ground conditions `preflight_inputs` draws for ``key`` (for the dataset's W block).

    **Returns:** ``temp_ambient_k`` [K], ``wind_m_per_s`` [m/s], ``wind_incidence_rad`` [rad],
    ``p_supply_offset_pa``, ``p_return_offset_pa`` [Pa] (scalars) and ``t_start_s`` ``(4,)`` [s]
    (start of each configuration from pump start, including the warm-up).
    """
    return _preflight(key, settings, dtype)[1]


@scenario_stream
def _preflight(key, settings: ScenarioSettings, dtype=None) -> tuple[PairInputs, dict[str, Array]]:
    dtype = jnp.result_type(float) if dtype is None else dtype
    ps, fl, es, ls, ts = settings.preflight, settings.flight, settings.environment, settings.loads, settings.turbulence
    x = jnp.asarray(preflight_command(ps), dtype)
    n = x.shape[0]
    dt = 1.0 / ps.rate_hz
    k_amb, k_wind, k_dir, k_ps, k_pr, k_eq, k_cfg = jax.random.split(key, 7)
    t_amb = fl.ground_temp_mean_k + fl.ground_temp_std_k * jax.random.normal(k_amb, (), dtype)
    wind = jnp.minimum(-ps.wind_mean_m_per_s * jnp.log1p(-jax.random.uniform(k_wind, (), dtype)), ps.wind_max_m_per_s)
    incidence = 0.2 * (2.0 * jax.random.uniform(k_dir, (), dtype) - 1.0)
    p_off_s = es.p_supply_std_pa * jax.random.normal(k_ps, (), dtype)
    p_off_r = es.p_return_std_pa * jax.random.normal(k_pr, (), dtype)
    t_eq = es.temp_fluid_eq_mean_k + es.temp_fluid_eq_std_k * jax.random.normal(k_eq, (), dtype)
    t_eq = t_eq + es.temp_fluid_ambient_coupling * (t_amb - 288.15)
    seq_s = n * dt
    t_start = es.temp_fluid_preflight_warmup_s + jnp.arange(N_CONFIGURATIONS, dtype=dtype) * (seq_s + ps.gap_s)
    t_rel = dt * jnp.arange(n, dtype=dtype)
    q_ref = reference_qbar(settings)
    v_wind = jnp.maximum(wind, 0.5)
    sigma, length = low_altitude_parameters(jnp.asarray(3.0, dtype), wind)

    def one(k, c):
        kt, kp, ks, kv = jax.random.split(k, 4)
        t_abs = t_start[c] + t_rel
        temp_f = t_eq + (t_amb - t_eq) * jnp.exp(-t_abs / es.temp_fluid_tau_ground_s)
        v = jnp.full((n,), v_wind, dtype)
        gust, _ = dryden_sample(kt, v, jnp.broadcast_to(sigma, (n, 3)), jnp.broadcast_to(length, (n, 3)), dt)
        qbar = 0.5 * RHO_GROUND * jnp.maximum(wind + gust[:, 0], 0.0) ** 2
        k_load = ls.k_load_max_n_per_m * qbar / q_ref
        across = gust[:, 2] if ts.gust_axis == "vertical" else gust[:, 1]
        f_dist = k_load * ls.lever_arm_m * ts.hinge_alpha_to_delta_ratio * (incidence + across / v_wind)
        p_s, p_r = env.slow_pressures(ks, n, dt, p_off_s, p_off_r, es, dtype)
        p_s, p_r = env.fast_pressures(kp, t_rel, x, p_s, p_r, dt, es)
        vib = env.vibration(kv, t_rel, es.vib_rms_ground_m_per_s2, 0.0, dt, es)
        active, lane = c // 2, c % 2
        sol = jnp.broadcast_to((jnp.arange(2, dtype=jnp.int32) == active).astype(dtype), (n, 2))
        return PairInputs(
            x_cmd=x,
            k_load=k_load,
            x_load_offset=jnp.zeros((n,), dtype),
            f_dist=f_dist,
            p_supply=p_s,
            p_return=p_r,
            temp_fluid=temp_f,
            solenoid_on=sol,
            lane=jnp.full((n, 2), lane.astype(dtype), dtype),
            accel_vib=vib,
        )

    inputs = jax.vmap(one)(jax.random.split(k_cfg, N_CONFIGURATIONS), jnp.arange(N_CONFIGURATIONS, dtype=jnp.int32))
    conditions = {
        "temp_ambient_k": t_amb,
        "wind_m_per_s": wind,
        "wind_incidence_rad": incidence,
        "p_supply_offset_pa": p_off_s,
        "p_return_offset_pa": p_off_r,
        "t_start_s": t_start,
    }
    return inputs, conditions


def preflight_duration_s(ps: PreflightSettings) -> float:
    """Length of one configuration's sequence [s]."""
    return preflight_segments(ps)[-1][2]


__all__ = ["N_CONFIGURATIONS", "preflight_command", "preflight_conditions", "preflight_duration_s", "preflight_inputs",
           "preflight_segments"]
