"""Simulation of the pair: one controller tick (`init`, `step`) and the scans built on it.

This module holds the one tick loop of the package. Every simulation (`simulate`,
`simulate_batch`, the fleet's windows and full flights, the virtual rig, the calibrator) runs the
tick written here, and this is the one place where solvers, steps and converters are chosen.

**One tick** (`step`). At tick k the ECU samples the sensors (noise, then the ADCs), runs the PI
loop and writes to the DAC the current it computed at tick k − 1 (one-sample computation delay);
the amplifier holds it while the pair is integrated to tick k + 1 with ``n_sub`` fixed steps
(`n_substeps`). An open-loop test replaces the DAC output by a rig current, per system (``current``
with an ``open_loop`` mask), so one batch can mix open- and closed-loop tests.

**Layout.** The engine advances a batch of B systems in the batch-last layout, ``y`` of shape
``(N_STATES, B)``: the vector field is elementwise (`ehsa_jax.model.pair`), so the batch rides
along without the transposes that ``vmap`` inserts (measured several times faster, docs/design.md
"Scale"). The ECU part of the tick is written for one pair and vmapped. The single-pair `step` is
the same tick on a batch of one.

**Solvers** (``solver=``):
- ``"heun"`` (default): explicit trapezoid (2 stages), hand-driven fixed step;
- ``"rk4"``: classical Runge-Kutta (4 stages), hand-driven fixed step;
- ``"reference"``: RK4 at ``dt / 100`` (1e-6 s at the default), the tight reference;
- ``"etd_heun"``: the same two-stage step with the first-order amplifier lags integrated exactly
  (exponential time differencing, ETD2RK: ``ehsa_jax.model.pair.linear_lag_rates``) and the
  mode-valve spool re-integrated with `MODE_VALVE_SUBSTEPS` Heun substeps per step (its mode on the
  stops, −200 ± 5177i 1/s, lies outside Heun's stability region at 2e-4 s). The amplifier
  (−1e4 1/s) is what holds plain Heun to 1e-4 s; with it taken exactly, ``dt = 2e-4`` s keeps the
  validation responses within 0.11 % of the reference (plain Heun at 2e-4 s: 1.7 %), at half
  the vector-field evaluations per tick. It does not hold while the first stage rests on its
  nozzle stop: that contact mode (≈ −1950 ± 11100i 1/s) is outside Heun's stability region at
  2e-4 s (|1 + z + z²/2| ≈ 2.2) and inside it at 1e-4 s (0.92). A 20 mm step with the jet pipe
  offset by 20 µm (a jet-pipe fault near failure) goes non-finite at 2e-4 s, where Heun at 1e-4 s
  stays within 0.02 % of the reference (the stop case of ``experiments/solver_study.py``), and
  without the offset the 20 mm step's peak jet deflection comes out half the reference's. Use it
  at 2e-4 s only where the jet stays off its stop;
- any `diffrax.AbstractSolver` instance, driven by one `diffrax.diffeqsolve` per tick with the
  ``stepsize_controller`` given (default `diffrax.ConstantStepSize` at ``dt``; a
  `diffrax.PIDController` gives adaptive research runs). The batch is one ODE for diffrax: an
  adaptive controller takes one error norm over all systems of the batch, so the step sizes are
  shared (simulate one system per call for independent steps).
``experiments/solver_study.py`` measures speed and accuracy; the default is the fastest scheme
that meets the accuracy target (fixed-step error ≤ 1 % of the reference).

**Converters** (``converters=``):
- ``"adc"`` (default): ADCs and the DAC quantise (`ehsa_jax.model.sensors.quantize`) and saturate.
  The quantiser is *straight-through* under differentiation: its forward value is rounded, its
  derivative is that of the identity (inside the range). The derivative of a quantised loop is
  therefore the derivative of the same loop with ideal converters evaluated along the quantised
  trajectory: the sensitivity of the smooth part of the system, not of the staircase (whose true
  derivative is zero almost everywhere and useless for calibration).
- ``"ideal"``: no quantisation, saturation at the ranges kept.
``noise=False`` removes the sensor noise (and draws no random numbers).

**Failures are data**: a non-finite state freezes that system at its last finite state and sets
``failed`` and ``fail_tick`` (``throw=True`` turns this into an error at the boundary).

Recorded signals (``record=True``, or a tuple of the names wanted), per tick, ``(T, ...)`` per
system; per-actuator entries end in an axis of 2 (actuator 1, 2), coil channels in ``(2, 2)``
(actuator × lane):

| name | group | unit | what |
|---|---|---|---|
| ``lvdt`` | signals | m | rod position relative to the body, LVDT filter, noise + ADC |
| ``spool_lvt`` | signals | m | spool position, LVT filter, noise + ADC |
| ``dp`` | signals | Pa | chamber pressure difference p1 − p2, transducer, noise + ADC |
| ``coil_current`` | signals | A | servo-valve coil currents, noise + ADC, ``(2, 2)`` |
| ``coil_voltage`` | signals | V | coil voltages, noise, saturated, ``(2, 2)`` |
| ``solenoid_current`` | signals | A | solenoid-valve current, noise |
| ``solenoid_voltage`` | signals | V | solenoid-valve voltage, noise |
| ``mode_lvt`` | signals | m | mode-valve spool position, noise |
| ``x_cmd`` | signals | m | the position command the ECU received, ``()`` |
| ``lvdt_diff`` | signals | m | measured LVDT 1 − LVDT 2 (the ECU's backlash monitor), ``()`` |
| ``y_rod``, ``y_rel`` | virtual | m | rod position, absolute and relative to the body |
| ``v_rel`` | virtual | m/s | rod velocity relative to the body |
| ``x_spool`` | virtual | m | true spool position |
| ``theta`` | virtual | rad | armature / jet-pipe rotation |
| ``x_jet`` | virtual | m | jet deflection at the receivers |
| ``p1``, ``p2`` | virtual | Pa | chamber pressures |
| ``f_hyd``, ``f_friction``, ``f_conn`` | virtual | N | hydraulic, seal friction and connection forces |
| ``q1`` | virtual | m³/s | metering flow into chamber 1 |
| ``mode_open`` | virtual | - | open fraction of the mode-valve ports |
| ``y_surface`` | virtual | m | surface position at the rod line, ``()`` |
| ``v_surface`` | virtual | m/s | surface velocity at the rod line, ``()`` |
| ``i_cmd`` | (own field) | A | servo current applied during the tick |
"""

