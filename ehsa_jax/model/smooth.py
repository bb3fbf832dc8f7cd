"""Smooth replacements of the non-smooth functions of hydraulics (PHYSICS.md §1.0, §1.5, §1.7).

Each keeps gradients finite everywhere and sets a stiffness that the fixed step must resolve:
the widths are parameters, chosen in ``configs/nominal.toml`` against dt = 1e-4 s.
"""

from __future__ import annotations

import jax.numpy as jnp


def ramp(u, eps):
    r"""Smooth ramp ⟨u⟩ = max(u, 0) ≈ ½ (u + sqrt(u² + ε²)) [units of u]."""
    return 0.5 * (u + jnp.sqrt(u * u + eps * eps))


def smooth_abs(u, eps):
    r"""|u| ≈ sqrt(u² + ε²) − ε, exact at 0 and within ε of |u| [units of u]."""
    return jnp.sqrt(u * u + eps * eps) - eps


def dead_zone(u, half_width, eps):
    r"""Smooth dead zone dz(u) = ⟨u − b⟩ − ⟨−u − b⟩ with b = ``half_width`` [units of u].

    Identity for b = 0 (up to ε), zero inside |u| < b.
    """
    return ramp(u - half_width, eps) - ramp(-u - half_width, eps)


def dead_zone_slope(u, half_width, eps):
    r"""d dz / du ∈ [0, 1]: 1 in contact, 0 inside the free play [-]."""
    a = u - half_width
    b = -u - half_width
    return 0.5 * (1.0 + a / jnp.sqrt(a * a + eps * eps)) + 0.5 * (1.0 + b / jnp.sqrt(b * b + eps * eps))


def ssqrt(dp, dp_tr):
    r"""Regularised signed square root of the orifice law [sqrt(Pa)].

    ssqrt(Δp) = Δp / (Δp² + Δp_tr²)^{1/4}: linear (laminar) for |Δp| ≪ Δp_tr,
    ±sqrt(|Δp|) (turbulent) above it, as the laminar-transition orifice of Simscape.
    """
    return dp * jnp.power(dp * dp + dp_tr * dp_tr, -0.25)


def smoothstep01(u):
    r"""C¹ step from 0 (u ≤ 0) to 1 (u ≥ 1): 3u² − 2u³ on [0, 1] [-]."""
    u = jnp.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def one_sided_stop(x, limit, stiffness, eps):
    r"""Force of a stop that pushes back when x exceeds ``limit``: −k ⟨x − limit⟩ [N or N m]."""
    return -stiffness * ramp(x - limit, eps)
