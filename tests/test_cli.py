"""The `ehsa-jax` command line: the registry, help texts, user errors (exit 2, one line, no traceback)
before any work, the host device count, the persistent compilation cache, the t quantile of the
reference discrepancy."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehsa_jax import cli
from ehsa_jax import rig as RG
from ehsa_jax.cli import _common
from ehsa_jax.cli.calibrate import t_quantile

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args, env=None, timeout=300):
    """Run ``python -m ehsa_jax.cli ARGS`` in a fresh process (its own JAX start-up)."""
    env = dict(os.environ if env is None else env)
    return subprocess.run([sys.executable, "-m", "ehsa_jax.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=timeout)


def _small_rig(path, rate_hz=1000.0, n_ticks=20):
    """A well-formed rig file (zeros) of one test."""
    data = RG.RigData({c: np.zeros((1, n_ticks, 2)) for c in RG.CHANNELS}, np.zeros((1, n_ticks)),
                      np.zeros((1, n_ticks, 2)), np.array([False]), np.zeros(1, np.int64), np.zeros(1),
                      dict(format=RG.FORMAT, tests=["sine_small"], rate_hz=rate_hz,
                           sigma={c: 1.0 for c in RG.CHANNELS}))
    RG.save_rig(path, data)
    return path


def _error(capsys, argv, *, code=2):
    """Run ``main(argv)`` in-process, expect exit ``code`` and a one-line ``error:`` on stderr; return it.

    The compilation cache stays off: this process's JAX configuration is shared with other tests.
    """
    argv = [str(a) for a in argv] + ([] if argv[0] == "bench" else ["--no-compile-cache"])
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse rejects an argument
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == code, (rc, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    return lines[0]


# ------------------------------------------------------------------------------------------
# Registry and help


def test_registry_builds_every_subcommand_with_help_and_defaults():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert list(sub.choices) == [row.name for row in cli.SUBCOMMANDS] == ["run", "validate", "fleet", "calibrate", "rig",
                                                                             "bench", "fmeca"]
    for name, p in sub.choices.items():
        assert isinstance(p.formatter_class, type) and issubclass(p.formatter_class, argparse.ArgumentDefaultsHelpFormatter)
        for action in p._actions:
            if action.dest == "help":
                continue
            assert action.help, f"{name} {action.option_strings} has no help"
        text = p.format_help()
        assert "(default:" in text
        if name not in ("bench", "fmeca"):  # these two compile nothing
            assert "--cache-dir" in text and "--no-compile-cache" in text


def test_import_and_help_do_not_import_jax():
    code = "import sys; import ehsa_jax, ehsa_jax.cli; ehsa_jax.cli.build_parser(); print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_package_exports_names_and_keeps_simulate_a_module():
    import types

    import ehsa_jax

    for name in ehsa_jax.__all__:
        value = getattr(ehsa_jax, name)
        assert not isinstance(value, types.ModuleType), name
    assert isinstance(ehsa_jax.simulate, types.ModuleType)
    assert ehsa_jax.simulate_batch is ehsa_jax.simulate.simulate_batch
    assert ehsa_jax.fleet.run_campaign is ehsa_jax.run_campaign
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        ehsa_jax.not_a_name  # noqa: B018


# ------------------------------------------------------------------------------------------
# User errors: exit 2, one line naming the field or file, the value and what is allowed


def test_calibrate_refuses_bad_sampler_sizes_before_any_work(tmp_path, capsys):
    rig = _small_rig(tmp_path / "ok.npz")
    out = tmp_path / "o"
    line = _error(capsys, ["calibrate", "--rig", rig, "--out", out, "--chains", "1"])
    assert "--chains" in line and "1" in line and ">= 2" in line and "R-hat" in line
    line = _error(capsys, ["calibrate", "--rig", rig, "--out", out, "--starts", "0"])
    assert "--starts" in line and ">= 1" in line
    line = _error(capsys, ["calibrate", "--rig", rig, "--out", out, "--samples", "x"])
    assert "--samples" in line and "'x' is not an integer" in line
    assert not out.exists()


def test_calibrate_rig_file_errors(tmp_path, capsys):
    out = tmp_path / "o"
    line = _error(capsys, ["calibrate", "--rig", tmp_path / "none.npz", "--out", out])
    assert "file not found" in line and "none.npz" in line
    (tmp_path / "junk.npz").write_text("junk")
    line = _error(capsys, ["calibrate", "--rig", tmp_path / "junk.npz", "--out", out])
    assert "not an npz rig file" in line and "pickled" not in line
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    line = _error(capsys, ["calibrate", "--rig", tmp_path / "other.npz", "--out", out])
    assert "missing array" in line and "other.npz" in line
    slow = _small_rig(tmp_path / "500hz.npz", rate_hz=500.0)
    line = _error(capsys, ["calibrate", "--rig", slow, "--out", out])
    assert "500 Hz" in line and "1000 Hz" in line and "rate_hz" in line
    ok = _small_rig(tmp_path / "ok.npz")
    line = _error(capsys, ["calibrate", "--rig", ok, "--out", out, "--params", "actuator[0].metering.cd,actuator[0].metering.nope"])
    assert "unknown parameter path 'actuator[0].metering.nope'" in line
    line = _error(capsys, ["calibrate", "--rig", ok, "--out", out, "--tests", "sine_small,nope"])
    assert "unknown rig test 'nope'" in line
    line = _error(capsys, ["calibrate", "--rig", ok, "--out", out, "--reference", tmp_path / "ref.json"])
    assert "--reference" in line and "ref.json" in line
    assert not out.exists()


def test_validate_fleet_rig_bench_user_errors(tmp_path, capsys):
    line = _error(capsys, ["validate", "--config", tmp_path / "missing.toml", "--out", tmp_path / "v"])
    assert "missing.toml" in line and "file not found" in line
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "configs" / "nominal.toml").read_text().replace("[fluid]", "[fluid]\nnot_a_key = 1.0", 1))
    line = _error(capsys, ["validate", "--config", bad, "--out", tmp_path / "v"])
    assert "not_a_key" in line
    line = _error(capsys, ["fleet", "--config", "no_such_campaign", "--out", tmp_path / "f"])
    assert "no_such_campaign" in line and "paper" in line and "quick" in line
    camp = tmp_path / "camp.toml"
    camp.write_text((ROOT / "configs" / "quick.toml").read_text().replace("aircraft = 6", "aircraft = 0", 1)
                    .replace('pair = "nominal.toml"', f'pair = "{ROOT / "configs" / "nominal.toml"}"'))
    line = _error(capsys, ["fleet", "--config", camp, "--out", tmp_path / "f"])
    assert "campaign.aircraft = 0" in line
    line = _error(capsys, ["rig", "--out", tmp_path / "unit.txt"])
    assert "unit.txt" in line and ".npz" in line
    line = _error(capsys, ["rig", "--out", tmp_path / "u.npz", "--tests", "chirp,nope"])
    assert "nope" in line and "sine_small" in line
    line = _error(capsys, ["rig", "--out", tmp_path / "u.npz", "--duration", "0.005"])
    assert "--duration" in line and "at least 10" in line
    line = _error(capsys, ["rig", "--out", tmp_path / "u.npz", "--duration", "-1"])
    assert "--duration" in line and "out of range" in line
    line = _error(capsys, ["rig", "--out", tmp_path / "u.npz", "--params", "actuator[0].spool.nope"])
    assert "actuator[0].spool.nope" in line and "no field" in line
    line = _error(capsys, ["bench", "--only", "simulator,nope"])
    assert "nope" in line and "particle_filter" in line
    assert not (tmp_path / "u.npz").exists() and not (tmp_path / "f").exists()


def test_bench_runs_the_shipped_driver_with_the_chosen_sections(tmp_path, capsys, monkeypatch):
    from ehsa_jax.cli import bench

    assert (bench.experiments_dir() / "benchmark.py").is_file()
    fake = tmp_path / "experiments"
    fake.mkdir()
    (fake / "benchmark.py").write_text(
        "SECTIONS = {'simulator': 0, 'campaign': 0, 'particle_filter': 0}\n"
        "def main(argv):\n    print('ARGV', argv)\n")
    monkeypatch.setattr(bench, "experiments_dir", lambda: fake)
    assert cli.main(["bench", "--only", "campaign,simulator", "--quick"]) == 0
    assert "ARGV ['--only', 'campaign,simulator', '--quick']" in capsys.readouterr().out
    line = _error(capsys, ["bench", "--only", "calibration"])
    assert "'calibration'" in line and "particle_filter" in line


def test_user_error_in_a_fresh_process_has_no_traceback(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"\x80\x04junk")  # starts like a pickle
    proc = _cli("calibrate", "--rig", tmp_path / "junk.npz")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "error: argument --rig:" in proc.stderr and "not an npz rig file" in proc.stderr


def test_non_finite_results_exit_3(tmp_path, capsys, monkeypatch):
    from ehsa_jax import validate

    def run(params, key, out_dir, **kw):  # a validation whose simulation diverged
        checks = {"step_small_time_constant_s": dict(value=float("nan"), target=[0.025, 0.06], passed=False),
                  "sv_bandwidth_minus3dB_hz": dict(value=150.0, target=[100.0, 200.0], passed=True)}
        return dict(checks={k: dict(c, **{"pass": c.pop("passed")}) for k, c in checks.items()}, all_pass=False,
                    wall_s=0.0)

    monkeypatch.setattr(validate, "run", run)
    rc = cli.main(["validate", "--out", str(tmp_path), "--no-compile-cache"])
    captured = capsys.readouterr()
    assert rc == _common.NON_FINITE == 3
    assert "non-finite" in captured.err and "step_small_time_constant_s" in captured.err
    assert _common.non_finite({"a": 1.0, "b": float("inf"), "c": float("nan")}) == ["b", "c"]


def test_t_quantile_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 3, 4, 5, 9, 30):
        for p in (0.5, 0.9, 0.975, 0.995):
            assert t_quantile(p, df) == pytest.approx(stats.t.ppf(p, df), rel=1e-9, abs=1e-12), (p, df)
    with pytest.raises(ValueError, match="integer df"):
        t_quantile(0.975, 0)


# ------------------------------------------------------------------------------------------
# JAX start-up


def test_host_devices_sets_the_device_count_before_jax_starts():
    code = ("import argparse; from ehsa_jax.cli import _common as C; "
            "jax = C.start_jax(argparse.Namespace(host_devices=2, no_compile_cache=True)); "
            "print(jax.device_count(), jax.default_backend())")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=5", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2", "cpu"]  # the option wins over XLA_FLAGS


def test_host_devices_mismatch_is_a_user_error(tmp_path, capsys, monkeypatch):
    import jax

    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # restored after the test
    n = jax.device_count()  # the backend of this process is up: the count can no longer change
    line = _error(capsys, ["fleet", "--config", "quick", "--out", tmp_path / "f", "--host-devices", n + 3])
    assert f"--host-devices {n + 3}" in line and f"JAX has {n} cpu device(s)" in line
    assert not (tmp_path / "f").exists()


def test_compile_cache_options(tmp_path, monkeypatch):
    code = ("import argparse, sys; from pathlib import Path; from ehsa_jax.cli import _common as C; "
            "jax = C.start_jax(argparse.Namespace(cache_dir=Path(sys.argv[1]), no_compile_cache=False)); "
            "print(jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "c")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    folder, min_s = out.stdout.split()
    assert folder == str(tmp_path / "c") and (tmp_path / "c").is_dir() and float(min_s) <= 1.0
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _common.default_cache_dir() == tmp_path / "xdg" / "ehsa_jax" / "jax_cache"
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(_common.CliError, match="--cache-dir"):
        _common.start_jax(argparse.Namespace(cache_dir=blocked / "sub", no_compile_cache=False))
    # An unusable default folder only turns the cache off, with a warning.
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
    code = ("import argparse; from ehsa_jax.cli import _common as C; "
            "jax = C.start_jax(argparse.Namespace(cache_dir=C.default_cache_dir(), no_compile_cache=False)); "
            "print(jax.config.jax_compilation_cache_dir)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "None" and "compilation cache off" in out.stderr


@pytest.mark.slow
def test_second_run_reads_the_compilation_cache(tmp_path):
    """Two fresh processes run the quick campaign on 2 host devices with one cache folder: the
    second compiles the chunk function at least 5x faster (compile_s of timings.json)."""
    times = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        proc = _cli("fleet", "--config", "quick", "--out", out, "--no-progress", "--host-devices", 2,
                    "--cache-dir", tmp_path / "cache", timeout=900)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "2 cpu device(s)" in proc.stdout and "compiling the campaign chunk function" in proc.stdout
        times.append(json.loads((out / "timings.json").read_text())["compile_s"])
    assert any((tmp_path / "cache").iterdir())
    assert times[1] * 5 < times[0], times


# ------------------------------------------------------------------------------------------
# Installed package: configs and benchmarks are package data


def _can_build_offline(python) -> bool:
    """Whether ``python`` has the build backend that pyproject.toml asks for (setuptools >= 68, wheel)."""
    code = ("import setuptools, wheel, sys; v = tuple(int(x) for x in setuptools.__version__.split('.')[:2]); "
            "sys.exit(0 if v >= (68, 0) else 1)")
    return subprocess.run([python, "-c", code], capture_output=True).returncode == 0


@pytest.mark.slow
@pytest.mark.parametrize("editable", [False, True], ids=["wheel", "editable"])
def test_installed_package_ships_configs_and_benchmarks(tmp_path, editable):
    """``pip install .`` (or ``-e .``) into a fresh venv; from another folder the console script
    runs and the shipped nominal, paper and quick configurations and the benchmarks are found."""
    import shutil

    # A copy of the working tree: an in-tree build would reuse (and ship) stale files of build/.
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__",
                                                            ".pytest_cache", "out", "runs", "*.h5"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True, timeout=300)
    python = str(venv / "bin" / "python")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    isolation = ["--no-build-isolation"] if _can_build_offline(python) else []  # else pip fetches the backend
    pip = subprocess.run([python, "-m", "pip", "install", "--no-deps", *isolation, *(["-e"] if editable else []),
                          str(src)], capture_output=True, text=True, env=env, timeout=600)
    assert pip.returncode == 0, pip.stdout[-2000:] + pip.stderr[-2000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run = dict(cwd=elsewhere, capture_output=True, text=True, env=env, timeout=300)
    out = subprocess.run([str(venv / "bin" / "ehsa-jax"), "validate", "--help"], **run)
    assert out.returncode == 0 and "--config" in out.stdout, out.stderr
    code = ("import ehsa_jax, json; from ehsa_jax.cli.bench import experiments_dir; "
            "p = ehsa_jax.nominal(); q = ehsa_jax.load_pair(); cfg, nom = ehsa_jax.load_campaign('paper'); "
            "quick, _ = ehsa_jax.load_campaign('quick'); "
            "print(json.dumps(dict(file=ehsa_jax.__file__, bench=str(experiments_dir()), aircraft=cfg.aircraft, "
            "flights=cfg.flights, quick=quick.aircraft, rate=float(p.controller.rate_hz), "
            "same=float(q.fluid.bulk_liquid) == float(nom.fluid.bulk_liquid))))")
    out = subprocess.run([python, "-c", code], **run)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    inside = str(src) if editable else str(venv)
    assert got["file"].startswith(inside) and got["bench"].startswith(inside), got
    assert (got["aircraft"], got["flights"], got["quick"], got["rate"], got["same"]) == (10, 100, 6, 1000.0, True)


@pytest.mark.parametrize("args, match", [
    (["--seeds", "1,x"], "--seeds"),
    (["--config", "no_such_campaign"], "no_such_campaign"),
    (["--config", "BADPHM"], "phm.technique"),
])
def test_run_refuses_bad_input_before_work(tmp_path, capsys, args, match):
    if "BADPHM" in args:
        from ehsa_jax.config import CONFIG_DIR

        bad = tmp_path / "bad.toml"
        bad.write_text((CONFIG_DIR / "quick.toml").read_text().replace('pair = "nominal.toml"', f'pair = "{CONFIG_DIR / "nominal.toml"}"')
                       + '\n[phm]\ntechnique = "vote"\n')
        args = ["--config", str(bad)]
    assert cli.main(["run", *args, "--out", str(tmp_path / "out"), "--no-compile-cache"]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and match in err
    assert not (tmp_path / "out" / "fleet").exists()


def test_fmeca_prints_the_ranking(tmp_path, capsys):
    assert cli.main(["fmeca"]) == 0
    text = capsys.readouterr().out
    lines = [ln for ln in text.splitlines() if ln[:4].strip().isdigit()]
    assert len(lines) >= 4 and lines[0].split()[0] == "1"
    for mode in ("crack", "demag", "jet", "backlash"):
        assert any(mode in ln.lower() for ln in lines), mode
    assert cli.main(["fmeca", "--file", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error:" in err[0] and "none.toml" in err[0]