from __future__ import annotations

import math
from typing import Any, Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, Bool, Float, Int

from .inputs import PairInputs
from .model import controller as ctl
from .model import hydraulics as hyd
from .model import pair
from .model import sensors as sens
from .params import PairParams

DT = 1.0e-4  # default fixed integration step [s] (the paper §5.2)
SOLVER = "heun"  # default integration scheme
SOLVERS = ("heun", "rk4", "reference", "etd_heun")
MODE_VALVE_SUBSTEPS = 4  # Heun substeps of the mode-valve spool per step of "etd_heun"
CONVERTERS = ("adc", "ideal")
N_NOISE = sens.N_NOISE  # standard normals drawn per system and tick

# An accumulator lets callers reduce the recorded signals inside the loop (features of long
# flights) instead of storing them: ``(init, update)`` with ``update(acc, record) -> acc``, or
# ``(init, update, finish)`` whose ``finish(acc)`` maps the final value to the result.
Accumulator = tuple[Any, Callable[[Any, dict], Any]] | tuple[Any, Callable[[Any, dict], Any], Callable[[Any], Any]]


class SimState(eqx.Module):
    """The state of one simulated pair between two controller ticks (leading axis ``B`` in a batch).

    - ``y``: the pair's continuous state, ``(N_STATES,)`` (layout: `ehsa_jax.model.pair`).
    - ``controller``: the ECU's discrete state (integrators, pending DAC current) ``(2,)`` [A].
    - ``tick``: index of the next controller tick, ``()`` int32 (seeds that tick's noise).
    - ``failed``: whether the state became non-finite; ``fail_tick``: first failing tick (−1 if none).
    """

    y: Float[Array, " N"]
    controller: ctl.ControllerState
    tick: Int[Array, ""]
    failed: Bool[Array, ""]
    fail_tick: Int[Array, ""]


