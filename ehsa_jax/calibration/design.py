r"""Optimal rig-test design: rig tests chosen by the Fisher information of the calibrated parameters.

**Design space.** A pool of candidate tests (`Slot`: a kind, the active actuator, surface free,
loaded or blocked, and a box for each free field among ``freq``, ``freq_end``, ``offset``,
``amplitude``, ``k_load``) and a duration for each. Unconstrained coordinates map onto every
limit of the rig (`ehsa_jax.rig_tests.RigLimits`) by construction, each field after the ones its
bound depends on:

$$ v_j = lo_j + \sigma(u_j)\,\big(\min(hi_j, b_j(v_{<j})) - lo_j\big), $$

(in log space for a field whose box is positive: amplitudes and frequencies span decades, and the
informative amplitude of a blocked test is a tenth of a milliampere in a box of two), with $b_j$
the coupled limit (the amplitude within the stroke less the offset, the command slope
within the rate limit, the current within its limit, a free rod's excursion within the stroke; the
load stiffness within the load force over the peak position). The durations are the test-time
budget split by a softmax over the candidates and one slack entry, each capped at
``duration_max``: $D_k = \min(B\,\mathrm{softmax}(c)_k, D_{max})$, so the set never exceeds the
budget; a candidate whose share falls below ``duration_min`` leaves the set (the choice among
kinds, actuators, loops and loads is this continuous allocation).

**Criterion.** The Fisher information of the calibrated parameters, in the bijector's scale s
(log θ for log parameters) and normalised by the prior sds,

$$ \tilde F = \Lambda \Big(\sum_{k,t,a,c} \omega_k(t)\, \gamma_{k,c}\, J_{ktac} J_{ktac}^\top\Big)\Lambda + I,
   \qquad J = \partial (y_0 / \sigma_c) / \partial s, \quad \Lambda = \mathrm{diag}(\text{prior sd}), $$

with $y_0$ the noise-free calibration model (`ehsa_jax.calibration.problem.model_signals`, the
same simulator the calibrator runs), $\omega_k(t) = \sigma((D_k - t)/\tau)$ a smooth window over
the test's duration and $\gamma_{k,c} = 0$ for the coil current of a closed-loop test (it is the
ECU's law of the LVDT readings and tells nothing the LVDT does not; `ehsa_jax.calibration.likelihood`).
D-optimal: $\log\det\tilde F$; A-optimal: $-\mathrm{tr}\,\tilde F^{-1}$ (the sum of the posterior
variances over the prior ones); E-optimal: $-\lambda_{max}(\tilde F^{-1})$. Robust to the unit's
spread: the mean over ``units`` drawn from the tolerance bands.

**Gradient.** J by forward mode (one JVP per parameter); its derivative in each design field by
a second JVP whose tangent moves that field in every candidate at once (the candidates are
independent systems of one batch, so one JVP per field gives every candidate's derivative);
the durations' derivatives through the windows. optax adam maximises the criterion.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from .. import paths as PP
from .. import rig as RG
from .. import rig_tests as RT
from ..config import nominal
from ..inputs import constant_inputs
from .problem import RigBatch, jacobian, model_signals
from .space import Space, make_space

FIELDS = ("freq", "freq_end", "offset", "amplitude", "k_load")
CRITERIA = ("D", "A", "E")
TAU_WINDOW = 5e-3  # s, width of the duration window
HORIZON_TAUS = 6  # window widths simulated past duration_max (the window is 0.25 % there)
CHUNK = 2  # tests per simulation call under two nested tangents (see `problem.model_signals`)
SHRINK = 0.999  # coupled limits are approached to this fraction (check_test passes by margin)


@dataclass(frozen=True)
class Slot:
    """A candidate rig test: its fixed structure and the box of each free field (others at default)."""

    name: str
    kind: str
    active: int = 0
    blocked: bool = False  # open loop: surface blocked (k_load = K_BLOCKED); else free
    box: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def open_loop(self) -> bool:
        return self.kind in RT.OPEN_KINDS


# The pool: what a rig can do to the unit within its limits (module doc of ehsa_jax.rig_tests).
CANDIDATES: tuple[Slot, ...] = (
    Slot("sine", "sine", box=dict(freq=(0.5, 12.0), offset=(-0.02, 0.02), amplitude=(2e-4, 0.03),
                                    k_load=(0.0, 3e6))),
    Slot("ramp", "triangle", box=dict(freq=(0.3, 6.0), offset=(-0.02, 0.02), amplitude=(5e-4, 0.03),
                                      k_load=(0.0, 3e6))),
    Slot("step", "step", box=dict(amplitude=(2e-4, 0.03), k_load=(0.0, 3e6))),
    Slot("chirp", "chirp", box=dict(freq=(0.5, 4.0), freq_end=(5.0, 25.0), offset=(-0.01, 0.01),
                                    amplitude=(2e-4, 5e-3), k_load=(0.0, 3e6))),
    Slot("standby", "sine", active=1, box=dict(freq=(0.5, 8.0), offset=(-0.01, 0.01), amplitude=(1e-3, 0.03),
                                               k_load=(0.0, 3e6))),
    Slot("flow", "current_sine", box=dict(freq=(0.8, 15.0), amplitude=(2e-4, RT.RATED))),
    Slot("blocked_ramp", "current_triangle", blocked=True,
         box=dict(freq=(0.5, 10.0), offset=(-1e-3, 1e-3), amplitude=(2e-5, 2e-3))),
    Slot("blocked_sine", "current_sine", blocked=True,
         box=dict(freq=(0.5, 20.0), offset=(-1e-3, 1e-3), amplitude=(2e-5, 2e-3))),
    Slot("blocked_step", "current_step", blocked=True, box=dict(amplitude=(-5e-4, 5e-4))),
)


def _default(slot: Slot, name: str) -> float:
    return dict(freq=2.0, freq_end=15.0, offset=0.0, amplitude=0.0,
                k_load=RT.K_BLOCKED if slot.blocked else 0.0)[name]


def _coupled(slot: Slot, name: str, v: dict, lim: RT.RigLimits):
    """The coupled upper bound of field ``name`` given the fields mapped before it (module doc)."""
    if name == "amplitude":
        if not slot.open_loop:
            b = lim.stroke - jnp.abs(v["offset"])
            per = {"sine": 2 * jnp.pi * v["freq"], "triangle": 4.0 * v["freq"],
                   "chirp": 2 * jnp.pi * jnp.maximum(v["freq"], v["freq_end"])}.get(slot.kind)
            return b if per is None else jnp.minimum(b, lim.rate / per)
        b = lim.current - jnp.abs(v["offset"])
        if not slot.blocked:
            per = {"current_sine": 1.0 / (jnp.pi * v["freq"]), "current_triangle": 1.0 / (4.0 * v["freq"])}[slot.kind]
            b = jnp.minimum(b, lim.stroke / (lim.k_v * per))
        return b
    if name == "k_load" and not slot.open_loop:
        peak = jnp.abs(v["offset"] + v["amplitude"]) if slot.kind == "step" else \
            jnp.abs(v["offset"]) + jnp.abs(v["amplitude"])
        return jnp.minimum(lim.k_load, lim.force / jnp.maximum(peak, 1e-6))
    return jnp.inf


def slot_values(slot: Slot, u, lim: RT.RigLimits = RT.LIMITS) -> dict:
    """The fields of a candidate at unconstrained ``u`` ``(len(FIELDS),)`` (module doc); traceable."""
    v = {}
    for j, name in enumerate(FIELDS):
        if name not in slot.box:
            v[name] = jnp.asarray(_default(slot, name), u.dtype)
            continue
        lo, hi = slot.box[name]
        b = _coupled(slot, name, v, lim)
        top = jnp.minimum(hi, lo + SHRINK * (b - lo)) if b is not jnp.inf else jnp.asarray(hi, u.dtype)
        if lo > 0:
            v[name] = lo * jnp.exp(jax.nn.sigmoid(u[j]) * jnp.log(top / lo))
        else:
            v[name] = lo + jax.nn.sigmoid(u[j]) * (top - lo)
    return v


def durations(c, lim: RT.RigLimits = RT.LIMITS):
    """Durations ``(K,)`` [s] of the candidates from logits ``c`` ``(K + 1,)`` (the last is the slack)."""
    return jnp.minimum(lim.budget * jax.nn.softmax(c)[:-1], lim.duration_max)


@dataclass(frozen=True)
class Design:
    """A design: the candidate pool, the units it is averaged over and the settings (static)."""

    slots: tuple[Slot, ...]
    thetas: np.ndarray  # (U, n) physical parameters of the units
    space: Space
    criterion: str = "D"
    limits: RT.RigLimits = RT.LIMITS
    rate_hz: float = 1000.0
    n_ticks: int = 1000


def make_design(key, *, slots: Sequence[Slot] = CANDIDATES, names: Sequence[str] | None = None, n_units: int = 3,
                criterion: str = "D", limits: RT.RigLimits = RT.LIMITS) -> Design:
    """A `Design` averaged over ``n_units`` units drawn from the tolerance bands (`ehsa_jax.rig.draw_unit`).

    **Raises:** `ValueError` for an unknown criterion, an empty pool or a slot whose box lies outside
    the rig's limits.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if not slots:
        raise ValueError("a design needs at least one candidate test")
    space = make_space(names)
    for s in slots:
        if s.kind not in RT.KINDS:
            raise ValueError(f"candidate {s.name!r}: unknown kind {s.kind!r}")
        bad = [f for f in s.box if f not in FIELDS]
        if bad:
            raise ValueError(f"candidate {s.name!r}: unknown field(s) {bad}; allowed {FIELDS}")
    thetas = np.array([[RG.draw_unit(k, space.names)[n] for n in space.names] for k in jr.split(key, n_units)])
    rate = float(nominal().controller.rate_hz)
    # The simulated horizon runs past the longest duration by the window's tail, so that a test at
    # ``duration_max`` keeps the whole of its window (a horizon cut at ``duration_max`` takes
    # about τ ln 2 off its information).
    return Design(tuple(slots), thetas, space, criterion, limits, rate,
                  round((limits.duration_max + HORIZON_TAUS * TAU_WINDOW) * rate))


