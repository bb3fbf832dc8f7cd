"""Parameter paths: the one way to name, read and write the leaves of a `PairParams`.

A path names a parameter leaf, or a part of it, with explicit actuator addressing::

    actuator.<subsystem>.<field>        both actuators: the whole (2, ...) leaf
    actuator[0].<subsystem>.<field>     actuator 1 only (actuator[1]: actuator 2)
    <shared>.<field>                    fluid, surface, sensors, controller (one value per pair)
    ...<field>[k]                       element k of a vector field (gap_errors, laps)

e.g. ``actuator.first_stage.k_w`` is the (2,) leaf, ``actuator[0].metering.cd`` actuator 1's
discharge coefficient, ``actuator[1].torque_motor.gap_errors[2]`` the lower-left gap error of
actuator 2, ``fluid.bulk_liquid`` the shared liquid bulk modulus. Nothing else is accepted: a
subsystem without an actuator prefix (``metering.cd``) is an error, not a guess.

`resolve` turns a string into a `ParamPath` that carries the field's unit, allowed range and
description from the parameter metadata (`ehsa_jax.params.field_specs`). `get` and `set` act
on one pair (vmap them for a fleet); `set` uses `eqx.tree_at` and is traceable, so it works
under jit, grad and vmap. `get_values` / `set_values` do the same for several scalar paths at
once (the calibrator's parameter vector).

**Derived parameters.** ``controller.k_p`` is derived from ``controller.loop_gain`` and the
valve's velocity gain K_v (`ehsa_jax.model.gains.derive`). `set` does *not* re-derive it by
default: the ECU's gain is a design constant set from the nominal valve, so a unit whose C_d,
k_w or magnet differ from nominal has a different loop gain, which is what the fleet sampler
and the calibrator must see. ``set(..., rederive=True)`` re-designs the controller for the new
tree (`derive`), for a change of the nominal design itself. Writing ``controller.k_p``
with ``rederive=True`` is refused (the derivation would overwrite it).

`write_toml` writes a pair file in the form `ehsa_jax.config.load_pair` reads: a base file with
values changed in ``[actuator.<subsystem>]`` (both), ``[actuator1.<subsystem>]`` /
``[actuator2.<subsystem>]`` override tables, or the shared tables.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
from pathlib import Path
from typing import Any, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import params as P

ACTUATOR = "actuator"
DERIVED = {"controller.k_p": "controller.loop_gain"}  # derived path -> the design value it follows

_RE = re.compile(r"^(?P<head>actuator(?:\[(?P<act>[^\]]*)\])?|[a-z_0-9]+)\.(?:(?P<sub>[a-z_0-9]+)\.)?"
                 r"(?P<field>[a-z_0-9]+)(?:\[(?P<elem>[^\]]*)\])?$")


@dataclasses.dataclass(frozen=True)
class ParamPath:
    """A resolved parameter path (module doc) with the metadata of its field.

    - ``text``: the canonical path string.
    - ``group``: ``"actuator"`` or a shared table (``"fluid"``, ``"surface"``, ``"sensors"``, ``"controller"``).
    - ``sub``: the actuator subsystem (None for shared tables); ``field``: the field name.
    - ``actuator``: None (both actuators, or a shared table), 0 (actuator 1) or 1 (actuator 2).
    - ``element``: index into a vector field, or None.
    - ``unit``, ``range`` (allowed [lo, hi] of each value), ``doc``: from the field metadata.
    - ``field_shape``: shape of the field for one actuator (``()`` or ``(4,)``).
    """

    text: str
    group: str
    sub: str | None
    field: str
    actuator: int | None
    element: int | None
    unit: str
    range: tuple[float, float]
    doc: str
    field_shape: tuple[int, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the value this path addresses in one pair."""
        inner = self.field_shape if self.element is None else ()
        if self.group == ACTUATOR and self.actuator is None:
            return (2, *inner)
        return inner

    @property
    def is_scalar(self) -> bool:
        return self.shape == ()

    @property
    def field_path(self) -> str:
        """The path without actuator index and element: ``"actuator.metering.cd"``, ``"fluid.rho_ref"``."""
        return f"{ACTUATOR}.{self.sub}.{self.field}" if self.group == ACTUATOR else f"{self.group}.{self.field}"

    def leaf(self, params: P.PairParams):
        """The whole leaf that holds this path (``(2, ...)`` for actuator fields)."""
        if self.group == ACTUATOR:
            return getattr(getattr(params.actuators, self.sub), self.field)
        return getattr(getattr(params, self.group), self.field)

    def _index(self):
        idx = []
        if self.group == ACTUATOR:
            idx.append(slice(None) if self.actuator is None else self.actuator)
        if self.element is not None:
            idx.append(self.element)
        return tuple(idx)

    def get(self, params: P.PairParams):
        """The addressed value, of shape `shape`."""
        leaf = self.leaf(params)
        idx = self._index()
        return leaf[idx] if idx and idx != (slice(None),) else leaf

    def set(self, params: P.PairParams, value) -> P.PairParams:
        """``params`` with the addressed value replaced (broadcast to `shape`, cast to the leaf's dtype)."""
        leaf = self.leaf(params)
        idx = self._index()
        value = jnp.broadcast_to(jnp.asarray(value, leaf.dtype), leaf[idx].shape if idx else leaf.shape)
        new = leaf.at[idx].set(value) if idx else value
        return eqx.tree_at(self.leaf, params, new)

    def __str__(self) -> str:
        return self.text


