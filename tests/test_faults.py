"""Fault models: laws against closed forms, usage measures against references, effects on the
model against its own functions, failure criteria, sampling and the [faults] table."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import io
from ehsa_jax import scenario as S
from ehsa_jax.config import ConfigError, nominal
from ehsa_jax import faults as FLT
from ehsa_jax.faults import backlash as BL
from ehsa_jax.faults import crack as CR
from ehsa_jax.faults import demagnetization as DM
from ehsa_jax.faults import fmeca
from ehsa_jax.faults import jet_pipe as JP
from ehsa_jax.faults import usage as U
from ehsa_jax.model import mechanics, torque_motor


# ----------------------------------------------------------------------------------------------
# Reference rainflow (ASTM E1049-85 §5.4.4), plain Python


def rainflow_reference(x):
    """List of (range, count) by the three-point method on the turning points of ``x``."""
    x = [v for i, v in enumerate(x) if i == 0 or v != x[i - 1]]
    tp = [x[0]] + [x[i] for i in range(1, len(x) - 1) if (x[i] - x[i - 1]) * (x[i + 1] - x[i]) < 0] + [x[-1]]
    stack, out = [], []
    for p in tp:
        stack.append(p)
        while len(stack) >= 3:
            xr, yr = abs(stack[-1] - stack[-2]), abs(stack[-2] - stack[-3])
            if xr < yr:
                break
            if len(stack) == 3:
                out.append((yr, 0.5))
                stack.pop(0)
            else:
                out.append((yr, 1.0))
                last = stack.pop()
                stack.pop()
                stack.pop()
                stack.append(last)
    out += [(abs(stack[i + 1] - stack[i]), 0.5) for i in range(len(stack) - 1)]
    return out


def bin_reference(cycles, edges):
    counts, sums = np.zeros(len(edges) - 1), np.zeros(len(edges) - 1)
    nb = len(edges) - 1
    for r, n in cycles:
        if r < edges[0]:
            continue
        b = min(int(np.searchsorted(edges, r, side="right")) - 1, nb - 1)
        counts[b] += n
        sums[b] += n * r
    return counts, sums


def test_rainflow_astm_example():
    x = [-2.0, 1.0, -3.0, 5.0, -1.0, 3.0, -4.0, 4.0, -2.0]
    ref = {}
    for r, n in rainflow_reference(x):
        ref[r] = ref.get(r, 0.0) + n
    # ASTM E1049-85 Table X (rainflow counting example): ranges 3, 4, 6, 8, 9.
    assert ref == {3.0: 0.5, 4.0: 1.5, 6.0: 0.5, 8.0: 1.0, 9.0: 0.5}
    edges = jnp.asarray([2.5, 3.5, 4.5, 6.5, 8.5, 9.5])
    xs = jnp.asarray(x + [-2.0] * 7)  # padded and masked
    valid = jnp.arange(16) < 9
    counts, sums, over = jax.jit(U.rainflow_histogram)(xs, valid, edges)
    np.testing.assert_allclose(counts, [0.5, 1.5, 0.5, 1.0, 0.5])
    np.testing.assert_allclose(sums, [1.5, 6.0, 3.0, 8.0, 4.5])
    assert not bool(over)


def test_rainflow_matches_reference_on_random_signals(getkey):
    edges = U.range_edges(jnp.float64)
    f = jax.jit(lambda x, v: U.rainflow_histogram(x, v, edges, stack=64))
    for _ in range(3):
        k1, k2 = jax.random.split(getkey())
        n = 600
        x = 4e-3 * jax.random.normal(k1, (n,), jnp.float64) * jnp.linspace(0.2, 1.0, n)
        nv = int(jax.random.randint(k2, (), 400, n))
        valid = jnp.arange(n) < nv
        counts, sums, over = f(x, valid)
        rc, rs = bin_reference(rainflow_reference(list(np.asarray(x[:nv]))), np.asarray(edges))
        np.testing.assert_allclose(counts, rc, atol=1e-12)
        np.testing.assert_allclose(sums, rs, rtol=1e-10, atol=1e-15)
        assert not bool(over)


@pytest.fixture(scope="module")
def flight():
    """A 2-h flight of the default scenario (moderate turbulence drawn), and its settings."""
    s = S.defaults()
    s = dataclasses.replace(s, flight=dataclasses.replace(
        s.flight, duration_distribution="fixed", mean_duration_h=2.0, min_duration_h=2.0, max_duration_h=2.0),
        turbulence=dataclasses.replace(s.turbulence, severity_probability=dataclasses.replace(
            s.turbulence.severity_probability, light=0.0, moderate=1.0, severe=0.0)))
    fl = jax.jit(lambda k: S.sample_flight(k, s, jnp.float64))(jax.random.key(11))
    return fl, s


@pytest.fixture(scope="module")
def measures(flight):
    fl, s = flight
    f = jax.jit(lambda fl: U.flight_measures(fl, s, 0))
    return f, f(fl)


def test_block_reduction_error_on_flight_current(flight, measures):
    """The min/max block reduction against the exact rainflow of the whole current sequence: the
    crack damage sum Σ n ΔM³ (and the cycle count above 1 mA) within the stated error."""
    fl, s = flight
    cur = U.valve_current(fl, s)
    seq = np.asarray(U.current_sequence(cur))
    per = seq.size // fl.usage.valid.shape[0]
    seq = seq[: int(np.sum(np.asarray(fl.usage.valid))) * per]
    exact = rainflow_reference(list(seq))
    edges = np.asarray(U.range_edges())
    d_exact = sum(n * r**3 for r, n in exact if r >= edges[0])
    c_exact = sum(n for r, n in exact if r >= 1e-3)
    _, m = measures
    counts, sums = np.asarray(m["spring_cycles"][0]), np.asarray(m["spring_range_sum_a"][0])
    mean = np.where(counts > 0, sums / np.maximum(counts, 1e-30), 0.0)
    d_red = float(np.sum(counts * mean**3))
    c_red = float(np.sum(counts[edges[:-1] >= 0.95e-3]))
    assert abs(d_red / d_exact - 1.0) < 0.05
    assert abs(c_red / c_exact - 1.0) < 0.15
    assert not bool(m["rainflow_overflow"]) and m["spring_cycles"][1].sum() == 0.0


# ----------------------------------------------------------------------------------------------
# Crack


def test_geometry_factor_and_stiffness_table():
    a = jnp.asarray([0.05, 0.1, 0.3, 0.6])
    poly = 1.122 - 1.40 * a + 7.33 * a**2 - 13.08 * a**3 + 14.0 * a**4
    np.testing.assert_allclose(CR.geometry_factor(a), poly, rtol=0.025)  # docs/model.md §3.1: ≈ 2 % up to 0.6
    assert CR.BLADE.length_m == pytest.approx(23.2e-3, rel=2e-3)
    # docs/model.md §3.1 table of k_w(a)/k_w(0) − 1 [%]
    alpha = np.array([0.05, 0.083, 0.1, 0.16, 0.2, 0.3, 0.5, 0.8])
    table = np.array([-0.14, -0.38, -0.55, -1.3, -2.1, -4.6, -15.0, -62.0])
    got = 100 * (np.asarray(CR.stiffness_ratio(jnp.asarray(alpha * CR.BLADE.thickness_m))) - 1)
    np.testing.assert_allclose(got, table, rtol=0.05, atol=0.02)
    # closed-form compliance integral by a fine trapezoid rule
    h, L = CR.BLADE.thickness_m, CR.BLADE.length_m
    for al in (0.1, 0.5):
        s = np.linspace(1e-9, al, 200001)
        fa = np.asarray(CR.geometry_factor(jnp.asarray(s)))
        ref = 1.0 + 18 * np.pi * (h / L) * np.trapezoid(fa**2 * s, s)
        assert float(CR.compliance_ratio(jnp.asarray(al * h))) == pytest.approx(ref, rel=1e-8)


def test_critical_depth_from_ligament_collapse():
    m_max = CR.BLADE.moment_per_amp * 8e-3
    assert m_max == pytest.approx(5.7e-3, rel=0.02)
    a_c = CR.critical_depth(m_max, 1.2e9)
    b, h = CR.BLADE.width_m, CR.BLADE.thickness_m
    assert 6 * m_max / (b * (h - a_c) ** 2) == pytest.approx(1.2e9, rel=1e-12)
    assert a_c / h == pytest.approx(0.57, abs=0.01)
    assert CR.critical_depth(m_max, 1014e6) / h == pytest.approx(0.54, abs=0.01)


def test_paris_law_against_closed_forms():
    counts = jnp.zeros(4).at[2].set(1000.0)
    sums = counts * 2.0e-3
    c, m = jnp.asarray(5e-10), 3.0
    # constant ΔK: a = a0 + N C ΔK^m
    a = CR.paris_growth(jnp.asarray(1e-5), counts, sums, c, m, 0.0, delta_k=lambda a, dm: 3.0 + 0 * a * dm)
    assert float(a) == pytest.approx(1e-5 + 1000 * 5e-10 * 27.0, rel=1e-12)
    # ΔK = Y ΔM sqrt(π a): a(N)^(1 − m/2) = a0^(1 − m/2) + (1 − m/2) C (Y ΔM sqrt π)^m N
    y = 3.7e5  # ΔK ≈ 3 MPa√m at a0

    def dk(a, dm):
        return y * dm * jnp.sqrt(jnp.pi * a)

    a0 = 1e-5
    dm = 2.0e-3 * CR.BLADE.moment_per_amp
    a = CR.paris_growth(jnp.asarray(a0), counts, sums, c, m, 0.0, n_sub=16, delta_k=dk)
    e = 1 - m / 2
    ref = (a0**e + e * float(c) * (y * dm * math.sqrt(math.pi)) ** m * 1000) ** (1 / e)
    assert float(a) == pytest.approx(ref, rel=1e-3)
    assert float(a) > a0 * 5  # a real test of the integration, not of a negligible step
    # below the threshold nothing grows
    a = CR.paris_growth(jnp.asarray(a0), counts, sums, c, m, 1e9, delta_k=dk)
    assert float(a) == a0


def test_crack_raises_mechanical_gain_as_the_sensitivity_predicts():
    from ehsa_jax.responses import valve_static

    p = nominal(jnp.float64)
    i = jnp.asarray([4e-3])

    def gain(q):
        return float(valve_static(q, i)[0][0])

    g0 = gain(p)
    up = eqx.tree_at(lambda q: q.actuators.first_stage.k_w, p, p.actuators.first_stage.k_w * 1.01)
    sens = math.log(gain(up) / g0) / math.log(1.01)  # d ln g / d ln k_w of the model
    assert -1.0 < sens < -0.5
    a = 0.16 * CR.BLADE.thickness_m  # ≈ the failure size 0.3 a_c
    faulty = FLT.apply_faults(p, FLT.FaultState(jnp.asarray([a, 0.0]), *(jnp.zeros(2),) * 3))
    r = float(CR.stiffness_ratio(jnp.asarray(a)))
    assert r == pytest.approx(1 - 0.013, abs=5e-4)  # docs/model.md §3.1 table
    g = gain(faulty)
    assert g > g0
    assert math.log(g / g0) == pytest.approx(sens * math.log(r), rel=0.05)


# ----------------------------------------------------------------------------------------------
# Magnet temperature, demagnetization


def test_magnet_thermal_steady_state_and_time_constant():
    k = U.CONSTANTS
    n, dt = 60001, 0.1
    tf, ta, pw = jnp.full(n, 350.0), jnp.full(n, 250.0), jnp.full(n, 0.05)
    t = U.magnet_temperature(tf, ta, pw, dt, 280.0)
    t_eq = k.magnet_fluid_share * 350 + (1 - k.magnet_fluid_share) * 250 + k.magnet_r_th_k_per_w * 0.05
    assert float(t[-1]) == pytest.approx(t_eq, abs=1e-6)
    j = round(k.magnet_tau_s / dt)
    assert float(t[j]) == pytest.approx(t_eq + (280 - t_eq) * math.exp(-1), rel=1e-9)
    # piecewise inputs: the recurrence equals a sequential loop
    tf2 = tf.at[5000:].set(300.0)
    t2 = np.asarray(U.magnet_temperature(tf2, ta, pw, dt, 280.0))
    e = math.exp(-dt / k.magnet_tau_s)
    y, ref = 280.0, []
    eq = k.magnet_fluid_share * np.asarray(tf2) + (1 - k.magnet_fluid_share) * 250 + k.magnet_r_th_k_per_w * 0.05
    for q in eq[:6000]:
        ref.append(y)
        y = e * y + (1 - e) * q
    np.testing.assert_allclose(t2[:6000], ref, rtol=1e-10)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_excess_integral_equals_the_sum_over_every_threshold(dtype):
    # samples below the grid, above its top, exactly on grid points, and masked ones (hot padding)
    g = np.asarray(U.MAGNET_T0_GRID_K)
    rng = np.random.default_rng(3)
    t = np.concatenate([rng.uniform(270.0, 420.0, 20000), g[[0, 7, -1]], np.full(500, 450.0)])
    valid = np.ones(t.shape, bool)
    valid[-500:] = False
    t_d = np.asarray(jnp.asarray(t, dtype), np.float64)
    ref = 0.1 * np.sum(np.where(valid[:, None], np.maximum(t_d[:, None] - g[None, :], 0.0), 0.0), axis=0)
    out = np.asarray(jax.jit(lambda x, v: U.excess_integral(x, v, U.MAGNET_T0_GRID_K, 0.1))(
        jnp.asarray(t, dtype), jnp.asarray(valid)))
    # float32: the sums of ~2e4 terms, relative ~1e-6; float64 to round-off
    rtol = 1e-12 if dtype == jnp.float64 else 2e-6
    np.testing.assert_allclose(out, ref, rtol=rtol, atol=rtol * ref.max() * 1e-3)
    assert ref[-1] > 0 and ref[0] > 10 * ref[-1]  # thresholds both crossed often and rarely
    with pytest.raises(ValueError, match="uniform"):
        U.excess_integral(jnp.asarray(t), jnp.asarray(valid), (290.0, 300.0, 305.0), 0.1)


def test_demagnetization_scales_torque_constants():
    p = nominal(jnp.float64)
    d = 0.1
    q = FLT.apply_faults(p, FLT.FaultState(jnp.zeros(2), jnp.asarray([d, 0.0]), jnp.zeros(2), jnp.zeros(2)))
    tm0 = jax.tree.map(lambda a: a[0], p.actuators.torque_motor)
    tm1 = jax.tree.map(lambda a: a[0], q.actuators.torque_motor)
    kt0, km0 = torque_motor.torque_constants(tm0, 313.15)
    kt1, km1 = torque_motor.torque_constants(tm1, 313.15)
    assert float(kt1 / kt0) == pytest.approx(1 - d, rel=1e-12)
    assert float(km1 / km0) == pytest.approx((1 - d) ** 2, rel=1e-12)
    assert float(q.actuators.torque_motor.demag[1]) == float(p.actuators.torque_motor.demag[1])


def test_loss_of_control_default_matches_the_model():
    p = nominal(jnp.float64)
    d_loc = DM.loss_of_control_demag(p, grid=np.array([0.0, 0.1, 0.12, 0.14]))
    assert d_loc == pytest.approx(DM.DEFAULTS["critical"][0], rel=0.05)
    v = DM.rod_speed_at_limit(p, jnp.asarray([0.0, d_loc]))
    assert float(v[0]) > 0.1 and float(v[1]) == pytest.approx(0.1, rel=0.03)


def test_usage_constant_rod_speed_per_amp_matches_the_model():
    from ehsa_jax.responses import valve_static

    p = nominal(jnp.float64)
    _, q = valve_static(p, jnp.asarray([4e-3, 8e-3]))
    k_v = np.asarray(q) / float(p.actuators.hydraulics.piston_area[0]) / np.array([4e-3, 8e-3])
    assert np.all(np.abs(k_v / U.CONSTANTS.rod_speed_per_amp - 1) < 0.06)


# ----------------------------------------------------------------------------------------------
# Gust exceedances, jet pipe


def test_exceedance_excess_on_a_known_signal():
    f = jnp.asarray([0.0, 5.0, 12.0, 7.0, 15.0, 3.0, 11.0, 14.0, 12.0, 0.0, 20.0, 30.0])
    valid = jnp.arange(12) < 11  # the last sample is padding
    out = U.exceedance_excess(f, valid, [10.0, 13.0, 25.0])
    # runs above 10: [12] → 2, [15] → 5, [11, 14, 12] → 4, [20] → 10
    np.testing.assert_allclose(out, [21.0, 2.0 + 1.0 + 7.0, 0.0])
    # at a grid threshold the interpolation is exact
    grid = jnp.asarray(U.GUST_THRESHOLD_GRID_N)
    excess = 1e4 * jnp.exp(-grid / 5e3)
    x = JP.flight_offset(excess, grid[3], 1e9)
    assert float(x) == pytest.approx(float(excess[3]) / 1e9, rel=1e-10)


def _excess_by_runs(f, valid, thresholds):
    """Σ over maximal runs of (valid and F > F_th) of max(F) − F_th, sample by sample."""
    out = []
    for th in thresholds:
        total, peak = 0.0, None
        for x, ok in zip(f, valid):
            if ok and x > th:
                peak = x - th if peak is None else max(peak, x - th)
            elif peak is not None:
                total, peak = total + peak, None
        out.append(total + (peak or 0.0))
    return np.asarray(out)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 9, 64, 1001])
def test_exceedance_excess_equals_a_run_by_run_sum(n):
    rng = np.random.default_rng(n)
    f = 3.0 * rng.normal(size=n)
    valid = rng.random(n) > 0.15
    thresholds = [-1.0, 0.0, 0.7, 2.5, 50.0]
    out = U.exceedance_excess(jnp.asarray(f), jnp.asarray(valid), thresholds)
    np.testing.assert_allclose(out, _excess_by_runs(f, valid, thresholds), rtol=1e-12, atol=1e-12)


def test_jet_offset_null_bias_and_critical_offset():
    p = nominal(jnp.float64)
    x0 = 5e-6
    q = FLT.apply_faults(p, FLT.FaultState(jnp.zeros(2), jnp.zeros(2), jnp.asarray([x0, 0.0]), jnp.zeros(2)))
    assert float(q.actuators.first_stage.x_j0[0]) == pytest.approx(float(p.actuators.first_stage.x_j0[0]) + x0)
    i_nb = JP.null_bias_current(p, x0)
    # closed form at null: x_j = 0 → θ = −x_j0/r_j, K_t i = (K_a − K_m + r_f² k_w) (−θ)
    tm = jax.tree.map(lambda a: a[0], p.actuators.torque_motor)
    fs = jax.tree.map(lambda a: a[0], p.actuators.first_stage)
    kt, km = torque_motor.torque_constants(tm, 313.15)
    ref = -float((fs.k_flexure - km + fs.r_f**2 * fs.k_w) * x0 / (fs.r_j * kt))
    assert i_nb == pytest.approx(ref, rel=0.06)
    x_c = JP.critical_offset(p, grid_m=np.array([19e-6, 21e-6, 23e-6]))
    assert x_c == pytest.approx(JP.DEFAULTS["critical_m"][0], rel=0.03)
    assert abs(JP.null_bias_current(p, x_c)) == pytest.approx(float(p.controller.integ_limit), rel=0.02)
    # inside the model's valid range: the x_j0 field range and the nozzle stop
    assert x_c < float(p.actuators.first_stage.x_j_max[0]) and x_c < 1e-4


def _magnets(p, factors):
    """``p`` with each actuator's magnet MMF scaled by ``factors`` ``(2,)``."""
    from ehsa_jax import paths

    path = "actuator.torque_motor.mmf_magnet"
    return paths.set(p, path, paths.get(p, path) * jnp.asarray(factors, p.dtype))


