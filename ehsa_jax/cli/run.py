"""``ehsa-jax run``: the paper's whole study from one command — campaigns, diagnosis, prognosis, results table.

Runs the healthy fleet and the run-to-failure campaigns of ``--config`` (reusing a finished campaign
in ``--out/fleet`` when its configuration matches), then the indicators, detection, classification
and prognosis (`ehsa_jax.report`), and writes ``OUT/report/``: ``results.json`` (per fault case:
detection size and delay, PH, RA, CRA, the indicators chosen per unit, each with its 95 % interval
and number of units; false alarms with their exposure and upper bound; classification with the
healthy class; the seed and the config hash; wall time), ``results.md`` (the table, each figure
against the paper's) and the figures (indicator trends with detections, α-λ plots, RUL pdfs).
Every figure is out of sample (`ehsa_jax.phm.evaluate`: each aircraft diagnosed by stages fitted on
the others). With ``--seeds A,B,C`` each seed runs into ``OUT/seed_<s>/`` and ``OUT/report/`` pools
the units of all; ``--evaluate K --master-seed M`` does the same for K fresh seeds drawn from M
(`ehsa_jax.report.evaluation_seeds`), never the development seeds. ``OUT/ehsa-jax.lock`` (and one
in each campaign folder) keeps a second command off ``OUT`` while this one runs (`ehsa_jax.lock`).

**Seeds over several processes** (machines, or cores): the same command on each, with
``--coordinator``, ``--num-processes`` and ``--process-id`` as for ``ehsa-jax fleet`` (JAX's
multi-process runtime, `ehsa_jax.distributed`); seed j runs on process j mod N, alone on that
process's devices, into ``OUT/seed_<s>/`` (a folder all processes reach), and process 0 writes
``OUT/report/`` once every process has finished (`ehsa_jax.report.run_seeds`). Process 0 holds the
locks for the group.
"""

from __future__ import annotations

from pathlib import Path

from . import _common as CC

HELP = "run the paper's campaigns, diagnosis and prognosis and write the results table"


def _seeds(text: str) -> list[int]:
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CC.CliError(f"--seeds {text!r}: expected comma-separated integers") from None
    if not out or any(v < 0 for v in out):
        raise CC.CliError(f"--seeds {text!r}: expected one or more non-negative integers")
    return out


def add_arguments(p) -> None:
    p.add_argument("--config", default="paper",
                   help="campaign TOML file (with an optional [phm] table), or a shipped one: paper, quick")
    p.add_argument("--out", type=Path, default=Path("out/run"), help="output directory (fleet/, report/)")
    p.add_argument("--seeds", type=str, default=None,
                   help="comma-separated seeds; each runs into OUT/seed_<s>/ and OUT/report/ pools their units "
                        "(default: the configuration's seed, in OUT)")
    p.add_argument("--evaluate", type=int, default=None, metavar="K",
                   help="an evaluation: K fresh seeds drawn from --master-seed (never the development seeds "
                        "20261214-20261216), pooled in OUT/report/")
    p.add_argument("--master-seed", type=int, default=None, metavar="M",
                   help="the master seed of --evaluate (required with it)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    CC.add_jax_options(p, host_devices=True)
    CC.add_distributed_options(p)


def run(args) -> int:
    from .fleet import _campaign_path

    path = _campaign_path(args.config)
    seeds = None if args.seeds is None else _seeds(args.seeds)
    if args.evaluate is not None:
        if seeds is not None:
            raise CC.CliError("--evaluate and --seeds exclude each other")
        if args.master_seed is None or args.master_seed < 0:
            raise CC.CliError("--evaluate needs --master-seed M (an integer >= 0)")
        if args.evaluate < 1:
            raise CC.CliError(f"--evaluate {args.evaluate}: expected a number of seeds >= 1")
    elif args.master_seed is not None:
        raise CC.CliError("--master-seed is read by --evaluate only")
    jax = CC.start_jax(args)
    if jax.process_count() > 1 and seeds is None and args.evaluate is None:
        raise CC.CliError(f"{jax.process_count()} processes run whole seeds: give --seeds or --evaluate")
    from .. import report as R

    R.load_run_config(path)  # a bad configuration fails here, before anything runs
    out = Path(args.out)
    if args.evaluate is not None:
        seeds = R.evaluation_seeds(args.master_seed, args.evaluate)
        print(f"evaluation seeds from master seed {args.master_seed}: {seeds}")
    # one writer: OUT, and the campaign folder(s) a `ehsa-jax fleet --out` could be pointed at
    fleets = [out / "fleet"] if seeds is None else [out / f"seed_{s}" / "fleet" for s in seeds]
    with CC.output_lock(out, *fleets, command=args.prog, processes=True):
        return _run(args, path, seeds, out)


def _run(args, path: Path, seeds: list[int] | None, out: Path) -> int:
    from .. import report as R

    CC.compiling("the campaign chunks, the detectors, the classifier and the prognosers")
    kw = dict(progress=not args.no_progress, figures=not args.no_figures)
    if args.evaluate is not None:
        summary = R.run_seeds(path, out, seeds, kind="evaluation", processes=True, **kw)
    elif seeds is not None:
        kind = "development" if set(seeds) <= set(R.DEVELOPMENT_SEEDS) else "mixed"
        summary = R.run_seeds(path, out, seeds, kind=kind, processes=True, **kw)
    else:
        res = R.run(path, out, **kw)
        print(R.results_markdown(res))
        return 0
    if summary is not None:  # process 0 pools the seeds
        print(R.seeds_markdown(summary))
    return 0
