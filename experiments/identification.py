"""Identification study: units from the tolerance bands on the rig, calibrated as a user would.

    python experiments/identification.py [--units 20] [--out experiments/out/identification]
        [--design configs/rig_design.toml] [--full-units 3] [--seed 4242] [--sets hand_made,designed]
        [--starts 2] [--lm-iters 10] [--mc 32] [--chains 4] [--full-warmup 20] [--full-samples 80]
        [--stop-after SECONDS]

Each unit under test has the parameters `ehsa_jax.rig.DEFAULT_PARAMS` drawn from their bands
(hidden in its truth file; seeds of this study's own, ``--seed``); the rig runs, on the same unit
with the same noise key, the hand-made tests (`ehsa_jax.rig.RIG_TESTS`) and the designed ones
(``--design``, a test file of `ehsa_jax.calibration.design`), with the full simulator (RK4, noise
and converters in the loop, outliers). Each rig file is calibrated with the defaults of
``ehsa-jax calibrate`` (`ehsa_jax.cli.calibrate.calibrate`: the Monte Carlo likelihood), the
posterior by the linearised NUTS for every unit and by the full-model NUTS for the first
``--full-units`` (whose intervals then count). No reference-unit correction: the intervals are raw.

Per test set and parameter, ``summary.json`` gives: the units the report flags as identified
(posterior sd ≤ half the prior sd, |correlation| < 0.95 with every other parameter, not at a box
edge); the relative errors; the raw coverage of the 50 % and 95 % intervals; whether the
parameter is identified as judged by the truth (the 95 % interval holds it on ≥ 80 % of units and
the median |relative error| ≤ 5 %); the simulation-based-calibration histogram of the truth's rank
among 99 posterior draws (10 bins); and the linearised posterior's error against the full one.
Figures ``prior_posterior.png`` (prior against every unit's posterior per parameter, both sets)
and ``sbc_ranks.png``. Each calibration is written as it finishes and reused when the study is
run again (checkpoint per unit and test set).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

SETS = ("hand_made", "designed")
IDENTIFIED_COVERAGE = 0.8  # truth-judged identification: 95 % interval holds the truth on >= 80 % of units
IDENTIFIED_REL_ERROR = 0.05  # and the median |relative error| <= 5 %
N_BINS = 10


def _tests(name, design):
    from ehsa_jax import rig as RG

    return RG.RIG_TESTS if name == "hand_made" else RG.load_tests(design)


def run_unit(u: int, test_set: str, out: Path, *, seed: int, design, full: bool, kw: dict, progress=print) -> dict:
    """Rig file and calibration of unit ``u`` on one test set (reused when its calibration.json exists)."""
    import jax

    from ehsa_jax import io
    from ehsa_jax import rig as RG
    from ehsa_jax.cli import calibrate as CLI

    d = out / test_set
    rep_path = d / f"unit{u:02d}" / "calibration.json"
    if rep_path.is_file():
        rep = io.read_json(rep_path, "calibration.json file")
        if rep.get("posterior") == ("full" if full else "linearised") and rep.get("settings") == kw:
            return rep
    rig_path = d / f"unit{u:02d}.npz"
    key = jax.random.fold_in(jax.random.key(seed), u)
    t0 = time.time()
    if not rig_path.is_file():
        RG.generate(key, rig_path, tests=_tests(test_set, design))
    rep = CLI.calibrate(rig_path, None, d / f"unit{u:02d}", figures=False, progress=None, seed=seed + u,
                        posterior="full" if full else "linearised", **kw)
    rep["unit_wall_s"] = time.time() - t0
    rep["load_average"] = os.getloadavg()
    rep["settings"] = kw
    io.atomic_write_text(rep_path, json.dumps(rep, indent=2))
    progress(f"{test_set} unit {u}: loss {rep['final_loss']:.4g}, fit {rep['wall_s']['fit']:.0f} s, "
             f"posterior ({rep['posterior']}) {rep['wall_s'].get('posterior_full') or rep['wall_s']['posterior_linearised']:.0f} s, "
             f"load {os.getloadavg()[0]:.1f}")
    return rep


VIEW_FIELDS = ("inside_50", "inside_95", "rank", "flags", "prior_shrink", "posterior_sd_scale")


def view(rep: dict, posterior: str) -> dict:
    """The report ``rep`` as seen through one posterior: ``"full"`` (the report's own fields; only
    reports of a full-model run) or ``"linearised"`` (the linearised NUTS run that every report
    holds: its ``*_linearised`` fields where the report is a full-model one)."""
    suffix = "_linearised" if posterior == "linearised" and rep["posterior"] == "full" else ""
    params = {}
    for n, d in rep["params"].items():
        e = dict(d)
        for f in VIEW_FIELDS:
            e[f] = d[f + suffix]
        e["correlated_with"] = [] if suffix else d["correlated_with"]
        params[n] = e
    corr = rep["correlation_linearised"] if suffix else rep["correlation"]
    names = list(params)
    for k, n in enumerate(names):
        if suffix:
            params[n]["correlated_with"] = [names[j] for j in range(len(names)) if j != k and abs(corr[k][j]) > 0.95]
    return dict(rep, params=params, correlation=corr)


def summarise(reports: dict[str, list[dict]], posterior: str = "linearised") -> dict:
    """The study's table (module doc) from the reports of each test set, through ``posterior`` (`view`)."""
    out = {}
    for test_set, reps in reports.items():
        reps = [view(r, posterior) for r in reps if posterior == "linearised" or r["posterior"] == "full"]
        if not reps:
            continue
        names = list(reps[0]["params"])
        tab = {}
        for n in names:
            ds = [r["params"][n] for r in reps]
            rel = np.abs([d["rel_error"] for d in ds])
            in95 = np.mean([d["inside_95"] for d in ds])
            in50 = np.mean([d["inside_50"] for d in ds])
            ranks = np.array([d["rank"] for d in ds])
            hist = np.histogram(ranks, bins=N_BINS, range=(0, 100))[0]
            truth_ok = bool(in95 >= IDENTIFIED_COVERAGE and np.median(rel) <= IDENTIFIED_REL_ERROR)
            flags_ok = int(sum(not d["flags"] for d in ds))
            lin = [r["linearised_error"][n] for r in reps if r.get("linearised_error")]
            k = names.index(n)
            tab[n] = dict(
                units=len(ds), identified_by_flags=flags_ok, identified_by_truth=truth_ok,
                flags_agree=bool(truth_ok == (flags_ok >= math.ceil(IDENTIFIED_COVERAGE * len(ds)))),
                rel_error_median=float(np.median(rel)), rel_error_max=float(np.max(rel)),
                coverage_50=float(in50), coverage_95=float(in95),
                prior_shrink_median=float(np.median([d["prior_shrink"] for d in ds])),
                flags={f: int(sum(f in d["flags"] for d in ds)) for f in sorted({f for d in ds for f in d["flags"]})},
                correlated_with=sorted({p for d in ds for p in d["correlated_with"]}),
                max_abs_correlation_median=float(np.median([max(abs(c) for j, c in enumerate(r["correlation"][k])
                                                                if j != k) for r in reps])),
                most_correlated_with=max(((abs(np.median([r["correlation"][k][j] for r in reps])), names[j])
                                          for j in range(len(names)) if j != k))[1],
                sbc_rank_histogram=hist.tolist(),
                linearised_mean_shift_sd_max=float(max(abs(x["mean_shift_sd"]) for x in lin)) if lin else None,
                linearised_sd_ratio=[float(min(x["sd_ratio"] for x in lin)), float(max(x["sd_ratio"] for x in lin))]
                if lin else None)
        all95 = np.mean([d["inside_95"] for r in reps for d in r["params"].values()])
        all50 = np.mean([d["inside_50"] for r in reps for d in r["params"].values()])
        full = [r for r in reps if r["posterior"] == "full"]
        out[test_set] = dict(
            posterior=posterior, units=len(reps), tests=reps[0]["tests"], test_time_s=reps[0]["test_time_s"],
            params=tab,
            n_identified_by_truth=int(sum(v["identified_by_truth"] for v in tab.values())),
            n_flags_agree=int(sum(v["flags_agree"] for v in tab.values())),
            coverage_95_all=float(all95), coverage_50_all=float(all50),
            wall_s_fit_median=float(np.median([r["wall_s"]["fit"] for r in reps])),
            wall_s_posterior_linearised_median=float(np.median([r["wall_s"]["posterior_linearised"] for r in reps])),
            wall_s_posterior_full=[r["wall_s"]["posterior_full"] for r in full],
            nuts_full=[dict(max_rhat=r["nuts_full"]["max_rhat"], min_ess=r["nuts_full"]["min_ess"],
                            divergences=r["nuts_full"]["divergences"]) for r in full],
            nuts_linearised_max_rhat=float(max(r["nuts"]["max_rhat"] for r in reps)),
            load_average=[r.get("load_average") for r in reps])
    return out


