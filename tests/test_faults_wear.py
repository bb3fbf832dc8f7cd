"""The two wear modes of the servo-valve and the piston seal (ehsa_jax.faults.spool_wear,
ehsa_jax.faults.seal_leakage; docs/model.md §3.6, §3.7): their laws against the analytic integrals,
their effects on the pair's parameters at zero and at critical size, their critical sizes against
the stated failure criteria on the model, the registry's lists, and a small campaign of each flown
to failure."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import fleet, io, validate
from ehsa_jax import faults as FLT
from ehsa_jax.config import load_toml, nominal
from ehsa_jax.faults import config as FC
from ehsa_jax.faults import models as FM
from ehsa_jax.faults import registry as R
from ehsa_jax.faults import seal_leakage as SL
from ehsa_jax.faults import spool_wear as SW
from ehsa_jax.faults import usage as U
from ehsa_jax.fleet import dataset as DS
from ehsa_jax.phm import usage_laws as UL

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "data" / "small_campaign.toml"


def _one(mode: str, dtype=jnp.float64, **constants):
    """The fault model of one aircraft carrying ``mode`` on both actuators, onset at flight 0."""
    spec = FC.parse_faults({"onset_min_flight": 0, "onset_max_flight": 0,
                            mode: dict(aircraft=[1], actuator="both", **constants)}, n_aircraft=1)
    models = FLT.sample_fault_models(jax.random.key(3), spec, 1, dtype)
    return getattr(jax.tree.map(lambda a: a[0], models), mode)


def _fly(model, usage: dict, n: int):
    """Sizes after flights 0..n-1 with the same usage each flight, ``(n, 2)``."""
    faults = FLT.FaultState.zeros((2,), jnp.float64)
    out = []
    for f in range(n):
        size = model.step(faults, usage, jnp.int32(f))
        faults = FLT.FaultState._make(faults.names, [size if n_ == model.field else getattr(faults, n_)
                                                    for n_ in faults.names])
        out.append(np.asarray(size))
    return np.stack(out)


# ----------------------------------------------------------------------------------------------
# Spool: erosion of the metering edges


def test_edge_radius_grows_as_the_root_of_the_passed_volume():
    """Without the null leakage, r_n² = r_0² + n K V for the same volume V every flight (flight 0: the
    onset, r_0); with it, the per-flight law follows the ODE d(r²)/df = K (V + q_0 c_eff(r)/c_0 T)."""
    from scipy.integrate import solve_ivp

    m = _one("spool_wear")
    v = jnp.asarray([0.11, 0.0])  # m³: active and standby valve
    r = _fly(m, {"valve_volume_m3": v, "valve_on_s": jnp.zeros(2)}, 400)
    n = np.arange(400)[:, None]
    expect = np.sqrt(np.asarray(m.size0) ** 2 + n * np.asarray(m.coeff) * np.asarray(v))
    np.testing.assert_allclose(r, expect, rtol=1e-12)
    c = FC.default_constants("spool_wear")
    k_median = c["erosion_ratio_m3_per_kg"] * c["contamination_kg_m3"] / (2.0 * (1.0 - math.pi / 4.0) * c["port_width_m"])
    # the drawn coefficients scatter lognormally about the median K = ε c_m / (2 (1 − π/4) w)
    assert np.all(np.abs(np.log(np.asarray(m.coeff) / k_median)) < 4.0 * math.log(c["erosion_spread"]))
    t_on = 18360.0  # s: a 5-h flight with its taxi
    r = _fly(m, {"valve_volume_m3": v, "valve_on_s": jnp.full(2, t_on)}, 2001)
    q0, c0 = c["null_leak_m3_s"], c["clearance_m"]
    for j in range(2):
        kk, vv = float(m.coeff[j]), float(v[j])

        def rhs(_, y):
            rr = math.sqrt(y[0])
            return [kk * (vv + q0 * float(SW.effective_clearance(c0, rr)) / c0 * t_on)]

        sol = solve_ivp(rhs, (0.0, 2000.0), [float(m.size0[j]) ** 2], rtol=1e-10, atol=1e-24, t_eval=[500.0, 2000.0])
        # one explicit step per flight against the exact integral: within 2e-4 of the radius (measured
        # 1.7e-4 after 2000 flights; the leakage feedback alone moves it by 20 %)
        np.testing.assert_allclose(r[[500, 2000], j], np.sqrt(sol.y[0]), rtol=2e-4)
    assert r[2000, 0] > r[2000, 1] > r[1, 1]  # the active valve wears faster; both wear


def test_effective_clearance_is_the_distance_to_the_rounded_edge():
    c = 5.0e-6
    r = np.linspace(0.0, 20e-6, 81)
    ce = np.asarray(SW.effective_clearance(jnp.asarray(c), jnp.asarray(r)))
    assert ce[0] == c  # exactly: a valve without wear keeps its parameters
    assert np.all(np.diff(ce) > 0)
    # brute force: the nearest point of the arc (centre (−r, −r), radius r) to the sleeve corner (0, c)
    for rr, got in zip(r[1::10], ce[1::10]):
        phi = np.linspace(0.0, np.pi / 2.0, 200001)
        pts = np.stack([-rr + rr * np.sin(phi), -rr + rr * np.cos(phi)], axis=1)
        assert got == pytest.approx(np.min(np.hypot(pts[:, 0], pts[:, 1] - c)), rel=1e-7)
    # far past the clearance: (√2 − 1) r + c / √2
    big = float(SW.effective_clearance(c, 1e-3))
    assert big == pytest.approx((math.sqrt(2.0) - 1.0) * 1e-3 + c / math.sqrt(2.0), rel=1e-4)
    # the closed-form critical radius is the root of c_eff = k c: 3 c for k = 2
    assert SW.critical_radius(c, 2.0) == pytest.approx(3.0 * c, rel=1e-12)
    for k in (1.2, 2.0, 3.5):
        assert float(SW.effective_clearance(c, SW.critical_radius(c, k))) == pytest.approx(k * c, rel=1e-12)
    with pytest.raises(ValueError, match="must exceed 1"):
        SW.critical_radius(c, 1.0)


@pytest.fixture(scope="module")
def p64():
    return nominal(jnp.float64)


def test_spool_wear_effect_on_the_valve_at_zero_and_at_critical_size(p64):
    """At r = 0 the pair is unchanged; at the unit's critical radius its null leakage is twice the new
    valve's and its pressure gain below the 30 % p_s per % rated current of the requirement; the
    pressure gain falls monotonically with the wear."""
    same = SW.SpoolEdgeWear.effect(p64, jnp.zeros(2))
    for u, v in zip(jax.tree.leaves(same), jax.tree.leaves(p64)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    rc = SW.SpoolEdgeWear.unit_critical(p64, 0)
    assert rc == pytest.approx(3.0 * float(p64.actuators.metering.clearance[0]), rel=1e-12)
    worn = SW.SpoolEdgeWear.effect(p64, jnp.asarray([rc, 0.0]))
    assert float(worn.actuators.metering.clearance[1]) == float(p64.actuators.metering.clearance[1])
    # null leakage: the flow of edge AT at null with chamber 1 at p_s (hand formula of docs/model.md §1.5)
    q = [abs(float(validate.hand_metering_flow(pp, 0.0, validate.R.P_S))) for pp in (p64, worn)]
    assert q[1] / q[0] == pytest.approx(SW.LEAK_RATIO, rel=1e-3)
    gains = [validate.pressure_gain(SW.SpoolEdgeWear.effect(p64, jnp.asarray([f * rc, 0.0])))["slope"]
             for f in (0.0, 0.3, 1.0)]
    assert gains[0] > 30.0 > gains[1] > gains[2] and gains[2] == pytest.approx(19.5, abs=1.0)


def test_spool_null_leakage_constant_is_the_nominal_valve():
    """q_0 of the law's table: both paths of the nominal valve at null, each two edges of C_d w c_r in
    series over p_s − p_r, Q = 2 C_d w c_r √((p_s − p_r)/ρ) (docs/model.md §1.5), at 40 °C."""
    p = nominal(jnp.float64)
    a = jax.tree.map(lambda x: x[0], p.actuators)
    rho = float(p.fluid.rho_ref) * (1.0 - float(p.fluid.expansion) * (validate.R.TEMP - float(p.fluid.temp_ref)))
    q0 = 2.0 * float(a.metering.cd) * float(a.metering.width) * float(a.metering.clearance) * math.sqrt(
        (validate.R.P_S - validate.R.P_R) / rho)
    c = FC.default_constants("spool_wear")
    assert c["null_leak_m3_s"] == pytest.approx(q0, rel=0.01)
    assert c["clearance_m"] == float(a.metering.clearance) and c["port_width_m"] == float(a.metering.width)


# ----------------------------------------------------------------------------------------------
# Piston seal


def test_seal_wear_grows_linearly_with_the_load_travel():
    """h_n = h_0 + n k_s r_h/(R_b A_p) W for the same bearing work W every flight."""
    m = _one("seal_leakage")
    w = jnp.asarray([4600.0, 120.0])
    h = _fly(m, {"bearing_work_nm": w}, 300)
    c = FC.default_constants("seal_leakage")
    scale = c["horn_radius_m"] / (U.CONSTANTS.bearing_radius_m * c["piston_area_m2"])
    np.testing.assert_allclose(np.asarray(m.travel_scale), scale, rtol=1e-12)
    expect = np.asarray(m.size0) + np.arange(300)[:, None] * np.asarray(m.wear_coeff) * scale * np.asarray(w)
    np.testing.assert_allclose(h, expect, rtol=1e-12)


def test_seal_gap_conductance_and_effect(p64):
    h = np.array([0.0, 5e-6, 10e-6, 20e-6])
    k = np.asarray(SL.gap_conductance(jnp.asarray(h)))
    g = SL.GAP
    np.testing.assert_allclose(k, np.pi * g.bore_m * h**3 / (12.0 * g.viscosity_pa_s * g.land_m), rtol=1e-12)
    assert k[0] == 0.0 and np.all(np.diff(k) > 0)
    same = SL.SealWear.effect(p64, jnp.zeros(2))
    for u, v in zip(jax.tree.leaves(same), jax.tree.leaves(p64)):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    worn = SL.SealWear.effect(p64, jnp.asarray([0.0, 10e-6]))
    np.testing.assert_allclose(np.asarray(worn.actuators.hydraulics.leak_internal),
                               np.asarray(p64.actuators.hydraulics.leak_internal) + [0.0, k[2]], rtol=1e-12)


def test_seal_critical_wear_takes_the_stall_force_to_the_requirement(p64):
    """The nominal pair's stall force is ≈ A (p_s − p_r) new, falls with the leakage, and meets the
    180 kN requirement at the table's critical wear (the number `critical_wear` computes)."""
    area = float(p64.actuators.hydraulics.piston_area[0])
    f0 = SL.stall_force(p64, 0.0)
    assert 0.97 * area * (validate.R.P_S - validate.R.P_R) < f0 <= area * (validate.R.P_S - validate.R.P_R)
    forces = [SL.stall_force(p64, k) for k in (1e-13, 1e-12, 1e-11, 3e-11)]
    assert np.all(np.diff(forces) < 0) and forces[0] <= f0
    hc = SL.critical_wear(p64)
    assert FC.default_constants("seal_leakage")["critical_m"] == pytest.approx(hc, rel=0.01)
    assert SL.stall_force(p64, float(SL.gap_conductance(hc))) == pytest.approx(SL.REQUIRED_STALL_N, rel=2e-3)
    assert SL.SealWear.unit_critical(p64, 1) == pytest.approx(hc, rel=1e-9)  # the two nominal actuators are alike


