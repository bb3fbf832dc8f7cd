"""Fleet campaigns: sampling, configuration errors, determinism, resume, dataset, sharding, and the
run-to-failure campaigns (masks, variable flight counts, reduced schedule, true RUL, resume).

The healthy campaign tests share one compiled chunk step (tests/data/small_campaign.toml; the memo of
`ehsa_jax.fleet.chunk_function` ignores seed, checkpoint and fault-campaign settings); its fault
campaign (the fault models of `ehsa_jax.faults`) shares it too. The mask/schedule tests use a
linear wear law defined here, whose failure flights and true RUL are known in closed form; they
share its two compiled variants (dense and sparse). The sharded run needs its
own process (the host device count is fixed when JAX starts): it is started first, so that its
compilation overlaps this process's, and collected by the last test.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import features as F
from ehsa_jax import params as P
from ehsa_jax import paths as PP
from ehsa_jax import fleet, io
from ehsa_jax.config import ConfigError, load_toml
from ehsa_jax.faults import config as FC
from ehsa_jax.faults import crack as CRACK
from ehsa_jax.fleet import campaign as CMP
from ehsa_jax.fleet import dataset as DS

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "configs" / "quick.toml"
SMALL = ROOT / "tests" / "data" / "small_campaign.toml"  # quick.toml's scenario, 2 aircraft x 4 flights
PAPER = ROOT / "configs" / "paper.toml"


class Wear(eqx.Module):
    """A linear test law: each fault grows by ``rate`` per flight hour, fails at ``critical``;
    leaves ``(2, 4)`` per aircraft (actuator × `io.T_VARS`)."""

    rate: jax.Array  # [state unit / h]
    critical: jax.Array  # [state unit]

    @property
    def present(self):
        return self.rate > 0


def wear_grow(models, faults, usage, inc, flight_index):
    del usage, flight_index
    arr = CMP.fault_array(faults) + models.rate * inc["flight_hours"]
    return CMP.fault_state(faults, arr)


def wear_status(models, faults):
    arr = CMP.fault_array(faults)
    failed = models.present & (arr >= models.critical)
    degrading = jnp.any(models.present & (arr > 0), axis=-1)
    health = jnp.where(jnp.any(failed, -1), 2, jnp.where(degrading, 1, 0)).astype(jnp.int32)
    return dict(size_pct=100.0 * arr / models.critical, failed=failed, health=health)


WEAR_LAWS = fleet.FaultLaws(grow=wear_grow, status=wear_status, apply=fleet.apply_faults,
                            healthy_models=lambda n, dtype: None)
WEAR_CRIT = 1.6e-5  # m of backlash
WEAR_RATE = ((0, 0, 1.0e-5), (1, 1, 0.6e-5))  # (aircraft, actuator, m/h): fail after flights 3 and 5
WEAR = fleet.FaultCampaign(name="wear", modes=("backlash",), max_flights=8, spec=FC.parse_faults(None),
                           window_every=2, check_every=1, dense_above_pct=50.0)


def wear_models(dtype, n_aircraft=2):
    rate = np.zeros((n_aircraft, 2, 4))
    for a, act, r in WEAR_RATE:
        rate[a, act, 3] = r
    crit = np.ones((n_aircraft, 2, 4))
    crit[..., 3] = WEAR_CRIT
    return Wear(jnp.asarray(rate, dtype), jnp.asarray(crit, dtype))

SHARDED_SCRIPT = textwrap.dedent("""
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_numpy_dtype_promotion", "strict")
    jax.config.update("jax_numpy_rank_promotion", "raise")
    from ehsa_jax import fleet, io
    assert jax.device_count() == 2, jax.devices()
    cfg, nominal = fleet.load_campaign(sys.argv[1])
    res = fleet.run_campaign(cfg, nominal, None, progress=False, shard=True, campaign="healthy")
    assert res.n_devices == 2, res.n_devices
    io.write_dataset(sys.argv[2], res.dataset)
    # one faulty aircraft alone on 2 devices: replicated, its record batches sharded
    import dataclasses
    fc = cfg.faults[0]
    modes = tuple(dataclasses.replace(m, onset_min=2, onset_max=2) for m in fc.spec.modes)
    fc = dataclasses.replace(fc, spec=dataclasses.replace(fc.spec, modes=modes), controls=False, chunk=4)
    res = fleet.run_campaign(dataclasses.replace(cfg, faults=(fc,)), nominal, None, progress=False, shard=True,
                             campaign="demag")
    assert res.n_devices == 2 and res.timings["aircraft_flown"] == 1, (res.n_devices, res.timings)
    io.write_dataset(sys.argv[3], res.dataset)
