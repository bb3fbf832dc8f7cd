"""Matplotlib figures of the validation responses (one PNG per response).

Agg backend (`ehsa_jax.plots`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._backend import plt, save

RATED = 8.0e-3


def _save(fig, path: Path):
    fig.tight_layout()
    save(fig, path, dpi=110)


def validation_figures(out_dir: Path, *, fg, pg, fr, cl, ns, sb, modes):
    """Write the validation figures into ``out_dir``."""
    out_dir = Path(out_dir)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(fg["current"] / RATED * 100, fg["q"] * 6e4, "o-", ms=3, label="model")
    ax.plot(fg["current"] / RATED * 100, fg["gain"] * fg["current"] * 6e4, "--", label="best line")
    ax.set(xlabel="current [% rated]", ylabel="no-load flow [L/min]",
           title=f"Flow gain (linearity {fg['linearity']:.1f} %)")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, out_dir / "flow_gain.png")

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(pg["current"] / RATED * 100, pg["dp_pct"], ".-")
    ax.axhline(40, color="gray", lw=0.5)
    ax.axhline(-40, color="gray", lw=0.5)
    ax.set(xlabel="current [% rated]", ylabel="blocked load pressure [% p_s]",
           title=f"Pressure gain {pg['slope']:.0f} % p_s per % current")
    ax.grid(alpha=0.3)
    _save(fig, out_dir / "pressure_gain.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(5.5, 6), sharex=True)
    for name, lab in (("25", "±25 %"), ("100", "±100 %")):
        a1.semilogx(fr["freq"], fr[f"gain_{name}"], label=lab)
        a2.semilogx(fr["freq"], fr[f"phase_{name}"], label=lab)
    a1.axhline(-3, color="gray", lw=0.5)
    a2.axhline(-90, color="gray", lw=0.5)
    a1.set(ylabel="amplitude [dB]", title=f"Servo-valve Q/i: -3 dB {fr['bw_3db']:.0f} Hz, 90° {fr['phase90']:.0f} Hz")
    a2.set(xlabel="frequency [Hz]", ylabel="phase [deg]")
    for a in (a1, a2):
        a.grid(alpha=0.3, which="both")
        a.legend()
    _save(fig, out_dir / "valve_frequency_response.png")

    for name, title in (("step_small", "1 mm step"), ("step_large", "20 mm step"),
                        ("sine_small", "2 Hz sine, 2 mm"), ("sine_large", "2 Hz sine, 30 mm")):
        r = cl[name]
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(r["t"], r["cmd"] * 1e3, "--", label="command")
        ax.plot(r["t"], r["y"] * 1e3, label="rod (active actuator)")
        ax.set(xlabel="time [s]", ylabel="position [mm]", title=title)
        ax.grid(alpha=0.3)
        ax.legend()
        _save(fig, out_dir / f"{name}.png")

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
    a1.plot(ns["t"], ns["v"] * 1e3)
    a1.axhline(ns["v_theory"] * 1e3, ls="--", color="k", label="orifice law Q/A")
    a1.set(xlabel="time [s]", ylabel="rod velocity [mm/s]", title="No-load velocity, rated current")
    a1.legend()
    a2.plot(ns["t_stall"], ns["f_stall_t"] / 1e3)
    a2.axhline(ns["stall_theory"] / 1e3, ls="--", color="k", label="A (p_s - p_r)")
    a2.set(xlabel="time [s]", ylabel="force [kN]", title="Stall force, surface blocked")
    a2.legend()
    for a in (a1, a2):
        a.grid(alpha=0.3)
    _save(fig, out_dir / "no_load_and_stall.png")

    fig, ax = plt.subplots(figsize=(5.5, 4))
    v = np.linspace(0, max(sb["v"]) * 1.1, 20)
    ax.plot(sb["v"] * 1e3, sb["f"] / 1e3, "o", label="orifice force A(p1-p2)")
    ax.plot(v * 1e3, (sb["slope"] * v + sb["intercept"]) / 1e3, "--", label=f"fit {sb['slope']:.3g} N s/m")
    ax.plot(sb["v"] * 1e3, sb["f_total"] / 1e3, "s", label="total incl. seals")
    ax.set(xlabel="standby rod velocity [mm/s]", ylabel="force [kN]", title="Standby damping")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, out_dir / "standby_damping.png")

    freq, zeta, share = modes
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.scatter(freq, share, c=np.clip(zeta, 0, 1), cmap="viridis")
    ax.set_xscale("log")
    ax.set(xlabel="mode frequency [Hz]", ylabel="surface share of the mode [-]", title="Plant modes at rest")
    ax.grid(alpha=0.3, which="both")
    _save(fig, out_dir / "surface_modes.png")
