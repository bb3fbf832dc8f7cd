"""The physics-informed prognoser (ehsa_jax.phm.physics, .usage_laws) on synthetic lives of a known law."""

import math

import jax
import numpy as np
import pytest

from ehsa_jax.faults.config import default_constants
from ehsa_jax.phm.forecast import MetricConfig, score_forecast
from ehsa_jax.phm.lives import FlightLog, Trajectory, stream_of
from ehsa_jax.phm.physics import PhysicsConfig, PhysicsPrognoser
from ehsa_jax.phm.usage_laws import law_constants, rate_table

LIMIT = default_constants("backlash")["limit_m"]
THETA = 1.2e-9  # median unit constant [1/N]: ≈ 1.8 % of the limit per flight
CV = 0.3  # unit-to-unit spread of the constant (lognormal)
SIGMA_Q = 0.2  # flight-to-flight scatter of the growth around the law
SIGMA_Y = 0.6  # indicator noise [f]
GAIN = 0.5  # indicator per % of the limit [f/%]
CFG = PhysicsConfig(n_particles=1000, n_predict=300)


def synth_life(rng, unit, theta=None, n_flights=400):
    """A rod-end life under the wear law with known constants: per flight bearing work lognormal
    (mean 4600 N m, CV 0.8), s_{f+1} = s_f + θ 100 W_f / B_c e^{σ_q ε}, onset after flight 10, the
    indicator 0.5 f per % plus noise, a check every flight; detection at the first point past 8 %."""
    sig = math.sqrt(math.log1p(0.8**2))
    w = 4600.0 * np.exp(sig * rng.standard_normal(n_flights) - 0.5 * sig**2)
    theta = THETA * math.exp(CV * rng.standard_normal()) if theta is None else theta
    s = np.zeros(n_flights + 1)
    for f in range(n_flights):
        inc = theta * 100.0 * w[f] / LIMIT * math.exp(SIGMA_Q * rng.standard_normal() - 0.5 * SIGMA_Q**2)
        s[f + 1] = 0.0 if f < 10 else (2.0 if f == 10 else s[f] + inc)
    fail = int(np.argmax(s >= 100.0))  # the state after flight fail - 1 reaches the limit
    flights = np.arange(n_flights)
    log = FlightLog(flight=flights, t_fh=5.0 * flights, air_h=np.full(n_flights, 5.0),
                    usage={"ob_bearing_work_nm": w})
    pts = flights[:fail]  # a check at the start of each flight: the state after the previous one
    size = s[pts]
    y = GAIN * size + SIGMA_Y * rng.standard_normal(pts.size)
    det = int(np.argmax(size > 8.0))
    return theta, Trajectory(unit=unit, t_fh=5.0 * pts, y=y, t_detect_fh=5.0 * det, t_eol_fh=5.0 * fail,
                             t_onset_fh=55.0, size_pct=size, fail_size_pct=100.0, flight=pts, flights=log)


@pytest.fixture(scope="module")
def fleet():
    rng = np.random.default_rng(0)
    return [synth_life(rng, u) for u in range(26)]


def test_the_rate_tables_are_the_law_of_the_mode():
    log = FlightLog(flight=np.arange(3), t_fh=np.zeros(3), air_h=np.full(3, 5.0),
                    usage={"ob_bearing_work_nm": np.array([1000.0, 2000.0, 0.0])})
    rt = rate_table("backlash", log, default_constants("backlash"))
    np.testing.assert_allclose(rt.table[:, 0], 100.0 * np.array([1000.0, 2000.0, 0.0]) / LIMIT)
    # the crack's rate grows with its size (ΔK ∝ F(α) √(πa)): above the threshold, with m = 3,
    # doubling a small depth raises the rate by about 2^1.5
    c = default_constants("crack")
    k = law_constants("crack", c)
    counts = np.zeros((1, 40))
    counts[0, 30] = 100.0
    crack_log = FlightLog(flight=np.arange(1), t_fh=np.zeros(1), air_h=np.ones(1),
                          usage={"ob_spring_cycles": counts, "ob_spring_range_sum_a": counts * 4e-3})
    rt = rate_table("crack", crack_log, c)
    s = np.array([20.0, 40.0])
    r = np.asarray(rt.rate(np.asarray(s), np.zeros(2, int)))
    assert 2.0**1.5 * 0.9 < r[1] / r[0] < 2.0**1.5 * 1.6, r
    assert k["fraction"] == 0.3 and k["critical"] > 0


