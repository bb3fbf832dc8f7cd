"""The fault-mode registry (ehsa_jax.faults.registry): every list of modes derived from it, and a
toy fifth mode registered from outside the package, flown through a small campaign end to end."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array, Bool, Float, Int

from ehsa_jax import fleet, io, paths, report
from ehsa_jax import faults as FLT
from ehsa_jax.config import ConfigError, load_toml
from ehsa_jax.diagnostics import classifier as CL
from ehsa_jax.faults import config as FC
from ehsa_jax.faults import registry as R
from ehsa_jax.fleet import dataset as DS
from ehsa_jax.phm import usage_laws as UL
from ehsa_jax.phm.physics import PhysicsPrognoser

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "data" / "small_campaign.toml"
BUILTIN = ("crack", "demagnetization", "jet_pipe", "backlash")


class SpoolFriction(FLT.AbstractFault):
    """A toy law: the spool's Coulomb friction grows by ``rate`` per flight hour (no usage measure)."""

    present: Bool[Array, "*a 2"]
    onset_flight: Int[Array, "*a 2"]
    size0: Float[Array, "*a 2"]
    critical: Float[Array, "*a 2"]
    rate: Float[Array, "*a 2"]  # [N/h]

    field: ClassVar[str] = "friction_n"
    measure: ClassVar = None
    failure_fraction: ClassVar[float] = 1.0
    max_size: ClassVar[float] = 40.0

    def growth(self, size, usage):
        return size + self.rate * usage["flight_hours"]

    @classmethod
    def effect(cls, params, size):
        path = "actuator.spool.f_coulomb"
        return paths.set(params, path, paths.get(params, path) + size)

    @classmethod
    def sample(cls, key, spec, present, dtype):
        c = spec.constants
        return cls(present=present,
                   onset_flight=jax.random.randint(key, (2,), spec.onset_min, spec.onset_max + 1, jnp.int32),
                   size0=jnp.full((2,), c["size0_n"], dtype), critical=jnp.full((2,), c["critical_n"], dtype),
                   rate=jnp.full((2,), c["rate_n_per_h"], dtype))


TOY = R.FaultMode(name="spool_friction", law=SpoolFriction, pct_name="friction", defaults={
    "size0_n": (0.5, 0.0, 10.0, "friction added at onset [N]"),
    "critical_n": (2.0, 0.1, 40.0, "friction at failure [N]"),
    "rate_n_per_h": (1.0, 0.0, 100.0, "growth per flight hour [N/h]"),
})


@pytest.fixture
def toy():
    FLT.register_mode(TOY)
    try:
        yield TOY
    finally:
        FLT.unregister_mode(TOY.name)


def test_builtin_lists_come_from_the_registry_in_order():
    assert R.names() == FC.MODES == BUILTIN and tuple(FLT.models.CLASSES) == BUILTIN
    assert io.T_VARS == ("crack_m", "demag", "jet_offset_m", "backlash_m")
    assert DS.pct_vars() == ("crack_pct", "demag_pct", "jet_offset_pct", "backlash_pct")
    assert CL.CLASSES == BUILTIN and tuple(FC.MODE_DEFAULTS) == BUILTIN
    assert dict(FC.DEFAULT_CRITICAL_SOURCE) == {"jet_pipe": "unit", "demagnetization": "constant"}
    assert FC.UNIT_CRITICAL_MODES == {"jet_pipe", "demagnetization"}
    assert set(report.TARGETS) == set(BUILTIN) and "ph_fh" not in report.TARGETS["jet_pipe"]
    assert report.TARGETS["crack"] == dict(detection_size_pct=15.3, ra_mean=0.88, cra=0.845, ph_fh=44.0)
    assert set(report.EVENT_DRIVEN) == {"jet_pipe"}
    assert dict(UL.MEASURE_OF) == {"crack": ("ob_spring_cycles", "ob_spring_range_sum_a"),
                                   "demagnetization": ("ob_magnet_excess_ks",), "jet_pipe": ("ob_gust_excess_n",),
                                   "backlash": ("ob_bearing_work_nm",)}
    assert [FLT.mode(m).failure_fraction for m in BUILTIN] == [0.3, 0.8, 1.0, 1.0]


def test_register_mode_refuses_what_it_cannot_hold():
    import dataclasses

    with pytest.raises(ValueError, match="name = 'crack' is already"):
        FLT.register_mode(dataclasses.replace(TOY, name="crack"))
    with pytest.raises(ValueError, match="pct_name = 'demag' is already"):
        FLT.register_mode(dataclasses.replace(TOY, pct_name="demag"))
    with pytest.raises(ValueError, match="critical_source"):
        FLT.register_mode(dataclasses.replace(TOY, critical_source="unit"))  # the law has no unit_critical
    with pytest.raises(ValueError, match=r"defaults\['x'\]"):
        FLT.register_mode(dataclasses.replace(TOY, defaults={"x": (5.0, 0.0, 1.0, "out of its range")}))
    with pytest.raises(ValueError, match="indicators"):
        FLT.register_mode(dataclasses.replace(TOY, indicators=()))
    with pytest.raises(ValueError, match="targets"):
        FLT.register_mode(dataclasses.replace(TOY, targets=dict(rmse=1.0)))
    with pytest.raises(ValueError, match="built-in"):
        FLT.unregister_mode("crack")
    assert R.names() == BUILTIN  # nothing was added


