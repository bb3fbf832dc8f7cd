"""The pair in simulation: physics references, jit/vmap/grad consistency, flags, precision."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import responses as R
from ehsa_jax import simulate as sim
from ehsa_jax import validate as V
from ehsa_jax.config import load_pair
from ehsa_jax.inputs import constant_inputs
from ehsa_jax.model import hydraulics as hyd
from ehsa_jax.params import astype

from helpers import noise_free, set_both, tree_allclose


@pytest.fixture(scope="module")
def params():
    return load_pair()


@pytest.fixture(scope="module")
def quiet(params):
    return noise_free(params)


def open_loop(params, current_a, n_ticks, *, k_load=0.0, key=None, save_state=False):
    inp = R.command_inputs(params, jnp.zeros((n_ticks,), params.dtype), k_load=k_load)
    cur = jnp.zeros((n_ticks, 2), params.dtype).at[:, 0].set(current_a)
    return sim.simulate(params, inp, key if key is not None else jax.random.key(0), current=cur, save_state=save_state)


def test_rest_stays_at_rest(quiet, getkey):
    inp = R.command_inputs(quiet, jnp.zeros((500,), quiet.dtype))
    res = sim.simulate(quiet, inp, getkey())
    assert not bool(res.failed)
    assert float(jnp.max(jnp.abs(res.virtual["y_rel"]))) < 1e-7
    assert float(jnp.max(jnp.abs(res.virtual["x_spool"]))) < 1e-7
    assert float(jnp.max(jnp.abs(res.virtual["y_surface"]))) < 1e-7


def test_no_load_velocity_matches_orifice_law(params, getkey):
    ns = V.no_load_and_stall(params, getkey())
    assert abs(ns["v_meas"] - ns["v_theory"]) / ns["v_theory"] < 0.05
    # Stall force against A (p_s - p_r): the blocked valve reaches 90-100 % of it.
    assert 0.90 < ns["stall"] / ns["stall_theory"] < 1.0


def test_chamber_mass_balance(quiet, getkey):
    # Integrated flow into chamber 1 = swept volume + compressibility, over an open-loop run.
    n = 250
    res = open_loop(quiet, 3e-3, n, key=getkey())
    v = res.virtual
    dt = 1.0 / quiet.controller.rate_hz
    hy = jax.tree.map(lambda a: a[0], quiet.actuators.hydraulics)
    q1 = np.asarray(v["q1"][:, 0])
    p1 = np.asarray(v["p1"][:, 0])
    p2 = np.asarray(v["p2"][:, 0])
    y = np.asarray(v["y_rel"][:, 0])
    leak = float(hy.leak_internal) * (p1 - p2)
    inflow = np.trapezoid(q1 - leak, dx=dt)
    v1 = np.asarray(hyd.chamber_volumes(hy, jnp.asarray(y))[0])
    beta = np.asarray(hyd.bulk_modulus(quiet.fluid, jnp.asarray(p1), 313.15))
    compress = np.trapezoid(v1 / beta * np.gradient(p1, dt), dx=dt)
    swept = float(hy.piston_area) * (y[-1] - y[0])
    assert abs(swept) > 1e-5  # the rod really moved (> 1.7 mm)
    assert np.isclose(inflow, swept + compress, rtol=0.01)


def test_symmetric_valve_symmetric_response(quiet, getkey):
    xv, q = R.valve_static(quiet, jnp.array([-4e-3, -1e-3, 1e-3, 4e-3]))
    assert np.allclose(np.asarray(xv), -np.asarray(xv)[::-1], rtol=1e-9, atol=1e-15)
    assert np.allclose(np.asarray(q), -np.asarray(q)[::-1], rtol=1e-9, atol=1e-15)
    # Whole pair with a symmetric stroke: +i and -i give mirrored rod motion.
    sym = set_both(quiet, lambda a: a.hydraulics.stroke_ext, 70e-3)
    sym = set_both(sym, lambda a: a.hydraulics.stroke_ret, 70e-3)
    key = getkey()
    up = open_loop(sym, 2e-3, 150, key=key)
    dn = open_loop(sym, -2e-3, 150, key=key)
    assert float(jnp.max(jnp.abs(up.virtual["y_rel"]))) > 1e-3
    assert np.allclose(np.asarray(up.virtual["y_rel"]), -np.asarray(dn.virtual["y_rel"]), rtol=1e-7, atol=1e-11)


def test_standby_damping_matches_orifice_law(params, getkey):
    sb = V.standby_damping(params, getkey(), currents=(1e-3, 3e-3))
    c_d = float(params.actuators.mode_valve.c_damp[1])
    assert np.isclose(sb["slope"], c_d, rtol=0.03)


def test_fixed_step_agrees_with_reference(quiet, getkey):
    cmd, _ = R.step_command(quiet, 1e-3, duration_s=0.15, t_step=0.02)
    inp = R.command_inputs(quiet, cmd)
    key = getkey()
    a = sim.simulate(quiet, inp, key)
    b = sim.simulate(quiet, inp, key, solver="reference")
    err = float(jnp.max(jnp.abs(a.virtual["y_rel"][:, 0] - b.virtual["y_rel"][:, 0]))) / 1e-3
    assert err < 0.01
    c = sim.simulate(quiet, inp, key, solver="diffeqsolve")
    assert tree_allclose(a.virtual, c.virtual, rtol=1e-9, atol=1e-12)  # same Heun through diffrax


def test_jit_equals_no_jit(quiet, getkey):
    # Eager mode dispatches every operation from Python: three ticks (30 Heun steps) suffice.
    cmd, _ = R.step_command(quiet, 1e-3, duration_s=0.003, t_step=0.001)
    inp = R.command_inputs(quiet, cmd)
    key = getkey()
    a = sim.simulate(quiet, inp, key)
    with jax.disable_jit():
        b = sim.simulate(quiet, inp, key)
    assert tree_allclose(a.virtual, b.virtual, rtol=1e-9, atol=1e-13)
    assert tree_allclose(a.signals, b.signals, rtol=1e-9, atol=1e-13)


def test_vmap_equals_loop(params, getkey):
    n = 2
    ks = [1.0, 0.9]
    plist = [set_both(params, lambda a: a.first_stage.k_w, 248.0 * k) for k in ks]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *plist)
    cmd, _ = R.sine_command(params, 2e-3, duration_s=0.04, t_start=0.0)
    inp = R.command_inputs(params, cmd)
    inps = jax.tree.map(lambda a: jnp.stack([a] * n), inp)
    keys = jax.random.split(getkey(), n)
    batch = sim.simulate_batch(stacked, inps, keys)
    for i in range(n):
        single = sim.simulate(plist[i], inp, keys[i])
        assert tree_allclose(jax.tree.map(lambda a: a[i], batch.virtual), single.virtual, rtol=1e-10, atol=1e-14)
        assert tree_allclose(jax.tree.map(lambda a: a[i], batch.signals), single.signals, rtol=1e-10, atol=1e-14)
    # jax.vmap over simulate is the same computation as simulate_batch.
    vm = jax.vmap(lambda p, k: sim.simulate(p, inp, k))(stacked, keys)
    assert tree_allclose(vm.virtual, batch.virtual, rtol=1e-10, atol=1e-14)


def _grad_loss(quiet, n=25):
    def loss(k_w, x_j0):
        p = set_both(quiet, lambda a: a.first_stage.k_w, k_w)
        p = set_both(p, lambda a: a.first_stage.x_j0, x_j0)
        t = jnp.arange(n, dtype=quiet.dtype) * 1e-3
        cur = jnp.zeros((n, 2), quiet.dtype).at[:, 0].set(2e-3 * jnp.sin(2 * jnp.pi * 20 * t))
        inp = R.command_inputs(p, jnp.zeros((n,), quiet.dtype))
        res = sim.simulate(p, inp, jax.random.key(0), current=cur)
        return jnp.mean(res.virtual["y_rel"][:, 0] ** 2) * 1e8 + jnp.mean(res.virtual["x_spool"][:, 0] ** 2) * 1e8

    return loss


def _check_against_fd(loss, g):
    k0, x0 = 248.0, 1e-6
    hk, hx = 1e-3 * k0, 1e-3 * x0
    fd_k = (loss(k0 + hk, x0) - loss(k0 - hk, x0)) / (2 * hk)
    fd_x = (loss(k0, x0 + hx) - loss(k0, x0 - hx)) / (2 * hx)
    assert np.isclose(float(g[0]), float(fd_k), rtol=1e-5)
    assert np.isclose(float(g[1]), float(fd_x), rtol=1e-5)


def test_gradient_matches_finite_differences(quiet):
    # Forward mode (few parameters): compiles in a third of the time of reverse mode here.
    loss = _grad_loss(quiet)
    g = jax.jacfwd(loss, argnums=(0, 1))(jnp.asarray(248.0), jnp.asarray(1e-6))
    _check_against_fd(loss, g)


@pytest.mark.slow
def test_reverse_mode_gradient_matches_finite_differences(quiet):
    # Reverse mode through the scan of ticks and the fori_loop of Heun steps (~80 s to compile).
    loss = _grad_loss(quiet)
    g = jax.grad(loss, argnums=(0, 1))(jnp.asarray(248.0), jnp.asarray(1e-6))
    _check_against_fd(loss, g)


def test_float32_close_to_float64(quiet, getkey):
    cmd, _ = R.step_command(quiet, 2e-3, duration_s=0.3, t_step=0.02)
    key = getkey()
    a = sim.simulate(quiet, R.command_inputs(quiet, cmd), key)
    p32 = astype(quiet, jnp.float32)
    b = sim.simulate(p32, R.command_inputs(p32, cmd.astype(jnp.float32)), key)
    assert b.virtual["y_rel"].dtype == jnp.float32
    err = float(jnp.max(jnp.abs(a.virtual["y_rel"][:, 0] - b.virtual["y_rel"][:, 0].astype(jnp.float64))))
    # Bound: 1 % of the step (two LVDT quanta of 17.7 um would be 1.8 %).
    assert err < 0.01 * 2e-3


def test_failure_is_a_flag_not_nan(params, getkey):
    # An armature far too light for dt = 1e-4 s makes the explicit step diverge.
    bad = set_both(params, lambda a: a.first_stage.inertia, 1e-10)
    res = open_loop(bad, 4e-3, 50, key=getkey())
    assert bool(res.failed)
    assert 0 <= int(res.fail_tick) < 50
    assert bool(jnp.all(jnp.isfinite(res.final_state)))
    with pytest.raises(Exception, match="non-finite state"):
        inp = R.command_inputs(bad, jnp.zeros((50,), bad.dtype))
        cur = jnp.zeros((50, 2), bad.dtype).at[:, 0].set(4e-3)
        jax.block_until_ready(sim.simulate(bad, inp, getkey(), current=cur, throw=True))


def test_bad_inputs_raise(params, getkey):
    inp = constant_inputs(jnp.zeros((10,), jnp.float32))
    with pytest.raises(ValueError, match="inputs.x_cmd has dtype float32"):
        sim.simulate(params, inp, getkey())
    with pytest.raises(ValueError, match="unknown solver"):
        sim.simulate(params, R.command_inputs(params, jnp.zeros(10)), getkey(), solver="euler")
    with pytest.raises(ValueError, match="must be positive"):
        sim.simulate(params, R.command_inputs(params, jnp.zeros(10)), getkey(), dt=-1e-4)


def test_controller_rate_is_configurable(quiet, getkey):
    # 350 Hz (PHYSICS.md §1.9): 29 steps of 9.85e-5 s per tick; the loop still tracks a step.
    slow = eqx.tree_at(lambda p: p.controller, quiet, type(quiet.controller)(
        **{**quiet.controller.__dict__, "rate_hz": 350.0}))
    assert sim.n_substeps(slow, sim.DT) == 29
    cmd = jnp.where(jnp.arange(175) >= 10, 1e-3, 0.0)
    res = sim.simulate(slow, R.command_inputs(slow, cmd), getkey())
    assert abs(float(res.virtual["y_rel"][-1, 0]) - 1e-3) < 5e-5
