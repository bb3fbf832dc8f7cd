"""Simulator benchmark: aggregate real-time factor of the pair at dt = 1e-4 s.

RTF = simulated seconds x systems / wall second, for batches of 1, 10, 100, 1000 pairs on one
core (one XLA host device) and for a batch sharded over both cores (two host devices,
jax.sharding), float32, the 2 Hz sinusoidal command of the validation; compile time and peak
memory apart; the same model in plain NumPy and SciPy solve_ivp (experiments/baselines_numpy.py)
for the ratio; and the ceiling: a bare fixed-step loop of the same state size and tick structure.

Run alone: ``python experiments/bench_simulator.py [--quick]`` (prints JSON lines).
"""

from __future__ import annotations

import os

from ehsa_jax.xla_flags import with_device_count  # imports no JAX

os.environ["XLA_FLAGS"] = with_device_count(os.environ.get("XLA_FLAGS", ""), 2)  # before JAX starts

import json
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from ehsa_jax import responses as R
from ehsa_jax import simulate as sim
from ehsa_jax.config import load_pair
from ehsa_jax.sharding import batch_mesh, shard_batch

SECTION = "simulator"


def _record(metric, value, unit, **extra):
    return {"section": SECTION, "metric": metric, "value": float(value), "unit": unit, **extra}


def _timed(fn, repeats):
    """Median wall time of ``fn()`` over ``repeats`` calls after a first (compiling) call."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    run = float(np.median(ts))
    return run, max(first - run, 0.0)


def _batch_inputs(params, batch, duration_s):
    cmd, _ = R.sine_command(params, 2e-3, duration_s=duration_s)
    inp = R.command_inputs(params, cmd)
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), inp)


def rtf(params, batch, duration_s, repeats, *, sharded=False, record=True, solver=sim.SOLVER, dt=sim.DT):
    """Aggregate RTF and compile time of ``simulate_batch`` for ``batch`` pairs.

    ``record=True`` stores every measured and virtual signal at 1 kHz (the default of
    `simulate`); ``record=False`` keeps only the final state, as a campaign that streams its
    features through an accumulator does.
    """
    inputs = _batch_inputs(params, batch, duration_s)
    keys = jax.random.split(jax.random.key(0), batch)
    if sharded:
        mesh = batch_mesh()
        inputs, keys = shard_batch((inputs, keys), mesh)
    else:
        dev = jax.devices()[0]
        inputs, keys = jax.device_put((inputs, keys), dev)

    def fn():
        return sim.simulate_batch(params, inputs, keys, record=record, solver=solver, dt=dt).final_state

    run, comp = _timed(fn, repeats)
    return duration_s * batch / run, comp


def ceiling(params, batch, duration_s, repeats):
    """RTF of a bare Heun loop on a (N_STATES, B) state: same ticks, substeps and layout, trivial RHS."""
    n_ticks = round(duration_s * params.controller.rate_hz)
    n_sub = sim.n_substeps(params, sim.DT)
    dt = sim.DT
    rate = jnp.linspace(1.0, 50.0, 46, dtype=params.dtype)[:, None]

    @jax.jit
    def run(y0, u):
        def tick(y, u_k):
            def sub(_, y):
                k1 = -rate * y + u_k
                k2 = -rate * (y + dt * k1) + u_k
                return y + 0.5 * dt * (k1 + k2)

            y = jax.lax.fori_loop(0, n_sub, sub, y)
            return y, y[0]

        return jax.lax.scan(tick, y0, u)

    y0 = jnp.zeros((46, batch), params.dtype)
    u = jnp.ones((n_ticks, 1, batch), params.dtype)
    t, _ = _timed(lambda: run(y0, u), repeats)
    return duration_s * batch / t


_BASELINE_CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import bench_simulator as B
import jax.numpy as jnp
from ehsa_jax.config import load_pair
params = load_pair(dtype=jnp.float32)
for b, d, reps in json.loads(sys.argv[2]):
    print(json.dumps([b, B.rtf(params, b, d, reps)[0]]), flush=True)
"""


def thunk_by_thunk(jobs) -> dict[int, float]:
    """RTF of ``jobs`` ``[(batch, duration_s, repeats)]`` in a child process without the package's
    small-loop hoisting (`ehsa_jax.xla_flags`; ``EHSA_JAX_XLA_DEFAULTS=0``): XLA's own defaults."""
    import re
    import subprocess

    flags = re.sub(r"--xla_backend_extra_options=\S*", "", os.environ.get("XLA_FLAGS", "")).strip()
    env = dict(os.environ, XLA_FLAGS=flags, EHSA_JAX_XLA_DEFAULTS="0")
    out = subprocess.run([sys.executable, "-c", _BASELINE_CHILD, os.path.dirname(os.path.abspath(__file__)),
                          json.dumps(jobs)], env=env, capture_output=True, text=True, check=True)
    return {b: v for b, v in (json.loads(line) for line in out.stdout.splitlines() if line.startswith("["))}


