"""Campaign benchmark: wall time of the paper's healthy campaign (10 aircraft × 100 flights of 5 h).

Runs `ehsa_jax.fleet.run_campaign` on configs/paper.toml (float32, the aircraft sharded over two
host devices, the windowed default: per flight the usage track of the whole flight, 4 pre-flight
configurations of 35 s and 8 windows of 10 s at dt = 1e-4 s), writing the dataset and checkpoints
to a temporary directory, and reports the wall time split into compilation, simulation
(chunks, including the usage phase and the transfers of the results), checkpoints and the dataset
(building + writing); and simulated seconds per wall second: high-fidelity system-seconds
(windows + checks + their warm-ups, all aircraft) per second of simulation wall time. Then it times
the full-fidelity mode (`ehsa_jax.fleet.full_flight`) on a few 10 s chunks of one flight of every
aircraft at once and extrapolates to the whole campaign (100 flights × 5 h air time, aircraft in
parallel, pre-flight checks not included).

``quick=True``: one chunk (5 flights) of the fleet instead of 100 flights, extrapolated linearly
to 100 flights (records carry ``"extrapolated": true``), and 3 full-fidelity chunks.

``--faults`` (`fault_campaigns`): the four run-to-failure campaigns of configs/paper.toml, each
projected from a few measured chunks: the usage/fault phase alone (no record simulated, cheap)
gives each faulty aircraft's failure flight and the fault sizes at every chunk start, hence the
flights the campaign flies and which of its chunks are dense or sparse (`ehsa_jax.fleet.schedule`
"Reduced schedule"); one dense and one sparse chunk are timed; the campaign's wall time is
compile + dense chunks × dense chunk time + sparse chunks × sparse chunk time. Records
``fault_<name>_wall_s`` (``flights``, ``aircraft`` flown, chunk counts beside it) and
``full_campaign_wall_s`` = the healthy campaign + the four (``extrapolated: true``).

    python experiments/bench_campaign.py [--quick] [--faults]     # JSON lines, then a table
"""

from __future__ import annotations

import os

from ehsa_jax.xla_flags import with_device_count  # imports no JAX

os.environ["XLA_FLAGS"] = with_device_count(os.environ.get("XLA_FLAGS", ""), 2)  # before JAX starts

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ehsa_jax import fleet  # noqa: E402
from ehsa_jax import scenario as S  # noqa: E402
from ehsa_jax.fleet.full_flight import full_flight_moments  # noqa: E402
from ehsa_jax.scenario.preflight import preflight_duration_s  # noqa: E402

SECTION = "campaign"
PAPER = ROOT / "configs" / "paper.toml"


def _rec(metric, value, unit, **extra):
    return {"section": SECTION, "metric": metric, "value": float(value), "unit": unit, **extra}