""")


@pytest.fixture(scope="module")
def quick():
    return fleet.load_campaign(SMALL)


@pytest.fixture(scope="module")
def sharded_run(tmp_path_factory):
    """Start the 2-device campaign in a subprocess; the test that needs its result waits for it."""
    out = tmp_path_factory.mktemp("sharded") / "dataset.h5"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", SHARDED_SCRIPT, str(SMALL), str(out), str(out.with_name("faulty.h5"))],
                            env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc, out
    if proc.poll() is None:
        proc.kill()
    proc.communicate()


@pytest.fixture(scope="module")
def runs(quick, tmp_path_factory):
    """Uninterrupted run (twice, same seed), a run killed after 2 flights and resumed, a seeded-fault run."""
    cfg, nominal = quick
    base = tmp_path_factory.mktemp("runs")
    h = dict(progress=False, campaign="healthy")
    a = fleet.run_campaign(cfg, nominal, base / "a", **h)
    b = fleet.run_campaign(cfg, nominal, base / "b", **h)
    killed = fleet.run_campaign(cfg, nominal, base / "c", stop_after=2, **h)
    resumed = fleet.run_campaign(cfg, nominal, base / "c", resume=True, **h)
    z = jnp.zeros((cfg.aircraft, 2), cfg.jnp_dtype)
    faults0 = fleet.FaultState(crack_m=z, demag=z, backlash_m=z, jet_offset_m=z.at[0, 0].set(2.0e-6))
    faulty = fleet.run_campaign(cfg, nominal, None, faults0=faults0, **h)
    return dict(a=a, b=b, killed=killed, resumed=resumed, faulty=faulty, base=base, faults0=faults0)


# ----------------------------------------------------------------------------------------------
# Fleet sampling


def test_fleet_params_inside_bands_and_differ(quick, sharded_run, getkey):
    cfg, nominal = quick
    n = 6
    params = fleet.sample_fleet(getkey(), nominal, cfg.spreads, n)
    bands = fleet.bands(nominal, cfg.spreads)
    assert params.surface.inertia.shape == (n,) and params.actuators.metering.cd.shape == (n, 2)
    assert {b.path for b in cfg.spreads} >= {"actuator.metering.cd", "fluid.bulk_liquid"}
    for sp in cfg.spreads:
        x = np.asarray(jax.vmap(lambda p: PP.get(p, sp.path))(params))
        lo, hi = (np.asarray(b) for b in bands[sp.path])
        assert np.all(x >= lo) and np.all(x <= hi), sp.path
        assert len(np.unique(x.reshape(n, -1)[:, 0])) == n, f"{sp.path} does not differ between aircraft"
        if PP.resolve(sp.path).group == "actuator":
            assert np.all(x[:, 0] != x[:, 1]), f"{sp.path}: both actuators of a pair drew the same value"
    # parameters without a spread stay nominal
    np.testing.assert_array_equal(np.asarray(params.actuators.spool.area), np.broadcast_to(
        np.asarray(nominal.actuators.spool.area), (n, 2)))
    # the same key gives the same fleet; the fleet of the campaign is drawn from the seed
    again = fleet.sample_fleet(jax.random.key(3), nominal, cfg.spreads, n)
    same = fleet.sample_fleet(jax.random.key(3), nominal, cfg.spreads, n)
    assert all(bool(jnp.array_equal(u, v)) for u, v in zip(jax.tree.leaves(again), jax.tree.leaves(same)))


def test_apply_faults_maps_fault_state_to_parameters(quick):
    cfg, nominal = quick
    f = fleet.FaultState(crack_m=jnp.asarray([1e-4, 0.0], cfg.jnp_dtype), demag=jnp.asarray([0.1, 0.0], cfg.jnp_dtype),
                         jet_offset_m=jnp.asarray([0.0, 3e-6], cfg.jnp_dtype),
                         backlash_m=jnp.asarray([0.0, 5e-5], cfg.jnp_dtype))
    p = fleet.apply_faults(nominal, f)
    ap, a0 = p.actuators, nominal.actuators
    np.testing.assert_allclose(ap.torque_motor.demag, a0.torque_motor.demag + f.demag)
    np.testing.assert_allclose(ap.first_stage.x_j0, a0.first_stage.x_j0 + f.jet_offset_m)
    np.testing.assert_allclose(ap.mechanics.backlash, a0.mechanics.backlash + f.backlash_m)
    # the cracked blade's stiffness, closed form k_w(a)/k_w(0) = 1/(1 + 18π (h/L_s) ∫0^α F(α')² α' dα')
    # with Tada's F (docs/model.md §3.1: b = 1 mm, h = 0.4 mm, L_s from the nominal 248 N/m)
    h = 0.4e-3
    length = (193e9 * 1e-3 * h**3 / (4 * 248.0)) ** (1 / 3)
    s = np.linspace(1e-9, 1e-4 / h, 200001)
    t = 0.5 * np.pi * s
    tada = np.sqrt(2 / (np.pi * s) * np.tan(t)) * (0.923 + 0.199 * (1 - np.sin(t)) ** 4) / np.cos(t)
    ratio = 1.0 / (1.0 + 18 * np.pi * h / length * np.trapezoid(tada**2 * s, s))
    np.testing.assert_allclose(ap.first_stage.k_w, np.asarray(a0.first_stage.k_w) * [ratio, 1.0], rtol=1e-5)
    np.testing.assert_allclose(1.0 - ratio, 1.0 - float(CRACK.stiffness_ratio(jnp.asarray(1e-4))), rtol=1e-5)
    # docs/model.md §3.1 table: −1.3 % at α = 0.16 (the failure size), −15 % at α = 0.5
    np.testing.assert_allclose(1.0 - CRACK.stiffness_ratio(jnp.asarray([0.16 * h, 0.5 * h])), [0.013, 0.15], rtol=0.05)
    healthy = fleet.apply_faults(nominal, fleet.FaultState(*(jnp.zeros((2,), cfg.jnp_dtype),) * 4))
    assert all(bool(jnp.array_equal(u, v)) for u, v in zip(jax.tree.leaves(healthy), jax.tree.leaves(nominal)))


def test_grow_hook_receives_the_flight_usage_and_its_result_is_carried(quick):
    cfg, nominal = quick
    seen = []

    def grow(models, faults, usage, inc, flight_index):
        seen.append((type(faults), type(usage), "load_cycles" in inc, jnp.shape(flight_index)))
        return wear_grow(models, faults, usage, inc, flight_index)

    laws = dataclasses.replace(WEAR_LAWS, grow=grow)
    dt = cfg.jnp_dtype
    st = fleet.init_state(jax.random.key(0), 1, dt)
    faults, usage = jax.tree.map(lambda a: a[0], (st.faults, st.usage))
    inc = jax.jit(lambda k: CMP.flight_scenario(k, 0, cfg)["inc"])(jax.random.key(1))
    models = jax.tree.map(lambda a: a[0], wear_models(dt))
    f1, u1 = CMP.advance(models, faults, usage, inc, 0, laws)
    f2, u2 = CMP.advance(models, f1, u1, inc, 1, laws)
    hours = float(inc["flight_hours"])
    np.testing.assert_allclose(f2.backlash_m, 2 * hours * np.asarray(models.rate[:, 3]), rtol=1e-6)
    np.testing.assert_allclose(u2.flight_hours, 2 * hours, rtol=1e-6)
    np.testing.assert_allclose(u2.active_hours, [2 * hours, 0.0], rtol=1e-6)
    # without fault models nothing grows
    f3, _ = CMP.advance(None, faults, usage, inc, 0, fleet.HEALTHY_LAWS)
    assert f3 is faults
    # run_chunk calls the law once per traced flight step with the fault state, the accumulated
    # usage, the flight's usage and the flight index (traced only, no compilation)
    seen.clear()
    fl, st2 = CMP.initial(cfg, nominal)
    new_state, out = jax.eval_shape(lambda p, m, s: CMP.run_chunk(p, m, s, cfg=cfg, laws=laws), fl, wear_models(dt), st2)
    assert seen == [(fleet.FaultState, fleet.UsageState, True, ())]
    assert out["faults"].shape == (cfg.aircraft, cfg.chunk, 2, 4) and new_state.faults.crack_m.shape == (cfg.aircraft, 2)
    assert out["active"].shape == (cfg.aircraft, cfg.chunk) and new_state.active.dtype == jnp.bool_


# ----------------------------------------------------------------------------------------------
# Configuration errors


def _doc():
    return load_toml(SMALL)


def _set(doc, path, value):
    d = doc
    keys = path.split(".")
    for k in keys[:-1]:
        d = d.setdefault(k, {})
    d[keys[-1]] = value
    return doc


@pytest.mark.parametrize("path, value, match", [
    ("scenario.windows.length_s", -1.0, r"scenario.windows.length_s = -1.0 is out of range"),
    ("scenario.preflight.settle_s", -0.5, r"scenario.preflight.settle_s = -0.5 is out of range"),
    ("scenario.turbulence.severity_probability.extreme", 0.1, r"unknown severity 'extreme'"),
    ("scenario.windows.length_s", 600.0, r"do not fit in the shortest descent"),
    ("campaign.chunk", 8, r"campaign.chunk = 8 is more flights than the campaign has"),
    ("campaign.flights", 5, r"campaign.flights = 5 is not a multiple of campaign.chunk = 2"),
    ("campaign.checkpoint_every", 3, r"must be a multiple of campaign.chunk"),
    ("campaign.checkpoint_every", 6, r"more flights than fit in the campaign"),
    ("campaign.aircraft", 0, r"campaign.aircraft = 0 is out of range"),
    ("campaign.aircraft", 2.5, r"campaign.aircraft = 2.5: expected an integer"),
    ("campaign.warmup_s", -0.1, r"campaign.warmup_s = -0.1 is out of range"),
    ("campaign.dtype", "float16", r"campaign.dtype = 'float16' is not allowed"),
    ("campaign.test_aircraft", [3], r"aircraft \[3\] do not exist"),
    ("campaign.colour", 1, r"unknown key\(s\) \['colour'\]"),
    ("campaign.pair", "missing.toml", r"config file not found"),
    ("fleet.spread.metering.cd", {"rel": 0.1}, r"\[fleet.spread\] is no longer read"),
    ("campaign.tolerances", 5, r"campaign.tolerances = 5: expected a path"),
    ("campaign.tolerances", "missing.toml", r"config file not found"),
    ("scenario.preflight.step_sizes_m", [float("nan")], r"scenario.preflight.step_sizes_m\[0\] = nan is not finite"),
    ("scenario.preflight.step_sizes_m", [1e-3, float("inf")], r"step_sizes_m\[1\] = inf is not finite"),
    ("campaign.checkpoint_keep", 0, r"campaign.checkpoint_keep = 0 is out of range"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 5}],
     r"faults.campaign\[demag\].max_flights = 5 is not a multiple of campaign.chunk = 2"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 4, "window_every": 3}],
     r"faults.campaign\[demag\].window_every = 3 must divide campaign.chunk = 2"),
    ("faults.campaign", [{"name": "demag", "modes": ["rust"], "max_flights": 4}], r"modes = \['rust'\]: expected"),
    ("faults.campaign", [{"name": "x", "modes": ["crack"], "max_flights": 4}], r"no table \[faults.crack\]"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"]}], r"missing key 'max_flights'"),
    ("faults.campaign", [{"name": "a/b", "max_flights": 4}], r"name = 'a/b': expected a folder name"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 4, "dense_above_pct": 101}],
     r"dense_above_pct = 101: expected a finite number in \[0, 100\]"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 4, "colour": 1}],
     r"unknown key\(s\) \['colour'\]"),
    ("faults.demagnetization.aircraft", [3], r"faults.demagnetization.aircraft = 3: allowed range \[1, 2\]"),
    ("campaign.solver", "euler", r"campaign.solver = 'euler' is not allowed; allowed: heun, etd_heun, rk4"),
    ("campaign.dt_s", 0.0, r"campaign.dt_s = 0.0 is out of range"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 6, "chunk": 4}],
     r"max_flights = 6 is not a multiple of faults.campaign\[demag\].chunk = 4"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 8, "chunk": 4, "check_every": 3}],
     r"check_every = 3 must divide faults.campaign\[demag\].chunk = 4"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 8, "controls": "no"}],
     r"controls = 'no': expected true or false"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 8, "chunk": -1}],
     r"chunk = -1 is out of range"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 8, "chunk": 6,
                          "window_every": 6, "usage_every": 3}],
     r"usage_every = 3: expected 1 or an even number"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 8, "chunk": 4,
                          "window_every": 2, "usage_every": 4}],
     r"usage_every = 4 must divide faults.campaign\[demag\].window_every = 2"),
    ("faults.campaign", [{"name": "demag", "modes": ["demagnetization"], "max_flights": 8, "chunk": 4,
                          "window_every": 8, "usage_every": 8}],
     r"window_every = 8 must divide faults.campaign\[demag\].chunk = 4"),
])
def test_bad_config_values_raise_clear_errors(path, value, match):
    doc = _set(copy.deepcopy(_doc()), path, value)
    with pytest.raises(ConfigError, match=match):
        fleet.parse_campaign(doc, SMALL.parent)


@pytest.mark.parametrize("onsets, campaigns, match", [
    # the fault appears after its onset flight: in 8 flights (0..7) the last onset a record sees is 6
    ({"faults.onset_min_flight": 7, "faults.onset_max_flight": 7}, None,
     r"faults.onset_min_flight = 7: the demagnetization fault of faults.campaign\[demag\] can never appear within "
     r"faults.campaign\[demag\].max_flights = 8 .*at most max_flights - 2 = 6"),
    # beyond campaign.flights (4) and beyond every campaign's max_flights
    ({"faults.onset_min_flight": 500, "faults.onset_max_flight": 600}, None, r"faults.onset_min_flight = 500: .* = 8"),
    # the mode's own onset window is named by its own key
    ({"faults.demagnetization.onset_min_flight": 40, "faults.demagnetization.onset_max_flight": 50}, None,
     r"faults.demagnetization.onset_min_flight = 40: .*max_flights = 8"),
    # one of two campaigns is too short for the onset: that one is named
    ({"faults.onset_min_flight": 6, "faults.onset_max_flight": 6},
     [{"name": "demag", "modes": ["demagnetization"], "max_flights": 8},
      {"name": "short", "modes": ["demagnetization"], "max_flights": 4}],
     r"faults.onset_min_flight = 6: .*faults.campaign\[short\].max_flights = 4 .*= 2"),
])
def test_a_fault_that_can_never_appear_is_refused_at_load(onsets, campaigns, match):
    doc = _doc()
    for path, value in onsets.items():
        _set(doc, path, value)
    if campaigns is not None:
        doc["faults"]["campaign"] = campaigns
    with pytest.raises(ConfigError, match=match):
        fleet.parse_campaign(doc, SMALL.parent)


def test_an_onset_beyond_the_healthy_flights_but_within_the_campaign_is_accepted():
    # onset 6 (the latest a record of 8 flights sees) after the healthy campaign's 4 flights
    doc = _set(_set(_doc(), "faults.onset_min_flight", 6), "faults.onset_max_flight", 20)
    cfg, _ = fleet.parse_campaign(doc, SMALL.parent)
    (fc,) = cfg.faults
    assert fc.spec.mode("demagnetization").onset_min == 6 and fc.max_flights == 8 > cfg.flights


def test_shipped_configs_are_valid():
    cfg, _ = fleet.load_campaign(PAPER)
    assert (cfg.aircraft, cfg.flights) == (10, 100)
    assert [fc.name for fc in cfg.faults] == ["crack", "demagnetization", "jet_pipe", "backlash"]
    for fc in cfg.faults:  # one mode per campaign, 3 faulty aircraft, one of them in the test split
        (mode,) = [m for m in fc.spec.modes if m.count]
        assert fc.modes == (mode.name,) and mode.count == 3 and set(mode.aircraft) & set(cfg.test_aircraft)
    back = cfg.faults[-1]
    assert back.window_every == 40 and back.check_every == 5 and back.dense_above_pct == 100.0
    assert all(fc.usage_every == 1 for fc in cfg.faults)  # every flight its own usage (docs/design.md)
    assert all(not fc.controls and 3 * cfg.chunk_of(fc) * cfg.scenario.windows.count >= 700 for fc in cfg.faults)
    assert cfg.solver == "heun" and cfg.dt_s == 1.0e-4
    assert cfg.scenario.flight.mean_duration_h == 5.0 and cfg.scenario.flight.duration_distribution == "fixed"
    assert cfg.flights * cfg.scenario.flight.mean_duration_h * cfg.aircraft == 5000.0
    assert cfg.scenario.windows.count == 8
    q, _ = fleet.load_campaign(QUICK)  # every mode, 3 faulty aircraft each, onset after a baseline
    assert [fc.name for fc in q.faults] == ["crack", "demagnetization", "jet_pipe", "backlash"]
    for fc in q.faults:
        (mode,) = [m for m in fc.spec.modes if m.count]
        assert fc.modes == (mode.name,) and mode.count == 3 and set(mode.aircraft) & set(q.test_aircraft)
        assert mode.onset_min >= 6 and fc.max_flights <= 40
    assert q.aircraft <= 8 and q.scenario.flight.mean_duration_h <= 0.5
    s, _ = fleet.load_campaign(SMALL)
    assert s.aircraft * s.flights <= 8
    assert len(s.faults) == 1 and s.faults[0].max_flights <= 8


# ----------------------------------------------------------------------------------------------
# Campaign


@pytest.mark.slow
def test_same_seed_gives_the_same_dataset(runs):
    a, b = runs["a"].dataset, runs["b"].dataset
    assert io.datasets_equal(a, b)
    assert a.dev.n_rows > 0 and np.all(np.isfinite(a.dev.X_s)) and np.all(np.isfinite(a.test.X_v))
    assert not runs["a"].results["failed_w"].any() and not runs["a"].results["failed_c"].any()


@pytest.mark.slow
def test_resume_equals_uninterrupted(runs):
    killed, resumed, a = runs["killed"], runs["resumed"], runs["a"]
    assert killed.dataset is None and int(killed.state.flight) == 2
    assert io.latest_step(runs["base"] / "c" / "checkpoints") == 4
    assert io.datasets_equal(resumed.dataset, a.dataset)
    for u, v in zip(jax.tree.leaves(resumed.state), jax.tree.leaves(a.state)):
        if jax.dtypes.issubdtype(u.dtype, jax.dtypes.prng_key):
            u, v = jax.random.key_data(u), jax.random.key_data(v)
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert io.datasets_equal(io.read_dataset(runs["base"] / "c" / "dataset.h5"), a.dataset)


@pytest.mark.slow
def test_dataset_round_trip_and_layout(runs, quick):
    cfg, _ = quick
    ds = runs["a"].dataset
    back = io.read_dataset(runs["base"] / "a" / "dataset.h5")
    assert io.datasets_equal(back, ds)
    k = cfg.scenario.windows.count
    n_rows = cfg.aircraft * cfg.flights * (k + 4) * 2
    assert ds.dev.n_rows + ds.test.n_rows == n_rows
    assert set(np.unique(ds.column("test", "A", "unit"))) == set(cfg.test_aircraft)
    assert np.all(ds.dev.T == 0.0) and np.all(ds.column("dev", "A", "hs") == 1.0)
    # true RUL: finite, right-censored (healthy), hours to the end of the last flight
    air = cfg.scenario.flight.mean_duration_h
    for split in ("dev", "test"):
        y, col = getattr(ds, split).Y[:, 0], lambda n: ds.column(split, "A", n)
        assert np.all(np.isfinite(y)) and np.all(col("censored") == 1.0) and np.all(col("health") == 0.0)
        np.testing.assert_array_equal(col("cycle"), col("flight") + 1)
        chk = col("source") == 0
        np.testing.assert_allclose(y[chk], (cfg.flights - col("flight")[chk]) * air, rtol=1e-6)
        win = ~chk  # a window is later in its flight: less RUL than the flight's checks
        assert np.all(y[win] < (cfg.flights - col("flight")[win]) * air) and np.all(y[win] > 0)
        assert np.all(col("Fc") == 1.0)  # 0.5 h flights: short
    assert ds.T_var == io.T_VARS + ("crack_pct", "demag_pct", "jet_offset_pct", "backlash_pct")
    assert ds.units["Y"] == ("h",) and ds.units["W"][0] == "m" and ds.units["X_s"][ds.X_s_var.index("gain_m_a")] == "m/A"
    assert ds.units["T"] == ("m", "-", "m", "m", "%", "%", "%", "%")
    import h5py

    with h5py.File(runs["base"] / "a" / "dataset.h5", "r") as f:  # units ride along as HDF5 attributes
        assert [u.decode() for u in f["A_dev"].attrs["units"]] == list(ds.units["A"])
        assert f["flights/air_time_h"].attrs["units"] == "h"
    assert back.units == ds.units
    assert ds.X_s_var[:2] == ("i_mean_a", "i_std_a") and "gain_m_a" in ds.X_s_var and "ffr_rms_n" in ds.X_v_var
    fl = ds.flights
    assert len(fl["unit"]) == cfg.aircraft * cfg.flights
    np.testing.assert_allclose(fl["acc_flight_hours"][fl["flight"] == cfg.flights - 1],
                               cfg.flights * cfg.scenario.flight.mean_duration_h, rtol=1e-5)
    assert np.all(fl["has_windows"] == 1) and np.all(fl["has_checks"] == 1) and np.all(fl["censored"] == 1)
    np.testing.assert_allclose(fl["rul_fh"], (cfg.flights - fl["flight"]) * air, rtol=1e-6)
    # check rows are on ground (phase 5), window rows airborne
    src = np.concatenate([ds.column(s, "A", "source") for s in ("dev", "test")])
    phase = np.concatenate([ds.column(s, "W", "phase") for s in ("dev", "test")])
    assert np.all(phase[src == 0] == 5) and np.all(np.isin(phase[src == 1], [1, 2, 3]))


@pytest.mark.slow
def test_active_actuator_alternates_between_flights(runs):
    ds = runs["a"].dataset
    col = {n: np.concatenate([ds.column(s, "A", n) for s in ("dev", "test")]) for n in ds.A_var}
    isol = np.concatenate([ds.column(s, "X_s", "isol_mean_a") for s in ("dev", "test")])
    win = col["source"] == 1
    expect = (col["actuator"] - 1) == (col["flight"] % 2)
    np.testing.assert_array_equal(col["active"][win] == 1, expect[win])
    # the active actuator's solenoid is energized (current ~ V/R), the standby one's is not
    act = col["active"] == 1
    assert np.min(isol[win & act]) > 0.5 and np.max(np.abs(isol[win & ~act])) < 0.05
    # over the campaign, each actuator is active in half of the flights
    flights = runs["a"].dataset.flights
    assert set(np.unique(flights["active"])) == {1, 2}
    # pre-flight checks: configurations 0, 1 actuator 1 active, 2, 3 actuator 2 active
    chk = col["source"] == 0
    np.testing.assert_array_equal(col["active"][chk] == 1, ((col["actuator"] - 1) == (col["window"] // 2))[chk])


@pytest.mark.slow
def test_seeded_fault_reaches_parameters_and_features(runs):
    healthy, faulty = runs["a"].dataset, runs["faulty"].dataset

    def rows(ds, unit, actuator):
        sel = []
        for s in ("dev", "test"):
            a = getattr(ds, s).A
            m = (a[:, ds.A_var.index("unit")] == unit) & (a[:, ds.A_var.index("actuator")] == actuator)
            sel.append((getattr(ds, s), m))
        return sel

    (split, m), = [(s, m) for s, m in rows(faulty, 1, 1) if m.any()]
    t = split.T[m]
    np.testing.assert_allclose(t[:, faulty.T_var.index("jet_offset_m")], 2.0e-6, rtol=1e-6)
    assert np.all(split.A[m][:, faulty.A_var.index("hs")] == 0.0)
    (hsplit, hm), = [(s, m) for s, m in rows(healthy, 1, 1) if m.any()]
    nb = faulty.X_s_var.index("nb_i_a")
    # the jet-pipe offset shifts the null bias of the faulty actuator, not of the other one
    assert np.mean(np.abs(split.X_s[m][:, nb] - hsplit.X_s[hm][:, nb])) > 1e-5
    # the other aircraft (its own pair, its own flights) is untouched
    for act in (1, 2):
        (s2, m2), = [(s, m) for s, m in rows(faulty, 2, act) if m.any()]
        (h2, hm2), = [(s, m) for s, m in rows(healthy, 2, act) if m.any()]
        np.testing.assert_array_equal(s2.X_s[m2], h2.X_s[hm2])


@pytest.mark.slow
def test_cli_writes_dataset_and_checkpoints_and_resumes(runs, tmp_path, capsys, monkeypatch):
    from ehsa_jax.cli import main

    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # the CLI sets the device count there

    out = tmp_path / "cli"
    common = ["--out", str(out), "--no-progress", "--no-compile-cache"]
    assert main(["fleet", "--config", str(SMALL), *common]) == 0
    text = capsys.readouterr().out
    assert str(out / "dataset.h5") in text and str(out / "checkpoints") in text
    assert io.datasets_equal(io.read_dataset(out / "dataset.h5"), runs["a"].dataset)
    # the quick fault campaign (accelerated demagnetization of aircraft 1; aircraft 2 its control)
    demag = io.read_dataset(out / "faults" / "demag" / "dataset.h5")
    assert demag.attrs["failed_aircraft"] == "1" and demag.attrs["faulty_aircraft"] == "1"
    assert demag.attrs["flights"] < 8  # failed before the cap
    y = np.concatenate([demag.dev.Y, demag.test.Y])
    assert np.all(np.isfinite(y)) and np.all(y > 0)
    # the control flies the healthy campaign's flights exactly
    healthy = runs["a"].dataset
    n = min(demag.attrs["flights"], healthy.attrs["flights"])
    ctrl_f, ctrl_h = (ds.test.A[:, ds.A_var.index("flight")] < n for ds in (demag, healthy))
    np.testing.assert_array_equal(demag.test.X_s[ctrl_f], healthy.test.X_s[ctrl_h])
    assert main(["fleet", "--config", str(SMALL), "--resume", *common]) == 0
    assert main(["fleet", "--config", str(tmp_path / "missing.toml"), *common]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("which", ["healthy", "faulty_only"])
def test_sharded_campaign_equals_unsharded(runs, sharded_run, faulty_only, which):
    proc, out = sharded_run
    log, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, log[-3000:]
    if which == "healthy":
        sharded, single = io.read_dataset(out), runs["a"].dataset
    else:  # the aircraft replicated, the record batches sharded
        sharded, single = io.read_dataset(out.with_name("faulty.h5")), faulty_only["full"].dataset
    # Bookkeeping blocks are exact. Float blocks: XLA compiles the half-size per-device batch with
    # different vectorisation, so float32 results differ in the last bits, and the quantised closed
    # loop (ADC/DAC levels) amplifies a last-bit difference into an occasional one-LSB difference
    # (the simulator alone, sharded vs not, differs likewise); features must agree to 5e-3 of their
    # column's scale, or, for a column whose values sit near zero (the virtual jet-pipe mean, ~0.1 µm,
    # where one current LSB moves it by ~0.02 µm), to 5e-2 of its spread across the fleet.
    worst = {}
    for split in ("dev", "test"):
        for blk in io.BLOCKS:
            x, y = getattr(getattr(sharded, split), blk), getattr(getattr(single, split), blk)
            assert x.shape == y.shape
            if y.size == 0:  # the faulty aircraft alone: no test-split rows
                continue
            if blk in ("A", "T", "Y"):
                np.testing.assert_array_equal(x, y, err_msg=f"{blk}_{split}")
            else:
                scale = np.maximum(np.max(np.abs(y), axis=0, keepdims=True), 1e-30)
                spread = np.maximum(np.std(y, axis=0, keepdims=True), 1e-30)
                rel = np.minimum(np.abs(x - y) / scale, 0.1 * np.abs(x - y) / spread)  # 5e-2 of spread ≡ 5e-3
                worst[f"{blk}_{split}"] = float(np.max(rel))
    assert max(worst.values()) < 5e-3, worst
    for k in single.flights:
        np.testing.assert_allclose(sharded.flights[k], single.flights[k], rtol=1e-6, err_msg=k)


# ----------------------------------------------------------------------------------------------
# Features


def _fake_records(key, n, dtype):
    ks = jax.random.split(key, 4)
    i = jax.random.normal(ks[0], (n, 2), dtype) * 1e-3
    xv = 0.1 * i + 1e-5 * jax.random.normal(ks[1], (n, 2), dtype)
    y = jnp.cumsum(1e-4 * jax.random.normal(ks[2], (n, 2), dtype), axis=0)
    other = jax.random.normal(ks[3], (n, 2), dtype)
    sig = dict(coil_current=jnp.stack([i, jnp.zeros_like(i)], -1), spool_lvt=xv, dp=other * 1e5, lvdt=y,
               solenoid_current=other, mode_lvt=other, x_cmd=y[:, 0] + 1e-4 * other[:, 0])
    vir = dict(x_jet=other, f_friction=other, f_hyd=other, p1=other, p2=other, v_rel=other, x_spool=xv)
    return dict(signals=sig, virtual=vir, i_cmd=i), i, xv, y


def test_moments_merge_equal_one_pass(getkey):
    dtype = jnp.float64
    n = 300
    rec, i, xv, y = _fake_records(getkey(), n, dtype)
    init, update, finish = F.moments_accumulator(((0, n),), dtype)
    run = jax.jit(lambda recs, init: finish(jax.lax.scan(lambda a, r: (update(a, r), None), init, recs)[0]))
    whole = run(rec, init)
    i1, u1, f1 = F.moments_accumulator(((0, 120),), dtype)
    i2, u2, f2 = F.moments_accumulator(((0, n - 120),), dtype)
    first = f1(jax.lax.scan(lambda a, r: (u1(a, r), None), i1, jax.tree.map(lambda a: a[:120], rec))[0])
    second = f2(jax.lax.scan(lambda a, r: (u2(a, r), None), i2, jax.tree.map(lambda a: a[120:], rec))[0])
    merged = F.merge(first, second, contiguous=True)
    for name in ("n", "mean", "m2", "cxy", "travel", "y_first", "y_last"):
        np.testing.assert_allclose(getattr(merged, name), getattr(whole, name), rtol=1e-9, atol=1e-15, err_msg=name)
    meas, _ = F.derive(whole)
    np.testing.assert_allclose(meas["i_mean_a"][0], jnp.mean(i, 0), rtol=1e-10)
    np.testing.assert_allclose(meas["i_std_a"][0], jnp.std(i, 0), rtol=1e-10)
    di, dx = i - i.mean(0, keepdims=True), xv - xv.mean(0, keepdims=True)
    slope = jnp.sum(di * dx, 0) / jnp.sum(di**2, 0)
    np.testing.assert_allclose(meas["gain_m_a"][0], slope, rtol=1e-10)
    np.testing.assert_allclose(meas["travel_m"][0], jnp.sum(jnp.abs(jnp.diff(y, axis=0)), 0), rtol=1e-10)
    # the LVDT difference is own minus other (antisymmetric), its magnitude and the tracking error
    yd = y[:, 0] - y[:, 1]
    np.testing.assert_allclose(meas["yd_mean_m"][0], jnp.stack([yd.mean(), -yd.mean()]), rtol=1e-10)
    np.testing.assert_allclose(meas["yd_abs_m"][0], jnp.full((2,), jnp.mean(jnp.abs(yd))), rtol=1e-10)
    np.testing.assert_allclose(meas["yd_std_m"][0], jnp.full((2,), jnp.std(yd)), rtol=1e-10)
    err = rec["signals"]["x_cmd"][:, None] - y
    np.testing.assert_allclose(meas["err_rms_m"][0], jnp.sqrt(jnp.mean(err**2, 0)), rtol=1e-10)
    np.testing.assert_allclose(meas["err_mean_m"][0], jnp.mean(err, 0), rtol=1e-10)
    # a warm-up outside the segment is skipped; a masked piece contributes nothing
    i3, u3, f3 = F.moments_accumulator(((50, n),), dtype)
    late = f3(jax.lax.scan(lambda a, r: (u3(a, r), None), i3, rec)[0])
    np.testing.assert_allclose(F.derive(late)[0]["i_mean_a"][0], jnp.mean(i[50:], 0), rtol=1e-10)
    empty = F.masked(second, jnp.asarray(False))
    same = F.merge(first, empty, contiguous=True)
    np.testing.assert_array_equal(same.mean, first.mean)
    np.testing.assert_array_equal(same.travel, first.travel)


def test_moments_of_overlapping_segments_equal_each_segment_alone(getkey):
    # The segments of a pre-flight check overlap (the whole record and its parts) and leave gaps
    # and a warm-up; each segment's moments must equal a two-pass computation over its own ticks.
    dtype = jnp.float64
    n = 400
    rec, i, xv, y = _fake_records(getkey(), n, dtype)
    segments = ((20, 380), (20, 60), (350, 380), (250, 350), (60, 200), (200, 250), (390, 395), (100, 100))
    init, update, finish = F.moments_accumulator(segments, dtype)
    m = jax.jit(lambda recs: finish(jax.lax.scan(lambda a, r: (update(a, r), None), init, recs)[0]))(rec)
    assert m.n.shape == (len(segments),) and int(m.tick) == n
    x = np.asarray(jax.vmap(F.channels)(rec))  # (T, C, 2)
    for s, (a, b) in enumerate(segments):
        seg = x[a:b]
        np.testing.assert_array_equal(m.n[s], b - a)
        if b == a:  # an empty segment stays empty
            np.testing.assert_array_equal(m.mean[s], 0.0)
            continue
        np.testing.assert_allclose(m.mean[s], seg.mean(0), rtol=1e-10, atol=1e-14, err_msg=f"mean {s}")
        np.testing.assert_allclose(m.m2[s], ((seg - seg.mean(0)) ** 2).sum(0), rtol=1e-9, atol=1e-14, err_msg=f"m2 {s}")
        ci, cx = F.CHANNELS.index("i"), F.CHANNELS.index("xv")
        cxy = ((seg[:, ci] - seg[:, ci].mean(0)) * (seg[:, cx] - seg[:, cx].mean(0))).sum(0)
        np.testing.assert_allclose(m.cxy[s], cxy, rtol=1e-9, atol=1e-18, err_msg=f"cxy {s}")
        ys = np.asarray(y)[a:b]
        np.testing.assert_allclose(m.travel[s], np.abs(np.diff(ys, axis=0)).sum(0), rtol=1e-10, atol=1e-15)
        np.testing.assert_array_equal(m.y_first[s], ys[0])
        np.testing.assert_array_equal(m.y_last[s], ys[-1])


@pytest.mark.slow
def test_full_flight_mode_streams_contiguous_chunks(quick):
    from ehsa_jax import scenario as S
    from ehsa_jax.fleet.full_flight import full_flight_moments, pool_phases

    cfg, nominal = quick
    s = cfg.scenario
    params = fleet.sample_fleet(jax.random.key(0), nominal, cfg.spreads, 2)
    flights = jax.vmap(lambda k: S.sample_flight(k, s, cfg.jnp_dtype))(jax.random.split(jax.random.key(1), 2))
    out = full_flight_moments(params, flights, jax.random.split(jax.random.key(2), 2), 1, s, chunk_s=1.0, max_chunks=3)
    assert out["moments"].n.shape == (2, 3, 1) and np.all(out["phase"] == 1) and np.all(out["valid"])
    pooled = pool_phases(out["moments"], out["phase"], out["valid"])
    np.testing.assert_array_equal(pooled[0].n, 3000.0)
    meas, _ = F.derive(jax.tree.map(jnp.asarray, pooled[0]))
    isol = np.asarray(meas["isol_mean_a"])[:, 0]
    assert np.all(isol[:, 1] > 0.5) and np.all(np.abs(isol[:, 0]) < 0.05)  # flight 1: actuator 2 active
    # pooled travel includes the seams between chunks
    seams = np.abs(out["moments"].y_first[:, 1:, 0] - out["moments"].y_last[:, :-1, 0]).sum(1)
    np.testing.assert_allclose(pooled[0].travel[:, 0], out["moments"].travel[:, :, 0].sum(1) + seams, rtol=1e-5)


# ----------------------------------------------------------------------------------------------
# Run-to-failure campaigns (the linear wear law: 0.5 h flights, aircraft 1 fails at the end of
# flight 3 (2.0e-5 m >= 1.6e-5 m), aircraft 2 at the end of flight 5; the first chunk is sparse)


@pytest.fixture(scope="module")
def wear(quick, tmp_path_factory):
    cfg, nominal = quick
    cfg = dataclasses.replace(cfg, faults=(WEAR,))
    base = tmp_path_factory.mktemp("wear")
    kw = dict(progress=False, campaign="wear", laws=WEAR_LAWS, models=wear_models(cfg.jnp_dtype))
    full = fleet.run_campaign(cfg, nominal, base / "full", **kw)
    killed = fleet.run_campaign(cfg, nominal, base / "resumed", stop_after=2, **kw)
    resumed = fleet.run_campaign(cfg, nominal, base / "resumed", resume=True, **kw)
    again = fleet.run_campaign(cfg, nominal, base / "resumed", resume=True, **kw)  # after the end: nothing to fly
    return dict(cfg=cfg, full=full, killed=killed, resumed=resumed, again=again, base=base)


def _all(ds, block, name):
    return np.concatenate([ds.column(s, block, name) for s in ("dev", "test")])


def _block(ds, block):
    return np.concatenate([getattr(getattr(ds, s), block) for s in ("dev", "test")])


@pytest.mark.slow
def test_failed_aircraft_stop_contributing_and_flight_counts_vary(wear):
    res, cfg = wear["full"], wear["cfg"]
    r, ds = res.results, res.dataset
    # 3 chunks: the campaign ends when the last faulty aircraft has failed (6 < max_flights = 8)
    np.testing.assert_array_equal(r["flight"], np.arange(6))
    np.testing.assert_array_equal(r["active"], [[1, 1, 1, 1, 0, 0], [1, 1, 1, 1, 1, 1]])
    np.testing.assert_array_equal(r["fails"][0, :, 0], [0, 0, 0, 1, 0, 0])  # aircraft 1, actuator 1
    np.testing.assert_array_equal(r["fails"][1, :, 1], [0, 0, 0, 0, 0, 1])
    assert not r["fails"][0, :, 1].any() and not r["fails"][1, :, 0].any()
    assert not np.asarray(res.state.active).any()
    # a failed aircraft's faults and usage are frozen after its failure flight
    hours = cfg.scenario.flight.mean_duration_h
    np.testing.assert_allclose(np.asarray(res.state.usage.flight_hours), [4 * hours, 6 * hours], rtol=1e-6)
    np.testing.assert_allclose(float(res.state.faults.backlash_m[0, 0]), 4 * hours * 1.0e-5, rtol=1e-5)
    # rows: aircraft 1 flights 0..3, aircraft 2 flights 0..5 (checks on every flight)
    unit, flight, src = _all(ds, "A", "unit"), _all(ds, "A", "flight"), _all(ds, "A", "source")
    assert set(flight[unit == 1]) == {0, 1, 2, 3} and set(flight[unit == 2]) == set(range(6))
    assert np.sum((unit == 1) & (src == 0)) == 4 * 4 * 2
    fl = ds.flights
    assert len(fl["unit"]) == 10 and ds.attrs["failed_aircraft"] == "1,2" and ds.attrs["faulty_aircraft"] == "1,2"
    # fault sizes in T: grown after each flight, in % of critical beside them
    m = (unit == 1) & (_all(ds, "A", "actuator") == 1)
    np.testing.assert_allclose(_all(ds, "T", "backlash_m")[m], flight[m] * hours * 1.0e-5, rtol=1e-5)
    np.testing.assert_allclose(_all(ds, "T", "backlash_pct")[m], 100 * flight[m] * hours * 1.0e-5 / WEAR_CRIT, rtol=1e-5)
    np.testing.assert_array_equal(_all(ds, "A", "health")[m], np.minimum(flight[m], 1))
    assert np.all(_all(ds, "T", "backlash_m")[(unit == 1) & (_all(ds, "A", "actuator") == 2)] == 0.0)


@pytest.mark.slow
def test_true_rul_finite_censored_and_cycle_based(wear):
    ds = wear["full"].dataset
    hours = wear["cfg"].scenario.flight.mean_duration_h
    y, unit, act, flight = _all(ds, "Y", "rul_fh"), _all(ds, "A", "unit"), _all(ds, "A", "actuator"), _all(ds, "A", "flight")
    src, cens = _all(ds, "A", "source"), _all(ds, "A", "censored")
    assert np.all(np.isfinite(y)) and np.all(y > 0)
    chk = src == 0
    fail_h = np.where(unit == 1, 4 * hours, 6 * hours)  # flight hours at the failure of each aircraft
    np.testing.assert_allclose(y[chk], fail_h[chk] - flight[chk] * hours, rtol=1e-6)
    # the actuator that failed is observed to failure; its partner is censored at the failure
    np.testing.assert_array_equal(cens, np.where(unit == 1, act != 1, act != 2))
    np.testing.assert_array_equal(_all(ds, "A", "cycle"), flight + 1)
    assert np.all(_all(ds, "A", "Fc") == 1)
    # the RUL of the flight table is that of the flight's start
    fl = ds.flights
    np.testing.assert_allclose(fl["rul_fh"], np.where(fl["unit"] == 1, 4, 6) * hours - fl["flight"] * hours, rtol=1e-6)
    np.testing.assert_array_equal(fl["failed_1"] + fl["failed_2"], ((fl["unit"] == 1) & (fl["flight"] == 3))
                                  | ((fl["unit"] == 2) & (fl["flight"] == 5)))


@pytest.mark.slow
def test_reduced_schedule_windows_every_nth_flight_until_the_fault_grows(wear):
    res = wear["full"]
    ds, t = res.dataset, res.timings
    # chunk 0 sparse (faults at 0 % < 50 %): windows on flight 0 only; chunks 1, 2 dense (62.5 %, 75 %)
    assert (t["sparse_chunks"], t["dense_chunks"]) == (1, 2)
    np.testing.assert_array_equal(res.results["has_w"][0], [1, 0, 1, 1, 1, 1])
    assert np.all(res.results["has_c"])
    fl = ds.flights
    np.testing.assert_array_equal(fl["has_windows"], (fl["flight"] != 1).astype(int))
    win = _all(ds, "A", "source") == 1
    assert 1 not in _all(ds, "A", "flight")[win] and 1 in _all(ds, "A", "flight")[~win]
    assert np.all(res.results["moments_w"].n[:, 1] == 0) and np.all(res.results["moments_w"].n[:, 0] > 0)
    # the dense chunks' windows are those of a full-schedule run (same flights, same keys)
    assert ds.attrs["window_every"] == 2 and ds.attrs["dense_above_pct"] == 50.0


@pytest.mark.slow
def test_fault_campaign_resume_is_bit_identical(wear):
    full, killed, resumed, again = wear["full"], wear["killed"], wear["resumed"], wear["again"]
    assert killed.dataset is None and int(killed.state.flight) == 2
    assert resumed.timings["resumed_from"] == 2 and again.timings["resumed_from"] == 6
    assert again.timings["chunk_wall_s"] == []
    for res in (resumed, again):
        assert io.datasets_equal(res.dataset, full.dataset)
        for u, v in zip(jax.tree.leaves(res.state), jax.tree.leaves(full.state)):
            if jax.dtypes.issubdtype(u.dtype, jax.dtypes.prng_key):
                u, v = jax.random.key_data(u), jax.random.key_data(v)
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert io.datasets_equal(io.read_dataset(wear["base"] / "resumed" / "faults" / "wear" / "dataset.h5"), full.dataset)


# ----------------------------------------------------------------------------------------------
# The chunk is an execution setting (ehsa_jax.fleet.chunk, ehsa_jax.fleet.schedule)


def _small_in_chunks(chunk: int):
    """tests/data/small_campaign.toml with ``campaign.chunk = chunk`` (checkpoints every chunk), as a
    user would edit the file to run longer chunks (a GPU's)."""
    doc = _doc()
    doc["campaign"].update(chunk=chunk, checkpoint_every=chunk)
    return fleet.parse_campaign(doc, SMALL.parent)


def _same_but_config_text(a, b) -> bool:
    """``io.datasets_equal`` of two datasets but for their ``config`` attribute (the configuration's
    text, which records the chunk), which must differ in the chunk and checkpoint interval alone."""
    ca, cb = (json.loads(d.attrs["config"]) for d in (a, b))
    for c in (ca, cb):
        for k in ("chunk", "checkpoint_every"):
            c["campaign"].pop(k)
    assert ca == cb
    return io.datasets_equal(a, dataclasses.replace(b, attrs=dict(b.attrs, config=a.attrs["config"])))


@pytest.mark.slow
def test_chunks_of_4_give_the_datasets_of_chunks_of_2(runs, quick, tmp_path):
    """The whole small campaign (healthy and demagnetization) in chunks of 4 flights, one device:
    the GPU configuration's code path (docs/design.md, "On a GPU": each campaign in fewer, larger
    chunks). Bit-identical datasets (`io.datasets_equal`, the configuration text aside): a flight's
    numbers do not depend on where the chunk boundaries fall, and on this CPU the record batches of
    8 and 16 windows round alike. The fault campaign ends at flight 4 in either chunk (its faulty
    aircraft fails after flight 3). The folder of chunks of 4 then resumes in chunks of 2."""
    cfg, nominal = quick
    cfg4, _ = _small_in_chunks(4)
    demag2 = fleet.run_campaign(cfg, nominal, None, progress=False, campaign="demag")
    four = fleet.run_campaign(cfg4, nominal, tmp_path / "four", progress=False)
    assert four.timings["chunk"] == 4 and len(four.timings["chunk_wall_s"]) == 1  # the healthy campaign: one chunk
    assert _same_but_config_text(runs["a"].dataset, four.dataset)
    assert _same_but_config_text(demag2.dataset, four.faults["demag"].dataset)
    assert four.faults["demag"].timings["flights_flown"] == demag2.timings["flights_flown"] == 4
    again = fleet.run_campaign(cfg, nominal, tmp_path / "four", progress=False, resume=True)  # complete: read back
    assert again.timings["resumed_from"] == 4 and again.timings["chunk_wall_s"] == []
    assert io.datasets_equal(again.dataset, runs["a"].dataset)


WEAR_DENSE = dataclasses.replace(WEAR, name="wear_dense", window_every=1, dense_above_pct=0.0)  # no reduced schedule


@pytest.mark.slow
def test_a_fault_campaign_resumed_in_longer_chunks_ends_at_their_boundary(quick, wear, tmp_path):
    """The wear law without a reduced schedule (failures after flights 3 and 5): flown in chunks of 2
    to flight 4, then resumed in chunks of 4, it is the campaign flown in chunks of 4 bit for bit;
    in chunks of 2 the campaign ends at flight 6 instead of 8, and since both aircraft have failed
    by then its rows are the same, only its flight count differs. A reduced schedule keeps its chunk:
    the wear campaign (windows every 2nd flight until 50 %) refuses chunks of 4 from flight 4, and
    reads back its complete folder in any chunk."""
    cfg, nominal = quick
    kw = dict(progress=False, laws=WEAR_LAWS, models=wear_models(cfg.jnp_dtype))
    c2 = dataclasses.replace(cfg, faults=(WEAR_DENSE,))
    c4 = dataclasses.replace(c2, chunk=4, checkpoint_every=4)
    two = fleet.run_campaign(c2, nominal, None, campaign="wear_dense", **kw)
    fleet.run_campaign(c2, nominal, tmp_path / "mixed", campaign="wear_dense", stop_after=4, **kw)
    mixed = fleet.run_campaign(c4, nominal, tmp_path / "mixed", campaign="wear_dense", resume=True, **kw)
    four = fleet.run_campaign(c4, nominal, None, campaign="wear_dense", **kw)
    assert mixed.timings["resumed_from"] == 4 and mixed.timings["chunk_wall_s"] and mixed.timings["chunk"] == 4
    assert io.datasets_equal(mixed.dataset, four.dataset)
    assert (two.timings["flights_flown"], four.timings["flights_flown"]) == (6, 8)
    assert two.dataset.attrs["flights"] == 6 and four.dataset.attrs["flights"] == 8
    assert io.datasets_equal(two.dataset, dataclasses.replace(four.dataset, attrs=dict(four.dataset.attrs, flights=6)))
    # the reduced schedule: dense and sparse chunks fall on the boundaries of chunks of 2
    w2, w4 = wear["cfg"], dataclasses.replace(wear["cfg"], chunk=4, checkpoint_every=4)
    fleet.run_campaign(w2, nominal, tmp_path / "reduced", campaign="wear", stop_after=4, **kw)
    with pytest.raises(ConfigError, match=r"campaign.chunk = 4: this campaign was flown in chunks of 2 under a reduced "
                                          r"schedule"):
        fleet.run_campaign(w4, nominal, tmp_path / "reduced", campaign="wear", resume=True, **kw)
    done = fleet.run_campaign(w4, nominal, wear["base"] / "resumed", campaign="wear", resume=True, **kw)
    assert done.timings["resumed_from"] == 6 and done.timings["chunk_wall_s"] == []
    assert io.datasets_equal(done.dataset, wear["full"].dataset)


@pytest.mark.slow
def test_sparse_chunk_generates_only_the_flown_records_and_they_equal_the_full_ones(quick):
    cfg, nominal = quick  # chunk of 2 flights: windows flown on flight 0 only, checks on flight 1 only
    fl, st = CMP.initial(cfg, nominal)
    _, full = CMP.chunk_function(cfg, CMP.HEALTHY_LAWS)(fl, None, st)
    _, sparse = CMP.chunk_function(cfg, CMP.HEALTHY_LAWS, window_slots=(0,), check_slots=(1,))(fl, None, st)
    np.testing.assert_array_equal(np.asarray(sparse["has_w"]), [[True, False]] * 2)
    np.testing.assert_array_equal(np.asarray(sparse["has_c"]), [[False, True]] * 2)
    # the flown records' inputs come from the same scan as the full schedule's, restricted to the
    # records: a check needs no usage track, so a check and its features are the full schedule's to
    # the last bit
    for name, flown, skipped in (("W_w", 0, 1), ("W_c", 1, 0)):
        np.testing.assert_array_equal(np.asarray(sparse[name][:, flown]), np.asarray(full[name][:, flown]))
        assert np.all(np.asarray(sparse[name][:, skipped]) == 0.0)
    pick = lambda m, flown: jax.tree.map(lambda a: a[:, flown], m)  # noqa: E731
    for a, b in zip(F.derive(pick(sparse["moments_c"], 1)), F.derive(pick(full["moments_c"], 1))):
        for key in b:
            np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=f"moments_c {key}")
    # a window shares its flight's track with the usage measures, which the full schedule computes
    # in the same scan and the sparse one prunes; the other fusion moves the last bit of the fluid
    # temperature along the track (1 ulp in about an eighth of the samples), and the quantised loop
    # turns that into an occasional one-LSB difference (test_sharded_campaign_equals_unsharded:
    # < 5e-3 of the column scale over a campaign's records); here a column holds one flight's
    # records, so its scale is smaller: 1e-2
    for a, b in zip(F.derive(pick(sparse["moments_w"], 0)), F.derive(pick(full["moments_w"], 0))):
        for key in b:
            x, y = np.asarray(a[key]), np.asarray(b[key])
            assert np.max(np.abs(x - y)) <= 1e-2 * max(float(np.max(np.abs(y))), 1e-30), ("moments_w", key)
    # the usage/fault phase does not depend on the records flown (to round-off: another compilation)
    for a, b in zip(jax.tree.leaves((sparse["usage"], sparse["summary"])), jax.tree.leaves((full["usage"], full["summary"]))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)


