"""Calibration: bijectors and priors, gradients against central finite differences (float64),
a self-consistent fit, identifiability flags, NUTS diagnostics, outputs and errors."""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import calibration as CAL
from ehsa_jax.config import nominal
from ehsa_jax import rig as RG

NAMES = ("actuator[0].metering.cd", "actuator[0].first_stage.k_w")
N_TICKS = 150


@pytest.fixture(scope="module")
def synthetic():
    """A small rig (one closed-loop sine, one open-loop current sine, 150 ticks) made by the
    calibration model itself at a known θ, plus Gaussian noise at the channel sigmas."""
    base = nominal(jnp.float64)
    rate = float(base.controller.rate_hz)
    tests = (RG.RigTest("sine", False, 0, "sine", 2.0e-3, 8.0), RG.RigTest("cur", True, 0, "current_sine", 4.0e-3, 8.0))
    defs = [RG.test_signals(t, N_TICKS, rate) for t in tests]
    sigma = RG.sensor_sigma(base)
    empty = RG.RigData({c: np.zeros((2, N_TICKS, 2)) for c in RG.CHANNELS}, np.stack([d[0] for d in defs]),
                       np.stack([d[1] for d in defs]), np.array([False, True]), np.zeros(2, np.int64), np.zeros(2),
                       dict(format=RG.FORMAT, tests=["sine", "cur"], rate_hz=rate, sigma=sigma))
    truth = {"actuator[0].metering.cd": 0.72, "actuator[0].first_stage.k_w": 260.0}
    unit = RG.apply_values(base, truth)
    clean = np.asarray(CAL.model_signals(unit, CAL.rig_batch(unit, empty)))
    rng = np.random.default_rng(0)
    sig = {c: clean[..., k] + sigma[c] * rng.normal(size=clean.shape[:-1]) for k, c in enumerate(RG.CHANNELS)}
    rig = RG.RigData(sig, empty.x_cmd, empty.current, empty.open_loop, empty.active, empty.k_load, empty.meta)
    return CAL.make_problem(rig, NAMES, base=base), truth


def test_bijector_roundtrip_and_prior():
    space = CAL.make_space()
    assert space.names == RG.DEFAULT_PARAMS
    z = jnp.linspace(-3.0, 3.0, len(space.names))
    theta = CAL.to_physical(space, z)
    np.testing.assert_allclose(np.asarray(CAL.to_unconstrained(space, theta)), np.asarray(z), rtol=1e-9, atol=1e-9)
    for k, r in enumerate(space.refs):
        assert r.range[0] <= float(theta[k]) <= r.range[1]
    # z = 0 is the centre of the (log-)band where the box is not clipped by the metadata range
    mid = np.asarray(CAL.to_scale(space, jnp.zeros(len(space.names))))
    sym = np.isclose(np.asarray(space.lo) + np.asarray(space.hi), 2 * np.asarray(space.mean), rtol=1e-12, atol=1e-30)
    assert sym.sum() >= len(space.names) - 1
    np.testing.assert_allclose(mid[sym], np.asarray(space.mean)[sym], rtol=1e-12, atol=1e-30)
    assert np.isfinite(float(CAL.log_prior(space, z)))
    with pytest.raises(ValueError, match="duplicate"):
        CAL.make_space(["actuator[0].metering.cd", "actuator[0].metering.cd"])


def _central_differences(prob, z, h=1e-5):
    def f(q):
        return float(CAL.batch_loss(prob, q[None])[0]) * prob.n_residuals

    return np.array([(f(z.at[k].add(h)) - f(z.at[k].add(-h))) / (2 * h) for k in range(z.shape[0])])


def test_gradient_matches_central_differences(synthetic):
    """Forward mode (the Jacobian that Levenberg-Marquardt and the posterior use) against central
    differences of the objective, float64."""
    prob, _ = synthetic
    z = jnp.asarray([0.3, -0.4])
    r, jac = CAL.problem._residuals_and_jacobian(prob, z)
    g_fwd = np.asarray(jac.T @ (CAL.irls_weights(prob, r) * r) + jax.jacfwd(
        lambda q: 0.5 * jnp.sum(CAL.prior_residuals(prob.space, q) ** 2))(z))
    g_fd = _central_differences(prob, z)
    np.testing.assert_allclose(g_fwd, g_fd, rtol=1e-5)
    assert np.all(np.abs(g_fd) > 1.0)  # the test is not vacuous


@pytest.mark.slow
def test_reverse_gradient_matches_central_differences(synthetic):
    """Reverse mode through the scan with per-tick checkpoints (the adam phase) against central differences."""
    prob, _ = synthetic
    z = jnp.asarray([0.3, -0.4])
    g_rev = np.asarray(jax.jit(jax.grad(lambda q: CAL.objective(prob, q, checkpoint=True)))(z))
    np.testing.assert_allclose(g_rev, _central_differences(prob, z), rtol=1e-5)


