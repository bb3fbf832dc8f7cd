"""The fault state of an actuator pair and the contract every fault model fulfils.

`FaultState` holds the true size of every registered physics-of-failure mode of each actuator
(the paper §10.4: the degradation of a physical characteristic, not of a performance figure;
`ehsa_jax.faults.registry`); `T_VARS`, the dataset's true-state columns, is the registry's list of
their fields, so there is one list only. `Fields` is the pytree both it and
`ehsa_jax.faults.models.FaultModels` are built on.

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
from . import registry


class Fields:
    """An immutable pytree of named leaves (or subtrees) in a fixed order, read as attributes.

    Flattened with the key paths of a dataclass of the same fields (``GetAttrKey(name)``), so that
    a checkpoint written from an `eqx.Module` with those fields restores into it and back.
    Subclasses say which names a new instance holds (`_names`); an instance rebuilt from a
    flattened tree (``jax.tree.unflatten``) keeps the names it was flattened with.
    """

    __slots__ = ("_names", "_values")

    @classmethod
    def _names_now(cls) -> tuple[str, ...]:  # pragma: no cover - abstract
        raise NotImplementedError

    def __init__(self, *args, **kwargs):
        names = self._names_now()
        if len(args) > len(names):
            raise TypeError(f"{type(self).__name__}: {len(args)} positional values for the {len(names)} fields {names}")
        given = dict(zip(names, args))
        for k, v in kwargs.items():
            if k in given:
                raise TypeError(f"{type(self).__name__}: field {k!r} given twice")
            given[k] = v
        unknown = sorted(set(given) - set(names))
        missing = [n for n in names if n not in given]
        if unknown or missing:
            raise TypeError(f"{type(self).__name__}: fields {names}; unknown {unknown}, missing {missing}")
        object.__setattr__(self, "_names", names)
        object.__setattr__(self, "_values", tuple(given[n] for n in names))

    @classmethod
    def _make(cls, names: tuple[str, ...], values) -> "Fields":
        obj = object.__new__(cls)
        object.__setattr__(obj, "_names", tuple(names))
        object.__setattr__(obj, "_values", tuple(values))
        return obj

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        jax.tree_util.register_pytree_with_keys(
            cls,
            lambda t: (tuple((jax.tree_util.GetAttrKey(n), v) for n, v in zip(t._names, t._values)), t._names),
            lambda names, values: cls._make(names, values),
            flatten_func=lambda t: (t._values, t._names))

    @property
    def names(self) -> tuple[str, ...]:
        """The fields, in order."""
        return self._names

    def __getattr__(self, name):
        try:
            return self._values[object.__getattribute__(self, "_names").index(name)]
        except ValueError:
            raise AttributeError(f"{type(self).__name__} has no field {name!r} (fields: {self._names})") from None

    def __setattr__(self, name, value):
        raise AttributeError(f"{type(self).__name__} is immutable")

    def __reduce__(self):
        return (_rebuild, (type(self), self._names, self._values))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{n}={v!r}' for n, v in zip(self._names, self._values))})"


def _rebuild(cls, names, values):
    return cls._make(names, values)


class FaultState(Fields):
    """True fault state of each actuator, ``(2,)`` per pair (``(A, 2)`` in a fleet): one field per
    registered mode, its `ehsa_jax.faults.registry.FaultMode.field`, in the registry's order
    (constructed by position or by name, like a dataclass). The built-in fields:

    - ``crack_m``: feedback-spring crack depth a [m].
    - ``demag``: irreversible demagnetization of the torque-motor magnet D [-].
    - ``jet_offset_m``: jet-pipe (nozzle) offset at the receivers [m].
    - ``backlash_m``: rod-end free play from wear [m].
    """

    __slots__ = ()

    @classmethod
    def _names_now(cls) -> tuple[str, ...]:
        return tuple(T_VARS)

    @classmethod
    def zeros(cls, shape, dtype) -> "FaultState":
        """Every registered mode's size zero, each field of ``shape``."""
        z = jnp.zeros(shape, dtype)
        return cls(*(z,) * len(T_VARS))

    def as_array(self) -> Float[Array, "*a 2 n"]:
        """Stacked along a last axis in the order of its fields (`T_VARS`)."""
        return jnp.stack(self._values, axis=-1)


T_VARS = registry.Names(lambda m: m.field)
"""Names of the true fault-state columns: each registered mode's `FaultState` field, in order (live)."""
PCT_VARS = registry.Names(lambda m: m.pct_column)
"""The dataset's columns of the sizes in % of critical, one per registered mode in its order
(``crack_pct``, ``demag_pct``, ``jet_offset_pct``, ``backlash_pct``, ...; live)."""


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
