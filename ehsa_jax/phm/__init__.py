"""The PHM system: its stages as families with small contracts, and their evaluation out of sample.

- Stages (`ehsa_jax.phm.stages`): `AbstractSelector`, `AbstractDetector`, `AbstractClassifier`,
  `AbstractPrognoser`; the paper's as final classes: `FitnessSelector`, `BandDetector`,
  `ErrorOverlapDetector`, `DistanceOverlapDetector`, `EvidenceMLP`, `PaperChain` (symbolic
  regression, RLS, particle filter); by name in `ehsa_jax.phm.registry`.
- What a prognoser learns from and sees: `Trajectory` (a training life), `UnitStream` (the
  predicted unit's measured points), `RULForecast` (its prediction).
- The study: `study_units` (every actuator's series, role and flight log), `PHMSystem`,
  `evaluate` (nested leave-one-aircraft-out, causal), `score` and `pool` (every unit counted,
  bootstrap intervals), the ``[phm]`` table (`parse_phm`, `build_system`).
- The techniques they use: `ehsa_jax.phm.degradation` (symbolic regression, windowed RLS),
  `ehsa_jax.phm.metrics` (prognostic metrics, docs/metrics.md).
"""

from .classifiers import EvidenceMLP as EvidenceMLP
from .detectors import BandDetector as BandDetector
from .detectors import DistanceOverlapDetector as DistanceOverlapDetector
from .detectors import ErrorOverlapDetector as ErrorOverlapDetector
from .evaluation import PHMSystem as PHMSystem
from .evaluation import StudyOutcome as StudyOutcome
from .evaluation import UnitOutcome as UnitOutcome
from .evaluation import evaluate as evaluate
from .forecast import MetricConfig as MetricConfig
from .forecast import RULForecast as RULForecast
from .forecast import score_forecast as score_forecast
from .lives import FlightLog as FlightLog
from .lives import Trajectory as Trajectory
from .lives import UnitStream as UnitStream
from .paper import PaperChain as PaperChain
from .paper import PrognosisConfig as PrognosisConfig
from .paper import prognose_case as prognose_case
from .registry import DETECTORS as DETECTORS
from .registry import PROGNOSERS as PROGNOSERS
from .registry import register_detector as register_detector
from .registry import register_prognoser as register_prognoser
from .scores import pool as pool
from .scores import score as score
from .selectors import FitnessSelector as FitnessSelector
from .settings import PHMSettings as PHMSettings
from .settings import build_system as build_system
from .settings import parse_phm as parse_phm
from .stages import AbstractClassifier as AbstractClassifier
from .stages import AbstractDetector as AbstractDetector
from .stages import AbstractPrognoser as AbstractPrognoser
from .stages import AbstractSelector as AbstractSelector
from .units import Unit as Unit
from .units import study_units as study_units
