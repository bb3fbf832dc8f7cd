"""The fault models a campaign calls, as one bundle, and the fault models of a fault campaign.

The campaign does not know the fault physics (`ehsa_jax.faults`, docs/model.md §3): it calls the
functions of a `FaultLaws` bundle, which is hashable and static in the jitted chunk step, so a test
can fly the campaign with a law of its own (a linear wear whose failure flights are known in closed
form: tests/test_fleet.py). `HEALTHY_LAWS` is the bundle without fault models (the healthy
campaign), `fault_laws` the one of `ehsa_jax.faults`.

**The fault models of a campaign.** Campaign k of ``[[faults.campaign]]`` draws its fault models
(which aircraft and actuator carry which mode, onset flights, law constants) from its own key,
``fold_in(key(seed), FAULT_KEY + k)`` (`fault_models`), so the healthy campaign's numbers do not
depend on the fault campaigns, and a fault campaign's do not depend on the campaigns listed after
it. They are drawn before any flight, so the onsets are known before the campaign
(`onset_flights`, read by ``dense_from_onset``: `ehsa_jax.fleet.schedule`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import distributed as DIST
from ..errors import ConfigError
from ..params import PairParams
from .config import CampaignConfig, FaultCampaign
from .state import apply_faults, initial

FAULT_KEY = 0xFA17  # fold_in offset of the fault models' keys (campaign k: FAULT_KEY + k)


@dataclasses.dataclass(frozen=True)
class FaultLaws:
    """The fault-model functions the campaign calls (the interface of `ehsa_jax.faults`), as one
    hashable bundle (static in the jitted chunk step).

    - ``grow(models, faults, usage, flight_usage, flight_index) -> FaultState`` for one aircraft,
      after its flight (``usage`` accumulated with this flight, ``flight_usage`` this flight's).
    - ``status(models, faults) -> dict(size_pct (2, n_T) [% of critical], failed (2, n_T) bool,
      health (2,) int32: 0 healthy, 1 degrading, 2 failed)``.
    - ``apply(params, faults) -> PairParams`` for one pair.
    - ``healthy_models(n_aircraft, dtype)`` and ``sample_models(key, spec, n_aircraft, dtype, fleet)``
      (None when no fault model is available; ``fleet``: the fleet's parameters or None).
    - ``usage_measures(modes) -> tuple`` the usage measure groups the laws of ``modes`` read
      (`ehsa_jax.faults.usage_measures`; None: every group).
    """

    grow: Callable
    status: Callable
    apply: Callable
    healthy_models: Callable
    sample_models: Callable | None = None
    usage_measures: Callable | None = None


def _healthy_grow(models, faults, usage, flight_usage, flight_index):
    """No fault model: nothing grows (the healthy campaign)."""
    del models, usage, flight_usage, flight_index
    return faults


def _healthy_status(models, faults):
    """No fault model: every actuator healthy, sizes 0 % of critical (one column per field of ``faults``)."""
    del models
    z = fault_array(jax.tree.map(jnp.zeros_like, faults))
    return dict(size_pct=z, failed=jnp.zeros(z.shape, bool), health=jnp.zeros(z.shape[:-1], jnp.int32))


def _no_models(n_aircraft, dtype):
    del n_aircraft, dtype
    return None


HEALTHY_LAWS = FaultLaws(grow=_healthy_grow, status=_healthy_status, apply=apply_faults, healthy_models=_no_models)
"""The laws without fault models: identity growth, all healthy, `ehsa_jax.fleet.state.apply_faults`."""


def fault_laws() -> FaultLaws:
    """The fault models of `ehsa_jax.faults` (grow, fault_status, apply_faults, healthy_models,
    sample_fault_models) when that package is present, else `HEALTHY_LAWS`."""
    try:
        from .. import faults as FLT
    except ModuleNotFoundError as err:
        if err.name not in ("ehsa_jax.faults",):
            raise
        return HEALTHY_LAWS
    return FaultLaws(grow=FLT.grow, status=FLT.fault_status, apply=FLT.apply_faults, healthy_models=FLT.healthy_models,
                     sample_models=FLT.sample_fault_models, usage_measures=FLT.usage_measures)


def fault_array(faults) -> jax.Array:
    """A `FaultState` stacked along a last axis in the order of its fields (`ehsa_jax.io.T_VARS`)."""
    return jnp.stack([getattr(faults, name) for name in faults.names], axis=-1)


def fault_state(like, array) -> Any:
    """The inverse of `fault_array`: a fault state with ``like``'s fields from ``array`` ``(..., n_T)``."""
    return jax.tree.unflatten(jax.tree.structure(like), [array[..., j] for j in range(len(like.names))])


def fault_models(cfg: CampaignConfig, campaign: FaultCampaign, laws: FaultLaws, nominal: PairParams | None = None):
    """The fault models ``(A, 2)`` of fault campaign ``campaign`` (its index k in ``cfg.faults``
    picks the key ``fold_in(key(seed), FAULT_KEY + k)``). Given ``nominal``, the carriers of a mode
    whose critical size is a property of the unit get their own (`ehsa_jax.faults.unit_criticals`,
    from the fleet of `ehsa_jax.fleet.state.initial`).

    **Raises:** `ConfigError` when no fault model is available (`ehsa_jax.faults` missing).
    """
    if laws.sample_models is None:
        raise ConfigError(f"faults.campaign[{campaign.name}]: no fault models to sample (the package "
                          "ehsa_jax.faults is not available)")
    k = cfg.faults.index(campaign)
    key = jax.random.fold_in(jax.random.key(cfg.seed), FAULT_KEY + k)
    fleet = None if nominal is None else initial(cfg, nominal)[0]
    return laws.sample_models(key, campaign.spec, cfg.aircraft, cfg.jnp_dtype, fleet)


def onset_flights(models) -> np.ndarray:
    """The earliest onset flight of each aircraft over the modes it carries, ``(A,)`` (a very large
    number for an aircraft that carries none): the fault appears after that flight
    (`ehsa_jax.faults.AbstractFault.step`)."""
    present = np.asarray(DIST.host(models.present))  # (A, 2, n_modes)
    flights = np.stack([np.asarray(DIST.host(m.onset_flight), np.int64) for m in models.all()], axis=-1)
    return np.min(np.where(present, flights, np.iinfo(np.int64).max), axis=(1, 2))


def faulty_aircraft(models, n_aircraft: int) -> np.ndarray:
    """Which aircraft carry a fault under the fault models ``models`` ``(A, 2)``, ``(A,)`` bool: a
    fault campaign ends when every one of them has failed."""
    return np.asarray(DIST.host(models.present)).reshape(n_aircraft, -1).any(axis=1)
