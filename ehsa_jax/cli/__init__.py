"""``ehsa-jax``: the command line of ehsa_jax.

Subcommands (``ehsa-jax <subcommand> -h`` for each one's options):

- ``run``: the paper's study end to end (campaigns, diagnosis, prognosis) and its results table;
- ``validate``: the validation responses of a pair against their targets;
- ``fleet``: the fleet campaign and its dataset;
- ``calibrate``: a unit's parameters from its rig file (fit and posterior);
- ``rig``: a virtual unit under test and its rig file;
- ``bench``: the benchmarks.

Exit codes: 0 success; 1 a validation check failed; 2 a user error (bad argument, missing or
unreadable file, invalid configuration or rig file, an output folder another command is writing:
one line ``error: ...`` on stderr, nothing computed or written); 3 the run produced non-finite
results.

Importing this package does not import JAX: each subcommand configures JAX (host device count,
persistent compilation cache, float64) before it starts.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NamedTuple

from . import _common


class Subcommand(NamedTuple):
    """One row of the registry: the name and the module with ``HELP``, ``add_arguments`` and ``run``."""

    name: str
    module: str


SUBCOMMANDS: tuple[Subcommand, ...] = (
    Subcommand("run", "ehsa_jax.cli.run"),
    Subcommand("validate", "ehsa_jax.cli.validate"),
    Subcommand("fleet", "ehsa_jax.cli.fleet"),
    Subcommand("calibrate", "ehsa_jax.cli.calibrate"),
    Subcommand("rig", "ehsa_jax.cli.rig"),
    Subcommand("bench", "ehsa_jax.cli.bench"),
    Subcommand("fmeca", "ehsa_jax.cli.fmeca"),
)


def build_parser() -> argparse.ArgumentParser:
    """The ``ehsa-jax`` parser: one subparser per row of `SUBCOMMANDS`."""
    parser = argparse.ArgumentParser(prog="ehsa-jax", description=__doc__, formatter_class=_common.Formatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND")
    for row in SUBCOMMANDS:
        mod = importlib.import_module(row.module)
        p = sub.add_parser(row.name, help=mod.HELP, description=mod.__doc__, formatter_class=_common.Formatter)
        mod.add_arguments(p)
        p.set_defaults(run=mod.run, prog=p.prog)
    return parser


def main(argv=None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return its exit code (module doc)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args))
    except _common.user_errors() as err:
        print(f"{args.prog}: error: {_common.describe(err)}", file=sys.stderr)
        return _common.USAGE


if __name__ == "__main__":
    sys.exit(main())
