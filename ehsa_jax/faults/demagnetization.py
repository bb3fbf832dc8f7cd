r"""Torque-motor magnet demagnetization by over-temperature (the paper §11.5; docs/model.md §3.2).

- **Thermal state** of the magnet along the flight (`ehsa_jax.faults.usage.magnet_temperature`):
  C_m dT_m/dt = (T_f − T_m)/R_f + (T_a − T_m)/R_a + R_coil(T) i², τ = 3 min, from the fluid and
  ambient temperatures of the usage track and the coil heating of the active valve's current.
- **Irreversible loss** while the magnet is above T0: dD/dt = m_th ⟨T_m − T0⟩, so one flight adds
  ΔD = m_th ∫⟨T_m − T0⟩ dt (the integral is taken from the usage measure's grid of T0 by linear
  interpolation). T0 is a property of the unit (magnet grade, permeance): drawn per unit.
- **Reversible term** B_r(T) = B_r,ref [1 + α_Br (T − T_ref)]: already in the model's magnet MMF
  (`ehsa_jax.model.torque_motor.magnet_mmf`), which with D gives M0,eff = M0 (1 − D)(1 + α_Br ΔT),
  hence K_t ∝ M0,eff and K_m ∝ M0,eff².
- **Effect**: ``torque_motor.demag`` ← D_nom + D.
- **Loss of control** (`loss_of_control_demag`): the demagnetization at which the valve at the
  current limit no longer gives the rod the speed the flight control computer may command (its
  command rate limit, 0.1 m/s by default): no-load rod speed from the model's own steady valve
  (`ehsa_jax.responses.valve_static`) at the magnet temperature of the rig (40 °C). Failure is
  declared at 80 % of it (the paper). By default one number, that of the nominal pair
  (``critical``), for every unit, as the paper states it. ``critical_source = "unit"`` in the
  mode's table computes it on each carrier's own valve (`MagnetDemagnetization.unit_critical`):
  that flow scales with M0 (1 − D), so the ±3 % band of the magnet MMF alone moves it by
  ≈ ±0.027, and the 20 actuators of seed 20261214's fleet range from 0.076 to 0.150. A weak
  magnet then fails at a small D, where its indicators have moved little (docs/design.md,
  "Failure margins", has what that did to the case).
"""

from __future__ import annotations

import functools
import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .. import paths
from ..params import PairParams
from .base import AbstractFault
from .registry import FaultMode
from .usage import MAGNET_T0_GRID_K


def flight_loss(excess_ks, t0_k, rate):
    """ΔD = m_th ∫⟨T_m − T0⟩ dt of one flight, the integral interpolated on `MAGNET_T0_GRID_K` [-]."""
    grid = jnp.asarray(MAGNET_T0_GRID_K, excess_ks.dtype)
    e = jax.vmap(lambda t0, ex: jnp.interp(t0, grid, ex))(t0_k, excess_ks)
    return rate * e


@functools.partial(jax.jit, static_argnums=2)
def rod_speed_at_limit(params: PairParams, demag, temp_k: float = 313.15, actuator=0):
    """No-load rod speed at the current limit of the valve of ``actuator`` with extra
    demagnetization ``demag`` (a 1-D array) [m/s], from `ehsa_jax.responses.valve_static`."""
    from ..responses import Conditions, valve_static

    i_lim = params.controller.current_limit
    area = params.actuators.hydraulics.piston_area[actuator]

    def one(d):
        p = eqx.tree_at(lambda q: q.actuators.torque_motor.demag, params, params.actuators.torque_motor.demag + d)
        _, q = valve_static(p, jnp.reshape(i_lim, (1,)), cond=Conditions(temp=temp_k), actuator=actuator)
        return q[0] / area

    return jax.vmap(one)(jnp.asarray(demag, params.dtype))


def loss_of_control_demag(params: PairParams, required_speed_m_per_s: float = 0.1, temp_k: float = 313.15,
                          grid=np.linspace(0.0, 0.6, 13), actuator: int = 0) -> float:
    """The demagnetization D at which the no-load rod speed at the current limit of ``actuator``'s
    valve falls to ``required_speed_m_per_s`` (module doc) [-], by linear interpolation on ``grid``."""
    v = np.asarray(rod_speed_at_limit(params, jnp.asarray(grid, params.dtype), temp_k, actuator))
    if v[0] <= required_speed_m_per_s:
        raise ValueError(f"the healthy valve gives {v[0]:.4g} m/s at the current limit, not above the "
                         f"required {required_speed_m_per_s} m/s")
    below = np.nonzero(v <= required_speed_m_per_s)[0]
    if below.size == 0:
        raise ValueError(f"rod speed stays above {required_speed_m_per_s} m/s up to D = {grid[-1]}")
    j = below[0]
    return float(grid[j - 1] + (grid[j] - grid[j - 1]) * (v[j - 1] - required_speed_m_per_s) / (v[j - 1] - v[j]))


