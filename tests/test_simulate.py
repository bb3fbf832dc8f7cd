"""The pair in simulation: physics references, jit/vmap/grad consistency, flags, precision."""

import diffrax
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
    c = sim.simulate(quiet, inp, key, solver=diffrax.Heun())
    assert tree_allclose(a.virtual, c.virtual, rtol=1e-9, atol=1e-12)  # same Heun through diffrax


def test_default_scheme_resolves_the_nozzle_stop(quiet, getkey):
    # A 20 mm step with the jet pipe offset by 20 µm drives the jet onto its 30.5 µm nozzle stop,
    # whose contact mode (≈ −1950 ± 11100i 1/s) bounds the explicit step: the default scheme must
    # stay stable and close to the reference there (etd_heun at 2e-4 s diverges on this case).
    p = eqx.tree_at(lambda q: q.actuators.first_stage.x_j0, quiet, jnp.full((2,), 20e-6))
    cmd, _ = R.step_command(p, 20e-3, duration_s=0.3)
    inp = R.command_inputs(p, cmd)
    key = getkey()
    a = sim.simulate(p, inp, key)
    b = sim.simulate(p, inp, key, solver="reference")
    assert not bool(a.failed)
    jet_ref = float(jnp.max(jnp.abs(b.virtual["x_jet"][:, 0])))
    assert jet_ref > 0.95 * float(p.actuators.first_stage.x_j_max[0])  # the case reaches the stop
    err = float(jnp.max(jnp.abs(a.virtual["y_rod"][:, 0] - b.virtual["y_rod"][:, 0]))) / 20e-3
    assert err < 0.01
    assert float(jnp.max(jnp.abs(a.virtual["x_jet"][:, 0]))) == pytest.approx(jet_ref, rel=0.1)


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
    # 350 Hz (docs/model.md §1.9): 29 steps of 9.85e-5 s per tick; the loop still tracks a step.
    slow = eqx.tree_at(lambda p: p.controller, quiet, type(quiet.controller)(
        **{**quiet.controller.__dict__, "rate_hz": 350.0}))
    assert sim.n_substeps(slow, sim.DT) == 29
    cmd = jnp.where(jnp.arange(175) >= 10, 1e-3, 0.0)
    res = sim.simulate(slow, R.command_inputs(slow, cmd), getkey())
    assert abs(float(res.virtual["y_rel"][-1, 0]) - 1e-3) < 5e-5


# ----------------------------------------------------------------------------------------------
# The tick: step, converters, open-loop masks, diffrax solvers, records


def _sine_inputs(params, n, amp=2e-3, f=2.0):
    t = jnp.arange(n, dtype=params.dtype) / params.controller.rate_hz
    return R.command_inputs(params, amp * jnp.sin(2 * jnp.pi * f * t))


def test_step_loop_equals_simulate(params, getkey):
    # A Python loop over the public step reproduces the scan (same key: same noise per tick).
    n = 40
    inp = _sine_inputs(params, n, f=10.0)
    key = getkey()
    ref = sim.simulate(params, inp, key, save_state=True)
    st = sim.init(params, jax.tree.map(lambda a: a[0], inp))
    one = jax.jit(lambda s, i: sim.step(params, s, i, key))
    lvdt, i_cmd = [], []
    for k in range(n):
        st, rec = one(st, jax.tree.map(lambda a: a[k], inp))
        lvdt.append(rec["signals"]["lvdt"])
        i_cmd.append(rec["i_cmd"])
    assert int(st.tick) == n
    assert np.allclose(np.stack(lvdt), np.asarray(ref.signals["lvdt"]), rtol=0, atol=1e-15)
    assert np.allclose(np.stack(i_cmd), np.asarray(ref.i_cmd), rtol=0, atol=1e-15)
    # Each state relative to the range it covered during the run (states at rest compare absolutely).
    scale = np.max(np.abs(np.asarray(ref.states)), axis=0) + 1e-12
    assert np.all(np.abs(np.asarray(st.y - ref.final_state)) / scale < 1e-10)


def test_continuing_from_state_equals_one_run(params, getkey):
    n = 30
    inp = _sine_inputs(params, 2 * n, f=10.0)
    key = getkey()
    whole = sim.simulate(params, inp, key)
    first = sim.simulate(params, jax.tree.map(lambda a: a[:n], inp), key)
    second = sim.simulate(params, jax.tree.map(lambda a: a[n:], inp), key, state=first.state)
    assert np.array_equal(np.asarray(second.signals["lvdt"]), np.asarray(whole.signals["lvdt"][n:]))
    assert np.allclose(np.asarray(second.t), np.asarray(whole.t[n:]), rtol=1e-14)
    assert np.isclose(float(whole.t[1] - whole.t[0]), 1.0 / float(params.controller.rate_hz), rtol=1e-14)


