"""The ``[faults]`` table of a campaign configuration: which aircraft carry which fault mode, when
the faults appear and the constants of each law (parsed and validated at load time).

::

    [faults]
    exclusive = true          # at most one mode per aircraft (the paper §10.4); false allows several
    onset_min_flight = 50     # onset flight uniform in [min, max] (0-based flight index): each
    onset_max_flight = 60     # actuator first gets a healthy baseline
    [faults.crack]            # one sub-table per mode present: crack, demagnetization, jet_pipe, backlash
                              # (the registered modes, `ehsa_jax.faults.registry`)
    count = 3                 # aircraft drawn at random for this mode (the paper: 3 of 10), or
    # aircraft = [1, 4, 7]    # the aircraft (1-based) that carry it
    actuator = "random"       # which actuator: "random" (one, drawn), "1", "2" or "both"
    paris_c = 1.0e-9          # any constant of the mode's law (its DEFAULTS), else the default
    [faults.jet_pipe]
    critical_source = "unit"  # demagnetization and jet_pipe: the critical size of each unit's own
                              # valve, or "constant": the mode's critical constant for all (default:
                              # DEFAULT_CRITICAL_SOURCE, "unit" for the jet pipe only)

A mode without a sub-table is carried by no aircraft. Errors are `ConfigError` naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

from ..errors import ConfigError
from . import registry
from .registry import CRITICAL_SOURCES as CRITICAL_SOURCES

MODES = registry.MODES
"""Fault modes in the order of `ehsa_jax.faults.T_VARS` (the registry's, live)."""
MODE_DEFAULTS: Mapping[str, Mapping[str, tuple[float, float, float, str]]] = registry.Table(lambda m: m.defaults)
"""Each mode's constants ``{key: (default, low, high, meaning [unit])}`` (live)."""
ACTUATORS = ("random", "1", "2", "both")
DEFAULT_CRITICAL_SOURCE: Mapping[str, str] = registry.Table(lambda m: m.critical_source,
                                                            lambda m: m.critical_source is not None)
"""The modes whose critical size can be each unit's own (their `ehsa_jax.faults.base.AbstractFault.
unit_critical`) and the default of each (`ehsa_jax.faults.registry.FaultMode.critical_source`):
the jet pipe fails where its own valve's null bias reaches the integrator authority (the law's
definition); the demagnetization at one loss-of-control number of the nominal pair, as the paper
states it: with each unit's own, the baseline-relative indicators cannot see a unit's margin, and
the demagnetization case degraded on both seeds measured (docs/design.md, "Failure margins")."""
UNIT_CRITICAL_MODES = registry.NameSet(lambda m: m.name, lambda m: m.critical_source is not None)
ONSET_MIN, ONSET_MAX = 50, 60


@dataclass(frozen=True)
class ModeSpec:
    """One mode: ``aircraft`` (1-based, or None to draw ``count``), ``actuator``, onset window
    (flight indices, inclusive), the law's ``constants`` and ``critical_source`` ("unit": the
    critical size of each carrier's own valve, for the modes of `UNIT_CRITICAL_MODES`;
    "constant": the mode's critical constant for every carrier; default `DEFAULT_CRITICAL_SOURCE`)."""

    name: str
    aircraft: tuple[int, ...] | None = None
    count: int = 0
    actuator: str = "random"
    onset_min: int = ONSET_MIN
    onset_max: int = ONSET_MAX
    constants: Mapping[str, float] = field(default_factory=dict)
    critical_source: str = "constant"

    def __hash__(self):
        return hash((self.name, self.aircraft, self.count, self.actuator, self.onset_min, self.onset_max,
                     tuple(sorted(self.constants.items())), self.critical_source))


@dataclass(frozen=True)
class FaultSpec:
    """The parsed ``[faults]`` table: one `ModeSpec` per mode (absent modes: count 0)."""

    modes: tuple[ModeSpec, ...]
    exclusive: bool = True

    def mode(self, name: str) -> ModeSpec:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(f"FaultSpec: no mode {name!r}; modes: {', '.join(m.name for m in self.modes)}")


def default_constants(mode: str) -> dict[str, float]:
    """The default constants of a mode's law."""
    return registry.mode(mode).default_constants()


def _int(where: str, value: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where} = {value!r}: expected an integer")
    if value < lo or (hi is not None and value > hi):
        raise ConfigError(f"{where} = {value}: allowed range [{lo}, {hi if hi is not None else 'inf'}]")
    return value


def _float(where: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {value!r}: expected a number")
    if not (lo <= value <= hi):
        raise ConfigError(f"{where} = {value}: allowed range [{lo}, {hi}]")
    return float(value)


def _mode(name: str, d: Any, where: str, onset: tuple[int, int], n_aircraft: int | None) -> ModeSpec:
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table")
    table = MODE_DEFAULTS[name]
    known = {"aircraft", "count", "actuator", "onset_min_flight", "onset_max_flight", *table}
    if name in UNIT_CRITICAL_MODES:
        known.add("critical_source")
    for k in d:
        if k not in known:
            raise ConfigError(f"{where}.{k}: unknown key (allowed: {', '.join(sorted(known))})")
    if "aircraft" in d and "count" in d:
        raise ConfigError(f"{where}: give either 'aircraft' or 'count', not both")
    aircraft = None
    count = 0
    if "aircraft" in d:
        a = d["aircraft"]
        if not isinstance(a, list) or not a:
            raise ConfigError(f"{where}.aircraft = {a!r}: expected a non-empty list of 1-based aircraft numbers")
        aircraft = tuple(_int(f"{where}.aircraft", v, 1, n_aircraft) for v in a)
        if len(set(aircraft)) != len(aircraft):
            raise ConfigError(f"{where}.aircraft = {a!r}: an aircraft is listed twice")
        count = len(aircraft)
    elif "count" in d:
        count = _int(f"{where}.count", d["count"], 0, n_aircraft)
    else:
        raise ConfigError(f"{where}: missing 'aircraft' or 'count' (which aircraft carry the mode)")
    actuator = d.get("actuator", "random")
    if actuator not in ACTUATORS:
        raise ConfigError(f"{where}.actuator = {actuator!r}: allowed {ACTUATORS}")
    o_min = _int(f"{where}.onset_min_flight", d.get("onset_min_flight", onset[0]), 0)
    o_max = _int(f"{where}.onset_max_flight", d.get("onset_max_flight", onset[1]), 0)
    if o_min > o_max:
        raise ConfigError(f"{where}.onset_min_flight = {o_min} exceeds onset_max_flight = {o_max}")
    consts = {}
    for k, (default, lo, hi, _) in table.items():
        consts[k] = _float(f"{where}.{k}", d.get(k, default), lo, hi)
    for k in consts:
        if k.endswith("_min") or "_min_" in k:
            k_max = k.replace("_min", "_max")
            if k_max in consts and consts[k] > consts[k_max]:
                raise ConfigError(f"{where}.{k} = {consts[k]} exceeds {k_max} = {consts[k_max]}")
    source = DEFAULT_CRITICAL_SOURCE.get(name, "constant")
    if "critical_source" in d:
        source = d["critical_source"]
        if source not in CRITICAL_SOURCES:
            raise ConfigError(f"{where}.critical_source = {source!r}: allowed {CRITICAL_SOURCES}")
    return ModeSpec(name, aircraft, count, actuator, o_min, o_max, MappingProxyType(consts), source)


def parse_faults(d: dict | None, where: str = "faults", n_aircraft: int | None = None) -> FaultSpec:
    """Parse and validate the ``[faults]`` table (module doc); ``None`` or ``{}``: no faults.

    ``n_aircraft`` (the campaign's fleet size) bounds the aircraft numbers and counts.
    """
    d = {} if d is None else d
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a table")
    known = {"exclusive", "onset_min_flight", "onset_max_flight", *MODES}
    for k in d:
        if k not in known:
            raise ConfigError(f"{where}.{k}: unknown key (allowed: {', '.join(sorted(known))})")
    exclusive = d.get("exclusive", True)
    if not isinstance(exclusive, bool):
        raise ConfigError(f"{where}.exclusive = {exclusive!r}: expected true or false")
    o_min = _int(f"{where}.onset_min_flight", d.get("onset_min_flight", ONSET_MIN), 0)
    o_max = _int(f"{where}.onset_max_flight", d.get("onset_max_flight", ONSET_MAX), 0)
    if o_min > o_max:
        raise ConfigError(f"{where}.onset_min_flight = {o_min} exceeds onset_max_flight = {o_max}")
    modes = []
    for name in MODES:
        if name in d:
            modes.append(_mode(name, d[name], f"{where}.{name}", (o_min, o_max), n_aircraft))
        else:
            modes.append(ModeSpec(name, None, 0, "random", o_min, o_max, MappingProxyType(default_constants(name))))
    if exclusive:
        listed = [a for m in modes if m.aircraft for a in m.aircraft]
        if len(set(listed)) != len(listed):
            raise ConfigError(f"{where}: an aircraft carries two modes while exclusive = true")
        if n_aircraft is not None and sum(m.count for m in modes) > n_aircraft:
            raise ConfigError(f"{where}: {sum(m.count for m in modes)} faulty aircraft asked for with exclusive = true "
                              f"but the fleet has {n_aircraft}")
    return FaultSpec(tuple(modes), exclusive)
