"""The fleet campaign: `lax.scan` over flights, vmap over aircraft, windows simulated in big batches.

**One flight** of one aircraft (docs/design.md "The multi-rate flight"):
1. the usage track of the whole flight at the usage rate (`ehsa_jax.scenario.sample_flight`),
   its usage (load cycles, gust exceedances, flight hours), the usage accumulators and the fault
   growth law (`FaultLaws.grow`, after the flight, from the flight's usage);
2. the pre-flight check in its 4 configurations and K in-flight windows (default 2 climb + 4 cruise
   + 2 descent of 10 s), simulated at full fidelity (dt = 1e-4 s, 1 kHz ECU) with the pair's
   parameters under the fault state of that flight (`FaultLaws.apply`); the active actuator of
   the windows alternates between flights (``flight mod 2``), the lane every two flights. Each
   window and check is preceded by ``warmup_s`` of its first input row held (the model starts from
   its unloaded rest state; the warm-up is simulated, not recorded). Condition indicators are
   accumulated inside the simulation loop (`ehsa_jax.features`): no signal is stored.

**Chunked, two-phase schedule.** Fault growth is driven by the usage track, not by the windows, so
each chunk of ``chunk`` flights first runs the cheap usage/fault phase as a `lax.scan` over its
flights (vmap over aircraft, carrying the `FleetState`: keys, flight index, faults, usage, active
mask; each step generates the flight's usage track and the inputs of its records), then simulates
every window and check of the chunk in two large batches — aircraft × flights-in-chunk × windows
(and × 4 checks), each record with the parameters under its own flight's fault state: one jitted
step per controller tick for hundreds of systems instead of tens. Memory is bounded by the chunk
(∝ chunk × aircraft × (K + 4) × ticks), whatever the number of flights. The whole chunk is one
jitted function, compiled once per schedule variant. (Generating the scenarios of all flights of a
chunk in parallel instead of in the scan measured slower here, 90 vs 51 s per chunk of the paper
campaign.)

**Campaigns.** `run_campaign` runs the healthy campaign (``campaign.flights`` flights of every
aircraft, no fault) and then every run-to-failure campaign of ``[[faults.campaign]]``
(`ehsa_jax.fleet.config.FaultCampaign`): the same fleet and the same flights (same seed: the healthy
controls of a fault campaign fly exactly the flights of the healthy campaign), with the fault models
(`ehsa_jax.faults.sample_fault_models`) giving the listed aircraft their faults (3 of 10 in the
paper, one mode at a time by default, several at once where an entry lists several modes).
After each flight the fault status (`FaultLaws.status`) says whether an actuator has failed; an
aircraft with a failed actuator becomes inactive (``FleetState.active``): its faults and usage are
frozen and its later records are flagged (``active`` false) and left out of the dataset, while the
others fly on. Chunks run until every faulty aircraft has failed or ``max_flights`` is reached, so
the flights per aircraft vary: a failed aircraft's life ends at its failure flight, the others'
at the end of the campaign (right-censored, `ehsa_jax.fleet.dataset`).

**Faulty aircraft alone** (``controls = false`` per fault campaign). Every computation is per
aircraft, so a fault campaign may fly only its faulty aircraft: the fleet, the state (keys) and the
fault models are sampled for the whole fleet and then restricted to them, so each flies exactly its
flights of the full campaign, and its healthy controls' records are the healthy campaign's (same
seed, fleet and flights). The dataset keeps the fleet's aircraft numbers (``unit``) and lists them
(``units_flown``). What it costs: the controls' records after the healthy campaign's last flight
are not simulated; and the float features of the faulty aircraft equal those of the full-fleet
batch only to float32 round-off (XLA vectorises another batch size otherwise: window means of W
within 1 ulp, features within 5e-3 of their column scale, tests/test_fleet.py), while ids, flights,
usage and fault states are bit-identical. A campaign's ``chunk`` (default ``campaign.chunk``)
keeps the batches large with fewer aircraft (3 aircraft × 30 flights × 8 windows = 720 windows per
batch against 10 × 10 × 8 for the healthy fleet).

**Reduced schedule** (per fault campaign, ``window_every`` N, ``check_every`` M,
``dense_above_pct`` p). A rod-end life is 1,600–4,000 flights of 5 h, and the paper observes the
backlash only in the on-ground checks, so the long healthy part of a life need not be flown at full
record density. While no faulty active aircraft has a fault above p % of its critical size (status
at the start of the chunk), a chunk is *sparse*: in-flight windows only on flights with
``flight mod N = 0`` and checks only on ``flight mod M = 0`` (N and M divide the campaign's
chunk); once one fault passes p %, every chunk is *dense* (windows and checks on every flight). The
whole fleet flies the same schedule (the aircraft fly in step). Records not flown are flagged (``has_w`` / ``has_c``)
and absent from the dataset; its flight table marks which flights have windows and checks.
**What it costs**: in the sparse part, 1/N of the in-flight feature points and 1/M of the check
points (fewer points for baselines, trends and prognosis before p %: a detector that needs in-flight
features sees the fault later, by up to N flights, if it would have crossed its threshold before
p %); nothing after p %. What it saves: with the paper's records (142 s of checks + 84 s of windows
per flight, warm-ups included), N = 20, M = 1 simulates 146 s instead of 226 s per sparse flight
(−35 %), N = 20, M = 4 40 s (−82 %), N = 40, M = 20 9 s (−96 %). A p just above 0 (0.01 %) makes
the flights before the onset sparse and every flight after it dense: those flights are the healthy
campaign's flights of the same aircraft (see "Faulty aircraft alone"), and the chunk that holds
the onset stays sparse (the decision is taken at its start). p = 100 keeps a whole life sparse.
A sparse flight still pays the usage/fault phase in full, so the schedule bounds a campaign's cost
at that phase, not at zero. Measured (configs/paper.toml, 3 aircraft on 2 CPU devices, idle): a
chunk of 30 flights 67 s sparse against 164 s dense for the jet pipe, 78 against 170 s for the
demagnetization, 199 against 288 s for the crack (whose spring-moment rainflow is the costliest
usage measure); the rod-end campaign's sparse chunk of 40 flights 47 s (medians of 3 chunks), of
which 23 s is the usage/fault phase alone (the same chunk with no record simulated).
The decision depends only on the checkpointed state, so a resumed run takes the same schedule.

**Determinism and resume.** Every random number comes from the per-aircraft keys in the state
(split once per flight, never reused) and the fleet key, both from ``seed``; the fault models are
drawn from their own key (``fold_in(seed key, FAULT_KEY + campaign index)``), so the healthy
campaign's numbers do not depend on the fault campaigns: the same seed gives the same dataset. The
state, the fleet, the fault models and the results so far are checkpointed (orbax, `ehsa_jax.io`)
every ``checkpoint_every`` flights (a multiple of ``chunk``) and after the last chunk; the newest
``checkpoint_keep`` are kept. A resumed run checks ``campaign.json`` and restores the newest intact
checkpoint before compiling anything (`ehsa_jax.io.restore_latest_intact`; a damaged step is named
and skipped, `ehsa_jax.io.CheckpointError` when none is intact), then restarts at that chunk
boundary with the same chunk shapes, so its dataset is bit-identical to an uninterrupted run's.

**Devices.** With several devices (GPUs, or host devices from
``XLA_FLAGS=--xla_force_host_platform_device_count=2``) the aircraft axis is sharded over a
`ehsa_jax.sharding.batch_mesh` (the largest number of devices that divides the aircraft flown);
where no device count above one divides them (3 faulty aircraft on 2 devices), the usage/fault
phase runs on the aircraft padded with copies of the last one up to a multiple of the devices and
sharded (the copies are dropped after it), the state stays replicated on every device, and the
flattened record batches (aircraft × flights × records) are sharded. Every computation is per
aircraft or per record, so the sharded campaign equals the unsharded one (to float32 round-off in
the features, tests/test_fleet.py).

**Several processes** (JAX's multi-process runtime, `ehsa_jax.distributed`; `ehsa_jax.cli.fleet`
says how to launch). The mesh spans every process's devices (padded as above where they do not
divide the aircraft); each chunk's results and the fault status that decides the schedule are
gathered to every process (`ehsa_jax.distributed.host`: the results are features, kilobytes per
aircraft-flight), so every process takes the same decisions; a checkpoint is one orbax checkpoint
in a folder all processes reach, each process writing the shards of its devices, and it reads back
in any number of processes (one included); each process writes the dataset rows of its share of
the aircraft (``dataset.part-<i>-of-<n>.h5``, `ehsa_jax.distributed.process_rows`) and process 0
the joined ``dataset.h5`` (`ehsa_jax.fleet.dataset.join_parts`). With the same total device count
the result is bit-identical to one process's (tests/test_distributed.py).

**Solver.** ``campaign.solver`` and ``campaign.dt_s`` choose the integration of the windows and
checks (`ehsa_jax.simulate.simulate_batch`; default Heun at 1e-4 s). ``"etd_heun"`` at 2e-4 s
takes half the vector-field evaluations per tick; tests/test_fleet.py checks that every X_s
feature of check and window records under it stays within 0.2 of its sensor-noise standard
deviation of Heun at 1e-4 s (same inputs and noise keys). Measured on a dense chunk of a fault
campaign (3 aircraft × 30 flights of the paper, 2 CPU devices): 91.7 s against 93.5 s, ~2 %.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .. import distributed as DIST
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
from .config import CampaignConfig, FaultCampaign
from .sampling import sample_fleet
from .state import FaultState, FleetState, UsageState, accumulate, apply_faults, flight_usage, init_state

PHASE_CHECK = 5  # the W "phase" of a pre-flight check row (0..4 are the flight phases)
RHO_GROUND = 1.225  # [kg/m^3]


FAULT_KEY = 0xFA17  # fold_in offset of the fault models' keys (campaign k: FAULT_KEY + k)


# ----------------------------------------------------------------------------------------------
# The fault models the campaign calls


@dataclasses.dataclass(frozen=True)
class FaultLaws:
    """The fault-model functions the campaign calls (the interface of `ehsa_jax.faults`), as one
    hashable bundle (static in the jitted chunk step).

    - ``grow(models, faults, usage, flight_usage, flight_index) -> FaultState`` for one aircraft,
      after its flight (``usage`` accumulated with this flight, ``flight_usage`` this flight's).
    - ``status(models, faults) -> dict(size_pct (2, 4) [% of critical], failed (2, 4) bool,
      health (2,) int32: 0 healthy, 1 degrading, 2 failed)``.
    - ``apply(params, faults) -> PairParams`` for one pair.
    - ``healthy_models(n_aircraft, dtype)`` and ``sample_models(key, spec, n_aircraft, dtype)`` (None
      when no fault model is available).
    - ``usage_measures(modes) -> tuple`` the usage measure groups the laws of ``modes`` read
      (`ehsa_jax.faults.usage_measures`; None: every group).
    """

    grow: Callable
    status: Callable
    apply: Callable
    healthy_models: Callable
    sample_models: Callable | None = None
    usage_measures: Callable | None = None


def _healthy_grow(models, faults, usage, flight_usage, flight_index):
    """No fault model: nothing grows (the healthy campaign)."""
    del models, usage, flight_usage, flight_index
    return faults


def _healthy_status(models, faults):
    """No fault model: every actuator healthy, sizes 0 % of critical."""
    del models
    z = jnp.zeros(faults.crack_m.shape + (len(io.T_VARS),), faults.crack_m.dtype)
    return dict(size_pct=z, failed=jnp.zeros(z.shape, bool), health=jnp.zeros(faults.crack_m.shape, jnp.int32))


def _no_models(n_aircraft, dtype):
    del n_aircraft, dtype
    return None


HEALTHY_LAWS = FaultLaws(grow=_healthy_grow, status=_healthy_status, apply=apply_faults, healthy_models=_no_models)
"""The laws without fault models: identity growth, all healthy, `ehsa_jax.fleet.state.apply_faults`."""


def fault_laws() -> FaultLaws:
    """The fault models of `ehsa_jax.faults` (grow, fault_status, apply_faults, healthy_models,
    sample_fault_models) when that package is present, else `HEALTHY_LAWS`."""
    try:
        from .. import faults as FLT
    except ModuleNotFoundError as err:
        if err.name not in ("ehsa_jax.faults",):
            raise
        return HEALTHY_LAWS
    return FaultLaws(grow=FLT.grow, status=FLT.fault_status, apply=FLT.apply_faults, healthy_models=FLT.healthy_models,
                     sample_models=FLT.sample_fault_models, usage_measures=FLT.usage_measures)


def fault_array(faults) -> jax.Array:
    """A `FaultState` stacked along a last axis in the order of `ehsa_jax.io.T_VARS`."""
    return jnp.stack([getattr(faults, name) for name in io.T_VARS], axis=-1)


def fault_state(like, array) -> Any:
    """The inverse of `fault_array`: a fault state of ``like``'s class from ``array`` ``(..., n_T)``."""
    return type(like)(**{name: array[..., j] for j, name in enumerate(io.T_VARS)})


# ----------------------------------------------------------------------------------------------
# Pieces of one flight (one aircraft)


def gust_exceedances(f_dist_n, level_n: float):
    """Up-crossings of |F_d| through ``level_n`` [N] along the usage track (a count, float)."""
    a = jnp.abs(f_dist_n)
    return jnp.sum((a[1:] > level_n) & (a[:-1] <= level_n)).astype(f_dist_n.dtype)


def check_segments(settings: S.ScenarioSettings, n_warm: int) -> tuple[tuple[int, int], ...]:
    """Tick segments of a pre-flight check record: 0 the whole sequence, 1 the first settle, 2 the last
    settle, 3 the sine, 4 the steps and their returns, 5 the ramp."""
    ps = settings.preflight
    names = preflight_segments(ps)
    segs = {name: (t0, t1) for name, t0, t1 in names}
    n = round(segs["settle_end"][1] * ps.rate_hz)
    steps = [(t0, t1) for name, t0, t1 in names if name.startswith(("step_", "return_"))]

    def tick(t):
        return n_warm + round(t * ps.rate_hz)

    return ((n_warm, n_warm + n), (tick(segs["settle"][0]), tick(segs["settle"][1])),
            (tick(segs["settle_end"][0]), tick(segs["settle_end"][1])), (tick(segs["sine"][0]), tick(segs["sine"][1])),
            (tick(steps[0][0]), tick(steps[-1][1])), (tick(segs["ramp"][0]), tick(segs["ramp"][1])))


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


def flight_scenario(key, flight_index, cfg: CampaignConfig, windows=True, checks=True, measures=None):
    """The scenario of one flight of one aircraft: usage track, usage, and the inputs of its records.

    Depends only on the flight's key and index (the environment does not depend on the faults), so
    all flights of a chunk are generated in parallel. ``windows`` / ``checks`` (Python or traced
    bools, not batched over aircraft): whether the flight's windows / checks are flown; where they
    are not (a sparse schedule), their inputs and conditions are zeros and are not generated (a
    `lax.cond`), which leaves every other output and the keys unchanged. ``measures``: the usage
    measure groups computed (`ehsa_jax.faults.usage.flight_measures`; None: all).

    **Returns:** dict with the window and check inputs (`PairInputs` ``(K, T_w)``, ``(4, T_c)``), their
    sensor-noise keys, conditions ``W_w`` ``(K, n_W)`` / ``W_c`` ``(4, n_W)``, start times ``t_w`` /
    ``t_c`` [s], the flight ``summary`` and its usage increments ``inc`` (`state.flight_usage`).
    """
    s, dtype = cfg.scenario, cfg.jnp_dtype
    k_flight, k_win, k_check, k_nw, k_nc = jax.random.split(key, 5)
    flight = S.sample_flight(k_flight, s, dtype)
    cond = S.preflight_conditions(k_check, s, dtype)

    def window_records():
        win = S.window_inputs(k_win, flight, s, flight_index)
        return win, window_conditions(flight, win, s)

    def check_records():
        check = S.preflight_inputs(k_check, s, dtype)
        return check, check_conditions(check, cond)

    win, W_w = _generated_if(windows, window_records)
    check, W_c = _generated_if(checks, check_records)
    summary = S.usage_summary(flight, s)
    exc = gust_exceedances(flight.usage.f_dist_n, cfg.gust_exceedance_n)
    summary["gust_exceedances"] = exc
    i0 = window_start_index(flight, s)
    return dict(
        win=win, check=check,
        key_w=jax.random.split(k_nw, s.windows.count), key_c=jax.random.split(k_nc, S.N_CONFIGURATIONS),
        W_w=W_w, W_c=W_c,
        t_w=flight.usage.time_s[i0], t_c=cond["t_start_s"],
        summary=summary, inc=flight_usage(summary, exc, flight_index % 2, flight, s,
                                          **({} if measures is None else dict(measures=measures))),
    )


def _generated_if(flag, make):
    """``make()`` where ``flag`` holds, zeros of its shapes where it does not (not generated)."""
    if flag is True:
        return make()

    def zeros():
        return jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(make))

    return zeros() if flag is False else jax.lax.cond(flag, make, zeros)