class SimResult(eqx.Module):
    """Result of `simulate` (leading axis ``B`` for `simulate_batch`).

    - ``t``: time of each recorded tick from the start of the run, ``(T,)`` [s].
    - ``signals``: measured signals at the controller rate, as the ECU reads them; ``virtual``:
      true (noiseless) signals at the ticks (module table for names, shapes and units).
    - ``i_cmd``: servo current applied by the DAC during each tick, ``(T, 2)`` [A].
    - ``state``: the `SimState` after the last tick (continue a run from it with ``state=``).
    - ``states``: the pair state at each tick ``(T, N_STATES)`` if requested, else ``None``.
    - ``acc``: the accumulator's final value (or ``None``).
    Properties ``final_state``, ``controller``, ``failed``, ``fail_tick`` read ``state``.
    """

    t: Float[Array, " T"]
    signals: dict
    virtual: dict
    i_cmd: Float[Array, "T 2"]
    state: SimState
    states: Any
    acc: Any

    @property
    def final_state(self):
        return self.state.y

    @property
    def controller(self):
        return self.state.controller

    @property
    def failed(self):
        return self.state.failed

    @property
    def fail_tick(self):
        return self.state.fail_tick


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


# ----------------------------------------------------------------------------------------------
# The engine layout


def _params_axis(params: PairParams):
    """0 for params batched over the leading axis (leaf surface.inertia of shape (B,)), else None."""
    return 0 if params.surface.inertia.ndim == 1 else None


def _engine_params(params: PairParams) -> PairParams:
    """Reshape parameter leaves for the batch-last engine (see `ehsa_jax.model.pair`).

    Actuator leaves ``(2, ...)`` become ``(2, 1, ...)`` (shared by the batch) or, batched
    ``(B, 2, ...)``, ``(2, B, ...)``; shared leaves stay scalars or, batched ``(B,)``, become ``(1, B)``.
    """
    batched = _params_axis(params) == 0

    def act_leaf(a):
        return jnp.moveaxis(a, 0, 1) if batched else a[:, None]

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


def _integrate(f, y, params, drive, dt: float, n_sub: int, solver, stepsize_controller=None):
    """Advance ``y`` (N, B) by ``n_sub`` steps of ``dt`` with inputs held: ``f(y, params, drive)``."""
    if isinstance(solver, diffrax.AbstractSolver):
        term = diffrax.ODETerm(lambda t, yy, args: f(yy, *args))
        ctrl = diffrax.ConstantStepSize() if stepsize_controller is None else stepsize_controller
        sol = diffrax.diffeqsolve(term, solver, 0.0, n_sub * dt, dt, y, args=(params, drive),
                                  stepsize_controller=ctrl, saveat=diffrax.SaveAt(t1=True),
                                  max_steps=max(16, 64 * n_sub), throw=False)
        # An unsuccessful solve (step limit, step-size collapse) is a failure like a non-finite state.
        ok = sol.result == diffrax.RESULTS.successful
        return jnp.where(ok, sol.ys[0], jnp.nan)
    if solver == "reference":
        return _integrate(f, y, params, drive, dt / 100.0, n_sub * 100, "rk4")
    if solver == "etd_heun":
        return _etd_heun(f, y, params, drive, dt, n_sub)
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
    raise ValueError(f"unknown solver {solver!r}; allowed: {SOLVERS} or a diffrax.AbstractSolver instance")


