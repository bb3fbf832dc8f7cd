"""Simulation of the pair: a `lax.scan` over controller ticks, the vector field integrated between them.

This module is the one place where solvers and steps are chosen (`DT`, `SOLVER`).

At tick k the ECU samples the sensors (noise, ADC), runs the PI loop and writes the current it
computed at tick k − 1 (one-sample computation delay); the amplifier holds it while the pair is
integrated to tick k + 1 with ``n_sub = 1 / (rate dt)`` fixed steps. The integration engine
works on a batch of systems in the batch-last layout, ``y`` of shape ``(N_STATES, B)``, with the
vector field written for one pair and mapped with ``jax.vmap(in_axes=-1, out_axes=-1)``: that
layout measured several times faster than the batch-first one (DESIGN.md "Scale").

Solvers (``solver=``):
- ``"heun"`` (default): explicit trapezoid (2 stages), hand-driven fixed step;
- ``"rk4"``: classical Runge-Kutta (4 stages), hand-driven fixed step;
- ``"diffrax_heun"``: the same Heun step taken through ``diffrax.Heun().step``;
- ``"diffeqsolve"``: one ``diffrax.diffeqsolve`` (Heun, constant step) per tick;
- ``"reference"``: RK4 at ``dt / 100`` (1e-6 s at the default), the tight reference of the
  solver study.
``experiments/solver_study.py`` measures their speed and accuracy; the default is the fastest
one that meets the accuracy target.

Failures are data: a non-finite state freezes that system at its last finite state and sets
``failed`` and ``fail_tick`` in the result (``throw=True`` turns this into an error at the boundary).
"""

from __future__ import annotations

from typing import Any, Callable

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, Bool, Float, Int

from .inputs import PairInputs
from .model import controller as ctl
from .model import pair
from .model import sensors as sens
from .params import PairParams

DT = 1.0e-4  # default fixed integration step [s] (paper §5.2)
SOLVER = "heun"  # default integration scheme
SOLVERS = ("heun", "rk4", "diffrax_heun", "diffeqsolve", "reference")

# An accumulator lets callers reduce the recorded signals inside the loop (features of long
# flights) instead of storing them: ``(init, update)`` with ``update(acc, record) -> acc``.
Accumulator = tuple[Any, Callable[[Any, dict], Any]]


class SimResult(eqx.Module):
    """Result of `simulate` (leading axis ``B`` for `simulate_batch`).

    - ``signals``: measured signals at the controller rate, as the ECU reads them (noise + ADC):
      ``lvdt`` [m], ``spool_lvt`` [m], ``dp`` [Pa], ``solenoid_current`` [A], ``solenoid_voltage`` [V],
      ``mode_lvt`` [m],
      each ``(T, 2)``; ``coil_current`` [A] and ``coil_voltage`` [V], ``(T, 2, 2)`` (actuator × lane).
    - ``virtual``: true (noiseless) signals at the ticks (rod and surface positions, pressures,
      spool, jet, forces), ``(T, 2)`` per actuator or ``(T,)`` for the surface.
    - ``i_cmd``: servo current applied by the DAC during each tick, ``(T, 2)`` [A].
    - ``final_state``: pair state after the last tick, ``(N_STATES,)``; ``states``: the state at
      each tick ``(T, N_STATES)`` if requested, else ``None``.
    - ``failed``: whether the state became non-finite; ``fail_tick``: first failing tick (−1 if none).
    - ``controller``: final controller state; ``acc``: the accumulator's final value (or ``None``).
    """

    signals: dict
    virtual: dict
    i_cmd: Float[Array, "T 2"]
    final_state: Float[Array, " N"]
    states: Any
    failed: Bool[Array, ""]
    fail_tick: Int[Array, ""]
    controller: ctl.ControllerState
    acc: Any


def n_substeps(params: PairParams, dt: float) -> int:
    """Number of integration steps per controller tick (static): the fewest whose step is <= ``dt``.

    The step actually taken is the controller period divided by this number (`step_size`), so a
    rate such as 350 Hz works with the default dt = 1e-4 s (29 steps of 9.85e-5 s).
    """
    if not dt > 0:
        raise ValueError(f"dt = {dt} s must be positive")
    return max(1, math.ceil(1.0 / (params.controller.rate_hz * dt) - 1e-9))


def step_size(params: PairParams, dt: float) -> float:
    """The integration step taken for a requested maximum step ``dt`` [s]."""
    return 1.0 / (params.controller.rate_hz * n_substeps(params, dt))


