r"""The paper's three detection techniques (§9.1) as three detectors (`ehsa_jax.phm.stages.AbstractDetector`).

Each is fitted on the unit's own baseline (its first ``n_baseline`` points) and scores every later
point with the statistics of `ehsa_jax.diagnostics.detection` (the equations are there):

- `BandDetector` (``"band"``): the normal band of each indicator, jointly covering ``confidence``
  of the baseline distribution (Šidák); a point exceeds when any indicator leaves its band; an alarm
  after ``band_persistence`` (m of the last n points exceed; (5, 5) by default).
- `ErrorOverlapDetector` (``"error_overlap"``): the overlap of the last ``window`` errors with the
  baseline's, per indicator; a point exceeds when the smallest overlap is below
  ``overlap_threshold``.
- `DistanceOverlapDetector` (``"distance_overlap"``): the same on the standardised distance from
  the baseline centroid.

Their settings are one `ehsa_jax.diagnostics.detection.DetectionConfig` (static).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..diagnostics import detection as DET
from .stages import AbstractDetector

__all__ = ["BandDetector", "ErrorOverlapDetector", "DistanceOverlapDetector", "PAPER_DETECTORS"]


class _AbstractPaperDetector(AbstractDetector):
    config: eqx.AbstractVar[DET.DetectionConfig]

    @property
    def n_baseline(self) -> int:
        return self.config.n_baseline

    def fit(self, baseline: Float[Array, "n F"]) -> DET.Baseline:
        return DET.fit_baseline(baseline, self.config)


class BandDetector(_AbstractPaperDetector):
    """Technique 1, the joint normal band (module doc)."""

    config: DET.DetectionConfig = DET.DetectionConfig()
    name: ClassVar[str] = "band"

    @property
    def persistence(self) -> tuple[int, int]:
        return self.config.band_persistence

    def exceed(self, state: DET.Baseline, x):
        score = DET.band_scores(state, x)
        valid = jnp.arange(x.shape[0]) >= self.config.n_baseline
        return score, score > 1.0, valid


class ErrorOverlapDetector(_AbstractPaperDetector):
    """Technique 2, the overlap of the recent errors with the baseline's (module doc)."""

    config: DET.DetectionConfig = DET.DetectionConfig()
    name: ClassVar[str] = "error_overlap"

    @property
    def persistence(self) -> tuple[int, int]:
        return self.config.overlap_persistence

    def exceed(self, state: DET.Baseline, x):
        score = DET.error_overlaps(state, x, self.config)
        valid = jnp.arange(x.shape[0]) >= self.config.n_baseline + self.config.window - 1
        return score, score < self.config.overlap_threshold, valid


class DistanceOverlapDetector(_AbstractPaperDetector):
    """Technique 3, the overlap of the recent distances from the baseline centroid (module doc)."""

    config: DET.DetectionConfig = DET.DetectionConfig()
    name: ClassVar[str] = "distance_overlap"

    @property
    def persistence(self) -> tuple[int, int]:
        return self.config.overlap_persistence

    def exceed(self, state: DET.Baseline, x):
        score = DET.distance_overlaps(state, x, self.config)
        valid = jnp.arange(x.shape[0]) >= self.config.n_baseline + self.config.window - 1
        return score, score < self.config.overlap_threshold, valid


PAPER_DETECTORS: tuple[type[AbstractDetector], ...] = (BandDetector, ErrorOverlapDetector, DistanceOverlapDetector)
"""The paper's techniques, in the order of `ehsa_jax.diagnostics.detection.TECHNIQUES`."""