def _etd_heun(f, y, params, drive, dt: float, n_sub: int):
    r"""``n_sub`` ETD2RK steps with the linear lags Λ exact, then the mode-valve spool sub-stepped.

    With N(y) = f(y) + Λ y, E = e^{−Λh}, φ1 = (1 − E)/Λ, φ2 = (E − 1 + Λh)/(Λ² h) (h and h/2 where
    Λ = 0): a = E y + φ1 N(y), y⁺ = a + φ2 (N(a) − N(y)) — exactly Heun for the states with Λ = 0.
    The spool (x_m, v_m) of the mode valve is then advanced again from y with `MODE_VALVE_SUBSTEPS`
    Heun substeps under the step-average pilot pressure.
    """
    lam = pair.linear_lag_rates(params)
    z = lam * dt
    e = jnp.exp(-z)
    safe = jnp.where(z > 0, z, 1.0)
    phi1 = jnp.where(z > 0, (1.0 - e) / safe, 1.0) * dt
    phi2 = jnp.where(z > 0, (e - 1.0 + safe) / (safe * safe), 0.5) * dt
    mv = params.actuators.mode_valve
    ixm, ivm, ipp = pair.index(pair.ACT.XM, 0), pair.index(pair.ACT.VM, 0), pair.index(pair.ACT.PP, 0)
    h = dt / MODE_VALVE_SUBSTEPS

    def nl(yy):
        return f(yy, params, drive) + lam * yy

    def body(_, yy):
        n0 = nl(yy)
        a = e * yy + phi1 * n0
        y1 = a + phi2 * (nl(a) - n0)
        xm, vm = yy[ixm:ixm + 2], yy[ivm:ivm + 2]
        pp = 0.5 * (yy[ipp:ipp + 2] + y1[ipp:ipp + 2])
        for _ in range(MODE_VALVE_SUBSTEPS):
            a1 = hyd.mode_valve_acceleration(mv, xm, vm, pp, drive.p_r)
            xp, vp = xm + h * vm, vm + h * a1
            a2 = hyd.mode_valve_acceleration(mv, xp, vp, pp, drive.p_r)
            xm, vm = xm + 0.5 * h * (vm + vp), vm + 0.5 * h * (a1 + a2)
        return y1.at[ixm:ixm + 2].set(xm).at[ivm:ivm + 2].set(vm)

    return jax.lax.fori_loop(0, n_sub, body, y)


def _check_solver(solver) -> None:
    if not (isinstance(solver, diffrax.AbstractSolver) or solver in SOLVERS):
        raise ValueError(f"unknown solver {solver!r}; allowed: {SOLVERS} or a diffrax.AbstractSolver instance")


def _check_converters(converters) -> None:
    if converters not in CONVERTERS:
        raise ValueError(f"unknown converters {converters!r}; allowed: {CONVERTERS}")


# ----------------------------------------------------------------------------------------------
# The tick


class _Config(eqx.Module):
    """Static choices of a run (hashable; the jit cache is keyed on them)."""

    n_sub: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    solver: Any = eqx.field(static=True)
    stepsize_controller: Any = eqx.field(static=True)
    ideal: bool = eqx.field(static=True)
    noise: bool = eqx.field(static=True)


def _ecu(params: PairParams, y, inp_k: PairInputs, eta, ctrl_state: ctl.ControllerState, ideal: bool):
    """The ECU at one tick of one pair: sample the sensors, run the PI loop, release last tick's current.

    ``eta``: this tick's standard normals ``(N_NOISE,)``, or ``None`` without noise.
    **Returns:** ``(measured, virtual, new_controller_state, applied_current (2,))``.
    """
    drive0 = drive_at(params, inp_k, ctrl_state.pending)
    raw, virtual = pair.outputs(params, y, drive0)
    meas = sens.sample(eta, params.sensors, raw, ideal=ideal)
    new_ctrl, applied = ctl.step(params.controller, ctrl_state, inp_k.x_cmd, meas["lvdt"], ideal=ideal)
    meas["x_cmd"] = inp_k.x_cmd
    meas["lvdt_diff"] = meas["lvdt"][0] - meas["lvdt"][1]
    return meas, virtual, new_ctrl, applied