@pytest.mark.slow
def test_usage_every_repeats_two_usage_tracks_per_block_and_keeps_each_flights_own_check(quick):
    cfg, nominal = quick
    cfg = dataclasses.replace(cfg, chunk=4)
    fc = dataclasses.replace(cfg.faults[0], usage_every=4, window_every=4)
    slots = fc.usage_slots(4)
    assert slots == ((0, 1), (0, 1, 0, 1))
    fl, st = CMP.initial(cfg, nominal)
    _, full = CMP.chunk_function(cfg, CMP.HEALTHY_LAWS, window_slots=(0,), check_slots=(2,))(fl, None, st)
    _, red = CMP.chunk_function(cfg, CMP.HEALTHY_LAWS, window_slots=(0,), check_slots=(2,), usage_slots=slots)(fl, None, st)
    np.testing.assert_array_equal(np.asarray(red["usage_flight"]), [[0, 1, 0, 1]] * cfg.aircraft)
    np.testing.assert_array_equal(np.asarray(full["usage_flight"]), [[0, 1, 2, 3]] * cfg.aircraft)

    def increments(out):  # each flight's usage increment, from the accumulated usage after each flight
        acc = [np.asarray(a, np.float64) for a in jax.tree.leaves(out["usage"])]
        return [np.diff(a, axis=1, prepend=np.zeros_like(a[:, :1])) for a in acc]

    inc_r, inc_f = increments(red), increments(full)
    for r, f in zip(inc_r, inc_f):
        scale = max(float(np.max(np.abs(f))), 1e-30)
        # flights 0 and 1 fly their own tracks (those of the full schedule); 2 and 3 repeat them
        np.testing.assert_allclose(r[:, :2], f[:, :2], rtol=1e-5, atol=1e-6 * scale)
        np.testing.assert_allclose(r[:, 2:], r[:, :2], rtol=1e-5, atol=1e-6 * scale)
    # the repeated increments are not the flights' own (the tracks differ between flights)
    assert any(not np.allclose(r[:, 2:], f[:, 2:], rtol=1e-3) for r, f in zip(inc_r, inc_f))
    for a, b in zip(jax.tree.leaves(red["summary"]), jax.tree.leaves(full["summary"])):
        np.testing.assert_array_equal(np.asarray(a)[:, 2:], np.asarray(a)[:, :2])
        np.testing.assert_allclose(np.asarray(a)[:, :2], np.asarray(b)[:, :2], rtol=1e-6)
    # a check is the flight's own whatever usage it takes: its start time, conditions and features
    np.testing.assert_array_equal(np.asarray(red["t_c"]), np.asarray(full["t_c"]))
    np.testing.assert_allclose(np.asarray(red["W_c"][:, 2]), np.asarray(full["W_c"][:, 2]), rtol=1e-6)
    for a, b in zip(F.derive(jax.tree.map(lambda m: m[:, 2], red["moments_c"])),
                    F.derive(jax.tree.map(lambda m: m[:, 2], full["moments_c"]))):
        for key in b:
            x, y = np.asarray(a[key]), np.asarray(b[key])
            assert np.max(np.abs(x - y)) <= 1e-2 * max(float(np.max(np.abs(y))), 1e-30), key


