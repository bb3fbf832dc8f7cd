"""The contract every fault model fulfils.

`AbstractFault` is the abstract base of the fault models (equinox abstract/final pattern:
abstract methods and `eqx.AbstractVar` fields here, final concrete classes in the mode modules).
An instance holds the constants of one aircraft, every leaf ``(2,)`` per actuator (``(A, 2)`` in
a fleet): whether the mode is present, the onset flight, the initial size, the growth constants
with their unit-to-unit scatter and the critical size. A fault model says

- `field`: which `FaultState` field it grows;
- `growth(size, usage)`: the size after one flight, from that flight's usage measures;
- `effect(params, size)`: the parameters of a pair with that size (a classmethod: the map from a
  size to the parameters uses only fixed geometry, so `apply_faults` needs no fault constants);
- `critical` and `failure_fraction`: the failure criterion size ≥ failure_fraction · critical;
- `unit_critical(params, actuator)`: where the critical size is a property of the unit (the
  offset at which the unit's own valve needs the integrator's authority, the demagnetization at
  which its own valve loses control), that size computed from the unit's parameters; None for a
  mode whose critical size is a fixed number (the crack's ligament collapse, the backlash limit).
  `ehsa_jax.faults.sample_fault_models` sets it for every carrier when given the fleet;
- `sample(key, spec, present, dtype)`: random onset, initial size and growth constants.
"""
from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ..params import PairParams


class AbstractFault(eqx.Module):
    """A physics-of-failure fault model of one aircraft's two actuators (module doc).

    Fields every concrete model declares (each ``(2,)`` per actuator):
    ``present`` bool, ``onset_flight`` int32 (the fault appears after that flight),
    ``size0`` initial size at onset, ``critical`` critical size (unit of the state field).
    """

    present: eqx.AbstractVar[Bool[Array, "*a 2"]]
    onset_flight: eqx.AbstractVar[Int[Array, "*a 2"]]
    size0: eqx.AbstractVar[Float[Array, "*a 2"]]
    critical: eqx.AbstractVar[Float[Array, "*a 2"]]

    field: ClassVar[str]
    measure: ClassVar[str]  # the usage measure its growth law reads (`usage.MEASURES`)
    failure_fraction: ClassVar[float]
    max_size: ClassVar[float]

    @classmethod
    def unit_critical(cls, params: PairParams, actuator: int) -> float | None:
        """The critical size of the unit with parameters ``params`` (one pair), actuator
        ``actuator`` (module doc); None: the sampled constant for every unit."""
        del params, actuator
        return None

    @abc.abstractmethod
    def growth(self, size: Float[Array, "2"], usage: dict) -> Float[Array, "2"]:
        """The size after one flight of growth from ``size``, given the flight's usage measures
        (`ehsa_jax.faults.usage.flight_measures`, per actuator where they differ)."""

    @classmethod
    @abc.abstractmethod
    def effect(cls, params: PairParams, size: Float[Array, "2"]) -> PairParams:
        """The pair's parameters with fault size ``size`` ``(2,)`` on its two actuators."""

    @classmethod
    @abc.abstractmethod
    def sample(cls, key, spec, present: Bool[Array, "2"], dtype) -> "AbstractFault":
        """Draw one aircraft's constants from the mode's `ehsa_jax.faults.config.ModeSpec`."""

    def size(self, faults: FaultState) -> Float[Array, "*a 2"]:
        """This mode's size in ``faults``."""
        return getattr(faults, self.field)

    def failure_size(self) -> Float[Array, "*a 2"]:
        """Size at which failure is declared, failure_fraction · critical."""
        return self.failure_fraction * self.critical

    def failed(self, faults: FaultState) -> Bool[Array, "*a 2"]:
        """Failure criterion: present and size ≥ failure_fraction · critical."""
        return self.present & (self.size(faults) >= self.failure_size())

    def step(self, faults: FaultState, usage: dict, flight_index) -> Float[Array, "2"]:
        """The size after flight ``flight_index``: 0 before the onset, ``size0`` right after the
        onset flight, then `growth` each flight (clipped at `max_size`); absent modes stay 0."""
        a = self.size(faults)
        grown = jnp.minimum(self.growth(a, usage), self.max_size)
        at_onset = flight_index == self.onset_flight
        after = flight_index > self.onset_flight
        new = jnp.where(at_onset, self.size0, jnp.where(after, grown, a))
        return jnp.where(self.present, new, a)
