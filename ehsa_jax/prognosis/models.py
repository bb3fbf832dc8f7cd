r"""Degradation state-space models for the particle filter (paper eq. 1, continuous part).

The filter tracks an **augmented state** $z = [x, \theta_1, \dots, \theta_p]$: the fault indicator
(feature) x and the parameters θ of the degradation model. Models are written for **one
particle**; the filter vmaps them over particles and units, and draws their noise in bulk.

The interface (:class:`AbstractDegradationModel`):

- ``sample_initial(key, n, dtype) -> (d, n)``: draws from the prior p(z_0), particles last
  (the batch-last layout is several times faster on CPU than ``(n, d)``: reductions and
  elementwise ops over a contiguous particle axis vectorise);
- ``transition(z, eps, t, dt) -> z'``: one step from t to t + dt given a standard draw ``eps``
  of shape ``(noise_dim,)`` from ``process_noise``;
- ``log_likelihood(y, z, t)``: log p(y | z) of one scalar measurement;
- ``indicator(z)``: the fault indicator compared with the hazard zone;
- ``check_params()``: the model with ``eqx.error_if`` guards on its parameters (traced values);
- ``predict_init`` / ``predict_step`` / ``predict_indicator``: the long-term prediction's carry
  (defaults: the state itself and ``transition``); a model may carry a cheaper equivalent.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from .noise import AbstractNoise, GaussianNoise, default_float


class AbstractDegradationModel(eqx.Module):
    """Interface of a degradation state-space model over an augmented state ``z`` ``(d,)``."""

    process_noise: eqx.AbstractVar[AbstractNoise]

    @property
    def state_dim(self) -> int:
        raise NotImplementedError

    @property
    def noise_dim(self) -> int:
        raise NotImplementedError

    def sample_initial(self, key: PRNGKeyArray, n: int, dtype=None) -> Float[Array, "d n"]:
        raise NotImplementedError

    def transition(self, z: Float[Array, " d"], eps: Float[Array, " q"], t, dt) -> Float[Array, " d"]:
        raise NotImplementedError

    def log_likelihood(self, y, z: Float[Array, " d"], t) -> Float[Array, ""]:
        raise NotImplementedError

    def indicator(self, z: Float[Array, " d"]) -> Float[Array, ""]:
        return z[0]

    def check_params(self) -> "AbstractDegradationModel":
        """The model with run-time (``eqx.error_if``) checks on its parameters; the default checks nothing."""
        return self

    def predict_init(self, z: Float[Array, " d"], t) -> Float[Array, " c"]:
        """The long-term prediction's carry for state ``z`` at time ``t`` [h] (default: ``z``)."""
        return z

    def predict_step(self, c: Float[Array, " c"], eps: Float[Array, " q"], t, dt) -> Float[Array, " c"]:
        """One prediction step of the carry from ``t`` to ``t + dt`` [h] (default: ``transition``)."""
        return self.transition(c, eps, t, dt)

    def predict_indicator(self, c: Float[Array, " c"], t) -> Float[Array, ""]:
        """The fault indicator of carry ``c`` at time ``t`` [h] (default: ``indicator``)."""
        return self.indicator(c)


def _arr(x, dtype):
    return jnp.asarray(x, dtype=dtype)


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _param_ok(xp, a, rule):
    """Elementwise validity of parameter ``a`` under ``rule`` ("any", ">= 0" or "> 0"), finite always; ``xp`` is np or jnp."""
    ok = xp.isfinite(a)
    if rule == ">= 0":
        ok = ok & (a >= 0)
    elif rule == "> 0":
        ok = ok & (a > 0)
    return ok


# ExpressionDegradation's parameters and what each allows (always finite)
_PARAM_RULES = (
    ("x0_mean", "any"),
    ("x0_std", ">= 0"),
    ("theta_mean", "any"),
    ("theta_std", ">= 0"),
    ("sigma_x", ">= 0"),
    ("sigma_theta", ">= 0"),
    ("sigma_y", "> 0"),
)


