r"""Windowed recursive least squares: on-line tuning of a degradation model's parameters.

Recursive least squares with forgetting factor λ over a moving window of W samples, to tune
the chosen model's parameters on-line as data stream in (paper §11.1): information-form,
linearised (extended) RLS,

$R_k = \lambda R_{k-1} + \varphi_k \varphi_k^\top - \lambda^W \varphi_{k-W}\varphi_{k-W}^\top$,
$r_k = \lambda r_{k-1} + \varphi_k \tilde y_k - \lambda^W \varphi_{k-W}\tilde y_{k-W}$,
$\theta_k = (R_k + \lambda^k R_0)^{-1}(r_k + \lambda^k R_0 \theta_0)$,

with $\varphi_k = \partial f(t_k; \theta)/\partial\theta$ at $\theta_{k-1}$ and the pseudo-measurement
$\tilde y_k = y_k - f(t_k;\theta_{k-1}) + \varphi_k^\top\theta_{k-1}$. For a model linear in θ this is
exactly the weighted least-squares fit over the last W samples (weights $\lambda^{k-j}$) with a
forgotten prior $N(\theta_0, R_0^{-1})$. For a nonlinear model the window mixes linearisations
made at different θ; ``relinearise=True`` (the default) instead re-linearises the whole window at
the current estimate at every sample — a Gauss–Newton step on the same weighted windowed cost
$\sum_j \lambda^{k-j} (y_j - f(t_j;\theta))^2 + \lambda^k \|\theta - \theta_0\|^2_{R_0}$ — at O(W p²) per sample,
which tracks parameter changes of nonlinear models far better (and is identical for linear ones).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["RLSState", "WindowedRLS"]


class RLSState(NamedTuple):
    """State of the windowed RLS estimator (information form).

    - ``theta``: ``(p,)`` current estimate; ``info``: ``(p, p)`` windowed information R_k (data only);
      ``vec``: ``(p,)`` r_k; ``prior_weight``: λ^k (weight left on the prior).
    - ``buf_phi`` ``(W, p)``, ``buf_y`` ``(W,)``: regressors and pseudo-measurements of the window
      (a ring buffer; with ``relinearise`` ``buf_y`` holds the raw measurements); ``buf_t`` ``(W,)``
      their times and ``buf_w`` ``(W,)`` their weights λ^age (``relinearise``); ``buf_used``
      ``(W,)``; ``count``: samples seen.
    """

    theta: Float[Array, " p"]
    info: Float[Array, "p p"]
    vec: Float[Array, " p"]
    prior_weight: Float[Array, ""]
    buf_phi: Float[Array, "W p"]
    buf_y: Float[Array, " W"]
    buf_t: Float[Array, " W"]
    buf_w: Float[Array, " W"]
    buf_used: Float[Array, " W"]
    count: Int[Array, ""]


class WindowedRLS(eqx.Module):
    r"""Extended recursive least squares with forgetting factor and a moving window (see module docstring).

    **Fields:**

    - ``model``: ``f(t, theta) -> scalar`` (static callable), e.g. a :class:`FittedExpression` ``.trend``.
    - ``theta0``: ``(p,)`` initial guess; ``prior_precision``: ``(p, p)`` R_0 = P_0^{-1}.
    - ``window``: W samples (static); ``forgetting``: λ in (0, 1] (static).
    - ``relinearise``: re-linearise the whole window at every sample (static, default True).
    """

    model: Callable = eqx.field(static=True)
    theta0: Float[Array, " p"]
    prior_precision: Float[Array, "p p"]
    window: int = eqx.field(static=True)
    forgetting: float = eqx.field(static=True)
    relinearise: bool = eqx.field(static=True)

    def __init__(self, model, theta0, prior_cov, *, window: int, forgetting: float = 1.0, relinearise: bool = True):
        theta0 = jnp.atleast_1d(jnp.asarray(theta0))
        prior_cov = jnp.asarray(prior_cov, theta0.dtype)
        if prior_cov.ndim == 1:
            prior_cov = jnp.diag(prior_cov)
        if prior_cov.shape != (theta0.shape[0],) * 2:
            raise ValueError(f"prior_cov must be (p,) or (p, p) for p = {theta0.shape[0]}, got {prior_cov.shape}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting}")
        self.model = model
        self.theta0 = theta0
        self.prior_precision = jnp.linalg.inv(prior_cov)
        self.window = window
        self.forgetting = forgetting
        self.relinearise = relinearise

    def init(self) -> RLSState:
        p = self.theta0.shape[0]
        dt = self.theta0.dtype
        return RLSState(
            theta=self.theta0,
            info=jnp.zeros((p, p), dt),
            vec=jnp.zeros((p,), dt),
            prior_weight=jnp.ones((), dt),
            buf_phi=jnp.zeros((self.window, p), dt),
            buf_y=jnp.zeros((self.window,), dt),
            buf_t=jnp.zeros((self.window,), dt),
            buf_w=jnp.zeros((self.window,), dt),
            buf_used=jnp.zeros((self.window,), dt),
            count=jnp.zeros((), jnp.int32),
        )

    def step(self, state: RLSState, t, y) -> RLSState:
        """Add the sample (t, y), drop the one leaving the window, re-solve θ. Non-finite y is skipped."""
        lam = self.forgetting
        dt = state.theta.dtype
        t = jnp.asarray(t, dt)
        y = jnp.asarray(y, dt)
        ok = jnp.isfinite(y)
        f = lambda th: self.model(t, th)
        fx, phi = jax.value_and_grad(f)(state.theta)
        y_t = jnp.where(ok, y, fx) - fx + phi @ state.theta
        slot = state.count % self.window
        old_phi, old_y, old_used = state.buf_phi[slot], state.buf_y[slot], state.buf_used[slot]
        if self.relinearise:
            return self._step_relinearised(state, t, y, ok)
        lw = lam**self.window
        info = lam * state.info + jnp.outer(phi, phi) - lw * old_used * jnp.outer(old_phi, old_phi)
        vec = lam * state.vec + phi * y_t - lw * old_used * old_phi * old_y
        prior_w = lam * state.prior_weight
        a = info + prior_w * self.prior_precision
        b = vec + prior_w * (self.prior_precision @ self.theta0)
        theta = jnp.linalg.solve(a, b)
        new = state._replace(
            theta=theta,
            info=info,
            vec=vec,
            prior_weight=prior_w,
            buf_phi=state.buf_phi.at[slot].set(phi),
            buf_y=state.buf_y.at[slot].set(y_t),
            buf_used=state.buf_used.at[slot].set(1.0),
            count=state.count + 1,
        )
        return jax.tree.map(lambda n, o: jnp.where(ok, n, o), new, state)

    def _step_relinearised(self, state: RLSState, t, y, ok) -> RLSState:
        lam = self.forgetting
        slot = state.count % self.window
        buf_t = state.buf_t.at[slot].set(t)
        buf_y = state.buf_y.at[slot].set(y)
        used = state.buf_used.at[slot].set(1.0)
        # weight lam^(k - j) of sample j at time k: age every slot, the new one has weight 1
        w = (lam * state.buf_w).at[slot].set(1.0) * used
        theta = state.theta
        f = jax.vmap(lambda tt: self.model(tt, theta))(buf_t)
        jac = jax.vmap(lambda tt: jax.grad(lambda th: self.model(tt, th))(theta))(buf_t)
        r = jnp.where(used > 0, buf_y - f, 0.0)
        jac = jnp.where(used[:, None] > 0, jac, 0.0)
        prior_w = lam * state.prior_weight
        a = jac.T @ (w[:, None] * jac) + prior_w * self.prior_precision
        b = jac.T @ (w * r) - prior_w * (self.prior_precision @ (theta - self.theta0))
        theta = theta + jnp.linalg.solve(a, b)
        new = state._replace(
            theta=theta, info=a, vec=b, prior_weight=prior_w, buf_t=buf_t, buf_y=buf_y, buf_w=w,
            buf_used=used, count=state.count + 1,
        )
        return jax.tree.map(lambda n, o: jnp.where(ok, n, o), new, state)

    def run(self, times: Float[Array, " T"], ys: Float[Array, " T"]) -> Float[Array, "T p"]:
        """Stream ``(times, ys)`` through :meth:`step` with ``lax.scan``; returns θ after each sample ``(T, p)``."""

        def body(s, inp):
            s = self.step(s, *inp)
            return s, s.theta

        _, thetas = jax.lax.scan(body, self.init(), (times, ys))
        return thetas
