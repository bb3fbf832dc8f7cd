"""Controller-rate `PairInputs` of the K high-fidelity in-flight windows of one flight.

Each window k starts at ``plan.window_start_s[k]`` snapped down to the usage-track grid (sample
i₀), so that it continues the flight's own realisation:
- the trajectory (phase, h, V, q̄, s) is evaluated from the plan at every tick (`flight.trajectory`);
- the Dryden state at tick 0 is the usage track's state at i₀ and is advanced exactly at the
  controller step (so the window's gusts are the 1 kHz refinement of the usage gusts);
- the random commands are the usage track's own events (`commands.track_events`, for the samples
  from i₀ - lookback to the window end), plus the basic sequence, plus
  the FCC gust response started from the usage filter output at i₀; rate limited and clipped
  (the rate limiter starts at the window's first target value: no history before the window);
- fluid temperature and slow pressures are interpolated from the usage track; ripple, demand dip and
  rise, and vibration are added at the controller rate.

**Active actuator and lane.** The active actuator alternates between flights:
``active = flight_index mod 2`` (even flights: actuator 1 active, 2 in standby); the electrical lane
alternates every two flights, ``lane = (flight_index div 2) mod 2``, so that four consecutive
flights cover the four configurations of the pre-flight check. ``flight_index`` may be traced.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..inputs import PairInputs
from . import commands as cmd
from . import environment as env
from . import loads
from .flight import Flight, gust_across, trajectory
from .settings import ScenarioSettings
from .turbulence import dryden_series
from .streams import scenario_stream


def configuration(flight_index, n_ticks: int, dtype) -> tuple[Float[Array, "T 2"], Float[Array, "T 2"]]:
    """``(solenoid_on, lane)`` ``(T, 2)`` of a flight: active = index mod 2, lane = (index div 2) mod 2."""
    idx = jnp.asarray(flight_index, jnp.int32)
    active = idx % 2
    lane = (idx // 2) % 2
    sol = jnp.broadcast_to((jnp.arange(2, dtype=jnp.int32) == active).astype(dtype), (n_ticks, 2))
    return sol, jnp.full((n_ticks, 2), lane.astype(dtype), dtype)


def _interp_track(field: Float[Array, " N"], t_s: Float[Array, " T"], rate_hz: float) -> Float[Array, " T"]:
    """Linear interpolation of a usage-track field (grid k / rate) at times t [s]."""
    x = t_s * rate_hz
    i = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, field.shape[0] - 2)
    f = jnp.clip(x - i.astype(t_s.dtype), 0.0, 1.0)
    return field[i] * (1.0 - f) + field[i + 1] * f


def window_start_index(flight: Flight, settings: ScenarioSettings):
    """Usage-track sample index i₀ at which each window starts, ``(K,)`` int32."""
    return jnp.floor(flight.plan.window_start_s * settings.usage_rate_hz).astype(jnp.int32)


@scenario_stream
def one_window(key, flight: Flight, i0, settings: ScenarioSettings) -> dict[str, Array]:
    """Fields of one window starting at usage sample ``i0`` (see module doc), each ``(T,)``."""
    u, plan = flight.usage, flight.plan
    c, ls, ts, es = settings.commands, settings.loads, settings.turbulence, settings.environment
    rate_u = settings.usage_rate_hz
    dt = 1.0 / settings.windows.rate_hz
    n = settings.n_window_ticks
    dtype = u.time_s.dtype
    k_turb, k_press, k_vib = jax.random.split(key, 3)
    t = u.time_s[i0] + dt * jnp.arange(n, dtype=dtype)
    tr = trajectory(t, plan, settings)
    air = tr["airborne"]
    gust, _ = dryden_series(k_turb, tr["tas_m_per_s"], tr["altitude_m"], plan.severity, dt, u.turb_state[i0],
                            min_altitude_m=ts.min_altitude_m)
    gust = gust * air[:, None]
    ld = loads.load_inputs(tr["s_load"], air, tr["qbar_pa"], plan.cruise_qbar_pa, plan.ch0_over_chdelta,
                           tr["tas_m_per_s"], gust, ls, ts)
    # commands: usage events of the samples that can overlap the window
    lookback = int(math.ceil(max(c.large_duration_max_s, c.small_duration_max_s) * rate_u))
    n_samp = int(math.ceil(settings.windows.length_s * rate_u)) + 1
    idx = i0 - lookback + jnp.arange(lookback + n_samp, dtype=jnp.int32)
    ok = (idx >= 0) & (idx < u.time_s.shape[0])
    idx_c = jnp.clip(idx, 0, u.time_s.shape[0] - 1)
    # (samples, slots), the order in which the pulses are summed
    amp = jnp.where(ok[:, None], u.event_amplitude_m[:, idx_c].T, 0.0)
    events = cmd.CommandEvents(onset_s=u.event_onset_s[:, idx_c].T, amplitude_m=amp,
                               duration_s=u.event_duration_s[:, idx_c].T,
                               large=jnp.zeros(amp.shape, bool), active=amp != 0.0)
    x_v = cmd.sum_pulses(t, events, c.edge_fraction)
    basic = cmd.basic_events(plan.t_takeoff_s, plan.t_top_of_climb_s, plan.t_top_of_descent_s, plan.t_landing_s, c)
    x_b = cmd.basic_command(t, tr["phase"], basic, c)
    incidence = jnp.where(air > 0, gust_across(gust, ts) / jnp.maximum(tr["tas_m_per_s"], 1.0), 0.0)
    y0 = u.cmd_gust_m[i0] / (-c.fcc_gust_gain * ls.lever_arm_m) if c.fcc_gust_gain > 0 else None
    x_l = cmd.gust_command(incidence, dt, c, ls.lever_arm_m, y0)
    x_cmd = cmd.limit_command(x_b + x_v + x_l, dt, c)
    # environment
    ps_slow = _interp_track(u.p_supply_pa, t, rate_u)
    pr_slow = _interp_track(u.p_return_pa, t, rate_u)
    # ripple and vibration carry random phases: use the exact in-window time (float32-safe)
    t_rel = dt * jnp.arange(n, dtype=dtype)
    ps, pr = env.fast_pressures(k_press, t_rel, x_cmd, ps_slow, pr_slow, dt, es)
    rms = env.phase_vibration_rms(tr["phase"], es, dtype)
    vib = env.vibration(k_vib, t_rel, rms, es.vib_tone_m_per_s2 * air, dt, es)
    return {
        "x_cmd": x_cmd,
        "k_load": ld["k_load"],
        "x_load_offset": ld["x_load_offset"],
        "f_dist": ld["f_dist"],
        "p_supply": ps,
        "p_return": pr,
        "temp_fluid": _interp_track(u.temp_fluid_k, t, rate_u),
        "accel_vib": vib,
    }


@scenario_stream
def window_inputs(key, flight: Flight, settings: ScenarioSettings, flight_index) -> PairInputs:
    """`PairInputs` of the K in-flight windows at the controller rate, leading axis K.

    **Arguments:**
    - ``key``: PRNG key for what is new at the controller rate (turbulence refinement, ripple phase,
      vibration); the random commands come from the flight's usage track.
    - ``flight``: the `Flight` (plan, usage track, event key) from `flight.sample_flight`.
    - ``settings``: static `ScenarioSettings` (K, window length and rate).
    - ``flight_index``: index of the flight in the aircraft's life (int, may be traced); sets the
      active actuator and the lane (module doc).

    **Returns:** `PairInputs` with fields ``(K, T)`` (``(K, T, 2)`` for solenoid and lane),
    T = ``settings.n_window_ticks``; the tick times are `window_times`.
    """
    i0 = window_start_index(flight, settings)
    keys = jax.random.split(key, i0.shape[0])
    w = jax.vmap(lambda k, i: one_window(k, flight, i, settings))(keys, i0)
    n, dtype = settings.n_window_ticks, w["x_cmd"].dtype
    sol, lane = configuration(flight_index, n, dtype)
    kk = i0.shape[0]
    return PairInputs(
        x_cmd=w["x_cmd"],
        k_load=w["k_load"],
        x_load_offset=w["x_load_offset"],
        f_dist=w["f_dist"],
        p_supply=w["p_supply"],
        p_return=w["p_return"],
        temp_fluid=w["temp_fluid"],
        solenoid_on=jnp.broadcast_to(sol, (kk, n, 2)),
        lane=jnp.broadcast_to(lane, (kk, n, 2)),
        accel_vib=w["accel_vib"],
    )


def window_times(flight: Flight, settings: ScenarioSettings) -> Float[Array, "K T"]:
    """Tick times of the K windows from engine start, ``(K, T)`` [s] (start snapped to the usage grid)."""
    i0 = window_start_index(flight, settings)
    t0 = flight.usage.time_s[i0]
    dt = 1.0 / settings.windows.rate_hz
    return t0[:, None] + dt * jnp.arange(settings.n_window_ticks, dtype=t0.dtype)[None, :]
