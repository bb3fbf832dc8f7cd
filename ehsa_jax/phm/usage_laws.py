r"""The fault laws as seen from the aircraft: each flight's growth rate from its on-board usage estimates.

A physics-informed prognoser (`ehsa_jax.phm.physics`) propagates a fault by its law, flight by
flight, from what the aircraft measured during that flight (`ehsa_jax.faults.onboard`, the
``ob_*`` columns of the flight log). In the size s in % of the unit's own critical size, every
law of `ehsa_jax.faults` reads

$$ s_{f+1} = s_f + \theta\, r_f(s_f), $$

with $r_f$ the flight's **rate table** (a function of the size where the law is nonlinear in it,
a constant where not) computed from the on-board usage and the fleet's known law constants
(those of the campaign's ``[faults.<mode>]`` table: the material, geometry and thresholds, the
engineering knowledge of the mode), and θ the **unit's own constant**, unknown, which absorbs the
unit-to-unit scatter of the law's coefficient and, where the critical size is the unit's own (the
jet pipe), the unit's critical size:

- crack: $r_f(s) = \frac{100}{a_c} \sum_b n_b\, \Delta K_b(a)^m\, 1[\Delta K_b \ge \Delta K_{th}]$
  with $a = s\, a_c / 100$, the flight's rainflow bins of the measured current (counts $n_b$,
  mean ranges), $\Delta K$ of `ehsa_jax.faults.crack.stress_intensity_mpa`; θ = the Paris
  coefficient C [m/cycle, ΔK in MPa√m]. (One Euler step per flight: the law's own RK4 in the
  flight fraction differs by < 1e-3 of a flight's growth at these rates.)
- demagnetization: $r_f = \frac{100}{D_c} \int \langle T_m - T_0 \rangle dt$ from the on-board
  magnet-temperature estimate at the fleet's mean threshold $T_0$; θ = $m_{th}$ [1/(K s)] (the
  unit's own $T_0$, 2 K std, is absorbed by its θ).
- jet pipe: $r_f = 100\, E_f(F_{th})$, the on-board gust excess over the threshold [N]; θ = 1/(k_jp
  x_c) [1/(N)] with the unit's own critical offset $x_c$.
- rod-end wear: $r_f = 100\, W_f / B_c$ with $W_f$ the on-board bearing work [N m]; θ = 2 k_s /
  (D_b W_b) [1/N].

`rate_table` builds a unit's tables from its `ehsa_jax.phm.lives.FlightLog` with the hooks each mode
gives in its `ehsa_jax.faults.registry.FaultMode` (``law_constants``, ``rate_table``: in the mode's
module); `RateTable` evaluates them (`ehsa_jax.phm.physics`' particles call it in JAX).
"""

from __future__ import annotations

from typing import Mapping, NamedTuple

import jax.numpy as jnp
import numpy as np

from ..diagnostics.selection import check_measurable
from ..faults import onboard as OB
from ..faults import registry
from .lives import FlightLog

__all__ = ["MEASURE_OF", "SIZE_GRID_PCT", "RateTable", "rate_table", "law_constants"]

MEASURE_OF: Mapping[str, tuple[str, ...]] = registry.Table(lambda m: OB.NAMES[m.measure],
                                                           lambda m: m.measure is not None)
"""The on-board usage columns each mode's rate reads: those of its law's measure group
(`ehsa_jax.faults.onboard.NAMES`; live)."""

SIZE_GRID_PCT: tuple[float, ...] = tuple(float(v) for v in np.geomspace(0.1, 200.0, 32))
"""Sizes [% of critical] at which a size-dependent rate (the crack's) is tabulated."""


class RateTable(NamedTuple):
    """The rate tables of a unit's flights: ``table`` ``(F, G)`` [% of critical per flight per unit of
    θ] at the sizes ``grid`` ``(G,)`` [%] (G = 1: the rate does not depend on the size)."""

    grid: np.ndarray
    table: np.ndarray

    def rate(self, s, rows):
        """The rate of the flights ``rows`` at sizes ``s`` (same shape) [% per flight per θ]."""
        tab = jnp.asarray(self.table)[rows]
        if self.table.shape[1] == 1:
            return tab[..., 0]
        g = jnp.log(jnp.asarray(self.grid, tab.dtype))
        x = jnp.log(jnp.clip(s, self.grid[0], self.grid[-1]))
        j = jnp.clip(jnp.searchsorted(g, x) - 1, 0, g.shape[0] - 2)
        w = (x - g[j]) / (g[j + 1] - g[j])
        lo = jnp.take_along_axis(tab, j[..., None], axis=-1)[..., 0]
        hi = jnp.take_along_axis(tab, (j + 1)[..., None], axis=-1)[..., 0]
        return lo + w * (hi - lo)


def _covered(mode: str) -> registry.FaultMode:
    """The registered ``mode``, which must give the hooks of the physics-informed prognoser."""
    try:
        m = registry.mode(mode)
    except KeyError as err:
        raise ValueError(f"law_constants: {err.args[0]}") from None
    if m.law_constants is None:
        covered = [x.name for x in registry.modes() if x.law_constants is not None]
        raise ValueError(f"the fault mode {mode!r} gives no usage law (FaultMode.law_constants, rate_table); "
                         f"covered: {', '.join(covered)}")
    return m


def law_constants(mode: str, constants: Mapping[str, float]) -> dict:
    """The fleet's known constants of a mode's law from its ``[faults.<mode>]`` constants: the
    critical size where it is one number, the failure fraction, the exponent, thresholds
    (the mode's `ehsa_jax.faults.registry.FaultMode.law_constants`).

    **Raises:** ``ValueError`` for a mode not registered or without a usage law.
    """
    return _covered(mode).law_constants(constants)


def rate_table(mode: str, log: FlightLog, constants: Mapping[str, float]) -> RateTable:
    """The rate tables of every flight of ``log`` (module doc) from its on-board usage (the mode's
    `ehsa_jax.faults.registry.FaultMode.rate_table`, at `SIZE_GRID_PCT` where it depends on the size).

    **Raises:** ``ValueError`` when the log lacks the mode's usage columns, names a column the
    aircraft cannot measure (`ehsa_jax.diagnostics.selection.check_measurable`), or the mode has
    no usage law.
    """
    m = _covered(mode)
    need = MEASURE_OF.get(mode, ())
    check_measurable(list(log.usage))
    missing = [n for n in need if n not in log.usage]
    if missing:
        raise ValueError(f"rate_table: the flight log has no on-board usage {missing} (a {mode} campaign records it)")
    k = m.law_constants(constants)
    grid, table = m.rate_table({n: log.usage[n] for n in need}, k, SIZE_GRID_PCT)
    return RateTable(np.asarray(grid), np.asarray(table))
