"""Every file the package reads, given a file that is not text (or not its format), an empty file or a
directory: one ``error:`` line naming the file and exit code 2 from the command line where a
subcommand reads it, the library's own error class naming the path from the Python API otherwise;
nothing is computed or written. One table, entry point × case."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehsa_jax import cli, io
from ehsa_jax import rig as RG
from ehsa_jax.config import CONFIG_DIR, ConfigError

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "data" / "small_campaign.toml"
NOMINAL = CONFIG_DIR / "nominal.toml"

BINARY = bytes(range(128, 256)) * 4  # not UTF-8, not TOML, JSON, npz nor HDF5
CASES = ("binary", "empty", "directory")


def _bad(path: Path, case: str) -> Path:
    """Make ``path`` the bad input of ``case``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if case == "binary":
        path.write_bytes(BINARY)
    elif case == "empty":
        path.write_bytes(b"")
    else:
        path.mkdir()
    return path


def _campaign(tmp: Path, **campaign_keys) -> Path:
    """tests/data/small_campaign.toml with absolute paths and the given [campaign] keys (paths) added."""
    text = SMALL.read_text().replace('pair = "../../configs/nominal.toml"', f'pair = "{NOMINAL}"')
    for k, v in campaign_keys.items():
        text = text.replace("[campaign]\n", f'[campaign]\n{k} = "{v}"\n', 1)
    if "pair" in campaign_keys:
        text = text.replace(f'pair = "{NOMINAL}"\n', "", 1)
    path = tmp / "campaign.toml"
    path.write_text(text)
    return path


def _small_rig(path: Path) -> Path:
    """A well-formed rig file (zeros) of one test at the model's rate."""
    n = 20
    data = RG.RigData({c: np.zeros((1, n, 2)) for c in RG.CHANNELS}, np.zeros((1, n)), np.zeros((1, n, 2)),
                      np.array([False]), np.zeros(1, np.int64), np.zeros(1),
                      dict(format=RG.FORMAT, tests=["sine_small"], rate_hz=1000.0, sigma={c: 1.0 for c in RG.CHANNELS}))
    RG.save_rig(path, data)
    return path


def _resume_folder(tmp: Path, case: str) -> tuple[list, Path]:
    """A campaign folder with a step folder and a bad campaign.json, resumed by ``ehsa-jax fleet``."""
    out = tmp / "out"
    (out / "checkpoints" / "2").mkdir(parents=True)
    bad = _bad(out / "campaign.json", case)
    text = SMALL.read_text().replace('pair = "../../configs/nominal.toml"', f'pair = "{NOMINAL}"')
    healthy = tmp / "healthy.toml"  # the healthy campaign alone: nothing else is traced before the check
    healthy.write_text(text[:text.index("[faults]")])
    return ["fleet", "--config", healthy, "--out", out, "--resume", "--no-progress"], bad


# Per entry point: how the bad file is made and passed, and per case what the message says.
# "cli": a function (tmp, case) -> (argv, bad file); "api": (tmp, case) -> (callable, bad file, error class).
TOML = {"binary": "not a UTF-8 TOML file", "empty": "empty file", "directory": "is a directory"}
ENTRIES = {
    "campaign config (fleet --config)": dict(
        cli=lambda t, c: (["fleet", "--config", _bad(t / "c.toml", c), "--out", t / "out"], t / "c.toml"), msg=TOML),
    "campaign config (run --config)": dict(
        cli=lambda t, c: (["run", "--config", _bad(t / "c.toml", c), "--out", t / "out"], t / "c.toml"), msg=TOML),
    "pair file (validate --config)": dict(
        cli=lambda t, c: (["validate", "--config", _bad(t / "p.toml", c), "--out", t / "out"], t / "p.toml"),
        msg={**TOML, "directory": "is not a file"}),
    "pair file (rig --config)": dict(
        cli=lambda t, c: (["rig", "--config", _bad(t / "p.toml", c), "--out", t / "out" / "u.npz"], t / "p.toml"),
        msg={**TOML, "directory": "is not a file"}),
    "pair file (campaign.pair)": dict(
        cli=lambda t, c: (["fleet", "--config", _campaign(t, pair=_bad(t / "p.toml", c)), "--out", t / "out"],
                          t / "p.toml"), msg=TOML),
    "tolerance file (campaign.tolerances)": dict(
        cli=lambda t, c: (["fleet", "--config", _campaign(t, tolerances=_bad(t / "tol.toml", c)), "--out", t / "out"],
                          t / "tol.toml"), msg=TOML),
    "FMECA file (fmeca --file)": dict(
        cli=lambda t, c: (["fmeca", "--file", _bad(t / "f.toml", c)], t / "f.toml"), msg=TOML),
    "rig file (calibrate --rig)": dict(
        cli=lambda t, c: (["calibrate", "--rig", _bad(t / "r.npz", c), "--out", t / "out"], t / "r.npz"),
        msg={"binary": "not an npz rig file", "empty": "not an npz rig file", "directory": "is not a file"}),
    "rig truth (calibrate, <stem>.truth.json)": dict(
        cli=lambda t, c: (["calibrate", "--rig", _small_rig(t / "r.npz"), "--out", t / "out"],
                          _bad(t / "r.truth.json", c)),
        msg={"binary": "not a UTF-8 truth JSON file", "empty": "empty file", "directory": "is a directory"}),
    "calibration reference (calibrate --reference)": dict(
        cli=lambda t, c: (["calibrate", "--rig", _small_rig(t / "r.npz"), "--out", t / "out", "--reference",
                           _bad(t / "ref.json", c)], t / "ref.json"),
        msg={"binary": "not a UTF-8 calibration.json file", "empty": "empty file", "directory": "is a directory"}),
    "checkpoint folder (fleet --resume: campaign.json)": dict(
        cli=_resume_folder,
        msg={"binary": "not valid JSON", "empty": "not valid JSON", "directory": "not valid JSON"}),
    "campaign config (fleet.load_campaign)": dict(
        api=lambda t, c: ((lambda p: __import__("ehsa_jax").fleet.load_campaign(p)), _bad(t / "c.toml", c),
                          ConfigError), msg=TOML),
    "pair file (config.load_pair)": dict(
        api=lambda t, c: ((lambda p: __import__("ehsa_jax").config.load_pair(p)), _bad(t / "p.toml", c),
                          ConfigError), msg=TOML),
    "tolerance file (tolerances.load_tolerances)": dict(
        api=lambda t, c: ((lambda p: __import__("ehsa_jax").tolerances.load_tolerances(p)), _bad(t / "tol.toml", c),
                          ConfigError), msg=TOML),
    "rig file (rig.load_rig)": dict(
        api=lambda t, c: (RG.load_rig, _bad(t / "r.npz", c), RG.RigFileError),
        msg={"binary": "not an npz rig file", "empty": "not an npz rig file", "directory": "is a directory"}),
    "rig truth (rig.load_truth)": dict(
        api=lambda t, c: ((lambda p: RG.load_truth(t / "r.npz")), _bad(t / "r.truth.json", c), RG.RigFileError),
        msg={"binary": "not a UTF-8 truth JSON file", "empty": "empty file", "directory": "is a directory"}),
    "dataset (io.read_dataset)": dict(
        api=lambda t, c: (io.read_dataset, _bad(t / "d.h5", c), io.DatasetError),
        msg={"binary": "not a readable HDF5 file", "empty": "empty file", "directory": "is a directory"}),
    "checkpoint folder (io.restore_latest_intact)": dict(
        api=lambda t, c: ((lambda p: io.restore_latest_intact(p, {})), _bad_checkpoints(t / "ck", c),
                          io.CheckpointError),
        msg={"binary": "no intact checkpoint", "empty": "no intact checkpoint", "directory": "is a file"}),
}