def advance(models, faults, usage: UsageState, inc: dict, flight_index, laws: "FaultLaws"):
    """After one flight of one aircraft: accumulate its usage, then grow its faults (`FaultLaws.grow`).

    **Returns:** ``(faults_next, usage_next)``.
    """
    usage_next = accumulate(usage, inc)
    return laws.grow(models, faults, usage_next, inc, flight_index), usage_next


def plan_flight(key, flight_index, models, faults, usage, cfg: CampaignConfig, laws: "FaultLaws | None" = None):
    """`flight_scenario` then `advance`, for one flight of one aircraft (what `run_chunk` does for a
    chunk, flight by flight). **Returns:** ``(out, faults_next, usage_next)``; ``out["faults"]`` is
    the fault state during the flight ``(2, 4)``."""
    laws = fault_laws() if laws is None else laws
    out = flight_scenario(key, flight_index, cfg)
    faults_next, usage_next = advance(models, faults, usage, out["inc"], flight_index, laws)
    out.update(faults=fault_array(faults), usage=usage_next)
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
    """Shard the leading axis of every array of ``tree`` over ``mesh`` (no-op without a mesh; an
    axis the mesh does not divide is left to the compiler)."""
    if mesh is None:
        return tree

    def c(a):
        if a.ndim == 0 or a.shape[0] % mesh.devices.size:
            return a
        return jax.lax.with_sharding_constraint(a, NamedSharding(mesh, PartitionSpec("batch", *([None] * (a.ndim - 1)))))

    return jax.tree.map(c, tree)


