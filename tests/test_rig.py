"""Virtual test rig: parameter names, tolerance draws, rig file round trip and validation errors."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import calibration as CAL
from ehsa_jax.config import nominal as load_nominal
from ehsa_jax import rig as RG


@pytest.fixture(scope="module")
def nominal():
    return load_nominal(jnp.float64)


def _fake_rig(n_tests=2, n_ticks=20, seed=0):
    rng = np.random.default_rng(seed)
    sig = {c: rng.normal(size=(n_tests, n_ticks, 2)) for c in RG.CHANNELS}
    meta = dict(format=RG.FORMAT, tests=[f"t{k}" for k in range(n_tests)], rate_hz=1000.0,
                sigma={c: 1.0 for c in RG.CHANNELS})
    return RG.RigData(sig, rng.normal(size=(n_tests, n_ticks)), np.zeros((n_tests, n_ticks, 2)),
                      np.array([False, True][:n_tests]), np.zeros(n_tests, np.int64), np.zeros(n_tests), meta)


def test_unit_parameters_are_actuator_1_paths(nominal):
    """The rig's parameters are explicit paths: the unit under test is actuator 1."""
    assert all(n.startswith("actuator[0].") or n.startswith("fluid.") for n in RG.DEFAULT_PARAMS)
    p = RG.apply_values(nominal, {"actuator[0].metering.cd": 0.66, "fluid.bulk_liquid": 1.5e9})
    assert float(p.actuators.metering.cd[0]) == 0.66 and float(p.fluid.bulk_liquid) == 1.5e9
    assert float(p.actuators.metering.cd[1]) == float(nominal.actuators.metering.cd[1])  # actuator 2 untouched
    assert float(p.controller.k_p) == float(nominal.controller.k_p)  # the ECU keeps its gain


@pytest.mark.parametrize("name, match", [
    ("metering.cd", "ambiguous"),  # the old actuator-1 shorthand is refused, not guessed
    ("actuator2.metering.cd", r"actuator\[1\]"),
    ("actuator[0].metering.nope", "metering has no field 'nope'"),
    ("actuator[0].valve.cd", "no actuator subsystem 'valve'"),
    ("actuator[0].metering.laps", "shape"),
    ("actuator.metering.cd", "shape"),
    ("controller.rate_hz", "static"),
])
def test_unknown_parameter_names(name, match):
    with pytest.raises(ValueError, match=match):
        RG.tolerance(name)
    with pytest.raises(ValueError, match=match):
        CAL.make_space([name])


def test_draw_unit_in_band(getkey):
    a = RG.draw_unit(getkey())
    b = RG.draw_unit(getkey())
    assert set(a) == set(RG.DEFAULT_PARAMS)
    for n, v in a.items():
        lo, hi, _ = RG.tolerance(n)
        assert lo <= v <= hi
    assert a != b
    with pytest.raises(ValueError, match="out of range"):
        RG.apply_values(load_nominal(jnp.float64), {"actuator[0].metering.cd": 2.0})


def test_tolerance_from_the_production_table():
    # The rig's bands are the table's (configs/tolerances.toml): C_d 0.64-0.74 (S1), k_w +-5 %.
    assert RG.tolerance("actuator[0].metering.cd") == (0.64, 0.74, "linear")
    lo, hi, scale = RG.tolerance("actuator[0].first_stage.k_w")
    assert scale == "linear" and lo == pytest.approx(248.0 * 0.95) and hi == pytest.approx(248.0 * 1.05)
    assert RG.tolerance("fluid.bulk_liquid") == (1.3e9, 1.7e9, "log")
    lo, hi, scale = RG.tolerance("actuator[0].spool.b_v")  # no band in the table: +-10 % of nominal
    assert scale == "log" and lo == pytest.approx(0.225) and hi == pytest.approx(0.275)


def test_rig_file_roundtrip(tmp_path):
    rig = _fake_rig()
    RG.save_rig(tmp_path / "u.npz", rig)
    back = RG.load_rig(tmp_path / "u.npz")
    for c in RG.CHANNELS:
        np.testing.assert_array_equal(back.signals[c], rig.signals[c])
    np.testing.assert_array_equal(back.x_cmd, rig.x_cmd)
    assert back.tests == rig.tests and back.meta["sigma"] == rig.meta["sigma"]
    sub = back.subset(["t1"])
    assert sub.n_tests == 1 and sub.tests == ["t1"] and bool(sub.open_loop[0])
    assert back.truncate(7).n_ticks == 7
    with pytest.raises(ValueError, match="unknown rig test"):
        back.subset(["nope"])


