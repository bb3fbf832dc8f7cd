"""Tests for ehsa_jax.phm.degradation: expression enumeration, the JAX stack interpreter, symbolic
regression (recovery of known laws, the Pareto front, model selection) and windowed RLS."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax.phm import degradation as DG
from ehsa_jax import prognosis as PG

C, T = DG.C_LEAF, DG.T_LEAF
EXP_AFFINE = ("add", C, ("mul", C, ("exp", ("mul", C, T))))  # c0 + c1 exp(c2 t)


def test_enumeration_is_canonical():
    by = DG.enumerate_expressions(6)
    allx = [e for n in by for e in by[n]]
    assert len(allx) == len({repr(e) for e in allx})  # no duplicates
    for n, es in by.items():
        for e in es:
            assert DG.tree_size(e) == n
            assert e == C or DG._has_t(e)  # no constant-only subtrees
    assert ("add", C, ("mul", C, T)) in by[5]  # c + c t
    assert ("mul", C, ("pow", T, C)) in by[5]  # c t^c
    assert ("add", T, C) not in by[3] and ("add", C, T) in by[3]  # commutative: one order only
    assert ("sub", T, C) not in by[3]  # t - c == t + c'
    assert ("exp", ("log", T)) not in by[3]
    cands = DG._candidates(6, 5, DG.UNARY_OPS, DG.BINARY_OPS)
    assert EXP_AFFINE in cands  # the affine closure reaches size 8
    with pytest.raises(ValueError, match="unknown unary"):
        DG.enumerate_expressions(3, unary=("sin",))


def test_interpreter_matches_numpy():
    s = jnp.linspace(0.1, 1.0, 7)
    sn = np.asarray(s)
    cases = [
        (EXP_AFFINE, [2.0, 3.0, 0.5], 2.0 + 3.0 * np.exp(0.5 * sn)),
        (("sub", C, ("div", T, ("add", C, T))), [1.5, 0.25], 1.5 - sn / (0.25 + sn)),  # operand order
        (("mul", C, ("pow", T, C)), [0.3, 1.7], 0.3 * sn**1.7),
        (("add", ("log", T), ("sqrt", T)), [], np.log(sn) + np.sqrt(sn)),
    ]
    for tree, consts, expected in cases:
        tok = jnp.asarray(DG.to_postfix(tree) + [DG.PAD, DG.PAD], jnp.int32)
        c = jnp.asarray(consts + [0.0], jnp.float64)  # one spare constant is never read
        out = DG.evaluate_program(tok, c, s)
        np.testing.assert_allclose(np.asarray(out), expected, rtol=1e-13)
        assert DG.tree_to_string(tree, consts) != ""
    # invalid operations give NaN / inf, never a silent number
    bad = DG.evaluate_program(jnp.asarray(DG.to_postfix(("log", ("sub", C, T))), jnp.int32), jnp.array([0.0]), s)
    assert np.all(np.isnan(np.asarray(bad)))
    assert DG.tree_to_string(EXP_AFFINE, [2.0, 3.0, 0.5]) == "(2 + (3 * exp((0.5 * t))))"


def test_bucket_is_the_least_power_of_two_above_the_length_and_the_floor():
    from ehsa_jax.shapes import bucket

    assert [bucket(n, 16) for n in (0, 1, 16, 17, 37, 64, 65)] == [16, 16, 16, 32, 64, 64, 128]
    assert [bucket(n) for n in (0, 1, 2, 3, 5, 1024, 1025)] == [1, 1, 2, 4, 8, 1024, 2048]


def test_fits_on_padded_points_equal_the_fits_on_the_data():
    """Levenberg-Marquardt on points padded to a power of two (`padded_points`, the mask leaving the
    padding out) gives the constants and MSE of the fit on the data alone, with trailing PAD tokens,
    a spare constant and a deeper stack, all of which the compiled batch may add; a program that is
    not finite at the padding (log of a negative time) is unaffected."""
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(0.05, 1.0, 37))
    y = 0.4 + 0.2 * np.exp(1.7 * t) + 0.01 * rng.normal(size=t.size)
    trees = [EXP_AFFINE, ("add", C, ("mul", C, T)), ("mul", C, ("pow", T, C))]
    progs = [DG.to_postfix(e) for e in trees]
    n_len = max(len(q) for q in progs)
    tok = np.full((3, n_len), DG.PAD, np.int32)
    for i, q in enumerate(progs):
        tok[i, : len(q)] = q
    c0 = jnp.asarray(1.0 + 0.1 * rng.normal(size=(3, 2, 3)))
    depth = max(DG.stack_depth(np.asarray(q)) for q in progs)
    ref_c, ref_l = DG.fit_batch(jnp.asarray(tok), c0, jnp.asarray(t), jnp.asarray(y), jnp.asarray(30), depth)
    sp, yp, w = DG.padded_points(t, y)
    assert sp.shape == (64,) and w.sum() == 37 and np.all(sp[37:] == t[-1])
    tok_p = np.concatenate([tok, np.full((3, 8 - n_len), DG.PAD, np.int32)], axis=1)
    c0_p = jnp.concatenate([c0, jnp.zeros((3, 2, 1))], axis=2)
    got_c, got_l = DG.fit_batch(jnp.asarray(tok_p), c0_p, jnp.asarray(sp), jnp.asarray(yp), jnp.asarray(30), depth + 2,
                                jnp.asarray(w))
    np.testing.assert_allclose(np.asarray(got_l), np.asarray(ref_l), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(got_c)[..., :3], np.asarray(ref_c), rtol=1e-7, atol=1e-10)
    # padding where the program is not finite leaves the fit alone
    sp_bad = np.where(w, sp, -1.0)
    log_tok = jnp.asarray([DG.to_postfix(("mul", C, ("log", T))) + [DG.PAD]], jnp.int32)
    a, la = DG.fit_batch(log_tok, jnp.ones((1, 1, 1)), jnp.asarray(t), jnp.asarray(y), jnp.asarray(20), 2)
    b, lb = DG.fit_batch(log_tok, jnp.ones((1, 1, 1)), jnp.asarray(sp_bad), jnp.asarray(yp), jnp.asarray(20), 2,
                         jnp.asarray(w))
    assert np.isfinite(float(lb[0, 0])) and float(lb[0, 0]) == pytest.approx(float(la[0, 0]), rel=1e-9)
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-7)


def test_pareto_front_and_selection_by_hand():
    sizes = np.array([1, 3, 3, 5, 7, 9])
    losses = np.array([1.0, 0.2, 0.1, 0.09, 0.095, 0.089])
    # per size the best: 1 -> 1.0, 3 -> 0.1 (index 2), 5 -> 0.09, 7 -> 0.095 is not better, 9 -> 0.089
    np.testing.assert_array_equal(DG.pareto_front(sizes, losses), [0, 2, 3, 5])
    # scores: 0, ln(10)/2 = 1.1513, ln(0.1/0.09)/2 = 0.0527, ln(0.09/0.089)/4 = 0.0028;
    # models within 1.5 x 0.089 = 0.1335: sizes 3, 5, 9 -> the highest score is size 3
    idx, scores = DG.select_best(np.array([1, 3, 5, 9]), np.array([1.0, 0.1, 0.09, 0.089]))
    assert idx == 1
    np.testing.assert_allclose(scores, [0.0, math.log(10) / 2, math.log(0.1 / 0.09) / 2, math.log(0.09 / 0.089) / 4])


@pytest.fixture(scope="module")
def exp_data():
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 100.0, 101)
    truth = lambda t: 0.2 * np.exp(0.025 * t) + 0.5
    return t, truth(t) + 0.02 * rng.standard_normal(t.size), truth


def test_recovers_exponential_law(exp_data):
    t, y, truth = exp_data
    # cores up to 4 nodes suffice for c0 + c1 exp(c2 t) (core exp(c t)); smaller = faster test
    res = DG.symbolic_regression(jax.random.key(0), t, y, max_size=5, max_core_size=4)
    m = res.model
    assert m.tree == EXP_AFFINE, str(m)
    c0, c1, c2 = (float(v) for v in m.consts)
    assert c0 == pytest.approx(0.5, abs=0.05)
    assert c1 == pytest.approx(0.2, rel=0.15)
    assert c2 / m.t_scale == pytest.approx(0.025, rel=0.06)  # b [1/h] from the scaled time
    tt = np.linspace(0.0, 100.0, 501)
    assert float(np.mean((np.asarray(m(jnp.asarray(tt))) - truth(tt)) ** 2)) < 0.02**2 / 4
    # the front: increasing complexity, strictly decreasing error, ending near the noise level
    sizes = [e.size for e in res.front]
    mses = [float(e.mse) for e in res.front]
    assert sizes == sorted(set(sizes)) and all(a > b for a, b in zip(mses, mses[1:]))
    assert 0.5 * 0.02**2 < mses[-1] < 1.5 * 0.02**2
    # the fitted model plugs into the particle filter as its trend g(t, theta)
    model = PG.ExpressionDegradation(
        m.trend, x0_mean=float(m(jnp.asarray(0.0))), x0_std=0.02, theta_mean=m.consts,
        theta_std=0.01 * jnp.abs(m.consts), sigma_x=0.002, sigma_theta=0.0, sigma_y=0.02,
    )
    out = PG.run_filter(PG.SIRParticleFilter(model, 256), jax.random.key(1), jnp.asarray(t), jnp.asarray(y))
    assert abs(float(out.mean[-1, 0]) - truth(100.0)) < 0.03


def test_recovers_power_law():
    rng = np.random.default_rng(7)
    t = np.linspace(1.0, 200.0, 120)
    truth = lambda t: 0.05 + 0.003 * t**1.5
    y = truth(t) + 0.05 * rng.standard_normal(t.size)
    m = DG.symbolic_regression(jax.random.key(2), t, y, max_size=5, max_core_size=4).model
    # a power of t, simple (c t^b or c0 + c1 t^b: the 0.05 offset is at the noise level), and
    # accurate: the exponent is found to within a few percent
    assert "pow" in repr(m.tree) and m.size <= 7, str(m)
    tt = np.linspace(1.0, 200.0, 400)
    pred = np.asarray(m(jnp.asarray(tt)))
    assert float(np.mean((pred - truth(tt)) ** 2)) < 0.05**2 / 4
    slope = np.polyfit(np.log(tt[200:]), np.log(pred[200:]), 1)[0]  # log-log slope where t^1.5 dominates
    assert slope == pytest.approx(1.5, abs=0.05)


def test_symbolic_regression_bad_inputs():
    with pytest.raises(ValueError, match="at least 3"):
        DG.symbolic_regression(jax.random.key(0), np.array([0.0, 1.0, np.nan]), np.array([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="non-zero time"):
        DG.symbolic_regression(jax.random.key(0), np.zeros(5), np.ones(5))


# ------------------------------------------------------------------------------------------
# recursive least squares
# ------------------------------------------------------------------------------------------


def test_windowed_rls_equals_weighted_least_squares():
    # linear model y = th0 + th1 t: windowed RLS with forgetting is exactly the weighted LS over
    # the last W samples with weights lam^(k-j), plus the prior N(theta0, P0) with weight lam^k
    rng = np.random.default_rng(3)
    n, w, lam = 60, 15, 0.9
    t = np.linspace(0.0, 6.0, n)
    y = 1.0 + 0.5 * t + 0.1 * rng.standard_normal(n)
    y[[10, 33]] = np.nan  # missing samples are skipped (they occupy no window slot)
    theta0, p0 = np.array([0.0, 0.0]), np.array([10.0, 10.0])
    f = lambda tt, th: th[0] + th[1] * tt
    rls = DG.WindowedRLS(f, jnp.asarray(theta0), jnp.asarray(p0), window=w, forgetting=lam, relinearise=False)
    thetas = np.asarray(rls.run(jnp.asarray(t), jnp.asarray(y)))
    # re-linearising the window is the same estimator for a linear model (one Gauss-Newton step is exact)
    rls_gn = DG.WindowedRLS(f, jnp.asarray(theta0), jnp.asarray(p0), window=w, forgetting=lam)
    np.testing.assert_allclose(np.asarray(rls_gn.run(jnp.asarray(t), jnp.asarray(y))), thetas, rtol=1e-8, atol=1e-10)
    ok_idx = np.flatnonzero(np.isfinite(y))
    for k_pos, k in enumerate(ok_idx):
        win = ok_idx[max(0, k_pos - w + 1) : k_pos + 1]
        age = k_pos - np.searchsorted(ok_idx, win)  # in accepted samples
        wt = lam**age
        phi = np.stack([np.ones(win.size), t[win]], 1)
        prior_w = lam ** (k_pos + 1)
        a = phi.T @ (wt[:, None] * phi) + prior_w * np.diag(1 / p0)
        b = phi.T @ (wt * y[win]) + prior_w * (theta0 / p0)
        np.testing.assert_allclose(thetas[k], np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)
    # missing rows repeat the previous estimate
    np.testing.assert_array_equal(thetas[10], thetas[9])


def test_windowed_rls_tracks_a_change_in_a_nonlinear_model():
    # a exp(b t / 100) + c with c jumping from 0.5 to 0.8 at t = 50: the window forgets the past
    f = lambda tt, th: th[0] * jnp.exp(th[1] * tt / 100.0) + th[2]
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 100.0, 0.5)
    c = np.where(t < 50.0, 0.5, 0.8)
    y = 0.2 * np.exp(2.5 * t / 100.0) + c + 0.01 * rng.standard_normal(t.size)
    rls = DG.WindowedRLS(f, jnp.array([0.15, 2.0, 0.4]), jnp.array([0.1, 1.0, 0.1]), window=40, forgetting=0.99)
    th = np.asarray(rls.run(jnp.asarray(t), jnp.asarray(y)))
    before = th[np.searchsorted(t, 49.5)]
    after = th[-1]
    assert np.allclose(before, [0.2, 2.5, 0.5], rtol=0.15, atol=0.05), before
    # once the window holds only post-change data, the fit explains it
    pred = np.asarray(jax.vmap(lambda tt: f(tt, jnp.asarray(after)))(jnp.asarray(t[-40:])))
    assert np.sqrt(np.mean((pred - y[-40:]) ** 2)) < 0.02
    # the classic recursive (non-re-linearised) extended RLS runs and stays finite
    th_ext = np.asarray(DG.WindowedRLS(f, jnp.array([0.15, 2.0, 0.4]), jnp.array([0.1, 1.0, 0.1]), window=40,
                                      forgetting=0.99, relinearise=False).run(jnp.asarray(t), jnp.asarray(y)))
    assert np.all(np.isfinite(th_ext))
    # an infinite window (forgetting 1, W = n) cannot follow the change as well
    rls_inf = DG.WindowedRLS(f, jnp.array([0.15, 2.0, 0.4]), jnp.array([0.1, 1.0, 0.1]), window=t.size, forgetting=1.0)
    th_inf = np.asarray(rls_inf.run(jnp.asarray(t), jnp.asarray(y)))[-1]
    pred_inf = np.asarray(jax.vmap(lambda tt: f(tt, jnp.asarray(th_inf)))(jnp.asarray(t[-40:])))
    assert np.sqrt(np.mean((pred_inf - y[-40:]) ** 2)) > 2 * np.sqrt(np.mean((pred - y[-40:]) ** 2))


def test_rls_bad_inputs():
    f = lambda tt, th: th[0] * tt
    with pytest.raises(ValueError, match="forgetting"):
        DG.WindowedRLS(f, jnp.array([1.0]), jnp.array([1.0]), window=5, forgetting=0.0)
    with pytest.raises(ValueError, match="window"):
        DG.WindowedRLS(f, jnp.array([1.0]), jnp.array([1.0]), window=0)
    with pytest.raises(ValueError, match="prior_cov"):
        DG.WindowedRLS(f, jnp.array([1.0]), jnp.eye(2), window=3)