# ----------------------------------------------------------------------------------------------
# Registry


def test_the_registry_lists_the_six_modes():
    assert R.BUILTIN[4:] == ("spool_wear", "seal_leakage") and FC.MODES == R.BUILTIN
    assert io.T_VARS[4:] == ("edge_radius_m", "seal_wear_m")
    assert DS.pct_vars()[4:] == ("edge_radius_pct", "seal_wear_pct")
    assert FLT.usage_measures(["spool_wear"]) == ("valve",) and FLT.usage_measures(["seal_leakage"]) == ("bearing",)
    assert UL.MEASURE_OF["spool_wear"] == ("ob_valve_volume_m3", "ob_valve_on_s")
    assert UL.MEASURE_OF["seal_leakage"] == ("ob_bearing_work_nm",)
    assert {"seal_leakage", "spool_wear"} <= FC.UNIT_CRITICAL_MODES
    assert FC.DEFAULT_CRITICAL_SOURCE["seal_leakage"] == "constant" and FC.DEFAULT_CRITICAL_SOURCE["spool_wear"] == "unit"


def test_the_first_four_modes_draw_as_before():
    """The four original modes' keys are one split into four, whatever follows them; the later
    modes' come from fold_in (docs/design.md, "Fault modes: the registry")."""
    key = jax.random.key(11)
    keys = FM._mode_keys(key, len(FC.MODES))
    ref = jax.random.split(key, 4)
    for j in range(4):
        np.testing.assert_array_equal(jax.random.key_data(keys[j]), jax.random.key_data(ref[j]))
    for j in range(4, len(FC.MODES)):
        np.testing.assert_array_equal(jax.random.key_data(keys[j]), jax.random.key_data(jax.random.fold_in(key, j)))