def test_checkpoints_without_usage_flight_restore_with_each_flight_its_own(tmp_path):
    # results as checkpointed before they held usage_flight (2 aircraft, 4 flights)
    flight = np.arange(4, dtype=np.int32)
    old = dict(state=np.ones(3, np.float32), results=dict(flight=flight, active=np.ones((2, 4), bool)))
    io.save_checkpoint(tmp_path, 4, old)

    def like_at(step):
        return dict(state=np.zeros(3, np.float32),
                    results=dict(flight=np.zeros(step, np.int32), active=np.zeros((2, step), bool),
                                 usage_flight=np.zeros((2, step), np.int32)))

    with pytest.raises(io.CheckpointError):
        io.restore_latest_intact(tmp_path, like_at)
    done, got, skipped = CMP._restore_without_usage_flight(tmp_path, like_at, None)
    assert done == 4 and skipped == []
    np.testing.assert_array_equal(got["results"]["usage_flight"], [flight, flight])
    np.testing.assert_array_equal(got["state"], old["state"])


def test_fault_models_from_the_seed(quick):
    cfg, _ = quick
    laws = fleet.fault_laws()
    fc = cfg.faults[0]
    m1, m2 = CMP.fault_models(cfg, fc, laws), CMP.fault_models(cfg, fc, laws)
    assert all(np.array_equal(u, v) for u, v in zip(jax.tree.leaves(m1), jax.tree.leaves(m2)))
    other = CMP.fault_models(dataclasses.replace(cfg, seed=cfg.seed + 1), fc, laws)
    assert not all(np.array_equal(u, v) for u, v in zip(jax.tree.leaves(m1), jax.tree.leaves(other)))
    np.testing.assert_array_equal(np.asarray(m1.present).any(axis=(1, 2)), [True, False])  # aircraft 1 only


