"""The ``[phm]`` table of a campaign file: the PHM system's settings, validated, and the system built from them.

Every key is optional (defaults in `PHMSettings`); errors are `ehsa_jax.config.ConfigError`
naming the key, the value and what is allowed. `build_system` turns the settings into a
`ehsa_jax.phm.evaluation.PHMSystem` for the fault modes of a study. docs/design.md, "The PHM
system", says on what each default was chosen.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ..errors import ConfigError
from ..diagnostics import classifier as CL
from ..diagnostics import detection as DET
from ..diagnostics.indicators import CANDIDATES
from ..faults.config import MODES
from .classifiers import EvidenceMLP
from .evaluation import PHMSystem
from .forecast import MetricConfig
from .paper import PrognosisConfig
from .registry import DETECTORS, PROGNOSERS
from .selectors import FitnessSelector, FixedSelector

__all__ = ["PHMSettings", "parse_phm", "build_system", "EVALUATIONS"]

EVALUATIONS = ("loao", "holdout_test")
"""``loao``: every aircraft evaluated in its own fold, trained on all others; ``holdout_test``: the
dataset's test aircraft train no fold and are evaluated in one fold trained on the others."""


@dataclasses.dataclass(frozen=True)
class PHMSettings:
    """The ``[phm]`` table (all optional).

    - ``n_baseline``: baseline points per actuator [-] (the paper: 100); default
      min(100, 2 × ``faults.onset_min_flight``): two check points per flight, and no fault starts
      before that flight, so the baseline is healthy by the campaign's design.
    - ``window``: points of the overlap techniques' recent window; default min(20, ``n_baseline`` / 2).
    - ``confidence`` (0.95), ``joint`` (true: the band covers ``confidence`` of the monitored
      indicators together), ``overlap_threshold`` (0.10), ``band_persistence`` ([5, 5]):
      `ehsa_jax.diagnostics.detection.DetectionConfig`.
    - ``detectors``: the detectors run and scored (default the paper's three, `ehsa_jax.phm.registry`);
      ``technique``: the one whose alarms drive the diagnosis (default ``band``).
    - ``correct``: condition correction of the indicators (default true).
    - ``isolate_pairs``: a rise of a pair indicator (the LVDT difference) is given to the actuator of
      the pair that deviates more before detection (`ehsa_jax.phm.isolation`; default true).
    - ``classifier_width`` (10), ``classifier_depth`` (1): the MLP; ``class_points`` (4): the
      alarmed points a diagnosis decides on.
    - ``features``: ``{mode: indicator}`` to fix a mode's indicator instead of selecting it.
    - ``prognosers``: the prognosers run and scored (default ``["paper", "physics"]``); ``prognosis``:
      ``{mode: {setting: value}}``, the paper chain's `ehsa_jax.phm.paper.PrognosisConfig` settings
      of a fault case where they differ from its defaults (e.g. ``[phm.prognosis.crack]``
      ``alignment = "end_of_life"``); a prognoser with a ``settings_key`` reads ``[phm.<key>.<mode>]``.
    - ``metrics``: `ehsa_jax.phm.forecast.MetricConfig` settings (``[phm.metrics]``).
    - ``evaluation``: one of `EVALUATIONS` (default ``loao``).
    """

    n_baseline: int | None = None
    confidence: float = 0.95
    joint: bool = True
    window: int | None = None
    overlap_threshold: float = 0.10
    band_persistence: tuple[int, int] = (5, 5)
    detectors: tuple[str, ...] = tuple(DET.TECHNIQUES)
    technique: str = "band"
    correct: bool = True
    isolate_pairs: bool = True
    classifier_width: int = 10
    classifier_depth: int = 1
    class_points: int = 4
    features: tuple[tuple[str, str], ...] = ()
    prognosers: tuple[str, ...] = ("paper", "physics")
    prognosis: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()
    tables: tuple[tuple[str, tuple], ...] = ()  # other prognosers' [phm.<key>] tables, parsed like prognosis
    metrics: tuple[tuple[str, Any], ...] = ()
    evaluation: str = "loao"

    def prognosis_of(self, mode: str, key: str = "prognosis") -> dict:
        """A prognoser's settings of one fault case (empty: its defaults)."""
        table = self.prognosis if key == "prognosis" else dict(self.tables).get(key, ())
        return {k: v for k, v in dict(table).get(mode, ())}

    def metric_config(self) -> MetricConfig:
        return MetricConfig(**dict(self.metrics))


