r"""Degradation models of a feature against time: symbolic regression (and, re-exported, windowed RLS).

**Symbolic regression** (paper §11.1; Schmidt & Lipson 2009). The search space is every expression
built from the time variable t, free constants c, the binary operators +, −, ×, ÷, pow and the
analytic functions exp, log, sqrt, measured by its *complexity* (number of nodes, as in PySR).
Instead of genetic programming, the space is **enumerated exhaustively** up to ``max_size``
nodes (after removing algebraic duplicates: commutative reorderings, constant-only subtrees,
``c + (e + c)``, ``e / c`` = ``c · e``, ``exp(log e)`` and similar), plus the *affine closures*
``c₀ + c₁ · φ`` of every core φ up to ``max_core_size`` nodes (this reaches e.g.
a·exp(b·t) + c, 8 nodes, without enumerating the ~3·10⁴ expressions of that size). Every candidate
is compiled to a postfix program, evaluated by a small stack interpreter written in JAX, and
its constants are fitted by Levenberg–Marquardt **in one vmapped batch** over all candidates
and several random restarts. The result is the exact Pareto front of mean squared error against
complexity over that space (up to local minima of the constant fit), from which a model is
chosen by PySR's "best" rule. Time is scaled internally, s = t / t_scale with t_scale = max |t|;
the printed expressions show it.

**Recursive least squares** (`ehsa_jax.phm.rls`): `WindowedRLS` tunes the chosen model's
parameters on-line as data stream in; it is re-exported here.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Optional, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ..shapes import bucket
from .rls import RLSState as RLSState
from .rls import WindowedRLS as WindowedRLS

# ============================================================================================
# expressions: trees, enumeration, postfix programs
# ============================================================================================

# opcodes of the stack machine
PAD, VAR, CONST, ADD, SUB, MUL, DIV, POW, EXP, LOG, SQRT = range(11)
_OPCODE = {"t": VAR, "c": CONST, "add": ADD, "sub": SUB, "mul": MUL, "div": DIV, "pow": POW,
           "exp": EXP, "log": LOG, "sqrt": SQRT}
_ARITY = {"t": 0, "c": 0, "add": 2, "sub": 2, "mul": 2, "div": 2, "pow": 2, "exp": 1, "log": 1, "sqrt": 1}
# stack-pointer change of each opcode (PAD: 0)
_SP_DELTA = np.array([0, 1, 1, -1, -1, -1, -1, -1, 0, 0, 0], np.int32)
UNARY_OPS = ("exp", "log", "sqrt")
BINARY_OPS = ("add", "sub", "mul", "div", "pow")

T_LEAF = ("t",)
C_LEAF = ("c",)


def _has_t(e) -> bool:
    return e == T_LEAF or (len(e) > 1 and any(_has_t(x) for x in e[1:]))


def _is_c(e) -> bool:
    return e == C_LEAF


def _c_child(e, ops) -> bool:
    return e[0] in ops and any(_is_c(x) for x in e[1:])


def _ok_unary(op, a) -> bool:
    if not _has_t(a):
        return False  # f(c) is just a constant
    if op == "exp" and (a[0] == "log" or _c_child(a, ("add", "sub"))):
        return False  # exp(log e) = e ; exp(e + c) = c' exp(e)
    if op == "log" and (a[0] in ("exp", "pow", "sqrt") or _c_child(a, ("mul", "div"))):
        return False  # log(exp e) = e ; log(e^c) = c log e ; log(c e) = c' + log e
    if op == "sqrt" and (a[0] in ("pow", "sqrt") or _c_child(a, ("mul", "div"))):
        return False  # sqrt(e^c) = e^(c/2) ; sqrt(c e) = c' sqrt e
    return True


def _ok_binary(op, a, b) -> bool:
    if not (_has_t(a) or _has_t(b)):
        return False  # constant-only subtree
    if op in ("add", "mul") and repr(a) > repr(b):
        return False  # commutative: one canonical order
    if op in ("add", "sub", "div") and a == b:
        return False  # e + e = 2 e ; e - e = 0 ; e / e = 1
    if op in ("sub", "div") and _is_c(b):
        return False  # e - c = e + c' ; e / c = c' e
    if op == "pow":
        # only e^c, with e not itself a power, exponential, root or scaled
        return _is_c(b) and _has_t(a) and a[0] not in ("pow", "exp", "sqrt") and not _c_child(a, ("mul", "div"))
    if op in ("add", "sub") and ((_is_c(a) and _c_child(b, ("add", "sub"))) or (_is_c(b) and _c_child(a, ("add", "sub")))):
        return False  # c + (e + c)
    if op in ("mul", "div") and ((_is_c(a) and _c_child(b, ("mul", "div"))) or (_is_c(b) and _c_child(a, ("mul", "div")))):
        return False  # c (c e)
    return True


def enumerate_expressions(
    max_size: int, unary: Sequence[str] = UNARY_OPS, binary: Sequence[str] = BINARY_OPS
) -> dict[int, list[tuple]]:
    """All non-redundant expression trees of each size 1..``max_size`` (nodes).

    Trees are nested tuples: ``("t",)``, ``("c",)``, ``("exp", a)``, ``("add", a, b)``.

    **Returns:** ``{size: [trees]}``.
    """
    for op in unary:
        if op not in UNARY_OPS:
            raise ValueError(f"unknown unary operator {op!r}; choose from {UNARY_OPS}")
    for op in binary:
        if op not in BINARY_OPS:
            raise ValueError(f"unknown binary operator {op!r}; choose from {BINARY_OPS}")
    by = {1: [T_LEAF, C_LEAF]}
    for n in range(2, max_size + 1):
        out = [(op, a) for op in unary for a in by[n - 1] if _ok_unary(op, a)]
        for op in binary:
            for na in range(1, n - 1):
                for a in by[na]:
                    for b in by[n - 1 - na]:
                        if _ok_binary(op, a, b):
                            out.append((op, a, b))
        by[n] = out
    return by


def tree_size(e) -> int:
    """Complexity of a tree: its number of nodes."""
    return 1 + sum(tree_size(x) for x in e[1:])


def to_postfix(e) -> list[int]:
    """Opcodes of a tree in postfix (reverse Polish) order."""
    out = []
    for x in e[1:]:
        out += to_postfix(x)
    return out + [_OPCODE[e[0]]]


def n_constants(e) -> int:
    return int(_is_c(e)) + sum(n_constants(x) for x in e[1:])


def tree_to_string(e, consts: Optional[Sequence[float]] = None, t_name: str = "t", digits: int = 6) -> str:
    """Infix string of a tree; constants are filled in postfix order when ``consts`` is given."""
    it = iter([] if consts is None else list(consts))

    def rec(x):
        if x == T_LEAF:
            return t_name
        if x == C_LEAF:
            v = next(it, None)
            return "c" if v is None else f"{v:.{digits}g}"
        args = [rec(a) for a in x[1:]]  # postfix order == left-to-right here
        op = x[0]
        if op in UNARY_OPS:
            return f"{op}({args[0]})"
        sym = {"add": "+", "sub": "-", "mul": "*", "div": "/", "pow": "^"}[op]
        return f"({args[0]} {sym} {args[1]})"

    return rec(e)


# ============================================================================================
# the stack interpreter (JAX)
# ============================================================================================


def stack_depth(tokens: np.ndarray) -> int:
    """The largest stack a postfix program of `to_postfix` needs (a static size of the interpreter)."""
    sp, best = 0, 1
    for tok in tokens:
        sp += int(_SP_DELTA[tok])
        best = max(best, sp)
    return best


def evaluate_program(
    tokens: Int[Array, " L"], consts: Float[Array, " C"], s: Float[Array, " T"], stack_depth: int = 6
) -> Float[Array, " T"]:
    r"""Evaluate one postfix program at the points ``s`` with a JAX stack machine.

    Tokens are opcodes (``PAD`` = no-op); each ``CONST`` takes the next entry of ``consts``.
    Invalid operations (log or sqrt of a negative, 0^c with c < 0, ...) give NaN/inf, which the
    fit treats as an infinite loss. ``pow(a, b)`` is $a^b$ for $a > 0$, 0 for a = 0 < b.

    **Arguments:** `tokens` ``(L,)`` int, `consts` ``(C,)``, `s` ``(T,)`` scaled times,
    `stack_depth` (static) >= the program's maximal stack height.

    **Returns:** ``(T,)`` values of the expression.
    """
    dtype = s.dtype
    delta = jnp.asarray(_SP_DELTA)
    n_c = consts.shape[0]

    def body(carry, tok):
        stack, sp, ci = carry
        a = stack[jnp.maximum(sp - 1, 0)]  # right operand / unary argument (top)
        b = stack[jnp.maximum(sp - 2, 0)]  # left operand
        c = consts[jnp.minimum(ci, n_c - 1)] if n_c > 0 else jnp.zeros((), dtype)
        b_pos = b > 0
        safe_b = jnp.where(b_pos, b, 1.0)
        powv = jnp.where(b_pos, jnp.exp(a * jnp.log(safe_b)), jnp.where((b == 0) & (a > 0), 0.0, jnp.nan))
        vals = [
            a,  # PAD: rewrite the top with itself
            s,
            jnp.broadcast_to(c, s.shape),
            b + a,
            b - a,
            b * a,
            b / a,
            powv,
            jnp.exp(a),
            jnp.log(a),
            jnp.sqrt(a),
        ]
        v = jax.lax.select_n(tok, *vals)
        new_sp = sp + delta[tok]
        stack = stack.at[jnp.maximum(new_sp - 1, 0)].set(v)
        return (stack, new_sp, ci + (tok == CONST).astype(jnp.int32)), None

    stack0 = jnp.zeros((stack_depth,) + s.shape, dtype)
    (stack, _, _), _ = jax.lax.scan(body, (stack0, jnp.int32(0), jnp.int32(0)), tokens)
    return stack[0]


# ============================================================================================
# constant fitting: Levenberg-Marquardt, vmapped over programs and restarts
# ============================================================================================


def _lm_fit(tokens, c0, s, y, w, n_iter: int, stack_depth: int):
    """Levenberg–Marquardt on the squared residuals of one program at the points where ``w`` holds;
    returns (consts, mse over those points)."""
    n = jnp.maximum(jnp.sum(w), 1).astype(s.dtype)

    def res(c):
        # a padded point's residual and its tangent are exact zeros, whatever the program gives there
        return jnp.where(w, evaluate_program(tokens, c, s, stack_depth) - y, 0.0)

    def mse(r):
        m = jnp.sum(r**2) / n
        return jnp.where(jnp.isfinite(m), m, jnp.inf)

    def res_aux(c):
        r = res(c)
        return r, r

    def body(carry, _):
        c, lam, loss = carry
        jac, r = jax.jacfwd(res_aux, has_aux=True)(c)  # one forward pass: residuals and Jacobian
        ok = jnp.all(jnp.isfinite(jac)) & jnp.isfinite(loss)
        jac = jnp.where(ok, jac, 0.0)
        r = jnp.where(ok, r, 0.0)
        h = jac.T @ jac
        g = jac.T @ r
        eye = jnp.eye(c.shape[0], dtype=c.dtype)
        step = jnp.linalg.solve(h + lam * (jnp.diag(jnp.diag(h)) + 1e-9 * eye) + 1e-12 * eye, -g)
        c_new = c + jnp.where(jnp.all(jnp.isfinite(step)), step, 0.0)
        loss_new = mse(res(c_new))
        better = loss_new < loss
        c = jnp.where(better, c_new, c)
        lam = jnp.clip(jnp.where(better, lam / 3.0, lam * 4.0), 1e-9, 1e9)
        return (c, lam, jnp.where(better, loss_new, loss)), None

    loss0 = mse(res(c0))
    # n_iter is traced (a while loop), so screening and refinement share one compilation
    c, _, loss = jax.lax.fori_loop(0, n_iter, lambda i, carry: body(carry, None)[0], (c0, jnp.asarray(1e-2, s.dtype), loss0))
    return c, loss


def padded_points(s, y, floor: int = 16):
    """``(s, y, w)`` padded to `bucket` ``(T)`` points: the last point repeated (the programs stay as
    finite there as at the data) and ``w`` ``(T_b,)`` True at the data only (NumPy)."""
    s, y = np.asarray(s), np.asarray(y)
    n = s.shape[0]
    tb = bucket(n, floor)
    w = np.arange(tb) < n
    return np.concatenate([s, np.repeat(s[-1:], tb - n)]), np.concatenate([y, np.repeat(y[-1:], tb - n)]), w


@eqx.filter_jit
def fit_batch(tokens, c_init, s, y, n_iter, stack_depth: int, w=None):
    """Levenberg–Marquardt fits of P programs ``tokens`` ``(P, L)`` from R starts each, ``c_init``
    ``(P, R, C)``, on the points ``(s, y)`` ``(T,)`` where ``w`` ``(T,)`` holds (default all; a
    `padded_points` mask): ``(constants (P, R, C), MSE (P, R))``."""
    w = jnp.ones(s.shape, bool) if w is None else jnp.asarray(w, bool)
    per_restart = jax.vmap(_lm_fit, in_axes=(None, 0, None, None, None, None, None))
    return jax.vmap(per_restart, in_axes=(0, 0, None, None, None, None, None))(tokens, c_init, s, y, w, n_iter,
                                                                               stack_depth)


# ============================================================================================
# fitted expressions, the front, the search
# ============================================================================================


@dataclasses.dataclass(frozen=True)
class ProgramTrend:
    """A program's structure as a pure function ``g(t, theta)`` of time [h] and constants; hashable, so it can be a static field."""

    tokens: tuple
    t_scale: float

    def __call__(self, t, theta):
        t = jnp.asarray(t, theta.dtype)
        flat = jnp.reshape(t, (-1,)) / self.t_scale
        out = evaluate_program(jnp.asarray(self.tokens, jnp.int32), theta, flat, stack_depth(np.asarray(self.tokens)))
        return jnp.reshape(out, t.shape)