def test_critical_sizes_are_those_of_each_units_own_valve():
    """The magnet's ±3 % band moves the null bias per µm of jet offset by ≈ ∓38 % (the net
    stiffness is a difference) and the current-limit flow by ±3 %: a stronger magnet needs a
    larger offset to reach the integrator authority and a deeper demagnetization to lose control.
    Each actuator's critical size is computed on its own valve and meets its own criterion."""
    p = nominal(jnp.float64)
    q = _magnets(p, [1.03, 0.97])
    limit = float(p.controller.integ_limit)
    x_n = JP.critical_offset(p)
    x_strong, x_weak = JP.critical_offset(q, 0), JP.critical_offset(q, 1)
    assert x_strong > 1.25 * x_n and x_weak < x_n / 1.25
    for j, x in enumerate((x_strong, x_weak)):
        assert abs(JP.null_bias_current(q, x, actuator=j)) == pytest.approx(limit, rel=0.005)
        assert JP.JetPipeDistortion.unit_critical(q, j) == x
    d_n = DM.loss_of_control_demag(p)
    d_strong, d_weak = DM.loss_of_control_demag(q, actuator=0), DM.loss_of_control_demag(q, actuator=1)
    # rod speed at the current limit ∝ M0 (1 − D): (1 ± 0.03)(1 − D) = 1 − D_nominal
    assert d_strong == pytest.approx(1 - (1 - d_n) / 1.03, abs=0.01)
    assert d_weak == pytest.approx(1 - (1 - d_n) / 0.97, abs=0.01)
    for j, d in enumerate((d_strong, d_weak)):
        v = DM.rod_speed_at_limit(q, jnp.asarray([d]), 313.15, j)
        assert float(v[0]) == pytest.approx(0.1, rel=0.03)
    assert FLT.SpringCrack.unit_critical(q, 0) is None and FLT.RodEndWear.unit_critical(q, 0) is None
    # the modes the [faults] table lets take a per-unit critical size are those whose law has one
    from ehsa_jax.faults.config import UNIT_CRITICAL_MODES
    from ehsa_jax.faults.models import CLASSES

    assert UNIT_CRITICAL_MODES == {m for m, c in CLASSES.items() if c.unit_critical.__func__ is not
                                   FLT.AbstractFault.unit_critical.__func__}


