"""Operational scenario of the EHSA pair: flights, usage track, windows, pre-flight check.

Pure JAX functions of ``(key, settings)`` written for one flight of one aircraft; batch with
`jax.vmap` over keys (aircraft) and `jax.lax.scan` over flights. `ScenarioSettings` is static
(hashable, close over it or pass it as a static argument). One flight of the campaign::

    settings = scenario.from_dict(config["scenario"], "scenario")

    def flight_inputs(key, flight_index):
        k_flight, k_windows, k_check = jax.random.split(key, 3)
        flight = scenario.sample_flight(k_flight, settings)          # plan + usage track (N = settings.n_usage)
        windows = scenario.window_inputs(k_windows, flight, settings, flight_index)  # PairInputs (K, T)
        check = scenario.preflight_inputs(k_check, settings)          # PairInputs (4, T_check)
        return flight, windows, check, scenario.usage_summary(flight, settings)
"""

from .commands import CommandEvents as CommandEvents
from .environment import add_noise as add_noise
from .environment import noise_levels as noise_levels
from .flight import Flight as Flight
from .flight import FlightPlan as FlightPlan
from .flight import UsageTrack as UsageTrack
from .flight import isa as isa
from .flight import sample_flight as sample_flight
from .flight import sample_plan as sample_plan
from .flight import usage_summary as usage_summary
from .flight import usage_track as usage_track
from .preflight import N_CONFIGURATIONS as N_CONFIGURATIONS
from .preflight import preflight_command as preflight_command
from .preflight import preflight_conditions as preflight_conditions
from .preflight import preflight_inputs as preflight_inputs
from .preflight import preflight_segments as preflight_segments
from .settings import PHASES as PHASES
from .settings import SEVERITIES as SEVERITIES
from .settings import ScenarioSettings as ScenarioSettings
from .settings import defaults as defaults
from .settings import from_dict as from_dict
from .settings import to_dict as to_dict
from .windows import window_inputs as window_inputs
from .windows import window_times as window_times