def test_mixed_open_and_closed_loop_batch(quiet, getkey):
    # One batch: system 0 closed loop on a sine, system 1 open loop on a current; each equals its own run.
    n = 60
    inp = _sine_inputs(quiet, n, f=5.0)
    cur = jnp.zeros((n, 2), quiet.dtype).at[:, 0].set(1e-3)
    keys = jax.random.split(getkey(), 2)
    both = sim.simulate_batch(quiet, jax.tree.map(lambda a: jnp.stack([a, a]), inp), keys,
                              current=jnp.stack([cur, cur]), open_loop=jnp.array([False, True]))
    closed = sim.simulate(quiet, inp, keys[0])
    opened = sim.simulate(quiet, inp, keys[1], current=cur)
    assert tree_allclose(jax.tree.map(lambda a: a[0], both.virtual), closed.virtual, rtol=1e-10, atol=1e-14)
    assert tree_allclose(jax.tree.map(lambda a: a[1], both.virtual), opened.virtual, rtol=1e-10, atol=1e-14)
    assert np.allclose(np.asarray(both.i_cmd[1, :, 0]), 1e-3)
    assert not np.allclose(np.asarray(both.i_cmd[0, :, 0]), 1e-3)


def test_ideal_converters_and_noise_off(params, getkey):
    n = 50
    inp = _sine_inputs(params, n, f=10.0)
    adc = sim.simulate(params, inp, getkey())
    ideal = sim.simulate(params, inp, noise=False, converters="ideal")
    se = params.sensors
    q = 2.0 * float(se.lvdt_range) / 2.0 ** float(se.lvdt_bits)
    on_grid = lambda x: np.allclose(np.asarray(x) / q, np.round(np.asarray(x) / q), atol=1e-6)
    assert on_grid(adc.signals["lvdt"])
    assert not on_grid(ideal.signals["lvdt"])
    # Noise-free ideal sensors read the analogue outputs exactly: the LVDT filter state.
    res = sim.simulate(params, inp, noise=False, converters="ideal", save_state=True)
    from ehsa_jax.model import pair
    k = pair.index(pair.ACT.L1, 0)
    assert np.array_equal(np.asarray(res.signals["lvdt"][:, 0]), np.asarray(res.states[:, k]))
    with pytest.raises(ValueError, match="unknown converters"):
        sim.simulate(params, inp, noise=False, converters="sigma-delta")
    with pytest.raises(ValueError, match="keys"):
        sim.simulate(params, inp)


def test_record_selected_channels(params, getkey):
    n = 20
    inp = _sine_inputs(params, n)
    key = getkey()
    full = sim.simulate(params, inp, key)
    part = sim.simulate(params, inp, key, record=("lvdt", "p1", "x_cmd", "lvdt_diff"))
    assert set(part.signals) == {"lvdt", "x_cmd", "lvdt_diff"} and set(part.virtual) == {"p1"}
    assert np.array_equal(np.asarray(part.signals["lvdt"]), np.asarray(full.signals["lvdt"]))
    assert np.array_equal(np.asarray(full.signals["x_cmd"]), np.asarray(inp.x_cmd))
    assert np.array_equal(np.asarray(full.signals["lvdt_diff"]),
                          np.asarray(full.signals["lvdt"][:, 0] - full.signals["lvdt"][:, 1]))


def test_adaptive_diffrax_solver_agrees_with_reference(quiet, getkey):
    cmd, _ = R.step_command(quiet, 1e-3, duration_s=0.04, t_step=0.005)
    inp = R.command_inputs(quiet, cmd)
    key = getkey()
    ref = sim.simulate(quiet, inp, key, solver="reference")
    ada = sim.simulate(quiet, inp, key, solver=diffrax.Tsit5(),
                       stepsize_controller=diffrax.PIDController(rtol=1e-7, atol=1e-12))
    heun = sim.simulate(quiet, inp, key)
    assert not bool(ada.failed)
    err = lambda r: float(jnp.max(jnp.abs(r.virtual["y_rel"][:, 0] - ref.virtual["y_rel"][:, 0]))) / 1e-3
    assert err(ada) < 1e-4
    assert err(ada) < err(heun)