def test_fault_campaigns_give_carriers_their_own_critical_size_and_record_it(quick):
    import json

    from ehsa_jax.faults import demagnetization as DM

    cfg, nominal = quick
    laws = fleet.fault_laws()
    fc_const = cfg.faults[0]
    assert fc_const.modes == ("demagnetization",) and fc_const.spec.mode("demagnetization").critical_source == "constant"
    modes = tuple(dataclasses.replace(x, critical_source="unit") if x.name == "demagnetization" else x
                  for x in fc_const.spec.modes)
    fc = dataclasses.replace(fc_const, spec=dataclasses.replace(fc_const.spec, modes=modes))
    cfg_const, cfg = cfg, dataclasses.replace(cfg, faults=(fc,) + cfg.faults[1:])
    m = CMP.fault_models(cfg, fc, laws, nominal)
    plain = CMP.fault_models(cfg_const, fc_const, laws, nominal)
    assert all(np.array_equal(u, v) for u, v in zip(jax.tree.leaves(plain), jax.tree.leaves(CMP.fault_models(cfg, fc, laws))))
    fleet_p = CMP.initial(cfg, nominal)[0]
    crit, present = np.asarray(m.demagnetization.critical), np.asarray(m.demagnetization.present)
    assert present.any()
    for a, j in zip(*np.nonzero(present)):
        own = DM.loss_of_control_demag(P.astype(jax.tree.map(lambda x: x[a], fleet_p), jnp.float64), actuator=int(j))
        assert crit[a, j] == pytest.approx(own, rel=1e-6)
        assert crit[a, j] != pytest.approx(float(plain.demagnetization.critical[a, j]), rel=1e-3)
    ident = json.loads(CMP._identity(cfg, fc, nominal, m))["campaign"]
    assert ident["unit_critical"] == {"demagnetization": [f"{float(v):.4g}" for v in crit[present]]}
    assert CMP._identity(cfg, fc, nominal, plain) != CMP._identity(cfg, fc, nominal, m)
    # with the configured constant for every unit the identity is the one of before
    assert "unit_critical" not in json.loads(CMP._identity(cfg_const, fc_const, nominal, plain))["campaign"]


