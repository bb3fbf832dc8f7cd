r"""A PHM system run on a study out of sample: nested leave-one-aircraft-out, causal on the evaluated aircraft.

`evaluate` splits the study's units (`ehsa_jax.phm.units`) into folds by aircraft. In the fold of
aircraft a, every stage is fitted on the units of the *other* aircraft (all campaigns: the same
aircraft flies in the healthy campaign and in its fault campaigns), and aircraft a's units are
diagnosed from their own measured points alone, causally (`ehsa_jax.phm.units.blind`):

1. **Selection**: per fault mode, the indicator (`PHMSystem.selector`) from the training carriers
   of the mode (truth allowed: they are other aircraft). The detector monitors the indicators of
   every mode together (the system does not know which fault is coming).
2. **Detection**: every unit's detectors, each fitted on the unit's own baseline (its first
   ``n_baseline`` points), alarms after their persistence.
3. **Classification**: the classifier fitted on the training aircraft's rows (their carriers'
   points from their first alarm at or after their onset, labelled with the mode; their healthy
   units' points after the baseline and their siblings' from their aircraft's onset, labelled
   healthy; at most `TRAIN_ROWS_PER_UNIT` evenly spaced rows per unit, each class the same total
   weight), applied to every point of the evaluated units.
4. **Diagnosis** (`diagnose`): the first point t at which the technique's alarm has held for the
   last ``class_points`` points and their mean class probability names a fault: the unit is
   diagnosed with that mode at t, from the alarm that started the episode. An alarm the classifier
   calls healthy is a false alarm cleared by the classifier; monitoring goes on.
5. **Prognosis**: each of the system's prognosers of the diagnosed mode, fitted on the training
   aircraft's lives of that mode (the fold's indicator, oriented by the training lives' direction
   at failure; the detection at their first alarm at or after their onset), predicts the unit's
   RUL from its stream (`ehsa_jax.phm.lives.UnitStream`: its points and flight log, no truth) at
   every point from its diagnosis on.

What a unit's fold produces for it therefore depends on the other aircraft and on its own points
only, and a prediction at a point on the points up to it (tests/test_evaluation.py checks both
to the last bit). ``holdout`` aircraft (e.g. the dataset's test split) train no fold: they are
evaluated together in one fold trained on the others.

`StudyOutcome` holds, per evaluated unit, what the system produced (`UnitOutcome`); the truth
scores it in `ehsa_jax.phm.scores`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from typing import Any, Callable, Optional, Sequence

import equinox as eqx
import jax
import numpy as np

from ..diagnostics import indicators as IND
from ..faults import registry
from ..faults.config import MODES
from .classifiers import HEALTHY, class_weights, classification_rows
from .fold_store import FoldStore, units_digest
from .forecast import RULForecast
from .isolation import attribute, deviations, partners
from .lives import Trajectory, UnitStream
from .stages import AbstractClassifier, AbstractDetector, AbstractPrognoser, AbstractSelector
from .units import Unit, blind

__all__ = ["PHMSystem", "UnitOutcome", "FoldRecord", "StudyOutcome", "Diagnosis", "evaluate", "diagnose",
           "per_flight", "TRAIN_ROWS_PER_UNIT"]

TRAIN_ROWS_PER_UNIT = 200
"""Most rows a training unit gives the classifier (evenly spaced): the long healthy and rod-end
series would otherwise carry thousands of near-identical points each."""


@dataclasses.dataclass(frozen=True)
class PHMSystem:
    """The stages and settings of a PHM system (module doc).

    ``modes``: the fault modes it knows (`ehsa_jax.faults.MODES` names; the classifier's classes
    after ``"healthy"``); ``n_baseline`` baseline points per unit; ``selector``; ``detectors``
    (every one is run and scored) and ``technique``, the name of the one whose alarms drive the
    diagnosis; ``classifier``; ``prognosers``: ``((name, ((mode, prognoser), ...)), ...)``, every
    named prognoser is run on every diagnosed unit of its modes; ``correct``: the indicators
    corrected for the measured operating condition; ``class_points``: the points of an alarm the
    diagnosis decides on; ``isolate_pairs``: each pair indicator's deviation is attributed to
    the actuator of the pair that deviates more before detection (`ehsa_jax.phm.isolation`).
    """

    modes: tuple[str, ...]
    n_baseline: int
    selector: AbstractSelector
    detectors: tuple[AbstractDetector, ...]
    technique: str
    classifier: AbstractClassifier
    prognosers: tuple = ()
    correct: bool = True
    class_points: int = 4
    isolate_pairs: bool = True

    def __post_init__(self):
        names = [d.name for d in self.detectors]
        if self.technique not in names:
            raise ValueError(f"PHMSystem: technique {self.technique!r} is none of the detectors {names}")
        if len(set(names)) != len(names):
            raise ValueError(f"PHMSystem: detectors {names} have duplicate names")
        if tuple(self.classifier.classes) != (HEALTHY, *self.modes):
            raise ValueError(f"PHMSystem: the classifier's classes {self.classifier.classes} are not "
                             f"{(HEALTHY, *self.modes)}")
        bad = [m for _, per in self.prognosers for m, _ in per if m not in self.modes]
        if bad:
            raise ValueError(f"PHMSystem: prognosers for modes {bad} the system does not know ({self.modes})")
        if self.class_points < 1:
            raise ValueError(f"PHMSystem: class_points must be >= 1, got {self.class_points}")

    @property
    def detector(self) -> AbstractDetector:
        """The detector whose alarms drive the diagnosis."""
        return next(d for d in self.detectors if d.name == self.technique)

    @property
    def prognoser_names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.prognosers)

    def prognoser(self, name: str, mode: str) -> Optional[AbstractPrognoser]:
        return dict(dict(self.prognosers).get(name, ())).get(mode)

    def mode_index(self, mode: str) -> int:
        """The index of ``mode`` in the truth's size columns (`ehsa_jax.faults.MODES`)."""
        return MODES.index(mode)