def _take_aircraft(tree, idx, n_aircraft: int):
    """The aircraft ``idx`` of every leaf with a leading aircraft axis of length ``n_aircraft``."""
    return jax.tree.map(lambda a: a[idx] if a.ndim >= 1 and a.shape[0] == n_aircraft else a, tree)


def _flatten(tree, lead: int):
    """Merge the first ``lead`` axes of every leaf."""
    return jax.tree.map(lambda a: a.reshape((-1,) + a.shape[lead:]), tree)


def _simulate_records(params, inputs, keys, segments, cfg: CampaignConfig, mesh):
    """Simulate a flattened batch of records and return their `Moments` and failure flags."""
    n_warm = round(cfg.warmup_s * cfg.scenario.windows.rate_hz)
    params, inputs, keys = _constrain((params, with_warmup(inputs, n_warm), keys), mesh)
    res = simulate_batch(params, inputs, keys, record=False, acc=F.moments_accumulator(segments, cfg.jnp_dtype),
                         dt=cfg.dt_s, solver=cfg.solver)
    return res.acc, res.failed


def run_chunk(fleet: PairParams, models, state: FleetState, *, cfg: CampaignConfig, laws: FaultLaws | None = None,
              mesh=None, window_slots: tuple[int, ...] | None = None, check_slots: tuple[int, ...] | None = None,
              measures: tuple[str, ...] | None = None):
    """``cfg.chunk`` flights of the whole fleet (module doc): ``(state, out)``.

    **Arguments:** ``fleet`` `PairParams` with leading axis A; ``models`` the fault models ``(A, 2)``
    (None without fault models); ``state`` `FleetState` before the chunk; ``laws`` `FaultLaws`
    (default `fault_laws`); ``window_slots`` / ``check_slots``: the flights of the chunk (0..C−1)
    whose windows / checks are simulated (None: all; the sparse schedule of the module doc);
    ``measures`` the usage measure groups computed (None: all; `flight_scenario`).

    **Returns:** the state after the chunk and the chunk's results, leaves ``(A, C, ...)``:
    ``moments_w`` `Moments` ``(A, C, K)``, ``moments_c`` ``(A, C, 4)`` (zeros where not flown),
    ``failed_w``, ``failed_c``, ``has_w``, ``has_c`` (record flown), ``W_w`` ``(A, C, K, n_W)``,
    ``W_c``, ``t_w``, ``t_c`` [s], ``faults`` ``(A, C, 2, n_T)`` and ``size_pct`` [% of critical],
    ``health`` ``(A, C, 2)`` during the flight, ``active`` (the aircraft flew it), ``fails``
    ``(A, C, 2)`` (the actuator failed at the end of it), ``hours0`` (flight hours before it) [h],
    ``summary`` (dict ``(A, C)``), ``usage`` `UsageState` after each flight, ``flight`` ``(C,)``.
    """
    laws = fault_laws() if laws is None else laws
    n_a = state.key.shape[0]
    n_c, k_w = cfg.chunk, cfg.scenario.windows.count
    status = jax.vmap(laws.status)

    # The usage/fault phase: lax.scan over the chunk's flights, vmap over aircraft; the inputs of
    # records a sparse schedule does not fly are not generated.
    def flown(slots):
        if slots is None:
            return None
        m = np.zeros((n_c,), bool)
        m[np.asarray(slots, np.int64)] = True
        return jnp.asarray(m)

    def one_flight(models, st: FleetState, on):
        w_on, c_on = on
        w_on = True if w_on is None else w_on
        c_on = True if c_on is None else c_on
        keys = jax.vmap(lambda k: jax.random.split(k, 2))(st.key)  # (A, 2): next key, this flight's key
        out = jax.vmap(lambda k: flight_scenario(k, st.flight, cfg, w_on, c_on, measures))(keys[:, 1])
        inc = out.pop("inc")
        faults, usage = jax.vmap(advance, in_axes=(0, 0, 0, 0, None, None))(
            models, st.faults, st.usage, inc, st.flight, laws)
        now, after = status(models, st.faults), status(models, faults)
        fails = st.active[:, None] & jnp.any(after["failed"], axis=-1)  # (A, 2)

        def keep(new, old):  # an inactive aircraft's faults and usage stay frozen
            return jnp.where(st.active.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)

        faults = jax.tree.map(keep, faults, st.faults)
        usage = jax.tree.map(keep, usage, st.usage)
        out.update(faults=fault_array(st.faults), size_pct=now["size_pct"], health=now["health"], usage=usage,
                   hours0=st.usage.flight_hours, active=st.active, fails=fails, flight=st.flight)
        nxt = FleetState(key=keys[:, 0], flight=st.flight + 1, faults=faults, usage=usage,
                         active=st.active & ~jnp.any(fails, axis=-1))
        return nxt, out

    # Where the devices do not divide the aircraft (3 on 2), the usage/fault phase runs on the
    # aircraft padded with copies of the last one, sharded (1.46 x faster than replicated for 3
    # aircraft on 2 CPU devices, measured on a loaded machine: indicative); the copies are dropped
    # after the scan.
    pad = 0 if mesh is None else -n_a % mesh.devices.size
    if pad:
        idx = np.r_[np.arange(n_a), np.full(pad, n_a - 1)]
        models_p, state_p = _constrain(_take_aircraft((models, state), idx, n_a), mesh)
    else:
        models_p, state_p = models, state
    state, per = jax.lax.scan(lambda st, on: one_flight(models_p, st, on), state_p,
                              (flown(window_slots), flown(check_slots)), length=n_c)
    if pad:  # back to n_a aircraft, replicated like the state that came in (one compiled chunk)
        state = _take_aircraft(state, np.arange(n_a), n_a + pad)
        state = jax.tree.map(lambda a: jax.lax.with_sharding_constraint(a, NamedSharding(mesh, PartitionSpec())), state)
        per = jax.tree.map(lambda a: a[:, :n_a] if a.ndim >= 2 and a.shape[1] == n_a + pad else a, per)
    flight_idx = per.pop("flight")
    # (C, A, ...) -> (A, C, ...): aircraft-major, so that sharding the flattened batch splits aircraft.
    per = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), per)

    # Records of inactive aircraft are simulated healthy (fixed shapes) and dropped from the dataset.
    faults_sim = jnp.where(per["active"][..., None, None], per["faults"], 0.0)  # (A, C, 2, n_T)
    fs = fault_state(state.faults, faults_sim)
    p_flight = jax.vmap(jax.vmap(laws.apply, in_axes=(None, 0)), in_axes=(0, 0))(fleet, fs)  # (A, C, ...)

    def records(inputs, keys, n_rec, segments, slots):
        idx = np.arange(n_c) if slots is None else np.asarray(slots, np.int32)
        n_s = len(idx)
        sel = (lambda a: a) if slots is None else (lambda a: a[:, idx])
        p = jax.tree.map(lambda a: jnp.broadcast_to(sel(a)[:, :, None], (n_a, n_s, n_rec) + a.shape[2:]), p_flight)
        m, failed = _simulate_records(_flatten(p, 3), _flatten(jax.tree.map(sel, inputs), 3),
                                      _flatten(jax.tree.map(sel, keys), 3), segments, cfg, mesh)
        shape = (n_a, n_s, n_rec)
        m = jax.tree.map(lambda a: a.reshape(shape + a.shape[1:]), m)
        failed = failed.reshape(shape)
        flown = np.zeros((n_c,), bool)
        flown[idx] = True
        if slots is not None:  # back into the chunk's layout, zeros where not flown
            m = jax.tree.map(lambda a: jnp.zeros((n_a, n_c) + a.shape[2:], a.dtype).at[:, idx].set(a), m)
            failed = jnp.zeros((n_a, n_c, n_rec), bool).at[:, idx].set(failed)
        return m, failed, jnp.broadcast_to(jnp.asarray(flown), (n_a, n_c))

    n_warm = round(cfg.warmup_s * cfg.scenario.windows.rate_hz)
    m_w, f_w, h_w = records(per.pop("win"), per.pop("key_w"), k_w, window_segments(cfg.scenario, n_warm), window_slots)
    m_c, f_c, h_c = records(per.pop("check"), per.pop("key_c"), S.N_CONFIGURATIONS,
                            check_segments(cfg.scenario, n_warm), check_slots)
    per.update(moments_w=m_w, moments_c=m_c, failed_w=f_w, failed_c=f_c, has_w=h_w, has_c=h_c, flight=flight_idx)
    return state, per


