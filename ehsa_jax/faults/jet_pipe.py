r"""Jet-pipe distortion by gust loads → null bias (the paper §11.6; docs/model.md §3.3).

A gust that loads the actuator above a threshold F_th bends the jet pipe permanently, always to
the same side (a small construction flaw): each exceedance adds Δx_j0 = ⟨F − F_th⟩/k_jp with
⟨F − F_th⟩ the peak excess of the gust load over the exceedance (`ehsa_jax.faults.usage.
exceedance_excess`, interpolated on its log-spaced grid of thresholds). The offset shifts the
valve's null: the loop must hold a null-bias current i_nb (`null_bias_current`, from the model's
steady valve) which the integrator supplies; failure is declared when |i_nb| reaches the
integrator authority ``controller.integ_limit`` (4 mA), at the offset `critical_offset` of the
unit's own valve (≈ 21 µm for the nominal pair; every offset inside the ±100 µm range of ``x_j0``).

**Why each unit's own.** i_nb ≈ K_f,net x_j0/(r_j K_t) with the net stiffness K_f,net =
K_a + k_w r_f² − K_m, a difference in which the magnetic stiffness K_m ∝ M0² is the larger
part: the ±3 % band of the magnet MMF (configs/tolerances.toml) moves i_nb per µm by −38/+39 %
(1.19 and 2.65 mA at 10 µm against 1.91 mA nominal). The 20 actuators of seed 20261214's fleet
reach 4 mA between 14.7 and 34.9 µm; with the nominal critical offset for all, they would be
declared failed at null biases from 2.5 to 5.7 mA. Past the 30.5 µm nozzle stop the jet of an
unpowered valve rests on its stop; at null it is centred. ``critical_source = "constant"`` in the
mode's table restores one offset (``critical_m``) for every unit.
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
from .registry import FaultMode
from .usage import GUST_THRESHOLD_GRID_N


def flight_offset(excess_n, threshold_n, compliance_k):
    """Δx_j0 of one flight, Σ⟨F − F_th⟩ / k_jp, the sum interpolated in log F_th [m]."""
    lg = jnp.log(jnp.asarray(GUST_THRESHOLD_GRID_N, excess_n.dtype))
    e = jnp.interp(jnp.log(threshold_n), lg, excess_n)
    return e / compliance_k


@jax.jit
def spool_null_position(params: PairParams, offset_m, currents, actuator=0):
    """Steady spool position of the valve of ``actuator`` at ``currents`` with extra jet offset [m]."""
    from ..responses import valve_static

    p = eqx.tree_at(lambda q: q.actuators.first_stage.x_j0, params, params.actuators.first_stage.x_j0 + offset_m)
    x_v, _ = valve_static(p, currents, actuator=actuator)
    return x_v


def null_bias_current(params: PairParams, offset_m: float, span_a: float = 8.0e-3, n: int = 33,
                      actuator: int = 0) -> float:
    """The current that centres the spool (x_v = 0) of ``actuator``'s valve with jet offset
    ``offset_m``: the null bias [A], by linear interpolation of the steady x_v(i) on a grid of
    ``n`` currents over ±span."""
    i = np.linspace(-span_a, span_a, n)
    x = np.asarray(spool_null_position(params, jnp.asarray(offset_m, params.dtype), jnp.asarray(i, params.dtype), actuator))
    j = np.nonzero(np.diff(np.sign(x)) != 0)[0]
    if j.size == 0:
        raise ValueError(f"the spool does not cross null for |i| <= {span_a} A at offset {offset_m} m")
    j = j[0]
    return float(i[j] - x[j] * (i[j + 1] - i[j]) / (x[j + 1] - x[j]))


CRITICAL_GRID_M = tuple(float(v) for v in np.linspace(2e-6, 50e-6, 25))
"""Offsets on which `critical_offset` looks for the integrator authority [m] (2 µm apart)."""


def critical_offset(params: PairParams, actuator: int = 0, grid_m=CRITICAL_GRID_M) -> float:
    """The jet offset whose null bias reaches the integrator authority ``controller.integ_limit``
    on ``actuator``'s valve [m]: |i_nb| on ``grid_m`` in increasing order up to the first point at
    or above the limit, then linear interpolation (i_nb is linear in the offset within 0.5 % over
    the grid's 2 µm steps)."""
    limit = float(params.controller.integ_limit)
    prev = (0.0, abs(null_bias_current(params, 0.0, actuator=actuator)))
    for o in grid_m:
        nb = abs(null_bias_current(params, float(o), actuator=actuator))
        if nb >= limit:
            o0, nb0 = prev
            return float(o0 + (float(o) - o0) * (limit - nb0) / (nb - nb0))
        prev = (float(o), nb)
    raise ValueError(f"null bias stays below {limit} A up to an offset of {grid_m[-1]} m")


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
    max_size: ClassVar[float] = CRITICAL_GRID_M[-1]

    @classmethod
    def unit_critical(cls, params: PairParams, actuator: int) -> float:
        """`critical_offset` of this unit's valve [m]."""
        return critical_offset(params, actuator)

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
    "critical_m": (21.3e-6, 1.0e-6, 50.0e-6, "offset whose null bias reaches the integrator authority on the nominal pair "
                   "(critical_offset); every unit's with critical_source = \"constant\" [m]"),
}


def law_constants(constants) -> dict:
    """The fleet's known constants of the law (`ehsa_jax.phm.usage_laws`): the failure fraction and
    the gust threshold F_th [N] (the critical offset is each unit's own, absorbed by its θ)."""
    c = dict(constants)
    return dict(fraction=JetPipeDistortion.failure_fraction, threshold_n=float(c["threshold_n"]))


def rate_table(usage, k: dict, grid_pct):
    r"""Each flight's rate 100 E_f(F_th) [% per unit of θ = 1/(k_jp x_c)], the on-board gust excess
    ``(F, G_F)`` interpolated in log F on `GUST_THRESHOLD_GRID_N`. **Returns:** ``(grid (1,), table (F, 1))``."""
    del grid_pct
    ex = np.asarray(usage["ob_gust_excess_n"], float)
    lg = np.log(np.asarray(GUST_THRESHOLD_GRID_N))
    e = np.array([np.interp(math.log(k["threshold_n"]), lg, row) for row in ex])
    return np.ones(1), (100.0 * e)[:, None]


MODE = FaultMode(
    name="jet_pipe", law=JetPipeDistortion, defaults=DEFAULTS, pct_name="jet_offset",
    critical_source="unit",
    targets=dict(detection_size_pct=13.4, ra_mean=0.823, cra=0.802),
    event_driven="the jet pipe is bent by gusts past a threshold, a few severe-turbulence flights carrying most of a "
                 "life's growth (docs/model.md §3.3): near the end of a life the true RUL goes to zero while the wait for "
                 "the next gust does not, so RA is unbounded below; its coverage and CRPS score it as well",
    law_constants=law_constants, rate_table=rate_table,
)
"""The jet-pipe distortion (`ehsa_jax.faults.registry`); the paper's figures: §11.6 (no PH given).
Its critical size defaults to each unit's own: it fails where its own valve's null bias reaches the
integrator authority (the law's definition)."""