def test_sampled_carriers_get_their_own_critical_size_given_the_fleet():
    p = nominal(jnp.float64)
    units = [_magnets(p, f) for f in ([1.02, 1.0], [1.0, 1.0], [0.98, 1.0])]
    fleet = jax.tree.map(lambda *xs: jnp.stack(xs), *units)
    spec = FLT.parse_faults({"jet_pipe": {"aircraft": [1, 3], "actuator": "1"},
                             "demagnetization": {"aircraft": [2], "actuator": "1", "critical_source": "constant"}},
                            n_aircraft=3)
    assert spec.mode("jet_pipe").critical_source == "unit"
    m = FLT.sample_fault_models(jax.random.key(3), spec, 3, jnp.float64, fleet)
    crit = np.asarray(m.jet_pipe.critical)
    assert crit[0, 0] == JP.critical_offset(units[0], 0) and crit[2, 0] == JP.critical_offset(units[2], 0)
    assert crit[0, 0] > crit[2, 0]
    c_jet, c_demag = JP.DEFAULTS["critical_m"][0], DM.DEFAULTS["critical"][0]
    assert np.all(crit[1] == c_jet) and np.all(crit[:, 1] == c_jet)  # not carriers
    assert np.all(np.asarray(m.demagnetization.critical) == c_demag)  # critical_source = "constant"
    plain = FLT.sample_fault_models(jax.random.key(3), spec, 3, jnp.float64)
    assert np.all(np.asarray(plain.jet_pipe.critical) == c_jet)
    # everything else is the same draw
    same = eqx.tree_at(lambda t: t.jet_pipe.critical, m, plain.jet_pipe.critical)
    assert all(bool(jnp.array_equal(u, v)) for u, v in zip(jax.tree.leaves(same), jax.tree.leaves(plain)))