def _tick(params: PairParams, params_e: PairParams, state: SimState, inp_k: PairInputs, eta, cur_k, open_k,
          cfg: _Config):
    """One controller tick of a batch: state ``y`` batch-last ``(N, B)``, everything else batch-first.

    This is the tick of every simulation in the package (module doc).
    **Returns:** ``(new_state, record)`` with ``record = dict(signals, virtual, i_cmd)``.
    """
    p_axis = _params_axis(params)
    ecu = jax.vmap(lambda p, y, i, e, c: _ecu(p, y, i, e, c, cfg.ideal),
                   in_axes=(p_axis, -1, 0, None if eta is None else 0, 0), out_axes=(0, 0, 0, 0))
    meas, virtual, new_ctrl, applied = ecu(params, state.y, inp_k, eta, state.controller)
    if cur_k is not None:
        # Open-loop rig tests: the rig's current source replaces the ECU's output.
        applied = jnp.where(open_k[:, None], cur_k, applied)
    drive = _engine_drive(jax.vmap(drive_at, in_axes=(p_axis, 0, 0))(params, inp_k, applied))
    y_new = _integrate(_field, state.y, params_e, drive, cfg.dt, cfg.n_sub, cfg.solver, cfg.stepsize_controller)
    ok = jnp.all(jnp.isfinite(y_new), axis=0)
    newly = (~ok) & (~state.failed)
    new_state = SimState(
        y=jnp.where(ok[None, :], y_new, state.y),
        controller=new_ctrl,
        tick=state.tick + 1,
        failed=state.failed | ~ok,
        fail_tick=jnp.where(newly, state.tick, state.fail_tick),
    )
    return new_state, dict(signals=meas, virtual=virtual, i_cmd=applied)


def _tick_noise(keys, tick, dtype):
    """This tick's standard normals per system ``(B, N_NOISE)`` from the systems' keys and the tick."""
    return jax.vmap(lambda k, t: jr.normal(jr.fold_in(k, t), (N_NOISE,), dtype))(keys, tick)


def _as_engine_state(state: SimState) -> SimState:
    return eqx.tree_at(lambda s: s.y, state, jnp.moveaxis(state.y, 0, -1))


def _as_user_state(state: SimState) -> SimState:
    return eqx.tree_at(lambda s: s.y, state, jnp.moveaxis(state.y, -1, 0))


def init(params: PairParams, inputs_0: PairInputs, *, y0=None, controller_state: ctl.ControllerState | None = None,
         tick: int = 0) -> SimState:
    r"""The `SimState` of one pair before its first tick.

    **Arguments:**
    - ``inputs_0``: the first row of `PairInputs` (scalar fields, ``(2,)`` for ``solenoid_on``, ``lane``).
    - ``y0``: initial pair state ``(N_STATES,)``; default the analytic rest state under ``inputs_0``
      (`ehsa_jax.model.pair.rest_state`: valve and rods centred, chambers at their null pressures).
    - ``controller_state``: initial ECU state; default zero integrators and no pending current.
    - ``tick``: index of the first tick [-].
    """
    dtype = params.dtype
    if y0 is None:
        y0 = pair.rest_state(params, drive_at(params, inputs_0, jnp.zeros((2,), dtype)))
    if controller_state is None:
        controller_state = ctl.init(dtype)
    return SimState(y=jnp.asarray(y0, dtype), controller=controller_state, tick=jnp.asarray(tick, jnp.int32),
                    failed=jnp.zeros((), bool), fail_tick=jnp.full((), -1, jnp.int32))