_JITTED: dict = {}


def chunk_function(cfg: CampaignConfig, laws: FaultLaws | None = None, mesh=None, window_slots=None, check_slots=None,
                   measures=None):
    """The jitted `run_chunk` for ``cfg`` (memoised: one compilation per chunk shape, scenario, laws,
    schedule variant and mesh); called as ``fn(fleet, models, state)``.

    Fields that `run_chunk` does not read (seed, flight count, checkpoints, spreads, test split,
    fault campaigns) are left out of the memo key, so campaigns that differ only in them share the
    compiled step (the healthy campaign and its fault campaigns among them).
    """
    laws = fault_laws() if laws is None else laws
    key_cfg = dataclasses.replace(cfg, seed=0, flights=cfg.chunk, checkpoint_every=0, test_aircraft=(), source="",
                                  spreads=(), pair="", shard=False, faults=(), checkpoint_keep=1)
    k = (key_cfg, laws, mesh, window_slots, check_slots, measures)
    if k not in _JITTED:
        _JITTED[k] = jax.jit(lambda fleet, models, state: run_chunk(
            fleet, models, state, cfg=key_cfg, laws=laws, mesh=mesh, window_slots=window_slots,
            check_slots=check_slots, measures=measures))
    return _JITTED[k]


# ----------------------------------------------------------------------------------------------
# Driver: chunks, progress, checkpoints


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


