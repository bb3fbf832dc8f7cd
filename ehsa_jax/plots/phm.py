"""Figures of the end-to-end run (`ehsa_jax.report`): indicator trends with their detections, and the
prognoses of each fault case (matplotlib, Agg backend, saved to file).

- `plot_trends`: one case's health indicator against flight hours for each actuator that carries
  the fault, the healthy fleet's actuators in grey, the baseline's normal band, each actuator's first
  detection and its end of life (paper Figs. 9–10, 14, 17, 19), over the faulty actuators' lives.
- `report_figures`: every figure of the report: the trends of each case, the α-λ plot and the RUL
  pdfs of each case's units (`ehsa_jax.plots.prognosis`; paper Figs. 11, 12, 15, 18, 20).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..diagnostics import monitor as MON
from ..diagnostics.detection import TECHNIQUES
from ..faults.config import MODES
from . import prognosis as PP
from ._backend import plt


def plot_trends(path, series, detections, feature: str, mode_idx: int, n_baseline: int, technique: int, *,
                correct: bool = True, title: str = "") -> str:
    """The trend figure of one case (module doc); returns ``path``."""
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    unit = MON.indicator_unit(feature)
    lo, hi = [], []
    for s, d in zip(series, detections):
        h = MON.monitored_indicators(s, [feature], n_baseline, correct=correct)[:, 0]
        b = h[:n_baseline]
        lo.append(np.quantile(b, 0.025))
        hi.append(np.quantile(b, 0.975))
        if s.truth.mode < 0:
            ax.plot(s.t_fh, h, color="0.75", lw=0.6, zorder=1)
    for s, d in zip(series, detections):
        if s.truth.mode != mode_idx:
            continue
        h = MON.monitored_indicators(s, [feature], n_baseline, correct=correct)[:, 0]
        line, = ax.plot(s.t_fh, h, lw=1.0, label=f"aircraft {s.unit}, actuator {s.actuator}", zorder=3)
        k = int(d.first[technique])
        if k >= 0:
            ax.plot(s.t_fh[k], h[k], "v", color=line.get_color(), ms=9, zorder=4)
        if np.isfinite(s.truth.t_eol_fh):
            ax.axvline(s.truth.t_eol_fh, color=line.get_color(), ls=":", lw=1)
    ax.axhspan(float(np.median(lo)), float(np.median(hi)), color="C2", alpha=0.15,
               label="baseline 95 % band (median actuator)")
    # The healthy actuators fly on long after the faulty ones have failed (the rod-end campaign's
    # siblings over a whole bearing life): the axis covers the faulty lives, which the figure is about.
    ends = [float(s.t_fh[-1]) for s in series if s.truth.mode == mode_idx and len(s.t_fh)]
    if ends:
        ax.set_xlim(0.0, 1.04 * max(ends))
    ax.set_xlabel("flight hours [FH]")
    ax.set_ylabel(f"{feature} health indicator [{unit}]")
    ax.set_title(title or f"{MODES[mode_idx]}: {feature} (▼ first detection, {TECHNIQUES[technique]}; ⋮ failure)")
    ax.legend(fontsize=7, loc="best")
    return PP._save(fig, str(path))


def report_figures(out: Path, series: Sequence, detections: Sequence, monitored: Sequence[str], chosen: dict,
                   prognoses: dict, n_baseline: int, *, technique: int = 0, correct: bool = True) -> list[str]:
    """Write the report's figures into ``out`` and return their file names (module doc)."""
    out = Path(out)
    names = []
    for m, mode in enumerate(MODES):
        if mode not in chosen:
            continue
        p = plot_trends(out / f"trend_{mode}.png", series, detections, chosen[mode], m, n_baseline, technique,
                        correct=correct)
        names.append(Path(p).name)
        pr = prognoses.get(mode, (None, None))[0]
        if pr is None:
            continue
        alpha = float(pr.variants["alpha_lambda"]["alpha"])
        for u in pr.units:
            if u.times.size == 0:
                continue
            p = PP.plot_alpha_lambda(str(out / f"alpha_lambda_{mode}_u{u.unit}.png"), u.times, u.samples, u.weights,
                                     u.t_eol, alpha=alpha, t_p=u.t_detect, point=pr.variants["ra"]["point"],
                                     title=f"{mode}: aircraft {u.unit}, α-λ (α = {alpha:g})")
            names.append(Path(p).name)
        u = next((u for u in pr.units if u.times.size), None)
        if u is not None:
            pick = np.unique(np.linspace(0, u.times.size - 1, min(4, u.times.size)).round().astype(int))
            p = PP.plot_rul_pdf(str(out / f"rul_pdf_{mode}_u{u.unit}.png"), u.times[pick], u.samples[pick],
                                u.weights[pick], t_eol=u.t_eol, title=f"{mode}: aircraft {u.unit}, RUL pdf")
            names.append(Path(p).name)
    return names
