"""The package's XLA options: small-loop hoisting set on import, the user's setting kept, the same
results as the thunk-by-thunk program."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ehsa_jax import xla_flags as XF

ROOT = Path(__file__).resolve().parents[1]
OPTION = "xla_cpu_small_while_loop_byte_threshold"


def test_flag_is_added_to_empty_and_other_flags():
    assert XF.with_loop_hoisting("") == f"--xla_backend_extra_options={OPTION}={XF.THRESHOLD_BYTES}"
    got = XF.with_loop_hoisting("--xla_force_host_platform_device_count=2")
    assert got == f"--xla_force_host_platform_device_count=2 --xla_backend_extra_options={OPTION}={XF.THRESHOLD_BYTES}"


def test_flag_joins_an_existing_extra_options_list():
    got = XF.with_loop_hoisting("--a=1 --xla_backend_extra_options=foo=2 --b=3")
    assert got == f"--a=1 --xla_backend_extra_options=foo=2,{OPTION}={XF.THRESHOLD_BYTES} --b=3"


def test_user_setting_wins_and_configure_is_idempotent():
    mine = f"--xla_backend_extra_options={OPTION}=1024"
    assert XF.with_loop_hoisting(mine) == mine
    env = {"XLA_FLAGS": "--x=1"}
    assert XF.configure(env) and OPTION in env["XLA_FLAGS"]
    once = env["XLA_FLAGS"]
    assert not XF.configure(env) and env["XLA_FLAGS"] == once


@pytest.mark.parametrize("value", ["0", "false", "off"])
def test_opt_out_leaves_flags_alone(value):
    env = {"XLA_FLAGS": "--x=1", XF.OPT_OUT: value}
    assert not XF.configure(env) and env["XLA_FLAGS"] == "--x=1"


@pytest.mark.parametrize("platforms, applied", [
    ({}, True), ({"JAX_PLATFORMS": "cpu"}, True), ({"JAX_PLATFORMS": " CPU ,cuda"}, True),
    ({"JAX_PLATFORMS": "cuda"}, False), ({"JAX_PLATFORMS": "cuda,cpu"}, False), ({"JAX_PLATFORMS": "tpu"}, False),
    ({"JAX_PLATFORM_NAME": "gpu"}, False), ({"JAX_PLATFORMS": "", "JAX_PLATFORM_NAME": "cpu"}, True),
])
def test_the_cpu_option_is_set_only_where_jax_may_run_on_the_cpu(platforms, applied):
    env = {"XLA_FLAGS": "--x=1", **platforms}
    assert XF.configure(env) is applied
    assert (OPTION in env["XLA_FLAGS"]) is applied and env["XLA_FLAGS"].startswith("--x=1")


HOISTED = textwrap.dedent("""
    import sys
    import ehsa_jax, jax, jax.numpy as jnp
    # a loop whose body touches ~3 kB per step: above XLA's default threshold of 1,024 bytes
    f = jax.jit(lambda x: jax.lax.fori_loop(0, 10, lambda i, y: jnp.sin(y) * 1.01 + jnp.cos(y[::-1]), x))
    print("xla_cpu_small_call" in f.lower(jnp.ones(64)).compile().as_text())
""")

SIMULATE = textwrap.dedent("""
    import sys
    import ehsa_jax, jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    from ehsa_jax import responses as R, simulate as sim
    from ehsa_jax.config import load_pair
    params = load_pair(dtype=jnp.float64)
    cmd, _ = R.sine_command(params, 2e-3, duration_s=0.3)
    inp = jax.tree.map(lambda a: a[None], R.command_inputs(params, cmd))
    res = sim.simulate_batch(params, inp, jax.random.split(jax.random.key(0), 1), record=("x_cmd", "dp"))
    np.save(sys.argv[1], np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree.leaves(res.final_state)]
                                        + [np.ravel(np.asarray(res.signals["dp"]))]))
""")


def _run(script, *args, opt_out=False):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", XF.OPT_OUT)}
    env["JAX_PLATFORMS"] = "cpu"
    if opt_out:
        env[XF.OPT_OUT] = "0"
    out = subprocess.run([sys.executable, "-c", script, *map(str, args)], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip()


def test_importing_the_package_hoists_small_loops_into_one_kernel():
    assert _run(HOISTED) == "True"
    assert _run(HOISTED, opt_out=True) == "False"


def test_hoisted_simulation_equals_the_thunk_by_thunk_one(tmp_path):
    """The same HLO compiled into one kernel: float64 results equal to rounding (measured 4e-15)."""
    on, off = tmp_path / "on.npy", tmp_path / "off.npy"
    _run(SIMULATE, on)
    _run(SIMULATE, off, opt_out=True)
    a, b = np.load(on), np.load(off)
    assert a.shape == b.shape and np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12 * np.max(np.abs(b)))


def test_device_count_is_added_only_when_absent():
    assert XF.with_device_count("", 2) == "--xla_force_host_platform_device_count=2"
    assert XF.with_device_count("--x=1", 3) == "--x=1 --xla_force_host_platform_device_count=3"
    mine = "--xla_force_host_platform_device_count=5 --x=1"
    assert XF.with_device_count(mine, 2) == mine
