r"""Fault classification: an MLP on nominal-minus-actual feature differences, trained by Bayesian regularisation (the paper §9.1).

After a detection, the fault is isolated by a neural network "analyzing the differences between
nominal and actual feature values", trained by "Bayesian regulation backpropagation" (MATLAB's
``trainbr``: MacKay's evidence framework, Foresee & Hagan 1997). Here:

- **Model.** ``eqx.nn.MLP`` (tanh hidden layers) from the standardised differences
  $\delta = x_{act} - x_{nom}$ (shift and scale fitted on the training rows) to class logits, with
  a softmax likelihood over the classes (`CLASSES`: the registered fault modes, crack,
  demagnetization, jet pipe, backlash, ...).
- **Objective.** $M(w) = \beta E_D + \alpha E_W$ with $E_D = -\sum_i \log p(y_i | \delta_i, w)$
  (cross-entropy, summed) and $E_W = \tfrac12 \lVert w \rVert^2$ (every weight and bias).
- **β fixed at 1.** ``trainbr`` re-estimates β = (N − γ)/(2E_D) because its squared-error
  likelihood has a free noise precision. A categorical likelihood has none: it is fully specified
  by the class probabilities, and a β ≠ 1 would be a temperature with no probabilistic meaning.
  So β = 1 and only α is re-estimated, as in MacKay's evidence framework for classification
  networks (MacKay 1992, Neural Computation 4(5), 720-736).
- **α from the evidence.** With the Laplace approximation at the minimum w* of M and the
  Gauss-Newton Hessian of the data term, $H = \sum_i J_i^\top (\mathrm{diag}(p_i) - p_i p_i^\top) J_i$
  ($J_i$ the Jacobian of the logits with respect to w: positive semi-definite, unlike the full
  Hessian away from the minimum), $A = H + \alpha I$:

  $$\gamma = N_w - \alpha\, \mathrm{tr}(A^{-1}) = \sum_j \frac{\lambda_j}{\lambda_j + \alpha},\qquad
    \alpha \leftarrow \frac{\gamma}{2 E_W(w^*)},$$

  $$\log p(D | \alpha) = -E_D(w^*) - \alpha E_W(w^*) - \tfrac12 \log\det A + \tfrac{N_w}{2}\log\alpha$$

  (λ_j the eigenvalues of H; γ the effective number of parameters). The constant
  $\log(h!\,2^h)$ of the hidden-unit symmetries is left out (it does not depend on α).
- **Loop.** ``n_outer`` rounds of: ``n_inner`` full-batch optax steps on M at the current α (one
  ``eqx.filter_jit`` region holds the whole fit, grad and update included, as ``lax.scan``s),
  then the evidence, γ and the new α. Adam does not reach w* exactly, so the evidence is that
  of the approximate minimum; :class:`EvidenceHistory` records it every round.

Training rows carry 0/1 (or any non-negative) weights, so :func:`leave_one_group_out` vmaps one
compiled fit over the folds.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray

from ..faults import registry

CLASSES = registry.MODES
"""The fault classes: the registered fault modes, in order (`ehsa_jax.faults.registry`; live)."""


class TrainConfig(eqx.Module):
    """Static training settings.

    - ``width``, ``depth``: hidden units per layer and hidden layers of the MLP [-] (depth 0: a linear softmax model).
    - ``n_outer``: evidence rounds (α re-estimations) [-]; ``n_inner``: optimiser steps per round [-].
    - ``learning_rate``: Adam step size [-] (on standardised inputs).
    - ``alpha0``: initial weight-decay coefficient α [-].
    """

    width: int = eqx.field(static=True, default=8)
    depth: int = eqx.field(static=True, default=1)
    n_outer: int = eqx.field(static=True, default=12)
    n_inner: int = eqx.field(static=True, default=150)
    learning_rate: float = eqx.field(static=True, default=0.02)
    alpha0: float = eqx.field(static=True, default=0.01)

    def __check_init__(self):
        for name, least in (("width", 1), ("depth", 0), ("n_outer", 1), ("n_inner", 1)):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= least):
                raise ValueError(f"{name} must be an int >= {least}, got {v!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate!r}")
        if not self.alpha0 > 0:
            raise ValueError(f"alpha0 must be > 0, got {self.alpha0!r}")


class FaultClassifier(eqx.Module):
    """The classifier: input standardisation and the MLP.

    - ``mlp``: ``eqx.nn.MLP`` from F standardised differences to K logits.
    - ``shift``, ``scale``: ``(F,)`` mean and standard deviation of the training differences [feature units].
    """

    mlp: eqx.nn.MLP
    shift: Float[Array, " F"]
    scale: Float[Array, " F"]

    def __call__(self, delta: Float[Array, " F"]) -> Float[Array, " K"]:
        """Class logits of one difference vector δ = x_act − x_nom ``(F,)``."""
        return self.mlp((delta - self.shift) / self.scale)


class EvidenceHistory(NamedTuple):
    """One entry per evidence round (``(n_outer,)`` each; a leading fold axis when vmapped).

    ``alpha`` (used in the round) [-], ``gamma`` effective parameters [-], ``log_evidence`` log p(D|α)
    [nats], ``data_error`` E_D [nats], ``weight_error`` E_W [-], ``accuracy`` on the weighted training rows [-].
    """

    alpha: Float[Array, " R"]
    gamma: Float[Array, " R"]
    log_evidence: Float[Array, " R"]
    data_error: Float[Array, " R"]
    weight_error: Float[Array, " R"]
    accuracy: Float[Array, " R"]


class LOGOResult(NamedTuple):
    """Leave-one-group-out evaluation.

    - ``accuracy``: fraction of all rows classified right, each by the model that did not see its group [-].
    - ``confusion``: ``(K, K)`` counts, row = true class, column = predicted [-].
    - ``group_ids``: ``(G,)`` the groups, in fold order; ``group_accuracy``: ``(G,)`` accuracy per held-out group [-].
    - ``predicted``: ``(N,)`` the held-out prediction of every row.
    - ``history``: :class:`EvidenceHistory` per fold, ``(G, n_outer)``.
    """

    accuracy: Float[Array, ""]
    confusion: Int[Array, "K K"]
    group_ids: Int[Array, " G"]
    group_accuracy: Float[Array, " G"]
    predicted: Int[Array, " N"]
    history: EvidenceHistory


def feature_differences(
    actual: Float[ArrayLike, "... F"], nominal: Float[ArrayLike, "... F"], *, relative: bool = False
) -> Float[Array, "... F"]:
    r"""The classifier's input δ = x_act − x_nom [feature units], or (x_act − x_nom)/|x_nom| [-] when ``relative``."""
    a, m = jnp.asarray(actual), jnp.asarray(nominal)
    d = a - jnp.broadcast_to(m, a.shape)
    if relative:
        den = jnp.abs(jnp.broadcast_to(m, a.shape))
        d = d / jnp.where(den > 0, den, 1.0)
    return d


