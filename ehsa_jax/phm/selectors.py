r"""Indicator selection (the paper §10.5) as selectors (`ehsa_jax.phm.stages.AbstractSelector`).

- `FitnessSelector`: every candidate's health indicator (`ehsa_jax.diagnostics.indicators.health_indicator`)
  ranked on the training carriers of a mode, run to failure, by the fitness of
  `ehsa_jax.diagnostics.selection.rank_features`: Spearman monotonicity, prognosability,
  trendability and |Spearman ρ| with the true size, equal weights by default; the best is chosen.
  The candidates are those the mode declares (`candidates_of`), every indicator by default.
  The carriers are other aircraft than the one the indicator will monitor, so their truth (size,
  failure) may be read.
- `FixedSelector`: a given indicator per mode (``[phm] features``), no ranking.
"""

from __future__ import annotations

from typing import Sequence

import equinox as eqx

from ..diagnostics import selection as SEL
from ..diagnostics.indicators import CANDIDATES, health_indicator, indicator_unit, stack_padded
from ..faults import registry
from .stages import AbstractSelector

__all__ = ["FitnessSelector", "FixedSelector", "SELECTION_WEIGHTS"]

SELECTION_WEIGHTS: tuple[tuple[str, float], ...] = (
    ("monotonicity_spearman", 1.0), ("prognosability", 1.0), ("trendability", 1.0), ("abs_spearman", 1.0))
"""Fitness weights of the selection (each metric in [0, 1]; `ehsa_jax.diagnostics.selection.fitness`)."""


def candidates_of(mode: str) -> tuple[str, ...] | None:
    """The candidate indicators the registered ``mode`` declares
    (`ehsa_jax.faults.registry.FaultMode.indicators`); None: every candidate (also for a name the
    registry does not know)."""
    try:
        return registry.mode(mode).indicators
    except KeyError:
        return None


class FitnessSelector(AbstractSelector):
    """The paper's selection by fitness on the training carriers (module doc).

    ``weights``: ``((metric, weight), ...)`` (default `SELECTION_WEIGHTS`); ``correct``: the
    indicators corrected for the measured operating condition (default true).
    """

    weights: tuple = eqx.field(static=True, default=SELECTION_WEIGHTS)
    correct: bool = eqx.field(static=True, default=True)

    def select(self, carriers: Sequence, mode: str, mode_index: int, n_baseline: int) -> tuple[list[dict], str]:
        carriers = [s for s in carriers if s.n > n_baseline]
        if len(carriers) < 2:
            raise ValueError(f"FitnessSelector: {mode} needs at least 2 training carriers with more than "
                             f"{n_baseline} points, got {len(carriers)}")
        names = carriers[0].names
        x, valid = stack_padded([health_indicator(s, n_baseline, correct=self.correct)[0] for s in carriers])
        size, _ = stack_padded([s.truth.size_pct[:, mode_index] for s in carriers])
        allowed = candidates_of(mode)
        if allowed is not None and set(allowed) - set(CANDIDATES):
            raise ValueError(f"FitnessSelector: {mode} declares unknown indicator(s) {sorted(set(allowed) - set(CANDIDATES))}; "
                             f"allowed: {', '.join(CANDIDATES)}")
        ranked = {n: x[:, :, j] for j, n in enumerate(names) if allowed is None or n in allowed}
        if not ranked:
            raise ValueError(f"FitnessSelector: none of {mode}'s candidate indicators {allowed} is in the series ({names})")
        rows = SEL.rank_features(ranked, {mode: size}, valid, dict(self.weights))
        for r in rows:
            r["unit"] = indicator_unit(r["feature"])
        return rows, rows[0]["feature"]


class FixedSelector(AbstractSelector):
    """The indicator of each mode given (``features``: ``((mode, indicator), ...)``); modes not
    listed fall back to ``fallback`` (a `FitnessSelector` by default)."""

    features: tuple = eqx.field(static=True, default=())
    fallback: AbstractSelector = FitnessSelector()

    def __check_init__(self):
        bad = [f for _, f in self.features if f not in CANDIDATES]
        if bad:
            raise ValueError(f"FixedSelector: unknown indicator(s) {bad}; allowed: {', '.join(CANDIDATES)}")

    def select(self, carriers: Sequence, mode: str, mode_index: int, n_baseline: int) -> tuple[list[dict], str]:
        fixed = dict(self.features)
        if mode in fixed:
            return [dict(fault=mode, feature=fixed[mode], rank=1, unit=indicator_unit(fixed[mode]), fixed=True)], fixed[mode]
        return self.fallback.select(carriers, mode, mode_index, n_baseline)
