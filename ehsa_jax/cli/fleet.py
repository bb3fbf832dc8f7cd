"""``ehsa-jax fleet``: run (or resume) a fleet campaign and write its dataset and checkpoints.

Writes ``OUT/dataset.h5`` (N-CMAPSS layout, docs/dataset.md), ``OUT/checkpoints/`` (orbax, every
``campaign.checkpoint_every`` flights), ``OUT/campaign.json`` (what a resume must match) and
``OUT/timings.json`` (compile, simulate, checkpoint and dataset times [s]); each fault campaign's
in ``OUT/faults/<name>/`` (with the aircraft and flights it flew). Every file is written atomically
(`ehsa_jax.io.atomic_write`), and ``OUT/ehsa-jax.lock`` keeps a second command off ``OUT`` while
this one runs (`ehsa_jax.lock`; ``--resume`` after a killed run takes its lock over). The aircraft are
sharded over the CPU host devices (``--host-devices``, set before JAX starts). ``--config``
takes a TOML file or the name of a shipped campaign (``paper``, ``quick``).

**Several processes** (machines, or cores): the same command on each, joined by JAX's
multi-process runtime (`ehsa_jax.distributed`); the aircraft are sharded over every process's
devices, ``--out`` is a folder all of them reach (a shared file system: each process writes its
shards of the checkpoints and its aircraft's ``dataset.part-<i>-of-<n>.h5``; process 0 the joined
``dataset.h5``, ``campaign.json`` and the timings). On one machine with 2 cores::

    ehsa-jax fleet --host-devices 1 --coordinator 127.0.0.1:12345 --num-processes 2 --process-id 0 &
    ehsa-jax fleet --host-devices 1 --coordinator 127.0.0.1:12345 --num-processes 2 --process-id 1

(or ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``; under Slurm or Open MPI
JAX finds all three). The processes are one writer: process 0 holds the lock of ``--out`` and,
when another command holds it, every process stops with that error. The dataset equals the single-process run's on the same total device count
(the same partition of the aircraft); ``--resume`` works with any number of processes, one included.
Several processes are for several machines: on one machine, one process with ``--host-devices``
is faster (tests/data/small_campaign.toml on the 2-core machine, idle: 17.6 s of simulation on 2
processes of one device against 6.2 s on one process of 2 devices; compile 98 s against 75 s).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from . import _common as CC

HELP = "simulate the fleet campaign and write its dataset"


def add_arguments(p) -> None:
    p.add_argument("--config", default="paper",
                   help="campaign TOML file, or the name of a shipped one (paper: 10 aircraft x 100 flights; "
                        "quick: 6 x 12 short flights and one accelerated run-to-failure campaign per fault mode)")
    p.add_argument("--out", type=Path, default=Path("out/fleet"), help="output directory (dataset.h5, checkpoints/)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    CC.add_jax_options(p, host_devices=True)
    CC.add_distributed_options(p)


def _campaign_path(config: str) -> Path:
    """A TOML path, or a shipped campaign's path for a bare name."""
    p = Path(config)
    if p.suffix or p.exists() or len(p.parts) > 1:
        return p
    from ..config import CONFIG_DIR

    not_campaigns = ("nominal", "tolerances")  # the pair and the tolerance table
    shipped = sorted(q.stem for q in CONFIG_DIR.glob("*.toml") if q.stem not in not_campaigns)
    q = CONFIG_DIR / f"{config}.toml"
    if config in not_campaigns or not q.is_file():
        raise CC.CliError(f"--config {config!r}: no such file, nor a shipped campaign; shipped: {shipped}")
    return q


def run(args) -> int:
    jax = CC.start_jax(args)
    from .. import fleet
    from ..config import load_toml

    path = _campaign_path(args.config)
    camp = load_toml(path).get("campaign")  # a bad file fails here, in one line naming it
    if isinstance(camp, dict) and camp.get("dtype") == "float64":
        jax.config.update("jax_enable_x64", True)
    cfg, nominal = fleet.load_campaign(path)
    out = Path(args.out)
    with CC.output_lock(out, command=args.prog, processes=True):  # the processes of one run are one writer
        return _run(jax, args, path, cfg, nominal, out)


def _run(jax, args, path: Path, cfg, nominal, out: Path) -> int:
    from .. import fleet, io

    lead = jax.process_index() == 0
    if not lead:  # process 0 reports and writes the shared files; the others compute their part
        fleet.run_campaign(cfg, nominal, out, resume=args.resume, progress=False)
        return CC.OK
    procs = f", {jax.process_count()} processes" if jax.process_count() > 1 else ""
    print(f"fleet campaign {path}: {cfg.aircraft} aircraft x {cfg.flights} flights, "
          f"{cfg.scenario.windows.count} windows + 4 pre-flight checks per flight, {cfg.dtype}, "
          f"{jax.device_count()} {jax.default_backend()} device(s){procs}", flush=True)
    CC.compiling("the campaign chunk function")
    res = fleet.run_campaign(cfg, nominal, out, resume=args.resume, progress=not args.no_progress)
    io.atomic_write_text(out / "timings.json", json.dumps(dict(res.timings, n_devices=res.n_devices), indent=1))
    for name, r in res.faults.items():
        io.atomic_write_text(out / "faults" / name / "timings.json",
                             json.dumps(dict(r.timings, n_devices=r.n_devices), indent=1))
    ds = res.dataset
    print(f"dataset:     {out / 'dataset.h5'}  ({ds.dev.n_rows} dev + {ds.test.n_rows} test rows, "
          f"{len(ds.X_s_var)} X_s + {len(ds.X_v_var)} X_v features)")
    for name, r in res.faults.items():
        f = r.dataset
        print(f"fault campaign {name}: {out / 'faults' / name / 'dataset.h5'}  (aircraft {','.join(map(str, r.units))} "
              f"flown, {r.timings['flights_flown']} flights, failed: {f.attrs['failed_aircraft'] or 'none'}; "
              f"simulate {r.timings['simulate_s']:.1f} s)")
    print(f"checkpoints: {out / 'checkpoints'}" if cfg.checkpoint_every else "checkpoints: none (checkpoint_every = 0)")
    t = res.timings
    print(f"time: compile {t['compile_s']:.1f} s, simulate {t['simulate_s']:.1f} s, checkpoints {t['checkpoint_s']:.1f} s, "
          f"dataset {t['dataset_s'] + t['write_s']:.1f} s on {res.n_devices} device(s)")
    bad = {f"{split}.{block}": int((~np.isfinite(getattr(getattr(ds, split), block))).sum())
           for split in ("dev", "test") for block in ("X_s", "X_v")}
    bad = {k: v for k, v in bad.items() if v}
    if bad:
        print(f"error: the dataset holds non-finite features (count per block: {bad}): a simulation diverged",
              file=sys.stderr)
        return CC.NON_FINITE
    return CC.OK