def _data_error(mlp, z, y, w):
    logits = jax.vmap(mlp)(z)
    nll = -jnp.take_along_axis(jax.nn.log_softmax(logits), y[:, None], axis=1)[:, 0]
    return jnp.sum(w * nll), logits


def _weight_error(mlp):
    return 0.5 * sum(jnp.sum(p**2) for p in jax.tree.leaves(eqx.filter(mlp, eqx.is_inexact_array)))


def _evidence(mlp, z, y, w, alpha):
    """γ, log-evidence, E_D, E_W and training accuracy at the current weights (module doc)."""
    params, static = eqx.partition(mlp, eqx.is_inexact_array)
    flat, unravel = ravel_pytree(params)
    n_w = flat.shape[0]

    def logits_of(theta, zi):
        return eqx.combine(unravel(theta), static)(zi)

    J = jax.vmap(jax.jacrev(logits_of), in_axes=(None, 0))(flat, z)  # (N, K, N_w)
    p = jax.nn.softmax(jax.vmap(mlp)(z))  # (N, K)
    # Gauss-Newton: J^T (diag p - p p^T) J, weighted by the row weights
    Jp = jnp.einsum("nk,nkw->nw", p, J)
    H = jnp.einsum("n,nkv,nk,nkw->vw", w, J, p, J) - jnp.einsum("n,nv,nw->vw", w, Jp, Jp)
    lam = jnp.clip(jnp.linalg.eigvalsh(0.5 * (H + H.T)), 0.0, None)
    gamma = jnp.sum(lam / (lam + alpha))
    e_d, logits = _data_error(mlp, z, y, w)
    e_w = _weight_error(mlp)
    log_ev = -e_d - alpha * e_w - 0.5 * jnp.sum(jnp.log(lam + alpha)) + 0.5 * n_w * jnp.log(alpha)
    acc = jnp.sum(w * (jnp.argmax(logits, axis=1).astype(jnp.int32) == y).astype(w.dtype)) / jnp.sum(w)
    return gamma, log_ev, e_d, e_w, acc


