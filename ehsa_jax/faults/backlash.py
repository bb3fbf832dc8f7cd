r"""Rod-end spherical-bearing wear → backlash (the paper §11.7; docs/model.md §3.4).

Archard: dV = k_s F ds, so the wear depth of the liner is dh = k_s p ds with p = F/(D_b W_b) and
ds = R_b |dψ|: over a flight h grows by (k_s/(D_b W_b)) Σ |F| R_b |Δψ| (the usage measure
``bearing_work_nm``, `ehsa_jax.faults.usage.bearing_work`: load × bearing rotation from the usage
track). Radial wear shows as diametral clearance, the free play at the rod end B = B0 + 2h
(``mechanics.backlash`` ← B_nom + B). Failure at the backlash limit 0.3 mm (docs/model.md §0).
The wear coefficient is lognormal from unit to unit; its default median and scatter put the lives
(from onset to the limit) between ≈ 8,000 and 20,000 flight hours (the two ends the paper tests),
which needs a median k_s ≈ 8e-15 m³/(N m) (about 4,600 N m of bearing work per actuator and flight
with the default scenario), at the top of the dry-liner data of docs/model.md §3.4 (≤ 5.5e-15):
the anomalous wear (contaminated or damaged liner) the paper describes. The geometric spread 1.32
puts 90 % of the lives in [8,000, 20,000] FH.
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


def wear_increment(bearing_work_nm, wear_coeff, bearing_area_m2):
    """Free-play increment of one flight 2h = 2 k_s Σ|F| R_b |Δψ| / (D_b W_b) [m]."""
    return 2.0 * wear_coeff * bearing_work_nm / bearing_area_m2


class RodEndWear(AbstractFault):
    """Rod-end bearing wear of one aircraft's two actuators (module doc).

    ``wear_coeff`` k_s [m³/(N m)] and ``bearing_area_m2`` D_b W_b [m²] per unit.
    """

    present: Bool[Array, "*a 2"]
    onset_flight: Int[Array, "*a 2"]
    size0: Float[Array, "*a 2"]
    critical: Float[Array, "*a 2"]
    wear_coeff: Float[Array, "*a 2"]
    bearing_area_m2: Float[Array, "*a 2"]

    field: ClassVar[str] = "backlash_m"
    measure: ClassVar[str] = "bearing"
    failure_fraction: ClassVar[float] = 1.0
    max_size: ClassVar[float] = 4.0e-3

    def growth(self, size, usage):
        return size + wear_increment(usage["bearing_work_nm"], self.wear_coeff, self.bearing_area_m2)

    @classmethod
    def effect(cls, params: PairParams, size):
        """``mechanics.backlash`` ← B_nom + B."""
        path = "actuator.mechanics.backlash"
        return paths.set(params, path, paths.get(params, path) + size)

    @classmethod
    def sample(cls, key, spec, present, dtype):
        c = spec.constants
        k_on, k_b0, k_k = jax.random.split(key, 3)
        sigma = math.log(c["wear_coeff_spread"])
        return cls(
            present=present,
            onset_flight=jax.random.randint(k_on, (2,), spec.onset_min, spec.onset_max + 1, jnp.int32),
            size0=jax.random.uniform(k_b0, (2,), dtype, c["size0_min_m"], c["size0_max_m"]),
            critical=jnp.full((2,), c["limit_m"], dtype),
            wear_coeff=(c["wear_coeff"] * jnp.exp(sigma * jax.random.normal(k_k, (2,), dtype))).astype(dtype),
            bearing_area_m2=jnp.full((2,), c["bearing_diameter_m"] * c["bearing_width_m"], dtype),
        )


DEFAULTS: dict[str, tuple[float, float, float, str]] = {
    "size0_min_m": (0.0, 0.0, 1.0e-4, "initial free play from wear at onset, uniform in [min, max] [m]"),
    "size0_max_m": (10.0e-6, 0.0, 1.0e-4, "[m]"),
    "wear_coeff": (8.2e-15, 1.0e-18, 1.0e-10, "median Archard coefficient k_s [m^3/(N m)]"),
    "wear_coeff_spread": (1.32, 1.0, 10.0, "geometric std of k_s (lognormal, exp(sigma)) [-]"),
    "bearing_diameter_m": (0.032, 0.01, 0.1, "ball diameter D_b [m]"),
    "bearing_width_m": (0.020, 0.005, 0.1, "liner width W_b [m]"),
    "limit_m": (0.3e-3, 1.0e-5, 2.0e-3, "backlash limit (docs/model.md §0) [m]"),
}


def law_constants(constants) -> dict:
    """The fleet's known constants of the law (`ehsa_jax.phm.usage_laws`): the backlash limit [m]
    and the failure fraction."""
    c = dict(constants)
    return dict(critical=float(c["limit_m"]), fraction=RodEndWear.failure_fraction)


def rate_table(usage, k: dict, grid_pct):
    r"""Each flight's rate 100 W_f / B_c [% per unit of θ = 2 k_s/(D_b W_b)] from the on-board bearing
    work ``(F,)`` [N m]. **Returns:** ``(grid (1,), table (F, 1))``."""
    del grid_pct
    w = np.asarray(usage["ob_bearing_work_nm"], float)
    return np.ones(1), (100.0 * w / k["critical"])[:, None]


MODE = FaultMode(
    name="backlash", law=RodEndWear, defaults=DEFAULTS, pct_name="backlash",
    targets=dict(detection_size_pct=8.7, ra_mean=0.74, cra=0.866, ph_fh=500.0),
    law_constants=law_constants, rate_table=rate_table,
)
"""The rod-end wear (`ehsa_jax.faults.registry`); the paper's figures: §11.7."""