def drive_at(params: PairParams, inp_k: PairInputs, i_cmd) -> pair.Drive:
    """The `Drive` of one tick from one row of `PairInputs` and the applied current [A]."""
    return pair.make_drive(
        params.fluid, i_cmd, inp_k.lane, inp_k.solenoid_on, inp_k.k_load, inp_k.x_load_offset,
        inp_k.f_dist, inp_k.p_supply, inp_k.p_return, inp_k.temp_fluid, inp_k.accel_vib,
    )


def _engine_params(params: PairParams, batched: bool) -> PairParams:
    """Reshape parameter leaves for the batch-last engine (see `ehsa_jax.model.pair`).

    Actuator leaves ``(2, ...)`` become ``(2, 1, ...)`` (shared by the batch) or, batched
    ``(B, 2, ...)``, ``(2, B, ...)``; shared leaves stay scalars or, batched ``(B,)``, become ``(1, B)``.
    """

    def act_leaf(a):
        if batched:
            return jnp.moveaxis(a, 0, 1)
        return a[:, None]

    def shared_leaf(a):
        return a[None, :] if batched else a

    return PairParams(
        actuators=jax.tree.map(act_leaf, params.actuators),
        fluid=jax.tree.map(shared_leaf, params.fluid),
        surface=jax.tree.map(shared_leaf, params.surface),
        sensors=jax.tree.map(shared_leaf, params.sensors),
        controller=jax.tree.map(shared_leaf, params.controller),
    )


def _engine_drive(drive: pair.Drive) -> pair.Drive:
    """Per-system drives ``(B, ...)`` -> engine layout: pair fields ``(2, B)``, shared ``(1, B)``."""
    return pair.Drive(*[a.T if a.ndim == 2 else a[None, :] for a in drive])


def _field(y, params, drive):
    """The pair's vector field on the engine layout ``(N_STATES, B)``."""
    return pair.vector_field(0.0, y, (params, drive))


def _integrate(f, y, params, drive, dt: float, n_sub: int, solver: str):
    """Advance ``y`` (N, B) by ``n_sub`` steps of ``dt`` with inputs held: ``f(y, params, drive)``."""
    if solver == "reference":
        return _integrate(f, y, params, drive, dt / 100.0, n_sub * 100, "rk4")
    if solver == "heun":

        def body(_, y):
            k1 = f(y, params, drive)
            k2 = f(y + dt * k1, params, drive)
            return y + (0.5 * dt) * (k1 + k2)

        return jax.lax.fori_loop(0, n_sub, body, y)
    if solver == "rk4":

        def body(_, y):
            k1 = f(y, params, drive)
            k2 = f(y + (0.5 * dt) * k1, params, drive)
            k3 = f(y + (0.5 * dt) * k2, params, drive)
            k4 = f(y + dt * k3, params, drive)
            return y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

        return jax.lax.fori_loop(0, n_sub, body, y)
    term = diffrax.ODETerm(lambda t, y, args: f(y, *args))
    if solver == "diffrax_heun":
        heun = diffrax.Heun()

        def body(i, y):
            t0 = i * dt
            y1, _, _, _, _ = heun.step(term, t0, t0 + dt, y, (params, drive), None, made_jump=False)
            return y1

        return jax.lax.fori_loop(0, n_sub, body, y)
    if solver == "diffeqsolve":
        sol = diffrax.diffeqsolve(
            term, diffrax.Heun(), 0.0, n_sub * dt, dt, y, args=(params, drive),
            stepsize_controller=diffrax.ConstantStepSize(), saveat=diffrax.SaveAt(t1=True),
            max_steps=n_sub + 1, throw=False,
        )
        return sol.ys[0]
    raise ValueError(f"unknown solver {solver!r}; allowed: {SOLVERS}")


def _params_axis(params: PairParams):
    """0 for params batched over the leading axis (leaf surface.inertia of shape (B,)), else None."""
    return 0 if params.surface.inertia.ndim == 1 else None