def _bad_checkpoints(path: Path, case: str) -> Path:
    """A checkpoint folder whose one step is garbage (``binary``) or empty, or a file in its place."""
    if case == "directory":  # the converse: a file where the folder is expected
        path.write_bytes(BINARY)
        return path
    step = path / "2"
    step.mkdir(parents=True)
    if case == "binary":
        (step / "_CHECKPOINT_METADATA").write_bytes(BINARY)
    return path


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("entry", ENTRIES)
def test_bad_file_is_one_error_line_naming_it(entry, case, tmp_path, capsys, monkeypatch):
    spec = ENTRIES[entry]
    want = spec["msg"][case]
    if "api" in spec:
        fn, bad, error = spec["api"](tmp_path, case)
        with pytest.raises(error, match=want) as err:
            fn(bad)
        assert str(bad) in str(err.value)
        return
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # the CLI sets the device count there
    argv, bad = spec["cli"](tmp_path, case)
    before = _snapshot(tmp_path)
    argv = [str(a) for a in argv] + ([] if argv[0] == "fmeca" else ["--no-compile-cache"])
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse refuses the argument
        rc = exc.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert rc == 2 and "Traceback" not in err and len(lines) == 1, err
    assert str(bad) in lines[0] and want in lines[0], lines[0]
    assert _snapshot(tmp_path) == before  # nothing written (no lock file left behind either)
    assert not (tmp_path / "out").exists() or entry.startswith("checkpoint folder")


@pytest.mark.parametrize("sub", ["fleet", "fmeca"])
def test_binary_config_in_a_fresh_process_exits_2_without_traceback(tmp_path, sub):
    bad = tmp_path / "binary.toml"
    bad.write_bytes(BINARY)
    argv = ["fleet", "--config", bad, "--out", tmp_path / "out", "--no-compile-cache"] if sub == "fleet" else \
        ["fmeca", "--file", bad]
    proc = subprocess.run([sys.executable, "-m", "ehsa_jax.cli", *map(str, argv)], capture_output=True, text=True,
                          timeout=300, env=dict(os.environ))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip() == f"ehsa-jax {sub}: error: {bad}: not a UTF-8 TOML file"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("case", CASES)
def test_a_bad_finished_report_is_computed_again_and_a_directory_refused_before_the_run(case, tmp_path):
    """A seed's ``report/results.json`` is the run's own cache: a file that is not a readable report
    is computed again (and said so); a directory in its place, where the report could never be
    written, refuses the run before any campaign flies."""
    from ehsa_jax import report as R

    done = _bad(tmp_path / "seed" / "report" / "results.json", case)
    lines = []
    if case == "directory":
        with pytest.raises(ConfigError, match=f"{done}: is a directory"):
            R.finished_report(done, "abc", lines.append)
        with pytest.raises(ConfigError, match="is a directory"):
            R.run(SMALL, tmp_path / "seed", progress=False, figures=False, log=lines.append)
        assert sorted(p.name for p in (tmp_path / "seed").rglob("*")) == ["report", "results.json"]
    else:
        assert R.finished_report(done, "abc", lines.append) is None
        assert lines == [f"run: {done} is not a readable report: computed again"]
    done.unlink() if done.is_file() else done.rmdir()
    done.write_text('{"report_identity": "abc", "table": []}')
    assert R.finished_report(done, "abc") == {"report_identity": "abc", "table": []}
    assert R.finished_report(done, "other") is None
