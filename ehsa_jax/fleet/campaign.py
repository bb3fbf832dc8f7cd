"""The fleet campaign: chunks until done, checkpoints, resume, the dataset; its init / step over chunks.

::

    fleet, models, state = campaign_init(cfg, nominal)             # the healthy campaign, on one device
    fn = chunk_function(cfg, fault_laws())                           # the chunk step, jitted
    for _ in range(cfg.n_chunks):
        state, results = campaign_step(fn, fleet, models, state)     # cfg.chunk flights, results on the host

`run_campaign` drives that loop for every campaign of a configuration. The parts live in modules
of their own: `ehsa_jax.fleet.flight` (one flight's scenario, usage and growth),
`ehsa_jax.fleet.records` (windows and checks: segments, conditions, simulation),
`ehsa_jax.fleet.chunk` (the chunk step), `ehsa_jax.fleet.laws` (the fault-law bundle and a fault
campaign's models), `ehsa_jax.fleet.schedule` (the reduced schedule, the end of a fault campaign,
the chunk on resume), `ehsa_jax.fleet.placement` (devices and processes),
`ehsa_jax.fleet.checkpoint` (what a checkpoint holds, restore) and `ehsa_jax.fleet.identity`
(``campaign.json``).

**Campaigns.** `run_campaign` runs the healthy campaign (``campaign.flights`` flights of every
aircraft, no fault) and then every run-to-failure campaign of ``[[faults.campaign]]``
(`ehsa_jax.fleet.config.FaultCampaign`): the same fleet and the same flights (same seed: the
healthy controls of a fault campaign fly exactly the flights of the healthy campaign), with the
fault models (`ehsa_jax.fleet.laws.fault_models`) giving the listed aircraft their faults (3 of 10
in the paper, one mode at a time by default, several at once where an entry lists several modes).
After each flight the fault status (`FaultLaws.status`) says whether an actuator has failed; an
aircraft with a failed actuator becomes inactive (``FleetState.active``): its faults and usage are
frozen and its later records are flagged (``active`` false) and left out of the dataset, while the
others fly on. Chunks run until every faulty aircraft has failed or ``max_flights`` is reached, so
the flights per aircraft vary: a failed aircraft's life ends at its failure flight, the others'
at the end of the campaign (right-censored, `ehsa_jax.fleet.dataset`).

**Faulty aircraft alone** (``controls = false`` per fault campaign). Every computation is per
aircraft, so a fault campaign may fly only its faulty aircraft (`flown_aircraft`): the fleet, the
state (keys) and the fault models are sampled for the whole fleet and then restricted to them
(`campaign_init`), so each flies exactly its flights of the full campaign, and its healthy
controls' records are the healthy campaign's (same seed, fleet and flights). The dataset keeps the
fleet's aircraft numbers (``unit``) and lists them (``units_flown``). What it costs: the controls'
records after the healthy campaign's last flight are not simulated; and the float features of the
faulty aircraft equal those of the full-fleet batch only to float32 round-off (XLA vectorises
another batch size otherwise: tests/test_fleet.py), while ids, flights, usage and fault states are
bit-identical. A campaign's ``chunk`` (default ``campaign.chunk``) keeps the batches large with
fewer aircraft (3 aircraft × 30 flights × 8 windows = 720 windows per batch against 10 × 10 × 8
for the healthy fleet).

**Determinism and resume.** Every random number comes from the per-aircraft keys in the state
(split once per flight, never reused) and the fleet key, both from ``seed``, and from the fault
models' own key (`ehsa_jax.fleet.laws`): the same seed gives the same dataset. A resumed run
checks ``campaign.json`` (`ehsa_jax.fleet.identity`), restores the newest intact checkpoint
(`ehsa_jax.fleet.checkpoint`) and checks its chunk (`ehsa_jax.fleet.schedule.check_resume_chunk`)
before compiling anything, then restarts at that chunk boundary, so its dataset is bit-identical
to an uninterrupted run's.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .. import distributed as DIST
from .. import io
from ..errors import ConfigError
from ..params import PairParams
from .checkpoint import concat, payload, read_meta, restore, write_meta, zeros_like_results
from .chunk import chunk_function
from .config import CampaignConfig, FaultCampaign
from .identity import _identity, _legacy_identity, saved_chunk, same_campaign, unit_critical_identity
from .laws import FaultLaws, fault_laws, fault_models, faulty_aircraft
from .placement import campaign_mesh, place, subset_aircraft
from .schedule import campaign_schedule, check_resume_chunk, dense_decision, finished
from .state import FaultState, FleetState, initial

# The campaign's parts, importable from here as before they had modules of their own.
from .checkpoint import _restore_without_usage_flight as _restore_without_usage_flight  # noqa: E402,F401
from .chunk import _flatten as _flatten  # noqa: E402,F401
from .chunk import fly_usage as fly_usage  # noqa: E402,F401
from .chunk import run_chunk as run_chunk  # noqa: E402,F401
from .chunk import usage_function as usage_function  # noqa: E402,F401
from .flight import ONBOARD_KEY as ONBOARD_KEY  # noqa: E402,F401
from .flight import advance as advance  # noqa: E402,F401
from .flight import check_records as check_records  # noqa: E402,F401
from .flight import flight_scenario as flight_scenario  # noqa: E402,F401
from .flight import gust_exceedances as gust_exceedances  # noqa: E402,F401
from .flight import plan_flight as plan_flight  # noqa: E402,F401
from .flight import window_records as window_records  # noqa: E402,F401
from .laws import FAULT_KEY as FAULT_KEY  # noqa: E402,F401
from .laws import HEALTHY_LAWS as HEALTHY_LAWS  # noqa: E402,F401
from .laws import fault_array as fault_array  # noqa: E402,F401
from .laws import fault_state as fault_state  # noqa: E402,F401
from .laws import onset_flights as onset_flights  # noqa: E402,F401
from .records import check_conditions as check_conditions  # noqa: E402,F401
from .records import check_segments as check_segments  # noqa: E402,F401
from .records import simulate_records as _simulate_records  # noqa: E402,F401
from .records import window_conditions as window_conditions  # noqa: E402,F401
from .records import window_segments as window_segments  # noqa: E402,F401
from .records import with_warmup as with_warmup  # noqa: E402,F401

_payload = payload
_zeros_like_results = zeros_like_results


@dataclasses.dataclass
class CampaignResult:
    """What `run_campaign` returns: the dataset, the final state, the fleet, the fault models, the
    host results, timings [s], the device count, the campaign's name and, for the healthy campaign
    run with its fault campaigns, their results by name (``faults``)."""

    dataset: io.Dataset | None
    state: FleetState
    fleet: PairParams
    results: dict
    timings: dict
    n_devices: int
    name: str = "healthy"
    models: Any = None
    faults: dict = dataclasses.field(default_factory=dict)
    units: np.ndarray | None = None  # aircraft numbers (1-based) of the leading axis of state and results


# ----------------------------------------------------------------------------------------------
# init / step over chunks


def flown_aircraft(fc: FaultCampaign | None, models, n_aircraft: int) -> np.ndarray:
    """The aircraft (0-based) that campaign ``fc`` flies under the fault models ``models`` ``(A, 2)``:
    the whole fleet, or the faulty ones alone for ``controls = false`` (module doc)."""
    if fc is None or fc.controls:
        return np.arange(n_aircraft)
    return np.flatnonzero(faulty_aircraft(models, n_aircraft))


def campaign_init(cfg: CampaignConfig, nominal: PairParams, fc: FaultCampaign | None = None, *,
                  laws: FaultLaws | None = None, models: Any = None, faults0: FaultState | None = None, mesh=None):
    """The fleet's parameters, the fault models and the state before flight 0 of campaign ``fc``
    (None: the healthy campaign), for the aircraft it flies (`flown_aircraft`), placed on ``mesh``
    (`ehsa_jax.fleet.placement.place`; None: the first device).

    ``models``: fault models ``(A, 2)`` of the whole fleet instead of those drawn from the seed
    (`fault_models`; the healthy campaign: ``laws.healthy_models``); ``faults0``: seeded faults
    ``(A, 2)`` (default healthy). **Returns:** ``(fleet, models, state)``, leading axis the aircraft
    flown.
    """
    laws = fault_laws() if laws is None else laws
    if models is None:
        models = (laws.healthy_models(cfg.aircraft, cfg.jnp_dtype) if fc is None
                  else fault_models(cfg, fc, laws, nominal))
    fleet, state = initial(cfg, nominal, faults0)
    members = flown_aircraft(fc, models, cfg.aircraft)
    if len(members) < cfg.aircraft:
        fleet, models, state = subset_aircraft((fleet, models, state), members, cfg.aircraft)
    return place((fleet, models, state), len(members), mesh)


def campaign_step(fn, fleet, models, state):
    """One chunk: ``fn`` (`chunk_function`) compiled for its arguments (once, memoised) and run.

    **Returns:** ``(state, results)``: the state after the chunk (on the devices) and the chunk's
    results whole on the host, as NumPy (gathered from every process: every process must call it).
    """
    state, per = _compiled(fn, fleet, models, state)(fleet, models, state)
    return state, DIST.host(per)


_COMPILED: dict = {}


def _compiled(fn, fleet, models, state):
    """``fn`` lowered and compiled for the shapes, dtypes and shardings of its arguments (memoised, so
    that the compile time is measured once and repeated campaigns do not recompile)."""
    sig = str(jax.tree.map(lambda a: (a.shape, a.dtype, getattr(a, "sharding", None)), (fleet, models, state)))
    k = (fn, sig)
    if k not in _COMPILED:
        _COMPILED[k] = fn.lower(fleet, models, state).compile()
        # Several processes: none runs it (its collectives) before every one has compiled it.
        DIST.barrier("chunk function compiled")
    return _COMPILED[k]


# ----------------------------------------------------------------------------------------------
# The driver


def run_campaign(cfg: CampaignConfig, nominal: PairParams, out_dir: str | os.PathLike | None = None, *,
                 resume: bool = False, progress: bool = True, campaign: str | None = None,
                 laws: FaultLaws | None = None, models: Any = None, shard: bool | None = None,
                 stop_after: int | None = None, write: bool = True, faults0: FaultState | None = None) -> CampaignResult:
    """Run (or resume) the healthy campaign and the fault campaigns; write datasets and checkpoints.

    **Arguments:**
    - ``cfg``, ``nominal``: from `ehsa_jax.fleet.load_campaign`.
    - ``out_dir``: the healthy campaign's ``dataset.h5``, ``campaign.json`` and ``checkpoints/``; each
      fault campaign's under ``out_dir/faults/<name>/`` (None: in memory only, no checkpoints).
    - ``resume``: continue each campaign from its newest intact checkpoint (its configuration must be
      the same but for the chunk, which must allow it: `ConfigError` otherwise; damaged
      ``campaign.json`` or no intact checkpoint: `ehsa_jax.io.CheckpointError`, raised before
      anything is compiled or written).
    - ``progress``: tqdm progress bar over flights.
    - ``campaign``: None = the healthy campaign, then every fault campaign of ``cfg.faults`` (in
      ``result.faults``); ``"healthy"`` = the healthy one alone; a fault campaign's name = that one
      alone (its result is returned).
    - ``laws``: `FaultLaws` (default `fault_laws`); ``models``: fault models ``(A, 2)`` for the named
      fault campaign instead of sampling them (tests, studies).
    - ``shard``: override ``cfg.shard``.
    - ``stop_after``: stop after this many flights (a multiple of ``chunk``), as a killed run would
      (for tests of ``resume``); no dataset is written then.
    - ``write``: write ``dataset.h5`` at the end (when ``out_dir`` is given).
    - ``faults0``: initial `FaultState` ``(A, 2)`` (seeded faults); default healthy (zeros).

    **Returns:** `CampaignResult`; ``timings`` holds ``compile_s``, ``simulate_s`` (and the wall time
    of each chunk, ``chunk_wall_s``), ``checkpoint_s``, ``dataset_s``, ``write_s`` [s] and the
    numbers of ``dense_chunks`` and ``sparse_chunks``, ``flights_flown`` (the flights the campaign
    holds, restored ones included; ``resumed_from`` those restored), ``aircraft_flown``, ``chunk``
    and ``wall_s``, the campaign's whole wall time in this call [s].
    """
    laws = fault_laws() if laws is None else laws
    if shard is not None:
        cfg = dataclasses.replace(cfg, shard=shard)
    names = [fc.name for fc in cfg.faults]
    if campaign is not None and campaign != "healthy" and campaign not in names:
        raise ConfigError(f"campaign {campaign!r} is not in this configuration; campaigns: healthy, {', '.join(names)}")
    if models is not None and campaign in (None, "healthy"):
        raise ValueError("models= needs campaign= naming one fault campaign")
    root = None if out_dir is None else Path(out_dir)
    common = dict(resume=resume, progress=progress, laws=laws, stop_after=stop_after, write=write)
    if campaign not in (None, "healthy"):
        fc = cfg.faults[names.index(campaign)]
        return _run_one(cfg, nominal, None if root is None else root / "faults" / fc.name, fc=fc,
                        models=fault_models(cfg, fc, laws, nominal) if models is None else models, faults0=faults0,
                        **common)
    todo = [] if campaign == "healthy" else list(cfg.faults)
    sampled = [fault_models(cfg, fc, laws, nominal) for fc in todo]  # before any flight: a missing fault model fails early
    res = _run_one(cfg, nominal, root, fc=None, models=laws.healthy_models(cfg.aircraft, cfg.jnp_dtype),
                   faults0=faults0, **common)
    for fc, m in zip(todo, sampled):
        res.faults[fc.name] = _run_one(cfg, nominal, None if root is None else root / "faults" / fc.name, fc=fc,
                                       models=m, faults0=faults0, **common)
    return res


@dataclasses.dataclass
class _Run:
    """One campaign being flown: what the steps of `_run_one` share."""

    cfg: CampaignConfig  # with the campaign's own chunk
    fc: FaultCampaign | None
    out: Path | None
    laws: FaultLaws
    members: np.ndarray  # the aircraft flown (0-based)
    faulty: np.ndarray  # which of them carry a fault
    mesh: Any
    measures: tuple[str, ...] | None
    timings: dict

    @property
    def ckpt(self) -> Path | None:
        return None if self.out is None else self.out / "checkpoints"

    @property
    def meta(self) -> Path | None:
        return None if self.out is None else self.out / "campaign.json"

    @property
    def where(self) -> str:
        """The key that sets this campaign's chunk."""
        own = self.fc is not None and self.fc.chunk
        return f"faults.campaign[{self.fc.name}].chunk" if own else "campaign.chunk"


