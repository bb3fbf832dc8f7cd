"""`ehsa-jax` command line: validate, fleet, calibrate, bench.

The CLI is the one place (with tests/conftest.py) that sets JAX configuration: float64 for
validation and calibration.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _validate(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from . import validate
    from .config import load_pair

    params = load_pair(args.config)
    out = validate.run(params, jax.random.key(args.seed), args.out, figures=not args.no_figures,
                       solver_study=not args.no_solver_study, progress=lambda m: print(m, flush=True))
    width = max(len(k) for k in out["checks"])
    print(f"\n{'check':<{width}}  {'value':>12}  target             pass")
    for name, c in out["checks"].items():
        lo, hi = c["target"]
        print(f"{name:<{width}}  {c['value']:>12.5g}  [{lo:.3g}, {hi:.3g}]".ljust(width + 34) + ("yes" if c["pass"] else "NO"))
    print(f"\nall_pass = {out['all_pass']}; wrote {Path(args.out) / 'validation.json'} and figures ({out['wall_s']:.0f} s)")
    return 0 if out["all_pass"] else 1


# Subcommands with their own argument parsers, delegated whole.
DELEGATED = {
    "fleet": ("ehsa_jax.fleet_cli", "simulate the fleet campaign and write its dataset (see `ehsa-jax fleet -h`)"),
    "calibrate": ("ehsa_jax.calibrate_cli", "calibrate a unit's parameters against rig data (see `ehsa-jax calibrate -h`)"),
}


def _bench(argv) -> int:
    import runpy

    script = Path(__file__).resolve().parents[1] / "experiments" / "benchmark.py"
    if not script.exists():
        print(f"benchmark script not found: {script} (it ships with the repository, not the wheel)", file=sys.stderr)
        return 2
    sys.argv = [str(script), *argv]
    runpy.run_path(str(script), run_name="__main__")
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:
        import importlib

        return int(importlib.import_module(DELEGATED[argv[0]][0]).main(argv[1:]) or 0)
    if argv and argv[0] == "bench":
        return _bench(argv[1:])
    parser = argparse.ArgumentParser(prog="ehsa-jax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    v = sub.add_parser("validate", help="run the validation responses of the nominal model against their targets")
    v.add_argument("--config", default=None, help="pair configuration TOML (default configs/nominal.toml)")
    v.add_argument("--out", default="out/validation", help="output directory")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--no-figures", action="store_true")
    v.add_argument("--no-solver-study", action="store_true", help="skip the reference-solver comparison (slow)")
    v.set_defaults(func=_validate)
    for name, (_, text) in DELEGATED.items():
        sub.add_parser(name, help=text, add_help=False)
    sub.add_parser("bench", help="run experiments/benchmark.py (--only SECTION,... --quick)", add_help=False)

    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
