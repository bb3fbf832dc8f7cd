"""A whole study (`ehsa-jax run --seeds`) killed outright (SIGKILL) during a fault campaign and
during a seed's report, then run again, ends with the reports of an uninterrupted run: every
finished campaign and every finished seed's report is reused, the rest computed again.

tests/data/study_small.toml (configs/quick.toml with two fault campaigns), two seeds, in fresh
processes sharing one persistent compilation cache. The reports are compared in full but for the
wall times (``timings``, ``wall_s``), which no two runs share.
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

from ehsa_jax import lock as L

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "tests" / "data" / "study_small.toml"
CACHE = ROOT / ".pytest_cache" / "jax-cli"
SEEDS = "7,8"


def _argv(out: Path) -> list[str]:
    return [sys.executable, "-m", "ehsa_jax.cli", "run", "--config", str(STUDY), "--out", str(out), "--seeds", SEEDS,
            "--no-progress", "--no-figures", "--host-devices", "2", "--cache-dir", str(CACHE)]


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


def _kill_when(out: Path, line: str, log: Path, timeout: float = 1800.0) -> int:
    """Run the study and SIGKILL it as soon as its output holds ``line``; the exit status."""
    with open(log, "w") as f, subprocess.Popen(_argv(out), stdout=f, stderr=subprocess.STDOUT, env=_env()) as proc:
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < timeout:
            if line in log.read_text():
                proc.send_signal(signal.SIGKILL)
                break
            time.sleep(0.05)
        proc.wait(timeout=120)
        return proc.returncode


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted") / "out"
    proc = subprocess.run(_argv(out), capture_output=True, text=True, timeout=3600, env=_env())
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return _reports(out)


@pytest.mark.slow
@pytest.mark.parametrize("where, line", [
    ("during the first seed's crack campaign", "crack: "),
    ("during the second seed's report", "run: " + str(STUDY) + " (config"),
])
def test_a_study_killed_then_run_again_gives_the_uninterrupted_reports(uninterrupted, where, line, tmp_path):
    out = tmp_path / "out"
    if "second" in where:  # the second seed's "run:" line: the first seed's report is finished
        def second(text):
            return text.count(line) >= 2 and "fold aircraft" in text.split(line)[-1]
        with open(tmp_path / "log.txt", "w") as f, subprocess.Popen(_argv(out), stdout=f, stderr=subprocess.STDOUT,
                                                                     env=_env()) as proc:
            t0 = time.monotonic()
            while proc.poll() is None and time.monotonic() - t0 < 3600:
                if second((tmp_path / "log.txt").read_text()):
                    proc.send_signal(signal.SIGKILL)
                    break
                time.sleep(0.05)
            proc.wait(timeout=120)
            code = proc.returncode
        assert (out / "seed_7" / "report" / "results.json").is_file()
        assert not (out / "seed_8" / "report" / "results.json").exists()
    else:
        code = _kill_when(out, line, tmp_path / "log.txt")
        assert not (out / "seed_7" / "report" / "results.json").exists()
    assert code == -signal.SIGKILL, (tmp_path / "log.txt").read_text()[-3000:]
    again = subprocess.run(_argv(out), capture_output=True, text=True, timeout=3600, env=_env())
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    if "second" in where:
        assert "is finished with this configuration, seed and code: reused" in again.stdout
    assert not (out / L.LOCK_NAME).exists()
    assert _reports(out) == uninterrupted
