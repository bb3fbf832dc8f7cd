"""Scenario: settings validation, flight plan and usage track, k_L profile, commands, windows, pre-flight."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import scenario as sc
from ehsa_jax.scenario import commands as cm
from ehsa_jax.scenario import environment as env
from ehsa_jax.scenario import flight as fm
from ehsa_jax.scenario import preflight as pf
from ehsa_jax.scenario.settings import ScenarioSettings

SHORT = {
    "flight": {"mean_duration_h": 1.0, "min_duration_h": 0.75, "max_duration_h": 1.5, "taxi_out_min_s": 300.0,
               "taxi_out_max_s": 600.0, "taxi_in_min_s": 200.0, "taxi_in_max_s": 300.0},
    "turbulence": {"severity_probability": {"light": 0.0, "moderate": 1.0, "severe": 0.0}},
}


@pytest.fixture(scope="module")
def settings() -> ScenarioSettings:
    return sc.from_dict(SHORT)


@pytest.fixture(scope="module")
def flight(settings):
    return jax.jit(sc.sample_flight, static_argnums=1)(jax.random.key(3), settings)


@pytest.fixture(scope="module")
def windows_fn(settings):
    return jax.jit(lambda k, f, i: (sc.window_inputs(k, f, settings, i), sc.window_times(f, settings)))


# ----------------------------------------------------------------------------------------------
# settings
# ----------------------------------------------------------------------------------------------


def test_defaults_round_trip_and_partial_tables():
    d = sc.defaults()
    assert sc.from_dict(sc.to_dict(d)) == d
    assert sc.from_dict({}) == d
    s = sc.from_dict({"windows": {"cruise": 6}, "preflight": {"step_sizes_m": [0.002, 0.01]}})
    assert s.windows.count == 10 and s.preflight.step_sizes_m == (0.002, 0.01)
    assert s.flight == d.flight
    assert hash(s) != hash(d)  # hashable: usable as a static argument
    assert d.flight.mean_duration_h == 5.0 and d.windows.count == 8 and d.windows.length_s == 10.0
    assert 10.0 <= d.usage_rate_hz <= 20.0


@pytest.mark.parametrize(
    "table, message",
    [
        ({"flight": {"mean_duration_h": -1.0}}, r"scenario\.flight\.mean_duration_h = -1\.0 is out of range \[0\.5, 20\.0\]"),
        ({"flight": {"taxi_in_min_s": -5}}, r"scenario\.flight\.taxi_in_min_s = -5\.0 is out of range \[0\.0, 7200\.0\]"),
        ({"turbulence": {"severity_probability": {"extreme": 0.1}}},
         r"unknown severity 'extreme', allowed: light, moderate, severe"),
        ({"turbulence": {"severity_probability": {"light": 0.5}}}, r"severity_probability sums to 0\.75"),
        ({"flight": {"mean_duration_h": "5"}}, r"scenario\.flight\.mean_duration_h = '5' has type str, expected a number"),
        ({"commands": {"max_events_per_sample": 2.5}}, r"max_events_per_sample = 2\.5 has type float, expected an integer"),
        ({"flight": {"duraton_h": 5.0}}, r"scenario\.flight: unknown key 'duraton_h', allowed: duration_distribution"),
        ({"flight": {"duration_distribution": "weibull"}}, r"'weibull' is not allowed, allowed: gamma, lognormal"),
        ({"flight": 3}, r"scenario\.flight = 3 has type int, expected a table"),
        ({"windows": {"climb": 60}}, r"scenario\.windows\.climb = 60 windows of 10\.0 s do not fit in the shortest climb"),
        ({"windows": {"length_s": 500.0, "cruise": 20}}, r"do not fit in the shortest (climb|cruise)"),
        ({"flight": {"min_duration_h": 6.0}}, r"min_duration_h = 6\.0 must not exceed scenario\.flight\.mean_duration_h"),
        ({"preflight": {"step_sizes_m": [0.001, -0.002]}}, r"step_sizes_m\[1\] = -0\.002 is out of range"),
        ({"usage_rate_hz": 50.0}, r"scenario\.usage_rate_hz = 50\.0 is out of range \[10\.0, 20\.0\]"),
    ],
)
def test_bad_settings_raise_clear_errors(table, message):
    with pytest.raises(ValueError, match=message):
        sc.from_dict(table)


def test_error_path_uses_where():
    with pytest.raises(ValueError, match=r"^campaign\.scenario\.flight\.climb_fraction = 0\.9 is out of range"):
        sc.from_dict({"flight": {"climb_fraction": 0.9}}, where="campaign.scenario")


# ----------------------------------------------------------------------------------------------
# flight plan and usage track
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plans_fn():
    s = sc.defaults()
    return jax.jit(jax.vmap(lambda k: fm.sample_plan(k, s)))


def test_air_time_distribution(plans_fn):
    plans = plans_fn(jax.random.split(jax.random.key(0), 4000))
    h = np.asarray(plans.air_time_s) / 3600.0
    assert abs(h.mean() / 5.0 - 1.0) < 0.02
    assert abs(h.std() / (0.2 * 5.0) - 1.0) < 0.1
    assert h.min() >= 2.0 and h.max() <= 8.0
    d = np.asarray(plans.phase_durations_s)
    np.testing.assert_allclose(d[:, 1:4].sum(axis=1), np.asarray(plans.air_time_s), rtol=1e-12)
    assert (d > 0).all()
    np.testing.assert_allclose(np.median(d[:, 1] / d[:, 1:4].sum(1)), 0.10, rtol=0.05)
    sev = np.bincount(np.asarray(plans.severity), minlength=3) / 4000
    np.testing.assert_allclose(sev, [0.75, 0.20, 0.05], atol=0.025)


def test_sample_plan_vmap_matches_loop(getkey, plans_fn):
    s = sc.defaults()
    keys = jax.random.split(getkey(), 2)
    batched = plans_fn(keys)  # jit(vmap) against an eager loop
    for i in range(2):
        one = fm.sample_plan(keys[i], s)
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(batched)):
            np.testing.assert_allclose(a, b[i], rtol=1e-12)


def test_usage_track_static_length_and_mask(flight, settings):
    u, p = flight.usage, flight.plan
    assert u.time_s.shape == (settings.n_usage,)
    v = np.asarray(u.valid)
    n_valid = v.sum()
    assert v[:n_valid].all() and not v[n_valid:].any()  # valid prefix, padding after
    assert abs(n_valid / settings.usage_rate_hz - float(p.t_end_s)) <= 1.0 / settings.usage_rate_hz + 1e-9
    assert (np.asarray(u.phase)[~v] == -1).all()
    assert (np.asarray(u.p_supply_pa)[~v] == 0).all()
    ph = np.asarray(u.phase)[v]
    assert (np.diff(ph) >= 0).all() and set(ph) == {0, 1, 2, 3, 4}
    cruise = np.asarray(u.phase) == 2
    np.testing.assert_allclose(np.asarray(u.altitude_m)[cruise], float(p.cruise_altitude_m))
    np.testing.assert_allclose(np.asarray(u.tas_m_per_s)[cruise], float(p.cruise_tas_m_per_s), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(u.mach)[cruise], float(p.cruise_mach), rtol=1e-9)
    t_f = np.asarray(u.temp_fluid_k)[v]
    assert 230.0 < t_f.min() and t_f.max() < 400.0
    assert (np.asarray(u.sigma_w_m_per_s)[np.asarray(u.phase) % 4 == 0] == 0).all()
    assert (np.asarray(u.sigma_w_m_per_s)[cruise] > 0).all()  # moderate turbulence at cruise altitude


def test_k_load_profile_follows_paper_law(flight, settings):
    u, p = flight.usage, flight.plan
    kmax = settings.loads.k_load_max_n_per_m
    t, k, ph = np.asarray(u.time_s), np.asarray(u.k_load_n_per_m), np.asarray(u.phase)
    assert (k[(ph == 0) | (ph == 4) | (ph == -1)] == 0).all()  # no airspeed on ground
    np.testing.assert_allclose(k[ph == 2], kmax, rtol=1e-12)
    for phase, t0, t1, k0, k1 in ((1, p.t_takeoff_s, p.t_top_of_climb_s, 0.3, 1.0),
                                  (3, p.t_top_of_descent_s, p.t_landing_s, 1.0, 0.3)):
        m = ph == phase
        expected = kmax * (k0 + (k1 - k0) * (t[m] - float(t0)) / float(t1 - t0))
        np.testing.assert_allclose(k[m], expected, rtol=1e-9)  # linear in time, 0.3 k_Lmax at the ground end
        d = np.diff(k[m])
        assert (d > 0).all() if k1 > k0 else (d < 0).all()
        # s is proportional to q - q_TO (s ∝ q̄)
        q = np.asarray(u.qbar_pa)[m]
        s = np.asarray(u.s_load)[m]
        v_gnd = settings.flight.takeoff_tas_m_per_s if phase == 1 else settings.flight.landing_tas_m_per_s
        q_gnd = 0.5 * float(sc.isa(jnp.asarray(0.0))[2]) * v_gnd**2
        np.testing.assert_allclose(q - q_gnd, s * (float(p.cruise_qbar_pa) - q_gnd), rtol=1e-9)
        assert s.min() < 0.01 and s.max() > 0.99


def test_command_event_statistics_match_settings():
    c = sc.defaults().commands
    n, dt, rate = 200_000, 0.1, 5.0
    t0 = dt * jnp.arange(n, dtype=jnp.float64)
    drawn = jax.jit(lambda t: cm.track_events(jax.random.key(5), t, jnp.full_like(t, rate), dt, c, rate))(t0)
    ev = drawn.events
    assert int(np.asarray(drawn.dropped).sum()) == 0
    active, large = np.asarray(ev.active), np.asarray(ev.large)
    amp, dur = np.abs(np.asarray(ev.amplitude_m)), np.asarray(ev.duration_s)
    n_ev = active.sum()
    # truncated Poisson mean: E[min(N, M)]
    lam, m = rate * dt, c.max_events_per_sample
    pk = np.exp(-lam) * lam ** np.arange(m) / np.cumprod(np.r_[1, np.arange(1, m)])
    mean_trunc = (np.arange(m) * pk).sum() + m * (1 - pk.sum())
    assert abs(n_ev / n / mean_trunc - 1.0) < 0.01
    share_large = large.sum() / n_ev
    assert abs(share_large - c.large_fraction) < 0.004
    small = active & ~large
    mu, cap = c.small_amplitude_m, c.small_amplitude_max_m
    assert abs(amp[small].mean() / (mu * (1 - np.exp(-cap / mu))) - 1.0) < 0.02
    assert amp[small].max() <= cap + 1e-15
    assert amp[large].min() >= c.large_amplitude_min_m and amp[large].max() <= c.large_amplitude_max_m
    assert dur[small].max() <= c.small_duration_max_s and dur[large].min() >= c.large_duration_min_s
    # paper §6.1: most commands are small and short, large ones seldom
    assert np.median(amp[active]) < 1e-3 and share_large < 0.1
    sign = np.sign(np.asarray(ev.amplitude_m)[active])
    assert abs(sign.mean()) < 0.02


def test_command_events_independent_across_slots_and_samples():
    # each event takes its own attribute draw: no two active slots share one, and the attributes of
    # consecutive events, of both slots of a sample and of neighbouring samples are uncorrelated
    c = sc.defaults().commands
    n, dt, rate = 200_000, 0.1, 8.0
    t0 = dt * jnp.arange(n, dtype=jnp.float64)
    ev = cm.track_events(jax.random.key(9), t0, jnp.full_like(t0, rate), dt, c, rate).events
    act = np.asarray(ev.active)
    rel = np.asarray(ev.onset_s) - np.asarray(t0)[None]
    both = act[0] & act[1]
    assert both.sum() > 10_000
    onset_in = (rel / dt)[:, both]
    assert abs(np.corrcoef(onset_in[0], onset_in[1])[0, 1]) < 0.03
    assert np.all(onset_in[0] != onset_in[1])
    a0 = np.asarray(ev.amplitude_m)[0][act[0]]
    assert abs(np.corrcoef(np.abs(a0[:-1]), np.abs(a0[1:]))[0, 1]) < 0.02
    # uniform onsets within the sample (Kolmogorov–Smirnov distance of 10^5 draws)
    x = np.sort(onset_in[0])
    ks = np.max(np.abs(x - (np.arange(1, x.size + 1) - 0.5) / x.size))
    assert ks < 1.63 / np.sqrt(x.size)


def test_command_events_beyond_the_reserve_are_dropped_and_counted():
    # a reserve sized for a rate 10 x too low: the first E events are kept in sample order, the
    # others counted in `dropped`, sample by sample, and the counts add up
    c = sc.defaults().commands
    n, dt, rate = 50_000, 0.1, 2.0
    t0 = dt * jnp.arange(n, dtype=jnp.float64)
    key = jax.random.key(11)
    full = cm.track_events(key, t0, jnp.full_like(t0, rate), dt, c, rate)
    low = cm.track_events(key, t0, jnp.full_like(t0, rate), dt, c, rate / 10)
    cap = cm.event_capacity(n, dt, c, rate / 10)
    n_full = np.asarray(full.events.active).sum(axis=0)
    n_low = np.asarray(low.events.active).sum(axis=0)
    assert int(np.asarray(full.dropped).sum()) == 0
    assert n_low.sum() == cap and np.asarray(low.dropped).sum() == n_full.sum() - cap
    np.testing.assert_array_equal(n_low + np.asarray(low.dropped), n_full)
    last = np.flatnonzero(n_low)[-1]
    assert np.all(np.asarray(low.dropped)[:last] == 0) and np.all(n_low[last + 1:] == 0)


def test_event_capacity_bound_holds_for_a_high_rate():
    # the Bernstein reserve at a risk of e^-4 (1.8 %) is exceeded in about that share of tracks or
    # less (a bound), and at 1e-12 never in 400 tracks; the counts' spread is Poisson
    c = sc.defaults().commands
    n, dt, rate = 2_000, 0.1, 3.0
    t0 = dt * jnp.arange(n, dtype=jnp.float64)
    keys = jax.random.split(jax.random.key(13), 400)
    counts = jax.vmap(lambda k: jnp.sum(cm.track_events(k, t0, jnp.full_like(t0, rate), dt, c, 100.0)
                                        .events.active))(keys)
    counts = np.asarray(counts)
    assert counts.max() <= cm.event_capacity(n, dt, c, rate)
    share = np.mean(counts > cm.event_capacity(n, dt, c, rate, log_risk=4.0))
    assert share <= 0.03
    assert 0.8 < counts.var() / counts.mean() < 1.2


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_pulses_on_grid_equal_the_full_sum(dtype):
    # the basic sequence of a usage track, plus pulses cut by the start and the end of the grid and
    # two overlapping ones: every sample equal to the full evaluation, to round-off (a sample the
    # window missed would differ by up to the amplitude, 1e-3)
    c = ScenarioSettings().commands
    dt, n = 0.1, 3001
    t = dt * jnp.arange(n, dtype=dtype)
    basic = cm.basic_events(jnp.asarray(40.0, dtype), jnp.asarray(120.0, dtype), jnp.asarray(200.0, dtype),
                            jnp.asarray(280.0, dtype), c)
    extra = cm.CommandEvents(
        onset_s=jnp.asarray([-2.0, 298.5, 150.03, 151.0, 12.34], dtype),
        amplitude_m=jnp.asarray([1e-3, -2e-3, 3e-3, 1e-3, 5e-4], dtype),
        duration_s=jnp.asarray([c.rotation_duration_s, c.rotation_duration_s, c.turn_duration_s,
                                c.rotation_duration_s, c.turn_duration_s], dtype),
        large=jnp.ones((5,), bool), active=jnp.asarray([True, True, True, True, False]))
    events = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), basic, extra)
    d_max = max(c.rotation_duration_s, c.turn_duration_s)
    full = cm.sum_pulses(t, events, c.edge_fraction)
    grid = jax.jit(cm.sum_pulses_on_grid, static_argnums=(2, 3, 4))(t, events, c.edge_fraction, dt, d_max)
    tol = 16 * float(jnp.finfo(dtype).eps) * 6e-3
    np.testing.assert_allclose(np.asarray(grid), np.asarray(full), rtol=0, atol=tol)
    assert np.count_nonzero(np.asarray(full)) > 300  # the pulses are there
    phase = jnp.zeros((n,), jnp.int32)
    np.testing.assert_allclose(np.asarray(cm.basic_command(t, phase, basic, c, dt)),
                               np.asarray(cm.basic_command(t, phase, basic, c)), rtol=0, atol=tol)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_pulse_sum_skips_idle_slots_and_equals_the_sum_over_every_slot(dtype):
    # windows of events with 0 to 40 active slots of 120 (inactive slots carry junk amplitudes and a
    # zero duration, whose pulse would be NaN); vmapped, the loop over the active slots runs to the
    # batch's largest count, so each row must also equal its own unbatched sum (to round-off: a
    # junk slot added past a row's count would move it by ~1)
    c = ScenarioSettings().commands
    dt, n, m = 1e-3, 4000, 120
    t = 100.0 + dt * jnp.arange(n, dtype=dtype)
    rng = np.random.default_rng(5)
    counts = [0, 1, 7, 40]
    rows = []
    for k in counts:
        act = np.zeros(m, bool)
        act[rng.choice(m, k, replace=False)] = True
        onset = 100.0 + rng.uniform(-3.0, 4.0, m)
        dur = np.where(act, rng.uniform(0.1, 4.0, m), 0.0)
        amp = np.where(act, rng.normal(0.0, 1e-3, m), rng.normal(0.0, 1.0, m))
        rows.append((onset, amp, dur, act))
    onset, amp, dur, act = (np.stack(x) for x in zip(*rows))
    ev = cm.CommandEvents(onset_s=jnp.asarray(onset, dtype), amplitude_m=jnp.asarray(amp, dtype),
                          duration_s=jnp.asarray(dur, dtype), large=jnp.asarray(act), active=jnp.asarray(act))
    batched = np.asarray(jax.jit(jax.vmap(lambda e: cm.sum_pulses(t, e, c.edge_fraction)))(ev))
    tt = np.asarray(t, np.float64)
    eps = float(jnp.finfo(dtype).eps)
    for i, k in enumerate(counts):
        on = act[i]
        # round-off: t - t_e carries ~eps |t| [s], times the steepest edge, summed over the pulses
        slope = np.sum(np.abs(amp[i, on]) * np.pi / (2 * c.edge_fraction * dur[i, on]))
        tol = 8 * eps * (float(tt.max()) * slope + 1e-3 * max(k, 1))
        one = np.asarray(cm.sum_pulses(t, jax.tree.map(lambda a: a[i], ev), c.edge_fraction))
        np.testing.assert_allclose(batched[i], one, rtol=0, atol=tol)
        ref = np.zeros(n)
        for j in np.flatnonzero(on):
            d, r = dur[i, j], c.edge_fraction * dur[i, j]
            up = 0.5 * (1 - np.cos(np.pi * np.clip((tt - onset[i, j]) / r, 0, 1)))
            down = 0.5 * (1 - np.cos(np.pi * np.clip((d - (tt - onset[i, j])) / r, 0, 1)))
            ref += amp[i, j] * np.minimum(up, down)
        np.testing.assert_allclose(batched[i], ref, rtol=0, atol=tol)
        assert (np.count_nonzero(ref) > 500) == (k > 0)


def test_usage_counts_match_phase_rates_and_regenerated_events(flight, settings):
    u, c = flight.usage, settings.commands
    ph = np.asarray(u.phase)
    counts = np.asarray(u.n_cmd_small) + np.asarray(u.n_cmd_large)
    cruise = ph == 2
    rate = counts[cruise].sum() / (cruise.sum() / settings.usage_rate_hz)
    assert abs(rate / c.event_rate_cruise_per_s - 1.0) < 0.1
    share = np.asarray(u.n_cmd_large).sum() / counts.sum()
    assert abs(share - c.large_fraction) < 0.03
    assert counts[ph == -1].sum() == 0
    # the track's events are those of the flight's event key; each starts inside its sample
    dt = 1.0 / settings.usage_rate_hz
    e = cm.track_events(flight.event_key, u.time_s, cm.phase_event_rate(u.phase, c, jnp.float64), dt, c).events
    assert int(np.asarray(u.n_cmd_dropped).sum()) == 0
    np.testing.assert_array_equal(np.asarray(e.active).sum(axis=0), counts)  # slots (M, N)
    np.testing.assert_array_equal(np.asarray(e.large).sum(axis=0), np.asarray(u.n_cmd_large))
    np.testing.assert_allclose(np.where(e.active, e.amplitude_m, 0.0), u.event_amplitude_m, rtol=1e-12, atol=0)
    on = np.asarray(e.active)
    rel = (np.asarray(u.event_onset_s) - np.asarray(u.time_s)[None, :])[on]
    assert rel.min() >= 0.0 and rel.max() < dt


def test_usage_summary(flight, settings):
    s = sc.usage_summary(flight, settings)
    assert abs(float(s["air_time_h"]) * 3600.0 - float(flight.plan.air_time_s)) < 1e-9
    assert int(s["n_cmd_small"]) == int(flight.usage.n_cmd_small.sum())
    assert float(s["f_dist_rms_n"]) > 0 and float(s["f_dist_max_n"]) >= float(s["f_dist_rms_n"])
    assert int(s["severity"]) == 1


# ----------------------------------------------------------------------------------------------
# windows
# ----------------------------------------------------------------------------------------------


def test_window_inputs_shapes_phases_and_limits(flight, settings, windows_fn):
    inp, t = windows_fn(jax.random.key(9), flight, 0)
    k, n = settings.windows.count, settings.n_window_ticks
    assert inp.x_cmd.shape == (k, n) and inp.solenoid_on.shape == (k, n, 2) and t.shape == (k, n)
    for f in dataclasses.fields(inp):
        a = np.asarray(getattr(inp, f.name))
        assert a.shape[:2] == (k, n) and np.isfinite(a).all(), f.name
    # every tick of window k lies in the phase it was placed in
    tr = jax.vmap(lambda tt: fm.trajectory(tt, flight.plan, settings))(t)
    np.testing.assert_array_equal(np.asarray(tr["phase"]), np.asarray(flight.plan.window_phase)[:, None] * np.ones((1, n), int))
    assert list(np.asarray(flight.plan.window_phase)) == [1, 1, 2, 2, 2, 2, 3, 3]
    c = settings.commands
    x = np.asarray(inp.x_cmd)
    assert x.min() >= c.stroke_min_m + c.stroke_margin_m - 1e-12 and x.max() <= c.stroke_max_m - c.stroke_margin_m + 1e-12
    assert np.abs(np.diff(x, axis=1)).max() <= c.rate_limit_m_per_s / settings.windows.rate_hz * (1 + 1e-9)
    assert np.abs(x).max() > 1e-4  # the commands do something
    assert (np.asarray(inp.k_load) > 0.25 * settings.loads.k_load_max_n_per_m).all()
    assert np.asarray(inp.p_supply).std() > 0 and np.asarray(inp.accel_vib).std() > 0


def test_window_turbulence_continues_usage_track(flight, settings, windows_fn):
    inp, t = windows_fn(jax.random.key(9), flight, 0)
    i0 = np.asarray(jax.jit(lambda f: sc.windows.window_start_index(f, settings))(flight))
    np.testing.assert_allclose(np.asarray(t)[:, 0], np.asarray(flight.usage.time_s)[i0], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(inp.f_dist)[:, 0], np.asarray(flight.usage.f_dist_n)[i0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(inp.temp_fluid)[:, 0], np.asarray(flight.usage.temp_fluid_k)[i0], rtol=1e-12)


def test_window_active_actuator_alternates_with_flight_parity(flight, windows_fn):
    key = jax.random.key(4)
    out = [windows_fn(key, flight, i)[0] for i in range(4)]
    for i, inp in enumerate(out):
        sol, lane = np.asarray(inp.solenoid_on), np.asarray(inp.lane)
        active = i % 2
        assert (sol[..., active] == 1.0).all() and (sol[..., 1 - active] == 0.0).all()
        assert (lane == (i // 2) % 2).all()
        # the parity changes the configuration only, not the flight's commands and loads
        np.testing.assert_array_equal(np.asarray(inp.x_cmd), np.asarray(out[0].x_cmd))
        np.testing.assert_array_equal(np.asarray(inp.f_dist), np.asarray(out[0].f_dist))


# ----------------------------------------------------------------------------------------------
# pre-flight check
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def preflight_fn(settings):
    return jax.jit(lambda k: (sc.preflight_inputs(k, settings), sc.preflight_conditions(k, settings)))


def test_preflight_reproducible_and_configurations(preflight_fn, settings):
    a, cond_a = preflight_fn(jax.random.key(1))
    b, _ = preflight_fn(jax.random.key(1))
    c, _ = preflight_fn(jax.random.key(2))
    for x, y, z in zip(jax.tree.leaves(a), jax.tree.leaves(b), jax.tree.leaves(c)):
        np.testing.assert_array_equal(x, y)  # same key -> same inputs
    assert not np.array_equal(a.p_supply, c.p_supply) and not np.array_equal(a.f_dist, c.f_dist)
    np.testing.assert_array_equal(a.x_cmd, c.x_cmd)  # the command sequence itself is fixed
    n = a.n_ticks
    assert a.x_cmd.shape == (4, n)
    assert abs(n / settings.preflight.rate_hz - pf.preflight_segments(settings.preflight)[-1][2]) < 1e-9
    sol, lane = np.asarray(a.solenoid_on), np.asarray(a.lane)
    expected = {0: ([1, 0], 0), 1: ([1, 0], 1), 2: ([0, 1], 0), 3: ([0, 1], 1)}
    for cfg, (s_exp, l_exp) in expected.items():
        assert (sol[cfg] == np.asarray(s_exp, float)).all()
        assert (lane[cfg] == l_exp).all()
        np.testing.assert_array_equal(a.x_cmd[cfg], a.x_cmd[0])
    # the 4 runs are sequential on ground: independent noise, the fluid keeps warming
    assert not np.array_equal(a.accel_vib[0], a.accel_vib[1])
    tf = np.asarray(a.temp_fluid)
    if float(cond_a["temp_ambient_k"]) < 300.0:
        assert tf[3].mean() > tf[0].mean()
    assert (np.asarray(a.x_load_offset) == 0).all()


def test_preflight_command_segments():
    ps = sc.defaults().preflight
    x = pf.preflight_command(ps)
    segs = {name: (t0, t1) for name, t0, t1 in pf.preflight_segments(ps)}
    r = ps.rate_hz

    def seg(name):
        t0, t1 = segs[name]
        return x[int(round(t0 * r)):int(round(t1 * r))]

    assert (seg("settle") == 0).all() and (seg("settle_end") == 0).all()
    for s in ps.step_sizes_m:
        for sign in "+-":
            np.testing.assert_allclose(seg(f"step_{sign}{s * 1e3:g}mm"), float(sign + "1") * s)
            assert (seg(f"return_{sign}{s * 1e3:g}mm") == 0).all()
    ramp = seg("ramp")
    assert abs(ramp.max() - ps.ramp_amplitude_m) < 1e-5 and abs(ramp.min() + ps.ramp_amplitude_m) < 1e-5
    np.testing.assert_allclose(np.abs(np.diff(ramp)).max() * r, ps.ramp_rate_m_per_s, rtol=1e-6)
    sine = seg("sine")
    spec = np.abs(np.fft.rfft(sine))
    f = np.fft.rfftfreq(sine.size, 1.0 / r)
    assert abs(f[spec.argmax()] - ps.sine_frequency_hz) < 1e-9
    assert abs(sine.mean()) < 1e-12  # whole cycles: no offset, so the mean current reads the null bias
    np.testing.assert_allclose(np.abs(sine).max(), ps.sine_amplitude_m, rtol=1e-3)


# ----------------------------------------------------------------------------------------------
# environment
# ----------------------------------------------------------------------------------------------


def test_add_noise(getkey):
    key = getkey()
    sig = {"lvdt_1": jnp.zeros((20000,)), "dp_1": jnp.full((20000,), 1e6), "mode": jnp.ones((5,))}
    out = env.add_noise(key, sig, {"lvdt_1": 2e-5, "dp_1": 4.4e4})
    assert list(out) == list(sig)
    np.testing.assert_allclose(np.std(out["lvdt_1"]), 2e-5, rtol=0.03)
    np.testing.assert_allclose(np.std(out["dp_1"] - 1e6), 4.4e4, rtol=0.03)
    np.testing.assert_array_equal(out["mode"], sig["mode"])
    assert abs(np.corrcoef(out["lvdt_1"], out["dp_1"])[0, 1]) < 0.03  # independent per signal
    again = env.add_noise(key, dict(reversed(list(sig.items()))), {"lvdt_1": 2e-5, "dp_1": 4.4e4})
    np.testing.assert_array_equal(again["lvdt_1"], out["lvdt_1"])  # independent of dict order
    with pytest.raises(ValueError, match=r"levels for unknown signals \['lvdt_3'\]"):
        env.add_noise(key, sig, {"lvdt_3": 1e-5})
    assert set(env.noise_levels(sc.defaults().environment)) >= {"lvdt_1", "lvdt_2", "spool_1", "dp_2", "current_1"}


def test_isa_reference_values():
    t, p, rho, a = sc.isa(jnp.asarray([0.0, 11000.0, 15000.0]))
    np.testing.assert_allclose(t, [288.15, 216.65, 216.65], rtol=1e-9)
    np.testing.assert_allclose(p, [101325.0, 22632.0, 12045.0], rtol=2e-3)
    np.testing.assert_allclose(rho, [1.225, 0.3639, 0.1937], rtol=2e-3)
    np.testing.assert_allclose(a[0], 340.29, rtol=1e-3)