def _batch(design: Design, u, base, sigma) -> RigBatch:
    """The candidates as a `RigBatch` at unconstrained fields ``u`` ``(K, len(FIELDS))`` (traceable)."""
    t = jnp.arange(design.n_ticks, dtype=u.dtype) / design.rate_hz
    dur = design.limits.duration_max  # a chirp sweeps at the rate of a sweep over duration_max (`tests_of`)
    xs, curs, inputs = [], [], []
    for k, s in enumerate(design.slots):
        v = slot_values(s, u[k], design.limits)
        w = RT.waveform(s.kind, t, v["amplitude"], v["freq"], v["freq_end"], v["offset"], dur)
        x = jnp.zeros_like(t) if s.open_loop else w
        cur = jnp.zeros((design.n_ticks, 2), u.dtype).at[:, s.active].set(w if s.open_loop else 0.0)
        inputs.append(constant_inputs(x, k_load=v["k_load"], active=s.active))
        curs.append(cur)
    inputs = jax.tree.map(lambda *a: jnp.stack(a), *inputs)
    k = len(design.slots)
    return RigBatch(inputs, jnp.stack(curs), jnp.asarray([s.open_loop for s in design.slots]),
                    jnp.zeros((k, design.n_ticks, 2, 4), u.dtype), sigma, jnp.ones((k, design.n_ticks), u.dtype),
                    tuple(s.name for s in design.slots), (design.n_ticks,) * k)


