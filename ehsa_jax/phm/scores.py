r"""Scoring a PHM system's outcome against the truth, unit by unit, with intervals (docs/metrics.md).

`score` reads a `ehsa_jax.phm.evaluation.StudyOutcome` and the truth of its units and gives:

- **Detection** per fault case, over *every* carrier of the mode: the first alarm at or after the
  true onset (the flight hours before the first flight that carried the fault) is the detection;
  its fault size in % of critical and its delay; a carrier never detected counts in the share
  detected and, in ``detection_size_pct_all``, with its size at its end of life; an alarm before
  the onset is a false alarm (group ``before_onset``).
- **False alarms**: alarm events (rising edges of the alarm) on healthy points, per group
  (`FA_GROUPS`), per technique, each event of the first technique attributed to the monitored
  indicator farthest from its baseline at its start (and, on a sibling, its partner's mode), and
  **false diagnoses**, the healthy units the system diagnosed
  with a fault (an alarm the classifier did not clear: what a maintainer would act on), with their
  exposure: the monitored flights' air time summed per
  aircraft (aircraft-FH) and per actuator (actuator-FH), and the air time of every flight in the
  monitored span (operating FH: a unit checked every 5th flight is in service on the others), and
  the one-sided 95 % Poisson upper bound on the rate (`poisson_upper`). The ``before_onset`` points
  are the healthy campaign's points of the same actuators (the same flights): they are reported
  apart and left out of the total, which would count them twice.
- **Classification** over the classes ``healthy`` + modes: per point (a carrier's points from its
  detection on, labelled with its mode; the healthy units' points after the baseline and the
  siblings' from their aircraft's onset, labelled healthy), the confusion matrix, the accuracy on
  all those points and on the faulty ones, the balanced accuracy and the share of healthy points
  called a fault; per unit, the class of a detected carrier's diagnosis (healthy when every alarm
  was called healthy), and the healthy units the system diagnosed with a fault (false removals).
- **Prognosis** per prognoser and case: each carrier's forecast scored against its true end of
  life (`ehsa_jax.phm.forecast.score_forecast`), the mean over the scored units of each metric;
  carriers undetected or diagnosed with another mode are counted and listed, not scored. Each
  scored unit keeps its prediction series (times, median, 5 % and 95 % RUL) for the figures.
  `pool` adds, for every prognoser after the first, its paired difference from the first, unit by
  unit (`paired_differences`): the comparison a user of two methods needs.

Every mean comes with a 95 % interval, the percentile interval of `bootstrap_interval` (resampling
the units, within each seed when several seeds are pooled by `pool`), and the number of units
behind it.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from ..faults.config import MODES
from .classifiers import HEALTHY
from .forecast import MetricConfig, UNIT_METRICS, score_forecast

__all__ = ["score", "pool", "bootstrap_interval", "poisson_upper", "FA_GROUPS", "N_BOOT"]

FA_GROUPS: tuple[str, ...] = ("healthy_fleet", "siblings", "before_onset")
"""Where healthy points come from: the healthy campaign's actuators after their baseline, the
healthy actuator of a faulty aircraft from that aircraft's onset, and every carrier before its
onset (the healthy campaign's flights again: reported apart, not in the total)."""

N_BOOT = 2000
"""Bootstrap resamples of an interval."""

_MODES = MODES  # the registered modes, in order (live)


def poisson_upper(events: int, exposure: float, level: float = 0.95) -> float:
    """The one-sided upper confidence bound of a Poisson rate: λ with P[Poisson(λ·exposure) ≤ events]
    = 1 − level, per unit of ``exposure`` (bisection on the Poisson CDF; 2.996/exposure for 0 events
    at 95 %). NaN without exposure."""
    if not exposure > 0:
        return float("nan")

    def cdf(mu):
        term, acc = math.exp(-mu), math.exp(-mu)
        for i in range(1, events + 1):
            term *= mu / i
            acc += term
        return acc

    lo, hi = 0.0, events + 10.0 + 10.0 * math.sqrt(events + 1.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) > 1.0 - level else (lo, mid)
    return 0.5 * (lo + hi) / exposure


def bootstrap_interval(values: Sequence[float], strata: Optional[Sequence] = None, *, n_boot: int = N_BOOT,
                       level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """The percentile interval of the mean of ``values`` (NaNs dropped), resampling them with
    replacement within each stratum (one per seed when seeds are pooled); ``(nan, nan)`` for fewer
    than 2 values. Deterministic (its own generator, ``seed``)."""
    v = np.asarray(values, float)
    s = np.zeros(v.size, int) if strata is None else np.asarray(strata)
    ok = np.isfinite(v)
    v, s = v[ok], s[ok]
    if v.size < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(s == g) for g in np.unique(s)]
    means = np.empty(n_boot)
    for b in range(n_boot):
        idx = np.concatenate([g[rng.integers(0, g.size, g.size)] for g in groups])
        means[b] = v[idx].mean()
    a = 0.5 * (1.0 - level)
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


def _summary(values, strata=None) -> dict:
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    lo, hi = bootstrap_interval(v, strata)
    return dict(mean=float(v[ok].mean()) if ok.any() else None, ci95=[lo, hi] if np.isfinite(lo) else None,
                n_units=int(ok.sum()))


# ---------------------------------------------------------------------------------------------
# per unit


def _detection_rows(study, technique: str) -> list[dict]:
    rows = []
    for o in study.units:
        u = o.unit
        if u.role != "carrier":
            continue
        s, tr = u.series, u.series.truth
        m = tr.mode
        flags = o.flags[technique]
        after = flags & (s.t_fh >= tr.t_onset_fh)
        k = int(np.argmax(after)) if after.any() else -1
        before = bool(np.any(flags & (s.t_fh < tr.t_onset_fh)))
        rows.append(dict(
            campaign=u.campaign, aircraft=u.aircraft, actuator=u.actuator, mode=_MODES[m], fold=o.fold,
            indicator=o.indicators.get(_MODES[m]), detected=k >= 0, false_before_onset=before,
            detection_size_pct=float(tr.size_pct[k, m]) if k >= 0 else float("nan"),
            size_at_end_pct=float(tr.size_pct[-1, m]),
            detection_fh=float(s.t_fh[k]) if k >= 0 else float("nan"),
            detection_delay_fh=float(s.t_fh[k] - tr.t_onset_fh) if k >= 0 else float("nan"),
            onset_fh=float(tr.t_onset_fh), eol_fh=float(tr.t_eol_fh),
            diagnosis=None if o.diagnosis is None else o.diagnosis.mode,
            diagnosis_fh=None if o.diagnosis is None else float(s.t_fh[o.diagnosis.decided])))
    return rows


def _fa_rows(study, technique_names) -> list[dict]:
    """Per healthy stretch of a unit (module doc): events per technique and exposure."""
    rows = []
    for o in study.units:
        u = o.unit
        s = u.series
        base = o.valid[technique_names[0]]
        if u.role == "healthy":
            group, mask = "healthy_fleet", np.ones(s.n, bool)
        elif u.role == "sibling":
            group, mask = "siblings", s.t_fh >= s.truth.t_onset_fh
        else:
            group, mask = "before_onset", s.t_fh < s.truth.t_onset_fh
        ev = {}
        for t in technique_names:
            f = o.flags[t] & o.valid[t]
            prev = np.concatenate([[False], f[:-1]])
            ev[t] = int(np.sum(f & ~prev & mask))
        mon = base & mask
        flights = np.unique(s.flight[mon])
        air = {int(k): float(s.air_h[np.searchsorted(s.flight, k)]) for k in flights}
        hours = float(sum(air.values()))
        if flights.size and u.log is not None:
            span = (u.log.flight >= flights[0]) & (u.log.flight <= flights[-1])
            operating = float(np.sum(u.log.air_h[span]))
        else:
            operating = hours
        diagnosed = o.diagnosis is not None and bool(mask[o.diagnosis.decided])
        f = o.flags[technique_names[0]] & o.valid[technique_names[0]]
        starts = np.flatnonzero(f & ~np.concatenate([[False], f[:-1]]) & mask)
        causes: dict = {}
        for k in starts:
            name = o.monitored[int(o.culprit[k])] if o.culprit is not None and o.monitored else "?"
            causes[name] = causes.get(name, 0) + 1
        rows.append(dict(group=group, campaign=u.campaign, aircraft=u.aircraft, actuator=u.actuator, events=ev,
                         false_diagnoses=int(diagnosed), causes=causes, partner_mode=_partner_mode(study, u),
                         flights=[int(k) for k in flights], air=air, actuator_fh=hours,
                         operating_fh=operating))
    return rows


def _partner_mode(study, u) -> Optional[str]:
    """The mode the other actuator of a sibling's aircraft carries (None for any other unit)."""
    if u.role != "sibling":
        return None
    m = next((o.unit.mode for o in study.units if o.unit.role == "carrier" and o.unit.campaign == u.campaign
              and o.unit.aircraft == u.aircraft), -1)
    return _MODES[m] if m >= 0 else None


def _class_rows(study) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Per-point labels and predictions, and per-unit decisions (module doc)."""
    sy = study.system
    classes = (HEALTHY, *sy.modes)
    y_true, y_pred, units = [], [], []
    for o in study.units:
        u = o.unit
        s = u.series
        pred = np.argmax(o.proba, axis=1)
        if u.role == "carrier":
            name = _MODES[u.mode]
            if name not in sy.modes:
                continue
            flags = o.flags[sy.technique]
            after = flags & (s.t_fh >= s.truth.t_onset_fh)
            if not after.any():
                continue
            k = int(np.argmax(after))
            label = classes.index(name)
            keep = np.arange(s.n) >= k
            decided = o.diagnosis.mode if o.diagnosis is not None else HEALTHY
            units.append(dict(aircraft=u.aircraft, actuator=u.actuator, campaign=u.campaign, role="carrier",
                              true=name, decided=decided, correct=decided == name))
        else:
            keep = np.arange(s.n) >= sy.n_baseline
            if u.role == "sibling":
                keep &= s.t_fh >= s.truth.t_onset_fh
            label = 0
            if o.first[sy.technique] >= 0:
                decided = o.diagnosis.mode if o.diagnosis is not None else HEALTHY
                units.append(dict(aircraft=u.aircraft, actuator=u.actuator, campaign=u.campaign, role=u.role,
                                  true=HEALTHY, decided=decided, correct=decided == HEALTHY))
        y_true.append(np.full(int(keep.sum()), label))
        y_pred.append(pred[keep])
    return np.concatenate(y_true), np.concatenate(y_pred), units


def _forecast_rows(study, metrics: MetricConfig) -> list[dict]:
    rows = []
    for o in study.units:
        u = o.unit
        if u.role != "carrier":
            continue
        name = _MODES[u.mode]
        for p in study.system.prognoser_names:
            r = dict(prognoser=p, mode=name, campaign=u.campaign, aircraft=u.aircraft, actuator=u.actuator)
            if o.diagnosis is None:
                r["status"] = "not diagnosed"
            elif o.diagnosis.mode != name:
                r["status"] = f"diagnosed {o.diagnosis.mode}"
            elif p not in o.forecasts:
                r["status"] = o.skipped.get(p, "no prognoser for the mode")
            else:
                up = score_forecast(o.forecasts[p], float(u.series.truth.t_eol_fh), metrics)
                r["status"] = "scored" if up.metrics else "no prediction before the end of life"
                fc = up.forecast
                r.update(up.metrics, t_decided_fh=float(fc.times[0]) if fc.times.size else None,
                         description=fc.description, n_predictions=int(fc.times.size), t_eol_fh=up.t_eol,
                         series=dict(t_fh=fc.times.tolist(), median=fc.median.tolist(), lower=fc.lower.tolist(),
                                     upper=fc.upper.tolist()))
            rows.append(r)
    return rows


def score(study, metrics: MetricConfig = MetricConfig()) -> dict:
    """Every unit's scores of one study (module doc), as JSON-ready rows: ``detection``,
    ``false_alarms``, ``classification`` (``y_true``, ``y_pred`` per point, ``units``),
    ``prognosis``; aggregate them with `pool` (one study or several seeds)."""
    techniques = tuple(d.name for d in study.system.detectors)
    det = {t: _detection_rows(study, t) for t in techniques}
    y_true, y_pred, cls_units = _class_rows(study)
    return dict(modes=list(study.system.modes), technique=study.system.technique, techniques=list(techniques),
                prognosers=list(study.system.prognoser_names), detection=det, false_alarms=_fa_rows(study, techniques),
                classification=dict(y_true=y_true.tolist(), y_pred=y_pred.tolist(), units=cls_units),
                prognosis=_forecast_rows(study, metrics))


# ---------------------------------------------------------------------------------------------
# pooled over units (and seeds)


def _pool_detection(rows: list[dict], strata: list) -> dict:
    out = {}
    for mode in sorted({r["mode"] for r in rows}, key=_MODES.index):
        sel = [(r, s) for r, s in zip(rows, strata) if r["mode"] == mode]
        rs = [r for r, _ in sel]
        st = [s for _, s in sel]
        all_size = [r["detection_size_pct"] if r["detected"] else r["size_at_end_pct"] for r in rs]
        out[mode] = dict(
            n_units=len(rs), detected=sum(r["detected"] for r in rs),
            share_detected=float(np.mean([r["detected"] for r in rs])) if rs else float("nan"),
            false_before_onset=sum(r["false_before_onset"] for r in rs),
            detection_size_pct=_summary([r["detection_size_pct"] for r in rs], st),
            detection_size_pct_all=_summary(all_size, st),
            detection_delay_fh=_summary([r["detection_delay_fh"] for r in rs], st),
            indicators=sorted({str(r["indicator"]) for r in rs}))
    return out


def _pool_fa(rows: list[dict], techniques: Sequence[str], seeds: list) -> dict:
    def block(sel):
        ev = {t: int(sum(r["events"][t] for r, _ in sel)) for t in techniques}
        per_aircraft: dict = {}
        for r, s in sel:
            per_aircraft.setdefault((s, r["campaign"], r["aircraft"]), {}).update(r["air"])
        aircraft_fh = float(sum(sum(a.values()) for a in per_aircraft.values()))
        actuator_fh = float(sum(r["actuator_fh"] for r, _ in sel))
        operating = float(sum(r["operating_fh"] for r, _ in sel))
        total = sum(ev.values())
        fd = int(sum(r.get("false_diagnoses", 0) for r, _ in sel))
        causes: dict = {}
        for r, _ in sel:
            for k, v in r.get("causes", {}).items():
                key = f"{k} (partner {r['partner_mode']})" if r.get("partner_mode") else k
                causes[key] = causes.get(key, 0) + v
        return dict(events=ev, causes=causes, false_diagnoses=fd, false_diagnoses_per_1000_aircraft_fh=1000.0 * fd / aircraft_fh
                    if aircraft_fh > 0 else None, false_diagnoses_upper95_per_1000_aircraft_fh=1000.0 * poisson_upper(fd, aircraft_fh),
                    aircraft_fh=aircraft_fh, actuator_fh=actuator_fh, operating_fh=operating,
                    per_1000_aircraft_fh={t: 1000.0 * e / aircraft_fh if aircraft_fh > 0 else None for t, e in ev.items()},
                    per_1000_actuator_fh={t: 1000.0 * e / actuator_fh if actuator_fh > 0 else None for t, e in ev.items()},
                    upper95_per_1000_aircraft_fh={t: 1000.0 * poisson_upper(e, aircraft_fh) for t, e in ev.items()},
                    upper95_per_1000_actuator_fh={t: 1000.0 * poisson_upper(e, actuator_fh) for t, e in ev.items()},
                    all_techniques_events=total)

    pairs = list(zip(rows, seeds))
    groups = {g: block([(r, s) for r, s in pairs if r["group"] == g]) for g in FA_GROUPS}
    total = block([(r, s) for r, s in pairs if r["group"] != "before_onset"])
    return dict(groups=groups, total=total, note="total: healthy fleet and siblings; before_onset repeats the "
                "healthy fleet's flights and is left out of it")


def _pool_classification(parts: list[dict], classes: Sequence[str]) -> dict:
    y_true = np.concatenate([np.asarray(p["y_true"], int) for p in parts])
    y_pred = np.concatenate([np.asarray(p["y_pred"], int) for p in parts])
    k = len(classes)
    cm = np.zeros((k, k), int)
    np.add.at(cm, (y_true, y_pred), 1)
    faulty = y_true > 0
    recall = [float(cm[i, i] / cm[i].sum()) if cm[i].sum() else None for i in range(k)]
    units = [u for p in parts for u in p["units"]]
    carriers = [u for u in units if u["role"] == "carrier"]
    healthy_alarmed = [u for u in units if u["role"] != "carrier"]
    return dict(
        classes=list(classes), confusion_matrix=cm.tolist(), n_points=int(y_true.size),
        accuracy_points=float(np.mean(y_true == y_pred)) if y_true.size else None,
        accuracy_faulty_points=float(np.mean(y_true[faulty] == y_pred[faulty])) if faulty.any() else None,
        balanced_accuracy=float(np.mean([r for r in recall if r is not None])) if any(r is not None for r in recall) else None,
        recall=dict(zip(classes, recall)),
        healthy_misclassified=float(np.mean(y_pred[~faulty] > 0)) if (~faulty).any() else None,
        accuracy_units=float(np.mean([u["correct"] for u in carriers])) if carriers else None,
        n_units=len(carriers), units=units,
        false_diagnoses=sum(not u["correct"] for u in healthy_alarmed), alarmed_healthy_units=len(healthy_alarmed),
        rule="a unit's class: the first point at which its alarm has held for the last class_points points and their "
             "mean class probability names a fault; healthy when none does")


def _pool_prognosis(rows: list[dict], strata: list) -> dict:
    out: dict = {}
    for p in sorted({r["prognoser"] for r in rows}):
        out[p] = {}
        for mode in sorted({r["mode"] for r in rows if r["prognoser"] == p}, key=_MODES.index):
            sel = [(r, s) for r, s in zip(rows, strata) if r["prognoser"] == p and r["mode"] == mode]
            scored = [(r, s) for r, s in sel if r["status"] == "scored"]
            st = [s for _, s in scored]
            case = dict(n_units=len(sel), n_scored=len(scored),
                        not_scored={f"{r['campaign']}:{r['aircraft']}.{r['actuator']}": r["status"]
                                    for r, _ in sel if r["status"] != "scored"})
            names = list(UNIT_METRICS) + sorted({k for r, _ in scored for k in r if k.startswith("coverage")})
            for name in names:
                case[name] = _summary([r.get(name, float("nan")) for r, _ in scored], st)
            out[p][mode] = case
    return out


PAIRED_METRICS: tuple[str, ...] = ("ph_fh", "ra_mean", "cra", "crps_fh", "coverage_50", "coverage_90")
"""The figures `paired_differences` compares between prognosers."""


def paired_differences(rows: list[dict], strata: list, prognosers: Sequence[str]) -> dict:
    """Each prognoser after the first against the first, unit by unit: per mode and figure of
    `PAIRED_METRICS`, the mean over the units both scored of (that prognoser's figure − the
    first's), its 95 % interval (bootstrap over those units, within each stratum) and their number,
    as ``{"<p> − <first>": {mode: {figure: {mean, ci95, n_units}}}}``. Both see the same detections
    and folds, so the unit-to-unit spread that the two intervals of `pool` each carry cancels here:
    a difference whose interval excludes 0 is one the units show."""
    if len(prognosers) < 2:
        return {}
    ref = prognosers[0]
    by = {}
    for r, s in zip(rows, strata):
        if r["status"] == "scored":
            by[(r["prognoser"], s, r["mode"], r["campaign"], r["aircraft"], r["actuator"])] = r
    out: dict = {}
    for p in prognosers[1:]:
        block: dict = {}
        for mode in [m for m in _MODES if any(k[2] == m for k in by)]:
            pairs = [(by[k], by[(ref, *k[1:])], k[1]) for k in by
                     if k[0] == p and k[2] == mode and (ref, *k[1:]) in by]
            if pairs:
                block[mode] = {name: _summary([a.get(name, np.nan) - b.get(name, np.nan) for a, b, _ in pairs],
                                              [s for _, _, s in pairs]) for name in PAIRED_METRICS}
        out[f"{p} − {ref}"] = block
    return out


def pool(scores: dict) -> dict:
    """The pooled table of one or more studies' `score` results (``{seed: score(...)}``): per
    case and figure the mean over all units of all seeds, its 95 % interval (bootstrap over the
    units, stratified by seed) and the number of units; false alarms summed over the seeds."""
    seeds = list(scores)
    first = scores[seeds[0]]
    techniques = first["techniques"]
    det = {}
    for t in techniques:
        rows = [r for s in seeds for r in scores[s]["detection"][t]]
        det[t] = _pool_detection(rows, [s for s in seeds for _ in scores[s]["detection"][t]])
    fa_rows = [r for s in seeds for r in scores[s]["false_alarms"]]
    fa_seeds = [s for s in seeds for _ in scores[s]["false_alarms"]]
    pr_rows = [r for s in seeds for r in scores[s]["prognosis"]]
    pr_strata = [s for s in seeds for _ in scores[s]["prognosis"]]
    return dict(seeds=seeds, technique=first["technique"], techniques=techniques, prognosers=first["prognosers"],
                detection=det, false_alarms=_pool_fa(fa_rows, techniques, fa_seeds),
                classification=_pool_classification([scores[s]["classification"] for s in seeds],
                                                    (HEALTHY, *first["modes"])),
                prognosis=_pool_prognosis(pr_rows, pr_strata),
                prognosis_differences=paired_differences(pr_rows, pr_strata, first["prognosers"]))
