"""JAX's multi-process runtime (2 processes on localhost): a Monte Carlo sweep of `simulate_batch`, and
the fleet campaign from `ehsa-jax fleet` with its checkpoints, resume and dataset parts."""

import dataclasses
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

SWEEP = textwrap.dedent(
    """
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    from ehsa_jax import distributed as DIST
    multi = DIST.initialize()
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    from ehsa_jax import responses as R, simulate as sim
    from ehsa_jax.config import load_pair
    import equinox as eqx
    base = load_pair()
    B, n = 4, 40
    # Every process builds the same sweep: k_w over +-10 %, one noise key per system.
    kw = np.linspace(0.9, 1.1, B) * 248.0
    params = jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (B,) + np.shape(a)).copy(), base)
    params = eqx.tree_at(lambda p: p.actuators.first_stage.k_w, params, np.repeat(kw[:, None], 2, axis=1))
    t = np.arange(n) / 1000.0
    inp = R.command_inputs(base, jnp.asarray(2e-3 * np.sin(2 * np.pi * 10 * t)))
    inputs = jax.tree.map(lambda a: np.broadcast_to(np.asarray(a), (B,) + a.shape).copy(), inp)
    keys = jax.random.split(jax.random.key(11), B)
    if multi:
        mesh = DIST.global_mesh()
        params, inputs, keys = DIST.shard_global((params, inputs, keys), mesh)
    res = sim.simulate_batch(params, inputs, keys, record=("lvdt", "y_rel"))
    out = dict(lvdt=res.signals["lvdt"], y_rel=res.virtual["y_rel"], y=res.final_state)
    part = DIST.local_part(out) if multi else jax.tree.map(np.asarray, out)
    rows = DIST.local_rows(out["y"]) if multi else slice(0, B)
    np.savez(sys.argv[1], start=rows.start, stop=rows.stop, **part)
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env.update(extra)
    return env


@pytest.mark.slow
def test_two_processes_equal_one(tmp_path):
    script = tmp_path / "sweep.py"
    script.write_text(SWEEP)
    port = _free_port()
    procs = [
        subprocess.Popen([sys.executable, str(script), str(tmp_path / f"part{i}.npz")],
                         env=_env(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES="2",
                                  JAX_PROCESS_ID=str(i)),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for i in range(2)
    ]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    for p, o in zip(procs, outs):
        assert p.returncode == 0, o[-3000:]
    single = subprocess.run([sys.executable, str(script), str(tmp_path / "single.npz")], env=_env(),
                            capture_output=True, text=True, timeout=600)
    assert single.returncode == 0, single.stdout[-2000:] + single.stderr[-3000:]
    ref = np.load(tmp_path / "single.npz")
    parts = [np.load(tmp_path / f"part{i}.npz") for i in range(2)]
    # Each process wrote its own half of the batch; joined, they are the single-process sweep.
    assert [(int(p["start"]), int(p["stop"])) for p in parts] == [(0, 2), (2, 4)]
    for name in ("lvdt", "y_rel", "y"):
        joined = np.concatenate([p[name] for p in parts], axis=0)
        scale = np.max(np.abs(ref[name])) + 1e-30
        assert np.max(np.abs(joined - ref[name])) <= 1e-12 * scale, name
    assert not np.allclose(ref["y_rel"][0], ref["y_rel"][-1])  # the sweep really varied k_w


def test_initialize_rejects_bad_arguments(monkeypatch):
    from ehsa_jax import distributed as DIST

    monkeypatch.delenv("JAX_COORDINATOR_ADDRESS", raising=False)
    with pytest.raises(ValueError, match="process_id = 3"):
        DIST.initialize("127.0.0.1:1", 2, 3)
    with pytest.raises(ValueError, match="num_processes = 0"):
        DIST.initialize("127.0.0.1:1", 0, 0)
    for var in ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        monkeypatch.delenv(var, raising=False)
    assert DIST.initialize() is False  # no coordinator, no process count: a single-process run


RESUME = textwrap.dedent(
    """
    import sys
    from ehsa_jax import distributed as DIST
    DIST.initialize()
    from ehsa_jax import fleet
    cfg, nominal = fleet.load_campaign(sys.argv[1])
    out = sys.argv[2]
    # killed after the first chunk, then resumed: under several processes, or read back by one
    if len(sys.argv) > 3 and sys.argv[3] == "kill":
        fleet.run_campaign(cfg, nominal, out, campaign="healthy", progress=False, stop_after=cfg.chunk)
    res = fleet.run_campaign(cfg, nominal, out, campaign="healthy", progress=False, resume=True)
    assert res.timings.get("resumed_from") == (cfg.chunk if len(sys.argv) > 3 else cfg.flights), res.timings
    """
)


def _spawn(args, env, log):
    return subprocess.Popen([sys.executable, *args], env=env, stdout=log, stderr=subprocess.STDOUT, text=True)


def _run_two(tmp_path, name, args_of):
    """Run ``args_of(i)`` as processes 0 and 1 of a 2-process runtime on localhost; assert both succeed."""
    port = _free_port()
    logs = [open(tmp_path / f"{name}{i}.log", "w") for i in range(2)]
    env = [_env(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(i),
                XLA_FLAGS="--xla_force_host_platform_device_count=1") for i in range(2)]
    procs = [_spawn(args_of(i), env[i], logs[i]) for i in range(2)]
    for p, log in zip(procs, logs):
        p.wait(timeout=1500)
        log.close()
    for i, p in enumerate(procs):
        assert p.returncode == 0, (tmp_path / f"{name}{i}.log").read_text()[-4000:]


@pytest.mark.slow
def test_fleet_campaign_on_two_processes_equals_one(tmp_path):
    """`ehsa-jax fleet` on 2 processes (1 CPU device each): the datasets of the healthy and the fault
    campaign equal those of one process on 2 devices bit for bit (the same partition of the
    aircraft); its checkpoints read back in one process; killed and resumed on 2 processes, the
    same dataset again."""
    import shutil

    from ehsa_jax import io

    small = Path(__file__).parent / "data" / "small_campaign.toml"
    cache = tmp_path / "cache"  # shared: the later runs of the same program do not recompile
    cli = ["-m", "ehsa_jax.cli", "fleet", "--config", str(small), "--no-progress", "--cache-dir", str(cache)]
    _run_two(tmp_path, "fleet", lambda i: cli + ["--out", str(tmp_path / "two"), "--host-devices", "1"])
    assert (tmp_path / "two" / "dataset.part-1-of-2.h5").is_file() and (tmp_path / "two" / "dataset.part-2-of-2.h5").is_file()
    script = tmp_path / "resume.py"
    script.write_text(RESUME)
    _run_two(tmp_path, "resume", lambda i: [str(script), str(small), str(tmp_path / "killed"), "kill"])

    one = subprocess.run([sys.executable, *cli, "--out", str(tmp_path / "one"), "--host-devices", "2"], env=_env(),
                         capture_output=True, text=True, timeout=1500)
    assert one.returncode == 0, one.stdout[-2000:] + one.stderr[-3000:]
    shutil.copytree(tmp_path / "two", tmp_path / "read")  # the 2-process checkpoints, resumed by one process
    read = subprocess.run([sys.executable, str(script), str(small), str(tmp_path / "read")],
                          env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
                          capture_output=True, text=True, timeout=1500)
    assert read.returncode == 0, read.stdout[-2000:] + read.stderr[-3000:]

    for sub in ("", "faults/demag/"):
        ref = io.read_dataset(tmp_path / "one" / sub / "dataset.h5")
        two = io.read_dataset(tmp_path / "two" / sub / "dataset.h5")
        assert io.datasets_equal(ref, two), sub
        assert ref.test.n_rows and ref.dev.n_rows  # both aircraft, one per process, present
    ref = io.read_dataset(tmp_path / "one" / "dataset.h5")
    assert io.datasets_equal(ref, io.read_dataset(tmp_path / "read" / "dataset.h5"))
    assert io.datasets_equal(ref, io.read_dataset(tmp_path / "killed" / "dataset.h5"))
    assert io.read_dataset(tmp_path / "two" / "faults" / "demag" / "dataset.h5").attrs["failed_aircraft"] == "1"


def test_share_and_independent_leave_one_process_as_it_is():
    import jax

    from ehsa_jax import distributed as DIST

    assert DIST.share([5, 6, 7]) == [5, 6, 7] and DIST.devices() == jax.devices()
    with DIST.independent():
        assert not DIST.is_multiprocess() and DIST.is_lead() and DIST.devices() == jax.local_devices()
        DIST.barrier("nothing to wait for")
    assert not DIST.is_multiprocess()


def test_process_rows_partition_the_rows():
    from ehsa_jax import distributed as DIST

    for n, count in [(10, 2), (3, 2), (7, 3), (2, 4)]:
        parts = [DIST.process_rows(n, i, count) for i in range(count)]
        got = np.concatenate([np.arange(n)[p] for p in parts])
        np.testing.assert_array_equal(got, np.arange(n))  # disjoint, in order, all of them
        sizes = [p.stop - p.start for p in parts]
        assert max(sizes) - min(sizes) <= 1, (n, count, sizes)


def _synthetic_dataset(units, test_units=(3,), n_f=3, seed=0, **attrs):
    """A dataset with rows for ``units`` (2 rows per aircraft-flight) and a flight table, random values."""
    from ehsa_jax import io

    rng = np.random.default_rng(seed)
    n = 2 * n_f * len(units)
    A = np.zeros((n, len(io.A_VARS)))
    A[:, 0] = np.repeat(units, 2 * n_f)
    blocks = [rng.normal(size=(n, len(io.W_VARS))), rng.normal(size=(n, 3)), rng.normal(size=(n, 2)),
              rng.normal(size=(n, len(io.T_VARS))), rng.normal(size=(n, 1)), A]
    flights = io.flight_table(dict(air_time_h=rng.uniform(1, 5, (len(units), n_f))), test_units=test_units,
                              first_unit=units[0])
    flights["unit"] = np.repeat(units, n_f)
    attrs = dict(dict(seed=7, failed_aircraft=",".join(str(u) for u in units if u % 2)), **attrs)
    return io.make_dataset(*blocks, test_units=test_units, X_s_var=("a", "b", "c_m"), X_v_var=("d", "e_n"),
                           flights=flights, attrs=attrs)


def test_join_parts_equals_the_whole_and_rejects_mismatched_parts():
    from ehsa_jax import io
    from ehsa_jax.fleet.dataset import join_parts

    whole = _synthetic_dataset([1, 2, 3, 4, 5])

    def part(units):  # the rows and flights of ``units`` taken out of the whole, as a process writes them
        keep = {s: np.isin(getattr(whole, s).A[:, 0], units) for s in ("dev", "test")}
        split = {s: io.Split(*(getattr(getattr(whole, s), b)[keep[s]] for b in io.BLOCKS)) for s in keep}
        fl = np.isin(whole.flights["unit"], units)
        return dataclasses.replace(whole, dev=split["dev"], test=split["test"],
                                   flights={k: v[fl] for k, v in whole.flights.items()},
                                   attrs=dict(whole.attrs, failed_aircraft=",".join(str(u) for u in units if u % 2)))

    a, b = part([1, 2, 3]), part([4, 5])
    assert a.attrs["failed_aircraft"] == "1,3" and b.attrs["failed_aircraft"] == "5"
    joined = join_parts([a, b])
    assert io.datasets_equal(joined, whole)
    assert joined.attrs["failed_aircraft"] == "1,3,5"
    with pytest.raises(ValueError, match="not disjoint and in increasing order"):
        join_parts([b, a])
    with pytest.raises(ValueError, match="attribute 'seed' differs"):
        join_parts([a, dataclasses.replace(b, attrs=dict(b.attrs, seed=8))])
    with pytest.raises(ValueError, match="other X_s_var"):
        join_parts([a, dataclasses.replace(b, X_s_var=("a", "b", "z_m"))])


def _without_times(x):
    """A results.json tree without its wall times and timings (they differ from run to run)."""
    if isinstance(x, dict):
        return {k: _without_times(v) for k, v in x.items() if k not in ("timings", "wall_s")}
    if isinstance(x, list):
        return [_without_times(v) for v in x]
    return x


@pytest.mark.slow
def test_run_seeds_on_two_processes_equals_one(tmp_path):
    """`ehsa-jax run --seeds 7,8` on 2 processes (1 CPU device each: seed 7 on process 0, seed 8 on
    process 1, each alone on its device) writes the per-seed results.json of one process on 1
    device, every entry but the wall times and timings; process 0 pools them into the same table."""
    from ehsa_jax import io

    config = Path(__file__).parent / "data" / "seeds_campaign.toml"
    cache = tmp_path / "cache"  # shared: the single-process run reads what the two compiled
    cli = ["-m", "ehsa_jax.cli", "run", "--config", str(config), "--seeds", "7,8", "--no-figures", "--no-progress",
           "--host-devices", "1", "--cache-dir", str(cache)]
    _run_two(tmp_path, "run", lambda i: cli + ["--out", str(tmp_path / "two")])
    logs = [(tmp_path / f"run{i}.log").read_text() for i in range(2)]
    assert "seed 7," in logs[0] and "seed 8," not in logs[0] and "seed 8," in logs[1] and "seed 7," not in logs[1]
    one = subprocess.run([sys.executable, *cli, "--out", str(tmp_path / "one")], env=_env(), capture_output=True,
                         text=True, timeout=3000)
    assert one.returncode == 0, one.stdout[-2000:] + one.stderr[-3000:]
    for s in (7, 8):
        a, b = (io.read_json(tmp_path / run / f"seed_{s}" / "report" / "results.json") for run in ("one", "two"))
        assert a["seed"] == s and _without_times(a) == _without_times(b), s
    pooled = [io.read_json(tmp_path / run / "report" / "results.json") for run in ("one", "two")]
    assert pooled[0]["seeds"] == [7, 8] and _without_times(pooled[0]) == _without_times(pooled[1])
