r"""Isolation within a pair: an alarm on an indicator measured between the two rods belongs to one actuator.

The LVDT-difference indicators (`ehsa_jax.diagnostics.indicators.PAIR`) are read between the two
actuators that drive one surface: y_own − y_other. A play at one actuator's rod end (docs/model.md
§3.4) therefore moves them on *both* actuators of the pair, most on the worn one, whose own check
drives the surface through the play, and less on its healthy partner, whose check drives the
surface through its own tight rod end while the worn one follows through its play. Left alone, the
partner alarms too, and a maintainer would remove a healthy actuator.

`attribute` gives each pair indicator's deviation to one actuator before detection: at a record
(the same flight and check) where the partner's deviation on a pair indicator, in the partner's
baseline standard deviations, exceeds the unit's own on it, the unit's value is read as its
baseline mean: the rise belongs to the partner. Everything else is left as it is: the baseline
points, the actuator's own indicators (current, spool, ΔP, its own rod), and the records the partner
has no point for. Only the pair's measured points at the same record are read (both are on board at
that instant): the rule is causal, and it has no setting to tune. Every detector then sees the
attributed indicators, so an alarm of the partner's rise is not raised, rather than raised and
cleared.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["attribute", "deviations", "partners"]


def deviations(x: np.ndarray, n_baseline: int) -> np.ndarray:
    """|x − baseline mean| in baseline standard deviations, per point and indicator ``(N, F)``: how far
    each monitored indicator ``x`` ``(N, F)`` is from the unit's own first ``n_baseline`` points."""
    b = x[:n_baseline]
    sd = b.std(axis=0, ddof=1)
    return np.abs(x - b.mean(axis=0)) / np.where(sd > 0, sd, 1.0)


def partners(keys: Sequence[tuple[str, int, int]]) -> dict[int, int]:
    """``{i: j}``: for each unit ``keys[i]`` = ``(campaign, aircraft, actuator)``, the index of the
    other actuator of its aircraft in the same campaign (absent when that unit is not there)."""
    where = {k: i for i, k in enumerate(keys)}
    return {i: where[(c, a, 3 - act)] for i, (c, a, act) in enumerate(keys) if (c, a, 3 - act) in where}


def _records(flight: np.ndarray) -> list[tuple[int, int]]:
    """Each point's record: ``(flight, its rank among the flight's points)``."""
    seen: dict[int, int] = {}
    out = []
    for f in np.asarray(flight).astype(int):
        out.append((int(f), seen.get(int(f), 0)))
        seen[int(f)] = seen.get(int(f), 0) + 1
    return out


def attribute(x: np.ndarray, flight: np.ndarray, partner: np.ndarray, partner_flight: np.ndarray,
              pair: np.ndarray, n_baseline: int) -> np.ndarray:
    """One unit's monitored indicators with the pair indicators' deviations attributed (module doc).

    ``x`` ``(N, F)`` and ``partner`` ``(M, F)``: the unit's and its partner's monitored indicators
    [their units]; ``flight`` ``(N,)``, ``partner_flight`` ``(M,)``: their points' flights;
    ``pair`` ``(F,)`` bool: which columns are pair indicators; ``n_baseline``: the baseline points
    of both (left unchanged).

    **Returns:** ``(N, F)``, ``x`` with the points the partner's deviation exceeds set to the unit's
    baseline mean, column by column.
    """
    pair = np.asarray(pair, bool)
    if not pair.any():
        return x
    own, other = deviations(x, n_baseline), deviations(partner, n_baseline)
    at = {r: j for j, r in enumerate(_records(partner_flight))}
    mean = x[:n_baseline].mean(axis=0)
    out = np.array(x, float, copy=True)
    for i, r in enumerate(_records(flight)):
        if i < n_baseline or r not in at:
            continue
        give = pair & (other[at[r]] > own[i])
        out[i, give] = mean[give]
    return out