def _tracking_loss(quiet, converters, n=40):
    def loss(theta):
        p = set_both(quiet, lambda a: a.first_stage.k_w, theta[0])
        p = set_both(p, lambda a: a.metering.cd, theta[1])
        inp = _sine_inputs(p, n, amp=2e-3, f=8.0)
        res = sim.simulate(p, inp, jax.random.key(5), converters=converters, record=("y_rel",))
        return jnp.mean((res.virtual["y_rel"][:, 0] - inp.x_cmd) ** 2) * 1e8

    return loss


def _central_fd(loss, theta, rel=1e-4):
    out = []
    for i in range(theta.shape[0]):
        h = rel * float(theta[i])
        out.append((loss(theta.at[i].add(h)) - loss(theta.at[i].add(-h))) / (2 * h))
    return np.array([float(v) for v in out])


def test_gradient_through_simulate_ideal_and_straight_through(quiet):
    # With ideal converters the closed loop is smooth: the derivative matches central differences.
    # With the quantised default, the straight-through derivative is that of the same loop along
    # the quantised trajectory: within 2 % of the ideal-converter gradient (not of a staircase).
    theta = jnp.array([248.0, 0.69])
    ideal = _tracking_loss(quiet, "ideal")
    g_ideal = np.asarray(jax.jacfwd(ideal)(theta))
    assert np.allclose(g_ideal, _central_fd(ideal, theta), rtol=1e-4)
    g_ste = np.asarray(jax.jacfwd(_tracking_loss(quiet, "adc"))(theta))
    assert np.all(np.abs(g_ste - g_ideal) <= 0.02 * np.abs(g_ideal))


@pytest.mark.slow
def test_reverse_mode_gradient_through_simulate(quiet):
    theta = jnp.array([248.0, 0.69])
    ideal = _tracking_loss(quiet, "ideal")
    g = np.asarray(jax.grad(ideal)(theta))
    assert np.allclose(g, _central_fd(ideal, theta), rtol=1e-4)


def test_no_second_tick_loop(params, monkeypatch):
    # The rig, the calibrator and the fleet run the simulator's tick: count the traces of it.
    from ehsa_jax import calibration as CAL
    from ehsa_jax import rig as RG

    calls = []
    real = sim._tick

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(sim, "_tick", counting)
    data = RG.simulate_rig(params, jax.random.key(1), duration_s=0.02, solver="heun", outlier_rate=0.0)
    assert calls, "the rig did not run the simulator's tick"
    calls.clear()
    batch = CAL.rig_batch(params, data)
    CAL.model_signals(params, batch)
    assert calls, "the calibrator did not run the simulator's tick"


def test_calibrator_signals_equal_simulate(params):
    # All eight rig tests (closed and open loop, both actuators, load, standby): the calibrator's
    # model is simulate with ideal converters and no noise.
    from ehsa_jax import calibration as CAL
    from ehsa_jax import rig as RG

    data = RG.simulate_rig(params, jax.random.key(2), duration_s=0.03, solver="heun", outlier_rate=0.0)
    batch = CAL.rig_batch(params, data)
    model = np.asarray(CAL.model_signals(params, batch))
    assert len(data.tests) == 8
    for b in range(len(data.tests)):
        inp = jax.tree.map(lambda a: a[b], batch.inputs)
        cur = batch.current[b] if bool(batch.open_loop[b]) else None
        res = sim.simulate(params, inp, current=cur, converters="ideal", noise=False)
        for c, name in enumerate(RG.CHANNELS):
            ref = np.asarray(res.signals[name][..., 0] if name == "coil_current" else res.signals[name])
            # Two programs compiled apart round apart (measured <= 4e-14 of a channel's largest value):
            # the absolute tolerance is in the channel's own scale, not 1e-18 of Pa and m alike.
            atol = 1e-12 * np.max(np.abs(ref))
            assert np.allclose(model[b, :, :, c], ref, rtol=1e-12, atol=atol), (data.tests[b], name)


