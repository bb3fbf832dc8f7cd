"""Dryden continuous turbulence after MIL-F-8785C: intensities, scale lengths, exact sampling, loads.

**Spectra** (one-sided, temporal frequency ω [rad/s], σ² = ∫_0^∞ Φ dω, τ = L/V):

$$\\Phi_u(\\omega) = \\sigma_u^2 \\frac{2 L_u}{\\pi V} \\frac{1}{1 + (\\tau_u \\omega)^2}, \\qquad
  \\Phi_{v,w}(\\omega) = \\sigma^2 \\frac{L}{\\pi V} \\frac{1 + 3 (\\tau \\omega)^2}{(1 + (\\tau \\omega)^2)^2}$$

produced by the forming filters H_u = σ_u sqrt(2τ_u/π)/(1 + τ_u s) and
H_{v,w} = σ sqrt(τ/π)(1 + √3 τ s)/(1 + τ s)² driven by white noise of intensity π (PHYSICS §1.11).

**State.** Each filter state is kept *normalised* to unit stationary covariance, so that the output
is the intensity times a fixed row vector and a change of σ, L or V along the flight never leaves
the state off its stationary law:
- u: z_u = x/σ_u (first order), u_g = σ_u z_u.
- v, w: with x₁ = w_in/(1+τs)² and x₂ = ẋ₁ (stationary variances π/(4τ) and π/(4τ³), uncorrelated),
  z₁ = x₁/sqrt(π/(4τ)), z₂ = τ x₂/sqrt(π/(4τ)); then w_g = (σ/2)(z₁ + √3 z₂).
The state vector is ``z = [z_u, z_v1, z_v2, z_w1, z_w2]`` ``(5,)`` [-].

**Exact discrete update** over a step T with a = T/τ (the exact discretisation of the linear SDE,
i.e. the sampled process has exactly the continuous-time law; no Euler step):
- first order: z' = e^{-a} z + sqrt(1 - e^{-2a}) η.
- second order: z' = Φ z + chol(Q) η, Φ = e^{-a} [[1+a, a], [-a, 1-a]], Q = I - Φ Φᵀ =
  [[1 - e^{-2a}(1+2a+2a²), 2a²e^{-2a}], [2a²e^{-2a}, 1 - e^{-2a}(1-2a+2a²)]].
  Q₁₁ ~ 4a³/3 for small a, so it is evaluated as e^{-2a} Σ_{n≥3} (2a)^n/n! below 2a = 1 (no
  cancellation at 1 kHz, where a ~ 5e-4) and in closed form above (no overflow for large a).

**Intensities and scale lengths** (h in ft inside the standard's formulas, results in SI):
- h < 1000 ft: L_w = h, L_u = L_v = h/(0.177 + 0.000823h)^{1.2}; σ_w = 0.1 W₂₀,
  σ_u = σ_v = σ_w/(0.177 + 0.000823h)^{0.4}; W₂₀ = 15/30/45 kt for light/moderate/severe.
- h > 2000 ft: L = 1750 ft for all components; σ_u = σ_v = σ_w from the probability-of-exceedance
  table (MIL-F-8785C Fig. 7), rows 1e-2 (light), 1e-3 (moderate), 1e-5 (severe), linear in h.
- 1000–2000 ft: linear interpolation of σ and L between the values at 1000 ft and at 2000 ft.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from .streams import scenario_stream

FT = 0.3048  # [m/ft]
KT = 0.514444  # [(m/s)/kt]

POE_ALTITUDE_FT = (500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0, 55000.0, 65000.0, 75000.0, 80000.0)
"""Altitudes of the MIL-F-8785C probability-of-exceedance table [ft]."""
POE_SIGMA_FT_PER_S = (
    (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),  # 1e-2, light
    (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),  # 1e-3, moderate
    (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),  # 1e-5, severe
)
"""RMS turbulence intensity σ_u = σ_v = σ_w above 2000 ft, per severity (light, moderate, severe) [ft/s]."""
W20_KT = (15.0, 30.0, 45.0)
"""Wind speed at 20 ft defining the low-altitude intensity, per severity [kt]."""
L_HIGH_FT = 1750.0
"""Scale length of all components above 2000 ft [ft]."""

_SQRT3 = math.sqrt(3.0)


def _low_altitude(h_ft, w20):
    """σ (u, v, w) [m/s] and L (u, v, w) [m] of the low-altitude model, h clipped to < 1000 ft."""
    c = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * w20
    sigma_uv = sigma_w / c**0.4
    l_uv = h_ft / c**1.2 * FT
    l_w = h_ft * FT
    return (sigma_uv, sigma_uv, sigma_w), (l_uv, l_uv, l_w)


def low_altitude_parameters(altitude_m, w20_m_per_s) -> tuple[Float[Array, "*b 3"], Float[Array, "*b 3"]]:
    """σ [m/s] and L [m] of (u, v, w) of the low-altitude model for a given wind W₂₀ at 20 ft.

    Used on ground, where the frozen turbulence field is carried past the aircraft by the wind
    (V = wind speed) and W₂₀ is the measured wind; ``altitude_m`` is clipped to [1 m, 1000 ft].
    """
    h_ft = jnp.clip(jnp.asarray(altitude_m) / FT, 1.0 / FT, 1000.0)
    s, ell = _low_altitude(h_ft, jnp.asarray(w20_m_per_s, h_ft.dtype))
    return jnp.stack(s, -1), jnp.stack(ell, -1)


def _poe_sigma(h_ft, row):
    """σ [m/s] of the probability-of-exceedance table row ``row`` ``(..., 12)`` [m/s] at h [ft].

    The linear interpolation of `jnp.interp` (constant outside the table) written as a sum of
    hinges, f(h) = f₀ + s₀ (h_c − h₀) + Σᵢ (sᵢ − sᵢ₋₁) max(h_c − hᵢ, 0) with h_c = clip(h, h₀, h₁₁):
    elementwise, without the search and gathers of `jnp.interp`, which cost ~6 × more per sample
    here. Equal to it to round-off (the table is non-negative, so is the result).
    """
    hp = POE_ALTITUDE_FT  # Python floats: weakly typed, so a float32 track stays float32
    hc = jnp.clip(h_ft, hp[0], hp[-1])
    slope = [(row[..., i + 1] - row[..., i]) / (hp[i + 1] - hp[i]) for i in range(len(hp) - 1)]
    out = row[..., 0] + slope[0] * (hc - hp[0])
    for i in range(1, len(hp) - 1):
        out = out + (slope[i] - slope[i - 1]) * jnp.maximum(hc - hp[i], 0.0)
    return jnp.maximum(out, 0.0)


def dryden_parameter_columns(altitude_m, severity, min_altitude_m: float = 3.048):
    """σ (u, v, w) [m/s] and L (u, v, w) [m] of `dryden_parameters`, as three arrays each.

    Kept component by component (no trailing axis of 3) because the whole usage track is computed
    from them: on the CPU, arrays with a short minor axis cost several times more per sample than
    the same arithmetic on separate arrays.
    """
    h_ft = jnp.maximum(jnp.asarray(altitude_m), min_altitude_m) / FT
    dtype = h_ft.dtype
    severity = jnp.asarray(severity, dtype=jnp.int32)
    w20 = jnp.asarray(W20_KT, dtype=dtype)[severity] * KT
    row = jnp.asarray(POE_SIGMA_FT_PER_S, dtype=dtype)[severity] * FT  # (*severity, 12)
    (suv_lo, _, sw_lo), (luv_lo, _, lw_lo) = _low_altitude(jnp.minimum(h_ft, 1000.0), w20)
    (suv_1k, _, sw_1k), (luv_1k, _, lw_1k) = _low_altitude(jnp.asarray(1000.0, dtype), w20)
    s_hi = _poe_sigma(jnp.maximum(h_ft, 2000.0), row)
    s_2k = _poe_sigma(jnp.asarray(2000.0, dtype), row)
    l_hi = jnp.asarray(L_HIGH_FT * FT, dtype)
    frac = jnp.clip((h_ft - 1000.0) / 1000.0, 0.0, 1.0)

    def pick(lo, a1k, a2k, hi):
        mid = a1k + frac * (a2k - a1k)
        return jnp.where(h_ft < 1000.0, lo, jnp.where(h_ft > 2000.0, hi, mid))

    s_uv, s_w = pick(suv_lo, suv_1k, s_2k, s_hi), pick(sw_lo, sw_1k, s_2k, s_hi)
    l_uv, l_w = pick(luv_lo, luv_1k, l_hi, l_hi), pick(lw_lo, lw_1k, l_hi, l_hi)
    return (s_uv, s_uv, s_w), (l_uv, l_uv, l_w)


def dryden_parameters(
    altitude_m: Float[Array, "*b"], severity: Int[Array, "*b"] | int, *, min_altitude_m: float = 3.048
) -> tuple[Float[Array, "*b 3"], Float[Array, "*b 3"]]:
    """RMS intensities σ and scale lengths L of the (u, v, w) gusts at an altitude, MIL-F-8785C.

    **Arguments:**
    - ``altitude_m``: altitude above ground, any shape ``*b`` [m]; floored at ``min_altitude_m``.
    - ``severity``: 0 light, 1 moderate, 2 severe (broadcast against ``altitude_m``).

    **Returns:** ``(sigma, length)``, each ``(*b, 3)`` for (u, v, w): σ [m/s], L [m].
    """
    sigma, length = dryden_parameter_columns(altitude_m, severity, min_altitude_m)
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in sigma + length))
    return tuple(jnp.stack([jnp.broadcast_to(a, shape) for a in c], -1) for c in (sigma, length))


def dryden_psd(
    omega: Float[Array, " n"], sigma: float, length_m: float, airspeed_m_per_s: float, component: str
) -> Float[Array, " n"]:
    """Analytic one-sided Dryden PSD Φ(ω) of one component [(m/s)²/(rad/s)], σ² = ∫_0^∞ Φ dω.

    **Arguments:** ``omega`` temporal frequency [rad/s]; ``sigma`` [m/s]; ``length_m`` [m];
    ``airspeed_m_per_s`` [m/s]; ``component`` ``"u"`` (first order) or ``"v"``/``"w"`` (second order).
    """
    tau = length_m / airspeed_m_per_s
    x2 = (tau * omega) ** 2
    if component == "u":
        return sigma**2 * 2.0 * tau / jnp.pi / (1.0 + x2)
    if component in ("v", "w"):
        return sigma**2 * tau / jnp.pi * (1.0 + 3.0 * x2) / (1.0 + x2) ** 2
    raise ValueError(f"unknown Dryden component {component!r}, allowed: u, v, w")


def _q11(a):
    """Q₁₁ = 1 - e^{-2a}(1 + 2a + 2a²) = e^{-2a} Σ_{n≥3} (2a)^n/n!, without cancellation or overflow.

    The series (12 terms) is used for 2a < 1, where the closed form loses digits (Q₁₁ ~ 4a³/3);
    the closed form above, where it is exact and e^{-2a} cannot overflow.
    """
    x = 2.0 * a
    xs = jnp.minimum(x, 1.0)
    series = jnp.zeros_like(xs)
    term = xs**3 / 6.0
    for n in range(4, 16):
        series = series + term
        term = term * xs / n
    e2 = jnp.exp(-x)
    return jnp.where(x < 1.0, e2 * series, 1.0 - e2 * (1.0 + x + 0.5 * x * x))


def _second_order_terms(a):
    """Entries of Φ (row-major) and of chol(Q) (l₁₁, l₂₁, l₂₂) of `second_order_transition`."""
    e = jnp.exp(-a)
    e2 = e * e
    q11 = _q11(a)
    q12 = 2.0 * a * a * e2
    q22 = -jnp.expm1(-2.0 * a) + e2 * (2.0 * a - 2.0 * a * a)
    l11 = jnp.sqrt(q11)
    l21 = q12 / jnp.where(l11 > 0, l11, 1.0)
    l22 = jnp.sqrt(jnp.maximum(q22 - l21 * l21, 0.0))
    return (e * (1 + a), e * a, -e * a, e * (1 - a)), (l11, l21, l22)


def second_order_transition(a: Float[Array, "*b"]) -> tuple[Float[Array, "*b 2 2"], Float[Array, "*b 2 2"]]:
    """Exact transition Φ and Cholesky factor of Q = I - ΦΦᵀ of the normalised v/w Dryden state.

    **Arguments:** ``a = T/τ`` (step over filter time constant), any shape [-].

    **Returns:** ``(Phi, chol_Q)``, each ``(*b, 2, 2)``: z' = Φ z + chol_Q η, η ~ N(0, I).
    """
    (p11, p12, p21, p22), (l11, l21, l22) = _second_order_terms(a)
    phi = jnp.stack([jnp.stack([p11, p12], -1), jnp.stack([p21, p22], -1)], -2)
    chol = jnp.stack([jnp.stack([l11, jnp.zeros_like(a)], -1), jnp.stack([l21, l22], -1)], -2)
    return phi, chol


@scenario_stream
def dryden_init(key, dtype=None) -> Float[Array, " 5"]:
    """A draw of the normalised Dryden state from its stationary law N(0, I), ``(5,)`` [-]."""
    return jax.random.normal(key, (5,), dtype=dtype)


def _unit_gust(z):
    """The (u, v, w) gusts per unit intensity of the normalised state ``(*b, 5)``, as three arrays."""
    return z[..., 0], 0.5 * (z[..., 1] + _SQRT3 * z[..., 2]), 0.5 * (z[..., 3] + _SQRT3 * z[..., 4])


def dryden_output(z: Float[Array, "*b 5"], sigma: Float[Array, "*b 3"]) -> Float[Array, "*b 3"]:
    """Gust velocities (u_g, v_g, w_g) [m/s] of the normalised state and the intensities σ [m/s]."""
    return sigma * jnp.stack(_unit_gust(z), -1)


def _coefficient_columns(eta, length_m, airspeed_m_per_s, dt: float) -> list:
    """The 14 columns of `dryden_coefficients` as separate arrays, from the 5 columns of η and the
    3 of L (sequences of arrays of one shape; see `dryden_parameter_columns` for why not stacked)."""
    v = jnp.maximum(jnp.asarray(airspeed_m_per_s), 0.1)
    au = dt * v / length_m[0]  # T/τ of u
    cols = [jnp.exp(-au), jnp.sqrt(-jnp.expm1(-2.0 * au)) * eta[0]]
    for ell, e1, e2 in ((length_m[1], eta[1], eta[2]), (length_m[2], eta[3], eta[4])):
        phi, (l11, l21, l22) = _second_order_terms(dt * v / ell)
        cols += [*phi, l11 * e1, l21 * e1 + l22 * e2]
    return cols


def dryden_coefficients(
    eta: Float[Array, "*b 5"], length_m: Float[Array, "*b 3"], airspeed_m_per_s, dt: float
) -> Float[Array, "*b 14"]:
    """The exact step of the normalised Dryden state as z' = Φ z + b, packed per step ``(*b, 14)``:
    ``[e^{-a_u}, b_u, Φ_v (4, row-major), b_v (2), Φ_w (4), b_w (2)]`` with b = chol(Q) η (module
    doc); a = dt V / L per component, V floored at 0.1 m/s [-]."""
    cols = _coefficient_columns([eta[..., i] for i in range(5)], [length_m[..., i] for i in range(3)],
                                airspeed_m_per_s, dt)
    shape = jnp.broadcast_shapes(*(jnp.shape(c) for c in cols))
    return jnp.stack([jnp.broadcast_to(c, shape) for c in cols], -1)


def _apply_coefficients(z: Float[Array, " 5"], c: Float[Array, " 14"]) -> Float[Array, " 5"]:
    """z' = Φ z + b with the packed coefficients of `dryden_coefficients`."""
    zu = c[0] * z[0] + c[1]
    v1 = c[2] * z[1] + c[3] * z[2] + c[6]
    v2 = c[4] * z[1] + c[5] * z[2] + c[7]
    w1 = c[8] * z[3] + c[9] * z[4] + c[12]
    w2 = c[10] * z[3] + c[11] * z[4] + c[13]
    return jnp.stack([zu, v1, v2, w1, w2])


