r"""Run-to-failure lives and the causal stream of a predicted unit: what a prognoser learns from and what it sees.

- `Trajectory`: one faulty actuator's health-indicator series with its truth (end of life, onset,
  sizes): a **training life**, from an aircraft other than the predicted one, where the truth is
  allowed; or, for the scoring alone, the predicted unit's own life.
- `UnitStream`: what the PHM system of the predicted unit has at each prediction time, its own
  points from the start of its series, its detection time and, where a prognoser reads it, the
  log of its flights (air time and on-board usage estimates, `FlightLog`), nothing of its truth.
  A prognoser predicts from the stream only (`ehsa_jax.phm.stages.AbstractPrognoser`).
- The alignment of training lives on a common time axis (`aligned`, `eol_aligned`), the feature
  at failure and the hazard zone (paper §11.4), the measurement-noise estimate.

Times are flight hours [FH]; the feature is in its own unit [f], baseline removed and oriented
to increase with the fault.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional, Sequence

import numpy as np

from ..prognosis.rul import HazardZone

__all__ = ["Trajectory", "FlightLog", "UnitStream", "check_trajectory", "failure_feature", "hazard_zone",
           "reference_time", "aligned", "eol_aligned", "can_train", "noise_std", "stream_of"]


class FlightLog(NamedTuple):
    """The flights of one aircraft, in order (NumPy): ``flight`` ``(F,)`` indices, ``t_fh`` ``(F,)``
    flight hours before each flight [FH], ``air_h`` ``(F,)`` its air time [FH], and ``usage``: name →
    ``(F, ...)`` per-flight on-board usage estimates of the actuator (`ehsa_jax.faults.onboard`,
    the actuator's own columns; the aircraft's where the measure is the aircraft's)."""

    flight: np.ndarray
    t_fh: np.ndarray
    air_h: np.ndarray
    usage: dict

    def until(self, t_fh: float) -> "FlightLog":
        """The flights that started at or before ``t_fh`` [FH] (what has been logged by then)."""
        keep = self.t_fh <= t_fh
        return FlightLog(self.flight[keep], self.t_fh[keep], self.air_h[keep], {k: v[keep] for k, v in self.usage.items()})


class Trajectory(NamedTuple):
    """One faulty actuator's health-indicator series (NumPy, float64).

    - ``unit``: aircraft id.
    - ``t_fh``: ``(N,)`` flight hours of each point, finite and strictly increasing [FH].
    - ``y``: ``(N,)`` health indicator [f], baseline removed, oriented to increase with the fault; finite.
    - ``t_detect_fh``: time of the first detection [FH] (NaN: never detected).
    - ``t_eol_fh``: true end of life (failure) [FH]; training data for the others, and the score.
    - ``t_onset_fh``: true fault onset [FH] (NaN if unknown); used only when the trajectory trains
      the others and was never detected.
    - ``size_pct``: ``(N,)`` true fault size at each point [% of critical], and ``fail_size_pct``
      the size at which failure is declared [% of critical] (optional, truth: read only when the
      trajectory trains the others, by :func:`failure_feature`).
    - ``flight``: ``(N,)`` the flight index of each point, and ``flights`` its aircraft's
      `FlightLog` (optional: for the prognosers that propagate a fault by its law).
    """

    unit: int
    t_fh: np.ndarray
    y: np.ndarray
    t_detect_fh: float
    t_eol_fh: float
    t_onset_fh: float
    size_pct: Optional[np.ndarray] = None
    fail_size_pct: float = float("nan")
    flight: Optional[np.ndarray] = None
    flights: Optional[FlightLog] = None




class UnitStream(NamedTuple):
    """What a prognoser sees of the unit it predicts (NumPy): its points ``t_fh`` / ``y`` ``(N,)``
    [FH, f] from the start of its series (baseline removed, oriented as the training lives), the
    time of its first detection ``t_detect_fh`` [FH], ``flight`` ``(N,)`` and ``flights`` (its
    `FlightLog`, or None), and nothing of its truth. A prediction at the k-th point after
    detection may use the points up to it and the flights up to it only."""

    unit: int
    t_fh: np.ndarray
    y: np.ndarray
    t_detect_fh: float
    flight: Optional[np.ndarray] = None
    flights: Optional[FlightLog] = None


def stream_of(tr: Trajectory) -> UnitStream:
    """The `UnitStream` of a trajectory: its measured part, its truth dropped."""
    return UnitStream(unit=tr.unit, t_fh=tr.t_fh, y=tr.y, t_detect_fh=tr.t_detect_fh, flight=tr.flight, flights=tr.flights)


def check_trajectory(tr: Trajectory, i: int, *, as_training: bool) -> None:
    """ValueError naming the trajectory and the field for bad input."""
    name = f"trajs[{i}] (unit {tr.unit})"
    t = np.asarray(tr.t_fh, float)
    y = np.asarray(tr.y, float)
    if t.ndim != 1 or t.size < 3:
        raise ValueError(f"{name}: t_fh must be a 1-D array of at least 3 points, got shape {t.shape}")
    if y.shape != t.shape:
        raise ValueError(f"{name}: y must have the shape of t_fh {t.shape}, got {y.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise ValueError(f"{name}: t_fh must be finite, got t_fh[{bad[0]}] = {t[bad[0]]}")
    d = np.flatnonzero(np.diff(t) <= 0)
    if d.size:
        j = d[0]
        raise ValueError(f"{name}: t_fh must be strictly increasing, got t_fh[{j}] = {t[j]} followed by t_fh[{j + 1}] = {t[j + 1]}")
    bad = np.flatnonzero(~np.isfinite(y))
    if bad.size:
        raise ValueError(f"{name}: y must be finite, got y[{bad[0]}] = {y[bad[0]]}")
    if tr.size_pct is not None:
        sz = np.asarray(tr.size_pct, float)
        if sz.shape != t.shape or not np.all(np.isfinite(sz)):
            raise ValueError(f"{name}: size_pct must be finite with the shape of t_fh {t.shape}, got {sz.shape}")
    td = float(tr.t_detect_fh)
    if not (math.isnan(td) or math.isfinite(td)):
        raise ValueError(f"{name}: t_detect_fh must be finite or NaN (never detected), got {td}")
    if as_training:
        te = float(tr.t_eol_fh)
        if not math.isfinite(te):
            raise ValueError(f"{name}: t_eol_fh must be finite for a training trajectory, got {te}")
        if te <= t[0]:
            raise ValueError(f"{name}: t_eol_fh must lie after the first point t_fh[0] = {t[0]}, got {te}")
        if math.isnan(td) and not math.isfinite(float(tr.t_onset_fh)):
            raise ValueError(f"{name}: an undetected training trajectory needs a finite t_onset_fh, got {tr.t_onset_fh}")


def failure_feature(tr: Trajectory, window: int = 10, jump_pct: float = 5.0) -> float:
    r"""The feature at failure of one run-to-failure trajectory [f]: the feature at the failure
    size (the paper §11.4), read along the feature-size relation when the trajectory carries its
    true sizes, else at $t_{EoL}$.

    - **Along the size** (a trajectory with ``size_pct`` and ``fail_size_pct``): the
      least-squares parabola of the feature against the true size over the upper half of the
      observed sizes (size ≥ half the largest; at least 6 points), evaluated at the failure
      size. It uses every late point, not only the last few, and reads the feature where the
      definition reads it, at the size: on the paper's seed the three lives of a case then give
      failure features within ±0.8 µm of each other for the backlash (±7 µm read at t_EoL, the
      scatter of 10 points of a 6 µm noise), ±0.05 % for the demagnetization (±0.7 %) and
      ±0.05 % for the crack (±0.14 %).
    - **Along the size, past a jump**: when the last observed size falls short of the failure
      size by more than ``jump_pct`` [% of critical] the fault crossed the criterion in one step
      after its last point (a jet pipe bent by one gust goes from 40 % to past 100 % of critical
      within a flight). Then the least-squares *line* over the faulty points (size > 0): the
      extrapolation is long and the signature of such a fault is linear in its size (the null
      bias in the jet-pipe offset, docs/model.md §3.3).
    - **At t_EoL** (no sizes, or too few points): a least-squares parabola through the
      ``window`` points nearest to $t_{EoL}$, evaluated at $t_{EoL}$. Its standard deviation at
      the window's end is about 0.8 σ_y for 10 points; a line instead would be biased by the
      curvature of a growing fault (by about 1 % of the level, 2 σ_y, on the exponential
      synthetic fleet of tests/test_prognosis_fleet.py). Fewer than 4 points: a line.
    """
    t = np.asarray(tr.t_fh, float)
    y = np.asarray(tr.y, float)
    te = float(tr.t_eol_fh)
    fail = float(tr.fail_size_pct)
    if tr.size_pct is not None and math.isfinite(fail):
        size = np.asarray(tr.size_pct, float)
        faulty = size > 0
        top = float(np.max(size))
        if fail - top > jump_pct:
            if faulty.sum() >= 3 and np.ptp(size[faulty]) > 0:
                b, a = np.polyfit(size[faulty], y[faulty], 1)
                return float(a + b * fail)
        else:
            upper = faulty & (size >= 0.5 * top)
            if upper.sum() >= 6 and np.ptp(size[upper]) > 0:
                return float(np.polyval(np.polyfit(size[upper], y[upper], 2), fail))
    idx = np.sort(np.argsort(np.abs(t - te), kind="stable")[: min(window, t.size)])
    tt, yy = t[idx] - te, y[idx]
    if np.ptp(tt) == 0:
        return float(np.mean(yy))
    coef = np.polyfit(tt, yy, 2 if idx.size >= 4 else 1)
    return float(coef[-1])


def hazard_zone(train: Sequence[Trajectory], *, fail_window: int = 10, quantiles: tuple = (0.25, 0.75),
                min_train: int = 2) -> HazardZone:
    r"""The hazard zone of a fault case from its training trajectories (paper §11.4).

    The paper defines the failure threshold as the 50th percentile of the distribution of the
    feature at the failure size. Here that distribution is the set of features at failure of the
    training trajectories (:func:`failure_feature`: $y_j(t_{EoL,j})$, or along the feature-size
    relation for a failure by a jump), and the zone is
    $[q_{50} - h, q_{50} + h]$ with $h = (q_{hi} - q_{lo}) / 2$ (``quantiles``, the
    quartiles by default): a uniform threshold whose median is the 50th percentile and whose
    width is the unit-to-unit spread of the failure level (a hard threshold when all units fail
    at one level). Quantiles interpolate linearly between the sorted values (NumPy's default).

    **Raises:** ``ValueError`` for fewer than ``min_train`` (and never fewer than 2)
    trajectories or bad trajectories.
    """
    train = list(train)
    need = max(2, min_train)
    if len(train) < need:
        raise ValueError(f"hazard_zone: train must hold at least {need} trajectories, got {len(train)}")
    for i, tr in enumerate(train):
        check_trajectory(tr, i, as_training=True)
    v = np.array([failure_feature(tr, fail_window) for tr in train])
    q50 = float(np.percentile(v, 50.0))
    lo, hi = np.percentile(v, [100.0 * quantiles[0], 100.0 * quantiles[1]])
    h = 0.5 * float(hi - lo)
    return HazardZone(q50 - h, q50 + h)


def reference_time(tr: Trajectory) -> float:
    td = float(tr.t_detect_fh)
    return td if math.isfinite(td) else float(tr.t_onset_fh)


def can_train(tr: Trajectory) -> bool:
    """Whether a trajectory has what a degradation model needs (`ehsa_jax.phm.trend.sr_fronts`): at least 3 points
    between its reference instant and its end of life, not all at one instant."""
    tau, _ = aligned(tr)
    return tau.size >= 3 and float(np.ptp(tau)) > 0


def aligned(tr: Trajectory):
    """(τ, y) of a training trajectory between its reference instant and its end of life."""
    t = np.asarray(tr.t_fh, float)
    y = np.asarray(tr.y, float)
    ref = reference_time(tr)
    keep = (t >= ref) & (t <= float(tr.t_eol_fh))
    return t[keep] - ref, y[keep]


def eol_aligned(train: Sequence[Trajectory]):
    r"""The training trajectories on one end-of-life time axis: $(\tau_j, y_j)$ with
    $\tau = t - t_{EoL,j} + L$ between each reference instant and end of life, and
    $L = \max_j (t_{EoL,j} - t_{ref,j})$ [FH], so every life ends at τ = L and the longest starts at 0."""
    life = np.array([float(tr.t_eol_fh) - reference_time(tr) for tr in train])
    L = float(np.max(life))
    data = []
    for tr, l in zip(train, life):
        tau, y = aligned(tr)
        data.append((tau + (L - l), y))
    return data, L, life


def noise_std(train: Sequence[Trajectory]) -> float:
    r"""Measurement noise [f]: $1.4826\,\mathrm{MAD}(\Delta^2 y) / \sqrt 6$ per trajectory, the median over them.

    Second differences cancel a linear trend and leave $b^2 y\, \Delta t^2$ of an exponential one;
    the MAD ignores the few points where that is not small against the noise.
    """
    s = []
    for tr in train:
        d = np.diff(np.asarray(tr.y, float), 2)
        s.append(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(6.0))
    return float(np.median(s))
