"""The fault state of an actuator pair.

`FaultState` holds the true size of every registered physics-of-failure mode of each actuator
(the paper §10.4: the degradation of a physical characteristic, not of a performance figure;
`ehsa_jax.faults.registry`); `T_VARS`, the dataset's true-state columns, is the registry's list of
their fields, so there is one list only. `Fields` is the pytree both it and
`ehsa_jax.faults.models.FaultModels` are built on.

`AbstractFault`, the contract every fault model fulfils, is in `ehsa_jax.faults.law` (re-exported
here).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from . import registry
from .law import AbstractFault as AbstractFault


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
