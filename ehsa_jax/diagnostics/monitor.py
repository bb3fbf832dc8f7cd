r"""Fleet health monitoring: indicator selection, detection and classification on campaign series.

The glue between the indicator series of `ehsa_jax.diagnostics.indicators` and the techniques of
`detection`, `selection` and `classifier`, for the end-to-end run (`ehsa_jax.report`):

1. **Health indicator** of a candidate (`health_indicator`): the condition-corrected residual
   (`indicators.condition_residuals`) expressed in % of the actuator's baseline mean for gains and
   spreads (a crack changes the mechanical gain by a fraction, docs/model.md §3.1), and in mA or µm
   for indicators whose healthy value is near zero (null bias, LVDT difference), where the failure
   criterion itself is absolute (4 mA of null bias, a backlash in µm).
2. **Selection** (`select_features`, the paper §10.5): every candidate ranked for each fault on the
   actuators that carry it (run to failure) by the fitness of `selection.rank_features` —
   monotonicity (Spearman), prognosability, trendability and |Spearman ρ| with the true size — and
   the best one chosen for detection and prognosis.
3. **Detection** (`detect_series`): one detector per actuator on the standardised health
   indicators of all chosen features together (the PHM system does not know which fault is coming),
   the three techniques of `detection` with its baseline of the first ``n_baseline`` points.
   Series of different lengths are padded with their last point (the techniques are causal, so the
   padding never changes a flag inside the series) and vmapped in one compiled call.
4. **Classification** (`classification_rows`): after a detection, the differences between the
   actual and the nominal (baseline) indicators — every candidate's health indicator standardised
   by its baseline spread — labelled with the actuator's mode, grouped by aircraft for the
   leave-one-aircraft-out evaluation of `classifier.leave_one_group_out`.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from ..faults.config import MODES
from . import detection as DET
from . import selection as SEL
from .indicators import ActuatorSeries, condition_residuals

ABSOLUTE: dict[str, tuple[str, float]] = {
    "nb_i_a": ("mA", 1e3), "i_mean_a": ("mA", 1e3), "isol_mean_a": ("mA", 1e3), "yd_step_abs_m": ("µm", 1e6),
    "yd_ramp_abs_m": ("µm", 1e6), "yd_abs_m": ("µm", 1e6), "yd_std_m": ("µm", 1e6), "yd_mean_m": ("µm", 1e6),
    "mode_mean_m": ("µm", 1e6), "err_mean_m": ("µm", 1e6),
}
"""Indicators whose healthy value is near zero: their health indicator is the residual in these units."""

SELECTION_WEIGHTS: dict[str, float] = {
    "monotonicity_spearman": 1.0, "prognosability": 1.0, "trendability": 1.0, "abs_spearman": 1.0,
}
"""Fitness weights of the selection (each metric in [0, 1]; `selection.fitness`)."""


def indicator_unit(name: str) -> str:
    """The unit of a candidate's health indicator: ``%`` of the baseline mean, or mA / µm."""
    return ABSOLUTE[name][0] if name in ABSOLUTE else "%"


