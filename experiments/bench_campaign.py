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

    python experiments/bench_campaign.py [--quick]     # JSON lines, then a table
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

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
        res = fleet.run_campaign(cfg, nominal, tmp, progress=False)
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


def main(argv=None):
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    recs = run(quick)
    for r in recs:
        print(json.dumps(r))
    print(f"\n{'metric':36} {'value':>12}  unit")
    for r in recs:
        print(f"{r['metric']:36} {r['value']:12.4g}  {r['unit']}")


if __name__ == "__main__":
    main()
