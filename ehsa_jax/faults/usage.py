"""Usage measures of one flight that drive the fault laws, from the flight's usage track.

All are computed from `ehsa_jax.scenario.Flight` (usage track at ``usage_rate_hz``, N samples,
padding masked) and are sums over the flight, so that they also accumulate over flights
(`ehsa_jax.fleet.state.UsageState`). Per actuator ``(2,)`` where the two differ (the active one
carries the load and the current), per aircraft where they do not (gusts).

- **Servo current estimate** `valve_current` (docs/model.md §3.1, "which cycles"): the feedback-
  spring moment follows the servo current (torque balance), and the current of the active valve
  follows the rod speed the loop demands, i ≈ v / (K_v g_L), g_L = sqrt(1 − sgn(v) F_A/(A Δp))
  (flow under load), clipped at the current limit. The slow part comes from the basic and FCC
  gust commands of the track (central difference); each random command of the variable sequence
  (the usage track's own events, the same the windows see) adds a rise and a
  fall of peak speed min(π|A|/(2 r), rate limit), r = edge_fraction · duration, attenuated by the
  position loop as a first-order lag at the loop bandwidth ω_c: 1/sqrt(1 + (π/(r ω_c))²). The
  standby valve carries only its null current: its spring sees no cycles above the gate.
- **Rainflow** of that current (`rainflow_histogram`, ASTM E1049 §5.4.4 three-point method as a
  `lax.scan` over a fixed-length masked signal with a fixed-capacity stack). Cycle counts (½ per
  half cycle) and range sums go into `N_RANGE_BINS` log-spaced range bins (`range_edges`): the
  crack law needs only Σ n ΔM^m above the threshold, and the bins keep the measure independent
  of the crack size. The signal is first reduced to the minimum and maximum of each block of
  `BLOCK_SAMPLES` usage samples in time order (the exact rainflow of the reduced signal; cycles
  inside a block smaller than the block's range are dropped. Measured against an exact rainflow of
  the full current sequence of two 5-h flights: Σ n ΔM³ (the crack damage) −0.5 and −0.6 %, the
  count of cycles above 0.2 mA −10 % (small cycles only); tests/test_faults.py bounds it on a 2-h
  flight. Cost: the spring group adds ≈ 4 s to the ≈ 14 s usage phase of a chunk of the paper's
  healthy campaign (10 aircraft × 10 flights of 5 h, float32, 2 CPU devices; docs/design.md
  "Scale").
- **Magnet temperature** `magnet_temperature` (docs/model.md §3.2): C dT/dt = (T_f − T)/R_f +
  (T_a − T)/R_a + R_coil(T) i², written T_eq = w_f T_f + (1 − w_f) T_a + R_th P, dT/dt =
  (T_eq − T)/τ and integrated exactly per sample (inputs held over a sample) by a sequential
  `lax.scan`; it starts at the ground ambient temperature. The
  irreversible law needs ∫⟨T − T0⟩ dt, stored on a grid of thresholds `MAGNET_T0_GRID_K` (the
  integral is convex and piecewise smooth in T0: the fault model interpolates).
- **Gust excess** `exceedance_excess` (docs/model.md §3.3): Σ over the exceedances of the gust
  load F_d above a threshold (one direction, +F_d: the deformation is one-sided) of the peak
  excess ⟨max F_d − F_th⟩ over the exceedance, on a grid of thresholds `GUST_THRESHOLD_GRID_N`.
- **Bearing work** `bearing_work` (docs/model.md §3.4): Σ |F| R_b |Δψ| with Δψ = Δx/r_h the
  rod-end rotation from the rod travel (slow commands plus the random commands' 2|A|), F the
  actuator load F_A = k_L (x + x_o) + F_d on the active actuator and the standby damping force
  c_d |v| on the other. The piston-seal wear reads the same sum (docs/model.md §3.7).
- **Valve flow** `valve_flow` (docs/model.md §3.6): the volume each servo-valve's open metering
  edges pass, A_p Σ|Δx| on the active valve (the rod travel of the bearing work: slow commands plus
  the random commands' 2|A|; the standby valve's ports are blocked), and the time each valve is
  pressurised (the track's duration, engine start to stop, both valves), over which its null
  leakage flows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..scenario.flight import Flight
from ..scenario.settings import ScenarioSettings

N_RANGE_BINS = 40
RANGE_MIN_A = 0.2e-3
"""Lower edge of the first current-range bin [A]; smaller cycles are not counted (docs/model.md
§3.1: a 0.2 mA range gives ΔK < 0.25 MPa√m even at the critical crack, far below ΔK_th)."""
RANGE_MAX_A = 16.0e-3
"""Upper edge of the last bin: the full ±8 mA current swing [A] (larger ranges go in the last bin)."""
BLOCK_SAMPLES = 5
"""Usage samples per min/max block of the rainflow reduction (0.5 s at 10 Hz)."""
STACK = 512
"""Capacity of the rainflow stack (the residue of a flight stays far below; overflow is flagged)."""
MAGNET_T0_GRID_K = tuple(float(t) for t in np.arange(290.0, 400.01, 2.5))
GUST_THRESHOLD_GRID_N = tuple(float(f) for f in np.geomspace(1.0e3, 6.4e4, 25))
MEASURES = ("spring", "magnet", "gust", "bearing", "valve")
"""The measure groups of `flight_measures`: the spring-moment rainflow (crack), the magnet's thermal
excess (demagnetization), the gust excess (jet pipe), the bearing work (rod-end and piston-seal
wear), the volume through the metering edges (spool wear)."""


@dataclass(frozen=True)
class UsageConstants:
    """Constants of the usage estimates (nominal pair; each checked against the model in the tests)."""

    rod_speed_per_amp: float = 18.0  # K_v, no-load rod speed per ampere of the nominal valve [m/(s A)]
    loop_bandwidth_rad_s: float = 30.0  # ω_c = K_p K_v of the position loop [1/s] (docs/model.md §0)
    current_limit_a: float = 8.0e-3  # [A]
    piston_area_m2: float = 5.71e-3  # [m^2]
    delta_p_pa: float = 34.4e6  # p_s − p_r [Pa]
    standby_damping_n_s_per_m: float = 5.0e4  # c_d of the standby actuator [N s/m]
    bearing_radius_m: float = 0.016  # R_b, rod-end ball radius [m] (docs/model.md §3.4: 12-20 mm)
    magnet_tau_s: float = 180.0  # τ = C_m R_th of the magnet [s] (docs/model.md §3.2: 1-5 min)
    magnet_fluid_share: float = 0.8  # w_f = R_th/R_f: the magnet sits on the fluid-cooled body [-]
    magnet_r_th_k_per_w: float = 40.0  # R_th = R_f R_a/(R_f + R_a) [K/W]
    coil_r20_ohm: float = 200.0  # coil resistance at 20 °C [Ω]


CONSTANTS = UsageConstants()


def range_edges(dtype=None) -> Float[Array, " B1"]:
    """Edges of the current-range bins, log-spaced from `RANGE_MIN_A` to `RANGE_MAX_A` [A]."""
    return jnp.asarray(np.geomspace(RANGE_MIN_A, RANGE_MAX_A, N_RANGE_BINS + 1), dtype)


# ----------------------------------------------------------------------------------------------
# Rainflow


def turning_points(x: Float[Array, " L"], valid: Bool[Array, " L"]):
    """Turning points (peaks and valleys) of the valid samples of ``x``, compacted to the front.

    Plateaus count once; the first and last valid samples are kept. **Returns:** ``(tp, n)``, ``tp``
    ``(L,)`` with the ``n`` turning points first (the rest repeats the last one).
    """
    L = x.shape[0]
    idx = jnp.arange(L)
    # Compact the valid samples, then drop repeats (plateaus).
    pos = jnp.cumsum(valid) - 1
    nv = jnp.sum(valid)
    xv = jnp.zeros_like(x).at[jnp.where(valid, pos, L)].set(x, mode="drop")
    xv = jnp.where(idx < nv, xv, xv[jnp.maximum(nv - 1, 0)])
    keep = jnp.concatenate([jnp.ones((1,), bool), xv[1:] != xv[:-1]]) & (idx < nv)
    pos = jnp.cumsum(keep) - 1
    nu = jnp.sum(keep)
    xu = jnp.zeros_like(x).at[jnp.where(keep, pos, L)].set(xv, mode="drop")
    xu = jnp.where(idx < nu, xu, xu[jnp.maximum(nu - 1, 0)])
    d = xu[1:] - xu[:-1]
    inner = (d[:-1] * d[1:]) < 0  # sign change of the slope
    inner = jnp.concatenate([jnp.zeros((1,), bool), inner, jnp.zeros((1,), bool)])
    tp_mask = ((idx == 0) | (idx == nu - 1) | inner) & (idx < nu)
    pos = jnp.cumsum(tp_mask) - 1
    n = jnp.sum(tp_mask)
    tp = jnp.zeros_like(x).at[jnp.where(tp_mask, pos, L)].set(xu, mode="drop")
    tp = jnp.where(idx < n, tp, tp[jnp.maximum(n - 1, 0)])
    return tp, n


def rainflow_histogram(x: Float[Array, " L"], valid: Bool[Array, " L"], edges: Float[Array, " B1"],
                       stack: int = STACK):
    r"""Rainflow cycles of a masked signal binned by range (ASTM E1049-85 §5.4.4), jit-able.

    Three-point method on the turning points: push each point; while the stack holds ≥ 3 points and
    the latest range X = |s₋₁ − s₋₂| ≥ the previous one Y = |s₋₂ − s₋₃|, count Y (a half cycle and
    drop the first point if Y contains the start, else a full cycle and drop its two points). The
    residue left at the end counts as half cycles. Ranges below ``edges[0]`` are not counted, ranges
    above ``edges[-1]`` go into the last bin.

    **Returns:** ``(counts, range_sum, overflow)``: counts per bin ``(B,)`` (cycles, ½ per half
    cycle), Σ n·range per bin ``(B,)`` [unit of x], and a flag if the stack capacity was exceeded.
    """
    dtype = x.dtype
    nb = edges.shape[0] - 1
    tp, n = turning_points(x, valid)

    def add(hist, rng, weight):
        counts, sums = hist
        b = jnp.clip(jnp.searchsorted(edges, rng, side="right") - 1, 0, nb - 1).astype(jnp.int32)
        w = jnp.where(rng >= edges[0], weight, 0.0).astype(dtype)
        return counts.at[b].add(w), sums.at[b].add(w * rng)

    def body(carry, k):
        buf, base, top, hist, over = carry
        active = k < n
        # scalar selects into in-place updates: a select of two whole buffers copies the stack
        slot = top % stack
        buf = buf.at[slot].set(jnp.where(active, tp[k], buf[slot]))
        top = top + active.astype(jnp.int32)

        def cond(c):
            buf, base, top, hist = c
            size = top - base
            xr = jnp.abs(buf[(top - 1) % stack] - buf[(top - 2) % stack])
            yr = jnp.abs(buf[(top - 2) % stack] - buf[(top - 3) % stack])
            return (size >= 3) & (xr >= yr)

        def pop(c):
            buf, base, top, hist = c
            size = top - base
            yr = jnp.abs(buf[(top - 2) % stack] - buf[(top - 3) % stack])
            half = size == 3
            hist = add(hist, yr, jnp.where(half, 0.5, 1.0))
            i3 = (top - 3) % stack
            buf = buf.at[i3].set(jnp.where(half, buf[i3], buf[(top - 1) % stack]))
            base = jnp.where(half, base + 1, base)
            top = jnp.where(half, top, top - 2)
            return buf, base, top, hist

        buf, base, top, hist = jax.lax.while_loop(cond, pop, (buf, base, top, hist))
        return (buf, base, top, hist, over | (top - base > stack)), None

    z = jnp.zeros((nb,), dtype)
    init = (jnp.zeros((stack,), dtype), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), (z, z),
            jnp.zeros((), bool))
    (buf, base, top, hist, over), _ = jax.lax.scan(body, init, jnp.arange(x.shape[0]))

    def residue(j, h):
        i = base + j
        ok = i + 1 < top
        r = jnp.abs(buf[(i + 1) % stack] - buf[i % stack])
        return add(h, r, jnp.where(ok, 0.5, 0.0))

    counts, sums = jax.lax.fori_loop(0, stack, residue, hist)
    return counts, sums, over


def block_extrema(x: Float[Array, " L"], block: int) -> Float[Array, " L2"]:
    """Reduce ``x`` to the minimum and maximum of each block of ``block`` points, in time order
    ``(2 L/block,)`` (``L`` padded with its last value to a multiple of ``block``)."""
    L = x.shape[0]
    nblk = -(-L // block)
    pad = nblk * block - L
    xb = jnp.concatenate([x, jnp.broadcast_to(x[-1:], (pad,))]).reshape(nblk, block)
    i_min, i_max = jnp.argmin(xb, axis=1), jnp.argmax(xb, axis=1)
    lo, hi = jnp.min(xb, axis=1), jnp.max(xb, axis=1)
    first = jnp.where(i_min <= i_max, lo, hi)
    second = jnp.where(i_min <= i_max, hi, lo)
    return jnp.stack([first, second], axis=1).reshape(-1)


# ----------------------------------------------------------------------------------------------
# Servo current, load, rod travel


def valve_current(flight: Flight, settings: ScenarioSettings, k: UsageConstants = CONSTANTS):
    """Servo-current estimate of the active valve along the flight (module doc) [A].

    **Returns:** dict with ``i_slow`` ``(N,)`` (slow commands), ``i_event`` ``(M, N)`` the signed
    peak current of each random command's rise (its fall has the opposite sign), ``v_event``
    ``(M, N)`` its peak rod speed [m/s], ``edge_s`` ``(M, N)`` its rise time [s], ``amp_event``
    ``(M, N)`` its signed amplitude [m] (slot-major, as the usage track's events), ``x_slow`` the
    slow command [m], ``v_slow`` its speed [m/s], ``f_load`` F_A [N].
    """
    u, c = flight.usage, settings.commands
    dt = 1.0 / settings.usage_rate_hz
    vf = u.valid.astype(u.time_s.dtype)
    x = u.cmd_basic_m + u.cmd_gust_m
    v = jnp.gradient(x, dt) * vf
    f_load = (u.k_load_n_per_m * (x + u.x_load_offset_m) + u.f_dist_n) * vf

    def flow_factor(sign_v, f):
        return jnp.sqrt(jnp.clip(1.0 - sign_v * f / (k.piston_area_m2 * k.delta_p_pa), 0.1, 2.0))

    lim = k.current_limit_a
    i_slow = jnp.clip(v / (k.rod_speed_per_amp * flow_factor(jnp.sign(v), f_load)), -lim, lim)
    amp = u.event_amplitude_m  # the track's own random commands (zero amplitude in empty slots)
    r = c.edge_fraction * u.event_duration_s
    v_peak = jnp.minimum(jnp.pi * jnp.abs(amp) / (2.0 * r), c.rate_limit_m_per_s)
    v_peak = v_peak / jnp.sqrt(1.0 + (jnp.pi / (r * k.loop_bandwidth_rad_s)) ** 2)
    s = jnp.sign(amp)
    i_event = s * jnp.minimum(v_peak / (k.rod_speed_per_amp * flow_factor(s, f_load[None, :])), lim)
    return dict(i_slow=i_slow, i_event=i_event * vf[None, :], v_event=v_peak * vf[None, :], edge_s=r,
                amp_event=amp * vf[None, :], x_slow=x * vf, v_slow=v, f_load=f_load)


def current_sequence(cur: dict) -> Float[Array, " L"]:
    """The current as a sequence of 1 + 2M points per usage sample: the slow current, then the
    rise and the fall peak of each random command riding on it [A]."""
    i_s, i_e = cur["i_slow"], cur["i_event"]
    pts = [i_s]
    for j in range(i_e.shape[0]):
        pts += [i_s + i_e[j], i_s - i_e[j]]
    return jnp.stack(pts, axis=1).reshape(-1)


def spring_cycles(cur: dict, valid: Bool[Array, " N"], block: int = BLOCK_SAMPLES):
    """Rainflow histogram of the active valve's current (module doc): ``(counts, range_sum [A],
    overflow)`` per bin of `range_edges`."""
    seq = current_sequence(cur)
    per = seq.shape[0] // valid.shape[0]
    red = block_extrema(seq, block * per)
    vblk = block_extrema(jnp.repeat(valid, per).astype(seq.dtype), block * per) > 0
    return rainflow_histogram(red, vblk, range_edges(seq.dtype))


# ----------------------------------------------------------------------------------------------
# Magnet temperature


def magnet_temperature(temp_fluid_k, temp_ambient_k, coil_power_w, dt_s: float, t0_k,
                       k: UsageConstants = CONSTANTS):
    r"""Magnet temperature along the flight T_m ``(N,)`` [K] (module doc), from T_m(0) = ``t0_k``.

    T_eq = w_f T_f + (1 − w_f) T_a + R_th P;  T_{k+1} = T_eq,k + (T_k − T_eq,k) e^{−Δt/τ} (exact for
    inputs held over a sample).
    """
    t_eq = k.magnet_fluid_share * temp_fluid_k + (1.0 - k.magnet_fluid_share) * temp_ambient_k \
        + k.magnet_r_th_k_per_w * coil_power_w
    e = math.exp(-dt_s / k.magnet_tau_s)

    # A sequential scan: under the campaign's vmap over aircraft and actuators an associative scan
    # of the same recurrence cost ~1.7 x as much (its log-depth passes over the whole track).
    def body(temp, te):
        return te + (temp - te) * e, temp

    return jax.lax.scan(body, jnp.asarray(t0_k, t_eq.dtype), t_eq)[1]


def excess_integral(temp_k, valid, grid_k, dt_s: float):
    r"""∫⟨T − T0⟩ dt over the valid samples for each T0 of the uniform grid ``grid_k`` ``(G,)`` [K s].

    One pass over the samples instead of one per threshold: each valid sample above g_0 falls in
    the interval b with g_b ≤ T < g_{b+1} (the last one open above); with the count C_b and the
    sum R_b of T − g_b of its samples, F(g_j) = Δt Σ_{b≥j} [R_b + (b − j) Δg C_b]
    = Δt [Σ_{b≥j} R_b + Δg Σ_{i>j} Σ_{b≥i} C_b], sums of non-negative terms (no cancellation).
    """
    g = np.asarray(grid_k, np.float64)
    step = np.diff(g)
    if g.ndim != 1 or len(g) < 2 or not np.allclose(step, step[0], rtol=1e-9, atol=0.0) or step[0] <= 0:
        raise ValueError(f"excess_integral needs a uniform increasing grid of >= 2 thresholds, got {tuple(grid_k)}")
    n_g, g0, d = len(g), float(g[0]), float(step[0])
    dtype = temp_k.dtype
    b = jnp.clip(jnp.floor((temp_k - g0) / d), -1, n_g - 1).astype(jnp.int32)
    inside = valid & (b >= 0)
    slot = jnp.where(inside, b, n_g)  # the extra slot n_g collects what is not counted
    rem = jnp.where(inside, temp_k - (g0 + d * b.astype(dtype)), 0.0)
    counts = jnp.zeros((n_g + 1,), dtype).at[slot].add(inside.astype(dtype))[:n_g]
    rems = jnp.zeros((n_g + 1,), dtype).at[slot].add(rem)[:n_g]

    def suffix(x):
        return jnp.cumsum(x[::-1])[::-1]

    above = suffix(counts)  # samples at or above g_j
    tail = jnp.concatenate([suffix(above)[1:], jnp.zeros((1,), dtype)])  # Σ_{i>j} above_i
    return dt_s * (suffix(rems) + d * tail)


# ----------------------------------------------------------------------------------------------
# Gust exceedances


LEAF = 4
"""Samples folded sequentially before the pairwise tree of `exceedance_excess`."""


def exceedance_excess(f_n, valid, thresholds_n):
    r"""Σ over exceedances of the peak excess above each threshold, ``(G,)`` [N].

    An exceedance is a maximal run of valid samples with F > F_th; it adds max_run(F) − F_th.

    Computed without a scatter as a pairwise tree reduction of an associative summary of each
    stretch of samples (per threshold): whether every sample is above, the peak excess of the run
    touching its start (0 if none), of the run touching its end, and the sum of the peak excesses
    of the runs strictly inside. Joining two stretches closes the run across the seam
    (the larger of the left end's and the right start's peaks) unless one stretch is all above.
    """
    e = jnp.asarray(f_n)[None, :] - jnp.asarray(thresholds_n, f_n.dtype)[:, None]  # (G, L)
    above = valid[None, :] & (e > 0)
    peak = jnp.where(above, e, 0.0)
    n_g, n_l = peak.shape
    pad = (-n_l) % LEAF  # padded with samples below every threshold (they end a run only)
    above = jnp.pad(above, ((0, 0), (0, pad))).reshape(n_g, -1, LEAF)
    peak = jnp.pad(peak, ((0, 0), (0, pad))).reshape(n_g, -1, LEAF)

    def join(left, right):
        a_l, h_l, t_l, s_l = left
        a_r, h_r, t_r, s_r = right
        seam = jnp.maximum(t_l, h_r)
        head = jnp.where(a_l, seam, h_l)
        tail = jnp.where(a_r, seam, t_r)
        inner = s_l + s_r + jnp.where(a_l | a_r, 0.0, seam)
        return a_l & a_r, head, tail, inner

    def sample(j):  # one sample as a stretch: all above, head = tail = its excess, nothing inside
        return above[..., j], peak[..., j], peak[..., j], jnp.zeros_like(peak[..., j])

    seg = sample(0)
    for j in range(1, LEAF):  # the first levels as a fold along contiguous samples (measured faster)
        seg = join(seg, sample(j))
    while seg[0].shape[1] > 1:
        if seg[0].shape[1] % 2:
            seg = jax.tree.map(lambda x: jnp.pad(x, ((0, 0), (0, 1))), seg)
        seg = join(jax.tree.map(lambda x: x[:, 0::2], seg), jax.tree.map(lambda x: x[:, 1::2], seg))
    a, head, tail, inner = (x[:, 0] for x in seg)
    return inner + head + jnp.where(a, 0.0, tail)


# ----------------------------------------------------------------------------------------------
# One flight


def bearing_work(cur: dict, settings: ScenarioSettings, active, k: UsageConstants = CONSTANTS):
    r"""Σ |F| R_b |Δψ| per actuator ``(2,)`` [N m] (module doc), Δψ = Δx / r_h.

    Active actuator: F = F_A of the sample over the slow travel |Δx| and the random commands'
    travel 2|A|. Standby: the damping force c_d |v|, at the slow speed over the slow travel and at
    the mean edge speed (2/π) v_peak over each random command's travel.
    """
    scale = k.bearing_radius_m / settings.loads.lever_arm_m
    slow = jnp.abs(jnp.diff(cur["x_slow"], append=cur["x_slow"][-1:]))
    ev = 2.0 * jnp.abs(cur["amp_event"])
    w_active = scale * jnp.sum(jnp.abs(cur["f_load"]) * (slow + jnp.sum(ev, axis=0)))
    c_d = k.standby_damping_n_s_per_m
    w_standby = scale * c_d * jnp.sum(jnp.abs(cur["v_slow"]) * slow
                                      + jnp.sum((2.0 / jnp.pi) * cur["v_event"] * ev, axis=0))
    return jnp.where(jnp.arange(2, dtype=jnp.asarray(active).dtype) == active, w_active, w_standby)


def valve_flow(cur: dict, valid, settings: ScenarioSettings, active, k: UsageConstants = CONSTANTS):
    r"""Volume through each valve's open metering edges, A_p (Σ|Δx_slow| + Σ 2|A|) on the active
    valve and 0 on the standby ``(2,)`` [m³], and each valve's pressurised time, the track's
    duration (its valid samples) ``(2,)`` [s] (module doc). **Returns:** ``(volume, on_s)``."""
    slow = jnp.sum(jnp.abs(jnp.diff(cur["x_slow"], append=cur["x_slow"][-1:])))
    travel = slow + jnp.sum(2.0 * jnp.abs(cur["amp_event"]))
    on_s = jnp.sum(valid.astype(cur["x_slow"].dtype)) / settings.usage_rate_hz
    is_active = jnp.arange(2, dtype=jnp.asarray(active).dtype) == active
    return jnp.where(is_active, k.piston_area_m2 * travel, 0.0), jnp.full((2,), on_s)


def flight_measures(flight: Flight, settings: ScenarioSettings, active, k: UsageConstants = CONSTANTS,
                    measures: tuple[str, ...] = MEASURES):
    """The usage measures of one flight that the fault laws need (module doc).

    ``measures``: the groups of `MEASURES` to compute; the others are returned as zeros of their
    shapes (a campaign that flies only some fault modes skips what their laws do not read,
    `ehsa_jax.faults.usage_measures`).

    **Returns:** dict of
    - ``spring_cycles`` ``(2, B)`` rainflow cycles of each valve's current per range bin [-];
    - ``spring_range_sum_a`` ``(2, B)`` Σ n·range per bin [A] (the standby valve: zeros);
    - ``magnet_excess_ks`` ``(2, G_T)`` ∫⟨T_m − T0⟩ dt on `MAGNET_T0_GRID_K` [K s];
    - ``gust_excess_n`` ``(G_F,)`` Σ peak excess of +F_d over `GUST_THRESHOLD_GRID_N` [N];
    - ``bearing_work_nm`` ``(2,)`` Σ |F| R_b |Δψ| [N m];
    - ``valve_volume_m3`` ``(2,)`` volume through each valve's open metering edges [m³];
      ``valve_on_s`` ``(2,)`` each valve's pressurised time [s];
    - ``rainflow_overflow`` () bool (not accumulated);
    - ``magnet_temp_max_k`` ``(2,)`` [K] (per flight, not accumulated).
    """
    unknown = set(measures) - set(MEASURES)
    if unknown:
        raise ValueError(f"unknown usage measures {sorted(unknown)}; allowed: {', '.join(MEASURES)}")
    u = flight.usage
    dtype = u.time_s.dtype
    dt = 1.0 / settings.usage_rate_hz
    cur = valve_current(flight, settings, k)
    is_active = jnp.arange(2, dtype=jnp.asarray(active).dtype) == active
    n_b, n_t, n_f = N_RANGE_BINS, len(MAGNET_T0_GRID_K), len(GUST_THRESHOLD_GRID_N)
    out = dict(
        spring_cycles=jnp.zeros((2, n_b), dtype), spring_range_sum_a=jnp.zeros((2, n_b), dtype),
        magnet_excess_ks=jnp.zeros((2, n_t), dtype), gust_excess_n=jnp.zeros((n_f,), dtype),
        bearing_work_nm=jnp.zeros((2,), dtype), valve_volume_m3=jnp.zeros((2,), dtype),
        valve_on_s=jnp.zeros((2,), dtype),
        rainflow_overflow=jnp.zeros((), bool),
        magnet_temp_max_k=jnp.zeros((2,), dtype),
    )
    if "spring" in measures:
        counts, sums, over = spring_cycles(cur, u.valid)
        out.update(spring_cycles=jnp.where(is_active[:, None], counts, 0.0),
                   spring_range_sum_a=jnp.where(is_active[:, None], sums, 0.0), rainflow_overflow=over)
    if "magnet" in measures:
        r_coil = k.coil_r20_ohm * (1.0 + 0.00393 * (u.temp_fluid_k - 293.15))
        ms = cur["i_slow"] ** 2 + jnp.sum(cur["i_event"] ** 2 * jnp.minimum(cur["edge_s"] / dt, 1.0), axis=0)
        power = jnp.where(is_active[:, None], (r_coil * ms)[None, :], 0.0)
        t_fluid = jnp.where(u.valid, u.temp_fluid_k, u.temp_fluid_k[0])
        t_amb = jnp.where(u.valid, u.temp_ambient_k, u.temp_ambient_k[0])
        temps = jax.vmap(lambda p: magnet_temperature(t_fluid, t_amb, p, dt, t_amb[0], k))(power)
        out.update(magnet_excess_ks=jax.vmap(lambda t: excess_integral(t, u.valid, MAGNET_T0_GRID_K, dt))(temps),
                   magnet_temp_max_k=jnp.max(jnp.where(u.valid[None, :], temps, 0.0), axis=-1))
    if "gust" in measures:
        out.update(gust_excess_n=exceedance_excess(u.f_dist_n, u.valid, GUST_THRESHOLD_GRID_N))
    if "bearing" in measures:
        out.update(bearing_work_nm=bearing_work(cur, settings, active, k))
    if "valve" in measures:
        vol, on_s = valve_flow(cur, u.valid, settings, active, k)
        out.update(valve_volume_m3=vol, valve_on_s=on_s)
    return out
