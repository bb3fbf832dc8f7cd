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
                  T=rng.uniform(size=(n, len(io.T_VARS))), Y=rng.uniform(1, 9, size=(n,)),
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


# ----------------------------------------------------------------------------------------------
# The chunk: an execution setting, not part of a campaign's identity


def _identity_with_chunk(cfg, fc=None, nominal=None, models=None) -> str:
    """``campaign.json``'s identity as the version before this one wrote it (the chunk inside it),
    kept here verbatim as the format such folders hold."""
    from ehsa_jax.fleet.identity import _pair_digest, unit_critical_identity

    src = json.loads(cfg.source) if cfg.source else {}
    camp = src.get("campaign", {})
    for k in ("checkpoint_every", "checkpoint_keep", "pair", "tolerances"):
        camp.pop(k, None)
    faults = src.pop("faults", {})
    index = None
    if fc is not None:
        src["faults"] = {k: v for k, v in faults.items() if k != "campaign"}
        index = cfg.faults.index(fc)
    d = dict(source=src, aircraft=cfg.aircraft, flights=cfg.flights, seed=cfg.seed, chunk=cfg.chunk,
             dtype=cfg.dtype, warmup_s=cfg.warmup_s, spreads=[dataclasses.astuple(b) for b in cfg.spreads],
             pair=None if nominal is None else _pair_digest(nominal),
             campaign=None if fc is None else dict(fc.identity(), index=index))
    crit = unit_critical_identity(fc, models)
    if crit:
        d["campaign"]["unit_critical"] = crit
    return json.dumps(d, sort_keys=True, default=str)


def _in_chunks(chunk: int, **campaign):
    """tests/data/small_campaign.toml parsed with ``campaign.chunk = chunk`` (and checkpoints every
    chunk) and the other ``[campaign]`` keys given, as a user would edit the file."""
    from ehsa_jax.config import load_toml

    doc = load_toml(QUICK)
    doc["campaign"].update(chunk=chunk, checkpoint_every=chunk, **campaign)
    return fleet.parse_campaign(doc, QUICK.parent)


def test_the_identity_leaves_the_chunk_out_and_reads_every_format(quick, tmp_path):
    from ehsa_jax.fleet.identity import same_campaign, saved_chunk

    cfg2, nominal = _in_chunks(2)
    cfg4, _ = _in_chunks(4)
    fc2, fc4 = cfg2.faults[0], cfg4.faults[0]
    for fc_of in (lambda c: None, lambda c: c.faults[0]):
        two, four = CMP._identity(cfg2, fc_of(cfg2), nominal), CMP._identity(cfg4, fc_of(cfg4), nominal)
        assert two == four and '"chunk"' not in two  # the same campaign in either chunk
        for saved in (two, _identity_with_chunk(cfg2, fc_of(cfg2), nominal), CMP._legacy_identity(cfg2, fc_of(cfg2))):
            assert same_campaign(saved, four, CMP._legacy_identity(cfg4, fc_of(cfg4)))
        # ... and only that campaign: another seed in any format is another campaign
        cfg5, _ = _in_chunks(4, seed=cfg2.seed + 1)
        for saved in (_identity_with_chunk(cfg5, fc_of(cfg5), nominal), CMP._legacy_identity(cfg5, fc_of(cfg5))):
            assert not same_campaign(saved, four, CMP._legacy_identity(cfg4, fc_of(cfg4)))
        assert not same_campaign("[1, 2]", four)
    # the chunk the checkpoints were flown in: recorded beside the identity, or read from an older one
    assert saved_chunk(dict(config=CMP._identity(cfg4, fc4, nominal), chunk=4), fc4) == 4
    assert saved_chunk(dict(config=CMP._identity(cfg4, fc4, nominal)), fc4) is None
    assert saved_chunk(dict(config=_identity_with_chunk(cfg2, None, nominal)), None) == 2
    assert saved_chunk(dict(config=CMP._legacy_identity(cfg4, fc4)), fc4) == 4
    own = dataclasses.replace(fc2, chunk=4)  # a fault campaign's own chunk wins over the campaign's
    cfg_own = dataclasses.replace(cfg2, faults=(own,))
    assert saved_chunk(dict(config=_identity_with_chunk(cfg_own, own, nominal)), own) == 4
    assert saved_chunk(dict(config=_identity_with_chunk(cfg_own, own, nominal)), None) == 2


@pytest.mark.parametrize("reduced, step, chunk_then, chunk, error", [
    (False, 4, 2, 4, None),  # restarts at a multiple of the new chunk
    (False, 4, 4, 2, None),
    (False, 6, 2, 3, None),
    (False, 2, 2, 4, r"campaign.chunk = 4: the checkpoint to resume from holds 2 flights flown in chunks of 2"),
    (False, 2, None, 4, r"holds 2 flights flown in chunks of an unrecorded size"),
    (True, 4, 4, 4, None),  # a reduced schedule keeps its chunk
    (True, 4, None, 2, None),
    (True, 4, 2, 4, r"campaign.chunk = 4: this campaign was flown in chunks of 2 under a reduced schedule"),
    (True, 6, 2, 4, r"holds 6 flights flown in chunks of 2"),
])
def test_which_chunk_a_checkpoint_goes_on_in(reduced, step, chunk_then, chunk, error):
    from ehsa_jax.fleet.schedule import Schedule, check_resume_chunk

    schedule = Schedule(chunk, window_slots=(0,), check_slots=(0,)) if reduced else Schedule(chunk)
    if error is None:
        check_resume_chunk("campaign.chunk", schedule, step, chunk_then)
    else:
        with pytest.raises(ConfigError, match=error):
            check_resume_chunk("campaign.chunk", schedule, step, chunk_then)


def test_a_folder_of_the_identity_with_the_chunk_resumes_and_its_chunk_is_checked(quick, template, tmp_path,
                                                                                   monkeypatch):
    cfg, nominal = quick  # the template's checkpoints: flights 2 and 4 in chunks of 2
    root = tmp_path / "out"
    shutil.copytree(template, root)
    (root / "campaign.json").write_text(json.dumps(dict(config=_identity_with_chunk(cfg, None, nominal),
                                                        campaign="healthy")))
    _garble_step(root, 4)  # the newest intact step is flight 2
    before = _snapshot(root)
    compiled = []
    monkeypatch.setattr(CMP, "_compiled", lambda *a: compiled.append(a))
    res = fleet.run_campaign(cfg, nominal, root, resume=True, progress=False, campaign="healthy", stop_after=2)
    assert res.timings["resumed_from"] == 2 and int(res.state.flight) == 2
    # in chunks of 4, flight 2 is no chunk boundary: refused before compiling, naming both chunk sizes
    cfg4 = dataclasses.replace(_in_chunks(4)[0], faults=())
    with pytest.raises(ConfigError, match=r"campaign.chunk = 4: .*holds 2 flights flown in chunks of 2"):
        fleet.run_campaign(cfg4, nominal, root, resume=True, progress=False, campaign="healthy")
    assert compiled == [] and _snapshot(root) == before
