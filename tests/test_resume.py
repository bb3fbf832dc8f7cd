"""Robust resume: a damaged campaign folder is found before anything is compiled or written.

The checkpoints are made here with the exact structure a campaign saves (the chunk's output shapes
from `jax.eval_shape`, traced, not compiled), so the cases run in seconds: a damaged newest step is
named and skipped, a damaged ``campaign.json`` or a folder with no intact step is refused with
`ehsa_jax.io.CheckpointError` naming the path, and in every refused case the folder is left
byte-for-byte as it was. The bit-identical resume of real runs is in tests/test_fleet.py.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ehsa_jax import fleet, io
from ehsa_jax.config import ConfigError
from ehsa_jax.fleet import campaign as CMP

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "tests" / "data" / "small_campaign.toml"  # configs/quick.toml's scenario, 2 aircraft


@pytest.fixture(scope="module")
def quick():
    cfg, nominal = fleet.load_campaign(QUICK)
    return dataclasses.replace(cfg, faults=()), nominal


@pytest.fixture(scope="module")
def template(quick, tmp_path_factory):
    """A campaign folder with campaign.json and checkpoints of flights 2 and 4 (marked results)."""
    cfg, nominal = quick
    laws = CMP.fault_laws()
    fl, state = CMP.initial(cfg, nominal)
    models = laws.healthy_models(cfg.aircraft, cfg.jnp_dtype)
    out_info = jax.eval_shape(CMP.chunk_function(cfg, laws), fl, models, state)[1]
    root = tmp_path_factory.mktemp("template") / "out"
    ckpt = root / "checkpoints"
    for step in (2, 4):
        results = CMP._zeros_like_results(out_info, step)
        results["flight"][:] = np.arange(step)
        results["t_w"][...] = step  # tells the steps apart
        st = eqx.tree_at(lambda s: s.flight, state, jnp.asarray(step, jnp.int32))
        io.save_checkpoint(ckpt, step, CMP._payload(st, fl, models, results))
    (root / "campaign.json").write_text(json.dumps(dict(config=CMP._identity(cfg, None, nominal), campaign="healthy")))
    return root


def _snapshot(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _data_files(step_dir: Path) -> list[Path]:
    """The array files of a step (tensorstore chunks and the orbax metadata)."""
    return [p for p in step_dir.rglob("*") if p.is_file()]


def _garble_step(root: Path, step: int) -> None:
    for p in _data_files(root / "checkpoints" / str(step)):
        p.write_bytes(b"\x00garbage" * 8)


def _empty_step(root: Path, step: int) -> None:
    d = root / "checkpoints" / str(step)
    shutil.rmtree(d)
    d.mkdir()


def _truncate_meta(root: Path) -> None:
    p = root / "campaign.json"
    p.write_text(p.read_text()[:40])


def _other_config(root: Path) -> None:
    p = root / "campaign.json"
    d = json.loads(p.read_text())
    cfg = json.loads(d["config"])
    cfg["seed"] += 1
    d["config"] = json.dumps(cfg, sort_keys=True)
    p.write_text(json.dumps(d))


CASES = {
    "campaign.json truncated": (_truncate_meta, io.CheckpointError, r"campaign.json: not valid JSON"),
    "campaign.json missing": (lambda r: (r / "campaign.json").unlink(), io.CheckpointError, r"campaign.json: missing"),
    "campaign.json not an object": (lambda r: (r / "campaign.json").write_text("[1, 2]"), io.CheckpointError,
                                    r"campaign.json: expected an object with a 'config' string"),
    "another configuration": (_other_config, ConfigError, r"belong to another configuration"),
    "every step garbled": (lambda r: (_garble_step(r, 2), _garble_step(r, 4)), io.CheckpointError,
                           r"checkpoints: no intact checkpoint .*step 4: .*step 2: "),
    "every step emptied": (lambda r: (_empty_step(r, 2), _empty_step(r, 4)), io.CheckpointError,
                           r"checkpoints: no intact checkpoint .*step 4: .*step 2: "),
}


@pytest.mark.parametrize("damage, error, match", CASES.values(), ids=CASES.keys())
def test_damaged_folder_is_refused_before_compiling_and_left_untouched(quick, template, tmp_path, damage, error,
                                                                        match, monkeypatch):
    cfg, nominal = quick
    root = tmp_path / "out"
    shutil.copytree(template, root)
    damage(root)
    before = _snapshot(root)
    compiled = []
    monkeypatch.setattr(CMP, "_compiled", lambda *a: compiled.append(a))
    with pytest.raises(error, match=match) as err:
        fleet.run_campaign(cfg, nominal, root, resume=True, progress=False, campaign="healthy")
    assert str(root) in str(err.value)
    assert compiled == [] and _snapshot(root) == before


def test_an_edited_pair_is_refused_before_compiling(quick, template, tmp_path, monkeypatch):
    # the pair enters the identity by its values: a 1 % larger coil resistance is another configuration
    cfg, nominal = quick
    root = tmp_path / "out"
    shutil.copytree(template, root)
    before = _snapshot(root)
    compiled = []
    monkeypatch.setattr(CMP, "_compiled", lambda *a: compiled.append(a))
    edited = eqx.tree_at(lambda p: p.actuators.torque_motor.coil_r20, nominal,
                         nominal.actuators.torque_motor.coil_r20 * 1.01)
    with pytest.raises(ConfigError, match=r"belong to another configuration"):
        fleet.run_campaign(cfg, edited, root, resume=True, progress=False, campaign="healthy")
    assert compiled == [] and _snapshot(root) == before


def test_a_folder_of_the_previous_identity_format_still_resumes(quick, template, tmp_path, capsys):
    cfg, nominal = quick
    root = tmp_path / "out"
    shutil.copytree(template, root)
    (root / "campaign.json").write_text(json.dumps(dict(config=CMP._legacy_identity(cfg), campaign="healthy")))
    _garble_step(root, 4)  # restore step 2 and stop there at once (nothing compiled or written)
    res = fleet.run_campaign(cfg, nominal, root, resume=True, progress=False, campaign="healthy", stop_after=2)
    assert res.timings["resumed_from"] == 2 and int(res.state.flight) == 2
    # and an old folder of another seed is still refused
    src = cfg.source.replace(f'"seed": {cfg.seed}', f'"seed": {cfg.seed + 1}')
    other = dataclasses.replace(cfg, seed=cfg.seed + 1, source=src)
    (root / "campaign.json").write_text(json.dumps(dict(config=CMP._legacy_identity(other), campaign="healthy")))
    with pytest.raises(ConfigError, match=r"belong to another configuration"):
        fleet.run_campaign(cfg, nominal, root, resume=True, progress=False, campaign="healthy", stop_after=2)


def _identities(text: str, tmp_path: Path, name: str):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    cfg, nominal = fleet.load_campaign(path)
    return {"healthy": CMP._identity(cfg, None, nominal),
            **{fc.name: CMP._identity(cfg, fc, nominal) for fc in cfg.faults}}


def test_identity_holds_what_decides_each_campaign_and_nothing_else(tmp_path):
    text = QUICK.read_text()
    pair = (QUICK.parent / "../../configs/nominal.toml").resolve()
    base = _identities(text.replace('pair = "../../configs/nominal.toml"', f'pair = "{pair}"'), tmp_path, "base")
    assert len(base) >= 2  # the healthy campaign and at least one fault campaign
    first = next(k for k in base if k != "healthy")
    # the same pair by another path, and another checkpoint interval: the same campaigns
    moved = tmp_path / "elsewhere" / "pair.toml"
    moved.parent.mkdir()
    shutil.copy(pair, moved)
    same = _identities(text.replace('pair = "../../configs/nominal.toml"', f'pair = "{moved}"')
                       .replace("checkpoint_every = 2", "checkpoint_every = 4"), tmp_path, "same")
    assert same == base
    # one more fault campaign appended: the healthy fleet and the earlier campaigns are unchanged
    extra = text + '\n[[faults.campaign]]\nname = "extra"\nmodes = ["demagnetization"]\nmax_flights = 4\n'
    more = _identities(extra.replace('pair = "../../configs/nominal.toml"', f'pair = "{pair}"'), tmp_path, "more")
    assert more["healthy"] == base["healthy"] and more[first] == base[first] and "extra" in more
    # a different seed changes every campaign; a different pair value every campaign too
    seeded = _identities(text.replace("seed = 7", "seed = 8").replace('pair = "../../configs/nominal.toml"',
                                                                       f'pair = "{pair}"'), tmp_path, "seeded")
    assert all(seeded[k] != base[k] for k in base)
    edited = moved.read_text().replace("coil_r20 = 200.0", "coil_r20 = 202.0")
    assert edited != moved.read_text()
    moved.write_text(edited)
    changed = _identities(text.replace('pair = "../../configs/nominal.toml"', f'pair = "{moved}"'), tmp_path, "changed")
    assert all(changed[k] != base[k] for k in base)


def test_cli_reports_a_damaged_folder_in_one_line(template, tmp_path, capsys, monkeypatch):
    from ehsa_jax.cli import main

    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # the CLI sets the device count there
    root = tmp_path / "out"
    shutil.copytree(template, root)
    _truncate_meta(root)
    before = _snapshot(root)
    code = main(["fleet", "--config", str(QUICK), "--out", str(root), "--resume", "--no-progress", "--no-compile-cache"])
    err = capsys.readouterr().err
    assert code == 2 and "campaign.json: not valid JSON" in err and "Traceback" not in err
    assert _snapshot(root) == before


@pytest.mark.parametrize("damage", [_garble_step, _empty_step], ids=["garbled", "emptied"])
def test_damaged_newest_step_is_named_and_the_one_before_restored(quick, template, tmp_path, damage, capsys):
    cfg, nominal = quick
    root = tmp_path / "out"
    shutil.copytree(template, root)
    damage(root, 4)
    before = _snapshot(root)
    # stop_after = 2: restore, then stop at once (as a killed run would): nothing compiled or written
    res = fleet.run_campaign(cfg, nominal, root, resume=True, progress=False, campaign="healthy", stop_after=2)
    assert res.timings["resumed_from"] == 2 and res.timings["damaged_steps"] == [4]
    assert int(res.state.flight) == 2 and np.all(res.results["t_w"] == 2)
    assert "checkpoint step 4 is damaged" in capsys.readouterr().out
    assert _snapshot(root) == before


def test_restore_latest_intact_and_its_check(template, tmp_path):
    ckpt = template / "checkpoints"
    assert io.all_steps(ckpt) == [2, 4] and io.latest_step(ckpt) == 4
    with pytest.raises(io.CheckpointError, match=r"nowhere: no checkpoint to resume from"):
        io.restore_latest_intact(tmp_path / "nowhere", {})
    tree = {"w": jnp.zeros(3)}
    io.save_checkpoint(tmp_path / "ck", 1, tree)
    io.save_checkpoint(tmp_path / "ck", 3, {"w": jnp.ones(3)})

    def check(step, t):
        if float(t["w"][0]) != 0.0:
            raise ValueError("marked bad")

    step, got, skipped = io.restore_latest_intact(tmp_path / "ck", tree, check=check)
    assert step == 1 and skipped == [(3, "ValueError: marked bad")]
    # keep: only the newest steps stay
    for s in (5, 6, 7):
        io.save_checkpoint(tmp_path / "ck", s, tree, keep=2)
    assert io.all_steps(tmp_path / "ck") == [6, 7]


# ----------------------------------------------------------------------------------------------
# Datasets: clear errors instead of raw h5py ones


def _write_small(path: Path, **over) -> io.Dataset:
    rng = np.random.default_rng(0)
    n = 12
    blocks = dict(W=rng.normal(size=(n, len(io.W_VARS))), X_s=rng.normal(size=(n, 2)), X_v=rng.normal(size=(n, 1)),
                  T=rng.uniform(size=(n, 4)), Y=rng.uniform(1, 9, size=(n,)),
                  A=np.stack([np.repeat([1.0, 2.0], n // 2)] + [np.zeros(n)] * 6, axis=1))
    blocks.update(over)
    ds = io.make_dataset(*blocks.values(), test_units=[2], X_s_var=("a_m", "b_pa"), X_v_var=("c_n",))
    io.write_dataset(path, ds)
    return ds


def _drop(name):
    def f(path):
        import h5py

        with h5py.File(path, "a") as h:
            del h[name]
    return f


DATASET_CASES = {
    "missing file": (lambda p: p.unlink(), r"no such dataset file"),
    "not HDF5": (lambda p: p.write_bytes(b"not an hdf5 file at all"), r"not a readable HDF5 file"),
    "block missing": (_drop("X_s_test"), r"missing dataset 'X_s_test'"),
    "names missing": (_drop("A_var"), r"missing dataset 'A_var'"),
}


@pytest.mark.parametrize("damage, match", DATASET_CASES.values(), ids=DATASET_CASES.keys())
def test_read_dataset_names_the_file_and_the_missing_item(tmp_path, damage, match):
    path = tmp_path / "d.h5"
    _write_small(path)
    damage(path)
    with pytest.raises(io.DatasetError, match=match) as err:
        io.read_dataset(path)
    assert str(path) in str(err.value)


def test_read_dataset_refuses_nonfinite_blocks_unless_allowed(tmp_path):
    path = tmp_path / "nan.h5"
    x = np.random.default_rng(1).normal(size=(12, 2))
    x[7, 1] = np.nan  # row 7 is aircraft 2: the test split's row 1
    ds = _write_small(path, X_s=x)
    before = _snapshot(tmp_path)
    with pytest.raises(io.DatasetError, match=r"X_s_test has 1 non-finite values .*row 1, column 'b_pa'.*allow_nonfinite"):
        io.read_dataset(path)
    back = io.read_dataset(path, allow_nonfinite=True)
    assert np.isnan(back.test.X_s[1, 1]) and _snapshot(tmp_path) == before
    np.testing.assert_array_equal(back.dev.X_s, ds.dev.X_s)


def test_units_follow_the_naming_rule():
    assert [io.unit_of(n) for n in ("alt_m", "tas_m_s", "k_load_n_m", "gain_m_a", "dp_mean_pa", "rul_fh", "t_fluid_k",
                                    "crack_pct", "acc_active_hours_1", "k_load_mean_n_per_m", "mach", "cycle",
                                    "time_s", "i_mean_a", "f_dist_n")] == [
        "m", "m/s", "N/m", "m/A", "Pa", "h", "K", "%", "h", "N/m", "-", "-", "s", "A", "N"]
