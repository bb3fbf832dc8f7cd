"""Rig-test design: the parametrisation respects every rig limit, the gradient is right, the optimiser
raises the criterion within the budget."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import rig_tests as RT
from ehsa_jax.calibration import design as DS

NAMES = ("actuator[0].metering.cd", "actuator[0].first_stage.k_w")
# Durations long against the design's 5 ms window after the commands start at 50 ms (the window's
# error grows with its width over the time a test moves), short enough to stay cheap.
TINY = RT.RigLimits(duration_min=0.08, duration_max=0.15, budget=0.22)
SLOTS = (DS.CANDIDATES[0], DS.CANDIDATES[6])  # a closed-loop sine, a blocked current triangle


@pytest.fixture(scope="module")
def tiny():
    return DS.make_design(jax.random.key(3), slots=SLOTS, names=NAMES, n_units=1, limits=TINY)


def test_every_design_point_is_within_the_rig_limits():
    """Any unconstrained point, extremes included, maps onto tests that pass `check_test`."""
    rng = np.random.default_rng(0)
    us = np.concatenate([rng.normal(0.0, 3.0, (200, len(DS.FIELDS))), np.full((1, len(DS.FIELDS)), 30.0),
                         np.full((1, len(DS.FIELDS)), -30.0), np.array([[30.0, -30.0, 30.0, 30.0, 30.0]])])
    for slot in DS.CANDIDATES:
        for u in us:
            v = {k: float(x) for k, x in DS.slot_values(slot, jnp.asarray(u)).items()}
            for f, (lo, hi) in slot.box.items():
                assert lo - 1e-15 <= v[f] <= hi + 1e-15, (slot.name, f, v[f])
            RT.check_test(RT.RigTest(slot.name, slot.open_loop, slot.active, slot.kind, v["amplitude"], v["freq"],
                                     v["freq_end"], v["k_load"], v["offset"], 0.5))
    for c in rng.normal(0.0, 4.0, (200, len(DS.CANDIDATES) + 1)):
        d = np.asarray(DS.durations(jnp.asarray(c)))
        assert d.sum() <= RT.LIMITS.budget * (1 + 1e-12) and d.max() <= RT.LIMITS.duration_max


def test_design_gradient_matches_central_differences(tiny):
    u, c = DS.initial(tiny)
    u = u + jnp.asarray(np.random.default_rng(1).normal(0.0, 0.5, u.shape))
    f = DS.objective(tiny)
    crit, g_u, g_c = DS.value_and_grad(tiny, u, c, f=f)
    h = 1e-5

    def at(uu, cc):
        return float(DS.value_and_grad(tiny, uu, cc, f=f)[0])

    for k, j in ((0, 0), (0, 3), (1, 2)):
        e = jnp.zeros_like(u).at[k, j].set(h)
        fd = (at(u + e, c) - at(u - e, c)) / (2 * h)
        assert float(g_u[k, j]) == pytest.approx(fd, rel=1e-4, abs=1e-6 * abs(float(crit))), (k, j)
    e = jnp.zeros_like(c).at[0].set(h)
    assert float(g_c[0]) == pytest.approx((at(u, c + e) - at(u, c - e)) / (2 * h), rel=1e-4)
    assert abs(float(g_u[0, 3])) > 1e-3  # not vacuous


def test_optimiser_raises_the_criterion_within_every_limit(tiny):
    u, c, history = DS.optimise(tiny, steps=3, lr=0.3)
    assert max(history) > history[0] + 0.05, history
    tests, dur = DS.tests_of(tiny, u, c)
    assert tests and RT.check_set(tests, 0.6, TINY) <= TINY.budget
    # the designed set, as the rig runs it, has the criterion the optimiser reached (within the
    # smooth duration window and the rounding of durations to whole ticks)
    assert DS.criterion_of_tests(tiny, tests) == pytest.approx(max(history), rel=0.05)
    start = DS.tests_of(tiny, *DS.initial(tiny))[0]
    assert DS.criterion_of_tests(tiny, tests) > DS.criterion_of_tests(tiny, start) + 0.05


def test_design_errors():
    with pytest.raises(ValueError, match="criterion must be one of"):
        DS.make_design(jax.random.key(0), criterion="Z")
    with pytest.raises(ValueError, match="unknown field"):
        DS.make_design(jax.random.key(0), slots=(DS.Slot("x", "sine", box=dict(speed=(0.0, 1.0))),))
