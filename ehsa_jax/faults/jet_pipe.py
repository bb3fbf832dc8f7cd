r"""Jet-pipe distortion by gust loads → null bias (the paper §11.6; docs/model.md §3.3).

A gust that loads the actuator above a threshold F_th bends the jet pipe permanently, always to
the same side (a small construction flaw): each exceedance adds Δx_j0 = ⟨F − F_th⟩/k_jp with
⟨F − F_th⟩ the peak excess of the gust load over the exceedance (`ehsa_jax.faults.usage.
exceedance_excess`, interpolated on its log-spaced grid of thresholds). The offset shifts the
valve's null: the loop must hold a null-bias current i_nb (`null_bias_current`, from the model's
steady valve) which the integrator supplies; failure is declared when |i_nb| reaches the
integrator authority ``controller.integ_limit`` (4 mA), at the offset `critical_offset` (≈ 21 µm
for the nominal pair, inside the 30.5 µm nozzle stop and the ±100 µm range of ``x_j0``).
"""

from __future__ import annotations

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
from .usage import GUST_THRESHOLD_GRID_N


def flight_offset(excess_n, threshold_n, compliance_k):
    """Δx_j0 of one flight, Σ⟨F − F_th⟩ / k_jp, the sum interpolated in log F_th [m]."""
    lg = jnp.log(jnp.asarray(GUST_THRESHOLD_GRID_N, excess_n.dtype))
    e = jnp.interp(jnp.log(threshold_n), lg, excess_n)
    return e / compliance_k


def spool_null_position(params: PairParams, offset_m, currents):
    """Steady spool position of actuator 0's valve at ``currents`` with extra jet offset [m]."""
    from ..responses import valve_static

    p = eqx.tree_at(lambda q: q.actuators.first_stage.x_j0, params, params.actuators.first_stage.x_j0 + offset_m)
    x_v, _ = valve_static(p, currents)
    return x_v


def null_bias_current(params: PairParams, offset_m: float, span_a: float = 6.0e-3, n: int = 25) -> float:
    """The current that centres the spool (x_v = 0) with jet offset ``offset_m``: the null bias
    [A], by linear interpolation of the steady x_v(i) on a grid of ``n`` currents over ±span."""
    i = np.linspace(-span_a, span_a, n)
    x = np.asarray(spool_null_position(params, offset_m, jnp.asarray(i, params.dtype)))
    j = np.nonzero(np.diff(np.sign(x)) != 0)[0]
    if j.size == 0:
        raise ValueError(f"the spool does not cross null for |i| <= {span_a} A at offset {offset_m} m")
    j = j[0]
    return float(i[j] - x[j] * (i[j + 1] - i[j]) / (x[j + 1] - x[j]))


def critical_offset(params: PairParams, grid_m=np.linspace(2e-6, 28e-6, 14)) -> float:
    """The jet offset whose null bias reaches the integrator authority ``controller.integ_limit``
    [m] (interpolated on ``grid_m``; the offsets stay inside the 30.5 µm nozzle stop)."""
    limit = float(params.controller.integ_limit)
    nb = np.array([abs(null_bias_current(params, float(o))) for o in grid_m])
    j = np.nonzero(nb >= limit)[0]
    if j.size == 0:
        raise ValueError(f"null bias stays below {limit} A up to an offset of {grid_m[-1]} m")
    j = j[0]
    return float(grid_m[j - 1] + (grid_m[j] - grid_m[j - 1]) * (limit - nb[j - 1]) / (nb[j] - nb[j - 1]))


class JetPipeDistortion(AbstractFault):
    """Gust-driven jet-pipe distortion of one aircraft's two valves (module doc).

    ``threshold_n`` F_th [N] and ``compliance_k`` k_jp [N/m] per unit.
    """

    present: Bool[Array, "*a 2"]
    onset_flight: Int[Array, "*a 2"]
    size0: Float[Array, "*a 2"]
    critical: Float[Array, "*a 2"]
    threshold_n: Float[Array, "*a 2"]
    compliance_k: Float[Array, "*a 2"]

    field: ClassVar[str] = "jet_offset_m"
    measure: ClassVar[str] = "gust"
    failure_fraction: ClassVar[float] = 1.0
    max_size: ClassVar[float] = 30.0e-6

    def growth(self, size, usage):
        return size + flight_offset(usage["gust_excess_n"], self.threshold_n, self.compliance_k)

    @classmethod
    def effect(cls, params: PairParams, size):
        """``first_stage.x_j0`` ← x_j0,nom + offset."""
        path = "actuator.first_stage.x_j0"
        return paths.set(params, path, paths.get(params, path) + size)

    @classmethod
    def sample(cls, key, spec, present, dtype):
        c = spec.constants
        k_on, k_x0, k_k = jax.random.split(key, 3)
        sigma = math.sqrt(math.log1p(c["compliance_cv"] ** 2))
        return cls(
            present=present,
            onset_flight=jax.random.randint(k_on, (2,), spec.onset_min, spec.onset_max + 1, jnp.int32),
            size0=jax.random.uniform(k_x0, (2,), dtype, c["size0_min_m"], c["size0_max_m"]),
            critical=jnp.full((2,), c["critical_m"], dtype),
            threshold_n=jnp.full((2,), c["threshold_n"], dtype),
            compliance_k=(c["compliance_n_per_m"] * jnp.exp(sigma * jax.random.normal(k_k, (2,), dtype)
                                                            - 0.5 * sigma**2)).astype(dtype),
        )


DEFAULTS: dict[str, tuple[float, float, float, str]] = {
    "size0_min_m": (0.2e-6, 0.0, 1.0e-5, "initial jet offset, uniform in [min, max] [m]"),
    "size0_max_m": (1.0e-6, 0.0, 1.0e-5, "[m]"),
    "threshold_n": (1.5e3, 1.0e3, 6.4e4, "gust-load threshold F_th of a permanent deformation [N]"),
    "compliance_n_per_m": (1.0e12, 1.0e6, 1.0e14, "median k_jp: gust excess per metre of offset [N/m]"),
    "compliance_cv": (0.3, 0.0, 2.0, "unit-to-unit coefficient of variation of k_jp (lognormal) [-]"),
    "critical_m": (21.3e-6, 1.0e-6, 30.0e-6, "offset whose null bias reaches the integrator authority (critical_offset) [m]"),
}