def campaign_mesh(cfg: CampaignConfig, n_aircraft: int | None = None):
    """The mesh a campaign of ``n_aircraft`` (default the fleet) is sharded over (None for one
    device, or when ``cfg.shard`` is false): the largest device count dividing the aircraft, whose
    axis is then sharded; where that is one device (3 aircraft on 2 devices), every device, with the
    aircraft replicated and the flattened record batches sharded (`_constrain`)."""
    n = jax.device_count()
    n_aircraft = cfg.aircraft if n_aircraft is None else n_aircraft
    if DIST.is_multiprocess():  # every process's devices take part (padded where they do not divide)
        return batch_mesh()
    if not cfg.shard or n < 2:
        return None
    d = max(k for k in range(1, n + 1) if n_aircraft % k == 0)
    return batch_mesh(jax.devices()[:d] if d > 1 else jax.devices())


def _place(tree, n_aircraft: int, mesh):
    """Shard leaves with a leading aircraft axis over ``mesh`` (when it divides them), replicate the
    others (across processes too: `ehsa_jax.distributed.put`)."""
    if mesh is None:
        dev = jax.devices()[0]
        return jax.tree.map(lambda a: jax.device_put(a, dev), tree)
    put = DIST.put if DIST.is_multiprocess() else jax.device_put

    def one(a):
        if a.ndim >= 1 and a.shape[0] == n_aircraft and n_aircraft % mesh.devices.size == 0:
            return put(a, NamedSharding(mesh, PartitionSpec("batch", *([None] * (a.ndim - 1)))))
        return put(a, NamedSharding(mesh, PartitionSpec()))

    return jax.tree.map(one, tree)


