"""Sampling a fleet of pairs within their tolerance bands (equinox "Ensembling").

Each aircraft's pair gets its own parameters: every parameter named in the spread table is drawn
uniformly inside its tolerance band, independently per aircraft and, for actuator parameters, per
actuator (the two actuators of a pair are two parts off the same drawing). A band is relative
(``rel``: nominal · (1 ± rel)) or absolute (``abs``: nominal ± abs, for parameters whose nominal is
zero such as the jet-pipe offset or the torque-motor gap errors, the sources of null bias).

`sample_fleet` vmaps one pair constructor over ``jax.random.split(key, n)``: the result is a
`PairParams` whose leaves have a leading axis ``n`` (actuator leaves ``(n, 2, ...)``), which
`ehsa_jax.simulate.simulate_batch` accepts as batched parameters.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import params as P
from ..config import ConfigError

KINDS = ("rel", "abs")


@dataclasses.dataclass(frozen=True)
class Spread:
    """Tolerance band of one parameter: ``path`` ``"<subsystem>.<field>"`` (actuator subsystems of
    `ehsa_jax.params.SUBSYSTEMS` or the shared sections ``fluid``, ``surface``, ``sensors``,
    ``controller``), ``kind`` ``"rel"`` (fraction of |nominal|) or ``"abs"`` (in the field's unit),
    and the half width ``value``."""

    path: str
    kind: str
    value: float

    @property
    def section(self) -> str:
        return self.path.split(".")[0]

    @property
    def name(self) -> str:
        return self.path.split(".")[1]


def _leaf(params: P.PairParams, sp: Spread):
    sec = params.actuators if sp.section in P.SUBSYSTEMS else params
    return getattr(getattr(sec, sp.section), sp.name)


def _set(params: P.PairParams, sp: Spread, value) -> P.PairParams:
    if sp.section in P.SUBSYSTEMS:
        return eqx.tree_at(lambda p: getattr(getattr(p.actuators, sp.section), sp.name), params, value)
    return eqx.tree_at(lambda p: getattr(getattr(p, sp.section), sp.name), params, value)


def half_width(nominal, sp: Spread):
    """Half width of the band around ``nominal`` [the field's unit]."""
    return sp.value * jnp.abs(nominal) if sp.kind == "rel" else jnp.full_like(nominal, sp.value)


def bands(nominal: P.PairParams, spreads: tuple[Spread, ...]) -> dict[str, tuple[Any, Any]]:
    """``path -> (lo, hi)`` arrays of each band (for tests and reports)."""
    out = {}
    for sp in spreads:
        x = _leaf(nominal, sp)
        h = half_width(x, sp)
        out[sp.path] = (x - h, x + h)
    return out


def sample_pair(nominal: P.PairParams, spreads: tuple[Spread, ...], *, key) -> P.PairParams:
    r"""One pair: each parameter of ``spreads`` drawn as x = x_nom + h u, u ~ U(−1, 1), h the band half
    width; the others nominal. One subkey per spread entry (``jax.random.split``)."""
    if not spreads:
        return nominal
    keys = jax.random.split(key, len(spreads))
    out = nominal
    for k, sp in zip(keys, spreads):
        x = _leaf(nominal, sp)
        u = jax.random.uniform(k, x.shape, x.dtype, -1.0, 1.0)
        out = _set(out, sp, x + half_width(x, sp) * u)
    return out


def sample_fleet(key, nominal: P.PairParams, spreads: tuple[Spread, ...], n: int) -> P.PairParams:
    """A fleet of ``n`` pairs within the tolerance bands (module doc), leaves with a leading axis ``n``.

    **Arguments:** ``key`` typed PRNG key; ``nominal`` unbatched `PairParams`; ``spreads`` from
    `parse_spreads`; ``n`` number of aircraft.

    **Returns:** batched `PairParams` (``(n, ...)`` shared leaves, ``(n, 2, ...)`` actuator leaves).
    """
    return jax.vmap(lambda k: sample_pair(nominal, spreads, key=k))(jax.random.split(key, n))


def parse_spreads(table: Any, nominal: P.PairParams, where: str = "fleet.spread") -> tuple[Spread, ...]:
    """Validate the ``[fleet.spread]`` table and return its `Spread` entries (sorted by path).

    Layout: ``[fleet.spread.<subsystem>]`` with ``<field> = { rel = 0.05 }`` or ``{ abs = 1e-6 }``.

    **Raises:** `ConfigError` for an unknown subsystem or field, a band that is not exactly one of
    ``rel`` / ``abs``, a negative or non-finite width, ``rel >= 1``, or a band that leaves the
    parameter's physical range (`ehsa_jax.params` metadata).
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table of subsystems, got {type(table).__name__}")
    sections = {**P.SUBSYSTEMS, **P.SHARED}
    out = []
    for sec, fields in sorted(table.items()):
        if sec not in sections:
            raise ConfigError(f"{where}: unknown subsystem {sec!r}; allowed: {sorted(sections)}")
        if not isinstance(fields, dict):
            raise ConfigError(f"{where}.{sec}: expected a table of fields, got {type(fields).__name__}")
        specs = P.field_specs(sections[sec])
        for name, band in sorted(fields.items()):
            path = f"{where}.{sec}.{name}"
            if name not in specs or name == "rate_hz":
                allowed = sorted(k for k in specs if k != "rate_hz")
                raise ConfigError(f"{path}: unknown parameter {name!r} of {sec}; allowed: {allowed}")
            if not isinstance(band, dict) or len(band) != 1 or next(iter(band)) not in KINDS:
                raise ConfigError(f"{path} = {band!r}: expected {{ rel = <fraction> }} or {{ abs = <width in "
                                  f"{specs[name]['unit']}> }}")
            kind, value = next(iter(band.items()))
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"{path}.{kind} = {value!r}: expected a finite number >= 0")
            if kind == "rel" and value >= 1.0:
                raise ConfigError(f"{path}.rel = {value!r}: a relative tolerance must be < 1 (the band would "
                                  "cross zero)")
            sp = Spread(f"{sec}.{name}", kind, float(value))
            lo_ok, hi_ok = specs[name]["range"]
            x = jnp.asarray(_leaf(nominal, sp))
            h = half_width(x, sp)
            lo, hi = float(jnp.min(x - h)), float(jnp.max(x + h))
            if lo < lo_ok or hi > hi_ok:
                raise ConfigError(f"{path}: band [{lo:.6g}, {hi:.6g}] {specs[name]['unit']} leaves the physical "
                                  f"range [{lo_ok:g}, {hi_ok:g}]")
            out.append(sp)
    return tuple(out)
