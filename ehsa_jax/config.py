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

The controller table takes ``loop_gain_1_per_s`` (K_p K_v) instead of ``k_p``: the proportional
gain is derived from the nominal servo-valve's velocity gain K_v, as PHYSICS.md §0 prescribes.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import params as P

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
NOMINAL = CONFIG_DIR / "nominal.toml"
LOOP_GAIN_RANGE = (1.0, 200.0)


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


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


def _valve_velocity_gain(act: dict[str, dict[str, float]], fluid: dict[str, float],
                         p_supply: float, p_return: float) -> float:
    r"""No-load rod velocity per ampere K_v of the nominal valve [(m/s)/A].

    K_v = (x_v / i) C_d w sqrt((p_s - p_r)/rho) / A with the static spool gain
    x_v / i = K_t / (r_f k_w + K_net k_ff w (p_s - p_r) / (A_v G_p r_j)) (PHYSICS.md §1.1-1.4):
    in steady state the jet stays off centre by the deflection whose blocked pressure G_p x_j
    holds the flow force k_ff w x_v (p_s - p_r) on the spool, and the torque that deflection
    takes (K_net = K_a - K_m) is missing from the feedback spring. G_p is the slope of the
    receivers' blocked pressure difference at null, evaluated from the model itself.
    """
    from .model import servovalve as sv

    tm, fs, mt, hy, sp = act["torque_motor"], act["first_stage"], act["metering"], act["hydraulics"], act["spool"]
    mu0 = 4e-7 * math.pi
    gg = tm["g0"] + tm["g_p"]
    k_t = mu0 * tm["area_gap"] * tm["a"] * tm["mmf_magnet"] * tm["turns"] / (tm["g0"] * gg)
    k_m = mu0 * tm["area_gap"] * tm["a"] ** 2 * tm["mmf_magnet"] ** 2 / (tm["g0"] * gg**2)
    k_net = fs["k_flexure"] - k_m
    jet = P.JetParams(**{k: np.float64(v) for k, v in act["jet"].items()})
    dx = 1e-7
    pa, pb = sv.blocked_receiver_pressures(jet, np.float64(dx), p_supply, p_return)
    g_p = float(pa - pb) / dx
    flow_stiff = sp["k_flow"] * mt["width"] * (p_supply - p_return)
    xv_per_i = k_t / (fs["r_f"] * fs["k_w"] + k_net * flow_stiff / (sp["area"] * g_p * fs["r_j"]))
    q_per_xv = mt["cd"] * mt["width"] * math.sqrt((p_supply - p_return) / fluid["rho_ref"])
    return xv_per_i * q_per_xv / hy["piston_area"]


def parse_pair(doc: dict[str, Any], *, where: str = "", p_supply: float = 35e6, p_return: float = 0.6e6,
               dtype=None) -> P.PairParams:
    """Validate a parsed pair document and build `PairParams` (leaves as jnp arrays of ``dtype``)."""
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
        _check_physics(act, f"{prefix}actuator{idx}")
        acts.append(act)

    fluid = validate_table(doc["fluid"], P.FluidParams, f"{prefix}fluid")
    surface = validate_table(doc["surface"], P.SurfaceParams, f"{prefix}surface")
    sensors = validate_table(doc["sensors"], P.SensorParams, f"{prefix}sensors")
    loop_spec = {"loop_gain_1_per_s": dict(unit="1/s", range=LOOP_GAIN_RANGE, shape=())}
    ctrl = validate_table(doc["controller"], P.ControllerParams, f"{prefix}controller", extra=loop_spec, skip=("k_p",))
    k_v = _valve_velocity_gain(acts[0], fluid, p_supply, p_return)
    ctrl["k_p"] = ctrl.pop("loop_gain_1_per_s") / k_v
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
    return pair


def _tree_stack(trees, stack):
    return jax.tree.map(stack, *trees)


def _check_physics(act: dict[str, dict[str, float]], where: str):
    """Cross-field checks that single ranges cannot express."""
    tm, fs = act["torque_motor"], act["first_stage"]
    mu0 = 4e-7 * math.pi
    k_m = mu0 * tm["area_gap"] * tm["a"] ** 2 * tm["mmf_magnet"] ** 2 / (tm["g0"] * (tm["g0"] + tm["g_p"]) ** 2)
    if fs["k_flexure"] <= k_m:
        raise ConfigError(
            f"{where}.first_stage.k_flexure = {fs['k_flexure']!r} must exceed the magnetic spring K_m = {k_m:.4g} N m/rad "
            "(net armature stiffness K_a - K_m > 0)"
        )
    if max(abs(e) for e in tm["gap_errors"]) >= tm["g0"]:
        raise ConfigError(f"{where}.torque_motor.gap_errors = {tm['gap_errors']!r}: each |e_k| must be < g0 = {tm['g0']!r} m")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file raises `ConfigError` naming the path."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from err


def load_pair(path: str | Path | None = None, *, dtype=None) -> P.PairParams:
    """Load and validate a pair configuration (default ``configs/nominal.toml``) into `PairParams`."""
    doc = load_toml(path or NOMINAL)
    try:
        return parse_pair(doc, dtype=dtype)
    except ConfigError as err:
        raise ConfigError(f"{path or NOMINAL}: {err}") from None