def dryden_update(
    z: Float[Array, " 5"], eta: Float[Array, " 5"], length_m: Float[Array, " 3"], airspeed_m_per_s, dt: float
) -> Float[Array, " 5"]:
    """One exact step of the normalised Dryden state over ``dt`` [s] at airspeed V [m/s].

    **Arguments:** ``z`` the state ``(5,)``; ``eta`` standard normal ``(5,)``; ``length_m`` L of
    (u, v, w) ``(3,)`` [m]; ``airspeed_m_per_s`` V (floored at 0.1 m/s); ``dt`` [s].
    """
    return _apply_coefficients(z, dryden_coefficients(eta, length_m, airspeed_m_per_s, dt))


@scenario_stream
def dryden_series(
    key,
    airspeed_m_per_s: Float[Array, " n"],
    altitude_m: Float[Array, " n"],
    severity: Int[Array, ""] | int,
    dt: float,
    z0: Float[Array, " 5"] | None = None,
    *,
    min_altitude_m: float = 3.048,
) -> tuple[Float[Array, "n 3"], Float[Array, "n 5"]]:
    """Sample Dryden gusts along a trajectory sampled every ``dt`` [s], exactly (see module doc).

    **Arguments:**
    - ``key``: PRNG key; ``airspeed_m_per_s`` V and ``altitude_m`` h per sample, ``(n,)``.
    - ``severity``: 0 light, 1 moderate, 2 severe; ``dt``: sample interval [s].
    - ``z0``: normalised state at sample 0 ``(5,)``; drawn from the stationary law when omitted.

    **Returns:** ``(gust, z)``: gust velocities (u_g, v_g, w_g) ``(n, 3)`` [m/s] and the
    normalised states ``(n, 5)``, with ``gust[k]`` the output of ``z[k]``.
    """
    sigma, length = dryden_parameter_columns(altitude_m, severity, min_altitude_m)
    return _sample(key, airspeed_m_per_s, sigma, length, dt, z0)