def health_indicator(s: ActuatorSeries, n_baseline: int, *, correct: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Health indicators of every candidate of ``s``, ``(N, F)`` [`indicator_unit`], and their
    baseline standard deviations ``(F,)`` (module doc, item 1)."""
    r, mean, sd = condition_residuals(s, n_baseline, correct=correct)
    hi = np.empty_like(r)
    scale = np.empty_like(sd)
    for j, name in enumerate(s.names):
        if name in ABSOLUTE:
            f = ABSOLUTE[name][1]
        else:
            f = 100.0 / abs(mean[j]) if mean[j] != 0 else 1.0
        hi[:, j] = f * r[:, j]
        scale[j] = f * sd[j]
    return hi, scale


def _stack(rows: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Pad ``(N_i, ...)`` arrays to ``(U, N_max, ...)`` with each one's last row; mask of real points."""
    n = max(r.shape[0] for r in rows)
    out = np.stack([np.concatenate([r, np.repeat(r[-1:], n - r.shape[0], axis=0)]) for r in rows])
    valid = np.stack([np.arange(n) < r.shape[0] for r in rows])
    return out, valid


def select_features(series: Sequence[ActuatorSeries], n_baseline: int, *, correct: bool = True,
                    weights: dict[str, float] | None = None) -> tuple[list[dict], dict[str, str]]:
    """Rank every candidate for every mode present (module doc, item 2).

    **Returns:** ``(table, chosen)``: the `selection.rank_features` rows (plus ``unit`` of the
    indicator) and ``{mode: best feature}``.
    """
    weights = SELECTION_WEIGHTS if weights is None else weights
    names = series[0].names
    table, chosen = [], {}
    for m, mode in enumerate(MODES):
        carriers = [s for s in series if s.truth.mode == m and s.n > n_baseline]
        if len(carriers) < 2:
            continue
        his = [health_indicator(s, n_baseline, correct=correct)[0] for s in carriers]
        x, valid = _stack(his)
        size, _ = _stack([s.truth.size_pct[:, m] for s in carriers])
        feats = {name: x[:, :, j] for j, name in enumerate(names)}
        rows = SEL.rank_features(feats, {mode: size}, valid, weights)
        for r in rows:
            r["unit"] = indicator_unit(r["feature"])
        table.extend(rows)
        chosen[mode] = rows[0]["feature"]
    return table, chosen


@dataclasses.dataclass(frozen=True)
class SeriesDetection:
    """Detection on one actuator: ``flags``/``valid`` ``(3, N)`` per technique (`detection.TECHNIQUES`),
    ``first`` ``(3,)`` the first flagged point (−1 none), ``score`` ``(3, N)``."""

    flags: np.ndarray
    valid: np.ndarray
    first: np.ndarray
    score: np.ndarray


def monitored_indicators(s: ActuatorSeries, features: Sequence[str], n_baseline: int, *, correct: bool = True):
    """The detector's input of one actuator: the health indicators of ``features``, ``(N, F)``."""
    hi, _ = health_indicator(s, n_baseline, correct=correct)
    return hi[:, [s.names.index(f) for f in features]]


def detect_series(series: Sequence[ActuatorSeries], features: Sequence[str], config: DET.DetectionConfig, *,
                  correct: bool = True) -> list[SeriesDetection]:
    """Run the three techniques on every actuator (module doc, item 3): one `SeriesDetection` each."""
    import jax

    need = config.n_baseline + config.window
    xs = [monitored_indicators(s, features, config.n_baseline, correct=correct) for s in series]
    x, valid = _stack([np.concatenate([v, np.repeat(v[-1:], max(0, need - v.shape[0]), axis=0)]) for v in xs])
    res = jax.tree.map(np.asarray, DET.detect_batch(x, config))
    out = []
    for u, v in enumerate(xs):
        n = v.shape[0]
        fl = res.flags[u][:, :n] & res.valid[u][:, :n]
        first = np.array([int(np.argmax(f)) if f.any() else -1 for f in fl])
        out.append(SeriesDetection(flags=fl, valid=res.valid[u][:, :n], first=first, score=res.score[u][:, :n]))
    return out


def classification_rows(series: Sequence[ActuatorSeries], detections: Sequence[SeriesDetection], technique: int,
                        n_baseline: int, *, correct: bool = True):
    """Training/evaluation rows of the classifier (module doc, item 4): every point of a faulty
    actuator from its first detection (by ``technique``) to its end, as the standardised
    actual-minus-nominal differences of all candidates.

    **Returns:** ``(x (N, F), y (N,) mode index, groups (N,) aircraft)``; empty arrays when nothing
    was detected.
    """
    xs, ys, gs = [], [], []
    for s, d in zip(series, detections):
        k = int(d.first[technique])
        if s.truth.mode < 0 or k < 0:
            continue
        hi, scale = health_indicator(s, n_baseline, correct=correct)
        z = hi[k:] / np.where(scale > 0, scale, 1.0)
        xs.append(z)
        ys.append(np.full(z.shape[0], s.truth.mode))
        gs.append(np.full(z.shape[0], s.unit))
    if not xs:
        return np.zeros((0, len(series[0].names))), np.zeros((0,), int), np.zeros((0,), int)
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(gs)