class FittedExpression(eqx.Module):
    r"""A fitted expression $\hat y = f(t / t_{scale}; \theta)$ [feature unit], callable on times [h].

    **Fields:** ``tokens`` (static postfix program), ``consts`` θ ``(C,)``, ``t_scale`` [h]
    (static), ``size`` (complexity, static), ``tree`` (static), ``mse`` of the fit.
    """

    tokens: tuple = eqx.field(static=True)
    consts: Float[Array, " C"]
    t_scale: float = eqx.field(static=True)
    size: int = eqx.field(static=True)
    tree: tuple = eqx.field(static=True)
    mse: Float[Array, ""]

    def __call__(self, t: Float[Array, "..."], theta: Optional[Float[Array, " C"]] = None) -> Float[Array, "..."]:
        """Evaluate at times ``t`` (any shape) with parameters ``theta`` (default: the fitted ones)."""
        return self.trend(t, self.consts if theta is None else theta)

    @property
    def trend(self) -> "ProgramTrend":
        """The structure as a pure ``g(t, theta)`` (hashable, no arrays) for :class:`ehsa_jax.prognosis.ExpressionDegradation`."""
        return ProgramTrend(self.tokens, self.t_scale)

    def __str__(self) -> str:
        return tree_to_string(self.tree, np.asarray(self.consts), t_name=f"(t/{self.t_scale:.6g})")


