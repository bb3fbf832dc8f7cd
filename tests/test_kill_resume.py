"""A fleet campaign killed outright (SIGKILL) while it writes a checkpoint or a dataset, then resumed
with ``--resume``, gives the datasets of an uninterrupted run, bit for bit.

Each run is ``ehsa-jax fleet`` on tests/data/small_campaign.toml in a fresh process. The kill point
is set by a driver (tests/kill_driver.py) that monkeypatches the writer inside that process and
SIGKILLs it there: in a checkpoint save, after every file of the step is written and before orbax
commits it (renames its temporary folder); in a dataset write, after the first blocks of the HDF5
file. The last variant is
killed from outside, by the test, as soon as a checkpoint's temporary folder appears. The reference
is an uninterrupted run of the same configuration in its own process (for the one variant of the
default suite, the dataset that the killed run, uninterrupted until then, was about to write). The
processes share one persistent compilation cache (``.pytest_cache/jax-cli``): the first run
compiles, the others read it.
"""

from __future__ import annotations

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
SMALL = ROOT / "tests" / "data" / "small_campaign.toml"
CACHE = ROOT / ".pytest_cache" / "jax-cli"

DRIVER = ROOT / "tests" / "kill_driver.py"


def _argv(config: Path, out: Path, *extra) -> list[str]:
    return ["fleet", "--config", str(config), "--out", str(out), "--no-progress", "--host-devices", "2",
            "--cache-dir", str(CACHE), *extra]


def _env():
    return {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}


def _fleet(config: Path, out: Path, *extra, hook: str | None = None, timeout=900) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(DRIVER), hook, str(out), *_argv(config, out, *extra)] if hook else \
        [sys.executable, "-m", "ehsa_jax.cli", *_argv(config, out, *extra)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_env())


def _datasets(out: Path) -> dict[str, io.Dataset]:
    return {str(p.relative_to(out)): io.read_dataset(p) for p in sorted(out.rglob("dataset.h5"))}


@pytest.fixture(scope="module")
def configs(tmp_path_factory):
    """The small campaign, and its healthy campaign alone (absolute pair path: the files live elsewhere)."""
    d = tmp_path_factory.mktemp("configs")
    text = SMALL.read_text().replace('pair = "../../configs/nominal.toml"', f'pair = "{ROOT / "configs" / "nominal.toml"}"')
    full, healthy = d / "small.toml", d / "healthy.toml"
    full.write_text(text)
    healthy.write_text(text[:text.index("[faults]")])
    return {"full": full, "healthy": healthy}


@pytest.fixture(scope="module")
def reference(configs, tmp_path_factory):
    """The uninterrupted runs' datasets, per configuration (run on first use)."""
    done: dict[str, dict[str, io.Dataset]] = {}

    def get(name):
        if name not in done:
            out = tmp_path_factory.mktemp(f"reference-{name}") / "out"
            proc = _fleet(configs[name], out)
            assert proc.returncode == 0, proc.stderr[-3000:]
            done[name] = _datasets(out)
        return done[name]

    return get


def _killed_then_resumed(config: Path, out: Path, hook: str, left: list[str]):
    """Run with the kill ``hook``, check it died there (the ``left`` paths exist: what it left), then resume."""
    proc = _fleet(config, out, hook=hook)
    assert proc.returncode == -signal.SIGKILL, (proc.returncode, proc.stderr[-3000:])
    assert (out / L.LOCK_NAME).exists()  # the killed run's lock, left behind
    for pattern in left:
        assert list(out.glob(pattern)), (pattern, sorted(str(p.relative_to(out)) for p in out.rglob("*")))
    resumed = _fleet(config, out, "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "taking over the lock of process" in resumed.stderr
    assert not (out / L.LOCK_NAME).exists() and not [p for p in out.rglob(f"*{io.TEMPORARY_TAG}*")]
    return resumed


KILLS = {
    # name: (configuration, kill hook, what the killed run left, {timings.json: flight the resume restored})
    # healthy campaign, 2 chunks of 2 flights, checkpoints at flights 2 and 4
    "healthy: checkpoint 4 being written": (
        "healthy", "checkpoint:checkpoints/4", ["checkpoints/2", "checkpoints/4.orbax-checkpoint-tmp*"],
        {"timings.json": 2}),
    "healthy: dataset.h5 being written": (
        "healthy", "dataset:dataset.h5", ["checkpoints/4", ".dataset.tmp-*.h5"], {"timings.json": 4}),
    # the fault campaign (demagnetization, 4 flights until its aircraft fails), after the healthy one
    "fault campaign: checkpoint 4 being written": (
        "full", "checkpoint:faults/demag/checkpoints/4",
        ["dataset.h5", "faults/demag/checkpoints/2", "faults/demag/checkpoints/4.orbax-checkpoint-tmp*"],
        {"timings.json": 4, "faults/demag/timings.json": 2}),
    "fault campaign: dataset.h5 being written": (
        "full", "dataset:faults/demag/dataset.h5", ["dataset.h5", "faults/demag/.dataset.tmp-*.h5"],
        {"timings.json": 4, "faults/demag/timings.json": 4}),
}
FAST = ("healthy: dataset.h5 being written",)
"""In the default suite: its reference is the dataset the killed run was about to write (everything
before the write uninterrupted), which the driver keeps, so that it costs two runs, not three."""


@pytest.mark.parametrize("name", [pytest.param(k, marks=() if k in FAST else pytest.mark.slow) for k in KILLS])
def test_a_run_killed_while_writing_resumes_to_the_uninterrupted_datasets(name, configs, reference, tmp_path):
    import json

    which, hook, left, restored = KILLS[name]
    out = tmp_path / "out"
    _killed_then_resumed(configs[which], out, hook, left)
    for path, step in restored.items():
        assert json.loads((out / path).read_text())["resumed_from"] == step, path
    got = _datasets(out)
    if name in FAST:
        want = {hook.split(":")[1]: io.read_dataset(tmp_path / "uninterrupted-dataset.h5")}
    else:
        want = reference(which)
    assert sorted(got) == sorted(want)
    for k in want:
        assert io.datasets_equal(got[k], want[k]), k


@pytest.mark.slow
def test_a_run_killed_from_outside_during_a_checkpoint_resumes_to_the_uninterrupted_datasets(configs, reference,
                                                                                             tmp_path):
    """SIGKILL from the test as soon as the first temporary checkpoint folder of the fault campaign
    appears (somewhere in its save), then ``--resume``."""
    out = tmp_path / "out"
    ckpt = out / "faults" / "demag" / "checkpoints"
    with open(tmp_path / "stderr.txt", "w") as err, \
            subprocess.Popen([sys.executable, "-m", "ehsa_jax.cli", *_argv(configs["full"], out)],
                             stdout=subprocess.DEVNULL, stderr=err, env=_env()) as proc:
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 900:
            if ckpt.is_dir() and any(p.name.endswith(".orbax-checkpoint-tmp") for p in ckpt.iterdir()):
                proc.send_signal(signal.SIGKILL)
                break
            time.sleep(0.002)
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, (tmp_path / "stderr.txt").read_text()[-3000:]
    assert not (out / "faults" / "demag" / "dataset.h5").exists()  # killed before the campaign's end
    resumed = _fleet(configs["full"], out, "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert not (out / L.LOCK_NAME).exists() and not [p for p in out.rglob(f"*{io.TEMPORARY_TAG}*")]
    got, want = _datasets(out), reference("full")
    assert sorted(got) == sorted(want) and all(io.datasets_equal(got[k], want[k]) for k in want)