def _weights(design: Design, c):
    """ω_k(t) γ_kc ``(K, T, 1, 4)``: duration windows times the channel weights (module doc)."""
    t = jnp.arange(design.n_ticks, dtype=c.dtype) / design.rate_hz
    d = durations(c, design.limits)
    win = jax.nn.sigmoid((d[:, None] - t[None, :]) / TAU_WINDOW)
    gamma = np.ones((len(design.slots), 4))
    gamma[[not s.open_loop for s in design.slots], 3] = 0.0
    return win[:, :, None, None] * jnp.asarray(gamma, c.dtype)[:, None, None, :]


def _criterion(design: Design, fisher):
    sd = jnp.asarray(design.space.sd, fisher.dtype)
    ft = sd[:, None] * fisher * sd[None, :] + jnp.eye(fisher.shape[0], dtype=fisher.dtype)
    if design.criterion == "D":
        return jnp.linalg.slogdet(ft)[1]
    if design.criterion == "A":
        return -jnp.trace(jnp.linalg.inv(ft))
    return -1.0 / jnp.linalg.eigvalsh(ft)[0]


def _unit_params(design: Design, base, theta):
    """``(f, s0)``: the pair as a function of the bijector scale s, and the unit's s."""
    lg = np.asarray(design.space.log)
    s0 = jnp.where(jnp.asarray(lg), jnp.log(jnp.abs(theta)), theta)

    def params(s):
        return PP.set_values(base, design.space.refs, jnp.where(jnp.asarray(lg), jnp.exp(s), s))

    return params, s0