@dataclasses.dataclass(frozen=True)
class Diagnosis:
    """A unit's diagnosis: ``alarm`` the point where the alarm episode started, ``decided`` the
    point where the class was decided, ``mode`` the fault mode named."""

    alarm: int
    decided: int
    mode: str


@dataclasses.dataclass
class UnitOutcome:
    """What the system produced for one evaluated unit (its truth is in ``unit`` for scoring only).

    ``fold``; ``indicators`` ``{mode: indicator}`` of its fold; ``monitored`` the indicators
    detected on; ``flags``, ``valid`` ``{technique: (N,) bool}``, ``first`` ``{technique: int}``
    (−1 none); ``proba`` ``(N, C)`` class probabilities of every point; ``diagnosis``;
    ``forecasts`` ``{prognoser: RULForecast}`` (rows from the diagnosis on); ``skipped``
    ``{prognoser: reason}`` where a prognoser could not predict; ``culprit`` ``(N,)`` the index in
    ``monitored`` of the indicator farthest from its baseline at each point (an alarm's attribution).
    """

    unit: Unit
    fold: str
    indicators: dict
    monitored: tuple
    flags: dict
    valid: dict
    first: dict
    proba: np.ndarray
    diagnosis: Optional[Diagnosis] = None
    forecasts: dict = dataclasses.field(default_factory=dict)
    skipped: dict = dataclasses.field(default_factory=dict)
    culprit: Optional[np.ndarray] = None


@dataclasses.dataclass
class FoldRecord:
    """One fold: its ``name``, the ``evaluated`` and ``training`` aircraft, the chosen indicators
    ``{mode: indicator}``, the selection ``tables`` ``{mode: rows}``, the directions ``{mode: ±1}``,
    the classifier's training rows per class and the wall time of each stage [s]."""

    name: str
    evaluated: tuple
    training: tuple
    chosen: dict
    tables: dict
    directions: dict
    train_rows: dict
    timings: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class StudyOutcome:
    """`evaluate`'s result: the ``system``, one `UnitOutcome` per unit, one `FoldRecord` per fold,
    and ``timings`` [s]."""

    system: PHMSystem
    units: list
    folds: list
    timings: dict


def per_flight(s: IND.ActuatorSeries, h: np.ndarray):
    """One value per flight, the flight's check points averaged: ``(t_fh, values, flight)``."""
    t, idx, inv = np.unique(s.t_fh, return_index=True, return_inverse=True)
    return t, np.bincount(inv, weights=h) / np.bincount(inv), s.flight[idx]


def _folds(units: Sequence[Unit], holdout: Sequence[int]) -> list[tuple[str, tuple, tuple]]:
    aircraft = sorted({u.aircraft for u in units})
    hold = sorted(set(holdout) & set(aircraft))
    dev = [a for a in aircraft if a not in hold]
    out = [(f"aircraft {a}", (a,), tuple(b for b in dev if b != a)) for a in dev]
    if hold:
        out.append((f"held out {hold}", tuple(hold), tuple(dev)))
    return out


