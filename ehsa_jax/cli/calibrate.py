"""``ehsa-jax calibrate``: identify a unit's parameters from its rig file.

Fits the calibrated parameters (``--params``) of actuator 1 to the rig tests by multi-start
Levenberg-Marquardt on a Huber loss of the rig's likelihood (``--likelihood mc``: the expected
trajectory of the noisy, quantised loop and its covariance by Monte Carlo,
`ehsa_jax.calibration.likelihood`; ``ideal``: the noise-free model with independent residuals),
then samples the posterior with NUTS: on the full model (``--posterior full``, every step runs the
rig tests through the simulator) after a fast NUTS run on the model linearised at the optimum, or
on the linearised model alone (``--posterior linearised``). Writes to ``OUT``:

- ``calibration.json``: per parameter the true value (when ``<rig>.truth.json`` exists), the
  estimate (MAP), the posterior mean, sd, 50 % and 95 % intervals, R-hat, ESS, identifiability
  flags (from the posterior draws), and, with the truth, whether each interval holds it, the
  relative error and the rank of the truth among the draws (simulation-based calibration); the
  error of the linearised posterior against the full one; the initial and final loss, wall
  times, number of Jacobian evaluations;
- ``calibrated.toml``: a pair configuration (`ehsa_jax.config.load_pair` reads it) with the
  estimates in ``[actuator1.<subsystem>]`` override tables (shared ones in their table);
- ``checkpoint/``: orbax checkpoint of the estimate, covariance and posterior samples;
- figures ``fit_before_after.png``, ``posterior_marginals.png``, ``predictive_2hz.png``.

Every argument is checked before any computation: the rig file (an npz written by
``ehsa-jax rig``, recorded at the model's controller rate), the parameter and test names, the
reference files and the sampler sizes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from . import _common as CC

HELP = "calibrate a unit's parameters against its rig data"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", required=True, type=CC.rig_file, help="rig file (.npz) written by `ehsa-jax rig`")
    p.add_argument("--params", type=CC.name_list, default=None,
                   help="comma-separated parameter paths, e.g. actuator[0].metering.cd,actuator[0].first_stage.k_w "
                        "(default: the parameters the rig draws, ehsa_jax.rig.DEFAULT_PARAMS)")
    p.add_argument("--out", type=Path, default=Path("calibration_out"), help="output directory")
    p.add_argument("--tests", type=CC.name_list, default=None,
                   help="comma-separated subset of the rig file's tests (default: all)")
    p.add_argument("--starts", type=CC.int_at_least(1), default=2, help="fit starts, vmapped in one batch")
    p.add_argument("--lm-iters", type=CC.int_at_least(1), default=10, help="Levenberg-Marquardt iterations per pass")
    p.add_argument("--adam-steps", type=CC.int_at_least(0), default=0, help="adam steps before LM (0: none)")
    p.add_argument("--likelihood", choices=("mc", "ideal"), default="mc",
                   help="mc: the rig's noisy loop by Monte Carlo (shift and covariance); ideal: noise-free model, "
                        "independent residuals")
    p.add_argument("--mc", type=CC.int_at_least(4, "the noise model's covariance needs realisations"), default=32,
                   help="noise realisations of the Monte Carlo likelihood")
    p.add_argument("--posterior", choices=("full", "linearised"), default="full",
                   help="full: NUTS through the simulator (after the linearised run); linearised: the fast option")
    p.add_argument("--chains", type=CC.int_at_least(2, "NUTS R-hat compares chains: it needs at least 2"), default=4,
                   help="NUTS chains (both samplers)")
    p.add_argument("--warmup", type=CC.int_at_least(10, "window adaptation of the step size and mass matrix"),
                   default=400, help="warm-up steps per chain of the linearised NUTS")
    p.add_argument("--samples", type=CC.int_at_least(4, "split R-hat halves each chain"), default=500,
                   help="samples per chain of the linearised NUTS")
    p.add_argument("--full-warmup", type=CC.int_at_least(0), default=20,
                   help="step-size adaptation steps per chain of the full NUTS")
    p.add_argument("--full-samples", type=CC.int_at_least(4, "split R-hat halves each chain"), default=80,
                   help="samples per chain of the full NUTS")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (starts, posterior, discrepancy draws)")
    p.add_argument("--reference", type=CC.name_list, default=None,
                   help="comma-separated calibration.json files of reference units of known parameters: "
                        "correct for the model discrepancy")
    p.add_argument("--no-figures", action="store_true", help="write the JSON, TOML and checkpoint only")
    p.add_argument("--quiet", action="store_true", help="no progress or summary table")
    CC.add_jax_options(p)


def t_quantile(p: float, df: int) -> float:
    r"""Quantile of Student's t distribution with an integer number of degrees of freedom ``df``.

    Inverts, by bisection to 1e-12, the closed form of $A(t\mid\nu) = P(|T| \le t)$ for integer ν
    (Abramowitz & Stegun 26.7.3-4), with θ = atan(t/√ν): ν odd,
    $A = \tfrac{2}{\pi}\big(\theta + \sin\theta\,[\cos\theta + \tfrac{2}{3}\cos^3\theta + \dots
    + \tfrac{2\cdot4\cdots(\nu-3)}{1\cdot3\cdots(\nu-2)}\cos^{\nu-2}\theta]\big)$; ν even,
    $A = \sin\theta\,[1 + \tfrac12\cos^2\theta + \dots + \tfrac{1\cdot3\cdots(\nu-3)}{2\cdot4\cdots(\nu-2)}\cos^{\nu-2}\theta]$.
    """
    if not (0.5 <= p < 1.0) or df < 1 or int(df) != df:
        raise ValueError(f"t_quantile: need 0.5 <= p < 1 and an integer df >= 1, got p={p}, df={df}")

    def two_sided(t: float) -> float:
        th = math.atan(t / math.sqrt(df))
        c, s = math.cos(th), math.sin(th)
        if df % 2:
            term, acc = c, 0.0
            for k in range(1, (df - 1) // 2 + 1):
                acc += term
                term *= c * c * (2 * k) / (2 * k + 1)
            return 2.0 / math.pi * (th + s * acc)
        term, acc = 1.0, 0.0
        for k in range(1, df // 2 + 1):
            acc += term
            term *= c * c * (2 * k - 1) / (2 * k)
        return s * acc

    target = 2.0 * p - 1.0
    lo, hi = 0.0, 1.0
    while two_sided(hi) < target:
        hi *= 2.0
    while hi - lo > 1e-12 * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if two_sided(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


RANK_DRAWS = 99  # posterior draws the truth is ranked among (simulation-based calibration)


def calibrate(rig_path, names=None, out_dir="calibration_out", *, tests=None, starts=2, lm_iters=10, adam_steps=0,
              likelihood="mc", n_mc=32, posterior="full", chains=4, warmup=400, samples=500, full_warmup=20,
              full_samples=80, seed=0, figures=True, reference=None, progress=print) -> dict:
    """Run the whole calibration of one rig file and write the outputs; returns the JSON report.

    ``posterior``: ``"full"`` (NUTS on the full model, warm-started by the linearised NUTS; the
    report's intervals are the full posterior's) or ``"linearised"``.
    ``reference``: ``calibration.json`` file(s) (a list or a comma-separated string) of reference
    units with known parameters (their rig files had truth files); their estimation errors are
    the model discrepancy that corrects this unit's estimate and widens its intervals
    (`load_reference`, `ehsa_jax.calibration.apply_discrepancy`).
    """
    import jax
    import jax.numpy as jnp

    from .. import calibration as CAL
    from .. import io
    from .. import rig as RG
    from ..calibration import full_model as FP

    if posterior not in ("full", "linearised"):
        raise ValueError(f"posterior must be 'full' or 'linearised', got {posterior!r}")
    t_all = time.time()
    rig = RG.load_rig(rig_path)
    if tests:
        rig = rig.subset(tests)
    truth = RG.load_truth(rig_path)
    space = CAL.make_space(names)  # validates the names before any work
    prob = CAL.make_problem(rig, space.names)
    key = jax.random.key(seed)
    k_fit, k_post, k_full, k_disc = jax.random.split(key, 4)
    disc = load_reference(reference, space) if reference else None
    z_start = np.zeros(len(space.names))
    loss0 = float(CAL.batch_loss(prob, jnp.asarray(z_start)[None])[0])
    fit = CAL.fit(prob, k_fit, n_starts=starts, lm_iters=lm_iters, adam_steps=adam_steps, likelihood=likelihood,
                  n_mc=n_mc, progress=(lambda s: progress("  " + s)) if progress else None)
    prob_f = fit.problem
    t_lin = time.time()
    lin = CAL.linearise(prob_f, fit.z)
    cov, fisher = CAL.laplace(prob_f, lin)
    ident = CAL.identifiability(prob_f, lin, cov)
    t_lin = time.time() - t_lin
    post_lin = CAL.posterior(prob_f, lin, k_post, n_chains=chains, n_warmup=warmup, n_samples=samples)
    surr = CAL.surrogate_check(prob_f, lin, post_lin)
    samplers = {"linearised": post_lin}
    full_info, lin_error = None, None
    if posterior == "full":
        post, full_info = FP.full_posterior(prob_f, lin, post_lin, k_full, n_chains=chains, n_warmup=full_warmup,
                                            n_samples=full_samples,
                                            progress=(lambda s: progress("  " + s)) if progress else None)
        lin_error = FP.compare(prob_f, post_lin, post)
        samplers["full"] = post
    else:
        post = post_lin
    pid = CAL.posterior_identifiability(prob_f, fit.z, post.samples)
    pid_lin = CAL.posterior_identifiability(prob_f, fit.z, post_lin.samples) if posterior == "full" else pid
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    flat = post.samples.reshape(-1, len(space.names))
    sd_scale = CAL.theta_to_scale(space, flat).std(0)
    q25, q75 = np.quantile(flat, 0.25, axis=0), np.quantile(flat, 0.75, axis=0)
    ranks = flat[np.linspace(0, len(flat) - 1, RANK_DRAWS).astype(int)]
    flat_lin = post_lin.samples.reshape(-1, len(space.names))
    q25_lin, q75_lin = np.quantile(flat_lin, 0.25, axis=0), np.quantile(flat_lin, 0.75, axis=0)
    ranks_lin = flat_lin[np.linspace(0, len(flat_lin) - 1, RANK_DRAWS).astype(int)]
    if disc:
        est_c, samp_c = CAL.apply_discrepancy(space, fit.theta, post.samples, disc, k_disc)
        flat_c = samp_c.reshape(-1, len(space.names))
        lo_c, hi_c = np.quantile(flat_c, 0.025, axis=0), np.quantile(flat_c, 0.975, axis=0)
    per = {}
    for k, n in enumerate(space.names):
        lap = ident["params"][n]
        d = dict(unit=space.refs[k].unit, estimate=float(fit.theta[k]), posterior_mean=float(post.mean[k]),
                 posterior_sd=float(flat[:, k].std()), interval_50=[float(q25[k]), float(q75[k])],
                 interval_95=[float(post.lo[k]), float(post.hi[k])],
                 rhat=None if np.isnan(post.rhat[k]) else float(post.rhat[k]),
                 ess=None if np.isnan(post.ess[k]) else float(post.ess[k]),
                 laplace_sd=lap["laplace_sd"], laplace_rel_sd=lap["laplace_rel_sd"],
                 laplace_prior_shrink=lap["prior_shrink"], laplace_flags=lap["flags"],
                 **pid["params"][n])
        if posterior == "full":
            d["interval_50_linearised"] = [float(q25_lin[k]), float(q75_lin[k])]
            d["interval_95_linearised"] = [float(post_lin.lo[k]), float(post_lin.hi[k])]
            d["posterior_sd_scale_linearised"] = float(CAL.theta_to_scale(space, flat_lin).std(0)[k])
            d["flags_linearised"] = pid_lin["params"][n]["flags"]
            d["prior_shrink_linearised"] = pid_lin["params"][n]["prior_shrink"]
        d["posterior_sd_scale"] = float(sd_scale[k])
        d["log_scale"] = bool(space.log[k])
        if disc and n in disc:
            d["discrepancy_scale"] = list(disc[n])
            d["corrected_estimate"] = float(est_c[k])
            d["corrected_interval_95"] = [float(lo_c[k]), float(hi_c[k])]
            # A model error that stays above 2 % of the value (or of the band for a parameter
            # whose band holds 0) after the correction limits what these tests can tell.
            half = 0.5 * (hi_c[k] - lo_c[k])
            if half > 0.02 * _error_scale(space, k, est_c[k]):
                d["flags"] = [*d["flags"], "model_limited"]
        d["flagged"] = bool(d["flags"])
        if truth is not None and n in truth:
            tv = truth[n]
            den = _error_scale(space, k, tv)
            d["true"] = tv
            d["inside_50"] = bool(q25[k] <= tv <= q75[k])
            d["inside_95"] = bool(post.lo[k] <= tv <= post.hi[k])
            d["rel_error"] = float((fit.theta[k] - tv) / den)
            d["rank"] = int(np.sum(ranks[:, k] < tv))
            if posterior == "full":
                d["inside_50_linearised"] = bool(q25_lin[k] <= tv <= q75_lin[k])
                d["inside_95_linearised"] = bool(post_lin.lo[k] <= tv <= post_lin.hi[k])
                d["rank_linearised"] = int(np.sum(ranks_lin[:, k] < tv))
            if disc and n in disc:
                d["inside_95_corrected"] = bool(lo_c[k] <= tv <= hi_c[k])
                d["rel_error_corrected"] = float((est_c[k] - tv) / den)
        per[n] = d

    def sampler_report(p, kind):
        return dict(kind=kind, chains=int(p.samples.shape[0]), draws=int(p.samples.shape[1]), accept=p.accept,
                    divergences=p.divergences, max_rhat=float(np.nanmax(p.rhat)) if np.isfinite(p.rhat).any() else None,
                    min_ess=float(np.nanmin(p.ess)) if np.isfinite(p.ess).any() else None,
                    rhat={n: (None if np.isnan(v) else float(v)) for n, v in zip(space.names, p.rhat)},
                    ess={n: (None if np.isnan(v) else float(v)) for n, v in zip(space.names, p.ess)},
                    step_size=None if p.step_size is None else [float(x) for x in np.ravel(p.step_size)],
                    wall_s=p.wall_s)

    nuts = dict(sampler_report(post_lin, "linearised at the MAP"), warmup=warmup, samples=samples,
                held_at_bound=[n for n, r in zip(space.names, post_lin.rhat) if np.isnan(r)],
                surrogate_loglik_error=surr)
    report = dict(
        rig=str(rig_path), tests=rig.tests, test_time_s=float(np.sum(rig.lengths) / rig.meta["rate_hz"]),
        likelihood=likelihood, n_mc=n_mc if likelihood == "mc" else None,
        noise_model_orders=None if prob_f.noise is None else np.asarray(prob_f.noise.order).tolist(),
        posterior=posterior, params=per, correlation=pid["correlation"], laplace_correlation=ident["correlation"],
        initial_loss=loss0, final_loss=fit.loss, n_gradient_steps=fit.n_grad, starts=int(fit.z_starts.shape[0]),
        loss_starts=fit.loss_starts.tolist(), loss_history=fit.history,
        wall_s=dict(fit=fit.wall_s, fit_compile=fit.compile_s, linearise=t_lin, posterior_linearised=post_lin.wall_s,
                    posterior_full=samplers["full"].wall_s if "full" in samplers else None, total=time.time() - t_all),
        nuts=nuts,
        group_scale={g: float(s) for g, s in zip(lin.group_names, np.asarray(prob_f.group_scale).reshape(-1))},
        group_temper={g: float(s) for g, s in zip(lin.group_names, lin.temper)},
    )
    if posterior == "full":
        report["nuts_full"] = dict(sampler_report(samplers["full"], "full model"), warmup=full_warmup,
                                   samples=full_samples, leapfrog_per_draw=full_info["leapfrog_per_draw"],
                                   chain_wall_s=full_info["wall_s"])
        report["linearised_error"] = lin_error
        report["correlation_linearised"] = pid_lin["correlation"]
    CAL.write_toml(out / "calibrated.toml", {n: float(v) for n, v in zip(space.names, fit.theta)},
                 header=f"Calibrated from {Path(rig_path).name} by ehsa_jax.calibration (MAP estimates).")
    io.save_checkpoint(out / "checkpoint", 0, dict(z=np.asarray(fit.z), theta=np.asarray(fit.theta), cov_z=cov,
                                                   fisher_z=fisher, samples=post.samples))
    if figures:
        from ..plots import calibration_figures

        calibration_figures(out, prob_f, jnp.asarray(z_start), jnp.asarray(fit.z), lin, post, truth)
    report["wall_s"]["total"] = time.time() - t_all
    io.atomic_write_text(out / "calibration.json", json.dumps(report, indent=2))
    return report


def _error_scale(space, k, value):
    """Denominator of relative errors: |value|, or the half tolerance band for a band holding 0."""
    from .. import rig as RG

    lo, hi, _ = RG.tolerance(space.names[k])
    if lo < 0 < hi:
        return 0.5 * (hi - lo)
    return abs(float(value))


def load_reference(paths, space):
    """Model discrepancy ``{name: (b, s)}`` from reference units' ``calibration.json`` files.

    One reference: b its error, s = sqrt(b² + u²) (u its posterior sd). K > 1 references: b the
    mean error, s the prediction spread of a new unit's error, sqrt((var_k + mean u²)(1 + 1/K))
    scaled by t_{0.975, K-1} / 1.96 (few references give a poor estimate of the spread).
    All in the bijector scale (log for log parameters).
    """
    from .. import calibration as CAL
    from .. import io

    if isinstance(paths, (str, Path)):
        paths = [p for p in str(paths).split(",") if p]
    errs: dict[str, list[tuple[float, float]]] = {}
    for path in paths:
        doc = io.read_json(path, "calibration.json file", ValueError)
        per = doc.get("params") if isinstance(doc, dict) else None
        if not isinstance(per, dict):
            raise ValueError(f"{path}: not a calibration.json (no 'params' object); --reference takes the "
                             "calibration.json of a reference unit")
        for k, n in enumerate(space.names):
            d = per.get(n)
            if d is None or "true" not in d:
                continue
            s_est = CAL.theta_to_scale(space, np.full(len(space.names), d["estimate"]))[k]
            s_true = CAL.theta_to_scale(space, np.full(len(space.names), d["true"]))[k]
            errs.setdefault(n, []).append((float(s_est - s_true), float(d.get("posterior_sd_scale", 0.0))))
    disc = {}
    for n, e in errs.items():
        b = np.array([x[0] for x in e])
        u = np.array([x[1] for x in e])
        if len(e) == 1:
            disc[n] = (float(b[0]), float(np.hypot(b[0], u[0])))
        else:
            k = len(e)
            spread = np.sqrt((np.var(b, ddof=1) + np.mean(u**2)) * (1 + 1 / k)) * t_quantile(0.975, k - 1) / 1.959964
            disc[n] = (float(b.mean()), float(spread))
    return disc


def run(args) -> int:
    """Check every argument against the rig file and the model, then calibrate and print the summary."""
    CC.start_jax(args, x64=True)
    from .. import calibration as CAL
    from .. import rig as RG
    from ..config import nominal

    rig = RG.load_rig(args.rig)
    RG.load_truth(args.rig)  # a damaged truth file beside the rig file fails here, not after the fit
    rate = float(nominal().controller.rate_hz)
    if not math.isclose(float(rig.meta["rate_hz"]), rate, rel_tol=1e-9):
        raise CC.CliError(f"{args.rig}: recorded at meta.rate_hz = {rig.meta['rate_hz']:g} Hz, but the model's "
                          f"controller runs at controller.rate_hz = {rate:g} Hz (configs/nominal.toml); record the "
                          "rig at the model's rate")
    try:
        if args.tests:
            rig.subset(args.tests)
        space = CAL.make_space(args.params)
        if args.reference:
            missing = [r for r in args.reference if not Path(r).exists()]
            if missing:
                raise CC.CliError(f"--reference: file(s) not found: {missing}")
            load_reference(args.reference, space)
    except ValueError as err:  # names of parameters, tests or references
        raise CC.CliError(str(err)) from None
    say = (lambda s: None) if args.quiet else (lambda s: print(s, flush=True))
    with CC.output_lock(args.out, command=args.prog):
        say("compiling the calibration residuals and Jacobian (first run; cached afterwards)…")
        rep = calibrate(args.rig, args.params, args.out, tests=args.tests, starts=args.starts, lm_iters=args.lm_iters,
                        adam_steps=args.adam_steps, likelihood=args.likelihood, n_mc=args.mc, posterior=args.posterior,
                        chains=args.chains, warmup=args.warmup, samples=args.samples, full_warmup=args.full_warmup,
                        full_samples=args.full_samples, seed=args.seed, figures=not args.no_figures,
                        reference=args.reference, progress=say)
    if not args.quiet:
        print(f"{'parameter':28s} {'estimate':>12s} {'95 % interval':>27s} {'true':>12s}  flags")
        for n, d in rep["params"].items():
            tv = f"{d['true']:.5g}" if "true" in d else "-"
            print(f"{n:28s} {d['estimate']:12.5g} [{d['interval_95'][0]:11.5g}, {d['interval_95'][1]:11.5g}] "
                  f"{tv:>12s}  {','.join(d['flags'])}")
        sampler = rep.get("nuts_full", rep["nuts"])
        print(f"posterior ({rep['posterior']}): {sampler['chains']} chains x {sampler['draws']} draws, max R-hat "
              f"{sampler['max_rhat']}, min ESS {sampler['min_ess']}")
        print(f"loss {rep['initial_loss']:.5g} -> {rep['final_loss']:.5g}; {rep['n_gradient_steps']} Jacobian "
              f"evaluations; {rep['wall_s']['total']:.1f} s; written to {args.out}/calibration.json")
    values = {"final_loss": rep["final_loss"], **{f"{n}.estimate": d["estimate"] for n, d in rep["params"].items()},
              **{f"{n}.interval_95[{i}]": v for n, d in rep["params"].items() for i, v in enumerate(d["interval_95"])}}
    bad = CC.non_finite(values)
    if bad:
        print(f"error: non-finite calibration result(s) {bad}", file=sys.stderr)
        return CC.NON_FINITE
    return CC.OK