def run(quick: bool = False) -> list[dict]:
    params = load_pair(dtype=jnp.float32)
    dur = 0.5 if quick else 2.0
    reps = 3 if quick else 5
    out = []
    comp_all = []
    # Runs of one or ten pairs take 20-50 ms and scatter by +-30 % from call to call on this
    # virtual machine: 21 repeats for a stable median.
    def repeats(b):
        return 21 if b <= 10 else (reps if b < 1000 else 3)

    for b in (1, 10, 100, 1000):
        d = dur if b < 1000 else dur / 2
        value, comp = rtf(params, b, d, repeats(b))
        comp_all.append(comp)
        name = "rtf_b1" if b == 1 else f"rtf_aggregate_b{b}"
        out.append(_record(name, value, "x real time", batch=b, dtype="float32", solver=sim.SOLVER, dt_s=sim.DT))
    # The same batches with XLA's default loop handling, for the ratio of the hoisting.
    jobs = [(b, dur if b < 1000 else dur / 2, repeats(b)) for b in (1, 10, 1000)]
    for b, base in thunk_by_thunk(jobs).items():
        name = "rtf_b1" if b == 1 else f"rtf_aggregate_b{b}"
        ours = next(r["value"] for r in out if r["metric"] == name)
        out.append(_record(name, ours, "x real time", batch=b, baseline="thunk_by_thunk (XLA default loop handling)",
                           baseline_value=base, ratio=ours / base))
    value, _ = rtf(params, 1000, dur / 2, 3, record=False)
    out.append(_record("rtf_aggregate_b1000_streaming", value, "x real time", batch=1000,
                       note="record=False: final state only, as when features stream through an accumulator"))
    if len(jax.devices()) >= 2:
        value, comp = rtf(params, 2000, dur / 2, 3, sharded=True)
        out.append(_record("rtf_aggregate_2cores", value, "x real time", batch=2000, devices=len(jax.devices())))
        value, comp = rtf(params, 2000, dur / 2, 3, sharded=True, record=False)
        out.append(_record("rtf_aggregate_2cores_streaming", value, "x real time", batch=2000, devices=len(jax.devices())))
    # The exponential-Heun scheme at twice the step (half the field evaluations per tick).
    value, _ = rtf(params, 1, dur, reps, solver="etd_heun", dt=2e-4)
    out.append(_record("rtf_b1_etd_heun_2e-4", value, "x real time", batch=1, solver="etd_heun", dt_s=2e-4))
    value, _ = rtf(params, 1000, dur / 2, 3, solver="etd_heun", dt=2e-4)
    out.append(_record("rtf_aggregate_b1000_etd_heun_2e-4", value, "x real time", batch=1000, solver="etd_heun",
                       dt_s=2e-4))
    if len(jax.devices()) >= 2:
        value, _ = rtf(params, 2000, dur / 2, 3, sharded=True, solver="etd_heun", dt=2e-4)
        out.append(_record("rtf_aggregate_2cores_etd_heun_2e-4", value, "x real time", batch=2000,
                           devices=len(jax.devices()), solver="etd_heun", dt_s=2e-4))
    out.append(_record("compile_s", max(comp_all), "s", note="largest compile time over the batch sizes"))
    out.append(_record("ceiling_rtf_aggregate_b1000", ceiling(params, 1000, dur / 2, 3), "x real time",
                       note="bare Heun loop, same state size, ticks and layout"))
    out.append(_record("peak_rss_mb", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, "MB"))
    try:
        sys.path.insert(0, os.path.dirname(__file__))
        import baselines_numpy

        ours = next(r["value"] for r in out if r["metric"] == "rtf_b1")
        for rec in baselines_numpy.run(quick=quick):
            if rec.get("metric") == "rtf_b1" and "baseline" in rec:
                out.append(_record("rtf_b1", ours, "x real time", baseline=rec["baseline"],
                                   baseline_value=rec["value"], ratio=ours / rec["value"]))
            else:
                out.append(rec)
    except ImportError as err:  # pragma: no cover - the baselines are an experiment file
        out.append(_record("baselines_missing", float("nan"), "-", note=str(err)))
    return out


if __name__ == "__main__":
    for rec in run(quick="--quick" in sys.argv):
        print(json.dumps(rec))
