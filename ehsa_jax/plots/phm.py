"""Figures of the end-to-end run (`ehsa_jax.report`): indicator trends with their detections, and the
prognoses of each fault case (matplotlib, Agg backend, saved to file).

- `plot_trends`: one case's health indicator against flight hours for each actuator that carries
  the fault, the healthy fleet's actuators in grey, the baseline's normal band, each actuator's
  detection (its first alarm after the onset) and diagnosis, and its end of life (paper Figs. 9–10,
  14, 17, 19), over the faulty actuators' lives.
- `report_figures`: every figure of the report: the trends of each case, and for each prognoser the
  α-λ plot and the RUL pdfs of each case's units (`ehsa_jax.plots.prognosis`; paper Figs. 11, 12,
  15, 18, 20).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..diagnostics import indicators as IND
from ..faults.config import MODES
from . import prognosis as PP
from ._backend import plt


def plot_trends(path, study, mode: str, feature: str, *, title: str = "") -> str:
    """The trend figure of one case of a `ehsa_jax.phm.StudyOutcome` (module doc); returns ``path``."""
    sy = study.system
    m = MODES.index(mode)
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    lo, hi = [], []
    for o in study.units:
        s = o.unit.series
        h = IND.monitored_indicators(s, [feature], sy.n_baseline, correct=sy.correct)[:, 0]
        b = h[: sy.n_baseline]
        lo.append(np.quantile(b, 0.025))
        hi.append(np.quantile(b, 0.975))
        if o.unit.role == "healthy":
            ax.plot(s.t_fh, h, color="0.75", lw=0.6, zorder=1)
    ends = []
    for o in study.units:
        s = o.unit.series
        if o.unit.role != "carrier" or s.truth.mode != m:
            continue
        h = IND.monitored_indicators(s, [feature], sy.n_baseline, correct=sy.correct)[:, 0]
        line, = ax.plot(s.t_fh, h, lw=1.0, label=f"aircraft {s.unit}, actuator {s.actuator}", zorder=3)
        f = o.flags[sy.technique] & (s.t_fh >= s.truth.t_onset_fh)
        if f.any():
            k = int(np.argmax(f))
            ax.plot(s.t_fh[k], h[k], "v", color=line.get_color(), ms=9, zorder=4)
        if o.diagnosis is not None:
            k = o.diagnosis.decided
            ax.plot(s.t_fh[k], h[k], "o", mfc="none", color=line.get_color(), ms=9, zorder=4)
        if np.isfinite(s.truth.t_eol_fh):
            ax.axvline(s.truth.t_eol_fh, color=line.get_color(), ls=":", lw=1)
        ends.append(float(s.t_fh[-1]))
    ax.axhspan(float(np.median(lo)), float(np.median(hi)), color="C2", alpha=0.15,
               label="baseline 95 % band (median actuator)")
    # The healthy actuators fly on long after the faulty ones have failed: the axis covers the
    # faulty lives, which the figure is about.
    if ends:
        ax.set_xlim(0.0, 1.04 * max(ends))
    ax.set_xlabel("flight hours [FH]")
    ax.set_ylabel(f"{feature} health indicator [{IND.indicator_unit(feature)}]")
    ax.set_title(title or f"{mode}: {feature} (▼ detection, ○ diagnosis, {sy.technique}; ⋮ failure)")
    ax.legend(fontsize=7, loc="best")
    return PP._save(fig, str(path))


def report_figures(out: Path, study, metrics) -> list[str]:
    """Write the report's figures into ``out`` and return their file names (module doc)."""
    from collections import Counter

    from ..phm.forecast import score_forecast

    out = Path(out)
    names = []
    for mode in study.system.modes:
        picks = Counter(f.chosen[mode] for f in study.folds if mode in f.chosen)
        if not picks:
            continue
        p = plot_trends(out / f"trend_{mode}.png", study, mode, picks.most_common(1)[0][0])
        names.append(Path(p).name)
        for prog in study.system.prognoser_names:
            scored = []
            for o in study.units:
                u = o.unit
                if u.role != "carrier" or MODES[u.mode] != mode or prog not in o.forecasts:
                    continue
                up = score_forecast(o.forecasts[prog], float(u.series.truth.t_eol_fh), metrics)
                if up.times.size == 0:
                    continue
                scored.append(up)
                p = PP.plot_alpha_lambda(str(out / f"alpha_lambda_{prog}_{mode}_u{u.aircraft}.png"), up.times, up.samples,
                                         up.weights, up.t_eol, alpha=metrics.alpha, t_p=up.t_detect, point=metrics.point,
                                         title=f"{prog}, {mode}: aircraft {u.aircraft}, α-λ (α = {metrics.alpha:g})")
                names.append(Path(p).name)
            if scored:
                up = scored[0]
                pick = np.unique(np.linspace(0, up.times.size - 1, min(4, up.times.size)).round().astype(int))
                p = PP.plot_rul_pdf(str(out / f"rul_pdf_{prog}_{mode}_u{up.unit}.png"), up.times[pick], up.samples[pick],
                                    up.weights[pick], t_eol=up.t_eol, title=f"{prog}, {mode}: aircraft {up.unit}, RUL pdf")
                names.append(Path(p).name)
    return names