def run(quick: bool = False) -> list[dict]:
    """Benchmark records (module doc)."""
    cfg, nominal = fleet.load_campaign(PAPER)
    full_flights = cfg.flights
    if quick:
        cfg = dataclasses.replace(cfg, flights=cfg.chunk, checkpoint_every=cfg.chunk)
    scale = full_flights / cfg.flights
    s = cfg.scenario
    extra = dict(extrapolated=True, measured_flights=cfg.flights) if quick else {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = fleet.run_campaign(cfg, nominal, tmp, progress=False, campaign="healthy")
        wall = time.perf_counter() - t0
        size = os.path.getsize(Path(tmp) / "dataset.h5")
    t = res.timings
    n_warm_s = cfg.warmup_s
    per_flight_s = s.windows.count * (s.windows.length_s + n_warm_s) + 4 * (preflight_duration_s(s.preflight) + n_warm_s)
    hifi = per_flight_s * cfg.aircraft * cfg.flights
    sim_s = t["simulate_s"] * scale
    other = wall - t["compile_s"] - t["simulate_s"] - t["checkpoint_s"] - t["dataset_s"] - t["write_s"]
    total = t["compile_s"] + sim_s + (t["checkpoint_s"] + t["dataset_s"] + t["write_s"] + other) * scale
    dev = f"{res.n_devices} x {jax.devices()[0].platform}"
    chunks = np.asarray(t["chunk_wall_s"])
    recs = [
        _rec("healthy_campaign_wall_s", total, "s", devices=dev, aircraft=cfg.aircraft, flights=full_flights, **extra),
        _rec("compile_s", t["compile_s"], "s", devices=dev),
        _rec("simulation_s", sim_s, "s", devices=dev, **extra),
        _rec("chunk_wall_median_s", float(np.median(chunks)), "s", chunks=len(chunks), chunk_flights=cfg.chunk,
             min=float(chunks.min()), max=float(chunks.max())),
        _rec("simulation_from_median_chunk_s", float(np.median(chunks)) * full_flights / cfg.chunk, "s",
             note="median chunk wall time x number of chunks (robust to a loaded machine)"),
        _rec("checkpoint_s", t["checkpoint_s"] * scale, "s", **extra),
        _rec("dataset_write_s", (t["dataset_s"] + t["write_s"]) * scale, "s", dataset_bytes=size * scale, **extra),
        _rec("simulated_s_per_wall_s", hifi / (float(np.median(chunks)) * cfg.flights / cfg.chunk), "s/s", devices=dev,
             note="high-fidelity system-seconds (windows + checks + warm-ups) per second of simulation wall time, "
                  "median chunk"),
        _rec("flight_hours_per_wall_s", cfg.aircraft * cfg.flights * s.flight.mean_duration_h / t["simulate_s"], "h/s",
             devices=dev),
    ]
    # full fidelity: a few chunks of one flight of every aircraft, extrapolated
    n_chunks = 3 if quick else 8
    k_plan, k_full = jax.random.split(jax.random.key(1))
    flights = jax.jit(jax.vmap(lambda k: S.sample_flight(k, s, cfg.jnp_dtype)))(jax.random.split(k_plan, cfg.aircraft))
    ff = full_flight_moments(res.fleet if res.n_devices == 1 else jax.device_get(res.fleet), flights,
                             jax.random.split(k_full, cfg.aircraft), 0, s, chunk_s=s.windows.length_s,
                             max_chunks=n_chunks)
    per_chunk = ff["per_chunk_s"]
    chunks_per_flight = s.flight.mean_duration_h * 3600.0 / s.windows.length_s
    estimate = per_chunk * chunks_per_flight * full_flights
    recs += [
        _rec("full_fidelity_chunk_s", per_chunk, "s", batch=cfg.aircraft, chunk_s=s.windows.length_s,
             devices="1 (unsharded)"),
        _rec("full_fidelity_campaign_estimate_s", estimate, "s", extrapolated=True, measured_chunks=n_chunks - 1,
             note=f"{full_flights} flights x {s.flight.mean_duration_h} h air time, {cfg.aircraft} aircraft in "
                  "parallel, one device, pre-flight checks not included"),
    ]
    return recs


def failure_schedule(cfg, nominal, fc, laws=None, block: int = 40, max_scan: int = 400):
    """The usage/fault phase of fault campaign ``fc`` alone (no record simulated), flown until its
    faulty aircraft have all failed, ``fc.max_flights`` or ``max_scan`` flights: each one's failure
    flight and the campaign's flights and dense/sparse chunk counts under its schedule; wall time of
    the phase. An aircraft still flying after ``max_scan`` flights gets its failure flight by linear
    extrapolation of its fault size (% of critical) over the second half of the scan (``extrapolated``;
    the rod-end wear grows about linearly with the flights), and its later chunks are counted with
    the schedule of the last chunk scanned."""
    laws = fleet.fault_laws() if laws is None else laws
    models = fleet.fault_models(cfg, fc, laws)
    faulty = np.asarray(models.present).reshape(cfg.aircraft, -1).any(axis=1)
    members = fleet.flown_aircraft(fc, models, cfg.aircraft)
    _, models, st = fleet.campaign_init(cfg, nominal, fc, laws=laws, models=models)
    fly = fleet.usage_function(cfg, laws, block)  # the usage/fault phase alone, no record simulated

    t0 = time.perf_counter()
    pct, failed = [], []
    while len(pct) * block < min(fc.max_flights, max_scan):
        st, out = fly(models, st)
        pct.append(np.max(np.asarray(out["size_pct"]), axis=(2, 3)).T)  # (flights, A), at each flight's start
        failed.append(np.asarray(out["fails"]).any(axis=2).T)  # the aircraft failed at the end of the flight
        if np.all(np.concatenate(failed)[:, faulty[members]].any(axis=0)):
            break
    wall = time.perf_counter() - t0
    pct, failed = np.concatenate(pct), np.concatenate(failed)
    fail = np.where(failed.any(axis=0), np.argmax(failed, axis=0), -1)
    chunk = cfg.chunk_of(fc)
    ok = faulty[members]
    extrapolated = []
    n = len(pct)
    for a in np.flatnonzero(ok & (fail < 0)):
        h = n // 2
        slope = (pct[-1, a] - pct[h, a]) / max(n - 1 - h, 1)  # % of critical per flight
        limit = 100.0 * laws_failure_fraction(fc)
        fail[a] = n - 1 + int(np.ceil((limit - pct[-1, a]) / slope)) if slope > 0 else fc.max_flights
        fail[a] = min(fail[a], fc.max_flights - 1)
        extrapolated.append(int(members[a] + 1))
    last = int(np.max(np.where(fail[ok] >= 0, fail[ok], fc.max_flights - 1)))
    flights = min(fc.max_flights, (last // chunk + 1) * chunk)
    sparse_sched = fc.window_every > 1 or fc.check_every > 1
    dense = sparse = 0
    for c0 in range(0, flights, chunk):
        alive = ok & ((fail < 0) | (fail >= c0))
        hot = bool(np.any(pct[min(c0, n - 1)][alive] >= fc.dense_above_pct))
        if sparse_sched and not hot:
            sparse += 1
        else:
            dense += 1
    return dict(units=(members + 1).tolist(), fail_flight=fail[ok].tolist(), flights=flights, dense_chunks=dense,
                sparse_chunks=sparse, usage_phase_s=wall, scanned=n, extrapolated=extrapolated)


def laws_failure_fraction(fc) -> float:
    """The failure fraction of ``fc``'s (first) mode: failure at this fraction of the critical size."""
    from ehsa_jax.faults.models import CLASSES

    return float(CLASSES[fc.modes[0]].failure_fraction)


def fault_campaigns(healthy_wall_s: float | None = None) -> list[dict]:
    """Projected wall time of each fault campaign of configs/paper.toml (module doc, ``--faults``)."""
    cfg, nominal = fleet.load_campaign(PAPER)
    recs, total = [], 0.0
    for fc in cfg.faults:
        sch = failure_schedule(cfg, nominal, fc)
        chunk = cfg.chunk_of(fc)
        times = {}
        for kind, p in (("dense", 0.0), ("sparse", 100.0)):
            if sch[f"{kind}_chunks"] == 0:
                continue
            one = dataclasses.replace(fc, dense_above_pct=p, window_every=fc.window_every if p else 1,
                                      check_every=fc.check_every if p else 1)
            c = dataclasses.replace(cfg, faults=(one,))  # (its fault models drawn with index 0: timing only)
            res = fleet.run_campaign(c, nominal, None, progress=False, campaign=fc.name, stop_after=chunk)
            times[kind] = (res.timings["compile_s"], res.timings["chunk_wall_s"][0], res.n_devices,
                           res.timings["aircraft_flown"])
        compile_s = sum(v[0] for v in times.values())
        sim = sum(sch[f"{k}_chunks"] * v[1] for k, v in times.items())
        wall = compile_s + sim
        total += wall
        recs.append(_rec(f"fault_{fc.name}_wall_s", wall, "s", extrapolated=True, flights=sch["flights"],
                         aircraft=next(iter(times.values()))[3], devices=next(iter(times.values()))[2],
                         chunk=chunk, dense_chunks=sch["dense_chunks"], sparse_chunks=sch["sparse_chunks"],
                         dense_chunk_s=times.get("dense", (0, None))[1], sparse_chunk_s=times.get("sparse", (0, None))[1],
                         compile_s=compile_s, fail_flight=sch["fail_flight"], units=sch["units"],
                         solver=cfg.solver, dt_s=cfg.dt_s, usage_phase_only_s=sch["usage_phase_s"],
                         usage_flights_scanned=sch["scanned"], fail_flight_extrapolated_units=sch["extrapolated"]))
    if healthy_wall_s is not None:
        recs.append(_rec("full_campaign_wall_s", healthy_wall_s + total, "s", extrapolated=True,
                         note="healthy campaign + the four fault campaigns (projected from measured chunks)"))
    return recs


def main(argv=None):
    argv = argv if argv is not None else sys.argv[1:]
    quick = "--quick" in argv
    load_before = os.getloadavg()[0]
    recs = run(quick)
    if "--faults" in argv:
        recs += fault_campaigns(recs[0]["value"])
    for r in recs:  # the load when the run started (its own load afterwards is ~2 on 2 cores)
        r.setdefault("load_before", round(load_before, 2))
    for r in recs:
        print(json.dumps(r))
    print(f"\n{'metric':36} {'value':>12}  unit")
    for r in recs:
        print(f"{r['metric']:36} {r['value']:12.4g}  {r['unit']:6} load {r['load_before']:.2f}")


if __name__ == "__main__":
    main()