def _run_one(cfg: CampaignConfig, nominal: PairParams, out: Path | None, *, fc: FaultCampaign | None, models,
             resume: bool, progress: bool, laws: FaultLaws, stop_after: int | None, write: bool,
             faults0) -> CampaignResult:
    """One campaign (healthy when ``fc`` is None): chunks until done, checkpoints, dataset."""
    t_start = time.perf_counter()
    name = "healthy" if fc is None else fc.name
    cap = cfg.flights if fc is None else fc.max_flights
    # the aircraft that carry a fault: a fault campaign ends when all have failed
    faulty = np.zeros((cfg.aircraft,), bool) if fc is None else faulty_aircraft(models, cfg.aircraft)
    identity = _identity(cfg, fc, nominal, models)
    legacy = _legacy_identity(cfg, fc)  # before the chunk of the fault campaign replaces cfg.chunk
    if unit_critical_identity(fc, models):  # folders of that layout were flown with constant critical sizes
        legacy = None
    cfg = dataclasses.replace(cfg, chunk=cfg.chunk_of(fc))
    stop = cap if stop_after is None else min(stop_after, cap)
    if stop % cfg.chunk:
        raise ValueError(f"stop_after = {stop_after} must be a multiple of chunk = {cfg.chunk}")
    members = flown_aircraft(fc, models, cfg.aircraft)
    mesh = campaign_mesh(cfg, len(members))
    fleet, models, state = campaign_init(cfg, nominal, fc, laws=laws, models=models, faults0=faults0, mesh=mesh)
    # A fault campaign computes only the usage measures its modes' laws read (the healthy campaign: all).
    measures = None if fc is None or laws.usage_measures is None else tuple(laws.usage_measures(fc.modes))
    run = _Run(cfg=cfg, fc=fc, out=out, laws=laws, members=members, faulty=faulty[members], mesh=mesh,
               measures=measures, timings=dict(compile_s=0.0, simulate_s=0.0, checkpoint_s=0.0, dataset_s=0.0,
                                               write_s=0.0, chunk_wall_s=[], dense_chunks=0, sparse_chunks=0))
    schedule = campaign_schedule(fc, cfg.chunk)
    fns = _chunk_functions(run, schedule)
    out_info = jax.eval_shape(fns[True], fleet, models, state)[1]  # traced, not compiled
    parts: list = []
    done = 0
    if run.ckpt is not None and resume and io.all_steps(run.ckpt):
        # Everything that can be wrong with the folder is found here, before compiling.
        done, (state, fleet, models), parts, chunk_then = _resume(run, identity, legacy, (state, fleet, models),
                                                                  out_info)
        if done < stop and not finished(state, None if fc is None else run.faulty):  # flights left to fly
            check_resume_chunk(run.where, schedule, done, chunk_then)
    elif run.ckpt is not None:
        run.ckpt.mkdir(parents=True, exist_ok=True)
        if DIST.is_lead():
            write_meta(run.meta, identity, name, cfg.chunk)
    state, parts, done = _fly(run, schedule, fns, (fleet, models, state), parts, done, cap, stop, progress, name)
    results = concat(parts) if parts else zeros_like_results(out_info, 0)
    complete = done >= cap or finished(state, None if fc is None else run.faulty)
    ds = _dataset(run, results, write) if complete else None
    t = run.timings
    t.update(aircraft_flown=len(members), usage_measures=list(measures) if measures is not None else None,
             flights_flown=int(done), chunk=cfg.chunk, wall_s=time.perf_counter() - t_start)
    return CampaignResult(dataset=ds, state=state, fleet=fleet, results=results, timings=t,
                          n_devices=1 if mesh is None else mesh.devices.size, name=name, models=models,
                          units=members + 1)