def subset_aircraft(tree, members, n_aircraft: int):
    """The aircraft ``members`` (0-based indices) of every leaf with a leading aircraft axis of
    length ``n_aircraft``; other leaves (the flight index) unchanged."""
    idx = np.asarray(members)

    def take(a):
        return a[idx] if getattr(a, "ndim", 0) >= 1 and a.shape[0] == n_aircraft else a

    return jax.tree.map(take, tree)


def initial(cfg: CampaignConfig, nominal: PairParams, faults=None) -> tuple[PairParams, FleetState]:
    """The fleet parameters and the state before flight 0, both from ``cfg.seed``."""
    k_fleet, k_flights = jax.random.split(jax.random.key(cfg.seed))
    fleet = sample_fleet(k_fleet, nominal, cfg.spreads, cfg.aircraft)
    return fleet, init_state(k_flights, cfg.aircraft, cfg.jnp_dtype, faults)


def fault_models(cfg: CampaignConfig, campaign: FaultCampaign, laws: FaultLaws):
    """The fault models ``(A, 2)`` of fault campaign ``campaign`` (its index k in ``cfg.faults``
    picks the key ``fold_in(key(seed), FAULT_KEY + k)``).

    **Raises:** `ConfigError` when no fault model is available (`ehsa_jax.faults` missing).
    """
    if laws.sample_models is None:
        raise ConfigError(f"faults.campaign[{campaign.name}]: no fault models to sample (the package "
                          "ehsa_jax.faults is not available)")
    k = cfg.faults.index(campaign)
    key = jax.random.fold_in(jax.random.key(cfg.seed), FAULT_KEY + k)
    return laws.sample_models(key, campaign.spec, cfg.aircraft, cfg.jnp_dtype)


def _zeros_like_results(out_info, n_flights: int):
    """Zero host arrays of results for ``n_flights`` flights, shaped from one chunk's output (A, C→F, ...)."""

    def z(sd):
        if sd.ndim == 1:  # the flight index (C,)
            return np.zeros((n_flights,), sd.dtype)
        return np.zeros((sd.shape[0], n_flights) + sd.shape[2:], sd.dtype)

    return jax.tree.map(z, out_info)


def _concat(parts):
    """Results of consecutive chunks joined along the flight axis."""
    if len(parts) == 1:
        return parts[0]
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=0 if xs[0].ndim == 1 else 1), *parts)


