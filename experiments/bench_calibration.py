"""Benchmark: gradient-based calibration (forward-mode Levenberg-Marquardt) against SciPy Nelder-Mead.

    python experiments/bench_calibration.py [--quick]

Same loss (`ehsa_jax.calibration.loss`: robust Huber misfit of the rig's likelihood + prior, the
noise model fixed from an untimed pilot fit), same start (the centre of the tolerance bands), same
rig data (one unit of `ehsa_jax.rig`: all ten parameters on the hand-made tests of 0.6 s; with
``--quick`` three parameters on three tests of 0.2 s).
Both run jit-compiled model code; compile time is measured apart (``compile_s``) and not in
the wall times. ``wall_s``: our time to reach the loss Nelder-Mead ends with, against the
Nelder-Mead run's time (``ratio`` = NM / ours, > 1 = faster); ``final_loss``: our final loss
against Nelder-Mead's (``ratio`` = NM / ours, >= 1 = equal or lower).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def run(quick: bool = False, adjoint: bool = True) -> list[dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from scipy.optimize import minimize

    jax.config.update("jax_enable_x64", True)
    from ehsa_jax import calibration as CAL
    from ehsa_jax import rig as RG

    if quick:
        names = ("actuator[0].metering.cd", "actuator[0].first_stage.k_w", "actuator[0].seals.f_hydro")
        tests = [RG.RIG_TESTS[i] for i in (0, 6, 7)]
        duration, max_fev = 0.2, 400
    else:
        names = RG.DEFAULT_PARAMS
        tests = list(RG.RIG_TESTS)
        duration, max_fev = 0.6, 2000
    key = jax.random.key(7)
    k_unit, k_rig = jax.random.split(key)
    truth = RG.draw_unit(k_unit)
    from ehsa_jax.config import nominal

    unit = RG.apply_values(nominal(jnp.float64), truth)
    rig = RG.simulate_rig(unit, k_rig, duration_s=duration, tests=tests)
    prob = CAL.make_problem(rig, names)
    z0 = np.zeros(len(names))
    # The loss both optimisers minimise: the rig's likelihood with its noise model estimated by an
    # untimed pilot fit (as `fit` does between its passes); then both start from z0.
    t = time.time()
    pilot = CAL.fit(prob, jax.random.key(8), z0=z0[None], lm_iters=4, noise_passes=1)
    compile_pilot = time.time() - t  # compiles the LM step (and runs 4 iterations)
    prob = pilot.problem

    f_jit = jax.jit(lambda z: CAL.loss(prob, z))
    t = time.time()
    f_jit(jnp.asarray(z0)).block_until_ready()
    compile_nm = time.time() - t

    # Nelder-Mead (SciPy), on the jitted loss.
    trace = []
    t0 = time.time()

    def f(z):
        v = float(f_jit(jnp.asarray(z)))
        trace.append((time.time() - t0, v))
        return v

    nm = minimize(f, z0, method="Nelder-Mead", options=dict(maxfev=max_fev, xatol=1e-6, fatol=1e-10, adaptive=True))
    nm_time = time.time() - t0
    nm_loss = float(nm.fun)

    # Ours: Levenberg-Marquardt, one start, same loss (no group rescaling), compile excluded.
    compile_lm = compile_pilot
    stamps = []
    t0 = time.time()
    res = CAL.fit(prob, z0=z0[None], lm_iters=20, tol=1e-10, likelihood="given",
                progress=lambda s: stamps.append((time.time() - t0, float(s.split("loss ")[1].split()[0]))))
    ours_total = time.time() - t0
    reach = [ts for ts, v in stamps if v <= nm_loss * (1 + 1e-9)]
    t_reach = reach[0] if reach else float("nan")
    # Adjoint choice: one forward-mode Jacobian of the residual vector (what LM needs; it also
    # gives the gradient) against one reverse-mode gradient of the loss (per-tick checkpoints).
    zj = jnp.asarray(z0)
    jac_f = jax.jit(lambda z: CAL.jacobian(lambda q: CAL.residuals(prob, q), z)[1])
    grad_r = jax.jit(jax.grad(lambda z: CAL.loss(prob, z, checkpoint=True)))
    timings = dict(jacfwd=float("nan"), grad_rev=float("nan"), loss=float("nan"), jacfwd_compile=float("nan"),
                   grad_rev_compile=float("nan"))
    for name, fn in (("jacfwd", jac_f), ("grad_rev", grad_r), ("loss", f_jit)) if adjoint else ():
        t = time.time()
        jax.block_until_ready(fn(zj))
        timings[name + "_compile"] = time.time() - t
        t = time.time()
        for _ in range(3):
            jax.block_until_ready(fn(zj))
        timings[name] = (time.time() - t) / 3
    base = dict(section="calibration", n_params=len(names), n_tests=len(tests), duration_s=duration,
                quick=quick)
    return [
        dict(base, metric="wall_s", value=t_reach, unit="s", baseline="scipy_nelder_mead", baseline_value=nm_time,
             ratio=nm_time / t_reach if reach else float("nan"),
             note=f"ours: time to reach NM's final loss ({len(stamps)} LM iterations in {ours_total:.2f} s); "
                  f"NM: {nm.nfev} evaluations; load average {os.getloadavg()[0]:.2f}"),
        dict(base, metric="final_loss", value=res.loss, unit="-", baseline="scipy_nelder_mead", baseline_value=nm_loss,
             ratio=nm_loss / res.loss),
        dict(base, metric="compile_s", value=compile_lm, unit="s", baseline="scipy_nelder_mead",
             baseline_value=compile_nm, note="ours: pilot fit (LM step compile + 4 iterations); NM: loss alone"),
        dict(base, metric="jacobian_s", value=timings["jacfwd"], unit="s", baseline="reverse_mode_grad_checkpointed",
             baseline_value=timings["grad_rev"], ratio=timings["grad_rev"] / timings["jacfwd"],
             note=f"forward-mode Jacobian of {prob.n_residuals} residuals x {len(names)} params vs one reverse "
                  f"gradient; loss alone {timings['loss']:.3f} s; compile fwd {timings['jacfwd_compile']:.1f} s, "
                  f"rev {timings['grad_rev_compile']:.1f} s"),
        dict(base, metric="n_evaluations", value=res.n_grad, unit="Jacobians", baseline="scipy_nelder_mead",
             baseline_value=nm.nfev, note="NM: loss evaluations"),
    ]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default=None, help="also write the records to this JSON file")
    p.add_argument("--no-adjoint", action="store_true", help="skip the forward-vs-reverse gradient timing")
    a = p.parse_args(argv)
    recs = run(a.quick, adjoint=not a.no_adjoint)
    for r in recs:
        print(json.dumps(r))
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(recs, indent=2))


if __name__ == "__main__":
    main()