class _Detections:
    """Every unit's detections for one set of monitored indicators, computed once per set."""

    def __init__(self, system: PHMSystem, units: Sequence[Unit]):
        self.system, self.units, self.cache = system, units, {}

    def __call__(self, monitored: tuple[str, ...]) -> dict:
        if monitored not in self.cache:
            sy = self.system
            xs = [IND.monitored_indicators(blind(u).series, monitored, sy.n_baseline, correct=sy.correct)
                  for u in self.units]
            if sy.isolate_pairs:
                pair = np.array([m in IND.PAIR for m in monitored])
                flights = [u.series.flight for u in self.units]
                mate = partners([u.key for u in self.units])
                xs = [attribute(x, flights[i], xs[mate[i]], flights[mate[i]], pair, sy.n_baseline) if i in mate else x
                      for i, x in enumerate(xs)]
            need = sy.n_baseline + 2 * max(getattr(getattr(d, "config", None), "window", 1) for d in sy.detectors)
            x, _ = IND.stack_padded([np.concatenate([v, np.repeat(v[-1:], max(0, need - v.shape[0]), axis=0)]) for v in xs])
            per = {}
            for d in sy.detectors:
                res = jax.tree.map(np.asarray, _detect_batch(d, x))
                per[d.name] = res
            out = {}
            for i, (u, v) in enumerate(zip(self.units, xs)):
                n = v.shape[0]
                out[u.key] = {name: (r.flags[i, :n], r.valid[i, :n], _first(r.flags[i, :n])) for name, r in per.items()}
                out[u.key]["culprit"] = np.argmax(deviations(v, sy.n_baseline), axis=1)
            self.cache[monitored] = out
        return self.cache[monitored]


@eqx.filter_jit
def _detect_batch(detector: AbstractDetector, x):
    return jax.vmap(detector.detect)(x)


def _first(flags: np.ndarray) -> int:
    return int(np.argmax(flags)) if flags.any() else -1


def _first_after(flags: np.ndarray, t_fh: np.ndarray, t0: float) -> int:
    """The first alarm at or after ``t0`` [FH] (−1 none): a training unit's detection."""
    ok = flags & (t_fh >= t0)
    return int(np.argmax(ok)) if ok.any() else -1


def diagnose(flags: np.ndarray, proba: np.ndarray, modes: Sequence[str], k: int) -> Optional[Diagnosis]:
    """The diagnosis of one unit (module doc, item 4) from its alarms ``(N,)`` and its points' class
    probabilities ``(N, 1 + len(modes))``: causal (the decision at t reads points up to t)."""
    n = flags.shape[0]
    if n < k:
        return None
    held = np.convolve(flags.astype(int), np.ones(k, int), mode="full")[:n] == k  # the last k points alarmed
    mean = np.cumsum(np.concatenate([np.zeros((1, proba.shape[1])), proba]), axis=0)
    for t in np.flatnonzero(held):
        c = int(np.argmax((mean[t + 1] - mean[t + 1 - k]) / k))
        if c > 0:
            start = t
            while start > 0 and flags[start - 1]:
                start -= 1
            return Diagnosis(alarm=int(start), decided=int(t), mode=modes[c - 1])
    return None


def _direction(lives_y: Sequence[np.ndarray]) -> float:
    """+1 or −1: the sign of the training lives' median indicator at their last point (the way the
    indicator moves towards failure)."""
    ends = [y[-1] for y in lives_y if y.size]
    return -1.0 if ends and np.median(ends) < 0 else 1.0


def _life(u: Unit, indicator: str, sign: float, det_flags: np.ndarray, system: PHMSystem) -> Optional[Trajectory]:
    """A training life of a carrier of another aircraft (truth allowed)."""
    s = u.series
    if not math.isfinite(s.truth.t_eol_fh):
        return None
    h = IND.monitored_indicators(s, [indicator], system.n_baseline, correct=system.correct)[:, 0]
    t, y, flight = per_flight(s, h)
    _, size, _ = per_flight(s, s.truth.size_pct[:, s.truth.mode])
    k = _first_after(det_flags, s.t_fh, s.truth.t_onset_fh)
    return Trajectory(unit=s.unit, t_fh=t.astype(float), y=sign * y.astype(float),
                      t_detect_fh=float(s.t_fh[k]) if k >= 0 else float("nan"), t_eol_fh=float(s.truth.t_eol_fh),
                      t_onset_fh=float(s.truth.t_onset_fh), size_pct=size,
                      fail_size_pct=100.0 * registry.mode(CLASSES_NAME[s.truth.mode]).failure_fraction, flight=flight,
                      flights=u.log)


