"""experiments/fault_signatures.py: the features against closed forms on synthetic signals, the
figures against hand computations, and each fault's simulated signature in the pre-flight check
against the model's analytic sensitivity (`ehsa_jax.responses.valve_static`, the K_t/(r_f k_w)
law of the standby valve, the jet-pipe module's null bias, the free play)."""

import importlib.util
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import scenario as S
from ehsa_jax.config import nominal
from ehsa_jax.faults import crack as CR
from ehsa_jax.faults import jet_pipe as JP
from ehsa_jax.responses import valve_static

_PATH = Path(__file__).resolve().parents[1] / "experiments" / "fault_signatures.py"
_spec = importlib.util.spec_from_file_location("fault_signatures", _PATH)
FS = importlib.util.module_from_spec(_spec)
sys.modules["fault_signatures"] = FS
_spec.loader.exec_module(FS)

PCTS = (0.0, 30.0, 100.0)
T_RIG = 313.15  # the temperature of valve_static and null_bias_current [K]


# ----------------------------------------------------------------------------------------------
# Features and figures on synthetic data


def test_check_features_on_synthetic_signals():
    ps = S.ScenarioSettings().preflight
    segs = {n: (a, b) for n, a, b in S.preflight.preflight_segments(ps)}
    n_warm = 7
    n = n_warm + round(segs["settle_end"][1] * ps.rate_hz)
    t = (np.arange(n) - n_warm) / ps.rate_hz
    w = 2 * np.pi * ps.sine_frequency_hz
    i_amp, gain, phase, bias = 1.7e-3, 0.093, 0.4, -1.2e-3
    i = bias + i_amp * np.sin(w * t)
    xv = 3e-6 + gain * i_amp * np.sin(w * t - phase) + 1e-7 * np.sin(2 * w * t)  # offset and a harmonic drop out
    coil = np.stack([np.stack([0.25 * i, 0.75 * i], -1), np.stack([0.0 * i, 0.5 * i], -1)], 1)  # lanes summed
    x_cmd = S.preflight.preflight_command(ps)
    x_cmd = np.concatenate([np.zeros(n_warm), x_cmd])
    step = np.sign(np.diff(x_cmd, prepend=x_cmd[0]))
    last = np.maximum.accumulate(np.where(step != 0, np.arange(n), 0))
    direction = step[last]  # sign of the last command change, by hand
    d = 1e-4 * direction + 2e-5  # a difference that follows the motion, plus an offset
    rec = {"coil_current": jnp.asarray(coil[None]), "spool_lvt": jnp.asarray(np.stack([xv, 0.5 * xv], -1)[None]),
           "lvdt_diff": jnp.asarray(d[None]), "x_cmd": jnp.asarray(x_cmd[None])}
    f = {k: np.asarray(v)[0] for k, v in FS.check_features(rec, ps, n_warm).items()}
    np.testing.assert_allclose(f["gain_m_a"], [gain, gain], rtol=1e-9)  # |X_v|/|I|: actuator 2 has half of each
    np.testing.assert_allclose(f["i_amp_a"], [i_amp, 0.5 * i_amp], rtol=1e-9)
    np.testing.assert_allclose(f["null_bias_a"], [bias, 0.5 * bias], rtol=1e-12)
    # the ramp is a triangle (up a quarter, down a half, up a quarter): the offset averages out of the
    # signed difference, and |±1e-4 + 2e-5| averages to 1e-4
    assert f["lvdt_hyst_ramp_m"] == pytest.approx(1e-4, rel=1e-3)
    assert f["lvdt_diff_ramp_m"] == pytest.approx(1e-4, rel=1e-3)
    np.testing.assert_array_equal(FS.motion_direction(jnp.asarray(x_cmd[None]))[0], direction)