def _allowed(rule: str) -> str:
    return "finite" if rule == "any" else f"finite and {rule}"


def _validate(model, rules, name: str) -> None:
    """ValueError naming the field, its value and the allowed range for each concrete parameter out of its rule."""
    for field, rule in rules:
        value = getattr(model, field)
        if _is_concrete(value) and not np.all(_param_ok(np, np.asarray(value), rule)):
            raise ValueError(f"{name}: {field} must be {_allowed(rule)}, got {np.asarray(value).tolist()}")


def _with_checks(model, rules, name: str):
    """``model`` with an ``eqx.error_if`` on each parameter of ``rules`` (traced values)."""
    checked = {}
    for field, rule in rules:
        a = getattr(model, field)
        checked[field] = eqx.error_if(a, ~jnp.all(_param_ok(jnp, a, rule)), f"{name}: {field} must be {_allowed(rule)}")
    return eqx.tree_at(lambda m: [getattr(m, k) for k in checked], model, list(checked.values()))


class ExpressionDegradation(AbstractDegradationModel):
    r"""Fault indicator driven by a parametric trend g(t; θ) (e.g. a symbolic-regression model).

    Transition over a step dt [h] (increment form, so the trend is followed from wherever the
    state is, which is what lets the filter correct x and θ independently):

    $x_{k+1} = x_k + g(t_k + dt; \theta_k) - g(t_k; \theta_k) + \sigma_x \sqrt{dt}\, e_x$,
    $\theta_{k+1} = \theta_k + \sigma_\theta \sqrt{dt} \odot e_\theta$ (artificial random walk, if ``param_walk``),

    $e \sim$ ``process_noise`` (standard), and the measurement
    $y_k = x_k + \sigma_y v_k$, $v \sim$ ``measurement_noise`` (standard), so
    $\log p(y|z) = \log p_v((y - x)/\sigma_y) - \log \sigma_y$.

    Prior: $x_0 \sim \mathcal N(\mu_{x0}, s_{x0}^2)$, $\theta_0 \sim \mathcal N(\mu_\theta, \mathrm{diag}\, s_\theta^2)$.

    **Fields** (p parameters; x in the feature's unit [f], t in [h]):

    - ``trend``: ``g(t, theta) -> scalar``, static callable (t scalar [h], theta ``(p,)``) [f].
    - ``x0_mean``, ``x0_std``: prior of x_0 [f].
    - ``theta_mean``, ``theta_std``: prior of θ_0 ``(p,)`` [units of θ].
    - ``sigma_x``: process noise of x [f / sqrt(h)].
    - ``sigma_theta``: random-walk scale of θ ``(p,)`` [units of θ / sqrt(h)].
    - ``sigma_y``: measurement noise scale [f].
    - ``process_noise``, ``measurement_noise``: standard noise families (Gaussian by default).
    - ``param_walk``: static; False freezes θ (noise_dim = 1), e.g. for long-term prediction.

    Concrete parameters are validated at construction (``ValueError`` naming the field, the value
    and the allowed range: every field finite, standard deviations >= 0, ``sigma_y`` > 0);
    traced ones by :meth:`check_params`, which :func:`~ehsa_jax.prognosis.run_filter` and
    :func:`~ehsa_jax.prognosis.predict_rul` apply.

    With θ frozen the long-term prediction carries the detrended indicator
    $s = x - g(t; \theta)$, a random walk $s_{k+1} = s_k + \sigma_x \sqrt{dt}\, e_x$, and reads
    $x_k = s_k + g(t_k; \theta)$: the same process as ``transition`` (exact in real arithmetic) at
    one trend evaluation per step instead of two.
    """

    trend: Callable = eqx.field(static=True)
    x0_mean: Float[Array, ""]
    x0_std: Float[Array, ""]
    theta_mean: Float[Array, " p"]
    theta_std: Float[Array, " p"]
    sigma_x: Float[Array, ""]
    sigma_theta: Float[Array, " p"]
    sigma_y: Float[Array, ""]
    process_noise: AbstractNoise
    measurement_noise: AbstractNoise
    param_walk: bool = eqx.field(static=True)

    def __init__(
        self,
        trend: Callable,
        *,
        x0_mean,
        x0_std,
        theta_mean,
        theta_std,
        sigma_x,
        sigma_theta,
        sigma_y,
        process_noise: AbstractNoise | None = None,
        measurement_noise: AbstractNoise | None = None,
        param_walk: bool = True,
        dtype=None,
    ):
        if dtype is None:
            # keep the dtype of an array prior (so dataclasses.replace preserves float32 models)
            given = getattr(x0_mean, "dtype", None)
            dtype = given if given is not None and jnp.issubdtype(given, jnp.floating) else default_float()
        self.trend = trend
        self.x0_mean = _arr(x0_mean, dtype)
        self.x0_std = _arr(x0_std, dtype)
        self.theta_mean = jnp.atleast_1d(_arr(theta_mean, dtype))
        self.theta_std = jnp.broadcast_to(_arr(theta_std, dtype), self.theta_mean.shape)
        self.sigma_x = _arr(sigma_x, dtype)
        self.sigma_theta = jnp.broadcast_to(_arr(sigma_theta, dtype), self.theta_mean.shape)
        self.sigma_y = _arr(sigma_y, dtype)
        self.process_noise = GaussianNoise() if process_noise is None else process_noise
        self.measurement_noise = GaussianNoise() if measurement_noise is None else measurement_noise
        self.param_walk = param_walk
        _validate(self, _PARAM_RULES, "ExpressionDegradation")

    def check_params(self) -> "ExpressionDegradation":
        """The model with ``eqx.error_if`` checks of every parameter (for traced values; see the class docstring)."""
        model = _with_checks(self, _PARAM_RULES, "ExpressionDegradation")
        return eqx.tree_at(
            lambda m: (m.process_noise, m.measurement_noise),
            model,
            (self.process_noise.check_params(), self.measurement_noise.check_params()),
        )

    @property
    def n_params(self) -> int:
        return self.theta_mean.shape[0]

    @property
    def state_dim(self) -> int:
        return 1 + self.n_params

    @property
    def noise_dim(self) -> int:
        return self.state_dim if self.param_walk else 1

    @property
    def dtype(self):
        return self.x0_mean.dtype

    def with_frozen_params(self) -> "ExpressionDegradation":
        """The same model with θ held constant (noise only on x): cheaper long-term prediction."""
        return dataclasses.replace(self, param_walk=False)

    def astype(self, dtype) -> "ExpressionDegradation":
        """Cast every floating array leaf to ``dtype`` (e.g. float32 for fleet sweeps)."""
        return jax.tree.map(
            lambda a: a.astype(dtype) if eqx.is_array(a) and jnp.issubdtype(a.dtype, jnp.floating) else a, self
        )

    def sample_initial(self, key, n, dtype=None):
        dtype = self.dtype if dtype is None else dtype
        e = jax.random.normal(key, (self.state_dim, n), dtype)
        mean = jnp.concatenate([self.x0_mean[None], self.theta_mean]).astype(dtype)
        std = jnp.concatenate([self.x0_std[None], self.theta_std]).astype(dtype)
        return mean[:, None] + std[:, None] * e

    def transition(self, z, eps, t, dt):
        x, theta = z[0], z[1:]
        sq = jnp.sqrt(dt)
        dx = self.trend(t + dt, theta) - self.trend(t, theta)
        x_new = x + dx + self.sigma_x * sq * eps[0]
        if self.param_walk:
            theta = theta + self.sigma_theta * sq * eps[1:]
        return jnp.concatenate([x_new[None], theta])

    def log_likelihood(self, y, z, t):
        return self.measurement_noise.log_prob((y - z[0]) / self.sigma_y) - jnp.log(self.sigma_y)

    def predict_init(self, z, t):
        if self.param_walk:
            return z
        return z.at[0].add(-self.trend(t, z[1:]))

    def predict_step(self, c, eps, t, dt):
        if self.param_walk:
            return self.transition(c, eps, t, dt)
        return c.at[0].add(self.sigma_x * jnp.sqrt(dt) * eps[0])

    def predict_indicator(self, c, t):
        if self.param_walk:
            return c[0]
        return c[0] + self.trend(t, c[1:])


