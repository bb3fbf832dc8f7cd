"""The fleet campaign: `lax.scan` over flights, vmap over aircraft, windows simulated in big batches.

**One flight** of one aircraft (DESIGN.md "The multi-rate flight"):
1. the usage track of the whole flight at the usage rate (`ehsa_jax.scenario.sample_flight`),
   its usage (load cycles, gust exceedances, flight hours), the fault growth hook
   (`state.grow_faults`) and the usage accumulators;
2. the pre-flight check in its 4 configurations and K in-flight windows (default 2 climb + 4 cruise
   + 2 descent of 10 s), simulated at full fidelity (dt = 1e-4 s, 1 kHz ECU) with the pair's
   parameters under the fault state of that flight (`state.apply_faults`); the active actuator of
   the windows alternates between flights (``flight mod 2``), the lane every two flights. Each
   window and check is preceded by ``warmup_s`` of its first input row held (the model starts from
   its unloaded rest state; the warm-up is simulated, not recorded). Condition indicators are
   accumulated inside the simulation loop (`ehsa_jax.features`): no signal is stored.

**Chunked, two-phase schedule.** Fault growth is driven by the usage track, not by the windows, so
each chunk of ``chunk`` flights first runs the cheap usage/fault phase as a `lax.scan` over its
flights (vmap over aircraft, carrying the `FleetState`: keys, flight index, faults, usage; each
step generates the flight's usage track and the inputs of its records), then simulates every window
and check of the chunk in two large batches — aircraft × flights-in-chunk × windows (and × 4
checks), each record with the parameters under its own flight's fault state: one jitted step per
controller tick for hundreds of systems instead of tens. Memory is bounded by the chunk
(∝ chunk × aircraft × (K + 4) × ticks), whatever the number of flights. The whole chunk is one
jitted function, compiled once. (Generating the scenarios of all flights of a chunk in parallel
instead of in the scan measured slower here, 90 vs 51 s per chunk of the paper campaign.)

**Determinism and resume.** Every random number comes from the per-aircraft keys in the state
(split once per flight, never reused) and the fleet key, both from ``seed``: the same seed gives the
same dataset. The state and the results so far are checkpointed (orbax, `ehsa_jax.io`) every
``checkpoint_every`` flights (a multiple of ``chunk``); a resumed run restarts from the last
checkpoint at a chunk boundary with the same chunk shapes, so its dataset is bit-identical to an
uninterrupted run's.

**Devices.** With several devices (GPUs, or host devices from
``XLA_FLAGS=--xla_force_host_platform_device_count=2``) the aircraft axis is sharded over a
`ehsa_jax.sharding.batch_mesh` (the largest number of devices that divides the fleet); every
computation is per aircraft, so the sharded campaign equals the unsharded one.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .. import features as F
from .. import io
from .. import scenario as S
from ..simulate import simulate_batch
from ..config import ConfigError
from ..inputs import PairInputs
from ..params import PairParams
from ..scenario.preflight import preflight_segments
from ..scenario.windows import window_start_index
from ..sharding import batch_mesh
from .config import CampaignConfig
from .sampling import sample_fleet
from .state import FaultState, FleetState, GrowFn, UsageState, accumulate, apply_faults, flight_usage, grow_faults, init_state

PHASE_CHECK = 5  # the W "phase" of a pre-flight check row (0..4 are the flight phases)
RHO_GROUND = 1.225  # [kg/m^3]


# ----------------------------------------------------------------------------------------------
# Pieces of one flight (one aircraft)


def gust_exceedances(f_dist_n, level_n: float):
    """Up-crossings of |F_d| through ``level_n`` [N] along the usage track (a count, float)."""
    a = jnp.abs(f_dist_n)
    return jnp.sum((a[1:] > level_n) & (a[:-1] <= level_n)).astype(f_dist_n.dtype)


def check_segments(settings: S.ScenarioSettings, n_warm: int) -> tuple[tuple[int, int], ...]:
    """Tick segments of a pre-flight check record: whole sequence, first settle, last settle, sine."""
    ps = settings.preflight
    segs = {name: (t0, t1) for name, t0, t1 in preflight_segments(ps)}
    n = round(segs["settle_end"][1] * ps.rate_hz)

    def tick(t):
        return n_warm + round(t * ps.rate_hz)

    return ((n_warm, n_warm + n), (tick(segs["settle"][0]), tick(segs["settle"][1])),
            (tick(segs["settle_end"][0]), tick(segs["settle_end"][1])), (tick(segs["sine"][0]), tick(segs["sine"][1])))


def window_segments(settings: S.ScenarioSettings, n_warm: int) -> tuple[tuple[int, int], ...]:
    """The one tick segment of a window record: the whole window after the warm-up."""
    return ((n_warm, n_warm + settings.n_window_ticks),)


def window_conditions(flight: S.Flight, win: PairInputs, settings: S.ScenarioSettings):
    """Flight conditions (`ehsa_jax.io.W_VARS`) of each window, ``(K, n_W)``: trajectory at the window
    centre from the usage track, inputs averaged over the window."""
    u = flight.usage
    i0 = window_start_index(flight, settings)
    ic = jnp.clip(i0 + round(0.5 * settings.windows.length_s * settings.usage_rate_hz), 0, u.time_s.shape[0] - 1)

    def mean(x):
        return jnp.mean(x, axis=-1)

    return jnp.stack([
        u.altitude_m[ic], u.mach[ic], u.qbar_pa[ic], u.tas_m_per_s[ic], mean(win.k_load), mean(win.f_dist),
        mean(win.temp_fluid), u.temp_ambient_k[ic], mean(win.p_supply), mean(win.p_return),
        u.phase[ic].astype(u.time_s.dtype),
    ], axis=-1)


def check_conditions(check: PairInputs, cond: dict):
    """Flight conditions (`ehsa_jax.io.W_VARS`) of the 4 pre-flight configurations, ``(4, n_W)``."""
    dtype = check.x_cmd.dtype
    wind = jnp.broadcast_to(cond["wind_m_per_s"], (4,))
    a0 = jnp.sqrt(1.4 * 287.05287 * cond["temp_ambient_k"])

    def mean(x):
        return jnp.mean(x, axis=-1)

    z = jnp.zeros((4,), dtype)
    return jnp.stack([
        z, wind / a0, 0.5 * RHO_GROUND * wind**2, wind, mean(check.k_load), mean(check.f_dist), mean(check.temp_fluid),
        jnp.broadcast_to(cond["temp_ambient_k"], (4,)), mean(check.p_supply), mean(check.p_return),
        jnp.full((4,), float(PHASE_CHECK), dtype),
    ], axis=-1)


def flight_scenario(key, flight_index, cfg: CampaignConfig):
    """The scenario of one flight of one aircraft: usage track, usage, and the inputs of its records.

    Depends only on the flight's key and index (the environment does not depend on the faults), so
    all flights of a chunk are generated in parallel.

    **Returns:** dict with the window and check inputs (`PairInputs` ``(K, T_w)``, ``(4, T_c)``), their
    sensor-noise keys, conditions ``W_w`` ``(K, n_W)`` / ``W_c`` ``(4, n_W)``, start times ``t_w`` /
    ``t_c`` [s], the flight ``summary`` and its usage increments ``inc`` (`state.flight_usage`).
    """
    s, dtype = cfg.scenario, cfg.jnp_dtype
    k_flight, k_win, k_check, k_nw, k_nc = jax.random.split(key, 5)
    flight = S.sample_flight(k_flight, s, dtype)
    win = S.window_inputs(k_win, flight, s, flight_index)
    check = S.preflight_inputs(k_check, s, dtype)
    cond = S.preflight_conditions(k_check, s, dtype)
    summary = S.usage_summary(flight, s)
    exc = gust_exceedances(flight.usage.f_dist_n, cfg.gust_exceedance_n)
    summary["gust_exceedances"] = exc
    i0 = window_start_index(flight, s)
    return dict(
        win=win, check=check,
        key_w=jax.random.split(k_nw, s.windows.count), key_c=jax.random.split(k_nc, S.N_CONFIGURATIONS),
        W_w=window_conditions(flight, win, s), W_c=check_conditions(check, cond),
        t_w=flight.usage.time_s[i0], t_c=cond["t_start_s"],
        summary=summary, inc=flight_usage(summary, exc, flight_index % 2),
    )


def advance(faults: FaultState, usage: UsageState, inc: dict, grow: GrowFn = grow_faults):
    """After one flight of one aircraft: accumulate its usage, then call the growth hook.

    **Returns:** ``(faults_next, usage_next)``.
    """
    usage_next = accumulate(usage, inc)
    return grow(faults, usage_next, inc), usage_next


def plan_flight(key, flight_index, faults, usage, cfg: CampaignConfig, grow: GrowFn = grow_faults):
    """`flight_scenario` then `advance`, for one flight of one aircraft (what `run_chunk` does for a
    chunk, flight by flight). **Returns:** ``(out, faults_next, usage_next)``; ``out["faults"]`` is
    the fault state during the flight ``(2, 4)``."""
    out = flight_scenario(key, flight_index, cfg)
    faults_next, usage_next = advance(faults, usage, out["inc"], grow)
    out.update(faults=faults.as_array(), usage=usage_next)
    return out, faults_next, usage_next


def with_warmup(inputs: PairInputs, n_warm: int) -> PairInputs:
    """``inputs`` ``(B, T, ...)`` preceded by ``n_warm`` ticks of their first row held."""
    if n_warm == 0:
        return inputs

    def pre(a):
        head = jnp.broadcast_to(a[:, :1], (a.shape[0], n_warm) + a.shape[2:])
        return jnp.concatenate([head, a], axis=1)

    return jax.tree.map(pre, inputs)


# ----------------------------------------------------------------------------------------------
# The chunk step


def _constrain(tree, mesh):
    """Shard the leading axis of every array of ``tree`` over ``mesh`` (no-op without a mesh)."""
    if mesh is None:
        return tree

    def c(a):
        return jax.lax.with_sharding_constraint(a, NamedSharding(mesh, PartitionSpec("batch", *([None] * (a.ndim - 1)))))

    return jax.tree.map(c, tree)


def _flatten(tree, lead: int):
    """Merge the first ``lead`` axes of every leaf."""
    return jax.tree.map(lambda a: a.reshape((-1,) + a.shape[lead:]), tree)


def _simulate_records(params, inputs, keys, segments, cfg: CampaignConfig, mesh):
    """Simulate a flattened batch of records and return their `Moments` and failure flags."""
    n_warm = round(cfg.warmup_s * cfg.scenario.windows.rate_hz)
    params, inputs, keys = _constrain((params, with_warmup(inputs, n_warm), keys), mesh)
    res = simulate_batch(params, inputs, keys, record=False, acc=F.moments_accumulator(segments, cfg.jnp_dtype))
    return res.acc, res.failed


def run_chunk(fleet: PairParams, state: FleetState, *, cfg: CampaignConfig, grow: GrowFn = grow_faults, mesh=None):
    """``cfg.chunk`` flights of the whole fleet (module doc): ``(state, out)``.

    **Arguments:** ``fleet`` `PairParams` with leading axis A; ``state`` `FleetState` before the chunk.

    **Returns:** the state after the chunk and the chunk's results, leaves ``(A, C, ...)``:
    ``moments_w`` `Moments` ``(A, C, K)``, ``moments_c`` ``(A, C, 4)``, ``failed_w``, ``failed_c``,
    ``W_w`` ``(A, C, K, n_W)``, ``W_c``, ``t_w``, ``t_c`` [s], ``faults`` ``(A, C, 2, 4)``,
    ``summary`` (dict ``(A, C)``), ``usage`` `UsageState` after each flight, ``flight`` ``(C,)``.
    """
    n_a = state.key.shape[0]
    n_c, k_w = cfg.chunk, cfg.scenario.windows.count

    # The usage/fault phase: lax.scan over the chunk's flights, vmap over aircraft.
    def one_flight(st: FleetState, _):
        keys = jax.vmap(lambda k: jax.random.split(k, 2))(st.key)  # (A, 2): next key, this flight's key
        out, faults, usage = jax.vmap(plan_flight, in_axes=(0, None, 0, 0, None, None))(
            keys[:, 1], st.flight, st.faults, st.usage, cfg, grow)
        out.pop("inc")
        out["flight"] = st.flight
        return FleetState(key=keys[:, 0], flight=st.flight + 1, faults=faults, usage=usage), out

    state, per = jax.lax.scan(one_flight, state, None, length=n_c)
    flight_idx = per.pop("flight")
    # (C, A, ...) -> (A, C, ...): aircraft-major, so that sharding the flattened batch splits aircraft.
    per = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), per)

    faults_now = per["faults"]  # (A, C, 2, 4)
    fs = FaultState(*[faults_now[..., j] for j in range(4)])
    p_flight = jax.vmap(jax.vmap(apply_faults, in_axes=(None, 0)), in_axes=(0, 0))(fleet, fs)  # (A, C, ...)

    def records(inputs, keys, n_rec, segments):
        p = jax.tree.map(lambda a: jnp.broadcast_to(a[:, :, None], a.shape[:2] + (n_rec,) + a.shape[2:]), p_flight)
        m, failed = _simulate_records(_flatten(p, 3), _flatten(inputs, 3), _flatten(keys, 3), segments, cfg, mesh)
        shape = (n_a, n_c, n_rec)
        return jax.tree.map(lambda a: a.reshape(shape + a.shape[1:]), m), failed.reshape(shape)

    n_warm = round(cfg.warmup_s * cfg.scenario.windows.rate_hz)
    m_w, f_w = records(per.pop("win"), per.pop("key_w"), k_w, window_segments(cfg.scenario, n_warm))
    m_c, f_c = records(per.pop("check"), per.pop("key_c"), S.N_CONFIGURATIONS, check_segments(cfg.scenario, n_warm))
    per.update(moments_w=m_w, moments_c=m_c, failed_w=f_w, failed_c=f_c, flight=flight_idx)
    return state, per


_JITTED: dict = {}


def chunk_function(cfg: CampaignConfig, grow: GrowFn = grow_faults, mesh=None):
    """The jitted `run_chunk` for ``cfg`` (memoised: one compilation per chunk shape, scenario, mesh).

    Fields that `run_chunk` does not read (seed, flight count, checkpoints, spreads, test split) are
    left out of the memo key, so campaigns that differ only in them share the compiled step.
    """
    key_cfg = dataclasses.replace(cfg, seed=0, flights=cfg.chunk, checkpoint_every=0, test_aircraft=(), source="",
                                  spreads=(), pair="", shard=False)
    k = (key_cfg, grow, mesh)
    if k not in _JITTED:
        _JITTED[k] = jax.jit(lambda fleet, state: run_chunk(fleet, state, cfg=key_cfg, grow=grow, mesh=mesh))
    return _JITTED[k]


# ----------------------------------------------------------------------------------------------
# Driver: chunks, progress, checkpoints


@dataclasses.dataclass
class CampaignResult:
    """What `run_campaign` returns: the dataset, the final state, the fleet and timings [s]."""

    dataset: io.Dataset
    state: FleetState
    fleet: PairParams
    results: dict
    timings: dict
    n_devices: int


def campaign_mesh(cfg: CampaignConfig):
    """The mesh the aircraft axis is sharded over: the largest device count dividing the fleet
    (None for one device, or when ``cfg.shard`` is false)."""
    n = jax.device_count()
    if not cfg.shard or n < 2:
        return None
    d = max(k for k in range(1, n + 1) if cfg.aircraft % k == 0)
    return None if d < 2 else batch_mesh(jax.devices()[:d])


def _place(tree, n_aircraft: int, mesh):
    """Shard leaves with a leading aircraft axis over ``mesh``, replicate the others."""
    if mesh is None:
        dev = jax.devices()[0]
        return jax.tree.map(lambda a: jax.device_put(a, dev), tree)

    def put(a):
        if a.ndim >= 1 and a.shape[0] == n_aircraft:
            return jax.device_put(a, NamedSharding(mesh, PartitionSpec("batch", *([None] * (a.ndim - 1)))))
        return jax.device_put(a, NamedSharding(mesh, PartitionSpec()))

    return jax.tree.map(put, tree)


def initial(cfg: CampaignConfig, nominal: PairParams, faults=None) -> tuple[PairParams, FleetState]:
    """The fleet parameters and the state before flight 0, both from ``cfg.seed``."""
    k_fleet, k_flights = jax.random.split(jax.random.key(cfg.seed))
    fleet = sample_fleet(k_fleet, nominal, cfg.spreads, cfg.aircraft)
    return fleet, init_state(k_flights, cfg.aircraft, cfg.jnp_dtype, faults)


def _results_like(cfg: CampaignConfig, compiled):
    """Zero host arrays for the whole campaign, shaped from one chunk's output (A, C→F, ...)."""
    _, per = compiled.out_info

    def z(sd):
        if sd.ndim == 1:  # the flight index (C,)
            return np.zeros((cfg.flights,), sd.dtype)
        return np.zeros((sd.shape[0], cfg.flights) + sd.shape[2:], sd.dtype)

    return jax.tree.map(z, per)