class SymbolicRegressionResult(NamedTuple):
    """Result of :func:`symbolic_regression`.

    - ``front``: the Pareto front, list of :class:`FittedExpression` by increasing complexity
      (each strictly more accurate than every simpler one).
    - ``best``: index into ``front`` of the selected model (PySR's "best" rule).
    - ``scores``: ``(len(front),)`` PySR score −Δ log(mse) / Δ complexity (0 for the first).
    - ``n_candidates``: number of expressions fitted.
    """

    front: list
    best: int
    scores: np.ndarray
    n_candidates: int

    @property
    def model(self) -> FittedExpression:
        return self.front[self.best]


def _candidates(max_size, max_core_size, unary, binary):
    by = enumerate_expressions(max(max_size, max_core_size), unary, binary)
    seen, out = set(), []
    for n in range(1, max_size + 1):
        for e in by[n]:
            if repr(e) not in seen:
                seen.add(repr(e))
                out.append(e)
    for n in range(1, max_core_size + 1):
        for core in by[n]:
            if not _has_t(core):
                continue
            e = ("add", C_LEAF, ("mul", C_LEAF, core))
            # keep the canonical argument order of the commutative ops
            if repr(C_LEAF) > repr(core):
                e = ("add", C_LEAF, ("mul", core, C_LEAF))
            if repr(e) not in seen:
                seen.add(repr(e))
                out.append(e)
    return out


