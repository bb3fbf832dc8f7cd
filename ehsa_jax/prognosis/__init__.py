"""Prognostics: a batched SIR particle filter over degradation models, long-term prediction and the RUL.

Submodules: :mod:`.noise` (noise families, fast normals), :mod:`.resampling` (unbiased
resamplers), :mod:`.models` (degradation state-space models), :mod:`.particle_filter` (the
init/step kernel, ``run_filter``), :mod:`.rul` (hazard zone, ``predict_rul``), :mod:`.jumps` (jump
statistics of run-to-failure lives). The prognosers built on them, and their evaluation on a fleet,
are the PHM system's (`ehsa_jax.phm`).
"""

from .models import AbstractDegradationModel as AbstractDegradationModel
from .models import ExpressionDegradation as ExpressionDegradation
from .models import exponential_trend as exponential_trend
from .models import linear_trend as linear_trend
from .models import power_trend as power_trend
from .noise import AbstractNoise as AbstractNoise
from .noise import GaussianNoise as GaussianNoise
from .noise import LaplaceNoise as LaplaceNoise
from .noise import StudentTNoise as StudentTNoise
from .noise import default_float as default_float
from .noise import standard_normal as standard_normal
from .particle_filter import FilterOutput as FilterOutput
from .particle_filter import ParticleFilterInfo as ParticleFilterInfo
from .particle_filter import ParticleFilterState as ParticleFilterState
from .particle_filter import SIRParticleFilter as SIRParticleFilter
from .particle_filter import effective_sample_size as effective_sample_size
from .particle_filter import run_filter as run_filter
from .particle_filter import run_filter_batch as run_filter_batch
from .particle_filter import weighted_moments as weighted_moments
from .resampling import get_resampler as get_resampler
from .resampling import multinomial as multinomial
from .resampling import residual as residual
from .resampling import stratified as stratified
from .resampling import systematic as systematic
from .rul import HazardZone as HazardZone
from .rul import RULPrediction as RULPrediction
from .rul import predict_rul as predict_rul