def _usage_phase_failures(cfg, nominal, fc, n_flights):
    """The flight after which each aircraft of fault campaign ``fc`` fails (-1: not within
    ``n_flights``), from the usage/fault phase alone (`fleet.usage_function`, that of
    `fleet.run_chunk`; no record is simulated), and the aircraft that carry a fault."""
    laws = fleet.fault_laws()
    models = CMP.fault_models(cfg, fc, laws, nominal)
    _, st0 = CMP.initial(cfg, nominal)
    _, out = fleet.usage_function(cfg, laws, n_flights)(models, st0)
    failed = np.asarray(out["fails"]).any(axis=2).T  # (flights, A): the aircraft failed at the end of it
    first = np.where(failed.any(axis=0), np.argmax(failed, axis=0), -1)
    return first, np.asarray(models.present).reshape(cfg.aircraft, -1).any(axis=1)


@pytest.mark.slow
def test_quick_config_fault_campaigns_fail_after_a_baseline_within_their_cap():
    """configs/quick.toml's accelerated laws: every faulty aircraft of every mode fails after its
    healthy baseline (onset at flights 6-8) and within the campaign's cap; the healthy ones never."""
    cfg, nominal = fleet.load_campaign(QUICK)
    for fc in cfg.faults:
        first, faulty = _usage_phase_failures(cfg, nominal, fc, fc.max_flights)
        assert faulty.sum() == 3, fc.name
        assert np.all(first[~faulty] == -1), (fc.name, first)
        assert np.all((first[faulty] >= 10) & (first[faulty] < fc.max_flights)), (fc.name, first)


