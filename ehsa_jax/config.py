"""TOML configuration -> validated, frozen parameter trees.

A configuration file is checked against the metadata of the parameter classes in
`ehsa_jax.params` (unit, allowed range, shape): a missing key, an unknown key, a value of the
wrong type or a value out of its physical range raises `ConfigError`, whose message names the
key path, the value and the allowed range. Validation happens here, at load time, so that the
physics never sees an unphysical number.

Layout of a pair file (``configs/nominal.toml``)::

    [actuator.<subsystem>]     # both actuators; subsystems: torque_motor, first_stage, jet, spool,
                               # metering, hydraulics, mode_valve, solenoid, mechanics, seals
    [actuator1.<subsystem>]    # optional partial overrides for actuator 1 (likewise actuator2)
    [fluid] [surface] [sensors] [controller]

The controller table takes ``loop_gain`` (K_p K_v [1/s]) instead of ``k_p``: the proportional
gain is derived from actuator 1's velocity gain K_v by `ehsa_jax.model.gains.derive`, as
docs/model.md §0 prescribes; `nominal` loads ``configs/nominal.toml``.
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import params as P
from .errors import ConfigError as ConfigError
from .io import read_text
from .model import gains
from .model import torque_motor as tmo


def _config_dir() -> Path:
    """The shipped configurations: package data ``ehsa_jax/configs/`` in a wheel, the repository's
    ``configs/`` beside the package in a source checkout or an editable install."""
    inside = Path(str(importlib.resources.files(__package__))) / "configs"
    return inside if inside.is_dir() else Path(__file__).resolve().parents[1] / "configs"


CONFIG_DIR = _config_dir()
NOMINAL = CONFIG_DIR / "nominal.toml"


def _check_value(where: str, value: Any, spec: dict[str, Any]):
    lo, hi = spec["range"]
    unit = spec["unit"]
    shape = spec.get("shape", ())
    if shape:
        if not isinstance(value, list) or len(value) != shape[0]:
            raise ConfigError(f"{where} = {value!r}: expected a list of {shape[0]} numbers [{unit}]")
        return [_check_value(f"{where}[{k}]", v, {**spec, "shape": ()}) for k, v in enumerate(value)]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {value!r}: expected a number [{unit}], got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or not (lo <= value <= hi):
        raise ConfigError(f"{where} = {value!r} is out of range [{lo:g}, {hi:g}] {unit}")
    return value


def validate_table(table: Any, cls, where: str, *, partial: bool = False, extra: dict | None = None,
                   skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Validate one TOML table against the fields of parameter class ``cls``.

    **Arguments:**
    - ``table``: the parsed TOML table.
    - ``cls``: a parameter class of `ehsa_jax.params`.
    - ``where``: the key path, used in error messages.
    - ``partial``: allow missing keys (override tables).
    - ``extra``: additional allowed keys with their specs (not fields of ``cls``).
    - ``skip``: fields of ``cls`` that the table must not hold (derived values).

    **Returns:** a dict of validated values (floats or lists of floats).

    **Raises:** `ConfigError` naming the key, the value and the allowed range.
    """
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {type(table).__name__}")
    specs = {k: v for k, v in P.field_specs(cls).items() if k not in skip}
    specs.update(extra or {})
    unknown = sorted(set(table) - set(specs))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(specs)}")
    missing = sorted(set(specs) - set(table))
    if missing and not partial:
        raise ConfigError(f"{where}: missing key(s) {missing}")
    return {k: _check_value(f"{where}.{k}", v, specs[k]) for k, v in table.items()}


