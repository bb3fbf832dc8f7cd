r"""Fault classification (the paper §9.1) as a classifier (`ehsa_jax.phm.stages.AbstractClassifier`), and its rows.

- `EvidenceMLP`: the Bayesian-regularised MLP of `ehsa_jax.diagnostics.classifier` (MacKay's
  evidence framework), over the classes ``("healthy",) + modes``: a deployed classifier also
  sees healthy actuators, and an alarm on one should be called healthy.
- `classification_rows`: a row per point, the differences between the actual and the nominal
  (baseline) indicators, every candidate's health indicator standardised by its own baseline
  spread (`ehsa_jax.diagnostics.indicators.health_indicator`): measured data only.
- `class_weights`: row weights that give every class present the same total weight, so the many
  healthy points do not drown the few of each fault.
"""

from __future__ import annotations

from typing import Any, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..diagnostics import classifier as CL
from ..prognosis.noise import default_float
from ..diagnostics.indicators import ActuatorSeries, health_indicator
from .stages import AbstractClassifier

__all__ = ["EvidenceMLP", "classification_rows", "class_weights", "HEALTHY"]

HEALTHY = "healthy"

PAD_ROWS = 2048
"""Training rows are padded to a multiple of this (`EvidenceMLP.fit`)."""


class EvidenceMLP(AbstractClassifier):
    """The evidence-framework MLP (module doc): ``modes`` the fault classes after ``"healthy"``,
    ``config`` its `ehsa_jax.diagnostics.classifier.TrainConfig`."""

    modes: tuple = eqx.field(static=True, default=())
    config: CL.TrainConfig = CL.TrainConfig()

    @property
    def classes(self) -> tuple[str, ...]:
        return (HEALTHY, *self.modes)

    def fit(self, key, x, y, weights) -> CL.FaultClassifier:
        """The MLP fitted on the rows; they are padded with zero-weight rows to a multiple of
        `PAD_ROWS` (the same fit: a zero weight removes a row from the shift, the scale, the
        data error and its Hessian), so that training sets of about one size compile once."""
        dtype = default_float()
        x, y, w = np.asarray(x, dtype), np.asarray(y), np.asarray(weights, dtype)
        pad = -x.shape[0] % PAD_ROWS
        x = np.concatenate([x, np.zeros((pad, x.shape[1]), dtype)])
        y = np.concatenate([y, np.zeros(pad, y.dtype)])
        w = np.concatenate([w, np.zeros(pad, dtype)])
        model, _ = CL.fit(key, jnp.asarray(x), jnp.asarray(y), len(self.classes), weights=jnp.asarray(w),
                          config=self.config)
        return model

    def predict_proba(self, fitted: Any, x):
        return CL.predict_proba(fitted, jnp.asarray(x))


def classification_rows(s: ActuatorSeries, n_baseline: int, *, correct: bool = True) -> np.ndarray:
    """The classifier's rows of every point of one actuator, ``(N, F)`` [-] (module doc)."""
    hi, scale = health_indicator(s, n_baseline, correct=correct)
    return hi / np.where(scale > 0, scale, 1.0)


def class_weights(y: np.ndarray, n_classes: int) -> np.ndarray:
    """Row weights ``(N,)``: each class present gets total weight N / (number of classes present)."""
    y = np.asarray(y)
    counts = np.bincount(y, minlength=n_classes).astype(float)
    present = counts > 0
    w = np.zeros(n_classes)
    w[present] = y.size / (present.sum() * counts[present])
    return w[y]


def decide(proba: np.ndarray) -> int:
    """The class decided from the probabilities of a unit's first points after its alarm ``(K, C)``:
    the largest mean probability."""
    return int(np.argmax(np.mean(np.asarray(proba), axis=0)))
