"""Aerodynamic load on the actuator, F_A = k_L(t) (x_c + x_o) + F_d (paper eq. 3), pieces in SI.

- k_L(t) = k_Lmax [f + (1 - f) s(t)] in flight (f = ``k_load_min_fraction`` = 0.3 in the paper),
  s: 0 → 1 from take-off to top of climb, 1 in cruise, 1 → 0 in descent, with s ∝ q̄ - q̄_TO
  (`load_stiffness`); 0 on ground (no airspeed).
- The longitudinal gust modulates the dynamic pressure, q̄(1 + 2u_g/V), hence the effective
  stiffness k_L (1 + 2u_g/V) passed to the simulator (`effective_stiffness`).
- x_o = r_h (C_h0 + C_hα α₀)/C_hδ, with the 1-g incidence α₀ = α_cruise q̄_cruise/q̄ (clipped at
  ``alpha_max_rad``) (`load_offset`); PHYSICS §1.10.
- F_d = k_L r_h (C_hα/C_hδ)(w_g/V) from the gust velocity across the surface
  (`ehsa_jax.scenario.turbulence.gust_force`).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .settings import LoadSettings, TurbulenceSettings
from .turbulence import gust_force


def load_stiffness(s_load: Float[Array, "*n"], airborne: Float[Array, "*n"], ls: LoadSettings) -> Float[Array, "*n"]:
    """k_L = k_Lmax [f + (1 - f) s] airborne, 0 on ground [N/m] (paper eq. 3 and §10.1)."""
    f = ls.k_load_min_fraction
    return airborne * ls.k_load_max_n_per_m * (f + (1.0 - f) * jnp.clip(s_load, 0.0, 1.0))


def effective_stiffness(k_load: Float[Array, "*n"], u_gust: Float[Array, "*n"], airspeed: Float[Array, "*n"]):
    """k_L (1 + 2 u_g/V): the longitudinal gust scales the dynamic pressure [N/m] (0 where V ≈ 0)."""
    v = jnp.maximum(airspeed, 1.0)
    return jnp.where(airspeed > 1.0, k_load * (1.0 + 2.0 * u_gust / v), k_load)


def load_offset(
    qbar_pa: Float[Array, "*n"], qbar_cruise_pa, ch0_over_chdelta, airborne: Float[Array, "*n"], ls: LoadSettings,
    ts: TurbulenceSettings,
) -> Float[Array, "*n"]:
    """x_o = r_h (C_h0/C_hδ + (C_hα/C_hδ) α₀), α₀ = min(α_cruise q̄_c/q̄, α_max); 0 on ground [m]."""
    alpha0 = jnp.minimum(ls.alpha_cruise_rad * qbar_cruise_pa / jnp.maximum(qbar_pa, 1.0), ls.alpha_max_rad)
    return airborne * ls.lever_arm_m * (ch0_over_chdelta + ts.hinge_alpha_to_delta_ratio * alpha0)


def disturbance_force(
    gust_m_per_s: Float[Array, "*n 3"], airspeed: Float[Array, "*n"], k_load: Float[Array, "*n"],
    ls: LoadSettings, ts: TurbulenceSettings,
) -> Float[Array, "*n"]:
    """F_d from the gust across the surface (w_g for ``gust_axis = "vertical"``, v_g for "lateral") [N]."""
    across = gust_m_per_s[..., 2] if ts.gust_axis == "vertical" else gust_m_per_s[..., 1]
    return gust_force(across, airspeed, k_load, ls.lever_arm_m, ts.hinge_alpha_to_delta_ratio)


def load_inputs(
    s_load, airborne, qbar_pa, qbar_cruise_pa, ch0_over_chdelta, airspeed, gust_m_per_s, ls: LoadSettings,
    ts: TurbulenceSettings,
) -> dict[str, Array]:
    """The `PairInputs` load fields: ``k_load`` [N/m], ``x_load_offset`` [m], ``f_dist`` [N], same shape."""
    k = load_stiffness(s_load, airborne, ls)
    return {
        "k_load": effective_stiffness(k, gust_m_per_s[..., 0], airspeed),
        "x_load_offset": load_offset(qbar_pa, qbar_cruise_pa, ch0_over_chdelta, airborne, ls, ts),
        "f_dist": disturbance_force(gust_m_per_s, airspeed, k, ls, ts),
    }
