"""In-loop condition indicators of the high-fidelity windows and pre-flight checks.

docs/design.md "Scale": logging 4 channels at 1 kHz for the whole fleet would be ≈ 290 GB, so features
are computed *inside* the simulation loop. `moments_accumulator` is an accumulator
``(init, update, finish)`` for `ehsa_jax.simulate.simulate_batch(acc=...)`: at every controller
tick it folds the tick's record into running moments (Welford/Chan, numerically stable in float32)
of a fixed set of channels, separately for each actuator and for each of a few static tick
segments (``[start, stop)`` tick ranges, e.g. the whole window after a warm-up, or the settle and
sine segments of the pre-flight check), at the cost of one update per tick however many segments
overlap there. Moments are *mergeable* (`merge`): windows pool into a flight
or a phase, and the chunks of a full-flight simulation pool into the whole flight, exactly as if
one accumulator had seen all the ticks.

Channels (`CHANNELS`; per actuator; the first six as the ECU reads them, the rest virtual):
``i`` servo-valve coil current, both lanes summed [A]; ``xv`` spool LVT [m]; ``dp`` ΔP transducer
[Pa]; ``y`` rod LVDT [m]; ``isol`` solenoid current [A]; ``mode`` mode-valve LVT [m]; ``yd`` the
actuator's LVDT minus the other actuator's [m] (both rods drive one surface, so a worn rod end shows as
a lag between them that flips sign at each reversal, docs/model.md §3.4); ``yda`` its magnitude |yd| [m];
``err`` tracking error, command minus the actuator's own LVDT [m]; virtual:
``xjet`` jet deflection [m]; ``ffr`` seal friction force [N]; ``fhyd`` hydraulic force [N];
``p1``, ``p2`` chamber pressures [Pa]; ``vrel`` rod velocity relative to the body [m/s];
``xvt`` true spool position [m].

Derived features (`derive`), per segment and actuator; the names carry the unit and fit the
N-CMAPSS 20-character limit. Measured (``X_s``): ``i_mean_a``, ``i_std_a``, ``xv_mean_m``,
``xv_std_m``, ``gain_m_a`` (regression slope of spool position on current, cov(x_v, i)/var(i):
the servo-valve mechanical gain [m/A]), ``dp_mean_pa``, ``dp_std_pa``, ``y_mean_m``, ``y_std_m``,
``travel_m`` (Σ|Δy| of the measured rod position), ``isol_mean_a``, ``mode_mean_m``, ``yd_mean_m``,
``yd_std_m``, ``yd_abs_m`` (mean |LVDT_own − LVDT_other|), ``err_mean_m``, ``err_rms_m``. Virtual
(``X_v``): ``xjet_mean_m``, ``ffr_rms_n``, ``fhyd_mean_n``, ``fhyd_std_n``, ``p1_mean_pa``,
``p2_mean_pa``, ``vrel_rms_m_s``, ``xvt_mean_m``.
"""

from __future__ import annotations

from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

CHANNELS: tuple[str, ...] = (
    "i", "xv", "dp", "y", "isol", "mode", "yd", "yda", "err", "xjet", "ffr", "fhyd", "p1", "p2", "vrel", "xvt",
)
_C = {c: k for k, c in enumerate(CHANNELS)}

MEASURED_FEATURES: tuple[str, ...] = (
    "i_mean_a", "i_std_a", "xv_mean_m", "xv_std_m", "gain_m_a", "dp_mean_pa", "dp_std_pa", "y_mean_m", "y_std_m",
    "travel_m", "isol_mean_a", "mode_mean_m", "yd_mean_m", "yd_std_m", "yd_abs_m", "err_mean_m", "err_rms_m",
)
CHECK_FEATURES: tuple[str, ...] = ("nb_i_a", "sine_gain_m_a", "yd_step_abs_m", "yd_ramp_abs_m")
"""Indicators of one segment of a pre-flight check (over the whole record for a window): null bias
(mean current of the two settle segments), mechanical gain over the 2 Hz sine, mean LVDT difference
|yd| over the steps and over the ramp (`ehsa_jax.fleet.records.check_segments`)."""
VIRTUAL_FEATURES: tuple[str, ...] = (
    "xjet_mean_m", "ffr_rms_n", "fhyd_mean_n", "fhyd_std_n", "p1_mean_pa", "p2_mean_pa", "vrel_rms_m_s", "xvt_mean_m",
)