# ----------------------------------------------------------------------------------------------
# Rod-end wear


def test_archard_wear_linear_in_load_times_sliding(flight):
    fl, s = flight
    cur = U.valve_current(fl, s)
    w = U.bearing_work(cur, s, 0)
    cur2 = dict(cur, f_load=2.0 * cur["f_load"])
    w2 = U.bearing_work(cur2, s, 0)
    assert float(w2[0]) == pytest.approx(2 * float(w[0]), rel=1e-12) and float(w2[1]) == float(w[1])
    cur3 = dict(cur, x_slow=3.0 * cur["x_slow"], amp_event=3.0 * cur["amp_event"])
    assert float(U.bearing_work(cur3, s, 0)[0]) == pytest.approx(3 * float(w[0]), rel=1e-12)
    # Σ |F| R_b |Δψ| by hand
    slow = np.abs(np.diff(np.asarray(cur["x_slow"]), append=float(cur["x_slow"][-1])))
    ev = 2 * np.abs(np.asarray(cur["amp_event"])).sum(axis=0)  # slots (M, N)
    ref = np.sum(np.abs(np.asarray(cur["f_load"])) * U.CONSTANTS.bearing_radius_m * (slow + ev) / s.loads.lever_arm_m)
    assert float(w[0]) == pytest.approx(ref, rel=1e-10)
    inc = BL.wear_increment(jnp.asarray([1.0, 2.0, 4.0]), 1e-14, 6.4e-4)
    np.testing.assert_allclose(inc, 2e-14 * np.array([1.0, 2.0, 4.0]) / 6.4e-4, rtol=1e-12)


