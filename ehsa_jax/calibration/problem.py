"""The calibration problem: the rig tests through the simulator, residuals, the robust loss."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import paths as PP
from .. import rig as RG
from ..config import nominal
from ..params import PairParams
from ..simulate import DT, SOLVER, simulate_batch
from .likelihood import MAX_ORDER, N_MC, WINDOW, NoiseModel, dithered, fit_noise_model, noise_keys, whiten
from .space import Space, make_space, prior_residuals, to_physical

HUBER_DELTA = 3.0  # residuals beyond 3 sigma count linearly (outliers)


class RigBatch(eqx.Module):
    """Rig data as arrays: the test definitions and the measurements (``B`` tests, ``T`` ticks)."""

    inputs: Any  # PairInputs (B, T)
    current: jax.Array  # (B, T, 2) A
    open_loop: jax.Array  # (B,) bool
    data: jax.Array  # (B, T, 2, 4) measured lvdt, spool_lvt, dp, coil_current
    sigma: jax.Array  # (4,) channel sigmas
    mask: jax.Array  # (B, T) 1.0 on the recorded ticks of each test, else 0.0
    tests: tuple[str, ...] = eqx.field(static=True)
    lengths: tuple[int, ...] = eqx.field(static=True)  # recorded ticks per test

    @property
    def n_valid(self) -> int:
        """Recorded ticks over all tests."""
        return int(sum(self.lengths))


def rig_batch(params: PairParams, rig: RG.RigData) -> RigBatch:
    """Arrays of a `RigData` for the calibration model (dtype of ``params``)."""
    dt = params.dtype
    inputs = RG.test_inputs(params, rig.x_cmd, rig.active, rig.k_load)
    data = jnp.stack([jnp.asarray(rig.signals[c], dt) for c in RG.CHANNELS], axis=-1)
    sigma = jnp.asarray([rig.meta["sigma"][c] for c in RG.CHANNELS], dt)
    return RigBatch(inputs, jnp.asarray(rig.current, dt), jnp.asarray(rig.open_loop), data, sigma,
                    jnp.asarray(rig.mask, dt), tuple(rig.tests), tuple(int(n) for n in rig.lengths))


CHUNK = 8  # tests per simulation call (module doc of `model_signals`)


def model_signals(params: PairParams, batch: RigBatch, *, dt: float = DT, solver: str = SOLVER,
                  checkpoint: bool = False, keys=None, chunk: int = CHUNK):
    r"""Sensor outputs of the rig tests, ``(B, T, 2, 4)`` (lvdt, spool_lvt, dp, coil_current).

    The rig tests run through `ehsa_jax.simulate.simulate_batch` — the simulator's own tick —
    with ideal converters: each actuator's ECU reads its LVDT, runs the PI law and applies last
    tick's current; the open-loop tests of the batch apply the rig's current instead
    (``open_loop`` mask). Sensor outputs saturate at their ranges as the ADCs do; the coil current
    is lane 1's. Without ``keys`` the sensors are noise-free (the model y0); with ``keys`` ``(B,)``
    one noise realisation of the dithered model (`ehsa_jax.calibration.likelihood.dithered`).
    ``checkpoint`` wraps each tick in `jax.checkpoint`.

    Batches of more than ``chunk`` tests run ``chunk`` at a time (`jax.lax.map`): XLA:CPU compiles
    the simulator's loops into single kernels only while their state stays small (docs/design.md,
    "Scale"), and a Jacobian tangent on top of 8 tests already reaches that size (two nested
    tangents: 4 tests).
    """
    b = batch.data.shape[0]
    noise = keys is not None
    p = dithered(params) if noise else params

    def run(inputs, current, open_loop, k):
        res = simulate_batch(p, inputs, k, dt=dt, solver=solver, converters="ideal", noise=noise,
                             current=current, open_loop=open_loop, record=RG.CHANNELS, checkpoint=checkpoint)
        sig = res.signals
        return jnp.stack([sig[c][..., 0] if c == "coil_current" else sig[c] for c in RG.CHANNELS], axis=-1)

    if b <= chunk:
        return run(batch.inputs, batch.current, batch.open_loop, keys)
    n_chunk = -(-b // chunk)
    pad = n_chunk * chunk - b

    def split(a):
        a = jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]) if pad else a
        return a.reshape((n_chunk, chunk) + a.shape[1:])

    xs = jax.tree.map(split, (batch.inputs, batch.current, batch.open_loop, keys))
    out = jax.lax.map(lambda x: run(*x), xs)
    return out.reshape((n_chunk * chunk,) + out.shape[2:])[:b]


def jacobian(f, z):
    r"""Forward-mode Jacobian of ``f`` at ``z`` ``(n,)``: ``(f(z), J)`` with J of shape ``f(z).shape + (n,)``.

    One JVP per parameter in a `jax.lax.map` rather than `jax.jacfwd`'s n tangents at once: a
    single tangent keeps the simulator's loops small enough for XLA:CPU to run each as one kernel
    (docs/design.md, "Calibration": 10 sequential JVPs cost 0.74 s where ``jacfwd`` took 1.1–1.3 s).
    """
    y = f(z)
    eye = jnp.eye(z.shape[0], dtype=z.dtype)
    cols = jax.lax.map(lambda e: jax.jvp(f, (z,), (e,))[1], eye)
    return y, jnp.moveaxis(cols, 0, -1)


class Problem(eqx.Module):
    """A calibration problem: the base pair, the rig batch, the per-group residual scales and the
    parameter space (static).

    ``noise``: the rig's likelihood (`ehsa_jax.calibration.likelihood.NoiseModel`: the
    noise-induced shift and the whitening of the residuals), or None for the noise-free model
    with independent residuals of scales ``group_scale`` ``(B, 2, 4)``, which multiply each
    channel's sensor sigma per (test, actuator, channel) and which `rescale` sets from the
    residuals of a first fit (the "ideal" likelihood).
    """

    base: PairParams
    batch: RigBatch
    group_scale: jax.Array
    space: Space = eqx.field(static=True)
    dt: float = eqx.field(static=True, default=DT)
    solver: str = eqx.field(static=True, default=SOLVER)
    robust: str = eqx.field(static=True, default="huber")
    delta: float = eqx.field(static=True, default=HUBER_DELTA)
    noise: NoiseModel | None = None

    @property
    def n_params(self) -> int:
        return len(self.space.names)

    @property
    def n_residuals(self) -> int:
        """Residuals of the recorded ticks: 8 per tick (4 channels × 2 actuators)."""
        return self.batch.n_valid * int(np.prod(self.batch.data.shape[2:]))


def make_problem(rig: RG.RigData, names: Sequence[str] | None = None, *, base: PairParams | None = None,
                 robust: str = "huber", **kw) -> Problem:
    """Build a `Problem` from rig data (``base`` default: the nominal pair in float64)."""
    if robust not in ("huber", "student_t"):
        raise ValueError(f"robust must be 'huber' or 'student_t', got {robust!r}")
    base = base if base is not None else nominal(jnp.float64)
    batch = rig_batch(base, rig)
    scale = jnp.ones(batch.data.shape[:1] + batch.data.shape[2:], base.dtype)
    return Problem(base, batch, scale, make_space(names), robust=robust, **kw)


def with_space(prob: Problem, names: Sequence[str]) -> Problem:
    """The same problem with another set of calibrated parameters."""
    return Problem(prob.base, prob.batch, prob.group_scale, make_space(names), prob.dt, prob.solver, prob.robust,
                   prob.delta, prob.noise)


def with_noise(prob: Problem, noise: NoiseModel | None) -> Problem:
    """The same problem with another likelihood (`ehsa_jax.calibration.likelihood.NoiseModel`, or None)."""
    return dataclasses.replace(prob, noise=noise)


def rescale(prob: Problem, z, floor: float = 1.0) -> Problem:
    """Set the per-group residual scales to the robust spread of the residuals at ``z`` (>= ``floor``).

    Robust spread: 1.4826 MAD about the median, combined with the median itself (a bias counts as
    misfit), in units of the current scales.
    """
    r = np.asarray(_residuals_jit(prob, jnp.asarray(z, prob.base.dtype))).reshape(prob.batch.data.shape)
    r = np.where(np.asarray(prob.batch.mask, bool)[:, :, None, None], r, np.nan)
    med = np.nanmedian(r, axis=1)
    mad = 1.4826 * np.nanmedian(np.abs(r - med[:, None]), axis=1)
    s = np.maximum(np.sqrt(mad**2 + med**2), floor) * np.asarray(prob.group_scale)
    return eqx.tree_at(lambda p: p.group_scale, prob, jnp.asarray(s, prob.base.dtype))


def params_at(prob: Problem, z) -> PairParams:
    """The pair with the calibrated parameters at unconstrained ``z``."""
    return PP.set_values(prob.base, prob.space.refs, to_physical(prob.space, z))


def residuals(prob: Problem, z, *, checkpoint: bool = False):
    """Residuals flattened ``(B·T·2·4,)``, zero past each test's length: whitened residuals of the
    rig's likelihood (``prob.noise``), else (model − data)/(σ_c · group scale)."""
    sig = model_signals(params_at(prob, z), prob.batch, dt=prob.dt, solver=prob.solver, checkpoint=checkpoint)
    mask = prob.batch.mask[:, :, None, None]
    if prob.noise is None:
        scale = prob.batch.sigma[None, None, None, :] * prob.group_scale[:, None, :, :]
        return (mask * (sig - prob.batch.data) / scale).reshape(-1)
    b, t = sig.shape[:2]
    r = (mask * (sig + prob.noise.shift - prob.batch.data) / prob.batch.sigma).reshape(b, t, 8)
    return (mask * whiten(prob.noise, r).reshape(sig.shape)).reshape(-1)


