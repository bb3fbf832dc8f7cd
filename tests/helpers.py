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