def test_backlash_sets_the_free_play():
    p = nominal(jnp.float64)
    b = 2.0e-4
    q = FLT.apply_faults(p, FLT.FaultState(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), jnp.asarray([0.0, b])))
    me = jax.tree.map(lambda a: a[1], q.actuators.mechanics)
    b_tot = float(me.backlash)
    assert b_tot == pytest.approx(float(p.actuators.mechanics.backlash[1]) + b)
    inside = mechanics.connection_force(me, jnp.asarray(0.4 * b_tot), 0.0, 0.0, 0.0)
    outside = mechanics.connection_force(me, jnp.asarray(0.5 * b_tot + 1e-5), 0.0, 0.0, 0.0)
    assert abs(float(inside)) < 1e-3 * float(me.k_sa) * 1e-5
    assert float(outside) == pytest.approx(float(me.k_sa) * 1e-5, rel=0.05)


def test_lives_of_rod_end_wear_span_8000_to_20000_fh():
    c = FLT.parse_faults(None).mode("backlash").constants
    sig = math.log(c["wear_coeff_spread"])
    w_per_flight, fh = 4572.0, 5.0  # default scenario: mean bearing work per actuator and 5-h flight [N m]
    area = c["bearing_diameter_m"] * c["bearing_width_m"]

    def life(k):
        return (c["limit_m"] - 0.5 * c["size0_max_m"]) / float(BL.wear_increment(w_per_flight, k, area)) * fh

    lo, hi = life(c["wear_coeff"] * math.exp(1.645 * sig)), life(c["wear_coeff"] * math.exp(-1.645 * sig))
    assert 7000 < lo < 9000 and 18000 < hi < 22000


