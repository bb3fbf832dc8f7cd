"""Benchmark: particle-steps per second of the SIR particle filter plus long-term RUL prediction.

One *particle-step* is one particle moved (and, when filtering, weighted and possibly resampled)
by one time step. Each case filters ``T_FILTER`` measurements of U units with N particles each
(3-dimensional augmented state: indicator x and the exponential model's a, b; systematic
resampling when ESS < N/2; Gaussian noise) and then predicts ``T_PREDICT`` steps ahead to a hard
failure threshold with the parameters frozen (``ExpressionDegradation.with_frozen_params``), so a
case is ``U · N · (T_FILTER + T_PREDICT)`` particle-steps. float32, threefry keys.

The JAX side is the library code (``run_filter`` + ``predict_rul``), vmapped over units and, when
more than one device is visible and U divides evenly, sharded over the units axis with
``jax.shard_map`` on a 1-D ``Mesh``. Run standalone, the script asks XLA for 2 host devices
(``--xla_force_host_platform_device_count=2``) before importing jax; imported from
``experiments/benchmark.py``, it uses whatever devices the caller configured.

The baseline is the same filter in vectorised NumPy (``numpy_filter_predict`` below: same model,
same resampling rule, same prediction), batched over units and particles, float32, NumPy's
``Generator.standard_normal`` (ziggurat). Run time excludes compilation, which is its own metric
(``compile_s``); every figure is the median of ``repeats`` runs.

At the best case (the fastest N, U) the run also reports the NumPy filter's rate in the same run
and the ratio (``particle_steps_per_s``), and filtering and prediction on their own
(``filter_particle_steps_per_s``, ``predict_particle_steps_per_s``, each against the same part
of the NumPy filter, and ``*_ns_per_particle_step_per_device``, the cost of one particle-step
on one device).

Every JSON line carries the 1/5/15-minute load average at the time of its measurement and the
configuration (devices, units per chunk, dtype, PRNG, noise block, step counts), so a figure from a busy
machine is recognisable as such.

Usage: ``python experiments/bench_particle_filter.py [--quick]``.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # must precede the jax import
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    from ehsa_jax.xla_flags import with_device_count  # imports no JAX

    os.environ["XLA_FLAGS"] = with_device_count(os.environ.get("XLA_FLAGS", ""), 2)

import json
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from ehsa_jax import prognosis as PG

SECTION = "particle_filter"
T_FILTER = 20
T_PREDICT = 60
DT = 1.0
THRESHOLD = 1.0
# units are vmapped in chunks of about this many particles (lax.map over chunks), so that one
# chunk's working set (~20 live arrays of 4 bytes per particle) stays in the 2 MiB L2 cache
CHUNK_PARTICLES = 16_384

# model: x' = x + a e^{b t}(e^{b dt} - 1) + sx sqrt(dt) e ; (a, b) random walk ; y = x + sy v
PRIOR = dict(x0_mean=0.1, x0_std=0.02, theta_mean=[0.1, 0.02], theta_std=[0.02, 0.003])
SIGMA_X, SIGMA_A, SIGMA_B, SIGMA_Y = 0.004, 2e-4, 2e-5, 0.03


def make_model(dtype=jnp.float32):
    return PG.ExpressionDegradation(
        PG.exponential_trend, **PRIOR, sigma_x=SIGMA_X, sigma_theta=[SIGMA_A, SIGMA_B], sigma_y=SIGMA_Y, dtype=dtype
    )


def synthetic_measurements(n_units: int, seed: int = 0):
    """Noisy exponential degradation of ``n_units`` units at t = 0, 1, ..., T_FILTER - 1 [h]."""
    rng = np.random.default_rng(seed)
    a = PRIOR["theta_mean"][0] + PRIOR["theta_std"][0] * rng.standard_normal(n_units)
    b = PRIOR["theta_mean"][1] + PRIOR["theta_std"][1] * rng.standard_normal(n_units)
    t = np.arange(T_FILTER, dtype=np.float64) * DT
    x = PRIOR["x0_mean"] + a[:, None] * (np.exp(b[:, None] * t[None, :]) - 1.0)
    y = x + SIGMA_Y * rng.standard_normal(x.shape)
    return t.astype(np.float32), y.astype(np.float32)


# ------------------------------------------------------------------------------------------
# JAX (the library)
# ------------------------------------------------------------------------------------------


def make_jax_runner(n_particles: int, n_units: int, chunk_particles: int = CHUNK_PARTICLES, part: str = "both",
                    noise_block=0):
    """A compiled function of the units' inputs, its arguments, its compile time [s], devices and units per chunk.

    ``part``: ``"both"`` (key_data (U, 2), ys (U, T)) -> mean RUL (U,) (filter then predict);
    ``"filter"``: the same arguments -> the final filter states; ``"predict"``: (key_data, the
    final filter states) -> mean RUL, so prediction is timed on its own. ``noise_block``: the
    filter's bulk process-noise block (``SIRParticleFilter.noise_block``).
    """
    model = make_model(jnp.float32)
    pred_model = model.with_frozen_params()
    pf = PG.SIRParticleFilter(model, n_particles, resampling="systematic", ess_threshold=0.5, noise_block=noise_block)
    hz = PG.HazardZone(THRESHOLD, THRESHOLD, dtype=jnp.float32)
    times, _ = synthetic_measurements(1)
    times = jnp.asarray(times)

    def keys_of(kd):
        return jax.random.split(jax.random.wrap_key_data(kd))

    def filt(kd, y):
        return PG.run_filter(pf, keys_of(kd)[0], times, y).state

    def pred(kd, state):
        return PG.predict_rul(pred_model, keys_of(kd)[1], state, hz, dt=DT, n_steps=T_PREDICT).mean

    one_unit = {"both": lambda kd, y: pred(kd, filt(kd, y)), "filter": filt, "predict": pred}[part]

    devices = jax.devices()
    n_dev = len(devices)
    local_units = n_units // n_dev if (n_dev > 1 and n_units % n_dev == 0) else n_units
    chunk = max(1, min(local_units, chunk_particles // n_particles))

    def batched(kd, y):
        if chunk == 1:  # a plain scan over units keeps lax.cond a branch: resampling only when needed
            return jax.lax.map(lambda a: one_unit(*a), (kd, y))
        return jax.lax.map(lambda a: one_unit(*a), (kd, y), batch_size=chunk)

    if n_dev > 1 and n_units % n_dev == 0:
        mesh = Mesh(np.asarray(devices), ("u",))
        spec = PartitionSpec("u")
        fn = jax.jit(jax.shard_map(batched, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False))
        sharding = jax.sharding.NamedSharding(mesh, spec)
    else:
        fn = jax.jit(batched)
        sharding = None
        n_dev = 1
    kd = jax.random.key_data(jax.random.split(jax.random.key(0), n_units))
    _, ys = synthetic_measurements(n_units)
    second = jnp.asarray(ys)
    if part == "predict":  # the filter's final states are the input
        f_compiled, f_args = make_jax_runner(n_particles, n_units, chunk_particles, "filter", noise_block)[:2]
        second = jax.block_until_ready(f_compiled(*f_args))
    if sharding is not None:
        kd = jax.device_put(kd, sharding)
        second = jax.device_put(second, sharding)
    t0 = time.perf_counter()
    compiled = fn.lower(kd, second).compile()
    compile_s = time.perf_counter() - t0
    return compiled, (kd, second), compile_s, n_dev, chunk


# ------------------------------------------------------------------------------------------
# NumPy baseline: the same filter, vectorised over units and particles
# ------------------------------------------------------------------------------------------


def numpy_filter_predict(rng: np.random.Generator, ys: np.ndarray, times: np.ndarray, n: int) -> np.ndarray:
    """SIR filter + frozen-parameter prediction in NumPy, float32; returns the mean RUL per unit (U,)."""
    return numpy_predict(rng, *numpy_filter(rng, ys, times, n))


def numpy_filter(rng: np.random.Generator, ys: np.ndarray, times: np.ndarray, n: int):
    """The SIR filter in NumPy, float32: particles ``(U, n, 3)``, log-weights ``(U, n)`` and the last time."""
    f32 = np.float32
    u_n = ys.shape[0]
    mean = np.array([PRIOR["x0_mean"], *PRIOR["theta_mean"]], f32)
    std = np.array([PRIOR["x0_std"], *PRIOR["theta_std"]], f32)
    z = mean + std * rng.standard_normal((u_n, n, 3), dtype=f32)
    lw = np.full((u_n, n), -np.log(f32(n)), f32)
    sig = np.array([SIGMA_X, SIGMA_A, SIGMA_B], f32)
    t_prev = f32(times[0])
    offsets = (np.arange(u_n) * n)[:, None]
    for k in range(times.shape[0]):
        t = f32(times[k])
        dt = f32(t - t_prev)
        a, b = z[..., 1], z[..., 2]
        dx = a * np.exp(b * (t_prev + dt)) - a * np.exp(b * t_prev)
        e = rng.standard_normal((u_n, n, 3), dtype=f32)
        z = z + np.sqrt(dt) * sig * e
        z[..., 0] += dx
        y = ys[:, k][:, None]
        ll = -0.5 * ((y - z[..., 0]) / f32(SIGMA_Y)) ** 2 - np.log(f32(SIGMA_Y)) - f32(0.5 * np.log(2 * np.pi))
        j = lw + ll
        m = j.max(axis=1, keepdims=True)
        lse = m + np.log(np.exp(j - m).sum(axis=1, keepdims=True))
        lw = j - lse
        w = np.exp(lw)
        ess = 1.0 / np.sum(w * w, axis=1)
        res = ess < 0.5 * n
        if res.any():
            cdf = np.cumsum(w[res], axis=1)
            cdf /= cdf[:, -1:]
            cdf[:, -1] = 1.0
            r = int(res.sum())
            u = (np.arange(n, dtype=f32)[None, :] + rng.random((r, 1), dtype=f32)) / f32(n)
            off = offsets[:r]
            idx = np.searchsorted((cdf + np.arange(r)[:, None] * 2.0).ravel(), (u + np.arange(r)[:, None] * 2.0).ravel(), side="right")
            idx = np.minimum(idx - off.ravel().repeat(n), n - 1).reshape(r, n)
            z[res] = np.take_along_axis(z[res], idx[..., None], axis=1)
            lw[res] = -np.log(f32(n))
        t_prev = t
    return z, lw, t_prev


def numpy_predict(rng: np.random.Generator, z: np.ndarray, lw: np.ndarray, t_prev) -> np.ndarray:
    """Frozen-parameter prediction in NumPy, float32, from the filter's particles; the mean RUL per unit (U,)."""
    f32 = np.float32
    u_n, n = lw.shape
    # prediction with frozen parameters: only x moves
    w = np.exp(lw)
    w /= w.sum(axis=1, keepdims=True)
    x, a, b = z[..., 0].copy(), z[..., 1], z[..., 2]
    run = x.copy()
    rul = np.where(run >= THRESHOLD, f32(0), f32(np.inf))
    t = t_prev
    for k in range(T_PREDICT):
        x += a * np.exp(b * (t + f32(DT))) - a * np.exp(b * t) + f32(SIGMA_X * np.sqrt(DT)) * rng.standard_normal((u_n, n), dtype=f32)
        np.maximum(run, x, out=run)
        rul = np.where(np.isinf(rul) & (run >= THRESHOLD), f32((k + 1) * DT), rul)
        t = f32(t + DT)
    rul = np.minimum(rul, f32(T_PREDICT * DT))
    return np.sum(w * rul, axis=1)


