"""Campaign state carried from flight to flight, and the fault → parameter map.

`FleetState` is what `lax.scan` over flights carries (and what a checkpoint stores): the PRNG key
of every aircraft, the index of the next flight, each actuator's fault state (`FaultState`) and the
usage accumulated since the aircraft entered service (`UsageState`). Leading axis: aircraft.
`initial` gives a campaign's fleet and its state before flight 0 from the seed.

The fault models live in `ehsa_jax.faults`; what is here is the wiring they plug into:
- `flight_usage(summary, gust_exceedances, active, flight, settings)`: one flight's usage, the
  flight-level counts of the usage summary plus the measures the fault laws need, from the usage
  track (`ehsa_jax.faults.usage.flight_measures`: rainflow cycles of the spring moment, magnet
  thermal excess, gust excess, bearing work); every entry of `UsageState` is a sum over flights.
- `apply_faults(params, faults)`: the fault state → parameters of the next flight
  (`ehsa_jax.faults.apply_faults`: each registered mode's effect).
The growth of the faults is the fault laws' (`ehsa_jax.fleet.laws.FaultLaws.grow`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .. import params as P
from ..faults import models as _models
from ..faults import usage as _usage
from ..faults.base import FaultState as FaultState
from ..scenario.flight import Flight
from ..scenario.settings import ScenarioSettings
from .config import CampaignConfig
from .sampling import sample_fleet


class UsageState(eqx.Module):
    """Usage accumulated since entry into service, per aircraft (``(A,)``, or ``(A, 2)`` per actuator).

    - ``flight_hours``: air time [h].
    - ``load_cycles``: commanded load cycles, one per random command (small + large) [-].
    - ``large_cycles``: large commands alone (the damaging ones for fatigue) [-].
    - ``gust_exceedances``: up-crossings of |F_d| above the exceedance level [-].
    - ``cmd_travel_m``: commanded rod travel Σ 2|A| [m].
    - ``active_hours``: air time with each actuator active, ``(A, 2)`` [h].
    - ``spring_cycles``: rainflow cycles of each valve's current (spring moment) per range bin of
      `ehsa_jax.faults.usage.range_edges`, ``(A, 2, B)`` [-]; ``spring_range_sum_a``: Σ n·range
      per bin ``(A, 2, B)`` [A].
    - ``magnet_excess_ks``: ∫⟨T_m − T0⟩ dt of each magnet on the grid
      `ehsa_jax.faults.usage.MAGNET_T0_GRID_K`, ``(A, 2, G_T)`` [K s].
    - ``gust_excess_n``: Σ peak excess of the gust load over the thresholds
      `ehsa_jax.faults.usage.GUST_THRESHOLD_GRID_N`, ``(A, G_F)`` [N].
    - ``bearing_work_nm``: Σ |F| R_b |Δψ| of each rod-end bearing, ``(A, 2)`` [N m].
    """

    flight_hours: Float[Array, "*a"]
    load_cycles: Float[Array, "*a"]
    large_cycles: Float[Array, "*a"]
    gust_exceedances: Float[Array, "*a"]
    cmd_travel_m: Float[Array, "*a"]
    active_hours: Float[Array, "*a 2"]
    spring_cycles: Float[Array, "*a 2 b"]
    spring_range_sum_a: Float[Array, "*a 2 b"]
    magnet_excess_ks: Float[Array, "*a 2 gt"]
    gust_excess_n: Float[Array, "*a gf"]
    bearing_work_nm: Float[Array, "*a 2"]


class FleetState(eqx.Module):
    """The campaign state carried from flight to flight (and checkpointed).

    - ``key``: one typed PRNG key per aircraft, ``(A,)``; each flight splits it (never reused).
    - ``flight``: index of the next flight (all aircraft fly in step), ``()`` int32.
    - ``faults``: `FaultState` ``(A, 2)``; ``usage``: `UsageState`.
    - ``active``: ``(A,)`` bool, false once an actuator of the aircraft has failed (the aircraft
      then stops flying: its faults and usage are frozen, its records masked).
    """

    key: Array
    flight: Int[Array, ""]
    faults: FaultState
    usage: UsageState
    active: Bool[Array, " a"]


def healthy_faults(n_aircraft: int, dtype) -> FaultState:
    """The initial fault state of a healthy fleet: every registered mode's size zero, ``(A, 2)``."""
    return FaultState.zeros((n_aircraft, 2), dtype)