def _allowed_fields(cls) -> list[str]:
    return sorted(k for k, v in P.field_specs(cls).items() if "range" in v and k != "rate_hz")


def _grammar() -> str:
    return ("expected 'actuator.<subsystem>.<field>' (both actuators), 'actuator[0].<subsystem>.<field>' "
            "(actuator 1), 'actuator[1].<subsystem>.<field>' (actuator 2) or '<shared>.<field>', "
            f"with subsystem in {sorted(P.SUBSYSTEMS)} and shared in {sorted(P.SHARED)}; "
            "append '[k]' for element k of a vector field")


@functools.lru_cache(maxsize=4096)
def _parse(text: str) -> ParamPath:
    m = _RE.match(text)
    if m is None:
        raise ValueError(f"unknown parameter path {text!r}: {_grammar()}")
    head, act, sub, fld, elem = m["head"], m["act"], m["sub"], m["field"], m["elem"]
    if head in (f"{ACTUATOR}1", f"{ACTUATOR}2"):
        k = int(head[-1]) - 1
        raise ValueError(f"unknown parameter path {text!r}: actuator {k + 1} is addressed as "
                         f"'{ACTUATOR}[{k}]', e.g. '{ACTUATOR}[{k}].{sub}.{fld}'" if sub else
                         f"unknown parameter path {text!r}: {_grammar()}")
    if head == ACTUATOR or head.startswith(ACTUATOR + "["):
        if head == ACTUATOR and sub is None and fld in P.SUBSYSTEMS:
            raise ValueError(f"unknown parameter path {text!r}: no field after subsystem {fld!r}; {_grammar()}")
        if sub is None:
            raise ValueError(f"unknown parameter path {text!r}: an actuator path needs a subsystem and a field; "
                             f"{_grammar()}")
        if act is None:
            actuator = None
        elif act in ("0", "1"):
            actuator = int(act)
        else:
            raise ValueError(f"unknown parameter path {text!r}: actuator index {act!r}; allowed: 0 (actuator 1), "
                             "1 (actuator 2), or no index for both")
        if sub not in P.SUBSYSTEMS:
            raise ValueError(f"unknown parameter path {text!r}: no actuator subsystem {sub!r}; allowed: "
                             f"{sorted(P.SUBSYSTEMS)}")
        cls, group = P.SUBSYSTEMS[sub], ACTUATOR
    else:
        if sub is not None:
            raise ValueError(f"unknown parameter path {text!r}: {head!r} is not 'actuator', 'actuator[0]' or "
                             f"'actuator[1]'; {_grammar()}")
        if head in P.SUBSYSTEMS:
            raise ValueError(f"ambiguous parameter path {text!r}: {head!r} is an actuator subsystem; write "
                             f"'actuator.{head}.{fld}' (both actuators), 'actuator[0].{head}.{fld}' (actuator 1) "
                             f"or 'actuator[1].{head}.{fld}' (actuator 2)")
        if head not in P.SHARED:
            raise ValueError(f"unknown parameter path {text!r}: no table {head!r}; {_grammar()}")
        cls, group, actuator = P.SHARED[head], head, None
    specs = P.field_specs(cls)
    where = sub if group == ACTUATOR else group
    if fld == "rate_hz" and group == "controller":
        raise ValueError(f"parameter path {text!r}: the controller rate is static (part of the tree's structure), "
                         "not a leaf; build a new tree with ControllerParams(rate_hz=...)")
    if fld not in specs or "range" not in specs[fld]:
        raise ValueError(f"unknown parameter path {text!r}: {where} has no field {fld!r}; allowed: "
                         f"{_allowed_fields(cls)}")
    spec = specs[fld]
    shape = tuple(spec.get("shape", ()))
    element = None
    if elem is not None:
        if not shape:
            raise ValueError(f"parameter path {text!r}: {where}.{fld} is a scalar, it has no elements")
        if not elem.isdigit() or int(elem) >= shape[0]:
            raise ValueError(f"parameter path {text!r}: element {elem!r} of {where}.{fld}; allowed: 0..{shape[0] - 1}")
        element = int(elem)
    return ParamPath(text=text, group=group, sub=sub if group == ACTUATOR else None, field=fld, actuator=actuator,
                     element=element, unit=spec["unit"], range=(float(spec["range"][0]), float(spec["range"][1])),
                     doc=spec.get("doc", ""), field_shape=shape)