def test_batch_helpers_broadcast_stack(params, getkey):
    from ehsa_jax.params import broadcast, stack, unstack

    b = broadcast(params, 3)
    assert b.actuators.first_stage.k_w.shape == (3, 2) and b.surface.inertia.shape == (3,)
    p2 = set_both(params, lambda a: a.first_stage.k_w, 230.0)
    st = stack([params, p2])
    assert np.allclose(np.asarray(st.actuators.first_stage.k_w[:, 0]), [float(params.actuators.first_stage.k_w[0]), 230.0])
    back = unstack(st)
    assert tree_allclose(back[1], p2, rtol=0, atol=0)
    with pytest.raises(ValueError, match="already batched"):
        broadcast(b, 2)
    with pytest.raises(ValueError, match="at least one"):
        stack([])
    # A broadcast batch simulates as the shared tree does.
    inp = _sine_inputs(params, 10)
    keys = jax.random.split(getkey(), 3)
    inps = jax.tree.map(lambda a: jnp.stack([a] * 3), inp)
    assert tree_allclose(sim.simulate_batch(b, inps, keys).virtual, sim.simulate_batch(params, inps, keys).virtual,
                         rtol=1e-12, atol=1e-15)


def test_exponential_heun_at_twice_the_step(quiet, getkey):
    # The amplifier lags taken exactly and the mode valve sub-stepped: dt = 2e-4 s stays within
    # 1 % of the reference where plain Heun at 2e-4 s does not, and the mode-valve spools stay on
    # their stops (no chatter).
    cmd, _ = R.step_command(quiet, 1e-3, duration_s=0.15, t_step=0.02)
    inp = R.command_inputs(quiet, cmd)
    key = getkey()
    ref = sim.simulate(quiet, inp, key, solver="reference")
    err = lambda r: float(jnp.max(jnp.abs(r.virtual["y_rel"][:, 0] - ref.virtual["y_rel"][:, 0]))) / 1e-3
    etd = sim.simulate(quiet, inp, key, solver="etd_heun", dt=2e-4, save_state=True)
    heun2 = sim.simulate(quiet, inp, key, solver="heun", dt=2e-4)
    assert sim.n_substeps(quiet, 2e-4) == 5
    assert err(etd) < 0.005 < err(heun2)
    from ehsa_jax.model import pair
    xm = np.asarray(etd.states[-50:, pair.index(pair.ACT.XM, 0): pair.index(pair.ACT.XM, 0) + 2])
    assert np.all(np.ptp(xm, axis=0) < 1e-9)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_sensor_noise_is_standard_normal_independent_and_seeded(dtype):
    # The per-tick sensor noise (each system's key folded with the tick): standard normal,
    # independent across ticks, systems and channels, and a function of (key, tick) alone.
    # 512 systems x 400 ticks x 20 draws = 4.1e6 draws.
    n_sys, n_ticks = 512, 400
    keys = jax.random.split(jax.random.key(11), n_sys)
    ticks = jnp.arange(n_ticks, dtype=jnp.int32)
    draw = jax.jit(jax.vmap(lambda t: sim._tick_noise(keys, jnp.full((n_sys,), t, jnp.int32), dtype)))
    z = np.asarray(draw(ticks), np.float64)  # (T, B, N)
    assert draw(ticks).dtype == dtype
    np.testing.assert_array_equal(z, np.asarray(draw(ticks)))  # deterministic
    n = z.size
    assert abs(z.mean()) < 5.0 / np.sqrt(n)
    assert abs(z.var() - 1.0) < 5.0 * np.sqrt(2.0 / n)
    assert abs(np.mean(z**4) - 3.0) < 5.0 * np.sqrt(96.0 / n)
    ref = np.asarray(jax.random.normal(jax.random.key(12), (n,), jnp.float32), np.float64)
    for q in (0.001, 0.01, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99, 0.999):
        # quantiles of the two samples agree to the sampling error of a quantile (5 sigma)
        se = np.sqrt(q * (1 - q) / n) / (np.exp(-0.5 * np.quantile(ref, q) ** 2) / np.sqrt(2 * np.pi))
        assert abs(np.quantile(z, q) - np.quantile(ref, q)) < 5.0 * np.sqrt(2.0) * se, q

    def corr(a, b):
        a, b = a.ravel() - a.mean(), b.ravel() - b.mean()
        return float(np.dot(a, b) / np.sqrt(np.dot(a, a) * np.dot(b, b))), a.size

    half = sim.N_NOISE // 2
    for a, b in ((z[1:], z[:-1]),                    # consecutive ticks of one system
                 (z[:, 1:], z[:, :-1]),              # neighbouring systems at one tick
                 (z[..., :half], z[..., half:]),     # the two halves of a tick's draws
                 (z[..., 1:], z[..., :-1])):         # neighbouring channels
        r, m = corr(a, b)
        assert abs(r) < 5.0 / np.sqrt(m), r
    other = np.asarray(sim._tick_noise(jax.random.split(jax.random.key(13), n_sys), jnp.zeros((n_sys,), jnp.int32), dtype))
    assert not np.allclose(other, z[0])
