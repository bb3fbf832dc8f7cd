r"""Piston-seal wear → internal (cross-port) leakage, lower stiffness and stall force
(docs/model.md §3.7).

- **Wear** (Archard, as for PTFE-based seals: wear ∝ contact pressure × sliding distance): the
  piston seal is pressed on the bore by the pressure difference across it, p_c ≈ |p1 − p2| =
  |F|/A_p, so its radial wear over a flight is h_f = k_s Σ |F| |Δx| / A_p. The sum is the rod-end
  bearing work's without the bearing's lever: Σ |F| |Δx| = (r_h / R_b) W_b with W_b the usage
  measure ``bearing_work_nm`` (`ehsa_jax.faults.usage.bearing_work`: the active actuator's load
  F_A, the standby's damping force c_d |v|; R_b the bearing radius of `usage.CONSTANTS`, r_h the
  horn radius of the scenario), so h_{f+1} = h_f + (k_s r_h / (R_b A_p)) W_b (`wear_increment`).
  The seal's own squeeze (its contact pressure at zero Δp) is left out: it would add wear per
  metre of travel regardless of the load.
- **Leakage** (`gap_conductance`): the worn seal leaves an annular gap of height h over its land
  length L_s on the bore D_p; laminar flow through it (Merritt §3: Q = π D c³ Δp / (12 μ L)) adds
  K(h) = π D_p h³ / (12 μ L_s) to the piston's leakage conductance, at the viscosity μ of the
  fluid at 40 °C (the model's K_li is one number, not a function of temperature).
  ``hydraulics.leak_internal`` ← K_li,nom + K(h). The leakage flow K_li Δp bypasses the piston:
  under load the valve must open further to hold position (the loop's static stiffness falls
  where the integrator runs out), and at the current limit the valve's flow under load must
  feed the leakage, which lowers the stall force.
- **Failure** (`critical_wear`): the stall force at the current limit falls to the required stall
  load, 180 kN (docs/model.md §2, S1; A Δp = 196 kN): the stall pressure p_L solves
  Q_1(x_v, p_m + p_L/2, p_m − p_L/2) = K_li p_L with the model's own metering law at the spool
  position of the current limit (`stall_force`). 20.4 µm for the nominal pair (K_li ≈ 7e-12
  m³/(s Pa), 70 × the new seal's). It is a property of the unit (its valve's flow, its new
  seal's leakage): ``critical_source = "unit"`` computes it on each carrier.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .. import paths
from ..params import PairParams
from .base import AbstractFault
from .registry import FaultMode
from .usage import CONSTANTS as USAGE


@dataclass(frozen=True)
class SealGap:
    """The worn piston seal as an annular gap: bore D_p [m], land length L_s [m], fluid viscosity
    μ at 40 °C [Pa s] (ρ ν of the model's fluid at 40 °C: 989.5 kg/m³ × 10.29 cSt)."""

    bore_m: float = 0.09765
    land_m: float = 3.0e-3
    viscosity_pa_s: float = 1.019e-2

    def conductance_per_m3(self) -> float:
        """π D_p / (12 μ L_s) [m³/(s Pa) per m³ of gap height cubed]."""
        return math.pi * self.bore_m / (12.0 * self.viscosity_pa_s * self.land_m)


GAP = SealGap()
REQUIRED_STALL_N = 180.0e3
"""Required stall load of the actuator [N] (docs/model.md §2, S1)."""


def gap_conductance(wear_m, gap: SealGap = GAP):
    """Leakage conductance of the worn seal's gap, π D_p h³ / (12 μ L_s) [m³/(s Pa)]."""
    return gap.conductance_per_m3() * wear_m**3


def wear_increment(bearing_work_nm, wear_coeff, travel_scale):
    """Radial seal wear of one flight, k_s (r_h/(R_b A_p)) W_b [m]; ``travel_scale`` = r_h/(R_b A_p) [1/m²]."""
    return wear_coeff * travel_scale * bearing_work_nm


@functools.partial(jax.jit, static_argnums=(3, 4))
def _stall_pressure(params: PairParams, x_v, k_li, actuator: int, n_bisect: int):
    """p_L with Q_1(x_v, p_m + p_L/2, p_m − p_L/2) = K_li p_L, bisection on [0, p_s − p_r] [Pa]."""
    from ..model import hydraulics as hyd
    from ..responses import Conditions

    cond = Conditions()
    ap = jax.tree.map(lambda a: a[actuator], params.actuators)
    rho = hyd.density(params.fluid, cond.temp)
    nu = hyd.kinematic_viscosity(params.fluid, cond.temp)
    p_m = 0.5 * (cond.p_s + cond.p_r)

    def body(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        q1, _, _ = hyd.metering_flows(ap.metering, ap.hydraulics, x_v, p_m + 0.5 * mid, p_m - 0.5 * mid, cond.p_s,
                                      cond.p_r, ap.mode_valve.port_area, rho, nu)
        up = q1 > k_li * mid  # the valve still feeds more than the leakage: the root lies above
        return jnp.where(up, mid, lo), jnp.where(up, hi, mid)

    lo, hi = jax.lax.fori_loop(0, n_bisect, body, (jnp.zeros((), params.dtype), jnp.asarray(cond.p_s - cond.p_r, params.dtype)))
    return 0.5 * (lo + hi)


def stall_force(params: PairParams, extra_leak, actuator: int = 0, n_bisect: int = 60) -> float:
    """Stall force at the current limit of ``actuator`` with ``extra_leak`` [m³/(s Pa)] added to its
    piston leakage [N] (module doc): the steady spool position at the current limit
    (`ehsa_jax.responses.valve_static`), then p_L by bisection on [0, p_s − p_r]."""
    from ..responses import valve_static

    x_v, _ = valve_static(params, jnp.reshape(params.controller.current_limit, (1,)), actuator=actuator)
    k_li = params.actuators.hydraulics.leak_internal[actuator] + extra_leak
    p_l = _stall_pressure(params, x_v[0], jnp.asarray(k_li, params.dtype), actuator, n_bisect)
    return float(p_l * params.actuators.hydraulics.piston_area[actuator])


def critical_wear(params: PairParams, actuator: int = 0, required_n: float = REQUIRED_STALL_N,
                  gap: SealGap = GAP) -> float:
    """The seal wear h at which the stall force of ``actuator`` falls to ``required_n`` (module doc)
    [m]: the extra leakage K at which `stall_force` meets the requirement (bisection in log K), then
    h = (K / (π D_p / (12 μ L_s)))^(1/3). **Raises:** ``ValueError`` where the new unit is already
    below the requirement."""
    from ..responses import valve_static

    if stall_force(params, 0.0, actuator) <= required_n:
        raise ValueError(f"the new unit's stall force is not above the required {required_n} N")
    x_v = valve_static(params, jnp.reshape(params.controller.current_limit, (1,)), actuator=actuator)[0][0]
    k0 = float(params.actuators.hydraulics.leak_internal[actuator])
    area = float(params.actuators.hydraulics.piston_area[actuator])
    lo, hi = math.log(1e-15), math.log(1e-9)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        f = area * float(_stall_pressure(params, x_v, jnp.asarray(k0 + math.exp(mid), params.dtype), actuator, 60))
        lo, hi = (mid, hi) if f > required_n else (lo, mid)
    k = math.exp(0.5 * (lo + hi))
    return float((k / gap.conductance_per_m3()) ** (1.0 / 3.0))


class SealWear(AbstractFault):
    """Piston-seal wear of one aircraft's two actuators (module doc).

    ``wear_coeff`` k_s [m³/(N m)] and ``travel_scale`` r_h/(R_b A_p) [1/m²] per unit.
    """

    present: Bool[Array, "*a 2"]
    onset_flight: Int[Array, "*a 2"]
    size0: Float[Array, "*a 2"]
    critical: Float[Array, "*a 2"]
    wear_coeff: Float[Array, "*a 2"]
    travel_scale: Float[Array, "*a 2"]

    field: ClassVar[str] = "seal_wear_m"
    measure: ClassVar[str] = "bearing"
    failure_fraction: ClassVar[float] = 1.0
    max_size: ClassVar[float] = 45.0e-6  # the range of hydraulics.leak_internal (1e-10) at the default gap

    @classmethod
    def unit_critical(cls, params: PairParams, actuator: int) -> float:
        """`critical_wear` of this unit [m]."""
        return critical_wear(params, actuator)

    def growth(self, size, usage):
        return size + wear_increment(usage["bearing_work_nm"], self.wear_coeff, self.travel_scale)

    @classmethod
    def effect(cls, params: PairParams, size):
        """``hydraulics.leak_internal`` ← K_li,nom + π D_p h³ / (12 μ L_s) (`gap_conductance`)."""
        path = "actuator.hydraulics.leak_internal"
        return paths.set(params, path, paths.get(params, path) + gap_conductance(size))

    @classmethod
    def sample(cls, key, spec, present, dtype):
        c = spec.constants
        k_on, k_h0, k_k = jax.random.split(key, 3)
        sigma = math.log(c["wear_coeff_spread"])
        scale = c["horn_radius_m"] / (USAGE.bearing_radius_m * c["piston_area_m2"])
        return cls(
            present=present,
            onset_flight=jax.random.randint(k_on, (2,), spec.onset_min, spec.onset_max + 1, jnp.int32),
            size0=jax.random.uniform(k_h0, (2,), dtype, c["size0_min_m"], c["size0_max_m"]),
            critical=jnp.full((2,), c["critical_m"], dtype),
            wear_coeff=(c["wear_coeff"] * jnp.exp(sigma * jax.random.normal(k_k, (2,), dtype))).astype(dtype),
            travel_scale=jnp.full((2,), scale, dtype),
        )


DEFAULTS: dict[str, tuple[float, float, float, str]] = {
    "size0_min_m": (0.5e-6, 0.0, 1.0e-5, "seal wear at onset, uniform in [min, max] [m]"),
    "size0_max_m": (2.0e-6, 0.0, 1.0e-5, "[m]"),
    "wear_coeff": (1.8e-15, 1.0e-19, 1.0e-10, "median Archard coefficient k_s of the seal [m^3/(N m)]"),
    "wear_coeff_spread": (1.32, 1.0, 10.0, "geometric std of k_s (lognormal, exp(sigma)) [-]"),
    "piston_area_m2": (5.71e-3, 1.0e-4, 0.1, "piston area A_p [m^2]"),
    "horn_radius_m": (0.155, 0.01, 1.0, "horn radius r_h of the scenario (loads.lever_arm_m) [m]"),
    "critical_m": (20.4e-6, 1.0e-6, 45.0e-6, "wear at which the nominal pair's stall force falls to 180 kN "
                   "(critical_wear); every unit's unless critical_source = \"unit\" [m]"),
}


def law_constants(constants) -> dict:
    """The fleet's known constants of the law (`ehsa_jax.phm.usage_laws`): the critical wear of the
    table [m] and the failure fraction."""
    c = dict(constants)
    return dict(critical=float(c["critical_m"]), fraction=SealWear.failure_fraction)


def rate_table(usage, k: dict, grid_pct):
    r"""Each flight's rate 100 W_f / h_c [% per unit of θ = k_s r_h/(R_b A_p)] from the on-board bearing
    work ``(F,)`` [N m]. **Returns:** ``(grid (1,), table (F, 1))``."""
    del grid_pct
    w = np.asarray(usage["ob_bearing_work_nm"], float)
    return np.ones(1), (100.0 * w / k["critical"])[:, None]


MODE = FaultMode(
    name="seal_leakage", law=SealWear, defaults=DEFAULTS, pct_name="seal_wear", critical_source="constant",
    law_constants=law_constants, rate_table=rate_table,
)
"""The piston-seal wear (`ehsa_jax.faults.registry`); no paper figures (the paper does not model it).
Its critical size defaults to the nominal pair's, as the other wear mode's."""
