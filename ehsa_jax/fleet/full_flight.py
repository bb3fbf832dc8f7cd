"""Full-flight mode: a whole flight simulated at full fidelity, in chunks, features streamed.

The air part of a flight (take-off to landing) is cut into consecutive chunks of ``chunk_s``
(default 10 s, the window length). Chunk j starts at the usage sample i₀ = i_takeoff + j n_chunk and
its controller-rate inputs are built exactly as an in-flight window's (`ehsa_jax.scenario.windows.
one_window`: the usage track's own gusts refined at 1 kHz, its own command events, interpolated
temperatures and pressures); the pair's state and its controller state are carried from chunk to
chunk, so the simulation is continuous (only the scenario's command rate limiter and the gust
refinement restart at the chunk seams, as they do at a window's start). Every chunk reduces its
ticks to `ehsa_jax.features.Moments` inside the loop, so memory is constant whatever the flight
length: one chunk of inputs at a time. Moments merge exactly (`features.merge`), per phase or over
the whole flight.

A batch of B flights (leading axis) runs in step; flights shorter than the longest are masked.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import features as F
from .. import scenario as S
from ..simulate import simulate_batch
from ..inputs import PairInputs
from ..scenario.windows import configuration, one_window


def chunk_settings(settings: S.ScenarioSettings, chunk_s: float) -> S.ScenarioSettings:
    """``settings`` with windows of ``chunk_s`` (the chunk length; not validated: not a window plan)."""
    return dataclasses.replace(settings, windows=dataclasses.replace(settings.windows, length_s=float(chunk_s)))


def chunk_inputs(key, flight: S.Flight, i0, flight_index, settings: S.ScenarioSettings) -> PairInputs:
    """`PairInputs` ``(T,)`` of one chunk of one flight starting at usage sample ``i0``."""
    w = one_window(key, flight, i0, settings)
    n, dtype = settings.n_window_ticks, w["x_cmd"].dtype
    sol, lane = configuration(flight_index, n, dtype)
    return PairInputs(solenoid_on=sol, lane=lane, **w)


def _make_step(settings_c: S.ScenarioSettings, dtype):
    n = settings_c.n_window_ticks
    acc = F.moments_accumulator(((0, n),), dtype)

    @jax.jit
    def step(params, flights, keys, i0, flight_index, y, ctrl):
        k_in, k_noise = jax.vmap(lambda k: tuple(jax.random.split(k, 2)))(keys)
        inputs = jax.vmap(lambda k, f, i: chunk_inputs(k, f, i, flight_index, settings_c))(k_in, flights, i0)
        res = simulate_batch(params, inputs, k_noise, y0=y, controller_state=ctrl, record=False, acc=acc)
        return res.acc, res.final_state, res.controller, res.failed

    @jax.jit
    def warm(params, flights, keys, i0, flight_index):
        k_in, k_noise = jax.vmap(lambda k: tuple(jax.random.split(k, 2)))(keys)
        inputs = jax.vmap(lambda k, f, i: chunk_inputs(k, f, i, flight_index, settings_c))(k_in, flights, i0)
        hold = jax.tree.map(lambda a: jnp.broadcast_to(a[:, :1], a.shape), inputs)
        res = simulate_batch(params, hold, k_noise, record=False)
        return res.final_state, res.controller

    return step, warm


def full_flight_moments(params, flights: S.Flight, keys, flight_index: int, settings: S.ScenarioSettings, *,
                        chunk_s: float = 10.0, max_chunks: int | None = None, progress: bool = False):
    r"""Simulate the air part of a batch of flights at full fidelity and stream their features.

    **Arguments:**
    - ``params``: `PairParams` batched over the B flights (leading axis B).
    - ``flights``: `ehsa_jax.scenario.Flight` batched over B (from `sample_flight`).
    - ``keys``: ``(B,)`` typed PRNG keys (chunk j uses ``fold_in(key, j)``: inputs and sensor noise).
    - ``flight_index``: the flights' index in the aircraft's life (active actuator and lane).
    - ``chunk_s``: chunk length [s]; ``max_chunks``: stop after this many chunks (timing runs).

    **Returns:** dict with ``moments`` (`Moments`, NumPy, leaves ``(B, J, ...)``), ``phase`` ``(B, J)``
    (usage phase at each chunk's centre: 1 climb, 2 cruise, 3 descent, 4 landed), ``valid`` ``(B, J)``
    (chunk inside the air time), ``failed`` ``(B, J)``, ``wall_s`` [s] (after the first chunk's
    compilation), ``compile_s`` [s], ``simulated_s`` (air time simulated, summed over the batch) [s].
    """
    s_c = chunk_settings(settings, chunk_s)
    n_samp = round(chunk_s * settings.usage_rate_hz)
    if abs(n_samp - chunk_s * settings.usage_rate_hz) > 1e-9:
        raise ValueError(f"chunk_s = {chunk_s} s must be a whole number of usage samples (rate {settings.usage_rate_hz} Hz)")
    dtype = flights.usage.time_s.dtype
    step, warm = _make_step(s_c, dtype)
    i_to = np.floor(np.asarray(flights.plan.t_takeoff_s) * settings.usage_rate_hz).astype(np.int32)
    i_ldg = np.floor(np.asarray(flights.plan.t_landing_s) * settings.usage_rate_hz).astype(np.int32)
    n_chunks = int(math.ceil(np.max(i_ldg - i_to) / n_samp))
    if max_chunks is not None:
        n_chunks = min(n_chunks, max_chunks)
    fidx = jnp.asarray(flight_index, jnp.int32)
    usage_phase = np.asarray(flights.usage.phase)
    k_warm = jax.vmap(lambda k: jax.random.fold_in(k, 2**30))(keys)
    y, ctrl = warm(params, flights, k_warm, jnp.asarray(i_to), fidx)
    out_m, out_p, out_f, valid = [], [], [], []
    t_first = None
    wall0 = time.perf_counter()
    for j in range(n_chunks):
        i0 = i_to + j * n_samp
        kj = jax.vmap(lambda k: jax.random.fold_in(k, j))(keys)
        m, y, ctrl, failed = step(params, flights, kj, jnp.asarray(i0), fidx, y, ctrl)
        phase = usage_phase[np.arange(len(i0)), np.clip(i0 + n_samp // 2, 0, usage_phase.shape[1] - 1)]
        out_m.append(jax.tree.map(np.asarray, m))
        out_p.append(np.asarray(phase))
        out_f.append(np.asarray(failed))
        valid.append(i0 + n_samp // 2 < i_ldg)
        if j == 0:
            t_first = time.perf_counter() - wall0
            wall0 = time.perf_counter()
        if progress and (j + 1) % 30 == 0:
            print(f"  full flight: chunk {j + 1}/{n_chunks}", flush=True)
    wall = time.perf_counter() - wall0
    per_chunk = wall / max(n_chunks - 1, 1)
    moments = jax.tree.map(lambda *xs: np.stack(xs, axis=1), *out_m)
    valid = np.stack(valid, axis=1)
    return dict(moments=moments, phase=np.stack(out_p, axis=1), valid=valid, failed=np.stack(out_f, axis=1),
                wall_s=wall, per_chunk_s=per_chunk, compile_s=max((t_first or 0.0) - per_chunk, 0.0),
                simulated_s=float(np.sum(valid) * chunk_s), chunk_s=chunk_s, n_chunks=n_chunks)


def pool_phases(moments, phase, valid, phases=(1, 2, 3)):
    """Pool chunk `Moments` ``(B, J, ...)`` per phase (contiguous chunks): dict phase → Moments ``(B, ...)``,
    and key 0 for the whole air time."""
    import jax.numpy as jnp

    out = {}
    for ph in (0,) + tuple(phases):
        keep = valid & ((phase == ph) if ph else np.isin(phase, phases))
        acc = None
        for j in range(phase.shape[1]):
            mj = F.masked(jax.tree.map(lambda a: a[:, j], moments), jnp.asarray(keep[:, j]))
            acc = mj if acc is None else F.merge(acc, mj, contiguous=True)
        out[ph] = jax.tree.map(np.asarray, acc)
    return out