def pareto_front(sizes: np.ndarray, losses: np.ndarray) -> np.ndarray:
    """Indices of the Pareto-optimal candidates: the most accurate per complexity, kept only if strictly better than all simpler ones."""
    order = np.lexsort((losses, sizes))
    front, best = [], np.inf
    for i in order:
        if np.isfinite(losses[i]) and losses[i] < best:
            if front and sizes[front[-1]] == sizes[i]:
                continue
            front.append(i)
            best = losses[i]
    return np.asarray(front, int)


def select_best(sizes: np.ndarray, losses: np.ndarray, tolerance: float = 1.5) -> tuple[int, np.ndarray]:
    r"""PySR's "best" model selection on a Pareto front.

    Score $s_i = -\ln(L_i / L_{i-1}) / (c_i - c_{i-1})$ ($s_0 = 0$); the choice is the highest score
    among models with $L_i \le$ ``tolerance`` $\cdot \min L$.

    **Returns:** ``(index, scores)``.
    """
    sizes = np.asarray(sizes, float)
    losses = np.maximum(np.asarray(losses, float), np.finfo(float).tiny)
    scores = np.zeros_like(losses)
    scores[1:] = -np.log(losses[1:] / losses[:-1]) / np.diff(sizes)
    ok = losses <= tolerance * losses.min()
    idx = int(np.argmax(np.where(ok, scores, -np.inf)))
    if not ok[idx] or (scores[idx] == 0 and not ok[0]):
        idx = int(np.argmin(losses))
    return idx, scores