def test_the_prognoser_reads_only_what_the_aircraft_measures():
    log = FlightLog(flight=np.arange(3), t_fh=np.zeros(3), air_h=np.full(3, 5.0),
                    usage={"bearing_work_nm": np.ones(3)})
    with pytest.raises(ValueError, match="cannot measure"):
        rate_table("backlash", log, default_constants("backlash"))
    log = log._replace(usage={"ob_gust_excess_n": np.ones((3, 25))})
    with pytest.raises(ValueError, match="no on-board usage"):
        rate_table("backlash", log, default_constants("backlash"))


def test_the_unit_constant_contracts_onto_the_truth(fleet):
    theta_true, unit = synth_life(np.random.default_rng(7), 99, theta=THETA * math.exp(0.45))  # a fast unit
    prog = PhysicsPrognoser(mode="backlash", config=CFG)
    fit = prog.fit(jax.random.key(0), [tr for _, tr in fleet[:6]])
    # the training lives' own constants are read from their growth and usage
    truths = np.array([th for th, _ in fleet[:6]])
    np.testing.assert_allclose(fit.thetas, truths, rtol=0.15)
    assert fit.sigma_q == pytest.approx(SIGMA_Q, rel=0.5)
    assert fit.sigma_y == pytest.approx(SIGMA_Y, rel=0.3)
    fc = prog.predict(jax.random.key(1), fit, stream_of(unit))
    first, last = fc.theta[0, 1], fc.theta[-1, 1]
    target = math.log(theta_true)
    assert abs(last - target) < 0.1 < abs(fit.log_theta[0] - target), (first, last, target, fit.log_theta)
    # the size follows the truth
    size = np.interp(fc.times, unit.t_fh, unit.size_pct)
    assert np.median(np.abs(fc.theta[:, 0] - size)) < 4.0


def test_rul_intervals_are_calibrated_over_many_lives(fleet):
    """Each of 20 lives predicted from 6 others: over every prediction, the 50 % and 90 % intervals
    hold the true RUL about as often as they say, and RA is high."""
    prog = PhysicsPrognoser(mode="backlash", config=CFG)
    cfg = MetricConfig()
    cover50, cover90, ra = [], [], []
    for i in range(20):
        _, unit = fleet[i]
        train = [tr for j, (_, tr) in enumerate(fleet) if j != i][:6]
        fit = prog.fit(jax.random.key(i), train)
        up = score_forecast(prog.predict(jax.random.key(100 + i), fit, stream_of(unit)), unit.t_eol_fh, cfg)
        n = up.times.size
        cover50.append(up.metrics["coverage_50"] * n)
        cover90.append(up.metrics["coverage_90"] * n)
        ra.append((up.metrics["ra_mean"], n))
    total = sum(n for _, n in ra)
    c50, c90 = sum(cover50) / total, sum(cover90) / total
    assert 0.38 <= c50 <= 0.65 and 0.82 <= c90 <= 0.97, (c50, c90)
    assert np.mean([r for r, _ in ra]) > 0.75


def test_causal_predictions_and_bad_input():
    rng = np.random.default_rng(3)
    lives = [synth_life(rng, u)[1] for u in range(4)]
    prog = PhysicsPrognoser(mode="backlash", config=CFG)
    fit = prog.fit(jax.random.key(0), lives[1:])
    unit = lives[0]
    ref = prog.predict(jax.random.key(2), fit, stream_of(unit))
    cut = int(np.searchsorted(unit.t_fh, ref.times[ref.times.size // 2]))
    late = unit._replace(y=np.where(np.arange(unit.y.size) > cut, unit.y + 30.0, unit.y),
                         flights=unit.flights._replace(usage={"ob_bearing_work_nm": np.where(
                             unit.flights.flight >= unit.flight[cut], 1e5, unit.flights.usage["ob_bearing_work_nm"])}))
    got = prog.predict(jax.random.key(2), fit, stream_of(late))
    k = int(np.sum(ref.times <= unit.t_fh[cut]))
    np.testing.assert_array_equal(got.samples[:k], ref.samples[:k])
    assert not np.array_equal(got.samples[k + 1:], ref.samples[k + 1:])
    with pytest.raises(ValueError, match="only a detected unit"):
        prog.predict(jax.random.key(0), fit, stream_of(unit._replace(t_detect_fh=float("nan"))))
    with pytest.raises(ValueError, match="needs its flight log"):
        prog.fit(jax.random.key(0), [tr._replace(flights=None) for tr in lives[1:]])
    with pytest.raises(ValueError, match="unknown key"):
        PhysicsPrognoser.from_settings("backlash", {"particles": 3})