@pytest.mark.slow
def test_fit_identifiability_and_posterior(synthetic, getkey):
    prob, truth = synthetic
    res = CAL.fit(prob, getkey(), n_starts=2, lm_iters=5, likelihood="ideal", rescale_groups=False)
    assert res.z_starts.shape == (2, 2) and res.loss_starts.shape == (2,)
    assert res.history[-1] <= res.history[0]
    lin = CAL.linearise(prob, res.z)
    cov, fisher = CAL.laplace(prob, lin)
    idf = CAL.identifiability(prob, lin, cov)
    for k, n in enumerate(NAMES):
        sd = idf["params"][n]["laplace_sd"]
        assert abs(res.theta[k] - truth[n]) < 5 * sd + 1e-3 * truth[n], (n, res.theta[k], truth[n], sd)
        assert "at_bound" not in idf["params"][n]["flags"], idf["params"][n]
    post = CAL.posterior(prob, lin, getkey(), n_chains=2, n_warmup=100, n_samples=150)
    assert post.samples.shape == (2, 150, 2)
    assert np.all(post.rhat < 1.1) and np.all(post.ess > 50)
    assert np.all(post.lo < post.mean) and np.all(post.mean < post.hi)


def test_unidentifiable_parameter_is_flagged(synthetic):
    """The standby damping of actuator 1 has no effect on tests where actuator 1 is active."""
    prob, truth = synthetic
    p2 = CAL.with_space(prob, ("actuator[0].metering.cd", "actuator[0].mode_valve.c_damp"))
    k_w = "actuator[0].first_stage.k_w"
    p2 = eqx.tree_at(lambda p: p.base, p2, RG.apply_values(p2.base, {k_w: truth[k_w]}))
    z_true = CAL.to_unconstrained(p2.space, jnp.asarray([truth["actuator[0].metering.cd"], 5.0e4]))
    lin = CAL.linearise(p2, z_true)
    cov, _ = CAL.laplace(p2, lin)
    flags = CAL.identifiability(p2, lin, cov)["params"]
    assert "not_identifiable" in flags["actuator[0].mode_valve.c_damp"]["flags"]
    assert "not_identifiable" not in flags["actuator[0].metering.cd"]["flags"]


def test_calibration_toml_loads(synthetic, tmp_path):
    prob, truth = synthetic
    values = dict(truth, **{"fluid.bulk_liquid": 1.6e9})
    path = CAL.write_toml(tmp_path / "calibrated.toml", values)
    from ehsa_jax.config import load_pair

    p = load_pair(path, dtype=jnp.float64)
    assert float(p.actuators.metering.cd[0]) == pytest.approx(0.72)
    assert float(p.actuators.metering.cd[1]) == pytest.approx(0.7)  # actuator 2 keeps the nominal
    assert float(p.actuators.first_stage.k_w[0]) == pytest.approx(260.0)
    assert float(p.fluid.bulk_liquid) == pytest.approx(1.6e9)


@pytest.mark.slow
def test_full_posterior_agrees_with_the_linearised_one(synthetic, getkey):
    """On the synthetic rig (made by the model itself), NUTS on the full model, warm-started by the
    linearised run, mixes (R-hat < 1.1) and agrees with the linearised posterior within a fraction
    of a posterior sd: the model is close to linear over a posterior this narrow."""
    prob, truth = synthetic
    res = CAL.fit(prob, getkey(), n_starts=1, lm_iters=5, likelihood="ideal", rescale_groups=False)
    lin = CAL.linearise(prob, res.z)
    lin_post = CAL.posterior(prob, lin, getkey(), n_chains=2, n_warmup=150, n_samples=300)
    full, info = CAL.full_posterior(prob, lin, lin_post, getkey(), n_chains=2, n_warmup=15, n_samples=60)
    assert full.samples.shape == (2, 60, 2) and np.all(full.rhat < 1.1) and full.divergences == 0
    assert all(s > 0.2 for s in info["step_size"]) and max(info["leapfrog_per_draw"]) <= 15
    for n, d in CAL.compare_posteriors(prob, lin_post, full).items():
        assert abs(d["mean_shift_sd"]) < 0.5 and 0.6 < d["sd_ratio"] < 1.6, (n, d)


@pytest.mark.slow
def test_identification_study_designed_tests(tmp_path):
    """The identification study (experiments/identification.py) on six units with the designed tests:
    raw 95 % intervals hold the truth for 85-100 % of the unit-parameters, 50 % intervals for 30-70 %,
    and the valve gains (C_d, k_w, M0) are identified by the flags and by the truth."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "identification", Path(__file__).resolve().parents[1] / "experiments" / "identification.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    summary = mod.run(6, tmp_path, full_units=0, sets=("designed",), progress=lambda s: None)
    s = summary["linearised"]["designed"]
    assert 0.85 <= s["coverage_95_all"] <= 1.0 and 0.3 <= s["coverage_50_all"] <= 0.7, s
    for n in ("actuator[0].metering.cd", "actuator[0].first_stage.k_w", "actuator[0].torque_motor.mmf_magnet"):
        d = s["params"][n]
        assert d["identified_by_truth"] and d["identified_by_flags"] == d["units"], (n, d)
    assert s["test_time_s"] <= 4.8 + 1e-9