CLASSES_NAME = MODES  # the registered modes, in order (live)


def _stream(u: Unit, indicator: str, sign: float, alarm: int, system: PHMSystem) -> UnitStream:
    """The stream of an evaluated unit: its own measured points, oriented as its training lives."""
    s = blind(u).series
    h = IND.monitored_indicators(s, [indicator], system.n_baseline, correct=system.correct)[:, 0]
    t, y, flight = per_flight(s, h)
    return UnitStream(unit=s.unit, t_fh=t.astype(float), y=sign * y.astype(float), t_detect_fh=float(s.t_fh[alarm]),
                      flight=flight, flights=u.log)


def _train_rows(system: PHMSystem, units: Sequence[Unit], dets: dict) -> tuple[np.ndarray, np.ndarray]:
    """The classifier's training rows of training units (module doc, item 3): ``(x, y)``."""
    xs, ys = [], []
    for u in units:
        s = u.series
        t0 = s.truth.t_onset_fh
        if u.role == "carrier":
            if CLASSES_NAME[u.mode] not in system.modes:
                continue
            k = _first_after(dets[u.key][system.technique][0], s.t_fh, t0)
            if k < 0:
                continue
            keep = np.arange(s.n) >= k
            label = 1 + system.modes.index(CLASSES_NAME[u.mode])
        elif u.role == "healthy":
            keep = np.arange(s.n) >= system.n_baseline
            label = 0
        else:
            keep = (np.arange(s.n) >= system.n_baseline) & (s.t_fh >= t0)
            label = 0
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            continue
        if idx.size > TRAIN_ROWS_PER_UNIT:
            idx = idx[np.round(np.linspace(0, idx.size - 1, TRAIN_ROWS_PER_UNIT)).astype(int)]
        xs.append(classification_rows(s, system.n_baseline, correct=system.correct)[idx])
        ys.append(np.full(idx.size, label))
    return np.concatenate(xs), np.concatenate(ys)


def _fold(system: PHMSystem, units: Sequence[Unit], name: str, evaluated: tuple, training: tuple,
          detections: _Detections, fits: dict, key, fit_key) -> tuple[FoldRecord, list[UnitOutcome]]:
    """One fold (module doc, items 1–5)."""
    train = [u for u in units if u.aircraft in training]
    evals = [u for u in units if u.aircraft in evaluated]
    nb = system.n_baseline
    clock = {"t": time.perf_counter()}
    timings: dict = {}

    def lap(name):
        now = time.perf_counter()
        timings[name] = timings.get(name, 0.0) + now - clock["t"]
        clock["t"] = now

    chosen, tables = {}, {}
    for mode in system.modes:
        m = system.mode_index(mode)
        carriers = [u.series for u in train if u.role == "carrier" and u.mode == m]
        if len(carriers) >= 2:
            tables[mode], chosen[mode] = system.selector.select(carriers, mode, m, nb)
    monitored = tuple(dict.fromkeys(chosen[m] for m in system.modes if m in chosen))
    lap("selection_s")
    dets = detections(monitored)
    lap("detection_s")
    # the direction of each mode's indicator, from the training lives at failure
    directions = {}
    for mode, ind in chosen.items():
        m = system.mode_index(mode)
        ys = [IND.monitored_indicators(u.series, [ind], nb, correct=system.correct)[:, 0]
              for u in train if u.role == "carrier" and u.mode == m]
        directions[mode] = _direction(ys)
    # the classifier, from the training aircraft's rows
    k_cls, k_prog = jax.random.split(key)
    x, y = _train_rows(system, train, dets)
    w = class_weights(y, len(system.classifier.classes))
    fitted = system.classifier.fit(k_cls, x, y, w)
    rec = FoldRecord(name=name, evaluated=evaluated, training=training, chosen=chosen, tables=tables,
                     directions=directions, train_rows={c: int(np.sum(y == i)) for i, c in enumerate(system.classifier.classes)},
                     timings=timings)
    outcomes = []
    for u in evals:
        b = blind(u)
        proba = np.asarray(system.classifier.predict_proba(fitted, classification_rows(b.series, nb, correct=system.correct)))
        lap("classification_s")
        d = {t: v for t, v in dets[u.key].items() if t != "culprit"}
        flags = {t: v[0] for t, v in d.items()}
        out = UnitOutcome(unit=u, fold=name, indicators=dict(chosen), monitored=monitored, flags=flags,
                          valid={t: v[1] for t, v in d.items()}, first={t: v[2] for t, v in d.items()}, proba=proba,
                          diagnosis=diagnose(flags[system.technique], proba, system.modes, system.class_points),
                          culprit=dets[u.key]["culprit"])
        if out.diagnosis is not None:
            _prognose(system, out, train, dets, chosen, directions, fits,
                      jax.random.fold_in(k_prog, _stable_int(u.key)), fit_key, lap)
        outcomes.append(out)
    return rec, outcomes