# ----------------------------------------------------------------------------------------------
# More usage, more growth


def test_flight_measures_only_the_groups_asked_for(flight, measures):
    fl, s = flight
    _, full = measures
    assert FLT.usage_measures(["backlash"]) == ("bearing",)
    assert FLT.usage_measures(["jet_pipe", "crack"]) == ("spring", "gust")
    assert FLT.usage_measures(FLT.MODES) == U.MEASURES
    part = jax.jit(lambda f: U.flight_measures(f, s, 0, measures=("bearing", "gust")))(fl)
    assert set(part) == set(full)
    for key in ("bearing_work_nm", "gust_excess_n"):
        np.testing.assert_allclose(part[key], full[key], rtol=1e-12)
        assert np.all(np.asarray(full[key]) >= 0) and float(jnp.sum(full[key])) > 0
    for key in ("spring_cycles", "spring_range_sum_a", "magnet_excess_ks", "magnet_temp_max_k"):
        assert part[key].shape == full[key].shape and not np.any(np.asarray(part[key]))
        assert np.any(np.asarray(full[key]))
    with pytest.raises(ValueError, match="unknown usage measures.*allowed: spring, magnet, gust, bearing"):
        U.flight_measures(fl, s, 0, measures=("wear",))


def test_more_usage_grows_each_fault_more(flight, measures):
    fl, s = flight
    f, base = measures
    u = fl.usage
    # more large commands (the same flight key, a larger share of large commands)
    s_large = dataclasses.replace(s, commands=dataclasses.replace(s.commands, large_fraction=0.2))
    fl_large = jax.jit(lambda k: S.sample_flight(k, s_large, jnp.float64))(jax.random.key(11))
    assert int(jnp.sum(fl_large.usage.n_cmd_large)) > 1.5 * int(jnp.sum(u.n_cmd_large))
    more = {
        "crack_m": jax.jit(lambda fl: U.flight_measures(fl, s_large, 0))(fl_large),
        "demag": eqx.tree_at(lambda x: x.usage.temp_fluid_k, fl, u.temp_fluid_k + 5.0 * u.valid.astype(jnp.float64)),
        "jet_offset_m": eqx.tree_at(lambda x: x.usage.f_dist_n, fl, 1.5 * u.f_dist_n),
        "backlash_m": eqx.tree_at(lambda x: x.usage.k_load_n_per_m, fl, 2.0 * u.k_load_n_per_m),
    }
    spec = FLT.parse_faults({"exclusive": False, **{m: {"aircraft": [1], "actuator": "1"} for m in FLT.MODES}})
    models = jax.tree.map(lambda a: a[0], FLT.sample_fault_models(jax.random.key(0), spec, 1, jnp.float64))
    models = eqx.tree_at(lambda m: (m.demagnetization.t0_k, m.jet_pipe.threshold_n), models,
                         (jnp.full(2, 295.0), jnp.full(2, 1.2e3)))
    start = FLT.FaultState(jnp.full(2, 3e-5), jnp.full(2, 0.02), jnp.full(2, 1e-6), jnp.full(2, 1e-5))
    onset = jnp.asarray(max(int(jnp.max(getattr(models, n).onset_flight)) for n in FLT.MODES) + 1)
    g0 = FLT.grow(models, start, None, base, onset)
    for name, fl2 in more.items():
        g1 = FLT.grow(models, start, None, fl2 if isinstance(fl2, dict) else f(fl2), onset)
        d0 = float(getattr(g0, name)[0] - getattr(start, name)[0])
        d1 = float(getattr(g1, name)[0] - getattr(start, name)[0])
        assert d0 > 0 and d1 > 1.2 * d0, name