class Moments(eqx.Module):
    """Running moments of `CHANNELS` per segment and actuator (shapes for one system).

    - ``n``: ticks counted per segment, ``(S,)`` [-].
    - ``mean``: channel means, ``(S, C, 2)`` [channel units].
    - ``m2``: sums of squared deviations Σ(x − x̄)², ``(S, C, 2)`` [units²].
    - ``cxy``: Σ(i − ī)(x_v − x̄_v), the co-moment of current and spool position, ``(S, 2)`` [A m].
    - ``travel``: Σ|y_k − y_{k−1}| of the measured rod position within the segment, ``(S, 2)`` [m].
    - ``y_first``, ``y_last``: first and last measured rod position in the segment, ``(S, 2)`` [m]
      (to add the travel across the seam when two consecutive pieces are merged).
    - ``tick``: ticks seen so far, including those outside every segment, ``()`` [-].
    """

    n: Float[Array, " S"]
    mean: Float[Array, "S C 2"]
    m2: Float[Array, "S C 2"]
    cxy: Float[Array, "S 2"]
    travel: Float[Array, "S 2"]
    y_first: Float[Array, "S 2"]
    y_last: Float[Array, "S 2"]
    tick: Int[Array, ""]


def zeros(n_segments: int, dtype) -> Moments:
    """Empty `Moments` for ``n_segments`` segments."""
    s, c = n_segments, len(CHANNELS)
    return Moments(n=jnp.zeros((s,), dtype), mean=jnp.zeros((s, c, 2), dtype), m2=jnp.zeros((s, c, 2), dtype),
                   cxy=jnp.zeros((s, 2), dtype), travel=jnp.zeros((s, 2), dtype), y_first=jnp.zeros((s, 2), dtype),
                   y_last=jnp.zeros((s, 2), dtype), tick=jnp.zeros((), jnp.int32))


def channels(rec: dict) -> Float[Array, "C 2"]:
    """The `CHANNELS` of one tick record of `simulate_batch` (one system), ``(C, 2)``."""
    s, v = rec["signals"], rec["virtual"]
    y = s["lvdt"]
    yd = y - y[::-1]
    return jnp.stack([
        jnp.sum(s["coil_current"], axis=-1), s["spool_lvt"], s["dp"], y, s["solenoid_current"], s["mode_lvt"],
        yd, jnp.abs(yd), s["x_cmd"] - y, v["x_jet"], v["f_friction"], v["f_hyd"], v["p1"], v["p2"], v["v_rel"], v["x_spool"],
    ])


