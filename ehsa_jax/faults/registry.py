"""The fault modes of the package, one `FaultMode` each: the one place that says what a mode is.

A mode module (``crack``, ``demagnetization``, ``jet_pipe``, ``backlash``) ends with its
``MODE = FaultMode(...)``: its name, its law (an `ehsa_jax.faults.base.AbstractFault` subclass:
state field, usage measure, failure fraction, growth, effect, sampling), the constants of its
``[faults.<mode>]`` table with their ranges and units, the dataset's size-in-% column, whether its
critical size can be each unit's own, the paper's figures for the case, and the hooks the
physics-informed prognoser needs (`ehsa_jax.phm.usage_laws`). Every list of modes in the package is
derived from here, in the registry's order: the four built-in modes in that order (the order of the
dataset's ``T`` columns and of the classifier's classes), then the modes added by `register_mode`
in the order they were added.

- `modes()`, `mode(name)`, `names()`: the registered modes.
- `register_mode(mode)`: add a mode from outside the package (`unregister_mode` removes one added
  so; the built-in modes cannot be removed).
- `Names`, `Table`: read-only live views (a tuple-like sequence, a mapping) computed from the
  registry on each use, so that the names derived from it (``MODES``, ``T_VARS``, ``CLASSES``, ...)
  include a mode registered after they were imported.

A mode added after a campaign's state or fault models were built is not in them: the fault state
of a fleet holds the modes registered when it was made (`ehsa_jax.faults.base.FaultState`), and a
checkpoint restores only into the same modes.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet
from typing import Any, Callable

from .law import AbstractFault

BUILTIN: tuple[str, ...] = ("crack", "demagnetization", "jet_pipe", "backlash")
"""The built-in modes, in their order (each from ``ehsa_jax.faults.<name>.MODE``)."""

CRITICAL_SOURCES = ("unit", "constant")


@dataclasses.dataclass(frozen=True)
class FaultMode:
    """Everything the package knows of one fault mode.

    - ``name``: the mode's name (``[faults.<name>]``, the campaign's ``modes``, the class label).
    - ``law``: its fault model, a concrete `ehsa_jax.faults.base.AbstractFault` subclass; its
      ``field`` (the `FaultState` field and ``T`` column, unit in the name), ``measure`` (the usage
      group of `ehsa_jax.faults.usage.MEASURES` its growth reads, or None for a law that reads only
      the flight's counts: hours, load cycles), ``failure_fraction`` and ``max_size``.
    - ``defaults``: ``{constant: (default, low, high, "meaning [unit]")}``, the keys of its
      ``[faults.<name>]`` table (parsed by `ehsa_jax.faults.config.parse_faults`).
    - ``pct_name``: the stem of its size-in-%-of-critical column ``<pct_name>_pct`` of ``T``.
    - ``critical_source``: None where the critical size is a constant of the configuration;
      ``"unit"`` or ``"constant"`` (the default) where it can be each unit's own (the law overrides
      ``unit_critical``), set by the key ``critical_source`` of its table.
    - ``targets``: the paper's figures of the case (``detection_size_pct``: at most; ``ra_mean``,
      ``cra``, ``ph_fh``: at least), empty where the paper gives none (`ehsa_jax.report`).
    - ``event_driven``: why RA has no lower bound for the case (a life ending at a memoryless
      event), None for the others (`ehsa_jax.report`).
    - ``indicators``: the candidate condition indicators the selection ranks for the mode (names of
      `ehsa_jax.diagnostics.indicators.CANDIDATES`), None for all of them.
    - ``law_constants(constants) -> dict``: the fleet's known constants of the law from the table's
      constants (``critical`` where it is one number, ``fraction``, exponents, thresholds), and
      ``rate_table(usage, k, grid_pct) -> (grid (G,), table (F, G))``: each flight's growth rate
      [% of critical per flight per unit of the unit's own constant θ] from the on-board usage
      columns ``usage`` (`ehsa_jax.faults.onboard.NAMES` of its measure), ``k`` from
      ``law_constants``, at the sizes ``grid_pct`` where it depends on the size (else G = 1)
      (`ehsa_jax.phm.usage_laws`). None where the physics-informed prognoser does not cover it.
    """

    name: str
    law: type
    defaults: Mapping[str, tuple[float, float, float, str]]
    pct_name: str
    critical_source: str | None = None
    targets: Mapping[str, float] = dataclasses.field(default_factory=dict)
    event_driven: str | None = None
    indicators: tuple[str, ...] | None = None
    law_constants: Callable[[Mapping[str, float]], dict] | None = None
    rate_table: Callable[..., Any] | None = None

    @property
    def field(self) -> str:
        """The `FaultState` field (and ``T`` column) of the mode's size."""
        return self.law.field

    @property
    def measure(self) -> str | None:
        """The usage measure group its growth law reads (None: none)."""
        return getattr(self.law, "measure", None)

    @property
    def failure_fraction(self) -> float:
        """Failure at size ≥ failure_fraction · critical."""
        return float(self.law.failure_fraction)

    @property
    def pct_column(self) -> str:
        """The ``T`` column of the size in % of critical."""
        return f"{self.pct_name}_pct"

    def default_constants(self) -> dict[str, float]:
        """The default constants of the law."""
        return {k: v[0] for k, v in self.defaults.items()}


_TARGET_KEYS = ("detection_size_pct", "ra_mean", "cra", "ph_fh")
_builtin: list[FaultMode] | None = None
_added: list[FaultMode] = []


def _load_builtin() -> list[FaultMode]:
    global _builtin
    if _builtin is None:
        loaded = [importlib.import_module(f"{__package__}.{n}").MODE for n in BUILTIN]
        for n, m in zip(BUILTIN, loaded):
            if m.name != n:  # pragma: no cover - a mode module naming itself wrongly
                raise RuntimeError(f"ehsa_jax.faults.{n}.MODE is named {m.name!r}")
        _builtin = loaded
    return _builtin


def modes() -> tuple[FaultMode, ...]:
    """The registered modes, in order (module doc)."""
    return tuple(_load_builtin()) + tuple(_added)


def names() -> tuple[str, ...]:
    """The registered modes' names, in order."""
    return tuple(m.name for m in modes())


def mode(name: str) -> FaultMode:
    """The registered mode ``name``. **Raises:** ``KeyError`` naming the registered modes."""
    for m in modes():
        if m.name == name:
            return m
    raise KeyError(f"unknown fault mode {name!r}; registered: {', '.join(names())}")


def _check(m: FaultMode) -> None:
    """``ValueError`` naming the field of ``m`` that is wrong, or that clashes with a registered mode."""
    from .usage import MEASURES

    if not isinstance(m, FaultMode):
        raise TypeError(f"register_mode: expected a FaultMode, got {type(m).__name__}")
    if not m.name.isidentifier():
        raise ValueError(f"FaultMode.name = {m.name!r}: expected a Python identifier (letters, digits, _)")
    if not (isinstance(m.law, type) and issubclass(m.law, AbstractFault)):
        raise ValueError(f"FaultMode({m.name}).law = {m.law!r}: expected an AbstractFault subclass")
    for attr in ("field", "failure_fraction", "max_size"):
        if not hasattr(m.law, attr):
            raise ValueError(f"FaultMode({m.name}).law {m.law.__name__} has no class attribute {attr!r}")
    if not m.field.isidentifier():
        raise ValueError(f"FaultMode({m.name}).law.field = {m.field!r}: expected a Python identifier")
    if m.measure is not None and m.measure not in MEASURES:
        raise ValueError(f"FaultMode({m.name}).law.measure = {m.measure!r}: allowed {MEASURES} or None")
    if not 0.0 < m.failure_fraction <= 1.0:
        raise ValueError(f"FaultMode({m.name}).law.failure_fraction = {m.failure_fraction}: allowed (0, 1]")
    for k, v in m.defaults.items():
        if not (isinstance(v, tuple) and len(v) == 4 and v[1] <= v[0] <= v[2]):
            raise ValueError(f"FaultMode({m.name}).defaults[{k!r}] = {v!r}: expected (default, low, high, "
                             "meaning) with low <= default <= high")
    overrides = m.law.unit_critical.__func__ is not AbstractFault.unit_critical.__func__
    if m.critical_source is not None and m.critical_source not in CRITICAL_SOURCES:
        raise ValueError(f"FaultMode({m.name}).critical_source = {m.critical_source!r}: allowed {CRITICAL_SOURCES} or None")
    if (m.critical_source is not None) != overrides:
        raise ValueError(f"FaultMode({m.name}).critical_source = {m.critical_source!r}: give one exactly where "
                         f"the law overrides unit_critical ({m.law.__name__} {'does' if overrides else 'does not'})")
    bad = sorted(set(m.targets) - set(_TARGET_KEYS))
    if bad:
        raise ValueError(f"FaultMode({m.name}).targets: unknown figure(s) {bad}; allowed: {', '.join(_TARGET_KEYS)}")
    if (m.law_constants is None) != (m.rate_table is None):
        raise ValueError(f"FaultMode({m.name}): give both law_constants and rate_table, or neither")
    if m.indicators is not None and (not isinstance(m.indicators, tuple) or not m.indicators
                                     or not all(isinstance(i, str) for i in m.indicators)):
        # the names themselves are checked where the indicators are known (`ehsa_jax.phm.selectors`)
        raise ValueError(f"FaultMode({m.name}).indicators = {m.indicators!r}: expected None or a non-empty tuple "
                         "of indicator names")
    for other in modes():
        for attr in ("name", "field", "pct_name"):
            if getattr(other, attr) == getattr(m, attr):
                raise ValueError(f"FaultMode({m.name}).{attr} = {getattr(m, attr)!r} is already the registered "
                                 f"mode {other.name!r}'s")


def register_mode(m: FaultMode) -> FaultMode:
    """Add the mode ``m`` after the registered ones (module doc) and return it.

    **Raises:** ``ValueError`` naming the field of ``m`` that is invalid or already taken (its name,
    state field or % column), ``TypeError`` for what is not a `FaultMode`.
    """
    _load_builtin()
    _check(m)
    _added.append(m)
    return m


def unregister_mode(name: str) -> None:
    """Remove a mode added by `register_mode`. **Raises:** ``ValueError`` for a built-in mode,
    ``KeyError`` for one not registered."""
    if name in BUILTIN:
        raise ValueError(f"unregister_mode: {name!r} is a built-in mode")
    for j, m in enumerate(_added):
        if m.name == name:
            del _added[j]
            return
    raise KeyError(f"unregister_mode: no added mode {name!r}; added: {', '.join(m.name for m in _added) or 'none'}")


class Names(Sequence):
    """A read-only tuple-like view ``(of(mode), ...)`` over the registered modes (those with
    ``where(mode)``), recomputed on each use: equal to, and concatenable with, a tuple of the same
    items."""

    __slots__ = ("_of", "_where")

    def __init__(self, of: Callable[[FaultMode], Any], where: Callable[[FaultMode], bool] | None = None):
        self._of = of
        self._where = where

    def _items(self) -> tuple:
        return tuple(self._of(m) for m in modes() if self._where is None or self._where(m))

    def __getitem__(self, i):
        return self._items()[i]

    def __len__(self) -> int:
        return len(self._items())

    def __iter__(self):
        return iter(self._items())

    def __contains__(self, x) -> bool:
        return x in self._items()

    def __eq__(self, other) -> bool:
        return isinstance(other, (tuple, Names)) and self._items() == tuple(other)

    def __hash__(self) -> int:
        return hash(self._items())

    def __add__(self, other):
        return self._items() + tuple(other)

    def __radd__(self, other):
        return tuple(other) + self._items()

    def index(self, x, *args) -> int:
        return self._items().index(x, *args)

    def __repr__(self) -> str:
        return repr(self._items())


class NameSet(AbstractSet):
    """A read-only set view ``{of(mode)}`` over the registered modes with ``where(mode)``."""

    __slots__ = ("_names",)

    def __init__(self, of: Callable[[FaultMode], Any], where: Callable[[FaultMode], bool] | None = None):
        self._names = Names(of, where)

    def __contains__(self, x) -> bool:
        return x in self._names

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    __hash__ = AbstractSet._hash

    def __repr__(self) -> str:
        return repr(set(self._names))


class Table(Mapping):
    """A read-only mapping view ``{mode name: of(mode)}`` over the registered modes (those with
    ``where(mode)``), recomputed on each use."""

    __slots__ = ("_of", "_where")

    def __init__(self, of: Callable[[FaultMode], Any], where: Callable[[FaultMode], bool] | None = None):
        self._of = of
        self._where = where

    def _dict(self) -> dict:
        return {m.name: self._of(m) for m in modes() if self._where is None or self._where(m)}

    def __getitem__(self, k):
        return self._dict()[k]

    def __iter__(self):
        return iter(self._dict())

    def __len__(self) -> int:
        return len(self._dict())

    def __repr__(self) -> str:
        return repr(self._dict())


MODES = Names(lambda m: m.name)
"""The registered modes' names, in order (live)."""
