"""Dryden turbulence (MIL-F-8785C): parameters, exact discretisation, variance and PSD."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from ehsa_jax.scenario import turbulence as tb

FT = 0.3048


def test_parameters_match_mil_f_8785c():
    # above 2000 ft: POE table, L = 1750 ft for all three components
    h = jnp.asarray([35000.0 * FT, 15000.0 * FT, 7500.0 * FT])
    for sev, row in zip(range(3), ([0.4, 4.6, 6.7], [5.0, 8.0, 10.1], [16.0, 22.1, 23.6])):
        sigma, length = tb.dryden_parameters(h, sev)
        np.testing.assert_allclose(sigma, np.asarray(row)[:, None] * FT * np.ones((1, 3)), rtol=1e-12)
        np.testing.assert_allclose(length, 1750.0 * FT, rtol=1e-12)
    # low altitude, 500 ft, moderate (W20 = 30 kt): closed forms of the standard
    sigma, length = tb.dryden_parameters(jnp.asarray(500.0 * FT), 1)
    c = 0.177 + 0.000823 * 500.0
    sw = 0.1 * 30.0 * tb.KT
    np.testing.assert_allclose(sigma, [sw / c**0.4, sw / c**0.4, sw], rtol=1e-12)
    np.testing.assert_allclose(length, np.asarray([500.0 / c**1.2, 500.0 / c**1.2, 500.0]) * FT, rtol=1e-12)


def test_parameters_continuous_through_transition():
    h = jnp.linspace(900.0, 2100.0, 1201) * FT
    for sev in range(3):
        sigma, length = tb.dryden_parameters(h, sev)
        # linear interpolation between 1000 and 2000 ft: no jumps larger than one grid step of slope
        for a in (sigma, length):
            jumps = np.abs(np.diff(np.asarray(a), axis=0))
            assert jumps.max() < 0.01 * np.abs(np.asarray(a)).max()
        mid = tb.dryden_parameters(jnp.asarray(1500.0 * FT), sev)[0]
        lo = tb.dryden_parameters(jnp.asarray(1000.0 * FT), sev)[0]
        hi = tb.dryden_parameters(jnp.asarray(2000.0 * FT), sev)[0]
        np.testing.assert_allclose(mid, 0.5 * (lo + hi), rtol=1e-12)


def _parameters_reference(h_ft, sev):
    """MIL-F-8785C σ and L of (u, v, w) at one altitude [ft], in NumPy (np.interp of the POE table)."""
    w20 = tb.W20_KT[sev] * tb.KT

    def low(h):
        c = 0.177 + 0.000823 * h
        return [0.1 * w20 / c**0.4] * 2 + [0.1 * w20], [h / c**1.2 * FT] * 2 + [h * FT]

    def high(h):
        s = np.interp(h, tb.POE_ALTITUDE_FT, tb.POE_SIGMA_FT_PER_S[sev]) * FT
        return [s] * 3, [1750.0 * FT] * 3

    if h_ft < 1000.0:
        return low(h_ft)
    if h_ft > 2000.0:
        return high(h_ft)
    f = (h_ft - 1000.0) / 1000.0
    (s1, l1), (s2, l2) = low(1000.0), high(2000.0)
    return [a + f * (b - a) for a, b in zip(s1, s2)], [a + f * (b - a) for a, b in zip(l1, l2)]


def test_parameters_equal_a_reference_on_a_dense_grid():
    # every branch, every table segment and beyond the table (85,000 ft), all three severities
    h_ft = np.concatenate([np.linspace(10.0, 2500.0, 997), np.linspace(2500.0, 85000.0, 3001)])
    for sev in range(3):
        sigma, length = (np.asarray(a) for a in tb.dryden_parameters(jnp.asarray(h_ft * FT), sev))
        ref = [_parameters_reference(h, sev) for h in h_ft]
        np.testing.assert_allclose(sigma, [r[0] for r in ref], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(length, [r[1] for r in ref], rtol=1e-12)
    # severity per sample (broadcast against the altitude)
    sev = jnp.asarray([0, 1, 2, 1])
    sigma, _ = tb.dryden_parameters(jnp.full((4,), 30000.0 * FT), sev)
    np.testing.assert_allclose(sigma[:, 0], [_parameters_reference(30000.0, int(s))[0][0] for s in sev], rtol=1e-12)


def test_sample_equals_the_step_by_step_update(getkey):
    # the precomputed-coefficient scan is the recurrence of dryden_update, sample by sample
    n, dt = 300, 0.1
    v = jnp.linspace(60.0, 240.0, n)
    h = jnp.linspace(5.0, 4000.0, n)
    key = getkey()
    gust, z = tb.dryden_series(key, v, h, 2, dt)
    sigma, length = tb.dryden_parameters(h, 2)
    with jax.threefry_partitionable(False):  # the scenario's stream layout
        eta = jax.random.normal(jax.random.split(key)[1], (5, n))
    zk = z[0]
    for k in range(n - 1):
        zk = tb.dryden_update(zk, eta[:, k], length[k], v[k], dt)
        np.testing.assert_allclose(z[k + 1], zk, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gust, tb.dryden_output(z, sigma), rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("a", [1e-5, 1e-3, 0.05, 0.3, 0.499, 0.501, 0.99, 3.0, 8.0])
def test_second_order_transition_is_exact(a):
    # reference: expm of the normalised state matrix and Van Loan's integral for Q
    tau = 1.0
    A = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    B = np.array([[0.0], [1.0 / tau**2]])
    D = np.diag([1.0, tau])  # z = c^{-1} D x, c = sqrt(pi/(4 tau))
    c = np.sqrt(np.pi / (4.0 * tau))
    Az = D @ A @ np.linalg.inv(D)
    Bz = D @ B / c
    T = a * tau
    M = np.block([[-Az, np.pi * Bz @ Bz.T], [np.zeros((2, 2)), Az.T]]) * T
    E = scipy.linalg.expm(M)
    phi_ref = scipy.linalg.expm(Az * T)
    # Van Loan's block loses digits to e^{+aT} for large a, where I - Phi Phi^T has no cancellation
    q_ref = E[2:, 2:].T @ E[:2, 2:] if a < 2.0 else np.eye(2) - phi_ref @ phi_ref.T
    phi, chol = tb.second_order_transition(jnp.asarray(a))
    np.testing.assert_allclose(phi, phi_ref, rtol=1e-10, atol=1e-14)
    q = np.asarray(chol @ chol.T)
    np.testing.assert_allclose(q, q_ref, rtol=1e-7, atol=1e-15)
    # the normalised state keeps unit covariance
    np.testing.assert_allclose(np.asarray(phi @ phi.T) + q, np.eye(2), atol=1e-12)


def test_transition_finite_for_extreme_steps():
    phi, chol = tb.second_order_transition(jnp.asarray([1e-9, 500.0, 1e4]))
    assert np.isfinite(np.asarray(phi)).all() and np.isfinite(np.asarray(chol)).all()
    np.testing.assert_allclose(np.asarray(chol[1:] @ jnp.swapaxes(chol[1:], -1, -2)), np.eye(2)[None] * np.ones((2, 1, 1)), atol=1e-12)


N_SAMPLES, N_SEQ = 32768, 32


@jax.jit
def _series(keys, v, h, sev, dt):
    # one compilation for both spectral tests: airspeed, altitude, severity and step are traced
    vv = jnp.full((N_SAMPLES,), v)
    hh = jnp.full((N_SAMPLES,), h)
    return jax.vmap(lambda k: tb.dryden_series(k, vv, hh, sev, dt)[0])(keys)


def _long_series(key, v, h, sev, dt):
    return np.asarray(_series(jax.random.split(key, N_SEQ), jnp.asarray(v), jnp.asarray(h), jnp.asarray(sev, jnp.int32),
                              jnp.asarray(dt)))


def test_variance_and_psd_match_analytic():
    v, h, sev, dt = 200.0, 20000.0 * FT, 2, 0.05
    sigma, length = (np.asarray(a) for a in tb.dryden_parameters(jnp.asarray(h), sev))
    gust = _long_series(jax.random.key(7), v, h, sev, dt)  # (32, 32768, 3)
    fs = 1.0 / dt
    for j, comp in enumerate("uvw"):
        var = gust[..., j].var()
        assert abs(var / sigma[j] ** 2 - 1.0) < 0.10, (comp, var, sigma[j] ** 2)
        f, p = scipy.signal.welch(gust[..., j], fs=fs, nperseg=2048, axis=-1)
        p = p.mean(axis=0)
        ref = 2.0 * np.pi * np.asarray(tb.dryden_psd(jnp.asarray(2 * np.pi * f), sigma[j], length[j], v, comp))
        edges = np.geomspace(0.06, 2.0, 7)
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (f >= lo) & (f < hi)
            ratio = p[m].mean() / ref[m].mean()
            assert abs(ratio - 1.0) < 0.10, (comp, lo, hi, ratio)


def test_psd_at_controller_rate_and_low_altitude():
    # 1 kHz (a = T/tau ~ 2e-3..2e-2: the small-a series path), 15 ft: short low-altitude scales
    v, h, sev, dt = 80.0, 15.0 * FT, 1, 1e-3
    sigma, length = (np.asarray(a) for a in tb.dryden_parameters(jnp.asarray(h), sev))
    gust = _long_series(jax.random.key(11), v, h, sev, dt)
    nper = 8192
    df = 1.0 / (nper * dt)
    for j, comp in enumerate("uvw"):
        assert abs(gust[..., j].var() / sigma[j] ** 2 - 1.0) < 0.10, comp
        f, p = scipy.signal.welch(gust[..., j], fs=1.0 / dt, nperseg=nper, axis=-1)
        p = p.mean(axis=0)
        ref = 2.0 * np.pi * np.asarray(tb.dryden_psd(jnp.asarray(2 * np.pi * f), sigma[j], length[j], v, comp))
        f_c = 1.0 / (2.0 * np.pi * length[j] / v)
        edges = np.geomspace(max(0.3 * f_c, 8 * df), 30.0 * f_c, 6)
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (f >= lo) & (f < hi)
            assert m.sum() >= 5
            assert abs(p[m].mean() / ref[m].mean() - 1.0) < 0.10, (comp, lo, hi)


def test_analytic_psd_integrates_to_variance():
    w = jnp.asarray(np.geomspace(1e-6, 1e6, 200001))
    for comp in "uvw":
        phi = np.asarray(tb.dryden_psd(w, 2.0, 300.0, 150.0, comp))
        assert abs(np.trapezoid(phi, np.asarray(w)) / 4.0 - 1.0) < 1e-3
    with pytest.raises(ValueError, match="unknown Dryden component 'x'"):
        tb.dryden_psd(w, 1.0, 1.0, 1.0, "x")


def test_jit_matches_eager_and_state_continues(getkey):
    z = jax.random.normal(getkey(), (5,))
    eta = jax.random.normal(getkey(), (5,))
    ell = jnp.asarray([300.0, 300.0, 100.0])
    eager = tb.dryden_update(z, eta, ell, 150.0, 0.1)
    jitted = jax.jit(tb.dryden_update, static_argnums=4)(z, eta, ell, 150.0, 0.1)
    np.testing.assert_allclose(eager, jitted, rtol=1e-13, atol=1e-15)
    # restarting from a stored state gives the stored output at that sample
    v = jnp.full((200,), 150.0)
    h = jnp.linspace(100.0, 3000.0, 200)
    series = jax.jit(tb.dryden_series, static_argnums=(3, 4))
    g1, z1 = series(getkey(), v, h, 1, 0.1)
    g3, _ = series(getkey(), v[50:], h[50:], 1, 0.1, z1[50])
    np.testing.assert_allclose(g3[0], g1[50], rtol=1e-12)


def test_gust_force_formula():
    f = tb.gust_force(jnp.asarray([2.0, 2.0]), jnp.asarray([200.0, 0.0]), jnp.asarray([1.3e6, 1.3e6]), 0.155, 0.4)
    np.testing.assert_allclose(f, [1.3e6 * 0.155 * 0.4 * 2.0 / 200.0, 0.0])


def test_float32_track_stays_float32(getkey):
    # the campaign's sweeps run in float32 under strict dtype promotion
    h = jnp.linspace(0.0, 12000.0, 64, dtype=jnp.float32)
    v = jnp.full((64,), 200.0, jnp.float32)
    sigma, length = tb.dryden_parameters(h, 1)
    gust, z = tb.dryden_series(getkey(), v, h, 1, 0.1)
    assert {a.dtype for a in (sigma, length, gust, z)} == {jnp.dtype(jnp.float32)}
    ref, _ = tb.dryden_parameters(h.astype(jnp.float64), 1)
    np.testing.assert_allclose(sigma, ref, rtol=1e-5, atol=1e-6)