def _chunk_functions(run: _Run, schedule) -> dict:
    """The chunk step of a dense chunk (``True``) and, under a reduced schedule, of a sparse one
    (``False``: built on first use, memoised by `chunk_function`)."""
    # a fault campaign records the on-board estimates of the measures its laws read (`ehsa_jax.faults.onboard`)
    onboard = () if run.fc is None or run.measures is None else run.measures
    common = dict(measures=run.measures, onboard=onboard)
    fns = {True: chunk_function(run.cfg, run.laws, run.mesh, **common)}
    if schedule.reduced:
        fns[False] = lambda: chunk_function(run.cfg, run.laws, run.mesh, schedule.window_slots, schedule.check_slots,
                                            usage_slots=schedule.usage_slots, **common)
    return fns


def _resume(run: _Run, identity: str, legacy: str | None, like, out_info):
    """Restore the newest intact checkpoint of ``run``'s folder after checking its ``campaign.json``.

    **Returns:** ``(done, (state, fleet, models), parts, chunk)``: the flights restored, the
    restored trees placed on the run's mesh, the results so far and the chunk the checkpoints were
    flown in (None where not recorded). **Raises:** `ConfigError` for a folder of
    another campaign; `ehsa_jax.io.CheckpointError` (`ehsa_jax.fleet.checkpoint.restore`).
    """
    saved = read_meta(run.meta)
    if not same_campaign(saved["config"], identity, legacy):
        raise ConfigError(f"{run.ckpt}: the checkpoints belong to another configuration; cannot resume")
    state, fleet, models = like
    done, got, skipped = restore(run.ckpt, payload(state, fleet, models, None), out_info)
    for s_bad, why in skipped:
        if DIST.is_lead():
            print(f"warning: {run.ckpt}: checkpoint step {s_bad} is damaged ({why}); resuming from step {done}",
                  flush=True)
    restored = place((got["state"], got["fleet"], got.get("models")), len(run.members), run.mesh)
    run.timings["resumed_from"] = done
    run.timings["damaged_steps"] = [s_bad for s_bad, _ in skipped]
    return done, restored, [jax.tree.map(np.asarray, got["results"])], saved_chunk(saved, run.fc)