def exponential_trend(t, theta):
    r"""$g(t; a, b) = a\,e^{b t}$ (θ = [a, b]; a in [f], b in [1/h]); the constant offset cancels in increments."""
    return theta[0] * jnp.exp(theta[1] * t)


def power_trend(t, theta):
    r"""$g(t; a, b) = a\, t^{b}$ for t >= 0 (θ = [a, b]; a in [f / h^b], b [-])."""
    return theta[0] * jnp.power(jnp.maximum(t, 0.0), theta[1])


def linear_trend(t, theta):
    r"""$g(t; v) = v\, t$ (θ = [v], v in [f/h]): with Gaussian noise the model is linear-Gaussian."""
    return theta[0] * t


# JumpDiffusionDegradation's scalar parameters and what each allows (always finite)
_JUMP_RULES = (
    ("x0_mean", "any"),
    ("x0_std", ">= 0"),
    ("drift", "any"),
    ("sigma_x", ">= 0"),
    ("rate_mean", ">= 0"),
    ("log_size_mean", "any"),
    ("log_size_std", ">= 0"),
    ("sigma_y", "> 0"),
    ("sigma_y_rel", ">= 0"),
)


class JumpProcessNoise(AbstractNoise):
    """The draws of one jump-diffusion step, ``(3, ...)``: row 0 (diffusion) and row 2 (log jump
    size) standard normal, row 1 (the jump event) uniform on [0, 1). A uniform compared with the
    jump probability replaces a normal mapped through Φ: the erfc of Φ was half the cost of a
    prediction step in float64."""

    def sample(self, key, shape, dtype=None):
        dtype = default_float() if dtype is None else dtype
        if len(shape) < 1 or shape[0] != 3:
            raise ValueError(f"JumpProcessNoise: shape must be (3, ...), got {shape}")
        k_n, k_u = jax.random.split(key)
        e = jax.random.normal(k_n, (2,) + tuple(shape[1:]), dtype)
        u = jax.random.uniform(k_u, (1,) + tuple(shape[1:]), dtype)
        return jnp.concatenate([e[:1], u, e[1:]])