# ----------------------------------------------------------------------------------------------
# Models, growth schedule, status, sampling, config


def test_t_vars_come_from_fault_state():
    assert io.T_VARS is FLT.T_VARS
    assert FLT.T_VARS == FLT.FaultState.zeros((2,), jnp.float32).names == ("crack_m", "demag", "jet_offset_m", "backlash_m")


def test_grow_onset_and_status():
    spec = FLT.parse_faults({"crack": {"aircraft": [1], "actuator": "2", "onset_min_flight": 3, "onset_max_flight": 3}})
    models = jax.tree.map(lambda a: a[0], FLT.sample_fault_models(jax.random.key(1), spec, 1, jnp.float64))
    z = FLT.FaultState(*(jnp.zeros(2),) * 4)
    b = U.N_RANGE_BINS
    usage = dict(spring_cycles=jnp.zeros((2, b)).at[:, -5].set(300.0),
                 spring_range_sum_a=jnp.zeros((2, b)).at[:, -5].set(300.0 * 8e-3),
                 magnet_excess_ks=jnp.full((2, len(U.MAGNET_T0_GRID_K)), 1e6),
                 gust_excess_n=jnp.full((len(U.GUST_THRESHOLD_GRID_N),), 1e8),
                 bearing_work_nm=jnp.full((2,), 1e8))
    grow = jax.jit(FLT.grow)
    f2 = grow(models, z, None, usage, jnp.asarray(2))
    assert all(float(jnp.max(jnp.abs(getattr(f2, n)))) == 0.0 for n in FLT.T_VARS)
    f3 = grow(models, f2, None, usage, jnp.asarray(3))
    assert float(f3.crack_m[1]) == float(models.crack.size0[1]) and float(f3.crack_m[0]) == 0.0
    assert float(f3.demag[1]) == 0.0 and float(f3.backlash_m[1]) == 0.0  # absent modes never grow
    f4 = grow(models, f3, None, usage, jnp.asarray(4))
    assert float(f4.crack_m[1]) > float(f3.crack_m[1])
    assert FLT.grow(models, f3, None, usage, jnp.asarray(4)).crack_m[1] == pytest.approx(float(f4.crack_m[1]), rel=1e-12)
    st = FLT.fault_status(models, f4)
    assert st["health"].tolist() == [0, 1] and not bool(st["failed"].any())
    a_fail = models.crack.failure_fraction * float(models.crack.critical[1])
    for a, failed in ((0.999 * a_fail, False), (1.001 * a_fail, True)):
        st = FLT.fault_status(models, eqx.tree_at(lambda f: f.crack_m, f4, jnp.asarray([0.0, a])))
        assert bool(st["failed"][1, 0]) is failed and int(st["health"][1]) == (2 if failed else 1)
        assert float(st["size_pct"][1, 0]) == pytest.approx(100 * a / float(models.crack.critical[1]))


@pytest.mark.parametrize("mode,size", [("demagnetization", 0.124), ("jet_pipe", 21.3e-6), ("backlash", 0.3e-3)])
def test_failure_fires_at_the_stated_size(mode, size):
    spec = FLT.parse_faults({mode: {"aircraft": [1], "actuator": "both"}})
    models = jax.tree.map(lambda a: a[0], FLT.sample_fault_models(jax.random.key(2), spec, 1, jnp.float64))
    m = getattr(models, mode)
    frac = {"demagnetization": 0.8, "jet_pipe": 1.0, "backlash": 1.0}[mode]
    assert m.failure_fraction == frac and float(m.critical[0]) == pytest.approx(size)
    z = FLT.FaultState(*(jnp.zeros(2),) * 4)
    f = eqx.tree_at(lambda s: getattr(s, m.field), z, jnp.asarray([0.999, 1.001]) * frac * size)
    st = FLT.fault_status(models, f)
    assert st["failed"][:, FLT.MODES.index(mode)].tolist() == [False, True]


def test_sampling_is_deterministic_and_assigns_as_configured():
    spec = FLT.parse_faults({m: {"count": 3} for m in FLT.MODES[:3]}, n_aircraft=10)
    a = FLT.sample_fault_models(jax.random.key(5), spec, 10, jnp.float64)
    b = FLT.sample_fault_models(jax.random.key(5), spec, 10, jnp.float64)
    c = FLT.sample_fault_models(jax.random.key(6), spec, 10, jnp.float64)
    assert all(bool(jnp.array_equal(u, v)) for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert not all(bool(jnp.array_equal(u, v)) for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(c)))
    per_aircraft = np.asarray(a.present.any(axis=1))  # (A, 4)
    assert per_aircraft.sum(axis=0).tolist() == [3, 3, 3, 0]
    assert per_aircraft.sum(axis=1).max() == 1  # one mode at a time
    assert np.asarray(a.present).sum(axis=1).max() == 1  # one actuator per aircraft by default
    onset = np.asarray(a.crack.onset_flight)
    assert onset.min() >= 50 and onset.max() <= 60
    h = FLT.healthy_models(4, jnp.float64)
    assert not bool(h.present.any()) and h.crack.present.shape == (4, 2)
    # the lognormal scatter of the Paris coefficient has the configured median and CV
    spec = FLT.parse_faults({"crack": {"count": 400, "actuator": "both"}}, n_aircraft=400)
    cc = np.asarray(FLT.sample_fault_models(jax.random.key(7), spec, 400, jnp.float64).crack.paris_c).ravel()
    assert np.mean(cc) == pytest.approx(1e-9, rel=0.05) and np.std(cc) / np.mean(cc) == pytest.approx(0.3, rel=0.12)


