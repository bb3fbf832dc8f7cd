"""The prognosers side by side on a finished run: per fault case, every unit's RUL predictions of each
prognoser against the truth with their 90 % bands (the paper's Fig. 11 style), and the α-λ plot.

Reads ``OUT/report/results.json`` of `ehsa-jax run` (one seed; for several seeds, each
``OUT/seed_<s>/report/results.json``), writes ``rul_<case>.png`` and ``alpha_lambda_<case>.png``
into ``--figures`` and prints one JSON line per case and prognoser (n units, RA, CRA, 90 % coverage).

    python experiments/prognosers_side_by_side.py --run out/run --figures out/side_by_side
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _results(run: Path) -> list[dict]:
    single = run / "report" / "results.json"
    paths = sorted(run.glob("seed_*/report/results.json")) or [single]
    return [json.loads(p.read_text()) for p in paths if p.is_file()]


def _series(results: list[dict]) -> dict:
    """``{case: {prognoser: [(seed, aircraft, series, t_eol), ...]}}`` of the scored units."""
    out: dict = {}
    for r in results:
        for row in r["scores"]["prognosis"]:
            if row.get("status") != "scored":
                continue
            out.setdefault(row["mode"], {}).setdefault(row["prognoser"], []).append(
                (r["seed"], row["aircraft"], row["series"], row["t_eol_fh"]))
    return out


def plot_case(case: str, per: dict, out: Path, alpha: float = 0.2) -> list[str]:
    """The RUL figure and the α-λ figure of one case; their file names."""
    from ehsa_jax.plots._backend import plt, save

    progs = sorted(per)
    units = sorted({(s, a) for p in progs for s, a, _, _ in per[p]})
    fig, axes = plt.subplots(len(units), 1, figsize=(7.0, 2.2 * len(units)), squeeze=False, sharex=False,
                             layout="constrained")
    for ax, (seed, aircraft) in zip(axes[:, 0], units):
        for j, p in enumerate(progs):
            for s, a, ser, t_eol in per[p]:
                if (s, a) != (seed, aircraft):
                    continue
                t = np.asarray(ser["t_fh"])
                ax.plot(t, np.asarray(ser["median"]), color=f"C{j}", lw=1.2, label=f"{p} median")
                ax.fill_between(t, ser["lower"], ser["upper"], color=f"C{j}", alpha=0.2, label=f"{p} 90 %")
                ax.plot(t, t_eol - t, "k--", lw=1.0, label="true RUL" if j == 0 else None)
        ax.set_title(f"{case}: seed {seed}, aircraft {aircraft}", fontsize=8)
        ax.set_ylabel("RUL [FH]")
    axes[-1, 0].set_xlabel("flight hours [FH]")
    axes[0, 0].legend(fontsize=6, ncol=3)
    f1 = out / f"rul_{case}.png"
    save(fig, f1, dpi=110, bbox_inches="tight")
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for j, p in enumerate(progs):
        for k, (s, a, ser, t_eol) in enumerate(per[p]):
            t = np.asarray(ser["t_fh"])
            t_p = t[0]
            lam = (t - t_p) / max(t_eol - t_p, 1e-9)
            true = t_eol - t
            ax.plot(lam, np.asarray(ser["median"]) / np.maximum(true[0], 1e-9), color=f"C{j}", lw=0.8,
                    label=p if k == 0 else None)
    lam = np.linspace(0, 1, 50)
    ax.plot(lam, 1 - lam, "k--", lw=1.0, label="true RUL")
    ax.fill_between(lam, (1 - alpha) * (1 - lam), (1 + alpha) * (1 - lam), color="0.8", label=f"±{alpha:g} cone")
    ax.set_xlabel("λ (fraction of the span from the first prediction to the end of life)")
    ax.set_ylabel("RUL / RUL at the first prediction")
    ax.set_title(f"{case}: α-λ, every unit, median predictions")
    ax.legend(fontsize=7)
    f2 = out / f"alpha_lambda_{case}.png"
    save(fig, f2, dpi=110, bbox_inches="tight")
    return [f1.name, f2.name]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("out/run"), help="the OUT of ehsa-jax run")
    ap.add_argument("--figures", type=Path, default=Path("out/side_by_side"), help="where the figures go")
    args = ap.parse_args(argv)
    results = _results(args.run)
    if not results:
        raise SystemExit(f"error: no results.json under {args.run}")
    args.figures.mkdir(parents=True, exist_ok=True)
    per_case = _series(results)
    alpha = float(results[0]["metric_variants"]["alpha_lambda"]["alpha"])
    for case, per in per_case.items():
        names = plot_case(case, per, args.figures, alpha)
        for p in sorted(per):
            rows = [row for r in results for row in r["scores"]["prognosis"]
                    if row["mode"] == case and row["prognoser"] == p and row.get("status") == "scored"]
            print(json.dumps(dict(case=case, prognoser=p, n_units=len(rows),
                                  ra_mean=float(np.mean([x["ra_mean"] for x in rows])),
                                  cra=float(np.mean([x["cra"] for x in rows])),
                                  coverage_90=float(np.mean([x["coverage_90"] for x in rows])), figures=names)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