@scenario_stream
def dryden_sample(
    key,
    airspeed_m_per_s: Float[Array, " n"],
    sigma: Float[Array, "n 3"],
    length_m: Float[Array, "n 3"],
    dt: float,
    z0: Float[Array, " 5"] | None = None,
) -> tuple[Float[Array, "n 3"], Float[Array, "n 5"]]:
    """`dryden_series` with given intensities σ ``(n, 3)`` [m/s] and scale lengths L ``(n, 3)`` [m].

    The transition and noise terms of every step depend on the inputs only, so they are computed
    for all steps at once (`dryden_coefficients`) and the scan carries only the 5 states through
    z' = Φ z + b (3.7 × faster than evaluating the transition inside the scan, measured on a 5-h
    usage track at 10 Hz; the states agree to float round-off).
    """
    return _sample(key, airspeed_m_per_s, [sigma[..., i] for i in range(3)], [length_m[..., i] for i in range(3)],
                   dt, z0)


def _sample(key, airspeed_m_per_s, sigma, length_m, dt: float, z0):
    """`dryden_sample` from the columns of σ and L (sequences of three ``(n,)`` arrays).

    The coefficients are computed column by column and stacked once for the scan, whose step
    reads one row of 14: 1.6 × faster for a 5-h track at 10 Hz, 4 aircraft vmapped, than stacked
    throughout (measured on the 2-core CPU; equal to round-off). A scan over 14 separate columns is
    6 × slower under `vmap` (one slice per column and step), and an associative scan of the affine
    maps 1.8 × slower than the sequential one.
    """
    n = airspeed_m_per_s.shape[0]
    k0, kw = jax.random.split(key)
    dtype = jnp.result_type(airspeed_m_per_s)
    z0 = dryden_init(k0, dtype) if z0 is None else z0
    eta = jax.random.normal(kw, (5, n), dtype=dtype)  # component-major: 15 % cheaper to draw than (n, 5)
    cols = _coefficient_columns(list(eta), [jnp.broadcast_to(a, (n,)) for a in length_m],
                                airspeed_m_per_s, dt)
    coef = jnp.stack([jnp.broadcast_to(c, (n,)) for c in cols], -1)

    def body(z, c):
        return _apply_coefficients(z, c), z

    _, zs = jax.lax.scan(body, z0, coef)
    return jnp.stack([s * u for s, u in zip(sigma, _unit_gust(zs))], -1), zs


def gust_force(
    gust_m_per_s: Float[Array, "*b"],
    airspeed_m_per_s: Float[Array, "*b"],
    k_load_n_per_m: Float[Array, "*b"],
    lever_arm_m: float,
    alpha_to_delta_ratio: float,
) -> Float[Array, "*b"]:
    """Gust load at the rod line, F_d = k_L r_h (C_hα/C_hδ) (w_g/V) [N] (PHYSICS §1.10).

    From H = q̄ S c (C_h0 + C_hα α + C_hδ δ) with Δα = w_g/V and k_L = -q̄ S c C_hδ / r_h²:
    F_d = -q̄ S c C_hα (w_g/V)/r_h = k_L r_h (C_hα/C_hδ)(w_g/V). Zero where V ≈ 0 (ground).
    """
    v = jnp.maximum(airspeed_m_per_s, 1.0)
    return jnp.where(airspeed_m_per_s > 1.0, k_load_n_per_m * lever_arm_m * alpha_to_delta_ratio * gust_m_per_s / v, 0.0)
