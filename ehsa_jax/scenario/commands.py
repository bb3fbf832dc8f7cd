"""Rod position commands x(t) = x_b(t) + x_v(t) + x_l(t) (paper eq. 2), rod-line coordinates [m].

- **x_b, basic sequence** (`basic_command`): what every flight contains, placed by the flight plan:
  a phase trim level (climb/cruise/descent), the take-off rotation and the landing flare, and
  ``turns_per_climb_descent`` standard turns in climb and in descent (roll-in pulse, 60 s in the
  turn, roll-out pulse of opposite sign; turn direction alternates).
- **x_v, variable sequence** (`track_events`, `sum_pulses`): random commands that differ in
  every flight. Paper §6.1: "most of the time ... commands of very small amplitude and duration,
  occurring randomly. Large commands are seldom given". Events arrive as a Poisson process whose
  rate depends on the phase; each event is *small* (|A| exponential with mean
  ``small_amplitude_m``, clipped at ``small_amplitude_max_m``, duration U[small_duration_*]) or, with
  probability ``large_fraction``, *large* (|A| ~ U[large_amplitude_*], duration U[large_duration_*]),
  with a random sign. Each is a pulse with raised-cosine edges (`pulse`).
- **x_l, FCC gust response** (`gust_command`): the flight control computer counters the incidence
  change of a gust: x_l = -G r_h LPF(w_g/V), a first-order lag ``fcc_lag_s`` of gain G = ``fcc_gust_gain``.

Random events are drawn per *usage-track sample*, at most ``max_events_per_sample`` M per sample
(the Poisson count is truncated, P ≈ (λΔt)^{M+1}/(M+1)!), for the whole track at once from the
flight's event key (`track_events`: one uniform per sample for its count, and the attributes of
the events, in sample order, from one draw sized by a tail bound on their number). The usage track
keeps them; a high-fidelity window takes the events of its samples from the track, so windows and usage
agree. The sum is rate limited (FCC rate limiter) and
clipped to the stroke less a margin (`limit_command`).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .settings import CommandSettings
from .streams import scenario_stream

TURN_HOLD_S = 60.0
"""Time between the roll-in and the roll-out command of a basic turn [s]."""


class CommandEvents(eqx.Module):
    """Random command events (variable sequence), one row per event slot.

    - ``onset_s``: start time from engine start [s]; ``amplitude_m``: signed amplitude [m];
      ``duration_s``: pulse duration [s]; ``large``: large-command flag; ``active``: slot used.
    """

    onset_s: Float[Array, "*n"]
    amplitude_m: Float[Array, "*n"]
    duration_s: Float[Array, "*n"]
    large: Bool[Array, "*n"]
    active: Bool[Array, "*n"]


def phase_event_rate(phase: Int[Array, "*n"], c: CommandSettings, dtype=None) -> Float[Array, "*n"]:
    """Mean rate of random commands per phase (taxi, climb, cruise, descent, taxi; -1 → 0) [1/s]."""
    rates = jnp.asarray(
        [c.event_rate_ground_per_s, c.event_rate_climb_per_s, c.event_rate_cruise_per_s,
         c.event_rate_descent_per_s, c.event_rate_ground_per_s, 0.0],
        dtype=dtype,
    )
    return rates[jnp.where(phase < 0, 5, phase)]


def _poisson_truncated(u, lam, m: int):
    """Inverse-CDF Poisson(λ) count truncated at m, from one uniform u (cheap and exact below m)."""
    term = jnp.exp(-lam)
    cdf = term
    count = jnp.zeros(jnp.shape(u), jnp.int32)
    for j in range(m):
        count = count + (u > cdf).astype(jnp.int32)
        term = term * lam / (j + 1)
        cdf = cdf + term
    return count


def _exclusive_cumsum(x: Int[Array, " N"]) -> Int[Array, " N"]:
    """Σ_{j<k} x_j for every k, as a sequential scan (2-3 × faster on the CPU than `jnp.cumsum` for
    a 5-h track, 4 aircraft vmapped)."""
    return jax.lax.scan(lambda acc, v: (acc + v, acc), jnp.zeros((), x.dtype), x)[1]


def phase_rate_max(c: CommandSettings) -> float:
    """The largest of the phase rates of `phase_event_rate` [1/s]."""
    return max(c.event_rate_ground_per_s, c.event_rate_climb_per_s, c.event_rate_cruise_per_s,
               c.event_rate_descent_per_s)


def event_capacity(n_samples: int, dt_s: float, c: CommandSettings, max_rate_per_s: float | None = None,
                   log_risk: float = math.log(1e12)) -> int:
    """Attribute draws E a track of ``n_samples`` samples reserves for its random commands [-].

    The event count S = Σ_k min(N_k, M), N_k ~ Poisson(λ_k Δt), has mean and variance at most
    Λ = n λ_max Δt (the variance by the Poisson Poincaré inequality, Var f(N) ≤ λ for a
    1-Lipschitz f) and increments bounded by M, so Bernstein's inequality gives
    P(S ≥ Λ + t) ≤ exp(−t² / (2(Λ + M t/3))); E = ⌈Λ + t⌉ with the t that makes it e^(−``log_risk``)
    (10⁻¹² per track by default), at most n M. ``max_rate_per_s``: λ_max (default `phase_rate_max`).
    """
    m = c.max_events_per_sample
    rate = phase_rate_max(c) if max_rate_per_s is None else float(max_rate_per_s)
    mean = n_samples * min(rate * dt_s, float(m))
    a = 2.0 * log_risk * m / 3.0
    t = 0.5 * (a + math.sqrt(a * a + 8.0 * log_risk * mean))
    return max(1, min(n_samples * m, math.ceil(mean + t)))


class TrackEvents(eqx.Module):
    """The random command events of a track, ``(M, N)`` slot-major, and the events of each sample
    that did not fit the reserved attribute draws (`event_capacity`; zero but with probability
    below 10⁻¹² per track)."""

    events: CommandEvents
    dropped: Int[Array, " N"]


@scenario_stream
def track_events(event_key, t0_s: Float[Array, " N"], rate_per_s: Float[Array, " N"], dt_s: float,
                 c: CommandSettings, max_rate_per_s: float | None = None) -> TrackEvents:
    """Random command events of every usage sample of a flight (module doc), from the flight's
    ``event_key``.

    **Arguments:** ``t0_s`` sample starts ``(N,)`` [s]; ``rate_per_s`` Poisson rate λ ``(N,)``
    [1/s]; ``dt_s`` usage sample interval [s]; ``max_rate_per_s`` a bound on λ for the attribute
    draws reserved (default `phase_rate_max`; higher rates are drawn, and their events beyond the
    reserve are counted in ``dropped``).

    One uniform per sample gives its count n_k = min(N_k, M) (inverse CDF); the events take, in
    sample order, the columns of one ``(5, E)`` draw of onset within the sample, size class, sign,
    amplitude and duration, E = `event_capacity`: 1 + 5E/N ≈ 1.3 uniforms per sample for a 5-h
    track at the phase rates, against 1 + 5M = 11 drawn per sample for every slot, the same law.

    **Returns:** `TrackEvents`: `CommandEvents` ``(M, N)``, slot-major because on the CPU
    arithmetic on an array whose minor axis is the M = 2 slots costs ~10 × more per element than
    on rows of samples (measured: 51 against 5.7 ns per element for the usage measures' peak-speed
    terms, 4 aircraft vmapped); ``dropped`` ``(N,)``.
    """
    m, n = c.max_events_per_sample, t0_s.shape[0]
    dtype = jnp.result_type(t0_s)
    cap = event_capacity(n, dt_s, c, max_rate_per_s)
    k_count, k_attr = jax.random.split(event_key)
    count = _poisson_truncated(jax.random.uniform(k_count, (n,), dtype), jnp.asarray(rate_per_s, dtype) * dt_s, m)
    u_t, u_l, u_s, ua, ud = jax.random.uniform(k_attr, (5, cap), dtype)
    idx = _exclusive_cumsum(count)[None] + jnp.arange(m, dtype=jnp.int32)[:, None]  # (M, N) event index
    active = (jnp.arange(m, dtype=jnp.int32)[:, None] < count[None]) & (idx < cap)
    dropped = count - jnp.sum(active, axis=0, dtype=jnp.int32)

    def slots(per_event):  # (E,) -> (M, N)
        return jnp.take(per_event, idx, mode="clip")

    # The uniforms are taken to the slots and transformed there: a gather of a computed value
    # fuses its computation into the gather's scalar loop (3 x slower here).
    u_t, u_l, u_s, ua, ud = (slots(u) for u in (u_t, u_l, u_s, ua, ud))
    large = u_l < c.large_fraction
    sign = jnp.where(u_s < 0.5, 1.0, -1.0).astype(dtype)
    small_amp = jnp.minimum(-c.small_amplitude_m * jnp.log1p(-ua), c.small_amplitude_max_m)
    large_amp = c.large_amplitude_min_m + (c.large_amplitude_max_m - c.large_amplitude_min_m) * ua
    small_dur = c.small_duration_min_s + (c.small_duration_max_s - c.small_duration_min_s) * ud
    large_dur = c.large_duration_min_s + (c.large_duration_max_s - c.large_duration_min_s) * ud
    events = CommandEvents(
        onset_s=jnp.asarray(t0_s, dtype)[None] + dt_s * u_t,
        amplitude_m=sign * jnp.where(large, large_amp, small_amp),
        duration_s=jnp.where(large, large_dur, small_dur),
        large=large & active,
        active=active,
    )
    return TrackEvents(events=events, dropped=dropped)


def pulse(t_rel_s: Float[Array, "*n"], duration_s, edge_fraction: float) -> Float[Array, "*n"]:
    """Unit command pulse of a given duration with raised-cosine rise and fall [-].

    p(t) = ½(1 - cos(π t/r)) for 0 ≤ t < r, 1 up to d - r, ½(1 - cos(π (d - t)/r)) down to d, else 0,
    with r = ``edge_fraction`` · d; t measured from the onset [s].
    """
    r = edge_fraction * duration_s
    up = 0.5 * (1.0 - jnp.cos(jnp.pi * jnp.clip(t_rel_s / r, 0.0, 1.0)))
    down = 0.5 * (1.0 - jnp.cos(jnp.pi * jnp.clip((duration_s - t_rel_s) / r, 0.0, 1.0)))
    return jnp.minimum(up, down)


def sum_pulses(t_s: Float[Array, " T"], events: CommandEvents, edge_fraction: float) -> Float[Array, " T"]:
    """Σ_e A_e p(t - t_e) over the active event slots, in their flattened order, memory O(T) [m].

    Only the slots that carry a pulse (active, A ≠ 0) are evaluated: a stable sort moves them to
    the front in their order and a loop runs over their number, so the sum is the one over every
    slot term by term (an inactive slot adds exactly zero). A window's events come from the usage
    samples that can overlap it, about 280 slots of which a few percent are active: evaluating
    every slot on every tick made the random commands ~80 % of a window's input generation. The
    loop's trip count is traced (a while loop): forward-mode differentiable only.
    """
    flat = jax.tree.map(lambda a: a.reshape(-1), events)
    live = flat.active & (flat.amplitude_m != 0.0)
    order = jnp.argsort(~live, stable=True)
    onset, amp, dur = flat.onset_s[order], flat.amplitude_m[order], flat.duration_s[order]

    def body(i, acc):
        return acc + amp[i] * pulse(t_s - onset[i], dur[i], edge_fraction)

    return jax.lax.fori_loop(0, jnp.sum(live, dtype=jnp.int32), body, jnp.zeros_like(t_s))


def sum_pulses_on_grid(t_s: Float[Array, " T"], events: CommandEvents, edge_fraction: float, dt_s: float,
                       max_duration_s: float) -> Float[Array, " T"]:
    """`sum_pulses` on a uniform grid t_k = t_0 + k dt for a few events no longer than ``max_duration_s``.

    Each pulse is zero outside [t_e, t_e + d_e], so it is evaluated only on the ⌈d_max/dt⌉ + 3
    samples from the one before its onset and added there; the events are added in slot order,
    as in `sum_pulses`, and the result is the same to round-off. For the basic sequence of a
    5-h usage track at 10 Hz (10 pulses) this evaluates ~700 samples instead of 2 million. One
    Python-level slice per event: meant for the few events of the basic sequence, not for the
    usage track's random ones.
    """
    n = t_s.shape[0]
    width = min(n, int(math.ceil(max_duration_s / dt_s)) + 3)
    flat = jax.tree.map(lambda a: a.reshape(-1), events)
    out = jnp.zeros_like(t_s)
    for j in range(flat.onset_s.shape[0]):
        onset, dur = flat.onset_s[j], flat.duration_s[j]
        amp = jnp.where(flat.active[j], flat.amplitude_m[j], 0.0)
        first = jnp.floor((onset - t_s[0]) / dt_s).astype(jnp.int32) - 1
        first = jnp.clip(first, 0, n - width)
        tw = jax.lax.dynamic_slice(t_s, (first,), (width,))
        acc = jax.lax.dynamic_slice(out, (first,), (width,)) + amp * pulse(tw - onset, dur, edge_fraction)
        out = jax.lax.dynamic_update_slice(out, acc, (first,))
    return out


def basic_events(
    t_takeoff_s, t_toc_s, t_tod_s, t_landing_s, c: CommandSettings
) -> CommandEvents:
    """Events of the basic sequence x_b (rotation, flare, turns), ``(2 + 4 n_turns,)``.

    Turns sit at the centres of n equal slots of climb and of descent; each is a roll-in pulse of
    sign (-1)^j and a roll-out pulse of the opposite sign ``TURN_HOLD_S`` later.
    """
    n = c.turns_per_climb_descent
    dtype = jnp.result_type(t_takeoff_s)
    onsets = [t_takeoff_s - 0.5 * c.rotation_duration_s, t_landing_s - 1.5 * c.rotation_duration_s]
    amps = [c.rotation_amplitude_m, 0.6 * c.rotation_amplitude_m]
    durs = [c.rotation_duration_s, c.rotation_duration_s]
    for t0, t1 in ((t_takeoff_s, t_toc_s), (t_tod_s, t_landing_s)):
        for j in range(n):
            tc = t0 + (t1 - t0) * (j + 0.5) / n - 0.5 * TURN_HOLD_S
            s = 1.0 if j % 2 == 0 else -1.0
            onsets += [tc, tc + TURN_HOLD_S]
            amps += [s * c.turn_amplitude_m, -s * c.turn_amplitude_m]
            durs += [c.turn_duration_s, c.turn_duration_s]
    k = len(onsets)
    return CommandEvents(
        onset_s=jnp.stack([jnp.asarray(o, dtype) for o in onsets]),
        amplitude_m=jnp.asarray(amps, dtype),
        duration_s=jnp.asarray(durs, dtype),
        large=jnp.ones((k,), bool),
        active=jnp.ones((k,), bool),
    )


def trim_command(phase: Int[Array, "*n"], c: CommandSettings, dtype=None) -> Float[Array, "*n"]:
    """Phase trim level of the basic sequence (0 on ground and in padding) [m]."""
    levels = jnp.asarray([0.0, c.trim_climb_m, c.trim_cruise_m, c.trim_descent_m, 0.0, 0.0], dtype=dtype)
    return levels[jnp.where(phase < 0, 5, phase)]


def basic_command(t_s: Float[Array, " T"], phase: Int[Array, " T"], basic: CommandEvents, c: CommandSettings,
                  dt_s: float | None = None):
    """Basic sequence x_b(t) = trim(phase) + Σ rotation/flare/turn pulses [m].

    With ``dt_s``, ``t_s`` is a uniform grid of that step [s] and each pulse is evaluated only
    where it is non-zero (`sum_pulses_on_grid`, the same values).
    """
    if dt_s is None:
        pulses = sum_pulses(t_s, basic, c.edge_fraction)
    else:
        pulses = sum_pulses_on_grid(t_s, basic, c.edge_fraction, dt_s, max(c.rotation_duration_s, c.turn_duration_s))
    return trim_command(phase, c, t_s.dtype) + pulses


def gust_command(
    gust_incidence_rad: Float[Array, " T"], dt_s: float, c: CommandSettings, lever_arm_m: float, y0=None
) -> Float[Array, " T"]:
    """FCC response to gusts x_l = -G r_h LPF(w_g/V), exact first-order lag ``fcc_lag_s`` [m].

    **Arguments:** ``gust_incidence_rad`` w_g/V per sample ``(T,)`` [rad]; ``dt_s`` sample interval
    [s]; ``y0`` initial filter output [rad] (defaults to the first input: no start transient).
    """
    e = math.exp(-dt_s / c.fcc_lag_s)
    y0 = gust_incidence_rad[0] if y0 is None else y0

    def body(y, u):
        y_next = e * y + (1.0 - e) * u
        return y_next, y

    _, y = jax.lax.scan(body, y0, gust_incidence_rad)
    return -c.fcc_gust_gain * lever_arm_m * y


def limit_command(x_target: Float[Array, " T"], dt_s: float, c: CommandSettings) -> Float[Array, " T"]:
    """Rate limit (``rate_limit_m_per_s``) then clip to [stroke_min + margin, stroke_max - margin] [m]."""
    lo, hi = c.stroke_min_m + c.stroke_margin_m, c.stroke_max_m - c.stroke_margin_m
    step = c.rate_limit_m_per_s * dt_s
    x0 = jnp.clip(x_target[0], lo, hi)

    def body(x, xt):
        x_next = jnp.clip(x + jnp.clip(xt - x, -step, step), lo, hi)
        return x_next, x_next

    _, x = jax.lax.scan(body, x0, x_target[1:])
    return jnp.concatenate([x0[None], x])
