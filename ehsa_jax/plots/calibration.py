"""Figures of a calibration: fit before/after, posterior marginals, posterior predictive band."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import calibration as CAL
from .. import rig as RG
from ._backend import plt, save


def calibration_figures(out, prob, z0, z1, lin, post, truth=None):
    """Write the calibration figures into ``out``: the rig tests before (band centre ``z0``) and after
    (``z1``) the fit against the measurements, the posterior marginals with their 95 % intervals
    (and the true values when ``truth`` is known), and the 2 Hz posterior predictive band."""
    out = Path(out)
    s0 = np.asarray(CAL.signals_at(prob, z0))
    s1 = np.asarray(CAL.signals_at(prob, z1))
    data = np.asarray(prob.batch.data)
    rate = float(prob.base.controller.rate_hz)
    tests = prob.batch.tests
    n = len(tests)
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.2 * n), squeeze=False)
    t = np.arange(data.shape[1]) / rate
    for ib, name in enumerate(tests):
        for j, (ch, scale, unit) in enumerate((("lvdt", 1e3, "mm"), ("dp", 1e-6, "MPa"))):
            if name == "flow_gain" and ch == "dp":
                ch, scale, unit = "spool_lvt", 1e6, "um"
            ic = RG.CHANNELS.index(ch)
            act = 1 if (name == "standby_sine" and ch == "dp") else 0
            ax = axes[ib, j]
            ax.plot(t, data[ib, :, act, ic] * scale, ".", ms=1.5, color="0.5", label="measured")
            ax.plot(t, s0[ib, :, act, ic] * scale, lw=1, label="before (band centre)")
            ax.plot(t, s1[ib, :, act, ic] * scale, lw=1, label="after (MAP)")
            ax.set_ylabel(f"{ch} act{act + 1} [{unit}]", fontsize=7)
            ax.set_title(name, fontsize=8)
    axes[0, 0].legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    save(fig, out / "fit_before_after.png", dpi=110)

    names = prob.space.names
    cols = min(5, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 2.4 * rows), squeeze=False)
    flat = post.samples.reshape(-1, len(names))
    for k, nm in enumerate(names):
        ax = axes[k // cols, k % cols]
        ax.hist(flat[:, k], bins=40, density=True, color="C0", alpha=0.7)
        ax.axvline(post.lo[k], color="C0", ls=":")
        ax.axvline(post.hi[k], color="C0", ls=":")
        if truth and nm in truth:
            ax.axvline(truth[nm], color="k", lw=1.5, label="true")
        ax.set_title(nm, fontsize=8)
        ax.tick_params(labelsize=6)
    for k in range(len(names), rows * cols):
        axes[k // cols, k % cols].axis("off")
    fig.tight_layout()
    save(fig, out / "posterior_marginals.png", dpi=110)

    if "sine_small" in tests:
        mean, lo, hi, lo_o, hi_o = CAL.predictive_band(prob, lin, post, "sine_small", "lvdt", 0)
        ib = tests.index("sine_small")
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.fill_between(t, lo_o * 1e3, hi_o * 1e3, color="C1", alpha=0.2, label="95 % predictive (with noise)")
        ax.fill_between(t, lo * 1e3, hi * 1e3, color="C1", alpha=0.6, label="95 % posterior band")
        ax.plot(t, data[ib, :, 0, 0] * 1e3, ".", ms=2, color="0.3", label="measured LVDT")
        ax.plot(t, np.asarray(prob.batch.inputs.x_cmd[ib]) * 1e3, "k--", lw=0.8, label="command")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("rod position [mm]")
        ax.set_title("2 Hz sine, 2 mm: posterior predictive")
        ax.legend(fontsize=7)
        fig.tight_layout()
        save(fig, out / "predictive_2hz.png", dpi=110)