def init_classifier(
    key: PRNGKeyArray, x: Float[ArrayLike, "N F"], n_classes: int | None = None, *,
    weights: Optional[Float[ArrayLike, " N"]] = None, config: TrainConfig = TrainConfig(),
) -> FaultClassifier:
    """An untrained :class:`FaultClassifier` whose standardisation is fitted on the (weighted) rows of
    ``x``; ``n_classes`` K (default: one per entry of `CLASSES`)."""
    n_classes = len(CLASSES) if n_classes is None else n_classes
    x = jnp.asarray(x)
    w = jnp.ones(x.shape[:1], x.dtype) if weights is None else jnp.asarray(weights, x.dtype)
    wn = w / jnp.sum(w)
    shift = jnp.sum(wn[:, None] * x, axis=0)
    sd = jnp.sqrt(jnp.sum(wn[:, None] * (x - shift[None, :]) ** 2, axis=0))
    scale = jnp.where(sd > 0, sd, 1.0)
    mlp = eqx.nn.MLP(x.shape[1], n_classes, config.width, config.depth, activation=jax.nn.tanh,
                     dtype=x.dtype, key=key)
    return FaultClassifier(mlp=mlp, shift=shift, scale=scale)


def fit(
    key: PRNGKeyArray,
    x: Float[ArrayLike, "N F"],
    y: Int[ArrayLike, " N"],
    n_classes: int | None = None,
    *,
    weights: Optional[Float[ArrayLike, " N"]] = None,
    config: TrainConfig = TrainConfig(),
) -> tuple[FaultClassifier, EvidenceHistory]:
    r"""Train a :class:`FaultClassifier` by Bayesian regularisation (module doc).

    **Arguments:**
    - `key`: PRNG key of the initial weights.
    - `x`: ``(N, F)`` feature differences δ [feature units] (:func:`feature_differences`).
    - `y`: ``(N,)`` class indices in [0, K).
    - `n_classes`: K (static; default: one per entry of `CLASSES`).
    - `weights`: ``(N,)`` non-negative row weights (0 leaves a row out); default ones.
    - `config`: :class:`TrainConfig` (static).

    **Returns:** the trained classifier and its :class:`EvidenceHistory`.
    """
    # resolved before the jit: the class count is a static argument of the compiled fit
    n_classes = len(CLASSES) if n_classes is None else n_classes
    # concrete labels are checked here, so the compiled fit holds no guard (a program with one is
    # left out of the persistent compilation cache); traced labels are checked inside it
    concrete = not isinstance(y, jax.core.Tracer)
    if concrete:
        yy = np.asarray(y)
        if np.any((yy < 0) | (yy >= n_classes)):
            raise ValueError(f"class labels y must lie in [0, n_classes) = [0, {n_classes}), got values "
                             f"{sorted(set(yy[(yy < 0) | (yy >= n_classes)].tolist()))[:5]}")
    return _fit(key, x, y, n_classes, weights=weights, config=config, checked=concrete)


@eqx.filter_jit
def _fit(key, x, y, n_classes: int, *, weights, config: TrainConfig, checked: bool = False):
    x = jnp.asarray(x)
    y = jnp.asarray(y).astype(jnp.int32)
    if x.ndim != 2 or y.shape != x.shape[:1]:
        raise ValueError(f"x must be (N, F) and y (N,), got shapes {x.shape} and {y.shape}")
    if not checked:
        y = eqx.error_if(y, jnp.any((y < 0) | (y >= n_classes)), "class labels y must lie in [0, n_classes)")
    w = jnp.ones(x.shape[:1], x.dtype) if weights is None else jnp.asarray(weights, x.dtype)
    model = init_classifier(key, x, n_classes, weights=w, config=config)
    z = (x - model.shift[None, :]) / model.scale[None, :]
    opt = optax.adam(config.learning_rate)
    params, static = eqx.partition(model.mlp, eqx.is_inexact_array)

    def objective(p, alpha):
        mlp = eqx.combine(p, static)
        return _data_error(mlp, z, y, w)[0] + alpha * _weight_error(mlp)

    def make_step(carry, _):
        p, opt_state, alpha = carry
        grads = jax.grad(objective)(p, alpha)
        # optax's bias correction mixes a Python float and an int32 count: standard promotion
        # there, so the fit also traces under strict promotion
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = opt.update(grads, opt_state, p)
        return (eqx.apply_updates(p, updates), opt_state, alpha), None

    def round_(carry, _):
        p, opt_state, alpha = carry
        (p, opt_state, _), _ = jax.lax.scan(make_step, (p, opt_state, alpha), None, length=config.n_inner)
        gamma, log_ev, e_d, e_w, acc = _evidence(eqx.combine(p, static), z, y, w, alpha)
        alpha_new = jnp.clip(gamma / (2.0 * e_w), 1e-8, 1e8)
        return (p, opt_state, alpha_new), EvidenceHistory(alpha, gamma, log_ev, e_d, e_w, acc)

    alpha0 = jnp.asarray(config.alpha0, x.dtype)
    (params, _, _), hist = jax.lax.scan(round_, (params, opt.init(params), alpha0), None, length=config.n_outer)
    return eqx.tree_at(lambda m: m.mlp, model, eqx.combine(params, static)), hist