def _unit_value_and_grad(design: Design, base, sigma, theta, u, c):
    """Criterion of one unit and its gradient in (u, c) (module doc, "Gradient")."""
    params, s0 = _unit_params(design, base, theta)

    def jac_of(uu):
        batch = _batch(design, uu, base, sigma)
        return jacobian(lambda s: model_signals(params(s), batch, chunk=CHUNK) / sigma[None, None, None, :], s0)[1]

    def fisher_of(jac, cc):
        return jnp.einsum("ktacn,ktac,ktacm->nm", jac, jnp.broadcast_to(_weights(design, cc), jac.shape[:-1]), jac)

    jac = jac_of(u)
    crit, g_f = jax.value_and_grad(lambda f: _criterion(design, f))(fisher_of(jac, c))
    g_c = jax.grad(lambda cc: _criterion(design, fisher_of(jac, cc)))(c)
    wts = jnp.broadcast_to(_weights(design, c), jac.shape[:-1])

    def field_grad(e):
        dj = jax.jvp(jac_of, (u,), (e,))[1]
        # d crit / d u_kj = 2 Σ_t w ⟨J G, dJ⟩ per candidate k (G symmetric).
        return 2.0 * jnp.einsum("ktacn,nm,ktacm,ktac->k", jac, g_f, dj, wts)

    eye = jnp.eye(len(FIELDS), dtype=u.dtype)
    g_u = jax.lax.map(lambda j: field_grad(jnp.broadcast_to(j, u.shape)), eye).T
    return crit, g_u, g_c


def objective(design: Design, base=None):
    """The jitted ``f(theta, u, c) -> (criterion, grad_u, grad_c)`` of one unit (compiled once per design)."""
    base = base if base is not None else nominal(jnp.float64)
    sigma = jnp.asarray([RG.sensor_sigma(base)[ch] for ch in RG.CHANNELS], base.dtype)
    return jax.jit(lambda th, uu, cc: _unit_value_and_grad(design, base, sigma, th, uu, cc))


def value_and_grad(design: Design, u, c, *, base=None, f=None):
    """Mean criterion over the design's units and its gradient: ``(crit, grad_u (K, F), grad_c (K + 1,))``.
    ``f``: the `objective` to use (default: compiled anew)."""
    f = f if f is not None else objective(design, base)
    out = [f(jnp.asarray(th), u, c) for th in design.thetas]
    return (sum(o[0] for o in out) / len(out), sum(o[1] for o in out) / len(out), sum(o[2] for o in out) / len(out))


def initial(design: Design, dtype=jnp.float64):
    """Starting coordinates: every field at the middle of its (coupled) box, the budget split evenly
    over the candidates with the slack at a tenth of a share."""
    k = len(design.slots)
    return jnp.zeros((k, len(FIELDS)), dtype), jnp.concatenate([jnp.zeros(k, dtype), jnp.full((1,), -math.log(10.0), dtype)])


def tests_of(design: Design, u, c) -> tuple[tuple[RT.RigTest, ...], np.ndarray]:
    """The rig tests of a design point: ``(kept tests, durations of every candidate [s])``.

    Candidates with a duration below ``duration_min`` are left out; durations are rounded down to
    whole controller ticks, so the set stays within the budget.
    """
    dur = np.asarray(durations(jnp.asarray(c), design.limits))
    out = []
    for k, s in enumerate(design.slots):
        if dur[k] < design.limits.duration_min:
            continue
        v = {n: float(x) for n, x in slot_values(s, jnp.asarray(u[k]), design.limits).items()}
        d = math.floor(dur[k] * design.rate_hz) / design.rate_hz
        if s.kind == "chirp":  # the design's sweep rate, reached over the test's own duration
            span = design.limits.duration_max - RT.T_START
            v["freq_end"] = v["freq"] + (v["freq_end"] - v["freq"]) * (d - RT.T_START) / span
        out.append(RT.check_test(RT.RigTest(s.name, s.open_loop, s.active, s.kind, v["amplitude"], v["freq"],
                                            v["freq_end"], v["k_load"], v["offset"], d), design.limits))
    return tuple(out), dur