def test_motion_direction_holds_the_last_change():
    x = jnp.asarray([[0.0, 0.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.7, 0.7]])
    np.testing.assert_array_equal(FS.motion_direction(x)[0], [0, 0, 1, 1, 1, -1, -1, 1, 1])


def _raw(values, pcts, fault="crack"):
    """A raw result with ``values`` (n_pct, n_rep) on actuator 1 and a constant on actuator 2."""
    v = np.stack([values, np.full_like(values, 2.0)], -1)
    return {"pcts": pcts, "critical": FS.critical_sizes(), "faults": (fault,), "n_keys": values.shape[1],
            "n_units": 0, "temperatures_k": {}, "sweep": {"check": {fault: {"gain_m_a": v}}},
            "standby": {"check": {fault: {"gain_m_a": 0.5 * v}}}, "temperature": {}, "temperature_30": {}, "units": {}}


def test_figures_match_hand_computation():
    pcts = (0.0, 15.0, 30.0, 100.0)
    noise = np.array([[-1.0, 0.0, 1.0]]) * 1e-3
    mean = 1.0 + 0.002 * np.asarray(pcts)  # +0.2 % of the healthy value per % of critical size
    raw = _raw(mean[:, None] + noise, pcts)
    e = FS.feature_figures(raw, "check", "crack", "gain_m_a", 4e-3)
    assert e["healthy"] == pytest.approx(1.0)
    assert e["sensitivity_pct_per_pct"]["small"] == pytest.approx(0.2)
    assert e["sensitivity_pct_per_pct"]["mean"] == pytest.approx(0.2)
    assert e["noise_std"] == pytest.approx(1e-3)
    assert e["change_at_15pct"]["absolute"] == pytest.approx(0.03)
    assert e["change_at_30pct"]["relative_pct"] == pytest.approx(6.0)
    # failure of the crack at 30 % of a_c: signature 0.06 over sigma 1e-3
    assert e["signature_at_failure"] == pytest.approx(0.06)
    assert e["snr_db"] == pytest.approx(20 * math.log10(60.0))
    sb = e["confounders"]["standby"]
    assert sb["crosstalk"]["change_at_15pct"] == pytest.approx(0.0, abs=1e-12)
    assert sb["faulty_in_standby"]["vs_30pct"] == pytest.approx(0.5)


# ----------------------------------------------------------------------------------------------
# Simulated signatures in the pre-flight check


@pytest.fixture(scope="module")
def sweep():
    """One check scenario (sensor noise on), fluid at 40 °C, each fault at 0, 30, 100 % of critical."""
    raw = FS.run(pcts=PCTS, n_keys=1, confounders=False, flight=False, temperatures={"check": (T_RIG,) * 3})
    return raw, nominal(jnp.float64), FS.critical_sizes()


def _static_gain(params):
    x, _ = valve_static(params, jnp.asarray([-1e-3, 1e-3]))
    return float(x[1] - x[0]) / 2e-3


def _change(raw, role, fault, feature, actuator=0):
    v = raw[role]["check"][fault][feature].mean(axis=1)
    v = v if v.ndim == 1 else v[:, actuator]
    return v / v[0] - 1.0, v - v[0]


@pytest.mark.slow
def test_crack_raises_mechanical_gain_as_the_stiffness_loss_predicts(sweep):
    raw, p, crit = sweep
    rel, _ = _change(raw, "sweep", "crack", "gain_m_a")
    rel_sb, _ = _change(raw, "standby", "crack", "gain_m_a")
    other, _ = _change(raw, "sweep", "crack", "gain_m_a", actuator=1)
    g0 = _static_gain(p)
    for j, pct in enumerate(PCTS[1:], start=1):
        a = pct / 100 * crit["crack"]
        r = float(CR.stiffness_ratio(jnp.asarray(a)))
        # active valve: the no-load steady valve (flow forces at Δp_L = 0) of the model
        want = _static_gain(FS.faulty(p, "crack", a)) / g0 - 1
        assert rel[j] == pytest.approx(want, rel=0.05)
        # flow forces take ≈ 25 % off the pure 1/k_w law on the active valve ...
        assert 0.6 * (1 / r - 1) < rel[j] < 0.9 * (1 / r - 1)
        # ... while the faulty valve in standby follows x_v/i = K_t/(r_f k_w)
        assert rel_sb[j] == pytest.approx(1 / r - 1, rel=0.03)
        assert abs(other[j]) < 0.05 * rel[j]  # the healthy standby valve hardly moves (≈ 2.5 %)


