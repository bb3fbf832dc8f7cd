"""The fleet campaigns: sample the fleet, fly it healthy and to failure, write the datasets.

::

    cfg, nominal = fleet.load_campaign("configs/paper.toml")
    res = fleet.run_campaign(cfg, nominal, "out/fleet_paper")      # dataset.h5 + checkpoints/
    res = fleet.run_campaign(cfg, nominal, "out/fleet_paper", resume=True)
    res.faults["backlash"].dataset                                  # out/fleet_paper/faults/backlash/

- `sample_fleet(key, nominal, spreads, n)`: per-aircraft parameters inside tolerance bands.
- `FleetState`, `FaultState`, `UsageState`: what is carried from flight to flight (with the
  per-aircraft ``active`` mask of the run-to-failure campaigns); `FaultLaws` / `fault_laws`: the
  fault models the campaign calls (`ehsa_jax.faults`, or `HEALTHY_LAWS` without them).
- `run_campaign`: the healthy and the run-to-failure campaigns, checkpoints, resume (``campaign``
  module doc); `campaign_init` / `campaign_step`: the same loop, chunk by chunk, for a caller's own
  driver; `chunk_function` / `run_chunk`: the two-phase chunk step (``chunk``), `fly_usage` /
  `usage_function` its usage/fault phase alone; the reduced schedule (``schedule``).
- `build_dataset`: the N-CMAPSS dataset, one row per record × actuator (``dataset`` module doc).
- `full_flight_moments`: a whole flight at full fidelity in chunks, features streamed.

**Default K = 8 windows of 10 s (2 climb, 4 cruise, 2 descent).** Each phase gets windows in
proportion to its share of the paper's flight and of its variety (climb and descent are short
but have the large commands, the load ramps and the temperature transients); 8 × 10 s = 80 s of
full-fidelity data per flight, less than the 140 s of the 4 pre-flight configurations, so the
windows cost about a third of the campaign's simulation. Each 10 s window holds ≈ 2.5 random
commands in cruise (6 in climb/descent) and many periods of the servo loop (30 1/s), enough for
moments of current, spool and pressure. ``experiments/windowed_vs_full.py`` measures how far the
window features are from those of the whole flight simulated at full fidelity.
"""

from .campaign import CampaignResult as CampaignResult
from .campaign import campaign_init as campaign_init
from .campaign import campaign_step as campaign_step
from .campaign import flown_aircraft as flown_aircraft
from .campaign import run_campaign as run_campaign
from .chunk import chunk_function as chunk_function
from .chunk import fly_usage as fly_usage
from .chunk import run_chunk as run_chunk
from .chunk import usage_function as usage_function
from .flight import flight_scenario as flight_scenario
from .flight import plan_flight as plan_flight
from .laws import HEALTHY_LAWS as HEALTHY_LAWS
from .laws import FaultLaws as FaultLaws
from .laws import fault_laws as fault_laws
from .laws import fault_models as fault_models
from .config import CampaignConfig as CampaignConfig
from .config import FaultCampaign as FaultCampaign
from .config import load_campaign as load_campaign
from .config import parse_campaign as parse_campaign
from .dataset import build_dataset as build_dataset
from .dataset import flight_class as flight_class
from .dataset import true_rul as true_rul
from .sampling import bands as bands
from .sampling import sample_fleet as sample_fleet
from .sampling import sample_pair as sample_pair
from .state import FaultState as FaultState
from .state import FleetState as FleetState
from .state import UsageState as UsageState
from .state import apply_faults as apply_faults
from .state import init_state as init_state
from .state import initial as initial
from .full_flight import full_flight_moments as full_flight_moments
from .full_flight import pool_phases as pool_phases