def step(params: PairParams, state: SimState, inputs_k: PairInputs, key=None, *, current=None, dt: float = DT,
         solver=SOLVER, stepsize_controller=None, converters: str = "adc", noise: bool = True):
    r"""Advance one pair by one controller tick: ``(state, record)``.

    **Arguments:**
    - ``params``: the pair's `PairParams` (unbatched).
    - ``state``: `SimState` before the tick (`init`).
    - ``inputs_k``: this tick's row of `PairInputs`.
    - ``key``: PRNG key of the run; the tick's sensor noise is drawn from ``fold_in(key, state.tick)``
      (so a run through `step` equals one through `simulate` with the same key). Unused if ``noise=False``.
    - ``current``: open-loop servo current ``(2,)`` [A] applied instead of the ECU's output (a rig
      current source), or ``None`` for the closed loop.
    - ``dt``, ``solver``, ``stepsize_controller``, ``converters``, ``noise``: as `simulate_batch`.

    **Returns:** the `SimState` after the tick and its record ``dict(signals, virtual, i_cmd)``
    (names and units: module table). Pure and jit-able; `simulate` is a `lax.scan` of this tick.
    """
    _check_solver(solver)
    _check_converters(converters)
    cfg = _Config(n_substeps(params, dt), step_size(params, dt), solver, stepsize_controller, converters == "ideal",
                  noise)
    batched = jax.tree.map(lambda a: a[None], state)
    batched = _as_engine_state(batched)
    inp = jax.tree.map(lambda a: jnp.asarray(a)[None], inputs_k)
    eta = _tick_noise(key[None], batched.tick, params.dtype) if noise else None
    cur = None if current is None else jnp.asarray(current, params.dtype)[None]
    open_k = None if current is None else jnp.ones((1,), bool)
    new, rec = _tick(params, _engine_params(params), batched, inp, eta, cur, open_k, cfg)
    return jax.tree.map(lambda a: a[0], _as_user_state(new)), jax.tree.map(lambda a: a[0], rec)


# ----------------------------------------------------------------------------------------------
# Scans


def _select(rec: dict, record) -> dict:
    """The part of a tick's record to store: all, nothing, or the named channels."""
    if record is True:
        return rec
    if record is False:
        return {}
    names = set(record)
    out = {g: {k: v for k, v in rec[g].items() if k in names} for g in ("signals", "virtual")}
    if "i_cmd" in names:
        out["i_cmd"] = rec["i_cmd"]
    return out


@eqx.filter_jit
def _run(params: PairParams, inputs: PairInputs, keys, state0: SimState | None, y0, controller_state, current,
         open_loop, *, cfg: _Config, save_state: bool, record, acc: Accumulator | None, checkpoint: bool):
    """Core engine: batch of B systems; inputs, keys, current carry a leading B axis.

    The initial state (``state0``, else `init_batch` from ``y0`` and ``controller_state``) is built
    inside the compiled function: evaluated eagerly it cost ≈ 9 ms per call, a fifth of a 1 s run
    of one pair.
    """
    batch = inputs.x_cmd.shape[0]
    if state0 is None:
        state0 = init_batch(params, inputs, y0=y0, controller_state=controller_state)
    state0 = _as_engine_state(state0)
    params_e = _engine_params(params)
    dtype = params.dtype
    acc_init, acc_update, acc_finish = (None, None, None) if acc is None else (tuple(acc) + (None,))[:3]

    def body(carry, xs):
        state, acc_val = carry
        inp_k, cur_k = xs
        eta = _tick_noise(keys, state.tick, dtype) if cfg.noise else None
        new_state, rec = _tick(params, params_e, state, inp_k, eta, cur_k, open_loop, cfg)
        if acc_update is not None:
            acc_val = jax.vmap(acc_update)(acc_val, rec)
        out = _select(rec, record)
        if save_state:
            out["state"] = jnp.moveaxis(state.y, -1, 0)
        return (new_state, acc_val), out

    if checkpoint:
        # Reverse mode then stores one state per tick instead of every substep.
        body = jax.checkpoint(body)
    cur = None if current is None else jnp.moveaxis(current, 1, 0)
    xs = (jax.tree.map(lambda a: jnp.moveaxis(a, 1, 0), inputs), cur)
    acc0 = None if acc is None else jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)), acc_init)
    (state_end, acc_end), out = jax.lax.scan(body, (state0, acc0), xs)
    if acc_finish is not None:
        acc_end = jax.vmap(acc_finish)(acc_end)
    out = jax.tree.map(lambda a: jnp.moveaxis(a, 0, 1), out)  # time-major scan outputs -> batch-major
    n_ticks = inputs.x_cmd.shape[1]
    period = 1.0 / params.controller.rate_hz
    t = (jnp.arange(n_ticks, dtype=dtype)[None, :] + state0.tick[:, None].astype(dtype)) * jnp.reshape(period, (-1, 1))
    return SimResult(
        t=t,
        signals=out.get("signals", {}),
        virtual=out.get("virtual", {}),
        i_cmd=out.get("i_cmd", jnp.zeros((batch, 0, 2), dtype)),
        state=_as_user_state(state_end),
        states=out.get("state"),
        acc=acc_end,
    )