def resolve(path: str | ParamPath) -> ParamPath:
    """Resolve a path string (module doc) into a `ParamPath`.

    **Raises:** `ValueError` naming the path and listing what is allowed in its place.
    """
    if isinstance(path, ParamPath):
        return path
    if not isinstance(path, str):
        raise ValueError(f"parameter path must be a string, got {path!r}")
    return _parse(path)


def all_paths(*, per_actuator: bool = False, elements: bool = False) -> tuple[str, ...]:
    """Every leaf path of a pair: ``actuator.<sub>.<field>`` (or, ``per_actuator``, ``actuator[0]...`` and
    ``actuator[1]...``), then the shared ``<table>.<field>``; ``elements`` splits vector fields."""
    heads = (f"{ACTUATOR}[0]", f"{ACTUATOR}[1]") if per_actuator else (ACTUATOR,)
    out = []

    def add(base, spec):
        shape = tuple(spec.get("shape", ()))
        out.extend([f"{base}[{k}]" for k in range(shape[0])] if elements and shape else [base])

    for head in heads:
        for sub, cls in P.SUBSYSTEMS.items():
            for f in _allowed_fields(cls):
                add(f"{head}.{sub}.{f}", P.field_specs(cls)[f])
    for tab, cls in P.SHARED.items():
        for f in _allowed_fields(cls):
            add(f"{tab}.{f}", P.field_specs(cls)[f])
    return tuple(out)


def _rederive(params: P.PairParams, paths: Sequence[ParamPath]) -> P.PairParams:
    for p in paths:
        if p.text in DERIVED:
            raise ValueError(f"parameter path {p.text!r} is derived from {DERIVED[p.text]!r}: set that one with "
                             "rederive=True, or set k_p itself with rederive=False")
    from .model.gains import derive

    return derive(params)


def get(params: P.PairParams, path: str | ParamPath):
    """The value at ``path`` in ``params`` (shape `ParamPath.shape`, the leaf's dtype)."""
    return resolve(path).get(params)


def set(params: P.PairParams, path: str | ParamPath, value, *, rederive: bool = False) -> P.PairParams:  # noqa: A001
    """``params`` with ``value`` at ``path`` (broadcast to the path's shape, cast to the leaf dtype).

    Traceable (`eqx.tree_at`): differentiable in ``value`` and usable under jit and vmap. No range
    check here (use `check_value` on concrete values). ``rederive``: re-derive ``controller.k_p``
    afterwards (`ehsa_jax.model.gains.derive`; module doc).
    """
    p = resolve(path)
    out = p.set(params, value)
    return _rederive(out, [p]) if rederive else out


def get_values(params: P.PairParams, paths: Sequence[str | ParamPath]):
    """The values of several scalar paths as one array ``(n,)``."""
    ps = [resolve_scalar(p) for p in paths]
    return jnp.stack([p.get(params) for p in ps])


def set_values(params: P.PairParams, paths: Sequence[str | ParamPath], values, *,
               rederive: bool = False) -> P.PairParams:
    """``params`` with the scalar ``paths`` set to ``values`` ``(n,)`` (traceable; see `set`)."""
    ps = [resolve_scalar(p) for p in paths]
    values = jnp.asarray(values)
    if values.shape != (len(ps),):
        raise ValueError(f"set_values: {len(ps)} paths but values of shape {values.shape}")
    for k, p in enumerate(ps):
        params = p.set(params, values[k])
    return _rederive(params, ps) if rederive else params


def resolve_scalar(path: str | ParamPath) -> ParamPath:
    """`resolve` a path that must address one number (one actuator, one element).

    **Raises:** `ValueError` for an unknown path or one whose value is an array.
    """
    p = resolve(path)
    if not p.is_scalar:
        raise ValueError(f"parameter path {p.text!r} addresses a value of shape {p.shape}; a parameter vector "
                         "takes scalar paths (name one actuator, 'actuator[0]...', and one element, '[k]')")
    return p