def optimise(design: Design, *, steps: int = 40, lr: float = 0.2, base=None, start=None,
             progress: Callable[[str], None] | None = None, on_best: Callable | None = None):
    """Maximise the criterion with optax adam from ``start`` ``(u, c)`` (default `initial`).

    ``on_best(u, c, criterion)`` is called whenever a step reaches a new best point (e.g. to write
    it, so that an interrupted run leaves its best design).
    **Returns:** ``(u, c, history)``: the best point visited and the criterion at every step.
    """
    import optax

    u, c = initial(design) if start is None else (jnp.asarray(start[0]), jnp.asarray(start[1]))
    f = objective(design, base)
    opt = optax.adam(lr)
    state = opt.init((u, c))
    history, best = [], None
    for k in range(steps):
        t0 = time.time()
        crit, g_u, g_c = value_and_grad(design, u, c, f=f)
        crit = float(crit)
        history.append(crit)
        if best is None or crit > best[0]:
            best = (crit, u, c)
            if on_best is not None:
                on_best(u, c, crit)
        if progress:
            dur = np.asarray(durations(c, design.limits))
            progress(f"design step {k}: criterion {crit:.4f} ({time.time() - t0:.1f} s); durations "
                     + " ".join(f"{s.name}={d:.2f}" for s, d in zip(design.slots, dur)))
        with jax.numpy_dtype_promotion("standard"):  # optax's bias correction mixes its int count with floats
            upd, state = opt.update((-g_u, -g_c), state, (u, c))
            u, c = optax.apply_updates((u, c), upd)
    return best[1], best[2], history


def fisher_of_tests(design: Design, tests: Sequence[RT.RigTest], default_s: float = 0.6, *, base=None) -> np.ndarray:
    """``(U, n, n)``: the Fisher information in the bijector's scale (module doc, without Λ and I) that a
    given test set, e.g. the hand-made one, carries about each of the design's units."""
    base = base if base is not None else nominal(jnp.float64)
    rate = design.rate_hz
    lengths = [round(t.length(default_s) * rate) for t in tests]
    n = max(lengths)
    defs = [RT.test_signals(t, n, rate, t.length(default_s)) for t in tests]
    x = np.stack([d[0] for d in defs])
    cur = np.stack([d[1] for d in defs])
    sigma = jnp.asarray([RG.sensor_sigma(base)[ch] for ch in RG.CHANNELS], base.dtype)
    mask = (np.arange(n)[None, :] < np.asarray(lengths)[:, None]).astype(float)
    batch = RigBatch(RG.test_inputs(base, x, np.array([t.active for t in tests]), np.array([t.k_load for t in tests])),
                     jnp.asarray(cur), jnp.asarray([t.open_loop for t in tests]), jnp.zeros((len(tests), n, 2, 4)),
                     sigma, jnp.asarray(mask), tuple(t.name for t in tests), tuple(lengths))
    gamma = np.ones((len(tests), 4))
    gamma[[not t.open_loop for t in tests], 3] = 0.0
    w = jnp.asarray(mask[:, :, None, None] * gamma[:, None, None, :])
    out = []
    for th in design.thetas:
        params, s0 = _unit_params(design, base, jnp.asarray(th))
        jac = jax.jit(lambda s: jacobian(lambda q: model_signals(params(q), batch) / sigma[None, None, None, :], s)[1])(s0)
        out.append(np.asarray(jnp.einsum("ktacn,ktac,ktacm->nm", jac, jnp.broadcast_to(w, jac.shape[:-1]), jac)))
    return np.stack(out)


def criterion_of_tests(design: Design, tests: Sequence[RT.RigTest], default_s: float = 0.6, *, base=None) -> float:
    """The design's criterion (mean over its units) of a given test set, e.g. the hand-made one."""
    return float(np.mean([_criterion(design, jnp.asarray(f)) for f in fisher_of_tests(design, tests, default_s,
                                                                                     base=base)]))


def predicted_identifiability(design: Design, fishers: np.ndarray) -> dict:
    """Per parameter, from Fisher informations ``(U, n, n)`` (`fisher_of_tests`) and the prior: the
    predicted posterior sd over the prior sd and the largest |correlation| with another parameter
    (means over the units)."""
    sd = np.asarray(design.space.sd)
    shrink, corr = [], []
    for f in fishers:
        cov = np.linalg.inv(sd[:, None] * f * sd[None, :] + np.eye(len(sd)))
        s = np.sqrt(np.diag(cov))
        c = cov / np.outer(s, s)
        shrink.append(s)
        corr.append(np.max(np.abs(c - np.eye(len(sd))), axis=1))
    shrink, corr = np.mean(shrink, 0), np.mean(corr, 0)
    return {n: dict(prior_shrink=float(shrink[k]), max_abs_correlation=float(corr[k]))
            for k, n in enumerate(design.space.names)}
