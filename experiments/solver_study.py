"""Solver study: the default fixed step against a tight reference, and the speed of each scheme.

For each scheme of `ehsa_jax.simulate` (Heun and RK4 hand-driven, Heun through one diffrax
``diffeqsolve`` per tick) at dt = 1e-4 s, Heun at 2e-4 s and 5e-5 s, and the exponential
``"etd_heun"`` at 1e-4, 2e-4 and 2.5e-4 s:
the largest rod-position error against the reference (RK4 at dt / 100 = 1e-6 s) over the
closed-loop validation responses (1 mm and 20 mm steps, 2 Hz sines of 2 mm and 30 mm),
relative to the command amplitude, and the wall time per simulated second of one pair. Then the
case that limits the step with the first stage on its nozzle stop: a 20 mm step with the jet pipe
offset by 20 µm (the jet-pipe fault near its failure size), whose peak jet deflection rests on the
30.5 µm stop (stop mode ≈ −1950 ± 11100i 1/s): ``stop_error_rel`` (rod, same norm),
``stop_peak_jet_rel`` (peak jet deflection over the reference's) and ``stop_failed``.
Writes ``out/solver_study/solver_study.json`` and a figure of the error traces; prints JSON lines
and a table.

    python experiments/solver_study.py [--quick]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import diffrax
import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ehsa_jax import simulate as sim  # noqa: E402
from ehsa_jax import validate as V  # noqa: E402
from ehsa_jax.config import load_pair  # noqa: E402


def speed(params, solver, dt, seconds=1.0, repeats=3):
    """Median wall seconds per simulated second (one pair, float64, 2 Hz sine), compile apart."""
    from ehsa_jax import responses as R

    cmd, _ = R.sine_command(params, 2e-3, duration_s=seconds)
    inp = R.command_inputs(params, cmd)
    key = jax.random.key(0)
    jax.block_until_ready(sim.simulate(params, inp, key, solver=solver, dt=dt).final_state)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(sim.simulate(params, inp, key, solver=solver, dt=dt).final_state)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) / seconds


def stop_case(params, key, solver, dt):
    """Rod position and peak jet deflection of a 20 mm step with a 20 µm jet-pipe offset (noise-free)."""
    import equinox as eqx
    import jax.numpy as jnp

    from ehsa_jax import responses as R

    p = eqx.tree_at(lambda q: q.actuators.first_stage.x_j0, params, jnp.full((2,), 20e-6, params.dtype))
    cmd, _ = R.step_command(p, 20e-3, duration_s=0.6)
    res = sim.simulate(p, R.command_inputs(p, cmd), key, solver=solver, dt=dt, noise=False)
    return np.asarray(res.virtual["y_rod"])[:, 0], float(np.max(np.abs(np.asarray(res.virtual["x_jet"])[:, 0]))), bool(res.failed)


def _name(solver) -> str:
    return solver if isinstance(solver, str) else f"diffrax.{type(solver).__name__}"


def main(quick: bool = False):
    params = load_pair()
    key = jax.random.key(7)
    ref = V.closed_loop(params, key, solver="reference")
    stop_ref = stop_case(params, key, "reference", sim.DT)
    # diffrax Heun through one diffeqsolve per tick: the same scheme as "heun", the library's driver.
    cases = [("heun", 1e-4), ("rk4", 1e-4), (diffrax.Heun(), 1e-4), ("heun", 5e-5), ("etd_heun", 2e-4),
             ("etd_heun", 1e-4)]
    if not quick:
        cases += [("heun", 2e-4), ("etd_heun", 2.5e-4), (diffrax.Tsit5(), 1e-4)]
    rows = []
    traces = {}
    for solver, dt in cases:
        try:
            res = V.closed_loop(params, key, solver=solver, dt=dt)
        except ValueError as err:
            rows.append(dict(solver=_name(solver), dt_s=dt, error=str(err)))
            continue
        errs = {k: float(np.max(np.abs(res[k]["y"] - ref[k]["y"]))) / res[k]["amp"] for k in res}
        failed = any(res[k]["failed"] for k in res)
        wall = speed(params, solver, dt, seconds=0.5 if quick else 1.0)
        y_stop, jet_stop, stop_failed = stop_case(params, key, solver, dt)
        rows.append(dict(solver=_name(solver), dt_s=dt, fixed_step_error_rel=max(errs.values()), by_response=errs,
                         wall_s_per_sim_s=wall, rtf_b1_float64=1.0 / wall, failed=failed,
                         stop_error_rel=float(np.max(np.abs(y_stop - stop_ref[0]))) / 20e-3,
                         stop_peak_jet_rel=jet_stop / stop_ref[1], stop_failed=stop_failed))
        traces[f"{_name(solver)} dt={dt:g}"] = {k: res[k]["y"] - ref[k]["y"] for k in res}
    out = Path("out/solver_study")
    out.mkdir(parents=True, exist_ok=True)
    (out / "solver_study.json").write_text(json.dumps(rows, indent=2))
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    t = ref["step_small"]["t"]
    for ax, name in zip(axes.ravel(), ref):
        for label, tr in traces.items():
            ax.plot(t, tr[name] / ref[name]["amp"] * 100, label=label, lw=0.8)
        ax.set(title=name, ylabel="error [% of amplitude]")
        ax.grid(alpha=0.3)
    axes[1, 0].set_xlabel("time [s]")
    axes[1, 1].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "solver_study.png", dpi=110)
    for r in rows:
        print(json.dumps(r))
    print(f"\n{'solver':<14}{'dt [s]':>9}{'max err [%]':>13}{'RTF b1 f64':>12}{'stop err [%]':>14}{'stop jet':>10}")
    for r in rows:
        if "error" in r:
            print(f"{r['solver']:<14}{r['dt_s']:>9.0e}  {r['error']}")
        else:
            print(f"{r['solver']:<14}{r['dt_s']:>9.0e}{100 * r['fixed_step_error_rel']:>13.4f}{r['rtf_b1_float64']:>12.1f}"
                  f"{100 * r['stop_error_rel']:>14.3g}{r['stop_peak_jet_rel']:>10.3g}{'  FAILED' if r['stop_failed'] else ''}")
    return rows


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