def figures(out: Path, reports: dict[str, list[dict]]) -> None:
    """``prior_posterior.png`` and ``sbc_ranks.png`` (module doc)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ehsa_jax import calibration as CAL

    space = CAL.make_space()
    names = list(space.names)
    cols = 5
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    x = np.linspace(-3.5, 3.5, 400)
    for k, n in enumerate(names):
        ax = axes[k // cols, k % cols]
        ax.plot(x, np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi), color="0.4", lw=1.2, label="prior")
        for j, (test_set, reps) in enumerate(reports.items()):
            for i, r in enumerate(reps):
                d = r["params"][n]
                s_est = CAL.theta_to_scale(space, np.full(len(names), d["posterior_mean"]))[k]
                sd = max(d["posterior_sd_scale"], 1e-6 * space.sd[k])
                m = (s_est - space.mean[k]) / space.sd[k]
                w = sd / space.sd[k]
                xs = np.linspace(m - 4 * w, m + 4 * w, 60)
                dens = np.exp(-0.5 * ((xs - m) / w) ** 2) / (w * math.sqrt(2 * math.pi))
                ax.plot(xs, np.minimum(dens, 8.0) * (1 if j == 0 else -1), color=f"C{j}", lw=0.7, alpha=0.6,
                        label=test_set.replace("_", " ") if i == 0 else None)
                t = (CAL.theta_to_scale(space, np.full(len(names), d["true"]))[k] - space.mean[k]) / space.sd[k]
                ax.plot([t], [0.0], "|", color=f"C{j}", ms=6)
        ax.set_xlim(-3.5, 3.5)
        ax.set_ylim(-8.5, 8.5)
        ax.set_title(n.replace("actuator[0].", ""), fontsize=8)
        ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6, loc="upper left")
    fig.suptitle("prior (grey) and each unit's posterior in prior sds about the band centre; "
                 "hand-made up, designed down (clipped at 8); ticks: true values", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "prior_posterior.png", dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.2 * rows), squeeze=False)
    for k, n in enumerate(names):
        ax = axes[k // cols, k % cols]
        for j, (test_set, reps) in enumerate(reports.items()):
            ranks = [r["params"][n]["rank"] for r in reps]
            ax.hist(ranks, bins=N_BINS, range=(0, 100), histtype="step", color=f"C{j}", label=test_set)
            ax.axhline(len(reps) / N_BINS, color="0.5", lw=0.6, ls="--")
        ax.set_title(n.replace("actuator[0].", ""), fontsize=8)
        ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle("rank of the true value among 99 posterior draws (uniform if calibrated)", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "sbc_ranks.png", dpi=110)
    plt.close(fig)


def load_reports(out: Path, n_units: int, sets=SETS) -> dict[str, list[dict]]:
    """The calibration reports already written, per test set, in unit order (missing units skipped)."""
    from ehsa_jax import io

    return {s: [io.read_json(p, "calibration.json file") for u in range(n_units)
                if (p := out / s / f"unit{u:02d}" / "calibration.json").is_file()] for s in sets}


def write_summary(out: Path, reports: dict[str, list[dict]], meta: dict) -> dict:
    """``summary.json`` (both posteriors' tables) and the figures of the reports so far."""
    from ehsa_jax import io

    summary = dict(meta, linearised=summarise(reports, "linearised"), full=summarise(reports, "full"))
    io.atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    figures(out, {s: [view(r, "linearised") for r in reps] for s, reps in reports.items() if reps})
    return summary


def run(n_units: int = 20, out_dir: str | Path = "experiments/out/identification", *,
        design: str | Path | None = None, full_units: int = 3, seed: int = 4242, settings: dict | None = None,
        stop_after_s: float | None = None, sets=SETS, progress=print) -> dict:
    """Calibrate units ``0 … n_units − 1`` on each test set (each reused when already written), then the
    full-model posterior of units ``0 … full_units − 1``; no new calibration starts once
    ``stop_after_s`` seconds have passed. Then the summary of every report written so far."""
    import jax

    from ehsa_jax import io
    from ehsa_jax import rig as RG

    jax.config.update("jax_enable_x64", True)
    design = RG.designed_path() if design is None else Path(design)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    kw = dict(starts=2, lm_iters=10) if settings is None else dict(settings)
    t0 = time.time()
    # Every unit on the linearised posterior first, then the full-model posterior of the first
    # ``full_units`` (its report replaces the linearised one and keeps that one's fields): a run cut
    # short by ``stop_after_s`` has the whole table before the expensive posteriors.
    jobs = [(u, s, False) for u in range(n_units) for s in sets]
    jobs += [(u, s, True) for u in range(full_units) for s in reversed(sets)]
    for u, test_set, full in jobs:
        if stop_after_s is not None and time.time() - t0 > stop_after_s:
            progress(f"stopping after {time.time() - t0:.0f} s before unit {u} ({test_set}, "
                     f"{'full' if full else 'linearised'}); run again to continue")
            break
        rep_path = out / test_set / f"unit{u:02d}" / "calibration.json"
        if not full and rep_path.is_file() and io.read_json(rep_path, "calibration.json file").get("settings") == kw:
            continue  # already done, possibly with the full posterior
        run_unit(u, test_set, out, seed=seed, design=design, full=full, kw=kw, progress=progress)
    reports = load_reports(out, n_units, sets)
    return write_summary(out, reports, dict(n_units=n_units, seed=seed, design=str(design), settings=kw,
                                            full_units=full_units, wall_s_this_run=time.time() - t0))


def print_table(summary: dict) -> None:
    """The study's tables, one row per parameter and test set, for each posterior."""
    for posterior in ("linearised", "full"):
        if not summary.get(posterior):
            continue
        print(f"posterior: {posterior}")
        print(f"{'parameter':38s} {'set':10s} {'flags ok':>8s} {'truth ok':>8s} {'med|rel|%':>9s} {'max|rel|%':>9s} "
              f"{'cov50':>6s} {'cov95':>6s}  flags")
        for test_set, s in summary[posterior].items():
            for n, d in s["params"].items():
                print(f"{n:38s} {test_set:10s} {d['identified_by_flags']:4d}/{d['units']:<3d} "
                      f"{str(d['identified_by_truth']):>8s} {100 * d['rel_error_median']:9.3f} "
                      f"{100 * d['rel_error_max']:9.3f} {d['coverage_50']:6.2f} {d['coverage_95']:6.2f}  "
                      + ",".join(f"{f}:{c}" for f, c in d["flags"].items()))
            print(f"{test_set}: {s['units']} units, {s['test_time_s']:.2f} s of tests, identified by truth "
                  f"{s['n_identified_by_truth']}/10, flags agree {s['n_flags_agree']}/10, coverage 50 % "
                  f"{s['coverage_50_all']:.3f}, 95 % {s['coverage_95_all']:.3f}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--units", type=int, default=20)
    p.add_argument("--out", default="experiments/out/identification")
    p.add_argument("--design", default=None, help="test file of the designed set (default: configs/rig_design.toml)")
    p.add_argument("--full-units", type=int, default=3)
    p.add_argument("--seed", type=int, default=4242)
    p.add_argument("--sets", default=",".join(SETS))
    p.add_argument("--starts", type=int, default=2)
    p.add_argument("--lm-iters", type=int, default=10)
    p.add_argument("--mc", type=int, default=32, help="noise realisations of the likelihood")
    p.add_argument("--chains", type=int, default=4)
    p.add_argument("--full-warmup", type=int, default=20)
    p.add_argument("--full-samples", type=int, default=80)
    p.add_argument("--stop-after", type=float, default=None, help="seconds after which no new unit starts")
    a = p.parse_args(argv)
    settings = dict(starts=a.starts, lm_iters=a.lm_iters, n_mc=a.mc, chains=a.chains, full_warmup=a.full_warmup,
                    full_samples=a.full_samples)
    s = run(a.units, a.out, design=a.design, full_units=a.full_units, seed=a.seed, settings=settings,
            stop_after_s=a.stop_after, sets=tuple(a.sets.split(",")))
    print_table(s)


if __name__ == "__main__":
    main()
