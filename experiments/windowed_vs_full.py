"""Windowed default vs full-flight simulation: how far are the window features from the whole flight's?

For a few flights (one per aircraft of a fleet drawn from configs/paper.toml's tolerance bands), the
air part of each flight is simulated twice at full fidelity (dt = 1e-4 s, 1 kHz ECU, float32):
1. **windowed** — the campaign's K = 8 windows of 10 s (2 climb, 4 cruise, 2 descent), each after
   its warm-up, exactly as `ehsa_jax.fleet.run_campaign` does;
2. **full flight** — take-off to landing in consecutive 10 s chunks with the state carried
   (`ehsa_jax.fleet.full_flight.full_flight_moments`), features streamed through the same
   accumulator.
The moments of each are pooled per phase (climb, cruise, descent) and over the air time, and every
feature of `ehsa_jax.features` is compared: windowed value w, full-flight value f, the relative
difference |w − f| / |f|, and the difference in units of the chunk-to-chunk spread of that feature
in the full flight (z = (w − f) / σ_chunks: below ~1/sqrt(n_windows) the windows are as good an
estimate as a random sample of the flight can be).

The paper's flights are 5 h; a full-fidelity 5 h flight is 18,000 s of simulation per aircraft,
so by default the flights here are shortened to ``--hours 0.5`` (fixed air time; climb and descent
keep their fractions). Writes ``out/experiments/windowed_vs_full.json`` and prints a table.

    python experiments/windowed_vs_full.py [--flights 3] [--hours 0.5] [--out out/experiments]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ehsa_jax import features as F  # noqa: E402
from ehsa_jax import fleet  # noqa: E402
from ehsa_jax import scenario as S  # noqa: E402
from ehsa_jax.fleet import campaign as C  # noqa: E402
from ehsa_jax.fleet.full_flight import full_flight_moments, pool_phases  # noqa: E402

PHASE_NAMES = {0: "air", 1: "climb", 2: "cruise", 3: "descent"}


def shortened(cfg: fleet.CampaignConfig, hours: float) -> fleet.CampaignConfig:
    fl = dataclasses.replace(cfg.scenario.flight, duration_distribution="fixed", mean_duration_h=hours,
                             min_duration_h=hours, max_duration_h=hours)
    scen = S.settings.validate(dataclasses.replace(cfg.scenario, flight=fl))
    return dataclasses.replace(cfg, scenario=scen)


def windowed_moments(cfg, params_b, flights, keys, flight_index: int):
    """Moments ``(B, K)`` of the campaign's windows for a batch of flights."""
    s = cfg.scenario
    n_warm = round(cfg.warmup_s * s.windows.rate_hz)
    k_win, k_noise = (jnp.stack(x) for x in zip(*[jax.random.split(k, 2) for k in keys]))
    win = jax.vmap(lambda k, f: S.window_inputs(k, f, s, flight_index))(k_win, flights)
    nk = s.windows.count
    noise = jax.vmap(lambda k: jax.random.split(k, nk))(k_noise)
    p = jax.tree.map(lambda a: jnp.broadcast_to(a[:, None], (a.shape[0], nk) + a.shape[1:]), params_b)
    flat = C._flatten
    m, failed = jax.jit(lambda p, w, n: C._simulate_records(p, w, n, C.window_segments(s, n_warm), cfg, None))(
        flat(p, 2), flat(win, 2), flat(noise, 2))
    b = keys.shape[0]
    return jax.tree.map(lambda a: np.asarray(a).reshape((b, nk) + a.shape[1:]), m), np.asarray(failed)


def pool_windows(m, window_phase):
    out = {}
    for ph in (0, 1, 2, 3):
        keep = (window_phase > 0) if ph == 0 else (window_phase == ph)
        acc = None
        for j in range(window_phase.shape[1]):
            mj = F.masked(jax.tree.map(lambda a: a[:, j], m), jnp.asarray(keep[:, j]))
            acc = mj if acc is None else F.merge(acc, mj)
        out[ph] = acc
    return out