class MagnetDemagnetization(AbstractFault):
    """Over-temperature demagnetization of one aircraft's two torque motors (module doc).

    ``t0_k`` threshold temperature T0 [K] and ``rate`` m_th [1/(K s)] per unit.
    """

    present: Bool[Array, "*a 2"]
    onset_flight: Int[Array, "*a 2"]
    size0: Float[Array, "*a 2"]
    critical: Float[Array, "*a 2"]
    t0_k: Float[Array, "*a 2"]
    rate: Float[Array, "*a 2"]

    field: ClassVar[str] = "demag"
    measure: ClassVar[str] = "magnet"
    failure_fraction: ClassVar[float] = 0.8
    max_size: ClassVar[float] = 0.9

    @classmethod
    def unit_critical(cls, params: PairParams, actuator: int) -> float:
        """`loss_of_control_demag` of this unit's valve [-]."""
        return loss_of_control_demag(params, actuator=actuator)

    def growth(self, size, usage):
        return size + flight_loss(usage["magnet_excess_ks"], self.t0_k, self.rate)

    @classmethod
    def effect(cls, params: PairParams, size):
        """``torque_motor.demag`` ← D_nom + D."""
        path = "actuator.torque_motor.demag"
        return paths.set(params, path, paths.get(params, path) + size)

    @classmethod
    def sample(cls, key, spec, present, dtype):
        c = spec.constants
        k_on, k_d0, k_t0, k_r = jax.random.split(key, 4)
        sigma = math.sqrt(math.log1p(c["rate_cv"] ** 2))
        return cls(
            present=present,
            onset_flight=jax.random.randint(k_on, (2,), spec.onset_min, spec.onset_max + 1, jnp.int32),
            size0=jax.random.uniform(k_d0, (2,), dtype, c["size0_min"], c["size0_max"]),
            critical=jnp.full((2,), c["critical"], dtype),
            t0_k=(c["t0_k"] + c["t0_std_k"] * jax.random.normal(k_t0, (2,), dtype)).astype(dtype),
            rate=(c["rate"] * jnp.exp(sigma * jax.random.normal(k_r, (2,), dtype) - 0.5 * sigma**2)).astype(dtype),
        )


DEFAULTS: dict[str, tuple[float, float, float, str]] = {
    "size0_min": (0.005, 0.0, 0.5, "initial demagnetization D, uniform in [min, max] [-]"),
    "size0_max": (0.02, 0.0, 0.5, "[-]"),
    "t0_k": (300.0, 250.0, 450.0, "mean threshold temperature T0 of the magnet [K]"),
    "t0_std_k": (2.0, 0.0, 30.0, "unit-to-unit std of T0 [K]"),
    "rate": (4.8e-8, 0.0, 1.0, "median m_th [1/(K s)]: ≈ 60 flights from onset to failure at T0 = 300 K"),
    "rate_cv": (0.3, 0.0, 2.0, "unit-to-unit coefficient of variation of m_th (lognormal) [-]"),
    "critical": (0.124, 0.01, 0.95, "loss-of-control demagnetization of the nominal pair (loss_of_control_demag); "
                 "every unit's unless critical_source = \"unit\" [-]"),
}


def law_constants(constants) -> dict:
    """The fleet's known constants of the law (`ehsa_jax.phm.usage_laws`): the critical D of the
    table, the failure fraction and the mean threshold T0 [K]."""
    c = dict(constants)
    return dict(critical=float(c["critical"]), fraction=MagnetDemagnetization.failure_fraction, t0_k=float(c["t0_k"]))


def rate_table(usage, k: dict, grid_pct):
    r"""Each flight's rate (100/D_c) ∫⟨T_m − T0⟩ dt [% per unit of m_th] at the fleet's mean T0,
    interpolated on the on-board excess grid ``(F, G_T)`` (`MAGNET_T0_GRID_K`); the unit's own T0
    is absorbed by its θ = m_th. **Returns:** ``(grid (1,), table (F, 1))``."""
    del grid_pct
    ex = np.asarray(usage["ob_magnet_excess_ks"], float)
    e = np.array([np.interp(k["t0_k"], np.asarray(MAGNET_T0_GRID_K), row) for row in ex])
    return np.ones(1), (100.0 / k["critical"] * e)[:, None]


MODE = FaultMode(
    name="demagnetization", law=MagnetDemagnetization, defaults=DEFAULTS, pct_name="demag",
    critical_source="constant",
    targets=dict(detection_size_pct=18.9, ra_mean=0.862, cra=0.834, ph_fh=42.0),
    law_constants=law_constants, rate_table=rate_table,
)
"""The magnet's demagnetization (`ehsa_jax.faults.registry`); the paper's figures: §11.5. Its critical
size defaults to one loss-of-control number of the nominal pair, as the paper states it: with
each unit's own, the baseline-relative indicators cannot see a unit's margin, and the case
degraded on both seeds measured (docs/design.md, "Failure margins")."""
