"""A whole study (`ehsa-jax run --seeds`) killed outright (SIGKILL) at its dangerous instants, then
run again, ends with the reports of an uninterrupted run: every finished campaign and every
finished seed's report is reused, the rest computed again from what is complete (a seed's
report from its finished folds).

tests/data/study_small.toml (configs/quick.toml with two fault campaigns), two seeds, in fresh
processes sharing one persistent compilation cache. A run is killed either from outside, by the
test, when a file or a log line appears, or from inside, at one instant of one write, by
tests/kill_driver.py (in a checkpoint save before orbax commits it, in a dataset's HDF5 write, in an
atomic write of a report before its rename). The reports (each seed's and the pooled one) are
compared in full but for the wall times (``timings``, ``wall_s``), which no two runs share, and the
campaigns' datasets bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ehsa_jax import io
from ehsa_jax import lock as L

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "tests" / "data" / "study_small.toml"
CACHE = ROOT / ".pytest_cache" / "jax-cli"
DRIVER = ROOT / "tests" / "kill_driver.py"
SEEDS = "7,8"


def _argv(out: Path) -> list[str]:
    return ["run", "--config", str(STUDY), "--out", str(out), "--seeds", SEEDS, "--no-progress", "--no-figures",
            "--host-devices", "2", "--cache-dir", str(CACHE)]


def _env():
    return {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}


def _untimed(x):
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in ("timings", "wall_s")}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _reports(out: Path) -> dict:
    return {str(p.relative_to(out)): _untimed(json.loads(p.read_text())) for p in sorted(out.rglob("results.json"))}


def _datasets(out: Path) -> dict[str, io.Dataset]:
    return {str(p.relative_to(out)): io.read_dataset(p) for p in sorted(out.rglob("dataset.h5"))}


def _committed_checkpoint(folder: Path) -> bool:
    return folder.is_dir() and any(p.is_dir() and p.name.isdigit() for p in folder.iterdir())


def _second_seeds_report_started(out: Path, log: str) -> bool:
    line = "run: " + str(STUDY) + " (config"
    return log.count(line) >= 2 and "fold aircraft" in log.split(line)[-1]


CRACK_7 = Path("seed_7/fleet/faults/crack")
KILLS = {
    # name: (hook of tests/kill_driver.py or None, the outside trigger (out, log) -> bool or None,
    #        paths the killed run must have left, paths it must not have written)
    "from outside, at the first committed checkpoint of the first seed's crack campaign": (
        None, lambda out, log: _committed_checkpoint(out / CRACK_7 / "checkpoints"),
        ["seed_7/fleet/dataset.h5"], [str(CRACK_7 / "dataset.h5"), "seed_7/report/results.json"]),
    "inside a checkpoint write of the first seed's jet-pipe campaign": (
        "checkpoint:seed_7/fleet/faults/jet_pipe/checkpoints/8", None,
        [str(CRACK_7 / "dataset.h5"), "seed_7/fleet/faults/jet_pipe/checkpoints/8.orbax-checkpoint-tmp*"],
        ["seed_7/fleet/faults/jet_pipe/dataset.h5"]),
    "inside the dataset write of the second seed's crack campaign": (
        "dataset:seed_8/fleet/faults/crack/dataset.h5", None,
        ["seed_7/report/results.json", "seed_8/fleet/faults/crack/.dataset.tmp-*.h5"],
        ["seed_8/fleet/faults/crack/dataset.h5"]),
    "from outside, during the second seed's report": (
        None, _second_seeds_report_started, ["seed_7/report/results.json", "seed_8/report/folds/fold_0.pkl"],
        ["seed_8/report/results.json"]),
    "inside the second seed's results.json write": (
        "write:seed_8/report/results.json", None, ["seed_7/report/results.json", "seed_8/report/.results.tmp-*.json"],
        ["seed_8/report/results.json"]),
    "inside the pooled results.json write": (
        "write:report/results.json", None, ["seed_8/report/results.md", "report/.results.tmp-*.json"],
        ["report/results.json"]),
}


def _killed(out: Path, hook: str | None, trigger, log: Path, timeout: float = 1800.0) -> int:
    """Run the study with the kill ``hook`` (inside) or SIGKILL it when ``trigger`` holds (outside); the exit status."""
    cmd = [sys.executable, str(DRIVER), hook, str(out), *_argv(out)] if hook else \
        [sys.executable, "-m", "ehsa_jax.cli", *_argv(out)]
    with open(log, "w") as f, subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=_env()) as proc:
        t0 = time.monotonic()
        while trigger is not None and proc.poll() is None and time.monotonic() - t0 < timeout:
            if trigger(out, log.read_text()):
                proc.send_signal(signal.SIGKILL)
                break
            time.sleep(0.01)
        proc.wait(timeout=timeout)
        return proc.returncode


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted") / "out"
    proc = subprocess.run([sys.executable, "-m", "ehsa_jax.cli", *_argv(out)], capture_output=True, text=True,
                          timeout=3600, env=_env())
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return _reports(out), _datasets(out)


@pytest.mark.slow
@pytest.mark.parametrize("where", list(KILLS))
def test_a_study_killed_then_run_again_gives_the_uninterrupted_reports(uninterrupted, where, tmp_path):
    hook, trigger, left, absent = KILLS[where]
    out, log = tmp_path / "out", tmp_path / "log.txt"
    code = _killed(out, hook, trigger, log)
    assert code == -signal.SIGKILL, log.read_text()[-3000:]
    found = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    for pattern in left:
        assert list(out.glob(pattern)), (pattern, found)
    for path in absent:
        assert not (out / path).exists(), (path, found)
    again = subprocess.run([sys.executable, "-m", "ehsa_jax.cli", *_argv(out)], capture_output=True, text=True,
                           timeout=3600, env=_env())
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "taking over the lock of process" in again.stderr
    if (out / "seed_7/report/results.json").exists() and "seed_7/report/results.json" in left:
        assert "is finished with this configuration, seed and code: reused" in again.stdout
    if "seed_8/report/folds/fold_0.pkl" in left:
        assert "(finished before: read from" in again.stdout
    assert not (out / L.LOCK_NAME).exists() and not [p for p in out.rglob(f"*{io.TEMPORARY_TAG}*")]
    assert not list(out.rglob("report/folds")), "a finished report keeps no folds"
    reports, datasets = uninterrupted
    assert _reports(out) == reports
    got = _datasets(out)
    assert sorted(got) == sorted(datasets) and all(io.datasets_equal(got[k], datasets[k]) for k in datasets)
