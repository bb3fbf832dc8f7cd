r"""The stages of the PHM system as families with small contracts (the equinox abstract/final pattern).

A stage is an `eqx.Module` whose fields are its settings (static) and whose methods are pure
functions of data; every concrete stage is final. The evaluation (`ehsa_jax.phm.evaluation`)
calls them fold by fold, so what a stage learns it learns from the training aircraft it is given,
and what it produces for a unit depends on that unit's measured data only, causally.

- `AbstractSelector`: from the training carriers of a fault mode (truth allowed: they are other
  aircraft), the indicator that monitors it.
- `AbstractDetector`: fitted on a unit's own baseline (its first ``n_baseline`` points), a score
  per point, raw exceedances, and alarms after a persistence rule; written for one series of
  ``(T, F)`` indicators and vmapped over units by the caller. `detect` is the contract's one
  concrete method: fit on the baseline, raw flags, persistence, first alarm.
- `AbstractClassifier`: fitted on labelled rows of training aircraft (``y`` an index into
  ``classes``, weights per row), class probabilities of new rows.
- `AbstractPrognoser`: fitted on the training lives of a fault case (`ehsa_jax.phm.lives.Trajectory`,
  truth allowed), the RUL distribution of a unit at each of its points from its detection on,
  from its `ehsa_jax.phm.lives.UnitStream` alone (`ehsa_jax.phm.forecast.RULForecast`).

A new stage is one class in one file and one line in `ehsa_jax.phm.registry` (or a call of its
``register`` function from outside the package); docs/design.md, "The PHM system", says how.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar, NamedTuple, Sequence

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..diagnostics import detection as DET
from .forecast import RULForecast
from .lives import Trajectory, UnitStream

__all__ = ["AbstractSelector", "AbstractDetector", "AbstractClassifier", "AbstractPrognoser", "DetectorOutput"]


class AbstractSelector(eqx.Module):
    """Chooses the indicator of a fault mode from training carriers (module doc)."""

    @abc.abstractmethod
    def select(self, carriers: Sequence, mode: str, mode_index: int, n_baseline: int) -> tuple[list[dict], str]:
        """``(table, chosen)``: one row per candidate (its scores, ``rank`` 1 = best) and the chosen
        candidate's name, from ``carriers`` (`ehsa_jax.diagnostics.indicators.ActuatorSeries` of
        training aircraft that carry ``mode``, run to failure; their truth may be read)."""


class DetectorOutput(NamedTuple):
    """Detection on one series (a leading batch axis when vmapped): ``flags`` ``(T,)`` alarms after
    persistence, ``raw`` ``(T,)`` exceedances, ``score`` ``(T,)`` (NaN where not monitored),
    ``valid`` ``(T,)`` the monitored points, ``first`` the first alarm (−1 none)."""

    flags: Bool[Array, " T"]
    raw: Bool[Array, " T"]
    score: Float[Array, " T"]
    valid: Bool[Array, " T"]
    first: Int[Array, ""]


class AbstractDetector(eqx.Module):
    """A fault detector on one unit's indicator series (module doc).

    Concrete detectors declare ``name``, ``n_baseline`` (the baseline's points), ``persistence``
    ``(m, n)`` (an alarm when m of the last n points exceed) and implement `fit` (the baseline's
    statistics, a pytree) and `exceed` (score and raw exceedance of every point).
    """

    name: ClassVar[str]

    @property
    @abc.abstractmethod
    def n_baseline(self) -> int:
        """Points of the baseline [-]."""

    @property
    @abc.abstractmethod
    def persistence(self) -> tuple[int, int]:
        """``(m, n)``: an alarm where m of the last n monitored points exceed."""

    @abc.abstractmethod
    def fit(self, baseline: Float[Array, "n F"]) -> Any:
        """The baseline's statistics from its ``(n_baseline, F)`` points."""

    @abc.abstractmethod
    def exceed(self, state: Any, x: Float[Array, "T F"]) -> tuple[Float[Array, " T"], Bool[Array, " T"], Bool[Array, " T"]]:
        """``(score, raw, valid)`` of every point of the series ``x`` against the fitted ``state``:
        ``valid`` marks the points monitored (never a baseline point, and causal: point t's score
        depends on points up to t only)."""

    def detect(self, x: Float[Array, "T F"]) -> DetectorOutput:
        """Fit on the first ``n_baseline`` points, score every point, alarm after the persistence rule."""
        x = jnp.asarray(x)
        if x.ndim != 2 or x.shape[0] <= self.n_baseline:
            raise ValueError(f"{type(self).__name__}.detect: x must be (T, F) with T > n_baseline = "
                             f"{self.n_baseline}, got shape {x.shape}")
        state = self.fit(x[: self.n_baseline])
        score, raw, valid = self.exceed(state, x)
        raw = raw & valid
        m, n = self.persistence
        flags = DET.persistence(raw, m, n) & valid
        return DetectorOutput(flags=flags, raw=raw, score=jnp.where(valid, score, jnp.nan), valid=valid,
                              first=DET.first_detection(flags))


class AbstractClassifier(eqx.Module):
    """A fault classifier over rows of indicator differences (module doc)."""

    @property
    @abc.abstractmethod
    def classes(self) -> tuple[str, ...]:
        """The class names, in the order of the indices ``y``."""

    @abc.abstractmethod
    def fit(self, key: PRNGKeyArray, x: Float[Array, "N F"], y: Int[Array, " N"], weights: Float[Array, " N"]) -> Any:
        """The fitted model from rows ``x`` labelled ``y`` (indices into ``classes``), row ``weights``."""

    @abc.abstractmethod
    def predict_proba(self, fitted: Any, x: Float[Array, "N F"]) -> Float[Array, "N K"]:
        """Class probabilities of rows ``x``."""


class AbstractPrognoser(eqx.Module):
    """A prognoser of one fault case (module doc): fit on training lives, predict a unit's RUL."""

    name: ClassVar[str]

    @abc.abstractmethod
    def fit(self, key: PRNGKeyArray, lives: Sequence[Trajectory]) -> Any:
        """What the prognoser learns from the training lives (other aircraft; truth allowed)."""

    @abc.abstractmethod
    def predict(self, key: PRNGKeyArray, fitted: Any, stream: UnitStream) -> RULForecast:
        """The RUL distribution at each point of ``stream`` from its detection on; the row of a
        point may use the stream up to that point only."""
