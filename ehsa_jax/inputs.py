"""Inputs of one simulation of the actuator pair, sampled at the controller rate.

Every field is an array whose leading axis is the controller tick (``n_ticks``); fields that
differ between the two actuators have a trailing axis of size 2 (actuator 1, actuator 2).
Between ticks every input is held constant (zero-order hold), which is what the ECU does with
its command and what a 1 kHz sampling of slowly varying environment signals amounts to.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


class PairInputs(eqx.Module):
    """Command, load and environment history of one pair, one row per controller tick.

    **Fields** (``T`` = ``n_ticks``):
    - ``x_cmd``: rod position command of the flight control computer, ``(T,)`` [m].
    - ``k_load``: aerodynamic hinge stiffness seen at the rod line k_L(t), ``(T,)`` [N/m].
    - ``x_load_offset``: aerodynamic offset x_o of the load law F_A = k_L (y_f + x_o) + F_d, ``(T,)`` [m].
    - ``f_dist``: disturbance force F_d from gusts and turbulence at the rod line, ``(T,)`` [N].
    - ``p_supply``: supply pressure, ``(T,)`` [Pa].
    - ``p_return``: return pressure, ``(T,)`` [Pa].
    - ``temp_fluid``: hydraulic fluid temperature, ``(T,)`` [K].
    - ``solenoid_on``: solenoid-valve command per actuator, 1 = energized (active), 0 = standby, ``(T, 2)`` [-].
    - ``lane``: electrical lane driving each actuator's servo-valve, 0 = coil/lane 1, 1 = coil/lane 2, ``(T, 2)`` [-].
    - ``accel_vib``: airframe vibration acceleration at the actuator mounts, ``(T,)`` [m/s^2].
    """

    x_cmd: Float[Array, " T"]
    k_load: Float[Array, " T"]
    x_load_offset: Float[Array, " T"]
    f_dist: Float[Array, " T"]
    p_supply: Float[Array, " T"]
    p_return: Float[Array, " T"]
    temp_fluid: Float[Array, " T"]
    solenoid_on: Float[Array, "T 2"]
    lane: Float[Array, "T 2"]
    accel_vib: Float[Array, " T"]

    @property
    def n_ticks(self) -> int:
        return self.x_cmd.shape[-1]


def constant_inputs(
    x_cmd,
    *,
    k_load=0.0,
    x_load_offset=0.0,
    f_dist=0.0,
    p_supply=35.0e6,
    p_return=0.6e6,
    temp_fluid=313.15,
    active: int = 0,
    lane: int = 0,
    accel_vib=0.0,
    dtype=None,
) -> PairInputs:
    """Build `PairInputs` from a command history and scalar (or per-tick) environment values.

    **Arguments:**
    - ``x_cmd``: rod position command, ``(T,)`` [m].
    - keyword values: scalars or ``(T,)`` arrays in the units of `PairInputs`.
    - ``active``: index of the active actuator (0 or 1); the other is in standby.
    - ``lane``: electrical lane (0 or 1) used by both actuators.

    **Returns:** a `PairInputs` with every field broadcast to ``n_ticks``.
    """
    x_cmd = jnp.asarray(x_cmd, dtype=dtype)
    dtype = x_cmd.dtype
    n = x_cmd.shape[0]

    def full(v):
        return jnp.broadcast_to(jnp.asarray(v, dtype=dtype), (n,))

    sol = jnp.zeros((n, 2), dtype).at[:, active].set(1.0)
    return PairInputs(
        x_cmd=x_cmd,
        k_load=full(k_load),
        x_load_offset=full(x_load_offset),
        f_dist=full(f_dist),
        p_supply=full(p_supply),
        p_return=full(p_return),
        temp_fluid=full(temp_fluid),
        solenoid_on=sol,
        lane=jnp.full((n, 2), float(lane), dtype),
        accel_vib=full(accel_vib),
    )