def _faulty_only(cfg, onset=2, chunk=4):
    """The small campaign's demagnetization campaign with its onset at flight ``onset``, flying the
    faulty aircraft alone (controls = false) in chunks of ``chunk`` flights."""
    fc = cfg.faults[0]
    modes = tuple(dataclasses.replace(m, onset_min=onset, onset_max=onset) for m in fc.spec.modes)
    fc = dataclasses.replace(fc, spec=dataclasses.replace(fc.spec, modes=modes), controls=False, chunk=chunk)
    return dataclasses.replace(cfg, faults=(fc,))


@pytest.fixture(scope="module")
def faulty_only(quick, tmp_path_factory):
    cfg, nominal = quick
    cfg = _faulty_only(cfg)
    base = tmp_path_factory.mktemp("faulty_only")
    kw = dict(progress=False, campaign="demag")
    full = fleet.run_campaign(cfg, nominal, base / "full", **kw)
    killed = fleet.run_campaign(cfg, nominal, base / "resumed", stop_after=4, **kw)
    resumed = fleet.run_campaign(cfg, nominal, base / "resumed", resume=True, **kw)
    return dict(cfg=cfg, full=full, killed=killed, resumed=resumed)


@pytest.mark.slow
def test_faulty_aircraft_alone_fly_the_healthy_campaigns_flights(runs, faulty_only):
    """controls = false: only aircraft 1 flies, with its own parameters, keys and flights: its
    records before the onset equal the healthy campaign's bit for bit, in another chunk length."""
    res, healthy = faulty_only["full"], runs["a"].dataset
    ds = res.dataset
    assert res.timings["aircraft_flown"] == 1 and list(res.units) == [1]
    assert set(_all(ds, "A", "unit")) == {1} and ds.attrs["faulty_aircraft"] == "1" and ds.attrs["failed_aircraft"] == "1"
    assert ds.attrs["controls"] is False or ds.attrs["controls"] == 0
    assert set(ds.flights["unit"]) == {1}
    flight = _all(ds, "A", "flight")
    hs, pre = _all(ds, "A", "hs"), flight <= 2
    assert np.all(hs[pre] == 1) and np.all(hs[(flight == 3) & (_all(ds, "A", "actuator") == 1)] == 0)  # onset: flight 2
    h_unit, h_flight = _all(healthy, "A", "unit"), _all(healthy, "A", "flight")
    h_pre = (h_unit == 1) & (h_flight <= 2)
    # Ids, flights, times and the fault state are exact (A: all but the censor flag, the faulty
    # aircraft's life ends). Float blocks: the same inputs and keys, but XLA vectorises a batch of 1
    # aircraft (4 records) otherwise than one of 2 (8), so float32 sums differ in the last bits (the
    # window means of W by ulps of their partial sums) and the quantised closed loop turns an
    # occasional last-bit difference into one LSB, as between the sharded and the unsharded
    # campaign (below).
    cols = [j for j, n in enumerate(ds.A_var) if n != "censored"]
    np.testing.assert_array_equal(_block(ds, "A")[pre][:, cols], _block(healthy, "A")[h_pre][:, cols])
    np.testing.assert_array_equal(_block(ds, "T")[pre], _block(healthy, "T")[h_pre])
    # A window mean of ~10^4 float32 terms that nearly cancel (the gust force's) moves, under another
    # summation order, by ulps of its partial sums, not of the result: 9e-7 N in a mean of -0.104 N
    # (8.6e-6 of it) on a CPU whose codegen orders the two batches' sums differently, 2.1e-8 of that
    # column's scale (358 N). Hence the bound relative to each column's scale.
    w, w_h = _block(ds, "W")[pre], _block(healthy, "W")[h_pre]
    w_scale = np.max(np.abs(w_h), axis=0)
    assert np.all(np.abs(w - w_h) <= 1e-6 * w_scale), np.max(np.abs(w - w_h) / w_scale, axis=0)
    worst = {}
    for blk in ("X_s", "X_v"):
        x, y = _block(ds, blk)[pre], _block(healthy, blk)[h_pre]
        scale = np.maximum(np.max(np.abs(y), axis=0, keepdims=True), 1e-30)
        worst[blk] = float(np.max(np.abs(x - y) / scale))
    print("faulty alone vs healthy campaign, worst feature difference / column scale:", worst)
    assert max(worst.values()) < 5e-3, worst
    fl, hf = ds.flights, healthy.flights
    h_rows = (hf["unit"] == 1) & (hf["flight"] <= 2)
    for k in ("air_time_h", "acc_flight_hours", "acc_load_cycles"):
        np.testing.assert_array_equal(fl[k][fl["flight"] <= 2], hf[k][h_rows], err_msg=k)
    # after the onset the same flights, now with the fault
    assert not np.array_equal(_block(ds, "X_s")[flight == 3], _block(healthy, "X_s")[(h_unit == 1) & (h_flight == 3)])