def _fit_all(tokens, c_init, s, y, w, n_iter, depth, batch_size):
    """Fit every program from every start in vmapped batches on the points where ``w`` holds;
    returns best (consts, mse) per program."""
    n_prog = tokens.shape[0]
    consts, losses = [], []
    for lo in range(0, n_prog, batch_size):
        hi = min(lo + batch_size, n_prog)
        # pad the last batch to the batch size (one compiled shape) when there are several
        pad = batch_size - (hi - lo)
        tk = np.concatenate([tokens[lo:hi], np.repeat(tokens[lo:lo + 1], pad, 0)])
        ci = jnp.concatenate([c_init[lo:hi], jnp.repeat(c_init[lo:lo + 1], pad, 0)])
        c, l = fit_batch(jnp.asarray(tk), ci, s, y, jnp.asarray(n_iter, jnp.int32), depth, w)
        consts.append(np.asarray(c)[: hi - lo])
        losses.append(np.asarray(l)[: hi - lo])
    consts = np.concatenate(consts)
    losses = np.concatenate(losses)
    losses = np.where(np.isfinite(losses), losses, np.inf)
    best_r = np.argmin(losses, axis=1)
    rows = np.arange(n_prog)
    return consts[rows, best_r], losses[rows, best_r]


def symbolic_regression(
    key: PRNGKeyArray,
    t: Float[Array, " T"],
    y: Float[Array, " T"],
    *,
    max_size: int = 6,
    max_core_size: int = 5,
    unary: Sequence[str] = UNARY_OPS,
    binary: Sequence[str] = BINARY_OPS,
    n_restarts: int = 3,
    n_iter: int = 40,
    screen_iter: int = 12,
    refine_top: int = 16,
    selection_tolerance: float = 1.5,
    batch_size: int = 256,
) -> SymbolicRegressionResult:
    r"""Symbolic regression of a feature y(t): the Pareto front of MSE against complexity.

    Enumerates the expression space (see the module docstring) and fits every candidate's
    constants by Levenberg–Marquardt in vmapped batches, in two stages: a **screen** of all
    candidates (``n_restarts`` starts — all ones, then N(0, 1) draws — and ``screen_iter``
    iterations), then a **refinement** of the ``refine_top`` best candidates of each complexity
    (the screened constants plus ``n_restarts - 1`` fresh N(0, 1) starts, ``n_iter`` iterations).
    Both stages run through one compiled batch of ``batch_size`` programs.
    Returns the front $\{(c, \min_{size = c} \mathrm{MSE})\}$ and the selected model.

    **Arguments:**

    - `key`: PRNG key for the restarts.
    - `t`: ``(T,)`` times [h] (or usage); `y`: ``(T,)`` feature values [feature unit]. Non-finite
      pairs are dropped.
    - `max_size`: complexity limit of the exhaustive enumeration (nodes).
    - `max_core_size`: complexity limit of the cores φ in the affine closures c₀ + c₁ φ.
    - `unary`, `binary`: operator sets.
    - `n_restarts`: constant-fit starts per candidate; `n_iter`: LM iterations of the refinement.
    - `screen_iter`, `refine_top`: LM iterations of the screen, candidates refined per complexity.
    - `selection_tolerance`: PySR "best" tolerance on the loss (1.5).
    - `batch_size`: candidates per vmapped batch (memory).

    **Returns:** a :class:`SymbolicRegressionResult`.

    **Raises:** ``ValueError`` for fewer than 3 finite points or a zero time range.
    """
    t = np.asarray(t)
    y = np.asarray(y)
    if t.shape != y.shape or t.ndim != 1:
        raise ValueError(f"t and y must both be (T,), got {t.shape} and {y.shape}")
    keep = np.isfinite(t) & np.isfinite(y)
    t, y = t[keep], y[keep]
    if t.size < 3:
        raise ValueError("symbolic_regression needs at least 3 finite points")
    t_scale = float(np.max(np.abs(t)))
    if t_scale == 0.0:
        raise ValueError("symbolic_regression needs a non-zero time range")
    dtype = jnp.result_type(float)
    s, yp, w = padded_points(t / t_scale, y)
    s, yj, w = jnp.asarray(s, dtype), jnp.asarray(yp, dtype), jnp.asarray(w)

    trees = _candidates(max_size, max_core_size, unary, binary)
    progs = [np.asarray(to_postfix(e), np.int32) for e in trees]
    n_len = max(len(p) for p in progs)
    n_c = max(1, max(n_constants(e) for e in trees))
    depth = max(stack_depth(p) for p in progs)
    tokens = np.full((len(progs), n_len), PAD, np.int32)
    for i, p in enumerate(progs):
        tokens[i, : len(p)] = p
    sizes = np.asarray([tree_size(e) for e in trees])
    k_screen, k_refine = jax.random.split(key)

    # stage 1: screen everything
    if n_restarts < 2:
        raise ValueError(f"n_restarts must be >= 2, got {n_restarts}")
    c_init = jax.random.normal(k_screen, (len(progs), n_restarts, n_c), dtype).at[:, 0, :].set(1.0)
    const, loss = _fit_all(tokens, c_init, s, yj, w, screen_iter, depth, batch_size)

    # stage 2: refine the best few of each complexity
    sel = []
    for size in np.unique(sizes):
        ids = np.flatnonzero(sizes == size)
        ids = ids[np.argsort(loss[ids], kind="stable")[:refine_top]]
        sel.extend(int(i) for i in ids if np.isfinite(loss[i]) or len(ids) == 1)
    sel = np.asarray(sel, int)
    c_ref = jax.random.normal(k_refine, (sel.size, n_restarts, n_c), dtype)
    c_ref = c_ref.at[:, 0, :].set(jnp.asarray(const[sel], dtype))
    const_r, loss_r = _fit_all(tokens[sel], c_ref, s, yj, w, n_iter, depth, batch_size)
    better = loss_r < loss[sel]
    const[sel] = np.where(better[:, None], const_r, const[sel])
    loss[sel] = np.where(better, loss_r, loss[sel])

    idx = pareto_front(sizes, loss)
    front = []
    for i in idx:
        nc = n_constants(trees[i])
        front.append(
            FittedExpression(
                tokens=tuple(int(v) for v in progs[i]),
                consts=jnp.asarray(const[i, :nc], dtype),
                t_scale=t_scale,
                size=int(sizes[i]),
                tree=trees[i],
                mse=jnp.asarray(loss[i], dtype),
            )
        )
    best, scores = select_best(sizes[idx], loss[idx], selection_tolerance)
    return SymbolicRegressionResult(front=front, best=best, scores=scores, n_candidates=len(progs))