def _read_meta(meta: Path) -> dict:
    """``campaign.json``, validated: a JSON object with a ``config`` string (`CheckpointError` otherwise)."""
    if not meta.exists():
        raise io.CheckpointError(f"{meta}: missing; it records the configuration the checkpoints belong to, "
                                 "so they cannot be resumed without it")
    try:
        saved = json.loads(meta.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise io.CheckpointError(f"{meta}: not valid JSON ({err}); cannot tell which configuration the "
                                 "checkpoints belong to") from None
    if not isinstance(saved, dict) or not isinstance(saved.get("config"), str):
        raise io.CheckpointError(f"{meta}: expected an object with a 'config' string, got {str(saved)[:200]!r}")
    try:
        json.loads(saved["config"])
    except json.JSONDecodeError as err:
        raise io.CheckpointError(f"{meta}: its 'config' is not valid JSON ({err})") from None
    return saved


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
      the same: `ConfigError` otherwise; damaged ``campaign.json`` or no intact checkpoint:
      `ehsa_jax.io.CheckpointError`, raised before anything is compiled or written).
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
    numbers of ``dense_chunks`` and ``sparse_chunks``.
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
                        models=fault_models(cfg, fc, laws) if models is None else models, faults0=faults0, **common)
    todo = [] if campaign == "healthy" else list(cfg.faults)
    sampled = [fault_models(cfg, fc, laws) for fc in todo]  # before any flight: a missing fault model fails early
    res = _run_one(cfg, nominal, root, fc=None, models=laws.healthy_models(cfg.aircraft, cfg.jnp_dtype),
                   faults0=faults0, **common)
    for fc, m in zip(todo, sampled):
        res.faults[fc.name] = _run_one(cfg, nominal, None if root is None else root / "faults" / fc.name, fc=fc,
                                       models=m, faults0=faults0, **common)
    return res