@eqx.filter_jit
def _run(params: PairParams, inputs: PairInputs, keys, y0, ctrl0, current, *, dt: float, solver: str,
         save_state: bool, record: bool, acc: Accumulator | None):
    """Core engine: batch of B systems, batch-last state. inputs and keys carry a leading B axis."""
    batch = keys.shape[0]
    p_axis = _params_axis(params)
    n_sub = n_substeps(params, dt)
    dt = step_size(params, dt)
    f = _field
    params_e = _engine_params(params, p_axis == 0)
    dtype = y0.dtype

    def ecu(p, y, inp_k, key, ctrl_state):
        # The ECU samples the LVDT and runs its loop; the DAC applies last tick's current.
        drive0 = drive_at(p, inp_k, ctrl_state.pending)
        raw, virtual = pair.outputs(p, y, drive0)
        meas = sens.sample(key, p.sensors, raw, dtype)
        new_ctrl, applied = ctl.step(p.controller, ctrl_state, inp_k.x_cmd, meas["lvdt"])
        return meas, virtual, new_ctrl, applied

    ecu_b = jax.vmap(ecu, in_axes=(p_axis, -1, 0, 0, 0), out_axes=(0, 0, 0, 0))
    drive_b = jax.vmap(drive_at, in_axes=(p_axis, 0, 0))

    acc_init, acc_update = acc if acc is not None else (None, None)

    def tick(carry, xs):
        y, ctrl_state, failed, fail_tick, acc_val = carry
        inp_k, k, cur_k = xs
        tick_keys = jax.vmap(lambda kk: jr.fold_in(kk, k))(keys)
        meas, virtual, new_ctrl, applied = ecu_b(params, y, inp_k, tick_keys, ctrl_state)
        if cur_k is not None:
            # Open-loop rig test: the rig's current source replaces the ECU's output.
            applied = cur_k
        drive = _engine_drive(drive_b(params, inp_k, applied))
        y_new = _integrate(f, y, params_e, drive, dt, n_sub, solver)
        ok = jnp.all(jnp.isfinite(y_new), axis=0)
        newly = (~ok) & (~failed)
        y_next = jnp.where(ok[None, :], y_new, y)
        failed_next = failed | ~ok
        fail_tick_next = jnp.where(newly, k, fail_tick)
        rec = dict(signals=meas, virtual=virtual, i_cmd=applied)
        if acc_update is not None:
            acc_val = jax.vmap(acc_update)(acc_val, rec)
        out = {}
        if record:
            out.update(rec)
        if save_state:
            out["state"] = jnp.moveaxis(y, -1, 0)
        return (y_next, new_ctrl, failed_next, fail_tick_next, acc_val), out

    n_ticks = inputs.x_cmd.shape[1]
    cur = None if current is None else jnp.moveaxis(current, 1, 0)
    xs = (jax.tree.map(lambda a: jnp.moveaxis(a, 1, 0), inputs), jnp.arange(n_ticks, dtype=jnp.int32), cur)
    failed0 = jnp.zeros((batch,), bool)
    fail0 = jnp.full((batch,), -1, jnp.int32)
    acc0 = None if acc is None else jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)), acc_init)
    (y_end, ctrl_end, failed, fail_tick, acc_end), out = jax.lax.scan(
        tick, (y0, ctrl0, failed0, fail0, acc0), xs
    )
    # Time-major scan outputs -> batch-major.
    out = jax.tree.map(lambda a: jnp.moveaxis(a, 0, 1), out)
    return SimResult(
        signals=out.get("signals", {}),
        virtual=out.get("virtual", {}),
        i_cmd=out.get("i_cmd", jnp.zeros((batch, 0, 2), dtype)),
        final_state=jnp.moveaxis(y_end, -1, 0),
        states=out.get("state"),
        failed=failed,
        fail_tick=fail_tick,
        controller=ctrl_end,
        acc=acc_end,
    )


def _check_inputs(inputs: PairInputs, dtype):
    for name in ("x_cmd", "k_load", "x_load_offset", "f_dist", "p_supply", "p_return", "temp_fluid", "accel_vib"):
        v = getattr(inputs, name)
        if v.dtype != dtype:
            raise ValueError(f"inputs.{name} has dtype {v.dtype}, params have {dtype}: cast with params.astype / jnp.asarray")