def test_sampling_is_the_same_with_and_without_float64():
    """The carriers, onsets and constants do not depend on ``jax_enable_x64`` (on in the tests, off
    in the command line): a float32 draw in a fresh process without float64 equals this one."""
    import json
    import subprocess
    import sys

    table = {"crack": {"count": 3}, "jet_pipe": {"count": 2, "actuator": "random"}, "backlash": {"aircraft": [10]}}
    code = (
        "import json, sys, jax, jax.numpy as jnp, numpy as np\n"
        "from ehsa_jax import faults as FLT\n"
        "assert not jax.config.jax_enable_x64\n"
        "spec = FLT.parse_faults(json.loads(sys.argv[1]), n_aircraft=10)\n"
        "m = FLT.sample_fault_models(jax.random.key(11), spec, 10, jnp.float32)\n"
        "print(json.dumps([np.asarray(x).tolist() for x in jax.tree.leaves(m)]))\n")
    out = subprocess.run([sys.executable, "-c", code, json.dumps(table)], capture_output=True, text=True, check=True)
    theirs = json.loads(out.stdout.strip().splitlines()[-1])
    m = FLT.sample_fault_models(jax.random.key(11), FLT.parse_faults(table, n_aircraft=10), 10, jnp.float32)
    ours = [np.asarray(x).tolist() for x in jax.tree.leaves(m)]
    assert np.asarray(m.present).any(axis=2).sum() == 6
    assert ours == theirs


@pytest.mark.parametrize("table,match", [
    ({"crak": {}}, r"faults\.crak: unknown key"),
    ({"crack": {"count": 3, "paris_m": 9.0}}, r"faults\.crack\.paris_m = 9\.0: allowed range"),
    ({"crack": {}}, r"faults\.crack: missing 'aircraft' or 'count'"),
    ({"crack": {"aircraft": [1, 2]}, "jet_pipe": {"aircraft": [2]}}, r"exclusive"),
    ({"crack": {"count": 11}}, r"faults\.crack\.count = 11: allowed range"),
    ({"crack": {"aircraft": [0]}}, r"faults\.crack\.aircraft = 0"),
    ({"crack": {"count": 1, "actuator": "left"}}, r"faults\.crack\.actuator = 'left'"),
    ({"crack": {"count": 1, "size0_min_m": 3e-5}}, r"faults\.crack\.size0_min_m = 3e-05 exceeds size0_max_m"),
    ({"onset_min_flight": 70}, r"faults\.onset_min_flight = 70 exceeds onset_max_flight = 60"),
    ({"jet_pipe": {"count": 1, "critical_source": "fleet"}}, r"faults\.jet_pipe\.critical_source = 'fleet': allowed"),
    ({"crack": {"count": 1, "critical_source": "unit"}}, r"faults\.crack\.critical_source: unknown key"),
])
def test_bad_fault_tables_raise_config_errors(table, match):
    with pytest.raises(ConfigError, match=match):
        FLT.parse_faults(table, n_aircraft=10)


def test_several_modes_allowed_when_not_exclusive():
    spec = FLT.parse_faults({"exclusive": False, "crack": {"aircraft": [1, 2]}, "jet_pipe": {"aircraft": [2]}})
    m = FLT.sample_fault_models(jax.random.key(0), spec, 3, jnp.float64)
    assert np.asarray(m.present.any(axis=1))[1].tolist() == [True, False, True, False]


# ----------------------------------------------------------------------------------------------
# FMECA


def test_fmeca_scores_and_ranks():
    assert [fmeca.defect_rate_score(r, [1e-6, 1e-7, 1e-8]) for r in (2e-6, 5e-7, 5e-8, 5e-9)] == [4, 3, 2, 1]
    rows = fmeca.fmeca_table()
    names = [r["name"] for r in rows]
    assert set(FLT.MODES) <= set(names)
    totals = [r["total"] for r in rows]
    assert totals == sorted(totals, reverse=True) and [r["rank"] for r in rows] == list(range(1, len(rows) + 1))
    bl = next(r for r in rows if r["name"] == "backlash")
    assert bl["scores"] == dict(defect_rate=4, severity=4, testability=3, replaceability=2) and bl["rank"] == 1
    assert sum(bl["scores"].values()) == bl["total"]
    text = fmeca.format_table(rows)
    assert all(n in text for n in names) and "Table 1" in text


def test_fmeca_bad_file(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text(fmeca.FMECA.read_text().replace("severity = 4", "severity = 5", 1))
    with pytest.raises(ConfigError, match=r"mode\[3\]\.severity = 5"):
        fmeca.load_fmeca(p)