# ------------------------------------------------------------------------------------------
# driver
# ------------------------------------------------------------------------------------------


def _median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def _context(**case) -> dict:
    """Machine load and configuration, attached to every record (figures depend on both)."""
    load1, load5, load15 = os.getloadavg()
    return dict(
        loadavg=[round(load1, 2), round(load5, 2), round(load15, 2)],
        cpu_count=os.cpu_count(),
        jax=jax.__version__,
        backend=jax.default_backend(),
        n_devices=len(jax.devices()),
        dtype="float32",
        prng="threefry2x32",
        t_filter=T_FILTER,
        t_predict=T_PREDICT,
        resampling="systematic",
        ess_threshold=0.5,
        noise_block=0,
        **case,
    )


def run(quick: bool = False) -> list[dict]:
    """Measure every case; returns benchmark records (see the module docstring), each with
    its load average and configuration (:func:`_context`)."""
    ns = (1_000, 10_000) if quick else (1_000, 10_000, 100_000)
    us = (1, 12) if quick else (1, 12, 100)
    repeats = 3 if quick else 5
    steps = T_FILTER + T_PREDICT
    records, rates = [], {}
    for n in ns:
        for u in us:
            compiled, args, compile_s, n_dev, chunk = make_jax_runner(n, u)
            jax.block_until_ready(compiled(*args))  # warm-up
            sec = _median_time(lambda: jax.block_until_ready(compiled(*args)), repeats)
            rate = u * n * steps / sec
            rates[(n, u)] = rate
            ctx = _context(n_particles=n, n_units=u, devices=n_dev, units_per_chunk=chunk, repeats=repeats)
            records.append(dict(section=SECTION, metric=f"particle_steps_per_s_n{n}_u{u}", value=rate, unit="particle-steps/s", **ctx))
            records.append(dict(section=SECTION, metric=f"compile_s_n{n}_u{u}", value=compile_s, unit="s", **ctx))
    (n_best, u_best), best = max(rates.items(), key=lambda kv: kv[1])
    best_ctx = next({k: v for k, v in r.items() if k not in ("section", "metric", "value", "unit")}
                    for r in records if r["metric"] == f"particle_steps_per_s_n{n_best}_u{u_best}")
    # NumPy baseline at the best case's size, same algorithm and step mix, in the same run
    times, ys = synthetic_measurements(u_best)
    rng = np.random.default_rng(0)
    np_repeats = max(1, repeats - 2)
    numpy_filter_predict(rng, ys, times, n_best)  # warm-up (allocations)
    np_sec = _median_time(lambda: numpy_filter_predict(rng, ys, times, n_best), np_repeats)
    np_rate = u_best * n_best * steps / np_sec
    np_ctx = dict(best_ctx, loadavg=_context()["loadavg"])
    records.append(dict(section=SECTION, metric="particle_steps_per_s", value=best, unit="particle-steps/s",
                        baseline=f"numpy (vectorised, same filter) n{n_best}_u{u_best}", baseline_value=np_rate, ratio=best / np_rate,
                        case=f"n{n_best}_u{u_best}", **np_ctx))
    compile_best = next(r["value"] for r in records if r["metric"] == f"compile_s_n{n_best}_u{u_best}")
    records.append(dict(section=SECTION, metric="compile_s", value=compile_best, unit="s", case=f"n{n_best}_u{u_best}", **np_ctx))
    # filtering and prediction on their own at the best case, JAX and NumPy in the same run
    state_np = numpy_filter(rng, ys, times, n_best)
    parts = {
        "filter": (T_FILTER, lambda: numpy_filter(rng, ys, times, n_best)),
        "predict": (T_PREDICT, lambda: numpy_predict(rng, *state_np)),
    }
    for part, (n_steps, np_fn) in parts.items():
        compiled, args, compile_s, n_dev, chunk = make_jax_runner(n_best, u_best, part=part)
        jax.block_until_ready(compiled(*args))
        sec = _median_time(lambda: jax.block_until_ready(compiled(*args)), repeats)
        rate = u_best * n_best * n_steps / sec
        np_fn()
        np_part = u_best * n_best * n_steps / _median_time(np_fn, np_repeats)
        ctx = _context(n_particles=n_best, n_units=u_best, devices=n_dev, units_per_chunk=chunk, repeats=repeats,
                       part=part, steps=n_steps)
        records.append(dict(section=SECTION, metric=f"{part}_particle_steps_per_s", value=rate, unit="particle-steps/s",
                            baseline=f"numpy {part} n{n_best}_u{u_best}", baseline_value=np_part, ratio=rate / np_part,
                            case=f"n{n_best}_u{u_best}", **ctx))
        records.append(dict(section=SECTION, metric=f"{part}_ns_per_particle_step_per_device", value=sec * n_dev / (u_best * n_best * n_steps) * 1e9,
                            unit="ns", case=f"n{n_best}_u{u_best}", **ctx))
    return records


def _table(records: list[dict]) -> str:
    lines = [f"{'metric':<36} {'value':>14} {'unit':<18} {'baseline':>14} {'ratio':>8}"]
    for r in records:
        bv = f"{r['baseline_value']:.3e}" if "baseline_value" in r else ""
        ra = f"{r['ratio']:.2f}" if "ratio" in r else ""
        lines.append(f"{r['metric']:<36} {r['value']:>14.4g} {r['unit']:<18} {bv:>14} {ra:>8}")
    return "\n".join(lines)


if __name__ == "__main__":
    recs = run(quick="--quick" in sys.argv)
    for r in recs:
        print(json.dumps(r))
    print(_table(recs))
