"""The NumPy port of the pair (experiments/baselines_numpy.py) is the JAX model, to rounding."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax.config import load_pair
from ehsa_jax.inputs import constant_inputs
from ehsa_jax.model import pair
from ehsa_jax.model.pair import ACT
from ehsa_jax.simulate import simulate

_PATH = Path(__file__).resolve().parents[1] / "experiments" / "baselines_numpy.py"


def _load_module():
    spec = importlib.util.spec_from_file_location("baselines_numpy", _PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


bn = _load_module()


@pytest.fixture(scope="module")
def params():
    return load_pair(dtype=jnp.float64)


def _drives(params, rng):
    """(JAX drive, NumPy drive) pairs: the nominal one and a few with random inputs."""
    fl_np = bn.numpy_params(params).fluid
    cases = [dict(i_cmd=[0.0, 0.0], lane=[0.0, 0.0], sol=[1.0, 0.0], k_load=0.0, x_o=0.0, f_d=0.0,
                  p_s=35e6, p_r=0.6e6, temp=313.15, a_vib=0.0)]
    for _ in range(5):
        cases.append(dict(
            i_cmd=list(rng.uniform(-8e-3, 8e-3, 2)), lane=list(rng.integers(0, 2, 2).astype(float)),
            sol=list(rng.integers(0, 2, 2).astype(float)), k_load=float(rng.uniform(0.0, 2e7)),
            x_o=float(rng.uniform(-5e-3, 5e-3)), f_d=float(rng.uniform(-2e4, 2e4)),
            p_s=float(rng.uniform(20e6, 35e6)), p_r=float(rng.uniform(0.3e6, 1e6)),
            temp=float(rng.uniform(240.0, 380.0)), a_vib=float(rng.uniform(-20.0, 20.0)),
        ))
    out = []
    for c in cases:
        f64 = jnp.float64
        dj = pair.make_drive(params.fluid, jnp.asarray(c["i_cmd"], f64), jnp.asarray(c["lane"], f64),
                             jnp.asarray(c["sol"], f64), jnp.asarray(c["k_load"], f64), jnp.asarray(c["x_o"], f64),
                             jnp.asarray(c["f_d"], f64), jnp.asarray(c["p_s"], f64), jnp.asarray(c["p_r"], f64),
                             jnp.asarray(c["temp"], f64), jnp.asarray(c["a_vib"], f64))
        dn = bn.make_drive(fl_np, np.asarray(c["i_cmd"]), np.asarray(c["lane"]), np.asarray(c["sol"]), c["k_load"],
                           c["x_o"], c["f_d"], c["p_s"], c["p_r"], c["temp"], c["a_vib"])
        out.append((dj, dn))
    return out


def _perturb(y0, params, rng):
    """The rest state with every state moved by a realistic amount (positions, pressures, velocities)."""
    ap = params.actuators
    th_max = float(ap.first_stage.x_j_max[0] / ap.first_stage.r_j[0])
    spread = {
        ACT.I1: 8e-3, ACT.I2: 8e-3, ACT.IE: 8e-3, ACT.TH: 0.9 * th_max, ACT.OM: 5.0, ACT.XV: 0.8e-3,
        ACT.XM: 1e-3, ACT.VM: 0.05, ACT.XS: 0.1e-3, ACT.IS: 0.3, ACT.YB: 2e-5, ACT.VB: 2e-3,
        ACT.YR: 0.03, ACT.VR: 0.08, ACT.Z: 1e-5, ACT.L1: 0.03, ACT.L2: 0.08, ACT.LV: 1e-3, ACT.DP: 2e7,
    }
    y = np.array(y0, dtype=np.float64)
    for k, s in spread.items():
        y[2 * k: 2 * k + 2] += rng.uniform(-s, s, 2)
    for k in (ACT.P1, ACT.P2, ACT.PP):  # absolute pressures anywhere between near-return and supply
        y[2 * k: 2 * k + 2] = rng.uniform(0.3e6, 34e6, 2)
    y[pair.YF] = y[2 * ACT.YR] + rng.uniform(-2e-4, 2e-4)  # surface near the rods (connection engaged)
    y[pair.VF] = rng.uniform(-0.08, 0.08)
    return y


def test_vector_field_matches_jax(params):
    rng = np.random.default_rng(7)
    model = bn.NumpyPair(params)
    f_jax, f_np = [], []
    for i, (dj, dn) in enumerate(_drives(params, rng)):
        y0 = np.asarray(pair.rest_state(params, dj))
        np.testing.assert_array_equal(model.rest_state(dn), y0)
        y = y0 if i == 0 else _perturb(y0, params, rng)
        f_jax.append(np.asarray(pair.vector_field(0.0, jnp.asarray(y), (params, dj))))
        f_np.append(model.vector_field(y, dn))
    f_jax, f_np = np.stack(f_jax), np.stack(f_np)
    assert np.all(np.isfinite(f_jax))
    # Per-component magnitude: the largest |dy_k/dt| over the states tested (a floor for exact zeros).
    scale = np.maximum(np.max(np.abs(f_jax), axis=0), 1e-300)
    err = np.abs(f_np - f_jax) / scale
    worst = int(np.argmax(np.max(err, axis=0)))
    assert np.max(err) <= 1e-9, f"state {worst}: relative error {np.max(err[:, worst]):.3g}"


def test_heun_run_matches_simulate(params):
    # 0.05 s, noise-free, a command that moves the rods from the first tick (step + sinusoid).
    t = np.arange(50) / params.controller.rate_hz
    x_cmd = np.where(t >= 0.005, 1e-3, 0.0) + 1e-3 * np.sin(2.0 * np.pi * 10.0 * t)
    quiet = bn.noise_free(params)
    res = simulate(quiet, constant_inputs(jnp.asarray(x_cmd)), jax.random.key(0), solver="heun")
    y_rel, y_end, failed = bn.numpy_fixed_step(quiet, x_cmd)
    assert not failed and not bool(res.failed)
    ref = np.asarray(res.virtual["y_rel"])
    assert np.max(np.abs(ref[:, 0])) > 2e-4  # the active rod really moved
    np.testing.assert_allclose(y_rel, ref, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(y_end[2 * ACT.YR], np.asarray(res.final_state)[2 * ACT.YR], rtol=0.0, atol=1e-9)
