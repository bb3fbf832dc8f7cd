r"""Erosive wear of the servo-valve spool's metering edges → null leakage and pressure-gain loss
(docs/model.md §3.6).

- **Erosion** (Finnie's erosion of ductile metal; the contaminant wear of servo-valve metering
  edges, Fitch): the particles the fluid carries through a metering orifice erode its edge, the
  volume removed proportional to the mass of particles that pass, dV_e = ε c_m dV (ε: volume of
  edge removed per mass of particles passed [m³/kg], the share of particles that strike the edge
  and the velocity dependence at the orifice's jet velocity lumped in it; c_m the particles' mass
  concentration [kg/m³]).
- **Geometry**: rounding a square edge of width w to the radius r removes (1 − π/4) r² w, and every
  volume the valve passes crosses two of its four edges (P→A and B→T, or P→B and A→T; the null
  leakage crosses all four in two paths), so each edge passes half the valve's volume on average:

      r_{f+1}² = r_f² + K [V_f + q_0 (c_eff(r_f)/c_0) T_f],   K = ε c_m / (2 (1 − π/4) w)

  with V_f the volume through the open edges (A_p × the flight's rod travel on the active valve;
  the standby valve's ports are blocked) and T_f the time the valve is pressurised (both valves),
  the usage measures ``valve_volume_m3`` and ``valve_on_s`` (`ehsa_jax.faults.usage.valve_flow`),
  and q_0 the null leakage of the new nominal valve of clearance c_0, which grows with the wear as
  the effective clearance (the wear feeds itself through the leakage; one explicit step per flight,
  the growth of one flight being < 1e-3 of the radius). For constant usage without the leakage
  term, r_n = √(r_0² + n K V) (`radius_after`).
- **Effect** (`effective_clearance`): the sleeve's port edge stays sharp; its corner at the radial
  clearance c_r faces the rounded spool edge, whose nearest point at zero opening lies
  √(r² + (c_r + r)²) − r away. That distance replaces c_r in the model's orifice law (docs/model.md
  §1.5: the clearance term is the null leakage), so the null leakage grows as c_eff/c_r and the
  pressure gain (blocked Δp per current near null) falls (31.6 % p_s per % rated current at 5 µm,
  19.5 % at 10 µm). Far from null the opening, and with it the flow gain, is unchanged.
  ``metering.clearance`` ← c_eff(c_r, r).
- **Failure** (`critical_radius`): the null leakage reaches `LEAK_RATIO` (2) × the new valve's,
  an overhaul rejection limit [EST] (the pressure gain is then 19.5 % p_s per %, below the 30 % of
  the servo-valve requirement, docs/model.md §2): c_eff = k c_r, hence in closed form r_c =
  c_r [(k − 1) + √((k − 1)² + k² − 1)] = 3 c_r for k = 2 (15 µm for the nominal 5 µm). A property
  of the unit (its own clearance, 3.5-7 µm in the tolerance band): ``critical_source = "unit"``
  by default, as the criterion is the unit's own leakage; ``"constant"`` gives every unit that of
  the table's ``clearance_m``.
"""

from __future__ import annotations

import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .. import paths
from ..params import PairParams
from .base import AbstractFault
from .registry import FaultMode

CORNER = 1.0 - math.pi / 4.0
"""Area removed from a square corner rounded to unit radius [-]."""
LEAK_RATIO = 2.0
"""Null leakage at failure over the new valve's [-] (module doc)."""


def effective_clearance(clearance_m, radius_m):
    """Distance from the sharp sleeve edge to the spool edge rounded to ``radius_m`` at zero opening,
    √(r² + (c_r + r)²) − r [m] (module doc), increasing in r; written c_r + r²/(√(r² + (c_r + r)²) +
    r + c_r), which is exactly ``clearance_m`` at r = 0 (a pair without wear keeps its parameters
    bit for bit)."""
    s = clearance_m + radius_m
    return clearance_m + radius_m**2 / (jnp.sqrt(radius_m**2 + s * s) + s)


def critical_radius(clearance_m: float, leak_ratio: float) -> float:
    """The edge radius at which the effective clearance, and with it the null leakage, is
    ``leak_ratio`` k times the new valve's: r = c [(k − 1) + √((k − 1)² + k² − 1)] [m] (the root of
    `effective_clearance` = k c). **Raises:** ``ValueError`` where k ≤ 1."""
    k = float(leak_ratio)
    if k <= 1.0:
        raise ValueError(f"leak_ratio = {k}: must exceed 1 (the new valve's leakage)")
    return float(clearance_m) * ((k - 1.0) + math.sqrt((k - 1.0) ** 2 + k * k - 1.0))


def radius_after(r0, volume_m3, coeff):
    """r = √(r_0² + K V) [m]: the edge radius after passing ``volume_m3`` from ``r0``."""
    return jnp.sqrt(r0**2 + coeff * volume_m3)


def flight_volume(radius_m, volume_m3, on_s, null_leak_m3_s, clearance_m):
    """The volume one edge pair passes in a flight, V_f + q_0 (c_eff(r)/c_0) T_f [m³] (module doc)."""
    return volume_m3 + null_leak_m3_s * effective_clearance(clearance_m, radius_m) / clearance_m * on_s


