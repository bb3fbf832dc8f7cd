r"""Feedback-spring crack: Paris-law fatigue growth and the compliance of the cracked blade
(the paper §11.4; docs/model.md §3.1).

The feedback spring is a cantilever blade (width b, thickness h, free length L_s from the
armature to the spool ball) loaded at the ball by the spring force F_fb; the crack is a single
edge crack of depth a at the root, where the bending moment M = F_fb L_s is largest.

- Stress intensity (Tada, single-edge crack in pure bending, 0.5 % for any α = a/h < 1):
  K = F(α) σ sqrt(π a),  σ = 6 M/(b h²),
  F(α) = sqrt(2/(πα) tan(πα/2)) [0.923 + 0.199 (1 − sin(πα/2))⁴] / cos(πα/2).
- Compliance at the ball (energy release rate G = K²/E = (P²/2b) dC/da):
  C(a) = C0 + (72 π L_s²/(E b h⁴)) ∫0^a F(a'/h)² a' da',  C0 = 4 L_s³/(E b h³), k_w(a) = 1/C(a);
  relative to the uncracked blade C(a)/C0 = 1 + 18 π (h/L_s) ∫0^α F(α')² α' dα' (`compliance_ratio`).
- Geometry consistent with the nominal k_w = 248 N/m: b = 1 mm, h = 0.4 mm, E = 193 GPa give
  L_s = (E b h³/(4 k_w))^(1/3) = 23.2 mm (`BLADE`).
- Spring moment per ampere: at steady state the jet sits at null and the torque balance gives
  F_fb ≈ K_t i / r_f, so M = (L_s K_t / r_f) i (`moment_per_amp`). The moment cycles are the
  rainflow cycles of the active valve's current (`ehsa_jax.faults.usage`).
- Growth da/dN = C ΔK^m for ΔK ≥ ΔK_th (ΔK in MPa√m), summed over the flight's rainflow bins,
  integrated over the flight by RK4 in the flight fraction (`paris_growth`), so the acceleration
  of the growth inside a flight is followed.
- Constants: m = 3, ΔK_th = 1 MPa√m; C is a calibration constant (the textbook austenitic value
  gives lives far beyond the airframe's at these stresses): the default median C = 1e-9 m/cycle
  (ΔK in MPa√m, lognormal CV 30 %) takes a crack from 12.5 µm to 0.3 a_c in ≈ 55 flights of the
  default 5-h scenario (35 from 20 µm, 127 from 5 µm), mostly on the large commands, and the growth
  accelerates towards the end as the paper describes.
- Critical depth a_c: plastic collapse of the ligament under the peak moment (at the current
  limit), 6 M_max/(b (h − a_c)²) = R_m (`critical_depth`); failure declared at 0.3 a_c (paper).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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


@dataclass(frozen=True)
class Blade:
    """Feedback-spring blade: width b, thickness h [m], modulus E [Pa], nominal stiffness [N/m]."""

    width_m: float = 1.0e-3
    thickness_m: float = 0.40e-3
    modulus_pa: float = 193.0e9
    k_w_nominal_n_per_m: float = 248.0
    lever_r_f_m: float = 0.025  # r_f, pivot to spool ball [m]
    k_t_nominal_nm_per_a: float = 0.7714  # K_t of the nominal torque motor at 40 °C [N m/A]

    @property
    def length_m(self) -> float:
        """L_s = (E b h³ / (4 k_w))^(1/3) [m]."""
        return (self.modulus_pa * self.width_m * self.thickness_m**3 / (4.0 * self.k_w_nominal_n_per_m)) ** (1.0 / 3.0)

    @property
    def moment_per_amp(self) -> float:
        """Spring moment at the root per ampere of servo current, L_s K_t / r_f [N m/A]."""
        return self.length_m * self.k_t_nominal_nm_per_a / self.lever_r_f_m


BLADE = Blade()

_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


def geometry_factor(alpha):
    """Tada's F(α) for a single-edge crack in pure bending [-] (module doc)."""
    t = 0.5 * jnp.pi * alpha
    return jnp.sqrt(2.0 / (jnp.pi * alpha) * jnp.tan(t)) * (0.923 + 0.199 * (1.0 - jnp.sin(t)) ** 4) / jnp.cos(t)


