"""Shared helpers for the tests."""

import equinox as eqx
import jax
import jax.numpy as jnp

NOISE_FIELDS = ("lvdt_noise", "lvt_noise", "dp_noise", "current_noise", "voltage_noise", "sol_current_noise", "mode_lvt_noise")


def noise_free(params):
    """The pair with every sensor noise set to zero."""
    se = params.sensors
    return eqx.tree_at(lambda p: [getattr(p.sensors, n) for n in NOISE_FIELDS], params,
                       [jnp.zeros_like(getattr(se, n)) for n in NOISE_FIELDS])


def set_both(params, path, value):
    """Set an actuator parameter (a function of ActuatorParams) on both actuators."""
    return eqx.tree_at(lambda p: path(p.actuators), params, jnp.full((2,), value, params.dtype))


def tree_allclose(a, b, rtol=1e-10, atol=1e-12):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    return all(bool(jnp.allclose(x, y, rtol=rtol, atol=atol)) for x, y in zip(la, lb))


# ------------------------------------------------------------------------------------------------
# a synthetic study for the PHM system's tests (ehsa_jax.phm)

SYNTH_NAMES = ("sine_gain_m_a", "nb_i_a", "i_std_a")
"""Indicators of the synthetic study: the crack moves the gain, the jet pipe the null bias."""


def synthetic_series(rng, *, aircraft: int, actuator: int, campaign: str, n: int, mode: int = -1,
                     onset_point: int | None = None, eol_point: int | None = None, rate: float = 1.0,
                     onset_fh: float | None = None):
    """One actuator's points (two per 5-h flight): gain 0.09 m/A, null bias 0.1 mA, current spread;
    a fault of ``mode`` (crack 0: −0.2 % of gain per % of critical; jet pipe 2: +0.04 mA per %)
    growing linearly at ``rate`` % per point from ``onset_point`` to 100 % at ``eol_point``."""
    import numpy as np

    from ehsa_jax.diagnostics import indicators as IND

    t_amb = 288.0 + 15.0 * rng.standard_normal(n)
    time_s = np.tile([30.0, 60.0], n // 2 + 1)[:n]
    size = np.zeros((n, 4))
    if mode >= 0:
        k = np.arange(n) - onset_point
        size[:, mode] = np.where(k >= 0, np.minimum(100.0, 5.0 + rate * k), 0.0)
    gain = 0.09 * (1 - 0.002 * size[:, 0]) + 2e-5 * rng.standard_normal(n)
    nb = 1e-4 + 4e-7 * size[:, 2] + 5e-6 * rng.standard_normal(n)
    i_std = 2e-3 * (1 + 0.001 * size[:, 0]) + 1e-5 * rng.standard_normal(n)
    flight = np.arange(n) // 2
    t_fh = 5.0 * flight
    t_onset = float(onset_fh) if onset_fh is not None else (float(t_fh[onset_point]) if mode >= 0 else float("nan"))
    t_eol = float(t_fh[eol_point - 1] + 5.0) if eol_point is not None else float("nan")
    truth = IND.Truth(size_pct=size, t_fluid_k=t_amb + 0.2 * time_s, rul_fh=np.full(n, 100.0),
                      censored=np.zeros(n, bool), mode=mode, t_onset_fh=t_onset, t_eol_fh=t_eol)
    return IND.ActuatorSeries(unit=aircraft, actuator=actuator, campaign=campaign, t_fh=t_fh, air_h=np.full(n, 5.0),
                              flight=flight, x=np.stack([gain, nb, i_std], 1), cov=np.stack([t_amb, time_s], 1),
                              names=SYNTH_NAMES, truth=truth)


def synthetic_study(seed: int = 0):
    """Six aircraft: a healthy campaign of 60 points per actuator; crack carriers on aircraft 1-3
    and jet-pipe carriers on aircraft 4-6 (actuator 1), each with its healthy sibling, onset at point
    40, failure at 100 % of critical (rates scattered ±20 %). Returns the `ehsa_jax.phm.Unit` list."""
    import numpy as np

    from ehsa_jax.phm.units import Unit

    rng = np.random.default_rng(seed)
    units = []
    for a in range(1, 7):
        for act in (1, 2):
            units.append(Unit(synthetic_series(rng, aircraft=a, actuator=act, campaign="healthy", n=60), "healthy"))
    for a in range(1, 7):
        mode, camp = (0, "crack") if a <= 3 else (2, "jet_pipe")
        rate = 1.6 * (1.0 + 0.2 * rng.uniform(-1, 1))
        eol = 40 + int(np.ceil((100.0 - 5.0) / rate)) + 1
        units.append(Unit(synthetic_series(rng, aircraft=a, actuator=1, campaign=camp, n=eol, mode=mode,
                                           onset_point=40, eol_point=eol, rate=rate), "carrier"))
        sib = synthetic_series(rng, aircraft=a, actuator=2, campaign=camp, n=eol, onset_fh=5.0 * 20)
        units.append(Unit(sib, "sibling"))
    return units