class SpoolEdgeWear(AbstractFault):
    """Metering-edge erosion of one aircraft's two servo-valves (module doc).

    ``coeff`` K = ε c_m / (2 (1 − π/4) w) [1/m], ``null_leak_m3_s`` q_0 [m³/s] and ``clearance_m``
    c_0 [m] per unit.
    """

    present: Bool[Array, "*a 2"]
    onset_flight: Int[Array, "*a 2"]
    size0: Float[Array, "*a 2"]
    critical: Float[Array, "*a 2"]
    coeff: Float[Array, "*a 2"]
    null_leak_m3_s: Float[Array, "*a 2"]
    clearance_m: Float[Array, "*a 2"]

    field: ClassVar[str] = "edge_radius_m"
    measure: ClassVar[str] = "valve"
    failure_fraction: ClassVar[float] = 1.0
    max_size: ClassVar[float] = 50.0e-6

    @classmethod
    def unit_critical(cls, params: PairParams, actuator: int) -> float:
        """`critical_radius` of this unit's own clearance [m]."""
        return critical_radius(float(params.actuators.metering.clearance[actuator]), LEAK_RATIO)

    def growth(self, size, usage):
        v = flight_volume(size, usage["valve_volume_m3"], usage["valve_on_s"], self.null_leak_m3_s, self.clearance_m)
        return radius_after(size, v, self.coeff)

    @classmethod
    def effect(cls, params: PairParams, size):
        """``metering.clearance`` ← √(r² + (c_r + r)²) − r (`effective_clearance`)."""
        path = "actuator.metering.clearance"
        return paths.set(params, path, effective_clearance(paths.get(params, path), size))

    @classmethod
    def sample(cls, key, spec, present, dtype):
        c = spec.constants
        k_on, k_r0, k_e = jax.random.split(key, 3)
        sigma = math.log(c["erosion_spread"])
        coeff = c["erosion_ratio_m3_per_kg"] * c["contamination_kg_m3"] / (2.0 * CORNER * c["port_width_m"])
        return cls(
            present=present,
            onset_flight=jax.random.randint(k_on, (2,), spec.onset_min, spec.onset_max + 1, jnp.int32),
            size0=jax.random.uniform(k_r0, (2,), dtype, c["size0_min_m"], c["size0_max_m"]),
            critical=jnp.full((2,), critical_radius(c["clearance_m"], LEAK_RATIO), dtype),
            coeff=(coeff * jnp.exp(sigma * jax.random.normal(k_e, (2,), dtype))).astype(dtype),
            null_leak_m3_s=jnp.full((2,), c["null_leak_m3_s"], dtype),
            clearance_m=jnp.full((2,), c["clearance_m"], dtype),
        )


DEFAULTS: dict[str, tuple[float, float, float, str]] = {
    "size0_min_m": (0.5e-6, 0.0, 1.0e-5, "edge radius from erosion at onset, uniform in [min, max] [m]"),
    "size0_max_m": (1.5e-6, 0.0, 1.0e-5, "[m]"),
    "erosion_ratio_m3_per_kg": (1.2e-12, 1.0e-20, 1.0e-6, "median ε: edge volume eroded per mass of particles "
                                "passed [m^3/kg] (calibrated: docs/model.md §3.6)"),
    "erosion_spread": (1.32, 1.0, 10.0, "geometric std of ε (lognormal, exp(sigma)) [-]"),
    "contamination_kg_m3": (1.0e-3, 1.0e-6, 0.1, "particle mass concentration c_m of the fluid [kg/m^3] "
                            "(1 mg/L) [EST]"),
    "port_width_m": (9.33e-3, 1.0e-4, 0.1, "port width w of a metering edge [m]"),
    "null_leak_m3_s": (1.22e-5, 0.0, 1.0e-3, "null leakage q_0 of the new nominal valve at 35 MPa [m^3/s]"),
    "clearance_m": (5.0e-6, 1.0e-6, 1.5e-5, "radial clearance c_0 of the new nominal valve; with critical_source = "
                    "\"constant\" every unit's critical radius is that of this clearance, 3 c_0 (critical_radius) [m]"),
}


def law_constants(constants) -> dict:
    """The fleet's known constants of the law (`ehsa_jax.phm.usage_laws`): the failure fraction, the
    nominal valve's critical radius [m], its null leakage q_0 [m³/s] and clearance c_0 [m] (the unit's
    critical radius is absorbed by its θ)."""
    c = dict(constants)
    return dict(fraction=SpoolEdgeWear.failure_fraction, critical=critical_radius(c["clearance_m"], LEAK_RATIO),
                null_leak_m3_s=float(c["null_leak_m3_s"]), clearance_m=float(c["clearance_m"]))


def rate_table(usage, k: dict, grid_pct):
    r"""Each flight's rate at the sizes ``grid_pct`` (G,) [%]: in s = 100 r/r_c the law reads
    d(s²) = (100/r_c)² K V_f, so ds = 100² V_f(s) / (2 s) per unit of θ = K/r_c² [1/m⁴] (one Euler step
    per flight), V_f(s) = V_f + q_0 (c_eff(r)/c_0) T_f with r = s r_c/100 at the nominal critical
    radius, from the on-board volume ``(F,)`` [m³] and pressurised time ``(F,)`` [s].
    **Returns:** ``(grid (G,), table (F, G))``."""
    v = np.asarray(usage["ob_valve_volume_m3"], float)
    t = np.asarray(usage["ob_valve_on_s"], float)
    grid = np.asarray(grid_pct, float)
    r = grid * k["critical"] / 100.0
    vf = np.asarray(flight_volume(jnp.asarray(r)[None, :], v[:, None], t[:, None], k["null_leak_m3_s"], k["clearance_m"]))
    return grid, 1.0e4 * vf / (2.0 * grid[None, :])


MODE = FaultMode(name="spool_wear", law=SpoolEdgeWear, defaults=DEFAULTS, pct_name="edge_radius",
                 critical_source="unit", law_constants=law_constants, rate_table=rate_table)
"""The metering-edge erosion (`ehsa_jax.faults.registry`); no paper figures (the paper does not model
it). Its critical size is each unit's own by default: the criterion is the unit's own leakage."""
