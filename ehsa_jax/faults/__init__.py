"""Physics-of-failure fault models of the EHSA pair (the paper §10.4, §11.4-11.7; docs/model.md §3).

- `FaultMode`, `register_mode`, `modes`, `mode` (`registry`): the fault modes, each declared once
  in its module (law, constants, critical size, dataset column, the paper's figures, prognosis
  hooks); every list of modes in the package is derived from the registry.
- `FaultState`, `T_VARS`: the true fault sizes per actuator and their dataset column names;
  `AbstractFault`: the contract of a fault model (`base`).
- The four built-in modes: `SpringCrack` (`crack`, Paris law and the cracked blade's compliance),
  `MagnetDemagnetization` (`demagnetization`, magnet thermal state and over-temperature loss),
  `JetPipeDistortion` (`jet_pipe`, gust exceedances → offset → null bias), `RodEndWear`
  (`backlash`, Archard wear of the rod-end bearing).
- `usage`: the usage measures of one flight the laws need (rainflow of the spring-moment cycles,
  magnet temperature, gust excess, bearing work).
- `FaultModels`, `sample_fault_models`, `unit_criticals`, `healthy_models`, `grow`, `apply_faults`,
  `fault_status` (`models`); `parse_faults` / `FaultSpec` for the ``[faults]`` table (`config`).
- `fmeca_table`, `format_table`: the paper §8 failure-mode ranking (`fmeca`).
"""

from .backlash import RodEndWear as RodEndWear
from .base import T_VARS as T_VARS
from .base import AbstractFault as AbstractFault
from .base import FaultState as FaultState
from .config import MODES as MODES
from .config import FaultSpec as FaultSpec
from .config import parse_faults as parse_faults
from .crack import SpringCrack as SpringCrack
from .demagnetization import MagnetDemagnetization as MagnetDemagnetization
from .jet_pipe import JetPipeDistortion as JetPipeDistortion
from .models import FaultModels as FaultModels
from .models import apply_faults as apply_faults
from .models import fault_status as fault_status
from .models import grow as grow
from .models import healthy_models as healthy_models
from .models import sample_fault_models as sample_fault_models
from .models import unit_criticals as unit_criticals
from .models import usage_measures as usage_measures
from .registry import FaultMode as FaultMode
from .registry import mode as mode
from .registry import modes as modes
from .registry import register_mode as register_mode
from .registry import unregister_mode as unregister_mode