def _check_inputs(inputs: PairInputs, dtype):
    for name in ("x_cmd", "k_load", "x_load_offset", "f_dist", "p_supply", "p_return", "temp_fluid", "accel_vib"):
        v = getattr(inputs, name)
        if v.dtype != dtype:
            raise ValueError(f"inputs.{name} has dtype {v.dtype}, params have {dtype}: cast with params.astype / jnp.asarray")


def init_batch(params: PairParams, inputs: PairInputs, *, y0=None, controller_state=None) -> SimState:
    """`init` for a batch: ``inputs`` ``(B, T)``; ``params`` shared or batched; returns ``(B, ...)`` leaves."""
    p_axis = _params_axis(params)
    first = jax.tree.map(lambda a: a[:, 0], inputs)
    return jax.vmap(lambda p, i, y, c: init(p, i, y0=y, controller_state=c),
                    in_axes=(p_axis, 0, None if y0 is None else 0, None if controller_state is None else 0))(
        params, first, y0, controller_state)


def simulate_batch(
    params: PairParams,
    inputs: PairInputs,
    keys=None,
    *,
    state: SimState | None = None,
    y0=None,
    controller_state: ctl.ControllerState | None = None,
    dt: float = DT,
    solver=SOLVER,
    stepsize_controller=None,
    converters: str = "adc",
    noise: bool = True,
    save_state: bool = False,
    record=True,
    acc: Accumulator | None = None,
    current=None,
    open_loop=None,
    checkpoint: bool = False,
    throw: bool = False,
) -> SimResult:
    r"""Simulate a batch of B pairs: a `lax.scan` of the tick (`step`) over ``T`` ticks.

    **Arguments:**
    - ``params``: `PairParams` shared by the batch, or batched with a leading axis ``B`` on every
      leaf (`ehsa_jax.params.broadcast` / `ehsa_jax.params.stack`).
    - ``inputs``: `PairInputs` with leading axis ``B`` (``(B, T)`` fields).
    - ``keys``: ``(B,)`` PRNG keys of the sensor noise (tick k of system b draws from
      ``fold_in(keys[b], k)``); may be ``None`` with ``noise=False``.
    - ``state``: `SimState` ``(B, ...)`` to continue from (the ``state`` of a previous result);
      else ``y0`` ``(B, N_STATES)`` and ``controller_state`` (leaves ``(B, 2)``), default rest and zeros.
    - ``dt``: maximum integration step [s]; ``solver``: a name in `SOLVERS` or a diffrax solver
      instance, with ``stepsize_controller`` for it (module doc).
    - ``converters``: ``"adc"`` (quantised, straight-through derivative) or ``"ideal"``; ``noise``:
      sensor noise on or off.
    - ``save_state``: also return the state at every tick.
    - ``record``: ``True`` (every signal), ``False`` (none: stream through ``acc``), or a tuple of
      names (module table) to store only those.
    - ``acc``: accumulator ``(init, update)`` or ``(init, update, finish)`` reduced over ticks inside
      the loop (sees every signal); the result's ``acc`` is the final value, through ``finish``.
    - ``current``: open-loop servo currents ``(B, T, 2)`` [A]; ``open_loop``: ``(B,)`` bool mask of
      the systems that apply it (default: all, when ``current`` is given); the others run closed loop.
    - ``checkpoint``: wrap each tick in `jax.checkpoint` (reverse-mode gradients store one state per tick).
    - ``throw``: raise (``eqx.error_if``) if any system failed.

    **Returns:** a `SimResult` with leading axis ``B``.
    """
    _check_solver(solver)
    _check_converters(converters)
    dtype = params.dtype
    _check_inputs(inputs, dtype)
    batch = inputs.x_cmd.shape[0]
    if noise:
        if keys is None:
            raise ValueError("keys (B,) are required for the sensor noise; pass noise=False for a noise-free run")
        if keys.shape != (batch,):
            raise ValueError(f"keys must have shape ({batch},) (one per system), got {keys.shape}")
    if current is not None:
        current = jnp.asarray(current, dtype)
        if current.shape != inputs.solenoid_on.shape:
            raise ValueError(f"current must have shape {inputs.solenoid_on.shape} (B, T, 2), got {current.shape}")
        open_loop = jnp.ones((batch,), bool) if open_loop is None else jnp.asarray(open_loop, bool)
        if open_loop.shape != (batch,):
            raise ValueError(f"open_loop must have shape ({batch},), got {open_loop.shape}")
    elif open_loop is not None:
        raise ValueError("open_loop given without current: pass the open-loop currents (B, T, 2)")
    if record not in (True, False):
        record = tuple(record)
    cfg = _Config(n_substeps(params, dt), step_size(params, dt), solver, stepsize_controller, converters == "ideal",
                  noise)
    if state is not None:
        y0 = controller_state = None
    elif y0 is not None:
        y0 = jnp.asarray(y0, dtype)
    res = _run(params, inputs, keys if noise else None, state, y0, controller_state, current, open_loop, cfg=cfg,
               save_state=save_state, record=record, acc=acc, checkpoint=checkpoint)
    if throw:
        res = eqx.error_if(res, jnp.any(res.failed), "simulation failed: non-finite state (see SimResult.fail_tick)")
    return res