@eqx.filter_jit
def _residuals_jit(prob: Problem, z):
    return residuals(prob, z)


@eqx.filter_jit
def _residuals_and_jacobian(prob: Problem, z):
    return jacobian(lambda q: residuals(prob, q), z)


@eqx.filter_jit
def batch_loss(prob: Problem, z):
    """`loss` at each row of ``z`` ``(S, n)`` (one after the other, `jax.lax.map`), ``(S,)``."""
    return jax.lax.map(lambda q: loss(prob, q), z)


@eqx.filter_jit
def realisations(prob: Problem, z, keys):
    """``(M, B, T, 2, 4)`` noise realisations of the rig tests at ``z`` (keys ``(M, B)``), one after the other."""
    params = params_at(prob, z)
    return jax.lax.map(lambda k: model_signals(params, prob.batch, dt=prob.dt, solver=prob.solver, keys=k), keys)


def rho(prob: Problem, r):
    """Robust loss per residual: Huber (δ) or Student-t (ν = 4, scaled so that ρ ≈ r²/2 near 0)."""
    d = prob.delta
    if prob.robust == "huber":
        a = jnp.abs(r)
        return jnp.where(a <= d, 0.5 * r * r, d * (a - 0.5 * d))
    nu = 4.0
    return 0.5 * (nu + 1.0) * jnp.log1p(r * r / nu) * nu / (nu + 1.0)