_FIELDS = {f.name for f in dataclasses.fields(PHMSettings)} - {"tables"}


def _settings_keys() -> dict[str, type]:
    """``{table key: prognoser class}`` of the prognosers that read a ``[phm.<key>]`` table."""
    return {getattr(c, "settings_key", "prognosis"): c for c in PROGNOSERS.values()}


def _per_mode(key: str, table, check) -> tuple:
    """A ``{mode: {setting: value}}`` table, each mode's settings checked by ``check(**kw)``."""
    if not isinstance(table, dict) or any(k not in MODES or not isinstance(v, dict) for k, v in table.items()):
        raise ConfigError(f"phm.{key} must map fault modes {list(MODES)} to tables of settings, got {table!r}")
    out = []
    for mode, settings in sorted(table.items()):
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()}
        try:
            check(mode, kw)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"phm.{key}.{mode}: {err}") from None
        out.append((mode, tuple(sorted(kw.items()))))
    return tuple(out)


def _check_paper(mode, kw):
    allowed = {f.name for f in dataclasses.fields(PrognosisConfig)}
    unknown = sorted(set(kw) - allowed)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    PrognosisConfig(**kw)


def parse_phm(table: dict | None) -> PHMSettings:
    """`PHMSettings` from a ``[phm]`` table; errors name the key, the value and what is allowed."""
    table = dict(table or {})
    others = {k: c for k, c in _settings_keys().items() if k != "prognosis"}
    unknown = sorted(set(table) - _FIELDS - set(others))
    if unknown:
        raise ConfigError(f"phm: unknown key(s) {unknown}; allowed: {sorted(_FIELDS | set(others))}")
    for k in ("band_persistence", "detectors", "prognosers"):
        if k in table:
            if not isinstance(table[k], list):
                raise ConfigError(f"phm.{k} = {table[k]!r}; allowed: a list")
            table[k] = tuple(table[k])
    if "features" in table:
        f = table["features"]
        if not isinstance(f, dict) or any(k not in MODES for k in f) or any(v not in CANDIDATES for v in f.values()):
            raise ConfigError(f"phm.features must map fault modes {list(MODES)} to indicators among "
                              f"{list(CANDIDATES)}, got {f!r}")
        table["features"] = tuple(sorted(f.items()))
    if "prognosis" in table:
        table["prognosis"] = _per_mode("prognosis", table["prognosis"], _check_paper)
    tables = []
    for key, cls in others.items():
        if key in table:
            tables.append((key, _per_mode(key, table.pop(key), lambda mode, kw, c=cls: c.from_settings(mode, kw, None))))
    table["tables"] = tuple(tables)
    if "metrics" in table:
        m = table["metrics"]
        if not isinstance(m, dict):
            raise ConfigError(f"phm.metrics must be a table of MetricConfig settings, got {m!r}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in m.items()}
        allowed = {f.name for f in dataclasses.fields(MetricConfig)}
        if set(kw) - allowed:
            raise ConfigError(f"phm.metrics: unknown key(s) {sorted(set(kw) - allowed)}; allowed: {sorted(allowed)}")
        try:
            MetricConfig(**kw)
        except ValueError as err:
            raise ConfigError(f"phm.metrics: {err}") from None
        table["metrics"] = tuple(sorted(kw.items()))
    s = PHMSettings(**table)
    for name in ("joint", "correct", "isolate_pairs"):
        if not isinstance(getattr(s, name), bool):
            raise ConfigError(f"phm.{name} = {getattr(s, name)!r}; allowed: true or false")
    bad = [d for d in s.detectors if d not in DETECTORS]
    if bad or not s.detectors:
        raise ConfigError(f"phm.detectors = {list(s.detectors)!r}; allowed: a non-empty list of {', '.join(DETECTORS)}")
    if s.technique not in s.detectors:
        raise ConfigError(f"phm.technique = {s.technique!r}; allowed: one of phm.detectors ({', '.join(s.detectors)})")
    bad = [p for p in s.prognosers if p not in PROGNOSERS]
    if bad:
        raise ConfigError(f"phm.prognosers = {list(s.prognosers)!r}; allowed: a list of {', '.join(PROGNOSERS)}")
    if s.n_baseline is not None and (not isinstance(s.n_baseline, int) or s.n_baseline < 10):
        raise ConfigError(f"phm.n_baseline = {s.n_baseline!r}; allowed: an integer >= 10")
    if s.window is not None and (not isinstance(s.window, int) or s.window < 2):
        raise ConfigError(f"phm.window = {s.window!r}; allowed: an integer >= 2")
    if not isinstance(s.class_points, int) or s.class_points < 1:
        raise ConfigError(f"phm.class_points = {s.class_points!r}; allowed: an integer >= 1")
    if s.evaluation not in EVALUATIONS:
        raise ConfigError(f"phm.evaluation = {s.evaluation!r}; allowed: {', '.join(EVALUATIONS)}")
    try:
        DET.DetectionConfig(n_baseline=s.n_baseline or 100, confidence=s.confidence, joint=s.joint,
                            window=s.window or 20, overlap_threshold=s.overlap_threshold,
                            band_persistence=s.band_persistence)
        CL.TrainConfig(width=s.classifier_width, depth=s.classifier_depth)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"phm: {err}") from None
    return s