class JumpDiffusionDegradation(AbstractDegradationModel):
    r"""Fault indicator that grows by random jumps on a slow drift: a compound-Poisson process.

    For faults that grow by discrete events (a jet pipe bent a little further by each gust above
    its deformation threshold, docs/model.md §3.3) a smooth trend cannot forecast the next event;
    this model describes the growth as what it is. Over a step dt [h]:

    $x_{k+1} = x_k + \mu\, dt + \sigma_x \sqrt{dt}\, e_0 + J\, \mathbb 1[u < 1 - e^{-\lambda\, dt}]$,
    $J = \exp(m + s\, e_2)$,

    with $e_0, e_2 \sim \mathcal N(0, 1)$ and $u \sim U[0, 1)$ (:class:`JumpProcessNoise`): at most
    one jump per step (the step is taken short against 1/λ; the error, the probability of two jumps
    in one step, is about $(\lambda dt)^2 / 2$), jumps of lognormal size (always in the direction of
    the fault), a drift μ and a diffusion σ_x for the growth between jumps. The measurement is
    $y = x + \sigma(x)\, v$ with a noise that grows with the indicator,
    $\sigma(x) = \sigma_y + \rho\, |x|$ (a condition-dependent gain multiplies the indicator, so its
    scatter scales with it), $v \sim$ ``measurement_noise``.

    **State** $z = [x, \lambda, m, s]$: the indicator [f], the jump rate λ [1/h] and the log-size
    mean m and std s [log f], the last three constant in time (a particle's own parameters; the
    filter or the caller sets them). Prior: $x_0 \sim \mathcal N(\mu_{x0}, s_{x0}^2)$; λ, m, s at
    ``rate_mean``, ``log_size_mean``, ``log_size_std``.

    **Fields:** ``x0_mean``, ``x0_std`` [f]; ``drift`` μ [f/h]; ``sigma_x`` [f/√h]; ``rate_mean``
    [1/h]; ``log_size_mean`` [log f]; ``log_size_std`` [-]; ``sigma_y`` [f]; ``sigma_y_rel`` ρ [-];
    ``process_noise`` (:class:`JumpProcessNoise`) and ``measurement_noise``.
    Concrete values are validated at construction (``ValueError`` naming the field), traced ones
    by :meth:`check_params`.
    """

    x0_mean: Float[Array, ""]
    x0_std: Float[Array, ""]
    drift: Float[Array, ""]
    sigma_x: Float[Array, ""]
    rate_mean: Float[Array, ""]
    log_size_mean: Float[Array, ""]
    log_size_std: Float[Array, ""]
    sigma_y: Float[Array, ""]
    sigma_y_rel: Float[Array, ""]
    process_noise: AbstractNoise
    measurement_noise: AbstractNoise

    def __init__(self, *, x0_mean, x0_std, drift, sigma_x, rate_mean, log_size_mean, log_size_std, sigma_y,
                 sigma_y_rel=0.0, measurement_noise: AbstractNoise | None = None, dtype=None):
        dtype = default_float() if dtype is None else dtype
        for name, value in (("x0_mean", x0_mean), ("x0_std", x0_std), ("drift", drift), ("sigma_x", sigma_x),
                            ("rate_mean", rate_mean), ("log_size_mean", log_size_mean),
                            ("log_size_std", log_size_std), ("sigma_y", sigma_y), ("sigma_y_rel", sigma_y_rel)):
            setattr(self, name, _arr(value, dtype))
        self.process_noise = JumpProcessNoise()
        self.measurement_noise = GaussianNoise() if measurement_noise is None else measurement_noise
        _validate(self, _JUMP_RULES, "JumpDiffusionDegradation")

    def check_params(self) -> "JumpDiffusionDegradation":
        """The model with ``eqx.error_if`` checks of every parameter (for traced values)."""
        model = _with_checks(self, _JUMP_RULES, "JumpDiffusionDegradation")
        return eqx.tree_at(lambda m: m.measurement_noise, model, self.measurement_noise.check_params())

    @property
    def state_dim(self) -> int:
        return 4

    @property
    def noise_dim(self) -> int:
        return 3

    @property
    def dtype(self):
        return self.x0_mean.dtype

    def sample_initial(self, key, n, dtype=None):
        dtype = self.dtype if dtype is None else dtype
        x = self.x0_mean.astype(dtype) + self.x0_std.astype(dtype) * jax.random.normal(key, (1, n), dtype)
        par = jnp.stack([self.rate_mean, self.log_size_mean, self.log_size_std]).astype(dtype)
        return jnp.concatenate([x, jnp.broadcast_to(par[:, None], (3, n))])

    def jump_probability(self, rate, dt):
        r"""P(a jump within dt) = $1 - e^{-\lambda\, dt}$ [-]."""
        return -jnp.expm1(-rate * dt)

    def transition(self, z, eps, t, dt):
        x, rate, m, s = z[0], z[1], z[2], z[3]
        jump = eps[1] < self.jump_probability(rate, dt)
        size = jnp.exp(m + s * eps[2])
        x_new = x + self.drift * dt + self.sigma_x * jnp.sqrt(dt) * eps[0] + jnp.where(jump, size, 0.0)
        return z.at[0].set(x_new)

    def noise_scale(self, x):
        r"""$\sigma(x) = \sigma_y + \rho\, |x|$ [f]."""
        return self.sigma_y + self.sigma_y_rel * jnp.abs(x)

    def log_likelihood(self, y, z, t):
        sd = self.noise_scale(z[0])
        return self.measurement_noise.log_prob((y - z[0]) / sd) - jnp.log(sd)