def irls_weights(prob: Problem, r):
    """ρ'(r)/r: the iteratively-reweighted least-squares weights of the robust loss."""
    if prob.robust == "huber":
        return jnp.minimum(1.0, prob.delta / jnp.maximum(jnp.abs(r), 1e-300))
    nu = 4.0
    return nu / (nu + r * r)


def objective(prob: Problem, z, *, checkpoint: bool = False):
    """Σ ρ(r) + ½ Σ prior residuals² (the negative log posterior of the fit, up to constants)."""
    r = residuals(prob, z, checkpoint=checkpoint)
    return jnp.sum(rho(prob, r)) + 0.5 * jnp.sum(prior_residuals(prob.space, z) ** 2)


def loss(prob: Problem, z, *, checkpoint: bool = False):
    """`objective` per residual (the figure reported as the loss)."""
    return objective(prob, z, checkpoint=checkpoint) / prob.n_residuals


@eqx.filter_jit
def signals_at(prob: Problem, z):
    """Model signals ``(B, T, 2, 4)`` of the rig tests at ``z``."""
    return model_signals(params_at(prob, z), prob.batch, dt=prob.dt, solver=prob.solver)


def estimate_noise(prob: "Problem", z, key, *, n_mc: int = N_MC, max_order: int = MAX_ORDER,
                   window: int = WINDOW) -> NoiseModel:
    r"""The `NoiseModel` of a calibration problem at unconstrained ``z``: ``n_mc`` realisations of the
    dithered model with sensor noise (`realisations`), the noise-free signals y0 at ``z``,
    `ehsa_jax.calibration.likelihood.fit_noise_model`."""
    keys = noise_keys(key, n_mc, prob.batch.data.shape[0])
    real = np.asarray(realisations(prob, jnp.asarray(z, prob.base.dtype), keys))
    y0 = np.asarray(signals_at(prob, jnp.asarray(z, prob.base.dtype)))
    return fit_noise_model(real, y0, np.asarray(prob.batch.sigma), np.asarray(prob.batch.lengths),
                           max_order=max_order, window=window)