def n_baseline_of(cfg, phm: PHMSettings) -> int:
    """The baseline points per actuator: ``phm.n_baseline``, else min(100, 2 × the earliest onset flight)."""
    if phm.n_baseline is not None:
        return phm.n_baseline
    onset = min((fc.spec.mode(m).onset_min for fc in cfg.faults for m in fc.modes), default=50)
    return int(max(10, min(100, 2 * onset)))


def build_system(phm: PHMSettings, modes: tuple[str, ...], n_baseline: int,
                 constants: dict | None = None) -> PHMSystem:
    """The `PHMSystem` of the settings for a study of the fault ``modes`` (in `ehsa_jax.faults.MODES`
    order); ``constants``: ``{mode: the campaign's law constants}`` for the prognosers that propagate
    a law (the modes' defaults where missing)."""
    window = phm.window if phm.window is not None else int(min(20, n_baseline // 2))
    dcfg = DET.DetectionConfig(n_baseline=n_baseline, confidence=phm.confidence, joint=phm.joint, window=window,
                               overlap_threshold=phm.overlap_threshold, band_persistence=phm.band_persistence)
    selector = FitnessSelector(correct=phm.correct)
    if phm.features:
        selector = FixedSelector(features=phm.features, fallback=selector)
    prognosers = []
    for name in phm.prognosers:
        cls = PROGNOSERS[name]
        key = getattr(cls, "settings_key", "prognosis")
        make = getattr(cls, "from_settings", None)
        per = tuple((m, make(m, phm.prognosis_of(m, key), (constants or {}).get(m)) if make else cls(**phm.prognosis_of(m, key)))
                    for m in modes)
        prognosers.append((name, per))
    return PHMSystem(modes=tuple(modes), n_baseline=n_baseline, selector=selector,
                     detectors=tuple(DETECTORS[d](dcfg) for d in phm.detectors), technique=phm.technique,
                     classifier=EvidenceMLP(modes=tuple(modes), config=CL.TrainConfig(width=phm.classifier_width,
                                                                                      depth=phm.classifier_depth)),
                     prognosers=tuple(prognosers), correct=phm.correct, class_points=phm.class_points,
                     isolate_pairs=phm.isolate_pairs)