def moments_accumulator(segments: Sequence[tuple[int, int]], dtype):
    r"""An accumulator ``(init, update, finish)`` of `Moments` over static tick ``segments``.

    **Arguments:**
    - ``segments``: ``[(start, stop), ...]`` tick ranges (Python ints, half open), which may overlap
      (a whole record and its parts); ticks outside every segment (a warm-up) are skipped.
    - ``dtype``: floating dtype of the moments (the simulation's).

    **Returns:** ``(init, update, finish)`` for one system (`simulate_batch` vmaps them):
    ``update(state, record) -> state`` at each tick, ``finish(state) -> Moments`` of the segments.

    The segment ends cut the tick axis into elementary intervals (at most 2S − 1), each inside the
    same segments throughout. A tick updates the moments of its one interval by Welford's step,
    n' = n + 1, x̄' = x̄ + (x − x̄)/n', M2' = M2 + (x − x̄)(x − x̄'), C' = C + (i − ī)(x_v − x̄_v'),
    and `finish` pools each segment's consecutive intervals (`merge`, contiguous; Chan's formulas,
    exact in exact arithmetic). So a tick costs one update whatever the number of segments: a
    pre-flight check's six overlapping segments cost one per tick, not six. Intervals in a gap
    between segments are accumulated and never read.
    """
    seg = np.asarray(segments, dtype=np.int64).reshape(-1, 2)
    ends = np.unique(np.clip(seg, 0, None))
    # Interval j = [ends[j], ends[j + 1]); the intervals of segment s are lo[s] .. hi[s] - 1.
    lo = np.searchsorted(ends, np.clip(seg[:, 0], 0, None))
    hi = np.searchsorted(ends, np.clip(seg[:, 1], 0, None))
    n_int = max(len(ends) - 1, 1)
    cuts = jnp.asarray(ends[1:-1], jnp.int32)  # interior interval ends
    first_tick, last_tick = (int(ends[0]), int(ends[-1])) if len(ends) else (0, 0)
    init = zeros(n_int, dtype)

    def update(acc: Moments, rec: dict) -> Moments:
        x = channels(rec).astype(dtype)  # (C, 2)
        k = acc.tick
        j = jnp.sum((k >= cuts).astype(jnp.int32))
        inside = (k >= first_tick) & (k < last_tick)
        n0, mean0 = acc.n[j], acc.mean[j]
        n1 = n0 + 1.0
        delta = x - mean0
        mean1 = mean0 + delta * (1.0 / n1)
        y = x[_C["y"]]
        fresh = n0 == 0
        row = dict(
            n=n1, mean=mean1, m2=acc.m2[j] + delta * (x - mean1),
            cxy=acc.cxy[j] + delta[_C["i"]] * (x[_C["xv"]] - mean1[_C["xv"]]),
            travel=acc.travel[j] + jnp.where(fresh, 0.0, jnp.abs(y - acc.y_last[j])),
            y_first=jnp.where(fresh, y, acc.y_first[j]), y_last=y,
        )

        def put(store, new):
            return store.at[j].set(jnp.where(inside, new, store[j]))

        return Moments(**{f: put(getattr(acc, f), v) for f, v in row.items()}, tick=k + 1)

    def finish(acc: Moments) -> Moments:
        fields = ("n", "mean", "m2", "cxy", "travel", "y_first", "y_last")
        zero = jnp.zeros((), jnp.int32)

        def row(i):
            return Moments(**{f: getattr(acc, f)[i] for f in fields}, tick=zero)

        out = []
        for a, b in zip(lo, hi):
            m = row(a) if b > a else Moments(**{f: jnp.zeros_like(getattr(acc, f)[0]) for f in fields}, tick=zero)
            for i in range(a + 1, b):
                m = merge(m, row(i), contiguous=True)
            out.append(m)
        if not out:
            return zeros(0, dtype)
        return Moments(**{f: jnp.stack([getattr(m, f) for m in out]) for f in fields}, tick=acc.tick)

    return init, update, finish