@pytest.mark.slow
def test_demagnetization_lowers_the_gain_as_kt(sweep):
    raw, p, crit = sweep
    rel, _ = _change(raw, "sweep", "demagnetization", "gain_m_a")
    rel_sb, _ = _change(raw, "standby", "demagnetization", "gain_m_a")
    amp, _ = _change(raw, "sweep", "demagnetization", "i_amp_a")
    g0 = _static_gain(p)
    for j, pct in enumerate(PCTS[1:], start=1):
        d = pct / 100 * crit["demagnetization"]
        # standby valve: x_v/i = K_t/(r_f k_w) with K_t ∝ (1 − D), within 15 % of the change
        # (the armature is not exactly at null: the K_m ∝ (1 − D)² term adds the rest)
        assert rel_sb[j] == pytest.approx(-d, rel=0.15)
        # active valve: the steady valve with its negative magnetic stiffness K_m ∝ (1 − D)² and flow
        # forces loses ≈ 3 × more; the 2 Hz closed-loop reading is within 15 % of it
        want = _static_gain(FS.faulty(p, "demagnetization", d)) / g0 - 1
        assert rel[j] == pytest.approx(want, rel=0.15)
        assert rel[j] < 2.5 * rel_sb[j] < 0
        # the loop needs more current for the same motion
        assert amp[j] > 0.8 * (1 / (1 + rel[j]) - 1) > 0


@pytest.mark.slow
def test_null_bias_grows_with_the_jet_offset_to_the_integrator_authority(sweep):
    raw, p, crit = sweep
    _, dnb = _change(raw, "sweep", "jet_pipe", "null_bias_a")
    _, dnb_sb = _change(raw, "standby", "jet_pipe", "null_bias_a")
    for j, pct in enumerate(PCTS[1:], start=1):
        x = pct / 100 * crit["jet_pipe"]
        assert dnb[j] == pytest.approx(JP.null_bias_current(p, x), rel=0.04)
        # the standby's own offset is invisible: its integrator follows the active loop's error
        assert abs(dnb_sb[j]) < 0.02 * abs(dnb[j])
    assert abs(dnb[-1]) == pytest.approx(float(p.controller.integ_limit), rel=0.03)  # critical offset → 4 mA


@pytest.mark.slow
def test_backlash_grows_the_lvdt_difference_within_half_the_free_play(sweep):
    raw, _, crit = sweep
    _, dd = _change(raw, "sweep", "backlash", "lvdt_diff_ramp_m")
    _, dh_sb = _change(raw, "standby", "backlash", "lvdt_hyst_ramp_m")
    half = np.asarray(PCTS) / 100 * crit["backlash"] / 2
    # the rod sits anywhere inside its free play while the connection force swings through zero
    # (stick-slip of the seals on the slow ramp), so the mean |LVDT1 − LVDT2| grows by a fraction
    # of B/2 (≈ 0.3-0.5), linearly in B, never by more than B/2
    assert np.all((dd[1:] > 0.25 * half[1:]) & (dd[1:] < half[1:]))
    assert dd[2] / dd[1] == pytest.approx(PCTS[2] / PCTS[1], rel=0.25)
    # a worn rod end on the standby actuator lags the surface: the signed difference goes the other way
    assert np.all(dh_sb[1:] < -0.2 * half[1:])
    assert dh_sb[2] < dh_sb[1]
