"""``ehsa-jax fleet``: run (or resume) a fleet campaign and write its dataset and checkpoints.

    ehsa-jax fleet [--config configs/paper.toml] [--out DIR] [--resume] [--host-devices N] [--no-progress]

Writes ``DIR/dataset.h5`` (N-CMAPSS layout, `ehsa_jax.fleet.dataset`), ``DIR/checkpoints/`` (orbax,
every ``campaign.checkpoint_every`` flights), ``DIR/campaign.json`` (what a resume must match) and
``DIR/timings.json``. Like `ehsa_jax.cli`, this module is allowed to set JAX configuration: the host
device count (before JAX starts, so that both CPU cores are used through jax.sharding) and float64
when the configuration asks for it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "paper.toml"


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``fleet`` sub-command's arguments (shared with `ehsa_jax.cli`)."""
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="campaign TOML (default configs/paper.toml)")
    p.add_argument("--out", default="out/fleet", help="output directory (dataset.h5, checkpoints/)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--host-devices", type=int, default=None,
                   help="CPU host devices to shard the aircraft over (default: the number of cores); "
                        "only effective before JAX starts")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _set_host_devices(n: int | None) -> None:
    if "jax" in sys.modules:  # too late: the backend may be up; keep what it has
        return
    n = n or os.cpu_count() or 1
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags and n > 1:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def run(args) -> int:
    """Run the campaign described by parsed ``args``; returns the exit code."""
    _set_host_devices(args.host_devices)
    import jax

    from .config import ConfigError, load_toml

    try:
        if load_toml(args.config).get("campaign", {}).get("dtype") == "float64":
            jax.config.update("jax_enable_x64", True)
        from . import fleet

        cfg, nominal = fleet.load_campaign(args.config)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"fleet campaign {args.config}: {cfg.aircraft} aircraft x {cfg.flights} flights, "
          f"{cfg.scenario.windows.count} windows + 4 pre-flight checks per flight, {cfg.dtype}, "
          f"{jax.device_count()} device(s)", flush=True)
    try:
        res = fleet.run_campaign(cfg, nominal, out, resume=args.resume, progress=not args.no_progress)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    (out / "timings.json").write_text(json.dumps(dict(res.timings, n_devices=res.n_devices), indent=1))
    ds = res.dataset
    print(f"dataset:     {out / 'dataset.h5'}  ({ds.dev.n_rows} dev + {ds.test.n_rows} test rows, "
          f"{len(ds.X_s_var)} X_s + {len(ds.X_v_var)} X_v features)")
    print(f"checkpoints: {out / 'checkpoints'}" if cfg.checkpoint_every else "checkpoints: none (checkpoint_every = 0)")
    t = res.timings
    print(f"time: compile {t['compile_s']:.1f} s, simulate {t['simulate_s']:.1f} s, checkpoints {t['checkpoint_s']:.1f} s, "
          f"dataset {t['dataset_s'] + t['write_s']:.1f} s on {res.n_devices} device(s)")
    return 0


def main(argv=None) -> int:
    """Entry point of ``ehsa-jax fleet`` (module doc)."""
    parser = add_arguments(argparse.ArgumentParser(prog="ehsa-jax fleet", description=__doc__,
                                                   formatter_class=argparse.RawDescriptionHelpFormatter))
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