def merge(a: Moments, b: Moments, *, contiguous: bool = False) -> Moments:
    r"""Pool two sets of moments (Chan et al.): the moments of the union of their ticks.

    ``contiguous=True`` when ``b``'s ticks follow ``a``'s directly (chunks of one simulation): the
    rod travel across the seam |y_first(b) − y_last(a)| is added. Elementwise, so any leading batch
    axes ride along.
    """
    n = a.n + b.n
    w_b = jnp.where(n > 0, b.n / jnp.maximum(n, 1.0), 0.0)
    delta = b.mean - a.mean
    mean = a.mean + w_b[..., None, None] * delta
    corr = jnp.where(n > 0, a.n * b.n / jnp.maximum(n, 1.0), 0.0)
    m2 = a.m2 + b.m2 + corr[..., None, None] * delta**2
    cxy = a.cxy + b.cxy + corr[..., None] * delta[..., _C["i"], :] * delta[..., _C["xv"], :]
    both = ((a.n > 0) & (b.n > 0))[..., None]
    seam = jnp.where(both & contiguous, jnp.abs(b.y_first - a.y_last), 0.0)
    a_empty = (a.n == 0)[..., None]
    b_empty = (b.n == 0)[..., None]
    return Moments(n=n, mean=mean, m2=m2, cxy=cxy, travel=a.travel + b.travel + seam,
                   y_first=jnp.where(a_empty, b.y_first, a.y_first), y_last=jnp.where(b_empty, a.y_last, b.y_last),
                   tick=a.tick + b.tick)


def masked(m: Moments, keep) -> Moments:
    """``m`` where ``keep`` (bool, the batch shape of ``m``) and empty moments elsewhere."""
    keep = jnp.asarray(keep)

    def w(x, extra):
        return jnp.where(keep.reshape(keep.shape + (1,) * extra), x, jnp.zeros_like(x))

    return Moments(n=w(m.n, 1), mean=w(m.mean, 3), m2=w(m.m2, 3), cxy=w(m.cxy, 2), travel=w(m.travel, 2),
                   y_first=w(m.y_first, 2), y_last=w(m.y_last, 2), tick=w(m.tick, 0))


def merge_axis(m: Moments, axis: int) -> Moments:
    """Pool the moments along batch ``axis`` (pieces not contiguous: windows of a flight)."""
    pieces = [jax.tree.map(lambda x: jnp.take(x, j, axis=axis), m) for j in range(m.n.shape[axis])]
    out = pieces[0]
    for p in pieces[1:]:
        out = merge(out, p)
    return out


def derive(m: Moments) -> tuple[dict[str, Array], dict[str, Array]]:
    """Measured and virtual features (module doc) from `Moments`; each ``(..., S, 2)``.

    Standard deviations are population ones, sqrt(M2 / n); empty segments give zeros.
    """
    n = jnp.maximum(m.n, 1.0)[..., None, None]
    mean = m.mean
    var = m.m2 / n
    std = jnp.sqrt(jnp.maximum(var, 0.0))
    rms = jnp.sqrt(jnp.maximum(var + mean**2, 0.0))
    c = {name: k for k, name in enumerate(CHANNELS)}

    def g(a, name):
        return a[..., c[name], :]

    var_i = g(m.m2, "i")
    gain = jnp.where(var_i > 0, m.cxy / jnp.where(var_i > 0, var_i, 1.0), 0.0)
    measured = {
        "i_mean_a": g(mean, "i"), "i_std_a": g(std, "i"), "xv_mean_m": g(mean, "xv"), "xv_std_m": g(std, "xv"),
        "gain_m_a": gain, "dp_mean_pa": g(mean, "dp"), "dp_std_pa": g(std, "dp"), "y_mean_m": g(mean, "y"),
        "y_std_m": g(std, "y"), "travel_m": m.travel, "isol_mean_a": g(mean, "isol"), "mode_mean_m": g(mean, "mode"),
        "yd_mean_m": g(mean, "yd"), "yd_std_m": g(std, "yd"), "yd_abs_m": g(mean, "yda"), "err_mean_m": g(mean, "err"),
        "err_rms_m": g(rms, "err"),
    }
    virtual = {
        "xjet_mean_m": g(mean, "xjet"), "ffr_rms_n": g(rms, "ffr"), "fhyd_mean_n": g(mean, "fhyd"),
        "fhyd_std_n": g(std, "fhyd"), "p1_mean_pa": g(mean, "p1"), "p2_mean_pa": g(mean, "p2"),
        "vrel_rms_m_s": g(rms, "vrel"), "xvt_mean_m": g(mean, "xvt"),
    }
    return measured, virtual
