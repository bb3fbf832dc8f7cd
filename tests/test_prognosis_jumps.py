"""The compound-Poisson degradation model: noise model, jump statistics, transition, RUL, family choice."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax.prognosis import jumps as JP
from ehsa_jax.phm import lives as LV
from ehsa_jax.phm import paper as PF
from ehsa_jax.prognosis.models import JumpDiffusionDegradation
from ehsa_jax.prognosis.particle_filter import ParticleFilterState
from ehsa_jax.prognosis.rul import HazardZone, predict_rul


def _jump_life(rng, *, rate, m, s, drift, s0, rho, dt=5.0, t_end=1000.0):
    """(τ, x, y): a compound-Poisson life sampled every dt [FH] (at most one jump per interval, λdt << 1)."""
    tau = np.arange(0.0, t_end + 0.5 * dt, dt)
    jump = rng.random(tau.size - 1) < -np.expm1(-rate * dt)
    size = np.exp(m + s * rng.standard_normal(tau.size - 1))
    x = np.concatenate([[0.0], np.cumsum(drift * dt + np.where(jump, size, 0.0))])
    y = x + (s0 + rho * np.abs(x)) * rng.standard_normal(x.size)
    return tau, x, y, int(jump.sum())


def test_noise_model_recovers_level_dependent_scatter():
    rng = np.random.default_rng(1)
    s0, rho = 0.02, 0.03
    series = []
    for _ in range(6):
        t = np.arange(300.0)
        x = np.linspace(0.0, 4.0, t.size)
        series.append((t, x + (s0 + rho * x) * rng.standard_normal(t.size)))
    got_s0, got_rho = JP.noise_model(series)
    assert got_rho == pytest.approx(rho, rel=0.15)
    assert got_s0 == pytest.approx(s0, rel=0.35)
    # a level-independent scatter gives rho ~ 0
    flat = [(t, 0.05 * rng.standard_normal(t.size) + np.linspace(0, 4, t.size)) for _ in range(6)]
    f_s0, f_rho = JP.noise_model(flat)
    assert f_rho < 0.003 and f_s0 == pytest.approx(0.05, rel=0.15)


def test_jump_statistics_recover_rate_sizes_and_drift():
    rng = np.random.default_rng(2)
    rate, m, s, drift = 0.01, 0.0, 0.2, 5e-4
    lives, n_true = [], 0
    for _ in range(20):
        tau, _, y, n = _jump_life(rng, rate=rate, m=m, s=s, drift=drift, s0=0.005, rho=0.002)
        lives.append((tau, y))
        n_true += n
    # a failure level far above every life's end: each life counts one closing jump
    st = JP.jump_statistics(lives, 100.0, noise=(0.005, 0.002), jump_min_frac=0.001)
    assert st.n_jumps == n_true + len(lives)
    assert st.exposure_fh == pytest.approx(20 * 1000.0)
    assert st.log_sizes.size == n_true
    assert float(np.mean(st.log_sizes)) == pytest.approx(m, abs=0.05)
    assert float(np.std(st.log_sizes, ddof=1)) == pytest.approx(s, abs=0.05)
    assert n_true / st.exposure_fh == pytest.approx(rate, rel=0.25)
    assert st.drift == pytest.approx(drift, rel=0.3)
    assert st.jump_share > 0.85
    # a failure level at or below every life's end: no closing jump
    st2 = JP.jump_statistics(lives, float(min(y[-1] for _, y in lives)), noise=(0.005, 0.002), jump_min_frac=0.001)
    assert st2.n_jumps == n_true


def test_jump_transition_moments():
    rate, m, s, drift, sx, dt = 0.02, -0.5, 0.3, 1e-3, 0.01, 5.0
    model = JumpDiffusionDegradation(x0_mean=0.0, x0_std=0.0, drift=drift, sigma_x=sx, rate_mean=rate,
                                     log_size_mean=m, log_size_std=s, sigma_y=0.01, dtype=jnp.float64)
    n = 400_000
    z = model.sample_initial(jax.random.key(0), n)
    eps = model.process_noise.sample(jax.random.key(1), (3, n), jnp.float64)
    e = np.asarray(eps)
    assert abs(e[0].mean()) < 0.01 and abs(e[0].std() - 1) < 0.01 and abs(e[2].std() - 1) < 0.01
    assert e[1].min() >= 0.0 and e[1].max() < 1.0 and abs(e[1].mean() - 0.5) < 0.005
    z1 = jax.vmap(model.transition, in_axes=(1, 1, None, None), out_axes=1)(z, eps, 0.0, dt)
    dx = np.asarray(z1[0])
    p = -math.expm1(-rate * dt)
    ej, ej2 = math.exp(m + 0.5 * s**2), math.exp(2 * m + 2 * s**2)
    mean = drift * dt + p * ej
    var = sx**2 * dt + p * ej2 - (p * ej) ** 2
    assert dx.mean() == pytest.approx(mean, abs=4 * math.sqrt(var / n))
    assert dx.var() == pytest.approx(var, rel=0.03)
    assert np.mean(dx > 5 * sx * math.sqrt(dt)) == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / n))
    np.testing.assert_array_equal(np.asarray(z1[1:]), np.asarray(z[1:]))  # the parameters do not move


def test_jump_rul_is_the_waiting_time_for_the_jumps_to_failure():
    # fixed jumps of size J, no drift, threshold 2.5 J above x = 0: failure at the 3rd jump, RUL ~ Gamma(3, rate)
    rate, J, dt = 0.01, 1.0, 0.5
    model = JumpDiffusionDegradation(x0_mean=0.0, x0_std=0.0, drift=0.0, sigma_x=0.0, rate_mean=rate,
                                     log_size_mean=math.log(J), log_size_std=0.0, sigma_y=0.01, dtype=jnp.float64)
    n = 8000
    z = model.sample_initial(jax.random.key(3), n)
    st = ParticleFilterState(particles=z, log_weights=jnp.full((n,), -math.log(n)), t=jnp.zeros(()),
                             log_evidence=jnp.zeros(()))
    r = predict_rul(model, jax.random.key(4), st, HazardZone(2.5 * J, 2.5 * J, dtype=jnp.float64), dt=dt, n_steps=6000)
    assert float(r.censored) < 1e-3
    # the Gamma(3, rate) mean 3 / rate, resolved to dt (the first step at or after the 3rd jump)
    assert float(r.mean) == pytest.approx(3.0 / rate + 0.5 * dt, rel=4 * math.sqrt(3.0) / 3.0 / math.sqrt(n) + 0.005)
    assert float(r.median) == pytest.approx(2.674 / rate, rel=0.05)  # Gamma(3) median 2.674


def _trajs(kind, rng, n=5, dt=5.0):
    out = []
    for u in range(n):
        if kind == "jump":
            tau, _, y, _ = _jump_life(rng, rate=0.008, m=0.0, s=0.2, drift=2e-4, s0=0.004, rho=0.02, t_end=3000.0, dt=dt)
            # the life ends at the first point at or above 3.5 (the failure level)
            k = int(np.argmax(y >= 3.5)) if np.any(y >= 3.5) else y.size - 1
            t = 300.0 + tau[: k + 1]
            y = y[: k + 1]
            eol = float(t[-1])
        else:
            t = np.arange(300.0, 1300.0, 5.0)
            tau = t - 300.0
            y = 0.05 * np.expm1(tau / (250.0 + 30.0 * u)) + 0.02 * rng.standard_normal(t.size)
            eol = float(t[-1])
        tt = np.concatenate([np.arange(0.0, 300.0, dt), t])
        yy = np.concatenate([0.004 * rng.standard_normal(int(300.0 / dt)), y])
        det = float(t[np.argmax(y > 0.3)]) if np.any(y > 0.3) else float(t[1])
        out.append(LV.Trajectory(unit=u + 1, t_fh=tt, y=yy, t_detect_fh=det, t_eol_fh=eol, t_onset_fh=300.0))
    return out


def test_auto_family_chooses_jumps_only_for_jump_growth():
    rng = np.random.default_rng(5)
    cfg = PF.PrognosisConfig()
    for kind, expect in (("jump", "jump"), ("smooth", "trend")):
        trajs = _trajs(kind, rng)
        zone = LV.hazard_zone(trajs)
        fam, st = PF.degradation_family(trajs, zone, cfg)
        assert fam == expect, (kind, st.jump_share)
    assert PF.degradation_family(trajs, zone, PF.PrognosisConfig(degradation="trend"))[0] == "trend"
    assert PF.degradation_family(trajs, zone, PF.PrognosisConfig(degradation="jump"))[0] == "jump"
    with pytest.raises(ValueError, match="degradation"):
        PF.PrognosisConfig(degradation="poisson")


def test_jump_prognosis_of_a_synthetic_jump_fleet_is_calibrated():
    """Leave-one-out on 12 lives that grow by jumps: at detection, the 90 % RUL interval holds the
    true RUL of about 9 units in 10, and the mean RUL is the truth's within the waiting time's scatter
    (a Gamma of about 3 jumps: coefficient of variation about 0.6)."""
    rng = np.random.default_rng(6)
    trajs = _trajs("jump", rng, n=12, dt=10.0)
    res = PF.prognose_case(trajs, jax.random.key(7), PF.PrognosisConfig(n_particles=400, pred_substeps=2, horizon_factor=2.0))
    assert all(u.description.startswith("jump:") for u in res.units) and len(res.units) == 12
    inside = np.array([u.lower[0] <= u.rul_true[0] <= u.upper[0] for u in res.units])
    assert inside.sum() >= 9
    ratio = np.array([u.mean[0] / u.rul_true[0] for u in res.units])
    assert 0.6 < np.exp(np.mean(np.log(ratio))) < 1.7


def test_jump_model_bad_parameters_name_the_field():
    good = dict(x0_mean=0.0, x0_std=0.0, drift=0.0, sigma_x=0.0, rate_mean=0.01, log_size_mean=0.0,
                log_size_std=0.2, sigma_y=0.01)
    for field, bad in (("rate_mean", -1.0), ("sigma_y", 0.0), ("log_size_std", float("nan")), ("sigma_y_rel", -0.1)):
        with pytest.raises(ValueError, match=f"JumpDiffusionDegradation: {field} must be finite"):
            JumpDiffusionDegradation(**{**good, field: bad})
    model = JumpDiffusionDegradation(**good)

    @jax.jit
    def f(rate):
        return eqx.tree_at(lambda m: m.rate_mean, model, rate).check_params().rate_mean

    with pytest.raises(Exception, match="rate_mean must be finite and >= 0"):
        jax.block_until_ready(f(jnp.asarray(-1.0)))