# ----------------------------------------------------------------------------------------------
# A small campaign of each, flown to failure


def test_a_small_campaign_of_each_wear_mode_flies_to_failure():
    """tests/data/small_campaign.toml with the spool wear on aircraft 1 and the seal wear on aircraft 2
    (actuator 1 each, onset after flight 0, ACCELERATED laws): the recorded sizes follow the laws from
    the flight table's own usage columns, and both aircraft fail within the campaign."""
    doc = load_toml(SMALL)
    doc["faults"] = {"onset_min_flight": 0, "onset_max_flight": 0,
                     "spool_wear": {"aircraft": [1], "actuator": "1", "size0_min_m": 2.0e-6, "size0_max_m": 2.0e-6,
                                    "erosion_ratio_m3_per_kg": 8.0e-9, "erosion_spread": 1.0},
                     "seal_leakage": {"aircraft": [2], "actuator": "1", "size0_min_m": 10e-6, "size0_max_m": 10e-6,
                                      "wear_coeff": 4.0e-12, "wear_coeff_spread": 1.0},
                     "campaign": [{"name": "wear", "modes": ["spool_wear", "seal_leakage"], "max_flights": 10}]}
    cfg, nominal_ = fleet.parse_campaign(doc, SMALL.parent)
    ds = fleet.run_campaign(cfg, nominal_, None, progress=False, campaign="wear").dataset
    assert ds.attrs["usage_measures"] == "bearing,valve"
    f = ds.flights
    unit = np.asarray(f["unit"])
    c_sw = dict(FC.default_constants("spool_wear"), erosion_ratio_m3_per_kg=8.0e-9)
    k = c_sw["erosion_ratio_m3_per_kg"] * c_sw["contamination_kg_m3"] / (2.0 * (1.0 - math.pi / 4.0) * c_sw["port_width_m"])
    one = unit == 1
    vol = np.diff(np.concatenate([[0.0], np.asarray(f["acc_valve_volume_m3_1"], np.float64)[one]]))
    on_s = np.diff(np.concatenate([[0.0], np.asarray(f["acc_valve_on_s_1"], np.float64)[one]]))
    r = np.asarray(f["edge_radius_m_1"], np.float64)[one]  # during each flight: after the flights before it
    assert r[0] == 0.0 and r[1] == pytest.approx(2.0e-6, rel=1e-6)
    q0, c0 = c_sw["null_leak_m3_s"], c_sw["clearance_m"]
    expect = [2.0e-6]
    for j in range(1, r.size - 1):  # the law, flight by flight, from the flight table's usage
        rr = expect[-1]
        expect.append(math.sqrt(rr**2 + k * (vol[j] + q0 * float(SW.effective_clearance(c0, rr)) / c0 * on_s[j])))
    np.testing.assert_allclose(r[1:], expect, rtol=2e-5)
    assert np.all(vol[1::2] == 0.0) and np.all(vol[0::2] > 0.0) and np.all(on_s > 0.0)  # actuator 1 active on even flights
    assert np.all(np.asarray(f["edge_radius_m_2"])[one] == 0.0)
    two = unit == 2
    c_sl = FC.default_constants("seal_leakage")
    scale = c_sl["horn_radius_m"] / (U.CONSTANTS.bearing_radius_m * c_sl["piston_area_m2"])
    work = np.diff(np.concatenate([[0.0], np.asarray(f["acc_bearing_work_nm_1"], np.float64)[two]]))
    h = np.asarray(f["seal_wear_m_1"], np.float64)[two]
    assert h[0] == 0.0
    np.testing.assert_allclose(h[1:], 10e-6 + 4.0e-12 * scale * np.concatenate([[0.0], np.cumsum(work[1:-1])]), rtol=2e-5)
    assert set(ds.attrs["failed_aircraft"].split(",")) == {"1", "2"}
    from ehsa_jax.fleet.state import initial

    fleet_params, _ = initial(cfg, nominal_)
    crit_sw = 3.0 * float(fleet_params.actuators.metering.clearance[0, 0])  # the unit's own (critical_source "unit")
    t = np.concatenate([ds.dev.T, ds.test.T])
    a = np.concatenate([ds.dev.A, ds.test.A])
    rec = (a[:, ds.A_var.index("unit")] == 1) & (a[:, ds.A_var.index("actuator")] == 1)
    np.testing.assert_allclose(t[rec, ds.T_var.index("edge_radius_pct")],
                               100.0 * t[rec, ds.T_var.index("edge_radius_m")] / crit_sw, rtol=1e-5)
    last = math.sqrt(r[-1] ** 2 + k * (vol[-1] + q0 * float(SW.effective_clearance(c0, r[-1])) / c0 * on_s[-1]))
    assert r[-1] < crit_sw <= last * (1 + 1e-5)  # failed after its last flight
    assert h[-1] < c_sl["critical_m"] <= (h[-1] + 4.0e-12 * scale * work[-1]) * (1 + 1e-5)
