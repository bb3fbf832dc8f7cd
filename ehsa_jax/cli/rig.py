"""``ehsa-jax rig``: a virtual unit under test on the test rig, written as a rig file; or the design
of the rig tests.

Draws the parameters ``--params`` of actuator 1 (and the rig's oil) uniformly in their tolerance
bands (`ehsa_jax.rig.draw_unit`), runs the rig tests with the full simulator (sensor noise,
converters, outliers) and writes ``OUT`` (``.npz``, the input of ``ehsa-jax calibrate``) and
the ground truth beside it, ``<stem>.truth.json`` (the calibrator never reads it; it scores
the estimates). The tests are the hand-made set (`ehsa_jax.rig.RIG_TESTS`, or some of them by
name), a test file (``--tests FILE.toml``, e.g. a design) or the shipped designed set
(``--tests designed``, docs/model.md §4).

``--design FILE.toml`` instead designs the tests (`ehsa_jax.calibration.design`: the candidate
tests' fields and durations that maximise the Fisher information of ``--params``, averaged over
``--design-units`` units from the tolerance bands, within the rig's limits and a total test time of
``--budget`` seconds) and writes them as a test file; no rig file is written. The best point so
far is kept beside it in ``FILE.point.npz``: the same command run again continues from it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import _common as CC

HELP = "draw a unit under test, run the rig tests and write its rig file (or design the tests)"
SOLVERS = ("heun", "rk4", "reference")  # ehsa_jax.simulate.SOLVERS (listed here to keep the parser JAX-free)
CRITERIA = ("D", "A", "E")  # ehsa_jax.calibration.design.CRITERIA


def _npz_path(text: str) -> Path:
    p = Path(text)
    if p.suffix != ".npz":
        raise argparse.ArgumentTypeError(f"{p}: a rig file name must end in .npz")
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{p} is a directory; --out names the rig file to write")
    return p


def _toml_path(text: str) -> Path:
    p = Path(text)
    if p.suffix != ".toml":
        raise argparse.ArgumentTypeError(f"{p}: a test file name must end in .toml")
    return p


def add_arguments(p) -> None:
    p.add_argument("--out", type=_npz_path, default=Path("rig/unit.npz"),
                   help="rig file to write (.npz); the truth goes to <stem>.truth.json beside it")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (unit draw, sensor noise, outliers; design units)")
    p.add_argument("--duration", type=CC.float_in(0.0, 60.0, lo_open=True, unit="s"), default=0.6,
                   help="length of each rig test that has none of its own [s]")
    p.add_argument("--params", type=CC.name_list, default=None,
                   help="comma-separated parameter paths drawn from their tolerance bands, e.g. actuator[0].metering.cd,fluid.bulk_liquid "
                        "(default: the ten parameters of ehsa_jax.rig.DEFAULT_PARAMS)")
    p.add_argument("--tests", type=CC.name_list, default=None,
                   help="comma-separated rig tests of the hand-made set, a test file FILE.toml, or 'designed' "
                        "(the shipped designed set, configs/rig_design.toml) (default: all of ehsa_jax.rig.RIG_TESTS)")
    p.add_argument("--solver", choices=SOLVERS, default="rk4",
                   help="integration scheme of the rig (the calibration model uses heun: not a self-fit)")
    p.add_argument("--outlier-rate", type=CC.float_in(0.0, 0.5), default=5e-4,
                   help="probability of a spike per sample and channel")
    p.add_argument("--config", type=CC.existing_file, default=None,
                   help="pair configuration the unit departs from (default: the shipped configs/nominal.toml)")
    p.add_argument("--design", type=_toml_path, default=None,
                   help="design the rig tests and write them to this test file (.toml) instead of running the rig")
    p.add_argument("--criterion", choices=CRITERIA, default="D",
                   help="design criterion on the prior-normalised Fisher information: D (log det), A (trace of the "
                        "inverse), E (largest eigenvalue of the inverse)")
    p.add_argument("--design-units", type=CC.int_at_least(1), default=3,
                   help="units from the tolerance bands the design criterion is averaged over")
    p.add_argument("--design-steps", type=CC.int_at_least(1), default=40, help="adam steps of the design")
    p.add_argument("--budget", type=CC.float_in(0.1, 60.0, unit="s"), default=None,
                   help="total test time of a design [s] (default: the hand-made set's, 8 x 0.6 s)")
    CC.add_jax_options(p)


def _tests(args, RG):
    """The rig tests: a test file, names of the hand-made set, or the whole hand-made set."""
    if args.tests and len(args.tests) == 1 and (args.tests[0].endswith(".toml") or args.tests[0] == "designed"):
        path = RG.designed_path() if args.tests[0] == "designed" else Path(args.tests[0])
        if not path.is_file():
            raise CC.CliError(f"--tests: test file not found: {path}")
        try:
            return RG.load_tests(path, default_s=args.duration)
        except RG.RigTestError as err:
            raise CC.CliError(f"--tests: {err}") from None
    by_name = {t.name: t for t in RG.RIG_TESTS}
    if not args.tests:
        return RG.RIG_TESTS
    unknown = [t for t in args.tests if t not in by_name]
    if unknown:
        raise CC.CliError(f"--tests: unknown rig test(s) {unknown}; allowed: {list(by_name)} or a test file FILE.toml")
    return tuple(by_name[t] for t in args.tests)


def _design(args, jax, names) -> int:
    import dataclasses

    import numpy as np

    from .. import io
    from .. import rig_tests as RT
    from ..calibration import design as DS

    limits = RT.LIMITS if args.budget is None else dataclasses.replace(RT.LIMITS, budget=args.budget)
    design = DS.make_design(jax.random.key(args.seed), names=names, n_units=args.design_units,
                            criterion=args.criterion, limits=limits)
    CC.compiling("the design gradient (nested forward-mode Jacobians through the simulator)")
    point = args.design.with_suffix(".point.npz")  # the best point so far: a rerun continues from it

    def keep(u, c, crit):
        def write(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, u=np.asarray(u), c=np.asarray(c), criterion=crit)

        io.atomic_write(point, write)

    start = None
    if point.is_file():
        z = np.load(point)
        if z["u"].shape == (len(design.slots), len(DS.FIELDS)):
            start = (z["u"], z["c"])
            print(f"continuing from {point} (criterion {float(z['criterion']):.4f})")
    u, c, history = DS.optimise(design, steps=args.design_steps, start=start, on_best=keep,
                                progress=lambda s: print(s, flush=True))
    tests, _ = DS.tests_of(design, u, c)
    crit = DS.criterion_of_tests(design, tests)
    hand = DS.criterion_of_tests(design, RT.RIG_TESTS, 0.6)
    total = sum(t.duration for t in tests)
    RT.save_tests(args.design, tests, header=(
        f"Rig tests designed by ehsa_jax.calibration.design ({args.criterion}-optimal, {args.design_units} units, "
        f"seed {args.seed}, {args.design_steps} adam steps).\n"
        "Run them with: ehsa-jax rig --tests THIS_FILE"),
        design=dict(criterion=args.criterion, units=args.design_units, seed=args.seed, steps=args.design_steps,
                    budget_s=limits.budget, total_s=total, criterion_value=crit, criterion_hand_made=hand,
                    params=list(design.space.names), history=[float(h) for h in history]))
    print(f"design: {args.design} ({len(tests)} tests, {total:.3f} s of {limits.budget:g} s)")
    print(f"criterion ({args.criterion}, prior-normalised): designed {crit:.4f}, hand-made set {hand:.4f}")
    for t in tests:
        print(f"  {t.name:14s} {t.kind:16s} {'open' if t.open_loop else 'closed':6s} act{t.active + 1} "
              f"a={t.amplitude:.4g} f={t.freq:.3g} off={t.offset:.3g} k={t.k_load:.3g} D={t.duration:.3f} s")
    return CC.OK


def run(args) -> int:
    jax = CC.start_jax(args, x64=True)
    import jax.numpy as jnp
    import numpy as np

    from .. import rig as RG
    from ..config import load_pair

    base = load_pair(args.config, dtype=jnp.float64)
    names = tuple(args.params) if args.params else RG.DEFAULT_PARAMS
    try:
        for n in names:
            RG.tolerance(n)
    except ValueError as err:
        raise CC.CliError(f"--params: {err}") from None
    if len(set(names)) != len(names):
        raise CC.CliError(f"--params: duplicate names in {list(names)}")
    if args.design is not None:
        if args.tests:
            raise CC.CliError("--design writes a test file; it takes no --tests")
        return _design(args, jax, names)
    tests = _tests(args, RG)
    rate = float(base.controller.rate_hz)
    short = [t.name for t in tests if round(t.length(args.duration) * rate) < 10]
    if short:
        raise CC.CliError(f"--duration {args.duration:g} s is {round(args.duration * rate)} controller ticks at "
                          f"{rate:g} Hz; a rig file needs at least 10 (tests {short})")
    try:
        RG.check_set(tests, args.duration)
    except RG.RigTestError as err:
        raise CC.CliError(f"--tests: {err}") from None
    CC.compiling("the rig simulation")
    data, truth = RG.generate(jax.random.key(args.seed), args.out, names=names, base=base, duration_s=args.duration,
                              tests=tests, solver=args.solver, outlier_rate=args.outlier_rate,
                              config=str(args.config or "configs/nominal.toml"))
    bad = [c for c, s in data.signals.items() if not np.isfinite(s).all()]
    print(f"rig file: {args.out} ({data.n_tests} tests, {int(data.lengths.sum())} ticks at {rate:g} Hz)")
    print(f"truth:    {RG.truth_path(args.out)}")
    for n, v in truth.items():
        print(f"  {n:28s} {v:.6g}")
    if bad:
        print(f"error: non-finite rig signals in {bad}: the simulation diverged", file=sys.stderr)
        return CC.NON_FINITE
    return CC.OK