def predict_proba(model: FaultClassifier, x: Float[ArrayLike, "N F"]) -> Float[Array, "N K"]:
    """Class probabilities of rows of feature differences [-]."""
    return jax.nn.softmax(jax.vmap(model)(jnp.asarray(x)), axis=-1)


def predict(model: FaultClassifier, x: Float[ArrayLike, "N F"]) -> Int[Array, " N"]:
    """Most probable class of each row."""
    return jnp.argmax(jax.vmap(model)(jnp.asarray(x)), axis=-1).astype(jnp.int32)


def confusion_matrix(y_true: Int[ArrayLike, " N"], y_pred: Int[ArrayLike, " N"], n_classes: int) -> Int[Array, "K K"]:
    """Counts C[i, j] of rows of true class i predicted as j."""
    yt = jnp.asarray(y_true).astype(jnp.int32)
    yp = jnp.asarray(y_pred).astype(jnp.int32)
    return jnp.zeros((n_classes, n_classes), jnp.int32).at[yt, yp].add(1)


def leave_one_group_out(
    key: PRNGKeyArray,
    x: Float[ArrayLike, "N F"],
    y: Int[ArrayLike, " N"],
    groups: Int[ArrayLike, " N"],
    n_classes: int | None = None,
    *,
    config: TrainConfig = TrainConfig(),
) -> LOGOResult:
    """Leave-one-group-out evaluation: each group (an aircraft) is predicted by a classifier trained on the others.

    One fit per group, vmapped (the held-out group gets weight 0), each from its own key.

    **Arguments:** `key`; `x` ``(N, F)`` differences; `y` ``(N,)`` classes; `groups` ``(N,)`` integer
    group ids (host values: the folds are static); `n_classes` K (default: one per entry of
    `CLASSES`); `config`.

    **Returns:** :class:`LOGOResult`.
    """
    n_classes = len(CLASSES) if n_classes is None else n_classes
    x = jnp.asarray(x)
    y = jnp.asarray(y).astype(jnp.int32)
    g_host = np.asarray(groups)
    ids = np.unique(g_host)
    if ids.shape[0] < 2:
        raise ValueError(f"groups must hold at least 2 distinct ids, got {ids.tolist()}")
    member = jnp.asarray(g_host[None, :] == ids[:, None])  # (G, N)
    keys = jax.random.split(key, ids.shape[0])
    fit_fold = lambda k, keep: fit(k, x, y, n_classes, weights=keep.astype(x.dtype), config=config)
    models, hist = eqx.filter_vmap(fit_fold)(keys, ~member)
    preds = eqx.filter_vmap(predict, in_axes=(eqx.if_array(0), None))(models, x)  # (G, N)
    fold_of_row = jnp.asarray(np.searchsorted(ids, g_host))
    predicted = jnp.take_along_axis(preds, fold_of_row[None, :], axis=0)[0]
    correct = (predicted == y)
    group_acc = jnp.sum(member & correct[None, :], axis=1) / jnp.sum(member, axis=1)
    return LOGOResult(
        accuracy=jnp.mean(correct.astype(x.dtype)),
        confusion=confusion_matrix(y, predicted, n_classes),
        group_ids=jnp.asarray(ids),
        group_accuracy=group_acc.astype(x.dtype),
        predicted=predicted,
        history=hist,
    )
