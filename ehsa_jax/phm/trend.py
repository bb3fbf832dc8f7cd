r"""The degradation trend of the paper's prognosis chain: an expression found by symbolic regression.

- `TreeTrend`: an expression tree of `ehsa_jax.phm.degradation` evaluated directly with ``jnp``
  operations (what the particle filter's inner loop calls).
- `sr_fronts`: the symbolic regression of each training life alone (its Pareto front).
- `select_structure`: the expression that best describes every training life with its own
  constants, from the union of their fronts, and its constants per life (the RLS prior).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..prognosis.noise import default_float
from ..shapes import bucket
from . import degradation as DG
from .lives import Trajectory, aligned, can_train, eol_aligned

__all__ = ["TreeTrend", "has_offset", "Structure", "sr_fronts", "select_structure"]


@dataclasses.dataclass(frozen=True)
class TreeTrend:
    r"""An expression tree evaluated directly with ``jnp`` ops: $g(t; \theta) = f(t / t_{scale}; \theta)$.

    The same function as :class:`ehsa_jax.phm.degradation.ProgramTrend` (the stack interpreter), with
    the interpreter's conventions (``pow(a, b)`` = $a^b$ for a > 0, 0 for a = 0 < b, NaN
    otherwise; constants in left-to-right order), but only the expression's own operations are
    traced: the particle filter's inner loop then costs a few operations per particle instead of
    every opcode's branch at every token. Hashable (a static field). ``shift`` appends a time
    shift δ [FH] after the expression's constants, $g(t; \theta, \delta) = f((t + \delta) / t_{scale}; \theta)$;
    ``offset`` appends an additive constant θ[-1].
    """

    tree: tuple
    t_scale: float
    offset: bool = False
    shift: bool = False

    @property
    def n_params(self) -> int:
        return DG.n_constants(self.tree) + int(self.shift) + int(self.offset)

    def __call__(self, t, theta):
        nc = DG.n_constants(self.tree)
        t = jnp.asarray(t, theta.dtype)
        if self.shift:
            t = t + theta[nc]
        s = t / self.t_scale
        it = iter(range(nc))

        def rec(e):
            op = e[0]
            if op == "t":
                return s
            if op == "c":
                return jnp.broadcast_to(theta[next(it)], s.shape)
            args = [rec(a) for a in e[1:]]
            if op == "exp":
                return jnp.exp(args[0])
            if op == "log":
                return jnp.log(args[0])
            if op == "sqrt":
                return jnp.sqrt(args[0])
            b, a = args  # left, right
            if op == "add":
                return b + a
            if op == "sub":
                return b - a
            if op == "mul":
                return b * a
            if op == "div":
                return b / a
            b_pos = b > 0
            safe_b = jnp.where(b_pos, b, 1.0)
            return jnp.where(b_pos, jnp.exp(a * jnp.log(safe_b)), jnp.where((b == 0) & (a > 0), 0.0, jnp.nan))

        out = rec(self.tree)
        if self.offset:
            out = out + theta[-1]
        return out


def has_offset(tree) -> bool:
    """Whether the expression is ``c + f`` or ``f + c`` (an additive constant of its own)."""
    return tree[0] == "add" and (tree[1] == DG.C_LEAF or tree[2] == DG.C_LEAF)


class Structure(NamedTuple):
    """The chosen expression of a case and its constants fitted on each training life."""

    tree: tuple  # the chosen expression
    t_scale: float  # its time scale [FH]
    consts: np.ndarray  # (J, C) its constants fitted on each training trajectory
    size: int
    n_candidates: int  # distinct structures compared


def sr_fronts(train: Sequence[Trajectory], key, config, fold: bool = True) -> list:
    """Symbolic regression of each training trajectory's y(τ) alone (key ``fold_in(key, j)``; ``key``
    itself for ``fold=False``, one trajectory whose key the caller folded). ``config``: the
    ``sr_*`` settings of `ehsa_jax.phm.paper.PrognosisConfig`."""
    out = []
    for j, tr in enumerate(train):
        if not can_train(tr):
            raise ValueError(f"train[{j}] (unit {tr.unit}): fewer than 3 points between its reference instant "
                             f"(detection, else onset) and t_eol_fh = {tr.t_eol_fh}")
        tau, y = aligned(tr)
        if tau.size > config.sr_max_points:  # the subsample keeps both ends
            idx = np.round(np.linspace(0, tau.size - 1, config.sr_max_points)).astype(int)
            tau, y = tau[idx], y[idx]
        out.append(DG.symbolic_regression(jax.random.fold_in(key, j) if fold else key, tau, y, max_size=config.sr_max_size,
                                          max_core_size=config.sr_max_core_size, n_restarts=config.sr_n_restarts,
                                          n_iter=config.sr_n_iter))
    return out


def select_structure(fronts: Sequence, train: Sequence[Trajectory], key, n_iter: int, n_restarts: int,
                      tolerance: float = 1.5, alignment: str = "detection") -> Structure:
    r"""The degradation model's structure: the expression that best describes every training
    trajectory *with its own constants*.

    Candidates are the Pareto-front members of the training trajectories' own symbolic
    regressions (:func:`sr_fronts`). Each is refitted (Levenberg–Marquardt, from its constants,
    ``n_restarts − 1`` perturbations of them and one N(0, 1) start) on each training trajectory,
    on the common scaled time τ / max τ; the Pareto front of the summed MSE $\sum_j \mathrm{MSE}_j$
    against complexity is formed and PySR's "best" rule picks the model
    (:func:`ehsa_jax.phm.degradation.select_best`). ``alignment``: the common time axis of the fits,
    "detection" (τ = t − t_ref) or "end_of_life" (:func:`ehsa_jax.phm.lives.eol_aligned`; t_scale is then L).
    A symbolic regression of the pooled points would instead let the between-unit spread dominate the error and favour shapes with too few tunable
    constants (c₀ + c₁ e^{s}, whose rate is fixed by the time scale), while the RLS later tunes the
    constants per unit, which is what this criterion scores.
    """
    seen, cands = set(), []
    for res in fronts:
        for m in res.front:
            if repr(m.tree) not in seen:
                seen.add(repr(m.tree))
                cands.append(m)
    progs = [np.asarray(m.tokens, np.int32) for m in cands]
    # every axis padded to a power of two (trailing PAD tokens are no-ops, unused constants have
    # zero Jacobian columns, padded candidates repeat the first and are dropped), so that the
    # folds' refits share a few compiled programs
    n_p = bucket(len(cands), 16)
    n_len = bucket(max(len(p) for p in progs), 8)
    n_c0 = max(1, max(int(m.consts.shape[0]) for m in cands))
    n_c = bucket(n_c0, 4)
    tokens = np.full((n_p, n_len), DG.PAD, np.int32)
    c0 = np.zeros((n_p, n_c))
    for i, (p, m) in enumerate(zip(progs, cands)):
        tokens[i, : len(p)] = p
        c0[i, : m.consts.shape[0]] = np.asarray(m.consts, float)
    tokens[len(cands):], c0[len(cands):] = tokens[0], c0[0]
    depth = bucket(max(DG.stack_depth(p) for p in progs), 4)
    dtype = default_float()
    if alignment == "end_of_life":
        data, t_scale, _ = eol_aligned(train)
    else:
        data = [aligned(tr) for tr in train]
        t_scale = float(max(np.max(tau) for tau, _ in data))
    consts = np.zeros((len(train), len(cands), n_c))
    losses = np.zeros((len(train), len(cands)))
    for j, (tau, y) in enumerate(data):
        kp, kn = jax.random.split(jax.random.fold_in(key, j))
        # the starts drawn as for the unpadded candidates, so that the padding changes no number
        starts = np.zeros((n_p, 1 + max(n_restarts - 1, 1) + 1, n_c))
        pert = 1.0 + 0.3 * np.asarray(jax.random.normal(kp, (len(cands), max(n_restarts - 1, 1), n_c0), dtype))
        fresh = np.asarray(jax.random.normal(kn, (len(cands), 1, n_c0), dtype))
        real = c0[: len(cands), None, :n_c0]
        starts[: len(cands), :, :n_c0] = np.concatenate([real, real * pert, fresh], axis=1)
        starts[len(cands):] = starts[0]
        c_init = starts
        sp, yp, w = DG.padded_points(np.asarray(tau) / t_scale, np.asarray(y))
        c, l = DG.fit_batch(jnp.asarray(tokens), jnp.asarray(c_init, dtype), jnp.asarray(sp, dtype),
                             jnp.asarray(yp, dtype), jnp.asarray(n_iter, jnp.int32), depth, jnp.asarray(w))
        c, l = np.asarray(c, float)[: len(cands)], np.asarray(l, float)[: len(cands)]
        l = np.where(np.isfinite(l), l, np.inf)
        best = np.argmin(l, axis=1)
        consts[j] = c[np.arange(len(cands)), best]
        losses[j] = l[np.arange(len(cands)), best]
    total = losses.sum(axis=0)
    sizes = np.array([m.size for m in cands])
    front = DG.pareto_front(sizes, total)
    if front.size == 0:
        raise ValueError("prognose_unit: no candidate expression fits every training trajectory with finite error")
    k, _ = DG.select_best(sizes[front], total[front], tolerance)
    idx = int(front[k])
    nc = DG.n_constants(cands[idx].tree)
    return Structure(tree=cands[idx].tree, t_scale=t_scale, consts=consts[:, idx, :nc], size=int(sizes[idx]),
                      n_candidates=len(cands))
