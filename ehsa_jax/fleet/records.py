"""The records of a flight: a window or a pre-flight check, its tick segments, conditions and simulation.

A **record** is one high-fidelity simulation of the pair: one in-flight window (default 2 climb +
4 cruise + 2 descent of 10 s) or one configuration of the pre-flight check (4: 2 actuators × 2
lanes), at full fidelity (dt = 1e-4 s, 1 kHz ECU; docs/design.md, "The multi-rate flight"). Each is
preceded by ``warmup_s`` of its first input row held (`with_warmup`: the model starts from its
unloaded rest state; the warm-up is simulated, not recorded), and its condition indicators are
accumulated inside the simulation loop over the record's tick segments (`ehsa_jax.features`): no
signal is stored. A check's segments are the whole sequence and its parts (`check_segments`), a
window's the whole window (`window_segments`). A record's flight conditions are the row of ``W``
(`ehsa_jax.io.W_VARS`): `window_conditions`, `check_conditions`.

`simulate_records` simulates a flattened batch of records (aircraft × flights × records, each with
the parameters under its own flight's fault state) with `ehsa_jax.simulate.simulate_batch`: one
jitted step per controller tick for hundreds of systems at once.

**Solver.** ``campaign.solver`` and ``campaign.dt_s`` choose the integration of the records
(`ehsa_jax.simulate.simulate_batch`; default Heun at 1e-4 s). ``"etd_heun"`` at 2e-4 s takes half
the vector-field evaluations per tick, but diverges where the jet pipe rests on its nozzle stop (a
grown jet-pipe offset under a large command: `ehsa_jax.simulate`, "Solvers"), so it is no choice
for a jet-pipe campaign; tests/test_fleet.py bounds the X_s features of check and window records
under it against Heun at 1e-4 s (same inputs and noise keys) in units of their sensor-noise
standard deviation. Measured: docs/design.md, "The campaign in chunks".
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import features as F
from .. import scenario as S
from ..inputs import PairInputs
from ..scenario.preflight import preflight_segments
from ..scenario.windows import window_start_index
from ..simulate import simulate_batch
from .config import CampaignConfig
from .placement import constrain

PHASE_CHECK = 5  # the W "phase" of a pre-flight check row (0..4 are the flight phases)
RHO_GROUND = 1.225  # [kg/m^3]


def check_segments(settings: S.ScenarioSettings, n_warm: int) -> tuple[tuple[int, int], ...]:
    """Tick segments of a pre-flight check record: 0 the whole sequence, 1 the first settle, 2 the last
    settle, 3 the sine, 4 the steps and their returns, 5 the ramp."""
    ps = settings.preflight
    names = preflight_segments(ps)
    segs = {name: (t0, t1) for name, t0, t1 in names}
    n = round(segs["settle_end"][1] * ps.rate_hz)
    steps = [(t0, t1) for name, t0, t1 in names if name.startswith(("step_", "return_"))]

    def tick(t):
        return n_warm + round(t * ps.rate_hz)

    return ((n_warm, n_warm + n), (tick(segs["settle"][0]), tick(segs["settle"][1])),
            (tick(segs["settle_end"][0]), tick(segs["settle_end"][1])), (tick(segs["sine"][0]), tick(segs["sine"][1])),
            (tick(steps[0][0]), tick(steps[-1][1])), (tick(segs["ramp"][0]), tick(segs["ramp"][1])))


def window_segments(settings: S.ScenarioSettings, n_warm: int) -> tuple[tuple[int, int], ...]:
    """The one tick segment of a window record: the whole window after the warm-up."""
    return ((n_warm, n_warm + settings.n_window_ticks),)


def window_conditions(flight: S.Flight, win: PairInputs, settings: S.ScenarioSettings):
    """Flight conditions (`ehsa_jax.io.W_VARS`) of each window, ``(K, n_W)``: trajectory at the window
    centre from the usage track, inputs averaged over the window."""
    u = flight.usage
    i0 = window_start_index(flight, settings)
    ic = jnp.clip(i0 + round(0.5 * settings.windows.length_s * settings.usage_rate_hz), 0, u.time_s.shape[0] - 1)

    def mean(x):
        return jnp.mean(x, axis=-1)

    return jnp.stack([
        u.altitude_m[ic], u.mach[ic], u.qbar_pa[ic], u.tas_m_per_s[ic], mean(win.k_load), mean(win.f_dist),
        mean(win.temp_fluid), u.temp_ambient_k[ic], mean(win.p_supply), mean(win.p_return),
        u.phase[ic].astype(u.time_s.dtype),
    ], axis=-1)


def check_conditions(check: PairInputs, cond: dict):
    """Flight conditions (`ehsa_jax.io.W_VARS`) of the 4 pre-flight configurations, ``(4, n_W)``."""
    dtype = check.x_cmd.dtype
    wind = jnp.broadcast_to(cond["wind_m_per_s"], (4,))
    a0 = jnp.sqrt(1.4 * 287.05287 * cond["temp_ambient_k"])

    def mean(x):
        return jnp.mean(x, axis=-1)

    z = jnp.zeros((4,), dtype)
    return jnp.stack([
        z, wind / a0, 0.5 * RHO_GROUND * wind**2, wind, mean(check.k_load), mean(check.f_dist), mean(check.temp_fluid),
        jnp.broadcast_to(cond["temp_ambient_k"], (4,)), mean(check.p_supply), mean(check.p_return),
        jnp.full((4,), float(PHASE_CHECK), dtype),
    ], axis=-1)


def with_warmup(inputs: PairInputs, n_warm: int) -> PairInputs:
    """``inputs`` ``(B, T, ...)`` preceded by ``n_warm`` ticks of their first row held."""
    if n_warm == 0:
        return inputs

    def pre(a):
        head = jnp.broadcast_to(a[:, :1], (a.shape[0], n_warm) + a.shape[2:])
        return jnp.concatenate([head, a], axis=1)

    return jax.tree.map(pre, inputs)


def warmup_ticks(cfg: CampaignConfig) -> int:
    """The ticks of a record's warm-up, ``warmup_s`` at the records' rate."""
    return round(cfg.warmup_s * cfg.scenario.windows.rate_hz)


def simulate_records(params, inputs, keys, segments, cfg: CampaignConfig, mesh):
    """Simulate a flattened batch of records (leading axis B) and return their `Moments` over
    ``segments`` and failure flags ``(B,)``; the batch sharded over ``mesh`` where it divides."""
    params, inputs, keys = constrain((params, with_warmup(inputs, warmup_ticks(cfg)), keys), mesh)
    res = simulate_batch(params, inputs, keys, record=False, acc=F.moments_accumulator(segments, cfg.jnp_dtype),
                         dt=cfg.dt_s, solver=cfg.solver)
    return res.acc, res.failed
