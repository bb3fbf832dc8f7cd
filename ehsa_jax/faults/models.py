"""The fault models of a fleet: sampling, growth after each flight, effect on the parameters and
the failure status (the interface the campaign calls, `ehsa_jax.fleet`).

- `FaultModels`: the fault model of every registered mode (`ehsa_jax.faults.registry`: the
  built-in `SpringCrack`, `MagnetDemagnetization`, `JetPipeDistortion`, `RodEndWear`) of one
  aircraft, every leaf ``(2,)`` per actuator (``(A, 2)`` in a fleet).
- `sample_fault_models(key, spec, n_aircraft, dtype, fleet)`: which aircraft and actuator carry
  which mode (`ehsa_jax.faults.config.FaultSpec`), onset flights, initial sizes, growth constants
  and, given the fleet's parameters, each carrier's own critical size where the mode's is a
  property of the unit (`unit_criticals`); `healthy_models(n_aircraft, dtype)`: no mode anywhere.
- `grow(models, faults, usage, flight_usage, flight_index)`: one aircraft's `FaultState` after
  flight ``flight_index`` from that flight's usage measures (``flight_usage``, from
  `ehsa_jax.fleet.state.flight_usage`); the accumulated ``usage`` is not needed by these laws.
- `apply_faults(params, faults)`: the pair's parameters with the fault state.
- `fault_status(models, faults)`: size in % of critical, failure flags, health per actuator.
"""

from __future__ import annotations

from typing import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Int

from ..params import PairParams
from . import registry
from .base import T_VARS, AbstractFault, Fields, FaultState
from .config import MODES, FaultSpec, ModeSpec, default_constants, parse_faults

CLASSES: Mapping[str, type[AbstractFault]] = registry.Table(lambda m: m.law)
"""Each registered mode's fault model class, in the registry's order (live)."""


def usage_measures(modes) -> tuple[str, ...]:
    """The usage measures (`ehsa_jax.faults.usage.MEASURES`, in that order) the growth laws of
    ``modes`` read: what a campaign flying only those modes needs to compute."""
    from .usage import MEASURES

    need = {registry.mode(m).measure for m in modes}
    return tuple(m for m in MEASURES if m in need)


class FaultModels(Fields):
    """The fault models of one aircraft (leaves ``(2,)``) or a fleet (``(A, 2)``): one field per
    registered mode, named for it (``crack``, ``demagnetization``, ``jet_pipe``, ``backlash``, ...),
    in the order of `T_VARS`."""

    __slots__ = ()

    @classmethod
    def _names_now(cls) -> tuple[str, ...]:
        return tuple(MODES)

    def all(self) -> tuple[AbstractFault, ...]:
        """The models, in order."""
        return self._values

    @property
    def present(self):
        """Which modes each actuator carries, ``(*a, 2, n_modes)`` bool."""
        return jnp.stack([m.present for m in self.all()], axis=-1)


def _mode_keys(key, n: int):
    """``n`` keys, one per mode: the built-in modes' from one split (their draws as they always
    were), each added mode's ``fold_in(key, index)`` (so adding a mode changes no other's draws)."""
    nb = len(registry.BUILTIN)
    keys = list(jax.random.split(key, nb))
    return keys[:n] + [jax.random.fold_in(key, j) for j in range(nb, n)]


def assign_aircraft(key, spec: FaultSpec, n_aircraft: int) -> np.ndarray:
    """Which aircraft carry which mode, ``(A, n_modes)`` bool (explicit lists, then random draws; with
    ``exclusive`` the draws avoid aircraft that already carry a mode)."""
    out = np.zeros((n_aircraft, len(spec.modes)), bool)
    for j, m in enumerate(spec.modes):
        if m.aircraft is not None:
            if max(m.aircraft) > n_aircraft:
                raise ValueError(f"faults.{m.name}.aircraft = {list(m.aircraft)}: the fleet has {n_aircraft} aircraft")
            out[np.asarray(m.aircraft) - 1, j] = True
    keys = _mode_keys(key, len(spec.modes))
    for j, m in enumerate(spec.modes):
        if m.aircraft is None and m.count > 0:
            pool = np.nonzero(~out.any(axis=1))[0] if spec.exclusive else np.arange(n_aircraft)
            if m.count > pool.size:
                raise ValueError(f"faults.{m.name}.count = {m.count}: only {pool.size} aircraft left to carry it")
            pick = np.asarray(jax.random.permutation(keys[j], jnp.arange(pool.size, dtype=jnp.int32)))[: m.count]
            out[pool[pick], j] = True
    return out


def _actuators(key, m: ModeSpec, n_aircraft: int) -> np.ndarray:
    """Which actuator(s) of an aircraft carrying mode ``m`` carry it, ``(A, 2)`` bool."""
    if m.actuator == "both":
        return np.ones((n_aircraft, 2), bool)
    if m.actuator in ("1", "2"):
        return np.broadcast_to(np.arange(2) == int(m.actuator) - 1, (n_aircraft, 2)).copy()
    # p as float32: its dtype sets the uniform's, so the draw is the same with or without float64 enabled
    first = np.asarray(jax.random.bernoulli(key, jnp.float32(0.5), (n_aircraft,)))
    return np.stack([first, ~first], axis=1)