def simulate_batch(
    params: PairParams,
    inputs: PairInputs,
    keys,
    *,
    y0=None,
    controller_state: ctl.ControllerState | None = None,
    dt: float = DT,
    solver: str = SOLVER,
    save_state: bool = False,
    record: bool = True,
    acc: Accumulator | None = None,
    current=None,
    throw: bool = False,
) -> SimResult:
    r"""Simulate a batch of B pairs (the fast path for Monte Carlo sweeps and fleets).

    **Arguments:**
    - ``params``: `PairParams` shared by the batch, or batched with a leading axis ``B`` on every leaf.
    - ``inputs``: `PairInputs` with leading axis ``B`` (``(B, T)`` fields).
    - ``keys``: ``(B,)`` PRNG keys (sensor noise).
    - ``y0``: initial states ``(B, N_STATES)``; default the rest state of each pair.
    - ``controller_state``: initial `ControllerState` with leaves ``(B, 2)``; default zeros.
    - ``dt``, ``solver``: integration step [s] and scheme (module docstring).
    - ``save_state``: also return the state at every tick.
    - ``record``: store the signals (set False with an ``acc`` to stream features only).
    - ``acc``: accumulator ``(init, update)`` reduced over ticks inside the loop.
    - ``current``: optional open-loop servo currents ``(B, T, 2)`` [A] applied instead of the
      controller's output (rig tests: flow gain, stall, frequency response).
    - ``throw``: raise (``eqx.error_if``) if any system failed.

    **Returns:** a `SimResult` with leading axis ``B``.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; allowed: {SOLVERS}")
    dtype = params.dtype
    _check_inputs(inputs, dtype)
    batch = keys.shape[0]
    if y0 is None:
        p_axis = _params_axis(params)
        first = jax.tree.map(lambda a: a[:, 0], inputs)
        drive0 = jax.vmap(drive_at, in_axes=(p_axis, 0, None))(params, first, jnp.zeros((2,), dtype))
        y0 = jax.vmap(pair.rest_state, in_axes=(p_axis, 0))(params, drive0)
    if controller_state is None:
        controller_state = ctl.ControllerState(jnp.zeros((batch, 2), dtype), jnp.zeros((batch, 2), dtype))
    if current is not None:
        current = jnp.asarray(current, dtype)
        if current.shape != inputs.solenoid_on.shape:
            raise ValueError(f"current must have shape {inputs.solenoid_on.shape} (B, T, 2), got {current.shape}")
    res = _run(params, inputs, keys, jnp.moveaxis(y0, 0, -1), controller_state, current, dt=dt, solver=solver,
               save_state=save_state, record=record, acc=acc)
    if throw:
        res = eqx.error_if(res, jnp.any(res.failed), "simulation failed: non-finite state (see SimResult.fail_tick)")
    return res


def simulate(
    params: PairParams,
    inputs: PairInputs,
    key,
    *,
    y0=None,
    controller_state: ctl.ControllerState | None = None,
    dt: float = DT,
    solver: str = SOLVER,
    save_state: bool = False,
    record: bool = True,
    acc: Accumulator | None = None,
    current=None,
    throw: bool = False,
) -> SimResult:
    r"""Simulate one pair through a command, load and environment history.

    **Arguments:** as `simulate_batch`, for one pair: ``inputs`` with ``(T,)`` fields, one ``key``,
    ``y0`` of shape ``(N_STATES,)``, ``current`` of shape ``(T, 2)``.

    **Returns:** a `SimResult` without batch axis: signals at the controller rate ``(T, ...)``.

    Jit-compiled, and vmappable over parameters, inputs and keys (`simulate_batch` is the same
    computation in the faster batch-last layout).
    """
    batched = jax.tree.map(lambda a: a[None], inputs)
    res = simulate_batch(
        params, batched, key[None], y0=None if y0 is None else y0[None],
        controller_state=None if controller_state is None else jax.tree.map(lambda a: a[None], controller_state),
        dt=dt, solver=solver, save_state=save_state, record=record, acc=acc,
        current=None if current is None else jnp.asarray(current)[None], throw=throw,
    )
    return jax.tree.map(lambda a: a[0], res)


def settle(params: PairParams, inputs_row: PairInputs, key, *, duration: float = 0.5, dt: float = DT,
           solver: str = SOLVER):
    r"""State and controller state after holding the first row of ``inputs_row`` for ``duration`` [s].

    Used to start a test from the equilibrium under load instead of the unloaded rest state.
    """
    n = max(1, round(duration * params.controller.rate_hz))
    hold = jax.tree.map(lambda a: jnp.broadcast_to(a[:1], (n,) + a.shape[1:]), inputs_row)
    res = simulate(params, hold, key, dt=dt, solver=solver, record=False)
    return res.final_state, res.controller


def integrate(f, y0, args, *, dt: float, n_steps: int, solver: str = SOLVER):
    r"""Integrate ``dy/dt = f(y, *args)`` with ``n_steps`` fixed steps of ``dt`` (inputs held).

    The same schemes as `simulate` (``"heun"``, ``"rk4"``, ``"reference"``), for subsystem rigs
    (the servo-valve alone in ``ehsa_jax.responses``).
    """
    return _integrate(lambda y, a, _: f(y, *a), y0, args, None, dt, n_steps, solver)
