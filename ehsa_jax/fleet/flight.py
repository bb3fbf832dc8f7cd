"""One flight of one aircraft: its scenario from its key, its usage, and the growth of its faults.

**One flight** (docs/design.md "The multi-rate flight"):
1. the usage track of the whole flight at the usage rate (`ehsa_jax.scenario.sample_flight`),
   its usage (load cycles, gust exceedances, flight hours), the usage accumulators and the fault
   growth law (`FaultLaws.grow`, after the flight, from the flight's usage: `advance`);
2. the pre-flight check in its 4 configurations and K in-flight windows (`ehsa_jax.fleet.records`),
   with the pair's parameters under the fault state of that flight (`FaultLaws.apply`); the active
   actuator of the windows alternates between flights (``flight mod 2``), the lane every two
   flights.

A flight's scenario (`flight_scenario`) depends only on its key and index (the environment does
not depend on the faults), so all flights of a chunk are generated in parallel, and a record's
inputs can be generated apart from the flight's usage with the same numbers (`check_records`,
`window_records`). The key of a flight is split into five (usage track, windows, check, window
noise, check noise); the on-board usage estimates draw their sensor noise from
``fold_in(key, ONBOARD_KEY)``, a stream of their own.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import scenario as S
from ..faults.onboard import onboard_measures
from ..scenario.windows import window_start_index
from .config import CampaignConfig
from .laws import FaultLaws, fault_array, fault_laws
from .records import check_conditions, window_conditions
from .state import UsageState, accumulate, flight_usage

ONBOARD_KEY = 1000
"""``fold_in(flight key, ONBOARD_KEY)`` draws the sensor noise of a flight's on-board usage estimates,
a stream of its own, so that asking for them leaves every other number of the flight unchanged."""


def gust_exceedances(f_dist_n, level_n: float):
    """Up-crossings of |F_d| through ``level_n`` [N] along the usage track (a count, float)."""
    a = jnp.abs(f_dist_n)
    return jnp.sum((a[1:] > level_n) & (a[:-1] <= level_n)).astype(f_dist_n.dtype)


def flight_keys(key):
    """The keys of one flight: usage track, windows, check, window noise, check noise."""
    return jax.random.split(key, 5)


def check_start(key, cfg: CampaignConfig):
    """The start time of the pre-flight check of the flight of ``key``, from pump start [s]."""
    return S.preflight_conditions(flight_keys(key)[2], cfg.scenario, cfg.jnp_dtype)["t_start_s"]


def check_records(key, cfg: CampaignConfig) -> dict:
    """The pre-flight check records of the flight of ``key`` (the same as `flight_scenario`'s, without
    its usage track): ``check`` `PairInputs` ``(4, T_c)``, their noise keys ``key_c`` and conditions
    ``W_c`` ``(4, n_W)``."""
    _, _, k_check, _, k_nc = flight_keys(key)
    check = S.preflight_inputs(k_check, cfg.scenario, cfg.jnp_dtype)
    cond = S.preflight_conditions(k_check, cfg.scenario, cfg.jnp_dtype)
    return dict(check=check, key_c=jax.random.split(k_nc, S.N_CONFIGURATIONS), W_c=check_conditions(check, cond))


def window_records(key, flight_index, cfg: CampaignConfig, flight: S.Flight | None = None) -> dict:
    """The in-flight window records of the flight of ``key`` (those of `flight_scenario`):
    ``win`` `PairInputs` ``(K, T_w)``, their noise keys ``key_w``, conditions ``W_w`` ``(K, n_W)``
    and start times ``t_w`` ``(K,)`` [s]. ``flight``: its `S.Flight` where already drawn (else drawn
    from the key: the same track)."""
    s = cfg.scenario
    k_flight, k_win, _, k_nw, _ = flight_keys(key)
    flight = S.sample_flight(k_flight, s, cfg.jnp_dtype) if flight is None else flight
    win = S.window_inputs(k_win, flight, s, flight_index)
    return dict(win=win, key_w=jax.random.split(k_nw, s.windows.count), W_w=window_conditions(flight, win, s),
                t_w=flight.usage.time_s[window_start_index(flight, s)])


def flight_scenario(key, flight_index, cfg: CampaignConfig, windows=True, checks=True, measures=None, onboard=()):
    """The scenario of one flight of one aircraft: usage track, usage, and the inputs of its records.

    Depends only on the flight's key and index (module doc). ``windows`` / ``checks`` (Python
    bools): whether the window / check records are returned (`window_records`, `check_records`:
    each draws them alone from the key too). ``measures``: the usage measure groups computed
    (`ehsa_jax.faults.usage.flight_measures`; None: all); ``onboard``: the groups whose on-board
    estimates are computed too (`ehsa_jax.faults.onboard`, returned as ``onboard``; none by default).

    **Returns:** dict with the window records (``win``, ``key_w``, ``W_w``, ``t_w``) and the check
    records (``check``, ``key_c``, ``W_c``) where asked for, the check start times ``t_c`` [s], the
    flight ``summary``, its usage increments ``inc`` (`state.flight_usage`) and, where asked for, the
    on-board estimates ``onboard``.
    """
    s, dtype = cfg.scenario, cfg.jnp_dtype
    k_flight, _, k_check, _, _ = flight_keys(key)
    flight = S.sample_flight(k_flight, s, dtype)
    out = {}
    if windows:
        out.update(window_records(key, flight_index, cfg, flight))
    if checks:
        out.update(check_records(key, cfg))
    summary = S.usage_summary(flight, s)
    exc = gust_exceedances(flight.usage.f_dist_n, cfg.gust_exceedance_n)
    summary["gust_exceedances"] = exc
    out.update(t_c=S.preflight_conditions(k_check, s, dtype)["t_start_s"], summary=summary,
               inc=flight_usage(summary, exc, flight_index % 2, flight, s,
                                **({} if measures is None else dict(measures=measures))))
    if onboard:
        out["onboard"] = onboard_measures(jax.random.fold_in(key, ONBOARD_KEY), flight, s, flight_index % 2,
                                          tuple(onboard))
    return out


def advance(models, faults, usage: UsageState, inc: dict, flight_index, laws: FaultLaws):
    """After one flight of one aircraft: accumulate its usage, then grow its faults (`FaultLaws.grow`).

    **Returns:** ``(faults_next, usage_next)``.
    """
    usage_next = accumulate(usage, inc)
    return laws.grow(models, faults, usage_next, inc, flight_index), usage_next


def plan_flight(key, flight_index, models, faults, usage, cfg: CampaignConfig, laws: FaultLaws | None = None):
    """`flight_scenario` then `advance`, for one flight of one aircraft (what
    `ehsa_jax.fleet.chunk.run_chunk` does for a chunk, flight by flight). **Returns:**
    ``(out, faults_next, usage_next)``; ``out["faults"]`` is the fault state during the flight ``(2, 4)``."""
    laws = fault_laws() if laws is None else laws
    out = flight_scenario(key, flight_index, cfg)
    faults_next, usage_next = advance(models, faults, usage, out["inc"], flight_index, laws)
    out.update(faults=fault_array(faults), usage=usage_next)
    return out, faults_next, usage_next
