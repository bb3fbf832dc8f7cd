"""Micro-benchmark of the pair's vector field on the engine layout (N_STATES, B).

For B = 1, 100, 1000 systems (float32 as the simulator benchmark, or ``--f64``):

- ``field_ns``: ns of CPU time per system-evaluation of the field alone (explicit Euler steps of
  1e-9 s in a ``fori_loop``, so that each evaluation depends on the last);
- ``tick_ns``: ns per system-evaluation inside whole 1 kHz ticks (10 Heun substeps = 20
  evaluations per tick, ticks in a ``scan``), as the engine runs them;
- ``fusions_field``: XLA fusions of one compiled evaluation; ``fusions_tick_loop_body`` and
  ``fusions_tick_entry``: those of the compiled ticks that run in the substep loop and those that
  XLA hoisted out of the loops (everything that depends on parameters and held inputs only).

Parameters and drive are arguments of the compiled functions, not constants of the trace.
``--breakdown``: the cost of each expensive subsystem at the largest batch (see `breakdown`).
``--ops``: the field's arithmetic, counted on its jaxpr (see `op_counts`): the elementwise
operations on batch-sized arrays per evaluation, by primitive and by the model function that
issues them, and the element-operations per system they make.
The state is the rest state moved by realistic amounts (positions, pressures, velocities) and
the drive a loaded, moving operating point, so that no branch of the smooth functions is
favoured. Figures are the median of ``--repeats`` runs of the CPU time of this process; pin it
to one core (``taskset -c 0 python experiments/bench_vector_field.py``) for indicative figures.
Prints JSON lines.

``--eigen``: the eigenvalues of the Jacobian of the field (float64, ``jax.jacfwd``) at rest, at
mid stroke under load while the rod moves, and with the rod held under load, each labelled by the
state of largest participation factor, with |λ| dt of Heun at 1e-4 s and 2e-4 s (Heun is stable
on the negative real axis for |λ| dt ≤ 2 and loses accuracy well before).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ehsa_jax.config import load_pair
from ehsa_jax.model import pair
from ehsa_jax.model.pair import ACT

SPREAD = {
    ACT.I1: 8e-3, ACT.I2: 8e-3, ACT.IE: 8e-3, ACT.TH: 1.5e-3, ACT.OM: 5.0, ACT.XV: 0.8e-3,
    ACT.XM: 1e-3, ACT.VM: 0.05, ACT.XS: 0.1e-3, ACT.IS: 0.3, ACT.YB: 2e-5, ACT.VB: 2e-3,
    ACT.YR: 0.03, ACT.VR: 0.08, ACT.Z: 1e-5, ACT.L1: 0.03, ACT.L2: 0.08, ACT.LV: 1e-3, ACT.DP: 2e7,
}


def operating_points(params, batch: int, seed: int = 0):
    """``(y (N_STATES, B), drive (engine layout), params_e)``: perturbed states, one loaded drive."""
    dtype = params.dtype
    rng = np.random.default_rng(seed)
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    drive1 = pair.make_drive(params.fluid, f([3e-3, 0.0]), f([0.0, 0.0]), f([1.0, 0.0]), f(1e7), f(1e-3),
                             f(5e3), f(35e6), f(0.6e6), f(313.15), f(5.0))
    y0 = np.asarray(pair.rest_state(params, drive1), np.float64)
    ys = np.repeat(y0[:, None], batch, axis=1)
    for k, s in SPREAD.items():
        ys[2 * k: 2 * k + 2] += rng.uniform(-s, s, (2, batch))
    for k in (ACT.P1, ACT.P2):
        ys[2 * k: 2 * k + 2] = rng.uniform(2e6, 33e6, (2, batch))
    ys[pair.YF] = ys[2 * ACT.YR] + rng.uniform(-2e-4, 2e-4, batch)
    ys[pair.VF] = rng.uniform(-0.08, 0.08, batch)
    drive_e = pair.Drive(*[jnp.broadcast_to(a.reshape(-1, 1), (a.size, batch)) for a in drive1])
    return jnp.asarray(ys, dtype), drive_e, engine_params(params)


def engine_params(params):
    """Parameters shared by the batch in the batch-last layout: actuator leaves (2, ...) -> (2, 1, ...)."""
    return eqx.tree_at(lambda p: p.actuators, params, jax.tree.map(lambda a: a[:, None], params.actuators))


def _cpu_median(fn, repeats: int) -> float:
    jax.block_until_ready(fn())
    ts = []
    for _ in range(repeats):
        c0 = time.process_time()
        jax.block_until_ready(fn())
        ts.append(time.process_time() - c0)
    return float(np.median(ts))


def _fusions(compiled_text: str) -> int:
    """Fusion instructions in a compiled module (every computation, loop bodies included)."""
    return len(re.findall(r"=\s*\S+\s+fusion\(", compiled_text))


def _fusions_by_computation(compiled_text: str) -> dict:
    """Fusion instructions per computation of a compiled module (``ENTRY`` and loop bodies)."""
    out = {}
    for comp in re.split(r"\n(?=\S)", compiled_text):
        n = _fusions(comp)
        if n:
            name = "ENTRY" if comp.startswith("ENTRY") else comp.split(" ")[0].lstrip("%")
            out[name] = n
    return out


def _field_fn():
    return lambda yy, p, d: pair.vector_field(0.0, yy, (p, d))


def bench(params, batch: int, repeats: int, n_field: int = 200, n_ticks: int = 20):
    """ns per system-evaluation of the field alone and inside Heun ticks; fusion counts."""
    y, drive, pe = operating_points(params, batch)
    dt = 1e-4
    n_sub = 10
    g = _field_fn()

    # Parameters and drive are arguments, not constants of the trace: XLA must not fold them.
    @jax.jit
    def field_loop(y, pe, drive):
        return jax.lax.fori_loop(0, n_field, lambda _, yy: yy + 1e-9 * g(yy, pe, drive), y)

    def ticks(y, pe, drive):
        def tick(y, _):
            def sub(_, yy):
                k1 = g(yy, pe, drive)
                k2 = g(yy + dt * k1, pe, drive)
                return yy + (0.5 * dt) * (k1 + k2)

            return jax.lax.fori_loop(0, n_sub, sub, y), None

        return jax.lax.scan(tick, y, None, length=n_ticks)[0]

    ticks_jit = jax.jit(ticks)
    out = {}
    t = _cpu_median(lambda: field_loop(y, pe, drive), repeats)
    out["field_ns"] = t / (n_field * batch) * 1e9
    t = _cpu_median(lambda: ticks_jit(y, pe, drive), repeats)
    out["tick_ns"] = t / (n_ticks * 2 * n_sub * batch) * 1e9
    out["fusions_field"] = _fusions(jax.jit(g).lower(y, pe, drive).compile().as_text())
    # Where the fusions of a tick run: the substep loop body, or hoisted out of the loops (ENTRY)
    # because they depend on parameters and held inputs only (XLA's loop-invariant code motion).
    per = _fusions_by_computation(ticks_jit.lower(y, pe, drive).compile().as_text())
    body = max((v for k, v in per.items() if k != "ENTRY"), default=0)
    out["fusions_tick_loop_body"] = body
    out["fusions_tick_entry"] = per.get("ENTRY", 0)
    return out


def breakdown(params, batch: int, repeats: int, n_field: int = 200):
    """ns per system-evaluation of the field with one subsystem at a time replaced by a cheap stand-in.

    The difference to the full field is that subsystem's cost (a development measurement: the
    stand-ins are not physics). Restores the model functions afterwards.
    """
    from ehsa_jax.model import hydraulics as hyd
    from ehsa_jax.model import mechanics as mech
    from ehsa_jax.model import servovalve as sv
    from ehsa_jax.model import torque_motor as tmo

    stand_ins = {
        "metering_flows": (hyd, lambda mt, hy, x_v, p1, p2, p_s, p_r, ma, rho, nu: (x_v * p1, x_v * p2, p1 - p2)),
        "blocked_receiver_pressures": (sv, lambda jet, x_j, p_s, p_c: (x_j * p_s, x_j * p_c)),
        "torque": (tmo, lambda tm, th, at, temp: th * at),
        "bulk_modulus": (hyd, lambda fl, p, temp: p * temp),
        "seal_friction": (mech, lambda se, z, v, fc: (z * fc + v, v - z)),
    }
    y, drive, pe = operating_points(params, batch)

    def time_field():
        g = _field_fn()
        loop = jax.jit(lambda y, p, d: jax.lax.fori_loop(0, n_field, lambda _, yy: yy + 1e-9 * g(yy, p, d), y))
        return _cpu_median(lambda: loop(y, pe, drive), repeats) / (n_field * batch) * 1e9

    out = {"full": time_field()}
    for name, (mod, stub) in stand_ins.items():
        orig = getattr(mod, name)
        setattr(mod, name, stub)
        try:
            out[name] = out["full"] - time_field()
        finally:
            setattr(mod, name, orig)
    return out


_LAYOUT_PRIMITIVES = {"broadcast_in_dim", "reshape", "slice", "concatenate", "squeeze", "convert_element_type",
                      "transpose", "copy"}


def op_counts(params, batch: int = 1000) -> dict:
    """The field's arithmetic per evaluation, from its jaxpr at batch ``batch``.

    Counts the operations whose output holds at least ``batch`` elements (those that run once per
    system; parameter-only arithmetic is excluded), layout operations excluded, nested calls
    (``jnp.where``, ``clip``) walked into. Each is attributed to the innermost user function on
    its traceback (a nested call's operations to the function that made the call).
    ``element_ops_per_system``: the same operations weighted by their output size over ``batch``
    (an operation on both actuators counts 2).
    """
    from jax._src import source_info_util as siu  # the traceback API behind jaxpr pretty-printing

    y, drive, pe = operating_points(params, batch)
    jaxpr = jax.make_jaxpr(_field_fn())(y, pe, drive).jaxpr
    by_prim, by_fn = {}, {}
    elem = 0

    def where(e, outer):
        frame = siu.user_frame(e.source_info.traceback) if e.source_info.traceback else None
        return f"{os.path.basename(frame.file_name)}:{frame.function_name}" if frame else outer

    def walk(jp, outer="?"):
        nonlocal elem
        for e in jp.eqns:
            sub = e.params.get("jaxpr") or e.params.get("call_jaxpr")
            if sub is not None:  # jnp.where, clip, ...: their operations belong to the caller
                walk(getattr(sub, "jaxpr", sub), where(e, outer))
                continue
            size = max((v.aval.size for v in e.outvars), default=0)
            name = e.primitive.name
            if size < batch or name in _LAYOUT_PRIMITIVES:
                continue
            fn = where(e, outer)
            by_prim[name] = by_prim.get(name, 0) + 1
            by_fn[fn] = by_fn.get(fn, 0) + 1
            elem += size // batch

    walk(jaxpr)
    order = lambda d: dict(sorted(d.items(), key=lambda kv: -kv[1]))  # noqa: E731
    return dict(ops_per_evaluation=sum(by_prim.values()), element_ops_per_system=elem,
                by_primitive=order(by_prim), by_function=order(by_fn))


def _participation(jac):
    """Eigenvalues and, for each, the state of largest participation |l_k r_k| (left/right vectors)."""
    lam, right = np.linalg.eig(jac)
    left = np.linalg.inv(right)
    part = np.abs(left.T * right)
    return lam, np.argmax(part, axis=0), part


def _state_names():
    names = {v: k for k, v in vars(ACT).items() if isinstance(v, int) and k != "N"}
    out = [f"{names[k]}[{a}]" for k in range(pair.N_ACT) for a in (0, 1)]
    return out + ["YF", "VF"]


def eigen(top: int = 14):
    """Fastest modes of the field at three operating points (JSON records)."""
    from ehsa_jax import responses as R
    from ehsa_jax import simulate as sim

    jax.config.update("jax_enable_x64", True)
    params = load_pair(dtype=jnp.float64)
    names = _state_names()
    f = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731

    def drive(i_cmd, k_load):
        return pair.make_drive(params.fluid, f([i_cmd, 0.0]), f([0.0, 0.0]), f([1.0, 0.0]), f(k_load), f(0.0),
                               f(0.0), f(35e6), f(0.6e6), f(313.15), f(0.0))

    # Mid stroke under load: a 20 mm step against k_L = 1e7 N/m, states saved at every tick.
    k_load = 1.0e7
    cmd, _ = R.step_command(params, 20e-3, duration_s=0.25, t_step=0.01)
    res = sim.simulate(params, R.command_inputs(params, cmd, k_load=k_load), jax.random.key(0), save_state=True)
    states = np.asarray(res.states)
    i_cmd = np.asarray(res.i_cmd)[:, 0]
    v_rel = states[:, 2 * ACT.VR] - states[:, 2 * ACT.VB]
    moving = int(np.argmax(np.abs(v_rel)))
    points = {
        "rest": (pair.rest_state(params, drive(0.0, 0.0)), drive(0.0, 0.0)),
        "moving_under_load": (jnp.asarray(states[moving]), drive(float(i_cmd[moving]), k_load)),
        "held_under_load": (jnp.asarray(states[-1]), drive(float(i_cmd[-1]), k_load)),
    }
    out = []
    for name, (y, d) in points.items():
        jac = np.asarray(jax.jacfwd(lambda yy: pair.vector_field(0.0, yy, (params, d)))(y))
        lam, dom, _ = _participation(jac)
        order = np.argsort(-np.abs(lam))
        seen = set()
        for i in order:
            key = (round(float(abs(lam[i])), 3), names[dom[i]])
            if key in seen:  # the conjugate of a complex pair
                continue
            seen.add(key)
            out.append(dict(section="vector_field_eigen", point=name, re=float(lam[i].real), im=abs(float(lam[i].imag)),
                            abs=float(abs(lam[i])), state=names[dom[i]], abs_dt_1e4=float(abs(lam[i])) * 1e-4,
                            abs_dt_2e4=float(abs(lam[i])) * 2e-4))
            if len(seen) >= top:
                break
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--f64", action="store_true", help="float64 instead of float32")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batches", default="1,100,1000")
    ap.add_argument("--eigen", action="store_true", help="print the fastest modes of the field instead")
    ap.add_argument("--breakdown", action="store_true", help="cost of each subsystem at the largest batch")
    ap.add_argument("--ops", action="store_true", help="print the field's operation counts instead")
    args = ap.parse_args(argv)
    if args.eigen:
        for rec in eigen():
            print(json.dumps(rec), flush=True)
        return
    if args.f64:
        jax.config.update("jax_enable_x64", True)
    params = load_pair(dtype=jnp.float64 if args.f64 else jnp.float32)
    if args.ops:
        print(json.dumps(dict(section="vector_field_ops", **op_counts(params))), flush=True)
        return
    for b in (int(s) for s in args.batches.split(",")):
        rec = dict(section="vector_field", batch=b, dtype="float64" if args.f64 else "float32",
                   affinity=sorted(os.sched_getaffinity(0)), **bench(params, b, args.repeats))
        print(json.dumps(rec), flush=True)
    if args.breakdown:
        ns = breakdown(params, b, args.repeats)
        print(json.dumps(dict(section="vector_field_breakdown", batch=b, unit="ns per system-evaluation", **ns)),
              flush=True)


if __name__ == "__main__":
    main()