def parse_pair(doc: dict[str, Any], *, where: str = "", dtype=None) -> P.PairParams:
    """Validate a parsed pair document and build `PairParams` (leaves as jnp arrays of ``dtype``).

    ``controller.k_p`` is derived from ``controller.loop_gain`` and actuator 1's valve by
    `ehsa_jax.model.gains.derive` (the one place that computes K_v).
    """
    prefix = f"{where}." if where else ""
    allowed = {"actuator", "actuator1", "actuator2", *P.SHARED}
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise ConfigError(f"{where or 'config'}: unknown table(s) {unknown}; allowed: {sorted(allowed)}")
    for name in ("actuator", *P.SHARED):
        if name not in doc:
            raise ConfigError(f"{where or 'config'}: missing table [{prefix}{name}]")

    base = doc["actuator"]
    if not isinstance(base, dict):
        raise ConfigError(f"{prefix}actuator: expected a table")
    unknown = sorted(set(base) - set(P.SUBSYSTEMS))
    if unknown:
        raise ConfigError(f"{prefix}actuator: unknown subsystem(s) {unknown}; allowed: {sorted(P.SUBSYSTEMS)}")
    acts = []
    for idx in (1, 2):
        over = doc.get(f"actuator{idx}", {})
        if not isinstance(over, dict):
            raise ConfigError(f"{prefix}actuator{idx}: expected a table")
        unknown = sorted(set(over) - set(P.SUBSYSTEMS))
        if unknown:
            raise ConfigError(f"{prefix}actuator{idx}: unknown subsystem(s) {unknown}; allowed: {sorted(P.SUBSYSTEMS)}")
        act = {}
        for sub, cls in P.SUBSYSTEMS.items():
            if sub not in base:
                raise ConfigError(f"{prefix}actuator: missing table [{prefix}actuator.{sub}]")
            vals = validate_table(base[sub], cls, f"{prefix}actuator.{sub}")
            vals.update(validate_table(over.get(sub, {}), cls, f"{prefix}actuator{idx}.{sub}", partial=True))
            act[sub] = vals
        if max(abs(e) for e in act["torque_motor"]["gap_errors"]) >= act["torque_motor"]["g0"]:
            raise ConfigError(f"{prefix}actuator{idx}.torque_motor.gap_errors = {act['torque_motor']['gap_errors']!r}: "
                              f"each |e_k| must be < g0 = {act['torque_motor']['g0']!r} m")
        acts.append(act)

    fluid = validate_table(doc["fluid"], P.FluidParams, f"{prefix}fluid")
    surface = validate_table(doc["surface"], P.SurfaceParams, f"{prefix}surface")
    sensors = validate_table(doc["sensors"], P.SensorParams, f"{prefix}sensors")
    ctrl = validate_table(doc["controller"], P.ControllerParams, f"{prefix}controller", skip=("k_p",))
    ctrl["k_p"] = 1.0  # placeholder, derived below
    rate = ctrl.pop("rate_hz")

    def build(cls, vals):
        # Lists (gap errors, laps) become arrays first so that they are leaves, not pytree nodes.
        return cls(**{k: np.asarray(v) if isinstance(v, list) else v for k, v in vals.items()})

    def stack(*xs):
        return jnp.stack([jnp.asarray(x, dtype=dtype) for x in xs])

    act_trees = [P.ActuatorParams(**{sub: build(cls, a[sub]) for sub, cls in P.SUBSYSTEMS.items()}) for a in acts]
    actuators = _tree_stack(act_trees, stack)
    pair = P.PairParams(
        actuators=actuators,
        fluid=P.to_arrays(build(P.FluidParams, fluid), dtype),
        surface=P.to_arrays(build(P.SurfaceParams, surface), dtype),
        sensors=P.to_arrays(build(P.SensorParams, sensors), dtype),
        controller=P.to_arrays(P.ControllerParams(rate_hz=rate, **ctrl), dtype),
    )
    _check_physics(pair, prefix)
    pair = _derive_jit(pair)
    k_p = float(pair.controller.k_p)
    lo, hi = P.field_specs(P.ControllerParams)["k_p"]["range"]
    if not lo <= k_p <= hi:
        raise ConfigError(f"{prefix}controller.loop_gain = {float(pair.controller.loop_gain)!r} 1/s gives k_p = "
                          f"{k_p:.4g} A/m with actuator 1's valve (model.gains.derive), out of range [{lo:g}, {hi:g}] A/m")
    return pair


def _tree_stack(trees, stack):
    return jax.tree.map(stack, *trees)


_derive_jit = jax.jit(gains.derive)


def _check_physics(pair: P.PairParams, prefix: str):
    """Cross-field checks that single ranges cannot express: the armature's net stiffness
    K_a − K_m > 0 (`ehsa_jax.model.torque_motor.torque_constants` at the magnet's reference temperature)."""
    tm, fs = pair.actuators.torque_motor, pair.actuators.first_stage
    _, k_m = tmo.torque_constants(tm, tm.temp_ref)
    for a in range(2):
        if not float(fs.k_flexure[a]) > float(k_m[a]):
            raise ConfigError(
                f"{prefix}actuator{a + 1}.first_stage.k_flexure = {float(fs.k_flexure[a])!r} must exceed the magnetic "
                f"spring K_m = {float(k_m[a]):.4g} N m/rad (net armature stiffness K_a - K_m > 0)"
            )


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file.

    **Raises:** `ConfigError` naming the path: no such file (``config file not found: <path>``), a
    directory, an unreadable file, bytes that are not UTF-8 text (``<path>: not a UTF-8 TOML
    file``: a binary file passed for a configuration), an empty file (nothing but white space: a
    truncated copy; a file that means to be empty holds a comment) or invalid TOML
    (`ehsa_jax.io.read_text`).
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"config file not found: {path}")
    text = read_text(path, "TOML file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from err


def nominal(dtype=None) -> P.PairParams:
    """The nominal pair of docs/model.md §0 and §2, loaded from ``configs/nominal.toml``."""
    return load_pair(dtype=dtype)


def load_pair(path: str | Path | None = None, *, dtype=None) -> P.PairParams:
    """Load and validate a pair configuration (default ``configs/nominal.toml``) into `PairParams`."""
    doc = load_toml(path or NOMINAL)
    try:
        return parse_pair(doc, dtype=dtype)
    except ConfigError as err:
        raise ConfigError(f"{path or NOMINAL}: {err}") from None