def zero_usage(n_aircraft: int, dtype) -> UsageState:
    """The usage of a fleet entering service: every accumulator zero, leading axis ``n_aircraft``."""
    n_b, n_t, n_f = _usage.N_RANGE_BINS, len(_usage.MAGNET_T0_GRID_K), len(_usage.GUST_THRESHOLD_GRID_N)
    z = jnp.zeros((n_aircraft,), dtype)
    return UsageState(z, z, z, z, z, jnp.zeros((n_aircraft, 2), dtype), jnp.zeros((n_aircraft, 2, n_b), dtype),
                      jnp.zeros((n_aircraft, 2, n_b), dtype), jnp.zeros((n_aircraft, 2, n_t), dtype),
                      jnp.zeros((n_aircraft, n_f), dtype), jnp.zeros((n_aircraft, 2), dtype))


def init_state(key, n_aircraft: int, dtype, faults: FaultState | None = None) -> FleetState:
    """The state before the first flight: per-aircraft keys from ``key``, flight 0, zero usage."""
    return FleetState(
        key=jax.random.split(key, n_aircraft),
        flight=jnp.zeros((), jnp.int32),
        faults=healthy_faults(n_aircraft, dtype) if faults is None else faults,
        usage=zero_usage(n_aircraft, dtype),
        active=jnp.ones((n_aircraft,), bool),
    )


def initial(cfg: CampaignConfig, nominal: P.PairParams, faults: FaultState | None = None
            ) -> tuple[P.PairParams, FleetState]:
    """The fleet parameters and the state before flight 0, both from ``cfg.seed``: the fleet drawn
    in its tolerance bands (`ehsa_jax.fleet.sampling.sample_fleet`) and the per-aircraft keys
    (`init_state`) from the two halves of ``key(seed)``; ``faults``: seeded faults ``(A, 2)``
    (default healthy)."""
    k_fleet, k_flights = jax.random.split(jax.random.key(cfg.seed))
    fleet = sample_fleet(k_fleet, nominal, cfg.spreads, cfg.aircraft)
    return fleet, init_state(k_flights, cfg.aircraft, cfg.jnp_dtype, faults)


def flight_usage(summary: dict, gust_exceedances, active, flight: Flight, settings: ScenarioSettings,
                 measures: tuple[str, ...] = _usage.MEASURES) -> dict[str, Array]:
    """The usage of one flight of one aircraft [units of `UsageState`]: the counts of its
    `ehsa_jax.scenario.usage_summary` and the fault-law measures of its usage track
    (`ehsa_jax.faults.usage.flight_measures`); ``active`` is the active actuator (0 or 1).
    Also ``rainflow_overflow`` and ``magnet_temp_max_k`` ``(2,)`` [K] (per flight, not accumulated).
    ``measures``: the fault-law measure groups computed (the others zeros, `flight_measures`)."""
    dtype = summary["air_time_h"].dtype
    hours = summary["air_time_h"]
    m = _usage.flight_measures(flight, settings, active, measures=measures)
    out = dict(
        flight_hours=hours,
        load_cycles=(summary["n_cmd_small"] + summary["n_cmd_large"]).astype(dtype),
        large_cycles=summary["n_cmd_large"].astype(dtype),
        gust_exceedances=gust_exceedances.astype(dtype),
        cmd_travel_m=summary["cmd_travel_m"],
        active_hours=hours * (jnp.arange(2, dtype=jnp.int32) == active).astype(dtype),
    )
    out.update({k: (v if v.dtype == jnp.bool_ else v.astype(dtype)) for k, v in m.items()})
    return out


def accumulate(usage: UsageState, inc: dict[str, Array]) -> UsageState:
    """``usage`` plus one flight's increments (`flight_usage`)."""
    return UsageState(**{k: getattr(usage, k) + inc[k] for k in UsageState.__dataclass_fields__})


def apply_faults(params: P.PairParams, faults: FaultState) -> P.PairParams:
    r"""The parameters of a pair with fault state ``faults`` ``(2,)`` (`ehsa_jax.faults.apply_faults`:
    each registered mode's effect, e.g. k_w ← k_w,nom k_w(a)/k_w(0) of the cracked spring,
    D ← D_nom + demag, x_j0 ← x_j0,nom + jet_offset, B ← B_nom + backlash)."""
    return _models.apply_faults(params, faults)