def test_a_registered_mode_is_in_every_derived_list(toy):
    assert FC.MODES == BUILTIN + ("spool_friction",) and CL.CLASSES[-1] == "spool_friction"
    assert io.T_VARS[-1] == "friction_n" and DS.pct_vars()[-1] == "friction_pct"
    assert FLT.models.CLASSES["spool_friction"] is SpoolFriction and "spool_friction" not in FC.UNIT_CRITICAL_MODES
    assert "spool_friction" not in report.TARGETS and "spool_friction" not in UL.MEASURE_OF
    assert FLT.usage_measures(["spool_friction"]) == ()
    # its [faults.spool_friction] table: its constants, their ranges, no critical_source
    spec = FC.parse_faults({"spool_friction": {"aircraft": [1], "rate_n_per_h": 3.0}}, n_aircraft=2)
    assert spec.mode("spool_friction").constants == dict(size0_n=0.5, critical_n=2.0, rate_n_per_h=3.0)
    with pytest.raises(ConfigError, match="rate_n_per_h = 500.0: allowed range"):
        FC.parse_faults({"spool_friction": {"aircraft": [1], "rate_n_per_h": 500.0}})
    with pytest.raises(ConfigError, match="critical_source: unknown key"):
        FC.parse_faults({"spool_friction": {"aircraft": [1], "critical_source": "unit"}})
    # state, models, status and effect carry it as a fifth mode
    z = FLT.FaultState.zeros((2,), jnp.float64)
    assert z.names[-1] == "friction_n" and z.as_array().shape == (2, 5)
    models = jax.tree.map(lambda a: a[0], FLT.sample_fault_models(jax.random.key(0), spec, 1, jnp.float64))
    assert models.present.shape == (2, 5) and bool(models.spool_friction.present.any())
    st = FLT.fault_status(models, FLT.FaultState(*(jnp.zeros(2),) * 4, jnp.asarray([2.0, 1.0])))
    j = int(np.flatnonzero(np.asarray(models.spool_friction.present))[0])
    assert st["size_pct"].shape == (2, 5) and float(st["size_pct"][j, 4]) == pytest.approx(100.0 * [2.0, 1.0][j] / 2.0)
    assert bool(st["failed"][j, 4]) == (j == 0)
    cfg, nominal = fleet.load_campaign(SMALL)
    dt = cfg.jnp_dtype
    p = FLT.apply_faults(nominal, FLT.FaultState(*(jnp.zeros(2, dt),) * 4, jnp.asarray([0.0, 1.5], dt)))
    np.testing.assert_allclose(p.actuators.spool.f_coulomb, np.asarray(nominal.actuators.spool.f_coulomb) + [0.0, 1.5],
                               rtol=1e-6)
    # the physics-informed prognoser says it has no usage law for the mode
    with pytest.raises(ValueError, match="mode must be one of"):
        PhysicsPrognoser(mode="spool_friction")
    # the draws of the built-in modes do not depend on an added mode
    base = FC.parse_faults({"crack": {"count": 1}, "spool_friction": {"count": 1}}, n_aircraft=4)
    with_toy = FLT.sample_fault_models(jax.random.key(5), base, 4, jnp.float64)
    FLT.unregister_mode("spool_friction")
    try:
        alone = FLT.sample_fault_models(jax.random.key(5), FC.parse_faults({"crack": {"count": 1}}, n_aircraft=4), 4,
                                        jnp.float64)
    finally:
        FLT.register_mode(TOY)
    for m in BUILTIN:
        for u, v in zip(jax.tree.leaves(getattr(with_toy, m)), jax.tree.leaves(getattr(alone, m))):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


def test_a_registered_mode_flies_a_campaign_to_failure(toy):
    """tests/data/small_campaign.toml with a campaign of the toy mode on aircraft 1, actuator 1: its
    friction is 0 before the onset (after flight 0), then size0 + rate Σ hours of the flights since;
    the aircraft fails after the flight that takes it to the critical 2 N (4 flights of 0.5 h)."""
    doc = load_toml(SMALL)
    doc["faults"] = {"onset_min_flight": 0, "onset_max_flight": 0,
                     "spool_friction": {"aircraft": [1], "actuator": "1"},
                     "campaign": [{"name": "friction", "modes": ["spool_friction"], "max_flights": 8}]}
    cfg, nominal = fleet.parse_campaign(doc, SMALL.parent)
    res = fleet.run_campaign(cfg, nominal, None, progress=False, campaign="friction")
    ds = res.dataset
    assert ds.T_var == io.T_VARS + DS.pct_vars() and ds.T_var[4] == "friction_n" and ds.T_var[-1] == "friction_pct"
    assert ds.attrs["fault_modes"] == "spool_friction" and ds.attrs["usage_measures"] == ""
    f = ds.flights
    unit, flight = np.asarray(f["unit"]), np.asarray(f["flight"])
    one = unit == 1
    hours = np.asarray(f["air_time_h"], np.float64)[one]
    expect = np.array([0.0] + [0.5 + np.sum(hours[1:k]) for k in range(1, hours.size)])
    np.testing.assert_allclose(np.asarray(f["friction_n_1"], np.float64)[one], expect, rtol=1e-5)
    assert np.all(np.asarray(f["friction_n_2"])[one] == 0.0) and np.all(np.asarray(f["friction_n_1"])[~one] == 0.0)
    assert ds.attrs["failed_aircraft"] == "1" and flight[one].max() == 3  # 0.5 + 3 x 0.5 h x 1 N/h = 2 N
    t = np.concatenate([ds.dev.T, ds.test.T])
    a = np.concatenate([ds.dev.A, ds.test.A])
    rec = (a[:, ds.A_var.index("unit")] == 1) & (a[:, ds.A_var.index("actuator")] == 1)
    np.testing.assert_allclose(t[rec, ds.T_var.index("friction_pct")], 100.0 * t[rec, ds.T_var.index("friction_n")] / 2.0,
                               rtol=1e-5)