def _fly(run: _Run, schedule, fns: dict, trees, parts: list, done: int, cap: int, stop: int, progress: bool,
         name: str):
    """The chunks from flight ``done`` until ``stop``, ``cap`` or the end of the campaign, each
    dense or sparse (`ehsa_jax.fleet.schedule`), checkpointed every ``checkpoint_every`` flights
    and after the last. **Returns:** ``(state, parts, done)``."""
    from tqdm.auto import tqdm

    cfg, t = run.cfg, run.timings
    fleet, models, state = trees
    faulty = None if run.fc is None else run.faulty
    dense = dense_decision(schedule, models, run.faulty, run.laws)
    bar = tqdm(total=cap, initial=done, unit="flight", desc=f"{name}: {len(run.members)} of {cfg.aircraft} aircraft",
               disable=not (progress and DIST.is_lead()), leave=True)
    while done < stop and not finished(state, faulty):
        is_dense = dense(state)
        fn = fns[True] if is_dense else fns[False]()
        t0 = time.perf_counter()
        _compiled(fn, fleet, models, state)
        t["compile_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        state, per = campaign_step(fn, fleet, models, state)
        t["chunk_wall_s"].append(time.perf_counter() - t0)
        t["simulate_s"] += t["chunk_wall_s"][-1]
        t["dense_chunks" if is_dense else "sparse_chunks"] += 1
        parts.append(per)
        done += cfg.chunk
        bar.update(cfg.chunk)
        last = done >= cap or finished(state, faulty)
        every = cfg.checkpoint_every  # a checkpoint at the first chunk boundary at or past each multiple
        if run.ckpt is not None and every and (done // every > (done - cfg.chunk) // every or last):
            t0 = time.perf_counter()
            parts = [concat(parts)]
            # Several processes write one checkpoint, each the shards of its own devices.
            saved_results = place(parts[0], len(run.members), run.mesh) if DIST.is_multiprocess() else parts[0]
            io.save_checkpoint(run.ckpt, done, payload(state, fleet, models, saved_results), keep=cfg.checkpoint_keep)
            t["checkpoint_s"] += time.perf_counter() - t0
    bar.close()
    return state, parts, done


def _dataset(run: _Run, results: dict, write: bool) -> io.Dataset:
    """The dataset of a complete campaign, written to ``run.out/dataset.h5`` (by process 0) when
    ``write``; its build and write times in ``run.timings``."""
    from .dataset import build_dataset

    t0 = time.perf_counter()
    out, t = run.out, run.timings
    if DIST.is_multiprocess() and out is not None and write:
        ds = _dataset_by_process(run, results)
    else:
        ds = build_dataset(run.cfg, results, None, campaign=run.fc, faulty=run.faulty, units=run.members + 1,
                           usage_measures=run.measures)
    t["dataset_s"] = time.perf_counter() - t0 - t["write_s"]
    if out is not None and write and DIST.is_lead():
        t0 = time.perf_counter()
        out.mkdir(parents=True, exist_ok=True)
        io.write_dataset(out / "dataset.h5", ds)
        t["write_s"] += time.perf_counter() - t0
    return ds


def _dataset_by_process(run: _Run, results: dict) -> io.Dataset:
    """The dataset of a multi-process campaign: each process builds the rows of its share of the
    aircraft (`ehsa_jax.distributed.process_rows`) and writes them to ``out/dataset.part-<i>-of-<n>.h5``;
    after a barrier every process reads all parts (``out`` is shared, as the checkpoints are) and
    joins them (`join_parts`): the dataset of the single-process run. (Without a file to write, every
    process builds the whole dataset from the results it holds, as one process does.)"""
    from .dataset import build_dataset, join_parts

    n_a, count = len(run.members), jax.process_count()

    def part(i):
        rows = DIST.process_rows(n_a, i, count)
        sub = {k: (v if k == "flight" else jax.tree.map(lambda a: a[rows], v)) for k, v in results.items()}
        return build_dataset(run.cfg, sub, None, campaign=run.fc, faulty=run.faulty[rows],
                             units=run.members[rows] + 1, usage_measures=run.measures)

    paths = [run.out / f"dataset.part-{i + 1}-of-{count}.h5" for i in range(count)]
    mine = part(jax.process_index())
    t0 = time.perf_counter()
    run.out.mkdir(parents=True, exist_ok=True)
    io.write_dataset(paths[jax.process_index()], mine)
    run.timings["write_s"] += time.perf_counter() - t0
    DIST.barrier(f"dataset {run.out}")
    return join_parts([io.read_dataset(p, allow_nonfinite=True) for p in paths])