def _run_one(cfg: CampaignConfig, nominal: PairParams, out: Path | None, *, fc: FaultCampaign | None, models,
             resume: bool, progress: bool, laws: FaultLaws, stop_after: int | None, write: bool,
             faults0) -> CampaignResult:
    """One campaign (healthy when ``fc`` is None): chunks until done, checkpoints, dataset."""
    from tqdm.auto import tqdm

    from .dataset import build_dataset

    name = "healthy" if fc is None else fc.name
    cap = cfg.flights if fc is None else fc.max_flights
    lead = jax.process_index() == 0  # the one process that writes the shared files and reports
    faulty = np.zeros((cfg.aircraft,), bool)
    if fc is not None:  # the aircraft that carry a fault: the campaign ends when all have failed
        faulty = np.asarray(models.present).reshape(cfg.aircraft, -1).any(axis=1)
    identity = _identity(cfg, fc)
    cfg = dataclasses.replace(cfg, chunk=cfg.chunk_of(fc))
    stop = cap if stop_after is None else min(stop_after, cap)
    if stop % cfg.chunk:
        raise ValueError(f"stop_after = {stop_after} must be a multiple of chunk = {cfg.chunk}")
    fleet, state = initial(cfg, nominal, faults0)
    # The aircraft flown: the whole fleet, or the faulty ones alone (controls = false), each with
    # its own parameters, keys and fault models, so that its flights are those of the full fleet.
    members = np.arange(cfg.aircraft) if fc is None or fc.controls else np.flatnonzero(faulty)
    if len(members) < cfg.aircraft:
        fleet, models, state = subset_aircraft((fleet, models, state), members, cfg.aircraft)
        faulty = faulty[members]
    n_a = len(members)
    mesh = campaign_mesh(cfg, n_a)
    fleet, models, state = _place((fleet, models, state), n_a, mesh)
    sparse = None
    if fc is not None and (fc.window_every > 1 or fc.check_every > 1):
        sparse = (tuple(range(0, cfg.chunk, fc.window_every)), tuple(range(0, cfg.chunk, fc.check_every)))
    # A fault campaign computes only the usage measures its modes' laws read (the healthy campaign: all).
    measures = None if fc is None or laws.usage_measures is None else tuple(laws.usage_measures(fc.modes))
    fn_dense = chunk_function(cfg, laws, mesh, measures=measures)
    out_info = jax.eval_shape(fn_dense, fleet, models, state)[1]  # traced, not compiled
    timings = dict(compile_s=0.0, simulate_s=0.0, checkpoint_s=0.0, dataset_s=0.0, write_s=0.0, chunk_wall_s=[],
                   dense_chunks=0, sparse_chunks=0)
    parts: list = []
    done = 0
    ckpt = None if out is None else out / "checkpoints"
    meta = None if out is None else out / "campaign.json"
    if ckpt is not None and resume and io.all_steps(ckpt):
        # Everything that can be wrong with the folder is found here, before compiling.
        saved = _read_meta(meta)
        if saved["config"] != identity:
            raise ConfigError(f"{ckpt}: the checkpoints belong to another configuration; cannot resume")
        like = _payload(state, fleet, models, None)

        def like_at(step):
            return dict(like, results=_zeros_like_results(out_info, step))

        def check(step, tree):
            if int(tree["state"].flight) != step or tree["results"]["flight"].shape[0] != step:
                raise ValueError(f"holds flight {int(tree['state'].flight)}, not {step}")

        done, got, skipped = io.restore_latest_intact(ckpt, like_at, check=check)
        for s_bad, why in skipped:
            if lead:
                print(f"warning: {ckpt}: checkpoint step {s_bad} is damaged ({why}); resuming from step {done}",
                      flush=True)
        state, fleet, models = _place((got["state"], got["fleet"], got.get("models")), n_a, mesh)
        parts = [jax.tree.map(np.asarray, got["results"])]
        timings["resumed_from"] = done
        timings["damaged_steps"] = [s_bad for s_bad, _ in skipped]
    elif ckpt is not None:
        ckpt.mkdir(parents=True, exist_ok=True)
        if lead:
            meta.write_text(json.dumps(dict(config=identity, campaign=name), indent=1))

    status_fn = jax.jit(jax.vmap(laws.status))

    def finished(st) -> bool:
        if fc is None:
            return False
        return not bool(np.any(DIST.host(st.active) & faulty))

    def dense(st) -> bool:
        if sparse is None:
            return True
        pct = DIST.host(status_fn(models, st.faults)["size_pct"])  # (A, 2, n_T)
        hot = (np.max(pct, axis=(1, 2)) >= fc.dense_above_pct) & DIST.host(st.active) & faulty
        return bool(np.any(hot))

    bar = tqdm(total=cap, initial=done, unit="flight", desc=f"{name}: {n_a} of {cfg.aircraft} aircraft",
               disable=not (progress and lead), leave=True)
    while done < stop and not finished(state):
        is_dense = dense(state)
        fn = fn_dense if is_dense else chunk_function(cfg, laws, mesh, *sparse, measures=measures)
        t0 = time.perf_counter()
        compiled = _compiled(fn, fleet, models, state)
        timings["compile_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        state, per = compiled(fleet, models, state)
        per = DIST.host(per)
        timings["chunk_wall_s"].append(time.perf_counter() - t0)
        timings["simulate_s"] += timings["chunk_wall_s"][-1]
        timings["dense_chunks" if is_dense else "sparse_chunks"] += 1
        parts.append(per)
        done += cfg.chunk
        bar.update(cfg.chunk)
        last = done >= cap or finished(state)
        every = cfg.checkpoint_every  # a checkpoint at the first chunk boundary at or past each multiple
        if ckpt is not None and every and (done // every > (done - cfg.chunk) // every or last):
            t0 = time.perf_counter()
            parts = [_concat(parts)]
            # Several processes write one checkpoint, each the shards of its own devices.
            saved_results = _place(parts[0], n_a, mesh) if DIST.is_multiprocess() else parts[0]
            io.save_checkpoint(ckpt, done, _payload(state, fleet, models, saved_results), keep=cfg.checkpoint_keep)
            timings["checkpoint_s"] += time.perf_counter() - t0
    bar.close()
    results = _concat(parts) if parts else _zeros_like_results(out_info, 0)
    complete = done >= cap or finished(state)
    t0 = time.perf_counter()
    if not complete:
        ds = None
    elif DIST.is_multiprocess() and out is not None and write:
        ds = _dataset_by_process(cfg, results, fc, faulty, members, measures, out, timings)
    else:
        ds = build_dataset(cfg, results, None, campaign=fc, faulty=faulty, units=members + 1, usage_measures=measures)
    timings["dataset_s"] = time.perf_counter() - t0 - timings["write_s"]
    if ds is not None and out is not None and write and lead:
        t0 = time.perf_counter()
        out.mkdir(parents=True, exist_ok=True)
        io.write_dataset(out / "dataset.h5", ds)
        timings["write_s"] += time.perf_counter() - t0
    timings["aircraft_flown"] = n_a
    timings["usage_measures"] = list(measures) if measures is not None else None
    timings["flights_flown"] = int(done)
    return CampaignResult(dataset=ds, state=state, fleet=fleet, results=results, timings=timings,
                          n_devices=1 if mesh is None else mesh.devices.size, name=name, models=models,
                          units=members + 1)


def _dataset_by_process(cfg, results, fc, faulty, members, measures, out: Path, timings: dict):
    """The dataset of a multi-process campaign: each process builds the rows of its share of the
    aircraft (`ehsa_jax.distributed.process_rows`) and writes them to ``out/dataset.part-<i>-of-<n>.h5``;
    after a barrier every process reads all parts (``out`` is shared, as the checkpoints are) and
    joins them (`join_parts`): the dataset of the single-process run. (Without a file to write, every
    process builds the whole dataset from the results it holds, as one process does.)"""
    from .dataset import build_dataset, join_parts

    n_a, count = len(members), jax.process_count()

    def part(i):
        rows = DIST.process_rows(n_a, i, count)
        sub = {k: (v if k == "flight" else jax.tree.map(lambda a: a[rows], v)) for k, v in results.items()}
        return build_dataset(cfg, sub, None, campaign=fc, faulty=faulty[rows], units=members[rows] + 1,
                             usage_measures=measures)

    paths = [out / f"dataset.part-{i + 1}-of-{count}.h5" for i in range(count)]
    mine = part(jax.process_index())
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    io.write_dataset(paths[jax.process_index()], mine)
    timings["write_s"] += time.perf_counter() - t0
    DIST.barrier(f"dataset {out}")
    return join_parts([io.read_dataset(p, allow_nonfinite=True) for p in paths])


def _payload(state, fleet, models, results) -> dict:
    """What a checkpoint holds (no entry for absent fault models or results)."""
    d = dict(state=state, fleet=fleet)
    if models is not None:
        d["models"] = models
    if results is not None:
        d["results"] = results
    return d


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


def _identity(cfg: CampaignConfig, fc: FaultCampaign | None = None) -> str:
    """What must match for a resume: the configuration, chunking included (not checkpoint_every or
    checkpoint_keep), and which campaign."""
    src = json.loads(cfg.source) if cfg.source else {}
    src.get("campaign", {}).pop("checkpoint_every", None)
    src.get("campaign", {}).pop("checkpoint_keep", None)
    d = dict(source=src, aircraft=cfg.aircraft, flights=cfg.flights, seed=cfg.seed, chunk=cfg.chunk,
             dtype=cfg.dtype, warmup_s=cfg.warmup_s, campaign=None if fc is None else fc.identity())
    return json.dumps(d, sort_keys=True)