def check_value(path: str | ParamPath, value) -> np.ndarray:
    """Check a concrete value for ``path``: shape broadcastable to the path's, finite, inside the field's range.

    **Returns:** the value as a float64 NumPy array. **Raises:** `ValueError` naming path, value and range.
    """
    p = resolve(path)
    try:
        v = np.asarray(value, dtype=np.float64)
        np.broadcast_to(v, p.shape)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {p.text} = {value!r}: expected a number or an array of shape {p.shape} "
                         f"[{p.unit}]") from None
    lo, hi = p.range
    if not (np.all(np.isfinite(v)) and np.all(v >= lo) and np.all(v <= hi)):
        raise ValueError(f"parameter {p.text} = {value!r} is out of range [{lo:g}, {hi:g}] {p.unit}")
    return v


# ------------------------------------------------------------------------------------------
# Pair files with changed values


def override_doc(values: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """A pair document (`ehsa_jax.config.parse_pair` layout) equal to ``base`` with ``values`` written in.

    ``actuator.<sub>.<field>`` goes to ``[actuator.<sub>]`` (a scalar, or a list for a vector field);
    a (2,) value for both actuators, or an ``actuator[a]`` path, goes to the override tables
    ``[actuator1.<sub>]`` / ``[actuator2.<sub>]``; an element path rewrites its element of the
    list the actuator inherits. ``controller.k_p`` cannot be written (it is derived at load).

    **Raises:** `ValueError` for an unknown path or a value out of range (`check_value`).
    """
    doc = json.loads(json.dumps(base))  # a deep copy of plain TOML data

    def current(p: ParamPath, act: int | None):
        table = doc.get(f"{ACTUATOR}{act + 1}", {}).get(p.sub, {}) if act is not None else {}
        if p.field in table:
            return table[p.field]
        return doc[ACTUATOR][p.sub][p.field]

    for name, value in values.items():
        p = resolve(name)
        if p.text in DERIVED:
            raise ValueError(f"parameter path {p.text!r} is derived at load from {DERIVED[p.text]!r}; write that one")
        v = check_value(p, value)
        if p.group != ACTUATOR:
            tab = doc.setdefault(p.group, {})
            if p.element is None:
                tab[p.field] = v.tolist() if p.field_shape else float(v)
            else:
                tab[p.field] = list(tab[p.field])
                tab[p.field][p.element] = float(v)
            continue
        both = p.actuator is None
        v_full = np.broadcast_to(v, p.shape)
        if both and p.element is None and v.ndim == len(p.field_shape):
            doc[ACTUATOR][p.sub][p.field] = v.tolist() if p.field_shape else float(v)
            for act in (1, 2):  # an override of the field would shadow the value for both actuators
                doc.get(f"{ACTUATOR}{act}", {}).get(p.sub, {}).pop(p.field, None)
            continue
        for act in ((0, 1) if both else (p.actuator,)):
            va = v_full[act] if both else v_full
            tab = doc.setdefault(f"{ACTUATOR}{act + 1}", {}).setdefault(p.sub, {})
            if p.element is None:
                tab[p.field] = va.tolist() if p.field_shape else float(va)
            else:
                lst = [float(x) for x in current(p, act)]
                lst[p.element] = float(va)
                tab[p.field] = lst
    return doc


def toml_text(doc: dict[str, Any], header: str = "") -> str:
    """A pair document as TOML text, tables in the order of ``configs/nominal.toml``."""

    def fmt(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return repr(v) if math.isfinite(v) else json.dumps(str(v))
        if isinstance(v, int):
            return repr(v)
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        return json.dumps(v)

    lines = [f"# {h}" for h in header.splitlines()] if header else []
    order = [ACTUATOR, f"{ACTUATOR}1", f"{ACTUATOR}2", *P.SHARED]
    for top in [*order, *sorted(k for k in doc if k not in order)]:
        if top not in doc:
            continue
        tab = doc[top]
        if top.startswith(ACTUATOR):
            for sub, fields in tab.items():
                lines.append(f"\n[{top}.{sub}]")
                lines += [f"{k} = {fmt(v)}" for k, v in fields.items()]
        else:
            lines.append(f"\n[{top}]")
            lines += [f"{k} = {fmt(v)}" for k, v in tab.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def write_toml(path, values: dict[str, Any], *, base_path=None, header: str = "") -> Path:
    """Write ``base_path`` (default ``configs/nominal.toml``) with ``values`` changed (`override_doc`) to ``path``.

    `ehsa_jax.config.load_pair` reads the result. The file is replaced atomically
    (`ehsa_jax.io.atomic_write`). **Returns:** the path written.
    """
    from .config import NOMINAL, load_toml
    from .io import atomic_write_text

    doc = override_doc(values, load_toml(base_path or NOMINAL))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, toml_text(doc, header))
