"""ehsa_jax: a differentiable, vectorized fleet simulator and PHM system for EHSA pairs.

The public API, re-exported from the modules that hold it.
"""

from .config import ConfigError as ConfigError
from .config import load_pair as load_pair
from .inputs import PairInputs as PairInputs
from .inputs import constant_inputs as constant_inputs
from .params import ActuatorParams as ActuatorParams
from .params import PairParams as PairParams
from .params import astype as astype
from .params import nominal as nominal
from .sharding import batch_mesh as batch_mesh
from .sharding import shard_batch as shard_batch
from . import simulate as simulate  # the module: ehsa_jax.simulate.simulate, .simulate_batch, .SimResult

from . import degradation as degradation
from . import metrics as metrics
from . import prognosis as prognosis
from .degradation import WindowedRLS as WindowedRLS
from .degradation import symbolic_regression as symbolic_regression
from .metrics import prognostic_metrics as prognostic_metrics
from .metrics import prognostic_metrics_batch as prognostic_metrics_batch
from .prognosis import HazardZone as HazardZone
from .prognosis import SIRParticleFilter as SIRParticleFilter
from .prognosis import predict_rul as predict_rul
from .prognosis import run_filter as run_filter
from .prognosis import run_filter_batch as run_filter_batch
from . import fleet as fleet
from . import scenario as scenario
