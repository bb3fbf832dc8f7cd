"""One writer per output folder (`ehsa_jax.lock`): a second writer is refused before it writes, a lock
left by a killed run is taken over, the lock is gone after a normal end and after an error."""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from ehsa_jax import cli, io
from ehsa_jax import lock as L

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "data" / "small_campaign.toml"

HOLD_AND_DIE = textwrap.dedent("""
    import os, signal, sys
    from ehsa_jax.lock import FolderLock
    FolderLock(sys.argv[1], "ehsa-jax fleet").acquire()
    open(os.path.join(sys.argv[1], f".dataset.tmp-{os.getpid()}-0bad.h5"), "wb").write(b"half")
    os.kill(os.getpid(), signal.SIGKILL)  # as a run killed mid-write would
""")


def _killed_holder(folder: Path) -> int:
    """A process that takes the lock of ``folder``, starts a write and is SIGKILLed; returns its pid."""
    proc = subprocess.run([sys.executable, "-c", HOLD_AND_DIE, str(folder)], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ))
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    rec = json.loads((folder / L.LOCK_NAME).read_text())
    assert not L.pid_alive(rec["pid"])
    return rec["pid"]


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_second_writer_is_refused_and_the_lock_released_on_exit(tmp_path):
    folder = tmp_path / "out"
    with L.FolderLock(folder, "ehsa-jax fleet") as held:
        rec = json.loads(held.path.read_text())
        assert rec["pid"] == os.getpid() and rec["host"] == socket.gethostname() and held.previous is None
        with pytest.raises(L.FolderInUseError, match=rf"{folder} is in use by process {os.getpid()} \(ehsa-jax fleet"):
            L.FolderLock(folder).acquire()
        assert json.loads(held.path.read_text()) == rec  # the refused writer changed nothing
    assert not (folder / L.LOCK_NAME).exists() and folder.is_dir()
    with L.FolderLock(folder) as again:  # free again
        assert again.previous is None


@pytest.mark.parametrize("exc", [ValueError("bad"), KeyboardInterrupt()], ids=["error", "interrupt"])
def test_the_lock_is_released_after_an_error(tmp_path, exc):
    with pytest.raises(type(exc)):
        with L.FolderLock(tmp_path):
            raise exc
    assert not (tmp_path / L.LOCK_NAME).exists()
    L.FolderLock(tmp_path).acquire().release()


def test_a_lock_left_by_a_killed_process_is_taken_over(tmp_path):
    folder = tmp_path / "out"
    dead = _killed_holder(folder)
    with L.FolderLock(folder) as held:
        assert held.previous["pid"] == dead and held.previous["command"] == "ehsa-jax fleet"
        assert json.loads(held.path.read_text())["pid"] == os.getpid()
    assert not (folder / L.LOCK_NAME).exists()


def test_without_flock_the_recorded_holder_decides(tmp_path, monkeypatch):
    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(L.fcntl, "flock", no_flock)
    folder = tmp_path / "out"
    with L.FolderLock(folder) as held:
        assert held.previous is None
    dead = _killed_holder(folder)  # its record stays behind
    with L.FolderLock(folder) as held:
        assert held.previous["pid"] == dead
        path = held.path
    for holder, refused in (({"pid": os.getppid(), "host": socket.gethostname()}, True),
                            ({"pid": 1, "host": "another-host"}, True),
                            ({"pid": dead, "host": socket.gethostname()}, False)):
        path.write_text(json.dumps(holder))
        if refused:
            with pytest.raises(L.FolderInUseError, match=rf"in use by process {holder['pid']}"):
                L.FolderLock(folder).acquire()
        else:
            L.FolderLock(folder).acquire().release()


# ------------------------------------------------------------------------------------------
# Through the command line


def _cli_error(capsys, argv):
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    return rc, lines[0]


def _small_rig(path: Path) -> Path:
    import numpy as np

    from ehsa_jax import rig as RG

    n = 20
    RG.save_rig(path, RG.RigData({c: np.zeros((1, n, 2)) for c in RG.CHANNELS}, np.zeros((1, n)),
                                 np.zeros((1, n, 2)), np.array([False]), np.zeros(1, np.int64), np.zeros(1),
                                 dict(format=RG.FORMAT, tests=["sine_small"], rate_hz=1000.0,
                                      sigma={c: 1.0 for c in RG.CHANNELS})))
    return path


@pytest.mark.parametrize("sub, locked", [("fleet", "out"), ("run", "out"), ("run", "out/fleet"), ("validate", "out"),
                                          ("calibrate", "out")])
