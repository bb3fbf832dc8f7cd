"""``ehsa-jax validate``: the validation responses of a pair against their targets.

Runs the rig responses of docs/model.md §4 (flow and pressure gain, servo-valve frequency
response, closed-loop steps and sines, no-load velocity and stall force, standby damping,
surface modes and the fixed-step solver error) on one pair in float64 and writes
``OUT/validation.json`` and one figure per response (``OUT/ehsa-jax.lock`` keeps a second command
off ``OUT`` meanwhile: `ehsa_jax.lock`). Exit code 0 when every check passes, 1 when
one fails, 2 for a bad argument or configuration, 3 when a result is not finite.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from . import _common as CC

HELP = "run the validation responses of a pair against their targets"


def add_arguments(p) -> None:
    p.add_argument("--config", type=CC.existing_file, default=None,
                   help="pair configuration TOML (default: the shipped configs/nominal.toml)")
    p.add_argument("--out", type=Path, default=Path("out/validation"), help="output directory")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed of the sensor noise")
    p.add_argument("--no-figures", action="store_true", help="write validation.json only")
    p.add_argument("--no-solver-study", action="store_true",
                   help="skip the comparison with the reference solver (RK4 at dt/100, the slowest part)")
    CC.add_jax_options(p)


def run(args) -> int:
    jax = CC.start_jax(args, x64=True)
    from .. import validate
    from ..config import load_pair

    params = load_pair(args.config)
    with CC.output_lock(args.out, command=args.prog):
        CC.compiling("the validation responses")
        out = validate.run(params, jax.random.key(args.seed), args.out, figures=not args.no_figures,
                           solver_study=not args.no_solver_study, progress=lambda m: print(m, flush=True))
    checks = out["checks"]
    width = max(len(k) for k in checks)
    print(f"\n{'check':<{width}}  {'value':>12}  target             pass")
    for name, c in checks.items():
        lo, hi = c["target"]
        print(f"{name:<{width}}  {c['value']:>12.5g}  [{lo:.3g}, {hi:.3g}]".ljust(width + 34)
              + ("yes" if c["pass"] else "NO"))
    print(f"\nall_pass = {out['all_pass']}; wrote {Path(args.out) / 'validation.json'} and figures "
          f"({out['wall_s']:.0f} s)")
    bad = [k for k, c in checks.items() if not math.isfinite(float(c["value"]))]
    if bad:
        print(f"error: non-finite result(s) {bad}: the simulation diverged or failed", file=sys.stderr)
        return CC.NON_FINITE
    return CC.OK if out["all_pass"] else CC.FAILED