def _stable_int(x) -> int:
    """A 31-bit integer of ``repr(x)`` that is the same in every process (Python's ``hash`` is not)."""
    return int.from_bytes(hashlib.sha256(repr(x).encode()).digest()[:4], "little") >> 1


def _prognose(system: PHMSystem, out: UnitOutcome, train, dets, chosen, directions, fits: dict, key,
              fit_key, lap=lambda name: None) -> None:
    """Every prognoser of the diagnosed mode on one unit (module doc, item 5)."""
    mode = out.diagnosis.mode
    u = out.unit
    if mode not in chosen:
        for name in system.prognoser_names:
            out.skipped[name] = f"no indicator for {mode}: fewer than 2 training lives"
        return
    m, ind, sign = system.mode_index(mode), chosen[mode], directions[mode]
    lives = [lf for v in train if v.role == "carrier" and v.mode == m
             for lf in [_life(v, ind, sign, dets[v.key][system.technique][0], system)] if lf is not None]
    stream = _stream(u, ind, sign, out.diagnosis.alarm, system)
    t_decided = float(u.series.t_fh[out.diagnosis.decided])
    for j, name in enumerate(system.prognoser_names):
        p = system.prognoser(name, mode)
        if p is None:
            continue
        fk = (name, mode, ind, sign, tuple((lf.unit, lf.t_detect_fh, lf.t_fh.size) for lf in lives))
        try:
            if fk not in fits:
                # one key per (prognoser, mode): a life that trains several folds is fitted alike in each
                fits[fk] = p.fit(jax.random.fold_in(fit_key, _stable_int((name, mode))), lives)
            fc = p.predict(jax.random.fold_in(key, j), fits[fk], stream)
        except ValueError as err:  # one unit's failure is reported, not fatal
            out.skipped[name] = f"{type(err).__name__}: {err}"
            lap(f"prognosis_{name}_s")
            continue
        out.forecasts[name] = fc.rows(fc.times >= t_decided)
        lap(f"prognosis_{name}_s")


def evaluate(system: PHMSystem, units: Sequence[Unit], key, *, holdout: Sequence[int] = (),
             log: Callable[[str], Any] = lambda s: None, store: Optional[FoldStore] = None) -> StudyOutcome:
    """Run ``system`` on the study's ``units`` fold by fold (module doc); ``key`` draws every fold's
    random numbers (the fold of aircraft a: ``fold_in(key, a)``; a unit's prediction: from its fold's
    key and its identity) and the prognosers' fits (one key per prognoser and mode, so that a
    training life is fitted alike in every fold it trains).

    With a ``store`` (`ehsa_jax.phm.fold_store.FoldStore`) each finished fold is written there and a
    fold already there for these units is read back instead of computed: the outcome is the same."""
    units = list(units)
    fit_key = jax.random.fold_in(key, 2**30)
    detections = _Detections(system, units)
    digest = units_digest(units) if store is not None else ""
    fits: dict = {}
    folds, outcomes = [], []
    t0 = time.perf_counter()
    for i, (name, evaluated, training) in enumerate(_folds(units, holdout)):
        t1 = time.perf_counter()
        done = store.load(i, digest, name, evaluated, training, units) if store is not None else None
        if done is None:
            rec, outs = _fold(system, units, name, evaluated, training, detections, fits,
                              jax.random.fold_in(key, int(min(evaluated))), fit_key)
            if store is not None:
                store.save(i, digest, rec, outs)
        else:
            rec, outs = done
        folds.append(rec)
        outcomes.extend(outs)
        log(f"fold {name}: {sorted(rec.chosen.items())}, {len(outs)} units, "
            f"{sum(o.diagnosis is not None for o in outs)} diagnosed "
            + (f"({time.perf_counter() - t1:.0f} s)" if done is None else f"(finished before: read from {store.folder})"))
    stages: dict = {}
    for rec in folds:
        for k, v in rec.timings.items():
            stages[k] = stages.get(k, 0.0) + v
    return StudyOutcome(system=system, units=outcomes, folds=folds,
                        timings=dict(evaluate_s=time.perf_counter() - t0, stages=stages))