def test_every_subcommand_with_an_output_folder_is_refused_on_a_locked_folder(tmp_path, capsys, monkeypatch, sub,
                                                                             locked):
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # the CLI sets the device count there
    out = tmp_path / "out"
    argv = {"fleet": ["fleet", "--config", SMALL, "--no-progress"], "run": ["run", "--config", SMALL],
            "validate": ["validate"], "calibrate": ["calibrate", "--rig", _small_rig(tmp_path / "r.npz")]}[sub]
    folder = tmp_path / locked
    with L.FolderLock(folder, "ehsa-jax other") as held:
        record = held.path.read_text()
        (folder / "results.json").write_text("{}")
        before = _snapshot(tmp_path)
        rc, line = _cli_error(capsys, [*argv, "--out", out, "--no-compile-cache"])
        assert rc == 2 and f"error: {folder} is in use by process {os.getpid()} (ehsa-jax other" in line
        assert _snapshot(tmp_path) == before and held.path.read_text() == record
    assert not any(p.name == L.LOCK_NAME for p in tmp_path.rglob("*"))  # and none of the refused one's


def _fake_validation(params, key, out_dir, **kw):
    return dict(checks={"step_small_time_constant_s": {"value": 0.04, "target": [0.025, 0.06], "pass": True}},
                all_pass=True, wall_s=0.0)


@pytest.mark.parametrize("outcome", ["ok", "error", "interrupt"])
def test_the_cli_lock_is_gone_after_a_normal_end_an_error_and_an_interrupt(tmp_path, capsys, monkeypatch, outcome):
    from ehsa_jax import validate

    seen = []

    def run(params, key, out_dir, **kw):
        seen.append(json.loads((Path(out_dir) / L.LOCK_NAME).read_text()))  # held while the work runs
        if outcome == "error":
            raise RuntimeError("a bug")
        if outcome == "interrupt":
            raise KeyboardInterrupt
        return _fake_validation(params, key, out_dir)

    monkeypatch.setattr(validate, "run", run)
    argv = ["validate", "--out", str(tmp_path / "out"), "--no-compile-cache"]
    if outcome == "ok":
        assert cli.main(argv) == 0
    else:
        with pytest.raises(RuntimeError if outcome == "error" else KeyboardInterrupt):
            cli.main(argv)
    assert seen[0]["pid"] == os.getpid() and seen[0]["command"] == "ehsa-jax validate"
    assert not (tmp_path / "out" / L.LOCK_NAME).exists()


def test_the_cli_takes_over_a_killed_runs_lock_and_clears_its_temporaries(tmp_path, capsys, monkeypatch):
    from ehsa_jax import validate

    folder = tmp_path / "out"
    dead = _killed_holder(folder)
    assert (folder / f".dataset.tmp-{dead}-0bad.h5").exists()
    monkeypatch.setattr(validate, "run", _fake_validation)
    assert cli.main(["validate", "--out", str(folder), "--no-compile-cache"]) == 0
    err = capsys.readouterr().err
    assert f"taking over the lock of process {dead} (ehsa-jax fleet)" in err and "error:" not in err
    assert sorted(p.name for p in folder.iterdir()) == []  # its temporary removed, our lock released


def test_a_second_fleet_process_exits_2_before_touching_the_folder(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "dataset.h5").write_bytes(b"the first run's")
    with L.FolderLock(folder, "ehsa-jax fleet"):
        before = _snapshot(folder)
        proc = subprocess.run([sys.executable, "-m", "ehsa_jax.cli", "fleet", "--config", str(SMALL), "--out",
                               str(folder), "--no-progress", "--no-compile-cache"], capture_output=True, text=True,
                              timeout=300, env=dict(os.environ))
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert proc.stderr.strip().startswith(f"ehsa-jax fleet: error: {folder} is in use by process {os.getpid()}")
        assert len(proc.stderr.strip().splitlines()) == 1 and "compiling" not in proc.stdout
        assert _snapshot(folder) == before


def test_remove_temporaries_only_takes_the_dead_writers(tmp_path):
    mine = io.temporary_path(tmp_path / "sub" / "a.h5", pid=4242)
    other = io.temporary_path(tmp_path / "b.json", pid=4243)
    for p in (mine, other):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    assert io.remove_temporaries(tmp_path, 4242) == [mine] and not mine.exists() and other.exists()


def test_the_processes_of_one_run_are_one_writer(tmp_path):
    """Two processes of one multi-process ``ehsa-jax fleet`` on a folder that another command holds:
    process 0 is refused, tells process 1, and both exit 2 with its message before writing."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    folder = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    with L.FolderLock(folder, "ehsa-jax other"):
        before = _snapshot(tmp_path)
        procs = [subprocess.Popen([sys.executable, "-m", "ehsa_jax.cli", "fleet", "--config", str(SMALL), "--out",
                                   str(folder), "--no-progress", "--no-compile-cache", "--host-devices", "1",
                                   "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
                 for i in range(2)]
        outs = [p.communicate(timeout=300) for p in procs]
        for p, (out, err) in zip(procs, outs):
            lines = [ln for ln in err.splitlines() if "error:" in ln]
            assert p.returncode == 2 and len(lines) == 1, err[-3000:]
            assert f"error: {folder} is in use by process {os.getpid()} (ehsa-jax other" in lines[0]
        assert _snapshot(tmp_path) == before