def sample_fault_models(key, spec: FaultSpec, n_aircraft: int, dtype, fleet: PairParams | None = None) -> FaultModels:
    """Draw the fleet's fault models (module doc), leaves ``(A, 2)``; deterministic in ``key``.

    ``fleet``: the fleet's parameters (leading axis A): each carrier of a mode with
    ``critical_source = "unit"`` gets the critical size of its own valve (`unit_criticals`).
    Without it every carrier keeps the mode's critical constant.
    """
    k_assign, k_act, k_const = jax.random.split(key, 3)
    carriers = assign_aircraft(k_assign, spec, n_aircraft)
    act_keys = _mode_keys(k_act, len(spec.modes))
    const_keys = _mode_keys(k_const, len(spec.modes))
    models = {}
    for j, m in enumerate(spec.modes):
        present = jnp.asarray(carriers[:, j:j + 1] & _actuators(act_keys[j], m, n_aircraft))
        keys = jax.random.split(const_keys[j], n_aircraft)
        cls = registry.mode(m.name).law
        models[m.name] = jax.vmap(lambda k, p, cls=cls, m=m: cls.sample(k, m, p, dtype))(keys, present)
    models = FaultModels(**models)
    return models if fleet is None else unit_criticals(models, spec, fleet)


def unit_criticals(models: FaultModels, spec: FaultSpec, fleet: PairParams) -> FaultModels:
    """``models`` with the critical size of every carrier of a mode with ``critical_source =
    "unit"`` replaced by that of its own valve, `AbstractFault.unit_critical` of its aircraft's
    parameters in ``fleet`` (leading axis A) and its actuator [unit of the mode's size]; computed in
    float64 where JAX has it enabled (a float32 fleet's sizes then differ from its own arithmetic's
    by ≈ 1e-6 relative)."""
    from ..params import astype

    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    for m in spec.modes:
        name = m.name
        if m.critical_source != "unit":
            continue
        mode = getattr(models, name)
        present = np.asarray(mode.present)
        crit = np.array(mode.critical)
        for a, j in zip(*np.nonzero(present)):
            crit[a, j] = registry.mode(name).law.unit_critical(astype(jax.tree.map(lambda x: x[a], fleet), dtype), int(j))
        models = eqx.tree_at(lambda t: getattr(t, name).critical, models, jnp.asarray(crit, mode.critical.dtype))
    return models


def healthy_models(n_aircraft: int, dtype) -> FaultModels:
    """Fault models with no mode present on any actuator (default constants), ``(A, 2)``."""
    return sample_fault_models(jax.random.key(0), parse_faults(None), n_aircraft, dtype)


def grow(models: FaultModels, faults: FaultState, usage, flight_usage: dict, flight_index: Int[Array, ""]) -> FaultState:
    """One aircraft's fault state after flight ``flight_index`` (module doc): each mode present
    appears with its initial size after its onset flight and then grows by its law."""
    del usage
    sizes = {m.field: m.step(faults, flight_usage, flight_index).astype(getattr(faults, m.field).dtype)
             for m in models.all()}
    return FaultState._make(faults.names, [sizes[n] for n in faults.names])


def apply_faults(params: PairParams, faults: FaultState) -> PairParams:
    """The parameters of a pair with fault state ``faults`` ``(2,)``: each registered mode's
    `effect`, in order (k_w(a) of the cracked spring, D added to ``torque_motor.demag``, the offset
    to ``first_stage.x_j0``, the free play to ``mechanics.backlash``, then the added modes')."""
    for m in registry.modes():
        params = m.law.effect(params, getattr(faults, m.field))
    return params


def fault_status(models: FaultModels, faults: FaultState) -> dict:
    """Size in % of critical ``size_pct`` ``(*a, 2, n_modes)``, ``failed`` ``(*a, 2, n_modes)`` (present and at
    failure_fraction · critical) and ``health`` ``(*a, 2)`` int32: 0 healthy, 1 degrading (a fault
    has appeared), 2 failed."""
    ms = models.all()
    size = jnp.stack([m.size(faults) for m in ms], axis=-1)
    crit = jnp.stack([m.critical for m in ms], axis=-1)
    failed = jnp.stack([m.failed(faults) for m in ms], axis=-1)
    present = models.present
    degrading = jnp.any(present & (size > 0), axis=-1)
    health = jnp.where(jnp.any(failed, axis=-1), 2, jnp.where(degrading, 1, 0)).astype(jnp.int32)
    return dict(size_pct=100.0 * size / crit, failed=failed, health=health)


__all__ = ["FaultModels", "sample_fault_models", "unit_criticals", "healthy_models", "grow", "apply_faults", "fault_status", "T_VARS",
           "default_constants"]