@pytest.mark.slow
def test_faulty_only_campaign_resume_is_bit_identical(faulty_only):
    full, killed, resumed = faulty_only["full"], faulty_only["killed"], faulty_only["resumed"]
    assert killed.dataset is None and int(killed.state.flight) == 4 and resumed.timings["resumed_from"] == 4
    assert io.datasets_equal(resumed.dataset, full.dataset)


# ----------------------------------------------------------------------------------------------
# The campaign's solver option


def _check_extras(meas, m):  # the check columns of `ehsa_jax.fleet.dataset.build_dataset`
    return (DS._null_bias_checks(meas, m), meas["gain_m_a"][..., 3, :], meas["yd_abs_m"][..., 4, :],
            meas["yd_abs_m"][..., 5, :])


def _window_extras(meas, m):
    return (meas["i_mean_a"][..., 0, :], meas["gain_m_a"][..., 0, :], meas["yd_abs_m"][..., 0, :],
            meas["yd_abs_m"][..., 0, :])


def solver_feature_agreement(cfg, nominal, n_keys: int = 6, solver="etd_heun", dt_s=2.0e-4, seed=3):
    """X_s features (`DS.X_S_VARS`) of one flight's 4 checks and K windows of aircraft 1 (noise on)
    under ``solver`` / ``dt_s`` against ``cfg.solver`` / ``cfg.dt_s``, same inputs and noise keys.

    **Returns:** ``(diff, sigma)`` ``(records, 2, n_Xs)``: |other − base| with the base keys, and the
    std of the base features over ``n_keys`` sets of noise keys (the record's noise spread)."""
    fl, st = CMP.initial(cfg, nominal)
    p = jax.tree.map(lambda a: a[0], fl)
    scen = CMP.flight_scenario(jax.random.key(seed), 0, cfg)
    n_warm = round(cfg.warmup_s * cfg.scenario.windows.rate_hz)
    kinds = ((scen["check"], CMP.check_segments(cfg.scenario, n_warm), _check_extras),
             (scen["win"], CMP.window_segments(cfg.scenario, n_warm), _window_extras))

    def features(c, keys_of):
        out = []
        for inputs, segs, extras in kinds:
            n = jax.tree.leaves(inputs)[0].shape[0]
            keys = keys_of(n)  # (R, n)
            r = keys.shape[0]
            batch = jax.tree.map(lambda a: jnp.broadcast_to(a, (r,) + a.shape).reshape((-1,) + a.shape[1:]), inputs)
            params = P.broadcast(p, r * n)
            m, failed = jax.jit(lambda pr, i, k: CMP._simulate_records(pr, i, k, segs, c, None))(params, batch, keys.reshape(-1))
            assert not np.asarray(failed).any()
            m = jax.tree.map(lambda a: np.asarray(a).reshape((r, n) + a.shape[1:]), m)
            out.append(DS._features(m, 0, extras)[0])  # (R, n, 2, n_Xs)
        return np.concatenate(out, axis=1)

    base_keys = jax.random.split(jax.random.key(seed + 1), 64)
    keys = lambda n: jax.random.split(jax.random.key(seed + 2), n_keys * n).reshape(n_keys, n)  # noqa: E731
    spread = features(cfg, keys)
    base = features(cfg, lambda n: base_keys[:n][None])
    other = features(dataclasses.replace(cfg, solver=solver, dt_s=dt_s), lambda n: base_keys[:n][None])
    return np.abs(other[0] - base[0]), np.std(spread, axis=0, ddof=1)


@pytest.mark.slow
def test_etd_heun_at_2e4_gives_the_features_of_heun_at_1e4(quick):
    """X_s features of the check and window records under etd_heun at dt = 2e-4 s against heun at
    1e-4 s (same inputs and noise keys), in units of each feature's noise standard deviation.

    Measured (this scenario, 4 checks + 2 windows, 6 key sets): the worst record differs by 0.2 σ
    (dp_*) to 1.05 σ (yd_ramp_abs_m; err_mean_m, y_mean_m 0.97 σ), 0.20 σ on average over records
    and features, so etd_heun does NOT meet a
    0.2 σ agreement and the shipped campaigns keep heun; the bound here (1.5 σ) pins that figure,
    a broken scheme (or a diverged record) fails it."""
    cfg, nominal = quick
    diff, sigma = solver_feature_agreement(cfg, nominal)
    ratio = diff / np.maximum(sigma, 1e-30)
    worst = np.max(ratio.reshape(-1, ratio.shape[-1]), axis=0)
    print("etd_heun/2e-4 vs heun/1e-4, worst |diff| / noise sigma per X_s feature:",
          dict(zip(DS.X_S_VARS, np.round(worst, 3))))
    print("mean |diff| / noise sigma over records and features:", float(np.mean(ratio)))
    assert np.all(np.isfinite(worst)) and np.all(worst <= 1.5), dict(zip(DS.X_S_VARS, worst))