def simulate(
    params: PairParams,
    inputs: PairInputs,
    key=None,
    *,
    state: SimState | None = None,
    y0=None,
    controller_state: ctl.ControllerState | None = None,
    current=None,
    **kw,
) -> SimResult:
    r"""Simulate one pair through a command, load and environment history.

    **Arguments:** as `simulate_batch`, for one pair: ``inputs`` with ``(T,)`` fields, one ``key``,
    ``state`` (a `SimState` without batch axis) or ``y0`` ``(N_STATES,)``, ``current`` ``(T, 2)``.

    **Returns:** a `SimResult` without batch axis: signals at the controller rate ``(T, ...)``.

    Jit-compiled, and vmappable over parameters, inputs and keys (`simulate_batch` is the same
    computation in the faster batch-last layout).
    """
    def one(a):
        return None if a is None else jax.tree.map(lambda x: jnp.asarray(x)[None], a)

    res = simulate_batch(
        params, one(inputs), None if key is None else key[None], state=one(state), y0=one(y0),
        controller_state=one(controller_state), current=one(current), **kw,
    )
    return jax.tree.map(lambda a: a[0], res)


def settle(params: PairParams, inputs_row: PairInputs, key, *, duration: float = 0.5, dt: float = DT,
           solver=SOLVER):
    r"""State and controller state after holding the first row of ``inputs_row`` for ``duration`` [s].

    Used to start a test from the equilibrium under load instead of the unloaded rest state.
    """
    n = max(1, round(duration * params.controller.rate_hz))
    hold = jax.tree.map(lambda a: jnp.broadcast_to(a[:1], (n,) + a.shape[1:]), inputs_row)
    res = simulate(params, hold, key, dt=dt, solver=solver, record=False)
    return res.final_state, res.controller


def integrate(f, y0, args, *, dt: float, n_steps: int, solver=SOLVER):
    r"""Integrate ``dy/dt = f(y, *args)`` with ``n_steps`` fixed steps of ``dt`` (inputs held).

    The same schemes as `simulate` (``"heun"``, ``"rk4"``, ``"reference"``), for subsystem rigs
    (the servo-valve alone in ``ehsa_jax.responses``).
    """
    return _integrate(lambda y, a, _: f(y, *a), y0, args, None, dt, n_steps, solver)