def _write(path, rig, **changes):
    arrays = {c: rig.signals[c] for c in RG.CHANNELS}
    arrays.update(x_cmd=rig.x_cmd, current=rig.current, open_loop=rig.open_loop, active=rig.active,
                  k_load=rig.k_load, meta=np.asarray(json.dumps(rig.meta)))
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    with open(path, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize("changes, match", [
    (dict(dp=None), r"missing array\(s\) \['dp'\]"),
    (dict(lvdt=np.zeros((2, 19, 2))), "'lvdt' has shape"),
    (dict(active=np.array([0, 2])), "'active' must hold actuator indices"),
    (dict(open_loop=np.array([0, 1])), "'open_loop' must be bool"),
    (dict(meta=np.asarray("{not json")), "'meta' is not a JSON string"),
    (dict(meta=np.asarray(json.dumps(dict(format="x")))), "meta.format"),
    (dict(meta=np.asarray(json.dumps(dict(format=RG.FORMAT, tests=["a", "b"], rate_hz=1e3, sigma={"lvdt": 1.0})))),
     "meta.sigma must give"),
    (dict(meta=np.asarray(json.dumps(dict(format=RG.FORMAT, tests=["a"], rate_hz=1e3,
                                          sigma={c: 1.0 for c in RG.CHANNELS})))), "meta.tests must list 2"),
])
def test_bad_rig_files(tmp_path, changes, match):
    rig = _fake_rig()
    path = tmp_path / "bad.npz"
    _write(path, rig, **changes)
    with pytest.raises(RG.RigFileError, match=match):
        RG.load_rig(path)


def test_bad_rig_file_values(tmp_path):
    rig = _fake_rig()
    spool = rig.signals["spool_lvt"].copy()
    spool[1, 3, 0] = np.nan
    _write(tmp_path / "nan.npz", rig, spool_lvt=spool)
    with pytest.raises(RG.RigFileError, match=r"'spool_lvt' has 1 non-finite value\(s\), first at index \(1, 3, 0\)"):
        RG.load_rig(tmp_path / "nan.npz")
    with pytest.raises(RG.RigFileError, match="rig file not found"):
        RG.load_rig(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(RG.RigFileError, match="junk.npz: not an npz rig file") as err:
        RG.load_rig(tmp_path / "junk.npz")
    assert "pickle" not in str(err.value)


@pytest.mark.slow
def test_rig_generation_and_model_agreement(tmp_path, getkey, nominal):
    """generate() writes a rig file and its truth apart; without noise and with fine converters,
    the calibration model (ideal converters, Heun) reproduces the simulator (Heun) closely."""
    tests = (RG.RIG_TESTS[0], RG.RIG_TESTS[6])  # one closed-loop, one open-loop test
    data, truth = RG.generate(getkey(), tmp_path / "u.npz", names=("actuator[0].metering.cd", "actuator[0].first_stage.k_w"),
                              duration_s=0.08, tests=tests, outlier_rate=0.0)
    assert RG.load_truth(tmp_path / "u.npz") == truth
    loaded = RG.load_rig(tmp_path / "u.npz")
    assert "metering.cd" not in json.dumps(loaded.meta)  # the truth is not in the rig file
    assert loaded.tests == ["sine_small", "flow_gain"] and loaded.n_ticks == 80

    names = ("lvdt_noise", "lvt_noise", "dp_noise", "current_noise")
    bits = ("lvdt_bits", "lvt_bits", "dp_bits", "current_bits")
    quiet = eqx.tree_at(lambda p: [getattr(p.sensors, n) for n in names + bits] + [p.controller.dac_bits], nominal,
                        [jnp.asarray(0.0)] * 4 + [jnp.asarray(24.0)] * 5)
    unit = RG.apply_values(quiet, truth)
    clean = RG.simulate_rig(unit, getkey(), duration_s=0.08, tests=tests, solver="heun", outlier_rate=0.0)
    batch = CAL.rig_batch(unit, clean)
    sig = np.asarray(CAL.model_signals(unit, batch))
    se = unit.sensors
    ranges = dict(lvdt=se.lvdt_range, spool_lvt=se.lvt_range, dp=se.dp_range, coil_current=se.current_range)
    for k, c in enumerate(RG.CHANNELS):
        scale = np.max(np.abs(clean.signals[c]))
        quantum = 2.0 * float(ranges[c]) / 2.0**24
        np.testing.assert_allclose(sig[..., k], clean.signals[c], rtol=0, atol=3e-5 * scale + quantum, err_msg=c)


# ------------------------------------------------------------------------------------------
# Rig tests: waveforms, limits, test files, tests of their own duration


def test_waveforms_against_their_formulas():
    from ehsa_jax import rig_tests as RT

    t = np.array([0.0, RT.T_START, RT.T_START + 0.0625, RT.T_START + 0.125, RT.T_START + 0.25, 0.55])
    sine = np.asarray(RT.waveform("sine", t, 2e-3, 2.0, 15.0, 1e-3, 0.6))
    np.testing.assert_allclose(sine, [0.0, 1e-3, 1e-3 + 2e-3 * np.sin(np.pi / 4), 1e-3 + 2e-3, 1e-3,
                                      1e-3 + 2e-3 * np.sin(2 * np.pi * 2.0 * 0.5)], atol=1e-15)
    # triangle: 0 rising, +a at a quarter period, 0 at a half, -a at three quarters
    tri = np.asarray(RT.waveform("current_triangle", RT.T_START + np.array([0.0, 0.125, 0.25, 0.375, 0.0625]),
                                 1e-3, 2.0, 15.0, 0.0, 0.6))
    np.testing.assert_allclose(tri, [0.0, 1e-3, 0.0, -1e-3, 0.5e-3], atol=1e-15)
    ramp = np.asarray(RT.waveform("current_ramp", np.array([0.0, RT.T_START, 0.325, 0.6]), 4e-4, 2.0, 15.0, 0.0, 0.6))
    np.testing.assert_allclose(ramp, [-4e-4, -4e-4, 0.0, 4e-4], atol=1e-15)
    # the chirp's instantaneous frequency runs from f to f_end over the test
    f0, f1, dur = 1.0, 15.0, 0.6
    tt = RT.T_START + np.array([0.0, dur - RT.T_START])
    phase_rate = 2 * np.pi * (f0 + (f1 - f0) * (tt - RT.T_START) / (dur - RT.T_START))
    np.testing.assert_allclose(phase_rate / (2 * np.pi), [f0, f1])
    step = np.asarray(RT.waveform("step", np.array([0.0, RT.T_START, 0.5]), 1e-3, 2.0, 15.0, 0.0, 0.6))
    np.testing.assert_allclose(step, [0.0, 1e-3, 1e-3])


def test_hand_made_set_is_within_the_rig_limits():
    from ehsa_jax import rig_tests as RT

    assert RT.check_set(RT.RIG_TESTS, 0.6) == pytest.approx(4.8)
    assert RT.LIMITS.budget == pytest.approx(4.8)


@pytest.mark.parametrize("test, match", [
    (RG.RigTest("s", False, 0, "sine", 40e-3, 1.0, offset=20e-3), "exceeds the stroke limit"),
    (RG.RigTest("s", False, 0, "sine", 20e-3, 5.0), "exceeds the rate limit"),
    (RG.RigTest("s", False, 0, "triangle", 20e-3, 6.0), "exceeds the rate limit"),
    (RG.RigTest("s", False, 0, "chirp", 5e-3, 1.0, 20.0), "exceeds the rate limit"),
    (RG.RigTest("s", False, 0, "sine", 10e-3, 1.0, k_load=6e6), r"k_load = 6000000.0 is out of range"),
    (RG.RigTest("s", False, 0, "sine", 30e-3, 1.0, k_load=4e6, offset=10e-3), "exceeds the load force limit"),
    (RG.RigTest("s", True, 0, "current_sine", 6e-3, 5.0, offset=3e-3, k_load=RG.K_BLOCKED), "exceeds the current limit"),
    (RG.RigTest("s", True, 0, "current_sine", 8e-3, 0.5), "rod excursion"),
    (RG.RigTest("s", True, 0, "current_step", 1e-4), "zero-mean current"),
    (RG.RigTest("s", True, 0, "current_sine", 1e-3, 2.0, k_load=1e6), "must be 0 .surface free. or"),
    (RG.RigTest("s", False, 0, "current_sine", 1e-3), "loop = 'closed' must be 'open'"),
    (RG.RigTest("s", False, 2, "sine", 1e-3), "active = 2 must be 0"),
    (RG.RigTest("s", False, 0, "sine", 1e-3, duration=2.0), r"duration = 2.0 is out of range \[0.15, 1\] s"),
    (RG.RigTest("s", False, 0, "wobble", 1e-3), "kind = 'wobble' is not one of"),
    (RG.RigTest("s s", False, 0, "sine", 1e-3), "name = 's s'"),
])
def test_rig_limits_name_the_field(test, match):
    from ehsa_jax import rig_tests as RT

    with pytest.raises(RT.RigTestError, match=match):
        RT.check_test(test)


def test_test_file_roundtrip_and_errors(tmp_path):
    from ehsa_jax import rig_tests as RT

    tests = (RG.RigTest("hold", False, 0, "sine", 2e-3, 3.0, k_load=1e6, offset=5e-3, duration=0.8),
             RG.RigTest("blk", True, 0, "current_triangle", 3e-4, 1.5, offset=-1e-4, k_load=RG.K_BLOCKED, duration=0.5),
             RG.RigTest("sb", False, 1, "step", 4e-3, duration=0.3))
    path = RT.save_tests(tmp_path / "d.toml", tests, header="a design", design=dict(criterion="D", history=[1.0, 2.5]))
    assert RT.load_tests(path) == tests
    with pytest.raises(RT.RigTestError, match="above the test-time budget 1"):
        RT.load_tests(path, limits=RT.RigLimits(budget=1.0))
    bad = path.read_text().replace('kind = "step"', 'kind = "step"\nspeed = 3.0')
    (tmp_path / "bad.toml").write_text(bad)
    with pytest.raises(RT.RigTestError, match=r"bad.toml: test 3: unknown field\(s\) \['speed'\]"):
        RT.load_tests(tmp_path / "bad.toml")
    (tmp_path / "amp.toml").write_text(path.read_text().replace("amplitude = 0.002", "amplitude = 0.06"))
    with pytest.raises(RT.RigTestError, match="amp.toml: rig test 'hold'.*stroke limit"):
        RT.load_tests(tmp_path / "amp.toml")
    (tmp_path / "none.toml").write_text("[design]\ncriterion = 'D'\n")
    with pytest.raises(RT.RigTestError, match=r"no \[\[test\]\] tables"):
        RT.load_tests(tmp_path / "none.toml")
    (tmp_path / "junk.toml").write_text("[[test]\n")
    with pytest.raises(RT.RigTestError, match="not valid TOML"):
        RT.load_tests(tmp_path / "junk.toml")


def test_tests_of_their_own_duration(tmp_path, getkey):
    """A set of tests of different lengths: one batch padded to the longest, zeros past each test's
    length, the lengths in the file; the calibrator masks the padding; a format-1 file still loads."""
    tests = (RG.RigTest("short", False, 0, "sine", 1e-3, 8.0, duration=0.03),
             RG.RigTest("long", True, 0, "current_sine", 1e-3, 8.0, duration=0.06))
    data, _ = RG.generate(getkey(), tmp_path / "u.npz", names=("actuator[0].metering.cd",), tests=tests,
                          limits=RG.RigLimits(duration_min=0.01), outlier_rate=0.0)
    back = RG.load_rig(tmp_path / "u.npz")
    assert back.meta["format"] == RG.FORMAT and back.n_ticks == 60 and back.lengths.tolist() == [30, 60]
    assert np.all(back.signals["lvdt"][0, 30:] == 0.0) and np.any(back.signals["lvdt"][0, 25:30] != 0.0)
    assert back.subset(["long"]).lengths.tolist() == [60] and back.truncate(40).lengths.tolist() == [30, 40]
    prob = CAL.make_problem(back, ("actuator[0].metering.cd",))
    assert prob.n_residuals == (30 + 60) * 8
    r = np.asarray(CAL.problem._residuals_jit(prob, jnp.zeros(1))).reshape(2, 60, 2, 4)
    assert np.all(r[0, 30:] == 0.0) and np.any(r[0, :30] != 0.0)
    # format 1: no 'length' array, every test of the file's length
    arrays = dict(np.load(tmp_path / "u.npz"))
    arrays.pop("length")
    arrays["meta"] = np.asarray(json.dumps({**json.loads(str(arrays["meta"])), "format": "ehsa_jax.rig/1"}))
    with open(tmp_path / "v1.npz", "wb") as f:
        np.savez(f, **arrays)
    assert RG.load_rig(tmp_path / "v1.npz").lengths.tolist() == [60, 60]
    arrays["length"] = np.array([5, 60])
    with open(tmp_path / "bad.npz", "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(RG.RigFileError, match=r"'length' = \[5, 60\] must lie in \[10, 60\]"):
        RG.load_rig(tmp_path / "bad.npz")