def compliance_ratio(crack_m, blade: Blade = BLADE):
    r"""C(a)/C0 = 1 + 18 π (h/L_s) ∫0^α F(α')² α' dα' [-] (24-point Gauss-Legendre; a ≥ 0)."""
    alpha = jnp.clip(crack_m / blade.thickness_m, 0.0, 0.95)
    nodes = (1,) * jnp.ndim(alpha) + (-1,)  # explicit broadcast over alpha's axes (strict rank promotion)
    x = jnp.asarray(_GL_X, jnp.result_type(alpha)).reshape(nodes)
    w = jnp.asarray(_GL_W, jnp.result_type(alpha)).reshape(nodes)
    s = 0.5 * alpha[..., None] * (x + 1.0)
    # F(α)² α → 1.2544 α as α → 0: guard α' = 0 (never a node, but α may be 0).
    s_safe = jnp.maximum(s, 1e-12)
    integrand = geometry_factor(s_safe) ** 2 * s_safe
    integral = 0.5 * alpha * jnp.sum(w * integrand, axis=-1)
    return 1.0 + 18.0 * jnp.pi * (blade.thickness_m / blade.length_m) * integral


def stiffness_ratio(crack_m, blade: Blade = BLADE):
    """k_w(a)/k_w(0) = C0/C(a) [-]."""
    return 1.0 / compliance_ratio(crack_m, blade)


def stress_intensity_mpa(crack_m, moment_nm, blade: Blade = BLADE):
    """K = F(a/h) · 6 M/(b h²) · sqrt(π a) [MPa√m] (moment M or a moment range ΔM → ΔK)."""
    a = jnp.maximum(crack_m, 1e-12)
    sigma = 6.0 * moment_nm / (blade.width_m * blade.thickness_m**2)
    return geometry_factor(a / blade.thickness_m) * sigma * jnp.sqrt(jnp.pi * a) * 1e-6


def critical_depth(moment_max_nm: float, flow_stress_pa: float, blade: Blade = BLADE) -> float:
    """a_c from plastic collapse of the ligament, 6 M_max/(b (h − a_c)²) = R_m [m]."""
    ligament = math.sqrt(6.0 * moment_max_nm / (blade.width_m * flow_stress_pa))
    return blade.thickness_m - ligament


def paris_growth(a0, counts, range_sum_a, paris_c, paris_m: float, dk_th_mpa: float, n_sub: int = 4,
                 delta_k=None, blade: Blade = BLADE):
    r"""Crack depth after one flight of cycles, da/dN = C ΔK^m for ΔK ≥ ΔK_th [m].

    The flight's cycles (``counts`` per range bin, mean current range ``range_sum_a / counts``
    [A]) are spread uniformly over the flight: da/ds = Σ_b n_b C ΔK_b(a)^m [m per flight],
    integrated over s ∈ [0, 1] by ``n_sub`` RK4 steps. ``paris_c`` [m/cycle with ΔK in MPa√m].
    ``delta_k(a, ΔM)`` overrides the stress-intensity range (tests); default `stress_intensity_mpa`.
    """
    dk_fn = (lambda a, dm: stress_intensity_mpa(a, dm, blade)) if delta_k is None else delta_k
    dm = jnp.where(counts > 0, range_sum_a / jnp.where(counts > 0, counts, 1.0), 0.0) * blade.moment_per_amp

    def rate(a):
        dk = dk_fn(a[..., None], dm)
        return jnp.sum(jnp.where(dk >= dk_th_mpa, counts * paris_c[..., None] * dk**paris_m, 0.0), axis=-1)

    h = 1.0 / n_sub

    def rk4(a, _):
        k1 = rate(a)
        k2 = rate(a + 0.5 * h * k1)
        k3 = rate(a + 0.5 * h * k2)
        k4 = rate(a + h * k3)
        return a + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4), None

    a, _ = jax.lax.scan(rk4, a0, None, length=n_sub)
    return a


class SpringCrack(AbstractFault):
    """Feedback-spring crack of one aircraft's two valves (module doc), leaves ``(2,)``.

    ``paris_c`` Paris coefficient C per valve [m/cycle, ΔK in MPa√m]; ``paris_m``, ``dk_th_mpa``
    exponent and threshold [MPa√m] (the same for every unit).
    """

    present: Bool[Array, "*a 2"]
    onset_flight: Int[Array, "*a 2"]
    size0: Float[Array, "*a 2"]
    critical: Float[Array, "*a 2"]
    paris_c: Float[Array, "*a 2"]
    paris_m: float = eqx.field(static=True, default=3.0)
    dk_th_mpa: float = eqx.field(static=True, default=1.0)

    field: ClassVar[str] = "crack_m"
    measure: ClassVar[str] = "spring"
    failure_fraction: ClassVar[float] = 0.3
    max_size: ClassVar[float] = 0.9 * BLADE.thickness_m

    def growth(self, size, usage):
        a = paris_growth(size, usage["spring_cycles"], usage["spring_range_sum_a"], self.paris_c, self.paris_m,
                         self.dk_th_mpa)
        # Past plastic collapse the blade is broken: hold the depth at a_c.
        return jnp.minimum(a, self.critical)

    @classmethod
    def effect(cls, params: PairParams, size):
        """k_w ← k_w · k_w(a)/k_w(0) (`stiffness_ratio`)."""
        path = "actuator.first_stage.k_w"
        return paths.set(params, path, paths.get(params, path) * stiffness_ratio(size))

    @classmethod
    def sample(cls, key, spec, present, dtype):
        c = spec.constants
        k_on, k_a0, k_c = jax.random.split(key, 3)
        a_c = critical_depth(BLADE.moment_per_amp * c["current_limit_a"], c["flow_stress_pa"])
        sigma = math.sqrt(math.log1p(c["paris_c_cv"] ** 2))
        return cls(
            present=present,
            onset_flight=jax.random.randint(k_on, (2,), spec.onset_min, spec.onset_max + 1, jnp.int32),
            size0=jax.random.uniform(k_a0, (2,), dtype, c["size0_min_m"], c["size0_max_m"]),
            critical=jnp.full((2,), a_c, dtype),
            paris_c=(c["paris_c"] * jnp.exp(sigma * jax.random.normal(k_c, (2,), dtype) - 0.5 * sigma**2)).astype(dtype),
            paris_m=float(c["paris_m"]), dk_th_mpa=float(c["dk_th_mpa"]),
        )