def run_campaign(cfg: CampaignConfig, nominal: PairParams, out_dir: str | os.PathLike | None = None, *,
                 resume: bool = False, progress: bool = True, grow: GrowFn = grow_faults, shard: bool | None = None,
                 stop_after: int | None = None, write: bool = True, faults0: FaultState | None = None) -> CampaignResult:
    """Run (or resume) a campaign; optionally write the dataset and checkpoints under ``out_dir``.

    **Arguments:**
    - ``cfg``, ``nominal``: from `ehsa_jax.fleet.load_campaign`.
    - ``out_dir``: directory of ``dataset.h5`` and ``checkpoints/`` (None: in memory only, no checkpoints).
    - ``resume``: continue from the latest checkpoint in ``out_dir/checkpoints`` (its configuration
      must be the same: `ConfigError` otherwise).
    - ``progress``: tqdm progress bar over flights.
    - ``grow``: the fault-growth hook (`state.grow_faults`, identity for the healthy campaign).
    - ``shard``: override ``cfg.shard``.
    - ``stop_after``: stop after this many flights (a multiple of ``chunk``), as a killed run would
      (for tests of ``resume``); no dataset is written then.
    - ``write``: write ``dataset.h5`` at the end (when ``out_dir`` is given).
    - ``faults0``: initial `FaultState` ``(A, 2)`` (seeded faults); default healthy (zeros).

    **Returns:** `CampaignResult`; ``timings`` holds ``compile_s``, ``simulate_s`` (and the wall time
    of each chunk, ``chunk_wall_s``), ``checkpoint_s``, ``dataset_s`` and ``write_s`` [s].
    """
    from tqdm.auto import tqdm

    from .dataset import build_dataset

    if shard is not None:
        cfg = dataclasses.replace(cfg, shard=shard)
    mesh = campaign_mesh(cfg)
    fleet, state = initial(cfg, nominal, faults0)
    fleet, state = _place((fleet, state), cfg.aircraft, mesh)
    fn = chunk_function(cfg, grow, mesh)
    t0 = time.perf_counter()
    compiled = _compiled(fn, fleet, state)
    timings_compile = time.perf_counter() - t0
    results = _results_like(cfg, compiled)
    done = 0
    ckpt = None if out_dir is None else Path(out_dir) / "checkpoints"
    timings = dict(compile_s=timings_compile, simulate_s=0.0, checkpoint_s=0.0, dataset_s=0.0, write_s=0.0,
                   chunk_wall_s=[])
    if ckpt is not None:
        ckpt.mkdir(parents=True, exist_ok=True)
        meta = ckpt.parent / "campaign.json"
        if resume and io.latest_step(ckpt) is not None:
            saved = json.loads(meta.read_text()) if meta.exists() else {}
            if saved.get("config") != _identity(cfg):
                raise ConfigError(f"{ckpt}: the checkpoints belong to another configuration; cannot resume")
            like = dict(state=state, fleet=fleet, results=results)
            got = io.restore_checkpoint(ckpt, like)
            done = io.latest_step(ckpt)
            state, fleet = _place((got["state"], got["fleet"]), cfg.aircraft, mesh)
            results = jax.tree.map(np.asarray, got["results"])
        elif not resume or io.latest_step(ckpt) is None:
            meta.write_text(json.dumps(dict(config=_identity(cfg)), indent=1))
    stop = cfg.flights if stop_after is None else min(stop_after, cfg.flights)
    if stop % cfg.chunk:
        raise ValueError(f"stop_after = {stop_after} must be a multiple of chunk = {cfg.chunk}")
    bar = tqdm(total=cfg.flights, initial=done, unit="flight", desc=f"fleet of {cfg.aircraft}", disable=not progress,
               leave=True)
    while done < stop:
        t0 = time.perf_counter()
        state, per = compiled(fleet, state)
        per = jax.tree.map(np.asarray, per)
        timings["chunk_wall_s"].append(time.perf_counter() - t0)
        timings["simulate_s"] += timings["chunk_wall_s"][-1]
        sl = slice(done, done + cfg.chunk)
        results = _store(results, per, sl)
        done += cfg.chunk
        bar.update(cfg.chunk)
        if ckpt is not None and cfg.checkpoint_every and (done % cfg.checkpoint_every == 0 or done == cfg.flights):
            t0 = time.perf_counter()
            io.save_checkpoint(ckpt, done, dict(state=state, fleet=fleet, results=results))
            timings["checkpoint_s"] += time.perf_counter() - t0
    bar.close()
    t0 = time.perf_counter()
    ds = build_dataset(cfg, results, fleet) if done == cfg.flights else None
    timings["dataset_s"] = time.perf_counter() - t0
    if ds is not None and out_dir is not None and write:
        t0 = time.perf_counter()
        io.write_dataset(Path(out_dir) / "dataset.h5", ds)
        timings["write_s"] = time.perf_counter() - t0
    return CampaignResult(dataset=ds, state=state, fleet=fleet, results=results, timings=timings,
                          n_devices=1 if mesh is None else mesh.devices.size)


_COMPILED: dict = {}


def _compiled(fn, fleet, state):
    """``fn`` lowered and compiled for the shapes, dtypes and shardings of its arguments (memoised, so
    that the compile time is measured once and repeated campaigns do not recompile)."""
    sig = str(jax.tree.map(lambda a: (a.shape, a.dtype, getattr(a, "sharding", None)), (fleet, state)))
    k = (fn, sig)
    if k not in _COMPILED:
        _COMPILED[k] = fn.lower(fleet, state).compile()
    return _COMPILED[k]


def _store(results, per, sl):
    def put(full, part):
        if full.ndim == 1:
            full[sl] = part
        else:
            full[:, sl] = part
        return full

    return jax.tree.map(put, results, per)


def _identity(cfg: CampaignConfig) -> str:
    """What must match for a resume: the configuration, chunking included (not checkpoint_every)."""
    src = json.loads(cfg.source) if cfg.source else {}
    src.get("campaign", {}).pop("checkpoint_every", None)
    d = dict(source=src, aircraft=cfg.aircraft, flights=cfg.flights, seed=cfg.seed, chunk=cfg.chunk,
             dtype=cfg.dtype, warmup_s=cfg.warmup_s)
    return json.dumps(d, sort_keys=True)