def chunk_spread(full, phase_id):
    """Std over the full flight's chunks (of that phase) of each chunk-level feature, ``(B, 2)``."""
    meas, virt = F.derive(full["moments"])
    feats = {**meas, **virt}
    keep = full["valid"] & ((full["phase"] == phase_id) if phase_id else np.isin(full["phase"], (1, 2, 3)))
    out = {}
    for k, v in feats.items():
        v = np.asarray(v)[:, :, 0, :]  # (B, J, 2)
        w = keep[:, :, None].astype(float)
        mu = np.sum(w * v, 1) / np.maximum(np.sum(w, 1), 1)
        out[k] = np.sqrt(np.sum(w * (v - mu[:, None]) ** 2, 1) / np.maximum(np.sum(w, 1), 1))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper.toml"))
    ap.add_argument("--flights", type=int, default=3)
    ap.add_argument("--hours", type=float, default=0.5)
    ap.add_argument("--out", default=str(ROOT / "out" / "experiments"))
    args = ap.parse_args(argv)

    cfg, nominal = fleet.load_campaign(args.config)
    cfg = shortened(cfg, args.hours)
    s = cfg.scenario
    b = args.flights
    k_fleet, k_flights = jax.random.split(jax.random.key(cfg.seed))
    params_b = fleet.sample_fleet(k_fleet, nominal, cfg.spreads, b)
    keys = jax.random.split(k_flights, b)
    k_plan, k_win, k_full = (jnp.stack(x) for x in zip(*[jax.random.split(k, 3) for k in keys]))
    flights = jax.jit(jax.vmap(lambda k: S.sample_flight(k, s, cfg.jnp_dtype)))(k_plan)
    flight_index = 0  # actuator 1 active, lane 1

    t0 = time.perf_counter()
    m_w, failed_w = windowed_moments(cfg, params_b, flights, k_win, flight_index)
    t_w = time.perf_counter() - t0
    pooled_w = pool_windows(m_w, np.asarray(flights.plan.window_phase))
    print(f"windows: {b} flights x {s.windows.count} windows of {s.windows.length_s} s in {t_w:.1f} s", flush=True)

    full = full_flight_moments(params_b, flights, k_full, flight_index, s, chunk_s=s.windows.length_s, progress=True)
    pooled_f = pool_phases(full["moments"], full["phase"], full["valid"])
    print(f"full flight: {b} flights x {full['n_chunks']} chunks in {full['wall_s'] + full['compile_s']:.1f} s "
          f"(compile {full['compile_s']:.1f} s)", flush=True)

    act = flight_index % 2
    rows = []
    for ph in (0, 1, 2, 3):
        mw, vw = F.derive(pooled_w[ph])
        mf, vf = F.derive(jax.tree.map(jnp.asarray, pooled_f[ph]))
        spread = chunk_spread(full, ph)
        for name in F.MEASURED_FEATURES + F.VIRTUAL_FEATURES:
            w = np.asarray({**mw, **vw}[name])[:, 0, act]
            f = np.asarray({**mf, **vf}[name])[:, 0, act]
            sd = spread[name][:, act]
            rel = np.abs(w - f) / np.maximum(np.abs(f), 1e-30)
            z = (w - f) / np.maximum(sd, 1e-30)
            rows.append(dict(phase=PHASE_NAMES[ph], feature=name, block="X_s" if name in mw else "X_v",
                             windowed=w.tolist(), full=f.tolist(), rel_diff=rel.tolist(), z=z.tolist(),
                             median_rel_diff=float(np.median(rel)), median_abs_z=float(np.median(np.abs(z)))))
    # travel is extensive (sum over ticks): compare per second of simulated time instead
    for r in rows:
        if r["feature"] == "travel_m":
            r["note"] = "travel is a sum: not comparable between 80 s of windows and the whole flight"
    out = dict(
        flights=b, hours=args.hours, windows=s.windows.count, window_s=s.windows.length_s, chunk_s=full["chunk_s"],
        n_chunks=full["n_chunks"], active_actuator=act + 1, dtype=cfg.dtype,
        wall_windows_s=t_w, wall_full_s=full["wall_s"] + full["compile_s"],
        simulated_windows_s=float(b * s.windows.count * s.windows.length_s), simulated_full_s=full["simulated_s"],
        failed=bool(failed_w.any() or full["failed"].any()), rows=rows,
    )
    Path(args.out).mkdir(parents=True, exist_ok=True)
    path = Path(args.out) / "windowed_vs_full.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"\n{'phase':8} {'feature':14} {'median |w-f|/|f|':>17} {'median |z|':>11}")
    for r in rows:
        if r["feature"] == "travel_m":
            continue
        print(f"{r['phase']:8} {r['feature']:14} {r['median_rel_diff']:17.3g} {r['median_abs_z']:11.3g}")
    print(f"\nwrote {path}")
    return out


if __name__ == "__main__":
    main()