DEFAULTS: dict[str, tuple[float, float, float, str]] = {
    "size0_min_m": (5.0e-6, 1.0e-7, 1.0e-4, "initial crack depth, uniform in [min, max] [m]"),
    "size0_max_m": (20.0e-6, 1.0e-7, 1.0e-4, "[m]"),
    "paris_c": (1.0e-9, 1.0e-14, 1.0e-4, "median Paris coefficient C [m/cycle, ΔK in MPa√m]: ≈ 55 flights from 12.5 µm to 0.3 a_c"),
    "paris_c_cv": (0.3, 0.0, 2.0, "unit-to-unit coefficient of variation of C (lognormal) [-]"),
    "paris_m": (3.0, 1.0, 6.0, "Paris exponent m [-]"),
    "dk_th_mpa": (1.0, 0.0, 10.0, "threshold ΔK_th [MPa√m]"),
    "flow_stress_pa": (1.2e9, 1.0e8, 3.0e9, "R_m of the blade for the ligament collapse [Pa]"),
    "current_limit_a": (8.0e-3, 1.0e-4, 0.1, "servo current limit: the peak spring moment [A]"),
}


def law_constants(constants) -> dict:
    """The fleet's known constants of the law (`ehsa_jax.phm.usage_laws`): a_c [m] from the table's
    flow stress and current limit (`critical_depth`), the failure fraction, m and ΔK_th [MPa√m]."""
    c = dict(constants)
    a_c = critical_depth(BLADE.moment_per_amp * c["current_limit_a"], c["flow_stress_pa"])
    return dict(critical=float(a_c), fraction=SpringCrack.failure_fraction, paris_m=float(c["paris_m"]),
                dk_th_mpa=float(c["dk_th_mpa"]))


def rate_table(usage, k: dict, grid_pct):
    r"""Each flight's rate at the sizes ``grid_pct`` (G,) [%]: (100/a_c) Σ_b n_b ΔK_b(a)^m 1[ΔK_b ≥ ΔK_th]
    with a = s a_c/100, from the on-board rainflow bins (counts, range sums [A]) ``(F, B)``
    (one Euler step per flight: the law's own RK4 in the flight fraction differs by < 1e-3 of a
    flight's growth at these rates). **Returns:** ``(grid (G,), table (F, G))``."""
    counts = np.asarray(usage["ob_spring_cycles"], float)
    sums = np.asarray(usage["ob_spring_range_sum_a"], float)
    dm = np.where(counts > 0, sums / np.where(counts > 0, counts, 1.0), 0.0) * BLADE.moment_per_amp  # (F, B)
    grid = np.asarray(grid_pct)
    a = grid * k["critical"] / 100.0
    dk = np.asarray(stress_intensity_mpa(jnp.asarray(a)[None, :, None], jnp.asarray(dm)[:, None, :]))  # (F, G, B)
    rate = np.sum(np.where(dk >= k["dk_th_mpa"], counts[:, None, :] * dk ** k["paris_m"], 0.0), axis=-1)
    return grid, 100.0 / k["critical"] * rate


MODE = FaultMode(
    name="crack", law=SpringCrack, defaults=DEFAULTS, pct_name="crack",
    targets=dict(detection_size_pct=15.3, ra_mean=0.88, cra=0.845, ph_fh=44.0),
    law_constants=law_constants, rate_table=rate_table,
)
"""The feedback-spring crack (`ehsa_jax.faults.registry`); the paper's figures: §11.4."""
