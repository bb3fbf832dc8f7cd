"""Health-indicator series: condition and load correction, the measurability guard, the completion of sparse series."""

import dataclasses

import numpy as np
import pytest

from ehsa_jax.diagnostics import indicators as IND
from ehsa_jax.diagnostics.selection import check_measurable
from ehsa_jax.faults.config import MODES


def _series(rng, *, n=160, unit=1, mode=-1, onset=None, slope_pct=0.0, temp_coeff=0.0008, names=("sine_gain_m_a", "nb_i_a")):
    """A synthetic actuator: gain 0.09 m/A with a fluid-temperature effect and a fault ramp after ``onset``."""
    t_amb = 288.0 + 15.0 * rng.standard_normal(n)
    time_s = np.tile([30.0, 60.0], n // 2)
    t_fluid = t_amb + 0.2 * time_s  # warming since the pumps started: known covariates only
    size = np.zeros((n, 4))
    if onset is not None:
        size[onset:, mode] = slope_pct * np.arange(n - onset)
    gain = 0.09 * (1 + temp_coeff * (t_fluid - 300.0)) * (1 + 0.01 * size[:, 0] * 0.3) + 2e-5 * rng.standard_normal(n)
    nb = 1e-4 + 5e-6 * rng.standard_normal(n) + 4e-3 * size[:, 2] / 100.0
    x = np.stack([gain, nb], axis=1)[:, : len(names)]
    t_fh = np.repeat(np.arange(n // 2) * 5.0, 2)
    truth = IND.Truth(size_pct=size, t_fluid_k=t_fluid, rul_fh=np.full(n, 100.0), censored=np.zeros(n, bool),
                      mode=mode, t_onset_fh=float(t_fh[onset]) if onset is not None else float("nan"),
                      t_eol_fh=float(t_fh[-1] + 5.0) if onset is not None else float("nan"))
    return IND.ActuatorSeries(unit=unit, actuator=1, campaign="test", t_fh=t_fh, air_h=np.full(n, 5.0),
                              flight=np.repeat(np.arange(n // 2), 2), x=x, cov=np.stack([t_amb, time_s], 1),
                              names=tuple(names), truth=truth)


def test_condition_correction_removes_the_temperature_effect(getkey):
    rng = np.random.default_rng(0)
    s = _series(rng, temp_coeff=0.0008)
    rep = IND.confounder_report([s], 100)["sine_gain_m_a"]
    # the raw indicator follows the fluid temperature by the model's 0.08 %/K; corrected, it does not
    assert rep["slope_pct_per_k_raw"] == pytest.approx(0.08, rel=0.05)
    assert abs(rep["slope_pct_per_k_corrected"]) < 0.004
    assert abs(rep["corr_corrected"]) < 0.2 < 0.9 < rep["corr_raw"]
    # without a temperature effect the correction leaves the noise as it was
    r, _, sd = IND.condition_residuals(_series(rng, temp_coeff=0.0), 100)
    assert sd[0] == pytest.approx(2e-5, rel=0.2)


def test_load_correction_removes_the_connection_deflection_and_keeps_the_play():
    # |LVDT1 - LVDT2| = elastic deflection F/k + play (k: mount and rod end in series); the ground
    # wind sets F, dP measures it
    rng = np.random.default_rng(3)
    n, onset, k, area = 300, 150, 7.5e6, 5.2e-3
    dp_std = 2.5e5 * (1.0 + 0.3 * rng.standard_normal(n))  # Pa, from check to check
    play = np.where(np.arange(n) >= onset, 0.2e-6 * (np.arange(n) - onset), 0.0)  # m, grows to 30 um
    noise = 1e-6 * rng.standard_normal(n)
    yd = 0.5 * area * dp_std / k + play + noise
    gain = 0.09 + 1e-8 * dp_std + 2e-5 * rng.standard_normal(n)  # follows dP, but is no LVDT difference
    base = _series(rng, n=n)
    size = np.zeros((n, 4))
    size[:, 3] = 100.0 * play / 0.3e-3

    def series(x, names=("yd_std_m", "sine_gain_m_a", "dp_std_pa")):
        return IND.ActuatorSeries(**{**base.__dict__, "x": x, "names": names,
                                     "truth": IND.Truth(**{**base.truth.__dict__, "size_pct": size, "mode": 3})})

    s = series(np.stack([yd, gain, dp_std], 1))
    r, _, sd = IND.condition_residuals(s, 100)
    r0, _, sd0 = IND.condition_residuals(dataclasses.replace(s, names=("yd_raw", "sine_gain_m_a", "dp_std_pa")), 100)
    assert sd0[0] > 20 * sd[0]  # uncorrected, the load scatter (~25 um) hides the play
    assert sd[0] == pytest.approx(1e-6, rel=0.2)  # corrected, the sensor noise is left
    np.testing.assert_allclose(r[onset:, 0], play[onset:], atol=5e-6)  # the play comes through whole
    assert sd[1] == pytest.approx(sd0[1], rel=1e-9) and sd[1] > 1e-4  # the gain is not load-corrected
    # A worn rod end carries less load (a third less at the limit, the model's checks): the dP spread
    # and the deflection fall with the play, which the raw difference partly hides; corrected, the
    # play comes through whole (the correction does not absorb the fault)
    dp_w = dp_std * (1.0 - play / 0.3e-3 / 3.0)
    yd_w = 0.5 * area * dp_w / k + play + noise
    x_w = np.stack([yd_w, gain, dp_w], 1)
    r_w, _, _ = IND.condition_residuals(series(x_w), 100)
    raw_w, _, _ = IND.condition_residuals(series(x_w, ("yd_raw", "sine_gain_m_a", "dp_std_pa")), 100)
    np.testing.assert_allclose(r_w[onset:, 0], play[onset:], atol=5e-6)
    lost = 0.5 * area * (dp_std - dp_w) / k  # the deflection the worn end no longer shows
    np.testing.assert_allclose(raw_w[:, 0] - r0[:, 0], -lost, atol=1e-12)
    assert np.mean(lost[-50:]) > 0.05 * np.mean(play[-50:])  # ≈ 10 % of the play at 10 % of the limit


def test_indicators_refuse_what_the_aircraft_cannot_measure():
    with pytest.raises(ValueError, match="t_fluid_k"):
        check_measurable(["sine_gain_m_a", "t_fluid_k"])
    with pytest.raises(ValueError, match="ffr_rms_n"):
        check_measurable(list(IND.CANDIDATES) + ["ffr_rms_n"])
    check_measurable(list(IND.CANDIDATES) + list(IND.COVARIATES))  # the inputs the run uses


def test_fill_from_healthy_takes_only_fault_free_flights_not_recorded():
    rng = np.random.default_rng(4)
    h = _series(rng, n=200, unit=3)
    f = _series(rng, n=200, unit=3, mode=0, onset=120, slope_pct=1.0)
    # the fault campaign recorded every 5th flight before flight 70 and every flight after
    keep = (f.flight % 5 == 0) | (f.flight >= 70)
    sparse = IND.ActuatorSeries(**{**f.__dict__, "t_fh": f.t_fh[keep], "air_h": f.air_h[keep], "flight": f.flight[keep],
                                   "x": f.x[keep], "cov": f.cov[keep],
                                   "truth": IND.Truth(**{**f.truth.__dict__, "size_pct": f.truth.size_pct[keep],
                                                         "t_fluid_k": f.truth.t_fluid_k[keep],
                                                         "rul_fh": f.truth.rul_fh[keep],
                                                         "censored": f.truth.censored[keep]})})
    free = set(range(60))  # the aircraft's fault-free flights (the onset is at flight 60)
    full = IND.fill_from_healthy(sparse, h, free)
    assert np.all(np.diff(full.flight) >= 0)
    got = set(full.flight.tolist())
    assert set(range(60)) <= got and not ({61, 62, 63, 64} & got)  # skipped flights after the onset stay gaps
    filled = np.isin(full.flight, [k for k in range(60) if k % 5])
    np.testing.assert_array_equal(full.x[filled], h.x[np.isin(h.flight, [k for k in range(60) if k % 5])])
    assert np.all(full.truth.size_pct[filled] == 0)
    with pytest.raises(ValueError, match="aircraft/actuator"):
        IND.fill_from_healthy(sparse, _series(rng, unit=4), free)
